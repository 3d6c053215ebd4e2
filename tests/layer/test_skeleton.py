"""Tests for phrit.layer.skeleton (paper §3.1, docs/design.md §2) with known answers.

The hand generator builds an analytic flat right hand (wrist at the origin, fingers along -y,
thumb towards +x, palm in the z = 0 plane facing -z), poses it by rotating the distal keypoints
about each joint (flexion about the in-palm axis across the finger, abduction about the palm
normal), perturbs the palm (spread, arch) and applies a random rigid motion.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from phrit.conventions import (
    BONE_END,
    BONE_START,
    FINGER_BONES,
    FINGER_KEYPOINTS,
    NUM_PARTS,
    PALMAR_BONES,
    PART_BONE,
    PART_LEVEL,
)
from phrit.layer import skeleton as sk
from phrit.layer.skeleton import (
    parse_is_left,
)
from tests.helpers import (
    FINGER_ANGLES,
    FINGER_LEN,
    PALM_NORMAL,
    PALMAR_ANGLES,
    PALMAR_LEN,
    direction,
    template,
)

RULES = sk.LEVEL0_FRAME_RULES


def rot(axis, angle: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=float)
    return Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle).as_matrix()


def rotate_about(kp: np.ndarray, idx, centre: np.ndarray, axis, angle: float) -> np.ndarray:
    """Rotate keypoints ``idx`` of (21, 3) ``kp`` about the line (centre, axis) by ``angle``."""
    out = kp.copy()
    out[idx] = (kp[idx] - centre) @ rot(axis, angle).T + centre
    return out


def pose_hand(flex, abd, spread=None, arch=None) -> np.ndarray:
    """Template posed by joint rotations (5, 3) [finger, level], distal joints first."""
    kp = template()
    for f in range(5):
        y = np.cross(direction(FINGER_ANGLES[f]), PALM_NORMAL)  # flexion axis
        for lv in (2, 1, 0):
            j, dist = FINGER_KEYPOINTS[f, lv], FINGER_KEYPOINTS[f, lv + 1 :]
            r = rot(y, flex[f][lv]) @ rot(PALM_NORMAL, abd[f][lv])
            kp[dist] = (kp[dist] - kp[j]) @ r.T + kp[j]
    if spread is not None:
        for f in range(5):
            y = np.cross(direction(PALMAR_ANGLES[f]), PALM_NORMAL)
            r = rot(PALM_NORMAL, spread[f]) @ rot(y, arch[f])
            kp[FINGER_KEYPOINTS[f]] = kp[FINGER_KEYPOINTS[f]] @ r.T
    return kp


def random_rigid(rng) -> tuple[np.ndarray, np.ndarray]:
    return Rotation.random(random_state=rng).as_matrix(), rng.uniform(-0.3, 0.3, 3)


def random_hands(n: int, seed: int = 0, dtype=torch.float64) -> torch.Tensor:
    """(n, 21, 3) plausible right hands: random flexions/abductions, palm, rigid motion."""
    rng = np.random.default_rng(seed)
    hands = []
    for _ in range(n):
        flex = rng.uniform([-0.2, 0.0, 0.0], [1.2, 1.5, 1.0], (5, 3))
        flex[0] = rng.uniform([-0.3, 0.0, 0.0], [0.5, 0.8, 1.0])
        abd = rng.uniform(-0.05, 0.05, (5, 3))
        abd[:, 0] = rng.uniform(-0.2, 0.2, 5)
        kp = pose_hand(flex, abd, rng.uniform(-0.05, 0.05, 5), rng.uniform(-0.08, 0.08, 5))
        r, t = random_rigid(rng)
        hands.append(kp @ r.T + t)
    return torch.tensor(np.stack(hands), dtype=dtype)


def parent_bone(f: int, lv: int) -> int:
    return int(PALMAR_BONES[f]) if lv == 0 else int(FINGER_BONES[f, lv - 1])


JOINTS = [(f, lv) for f in range(5) for lv in range(3)]


# --- tables and shapes --------------------------------------------------------------------
def test_masks_and_entry_names():
    counts = sk.POSE_MASK.sum(1).tolist()
    expected = [17] + [2 if lv == 2 else 4 for lv in PART_LEVEL[1:]]
    assert counts == expected
    assert sk.LENGTH_MASK.sum(1).tolist() == [5] + [1] * (NUM_PARTS - 1)
    assert [len(n) for n in sk.POSE_ENTRY_NAMES] == expected
    assert sk.POSE_ENTRY_NAMES[1] == [
        "index_mcp.abduction",
        "index_mcp.flexion",
        "index_pip.abduction",
        "index_pip.flexion",
    ]
    assert sk.POSE_ENTRY_NAMES[3] == ["index_dip.abduction", "index_dip.flexion"]
    assert sk.POSE_ENTRY_NAMES[13][:2] == ["thumb_cmc.abduction", "thumb_cmc.flexion"]
    assert sk.POSE_ENTRY_NAMES[0][:4] == [
        "spread.thumb-index",
        "spread.index-middle",
        "spread.middle-ring",
        "spread.ring-pinky",
    ]
    assert sk.POSE_ENTRY_NAMES[0][7:9] == ["thumb_cmc.abduction", "thumb_cmc.flexion"]


def test_shapes_values_and_padding():
    kp = random_hands(3)
    f = sk.skeleton_features(kp)
    assert f.bone_vectors.shape == (3, 20, 3) and f.bone_lengths.shape == (3, 20)
    assert f.bone_frames.shape == (3, 20, 4, 4) and f.part_frames.shape == (3, 16, 4, 4)
    assert f.local_pose.shape == (3, 16, 17) and f.part_lengths.shape == (3, 16, 5)
    assert f.palm_normals.shape == (3, 4, 3) and f.joint_angles.shape == (3, 5, 3, 2)
    assert torch.equal(f.pose_mask, sk.POSE_MASK) and torch.equal(f.length_mask, sk.LENGTH_MASK)
    assert torch.all(f.local_pose[:, ~sk.POSE_MASK] == 0)
    assert torch.all(f.part_lengths[:, ~sk.LENGTH_MASK] == 0)
    # Bone vectors and lengths from the definition.
    b = kp[:, BONE_END] - kp[:, BONE_START]
    torch.testing.assert_close(f.bone_vectors, b)
    torch.testing.assert_close(f.bone_lengths, b.norm(dim=-1))
    # θ entries are the joint angles / palm angles they are named after.
    ja = f.joint_angles
    torch.testing.assert_close(f.local_pose[:, 0, :4], f.spread)
    torch.testing.assert_close(f.local_pose[:, 0, 4:7], f.arch)
    torch.testing.assert_close(f.local_pose[:, 0, 7:], ja[:, :, 0].reshape(3, 10))
    torch.testing.assert_close(f.local_pose[:, 1, :4], ja[:, 1, :2].reshape(3, 4))  # index1
    torch.testing.assert_close(f.local_pose[:, 3, :2], ja[:, 1, 2])  # index3
    torch.testing.assert_close(f.local_pose[:, 15, :2], ja[:, 0, 2])  # thumb3
    # L: palm = the 5 palmar lengths, finger part = its bone length.
    torch.testing.assert_close(f.part_lengths[:, 0], f.bone_lengths[:, PALMAR_BONES - 1])
    torch.testing.assert_close(f.part_lengths[:, 1:, 0], f.bone_lengths[:, PART_BONE[1:] - 1])


def test_template_bone_lengths_known():
    f = sk.skeleton_features(torch.tensor(template()))
    torch.testing.assert_close(f.part_lengths[0], torch.tensor(PALMAR_LEN))
    torch.testing.assert_close(f.bone_lengths[FINGER_BONES - 1], torch.tensor(FINGER_LEN))


def test_unbatched_matches_batched():
    kp = random_hands(2)
    f1, f2 = sk.skeleton_features(kp[1]), sk.skeleton_features(kp)
    assert f1.local_pose.shape == (16, 17) and f1.pose_mask.shape == (16, 17)
    torch.testing.assert_close(f1.local_pose, f2.local_pose[1])
    torch.testing.assert_close(f1.bone_frames, f2.bone_frames[1])


# --- frames -------------------------------------------------------------------------------
@pytest.mark.parametrize("rule", RULES)
def test_frames_orthonormal_right_handed(rule):
    kp = random_hands(32, seed=1, dtype=torch.float32)
    f = sk.skeleton_features(kp, level0_frames=rule)
    rot_ = f.bone_frames[..., :3, :3]
    eye = torch.eye(3).expand_as(rot_)
    torch.testing.assert_close(rot_.transpose(-1, -2) @ rot_, eye, atol=1e-5, rtol=0)
    torch.testing.assert_close(torch.linalg.det(rot_), torch.ones(32, 20), atol=1e-5, rtol=0)
    torch.testing.assert_close(rot_[..., 2], f.bone_directions, atol=1e-5, rtol=0)
    bottom = torch.tensor([0.0, 0.0, 0.0, 1.0]).expand(32, 20, 4)
    assert torch.equal(f.bone_frames[..., 3, :], bottom)


def test_frame_translation_and_endpoints():
    kp = random_hands(4)
    f = sk.skeleton_features(kp)
    half = 0.5 * f.bone_lengths
    local = torch.stack([torch.zeros_like(half)] * 2 + [half], dim=-1)  # (B, 20, 3)
    ends = torch.stack([-local, local], dim=-2)  # (B, 20, 2, 3): start, end in the bone frame
    world = sk.transform_points(f.bone_frames, ends)
    torch.testing.assert_close(world[:, :, 0], kp[:, BONE_START])
    torch.testing.assert_close(world[:, :, 1], kp[:, BONE_END])


def test_reference_rule_is_gram_schmidt_of_the_reference_normal():
    kp = random_hands(4, seed=2).numpy()
    f = sk.skeleton_features(torch.tensor(kp))
    for b in range(4):
        d = kp[b, BONE_END] - kp[b, BONE_START]
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        pal = d[PALMAR_BONES - 1]
        n = np.cross(pal[:-1], pal[1:])
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        refs = [n[0], n[1], (n[1] + n[2]) / 2, (n[2] + n[3]) / 2, n[3]]
        for fi in range(5):
            for j in (PALMAR_BONES[fi], FINGER_BONES[fi, 0]):
                z = d[j - 1]
                x = refs[fi] - refs[fi] @ z * z
                x /= np.linalg.norm(x)
                expected = np.stack([x, np.cross(z, x), z], axis=1)
                np.testing.assert_allclose(f.bone_frames[b, j - 1, :3, :3], expected, atol=1e-12)


@pytest.mark.parametrize("rule", RULES)
def test_deeper_frames_are_the_minimal_rotation_of_the_parent(rule):
    kp = random_hands(4, seed=3)
    f = sk.skeleton_features(kp, level0_frames=rule)
    levels = (0, 1, 2) if rule == "propagate" else (1, 2)
    for b in range(4):
        for fi in range(5):
            for lv in levels:
                rp = f.bone_frames[b, parent_bone(fi, lv) - 1, :3, :3].numpy()
                rc = f.bone_frames[b, FINGER_BONES[fi, lv] - 1, :3, :3].numpy()
                zc = f.bone_directions[b, FINGER_BONES[fi, lv] - 1].numpy()
                axis = np.cross(rp[:, 2], zc)
                angle = math.atan2(np.linalg.norm(axis), rp[:, 2] @ zc)
                np.testing.assert_allclose(rc, rot(axis, angle) @ rp, atol=1e-12)


def test_part_frames_follow_the_part_table():
    f = sk.skeleton_features(random_hands(2))
    torch.testing.assert_close(f.part_frames[:, 0], f.bone_frames[:, 8])  # palm = B_9
    torch.testing.assert_close(f.part_frames[:, 1], f.bone_frames[:, 5])  # index1 = bone 6
    torch.testing.assert_close(f.part_frames[:, 13], f.bone_frames[:, 1])  # thumb1 = bone 2
    torch.testing.assert_close(f.part_frames, f.bone_frames[:, PART_BONE - 1])


def test_minimal_rotation_matches_axis_angle():
    rng = np.random.default_rng(4)
    v = rng.normal(size=(200, 3))
    v[:100, 2] = np.abs(v[:100, 2])  # both branches (v_z > 0 and v_z < 0)
    v[100:, 2] = -np.abs(v[100:, 2])
    got = sk.minimal_rotation_from_z(torch.tensor(v)).numpy()
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    for i in range(len(v)):
        axis = np.cross([0.0, 0.0, 1.0], v[i])
        expected = rot(axis, math.atan2(np.linalg.norm(axis), v[i, 2]))
        np.testing.assert_allclose(got[i], expected, atol=1e-12)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_minimal_rotation_near_parallel_is_stable(dtype):
    v = torch.tensor([[1e-9, -2e-9, 1.0], [0.0, 0.0, 1.0], [3e-5, 1e-5, 1.0]], dtype=dtype)
    v.requires_grad_(True)
    r = sk.minimal_rotation_from_z(v)
    torch.testing.assert_close(r[:2].detach(), torch.eye(3, dtype=dtype).expand(2, 3, 3))
    r.sum().backward()
    assert torch.isfinite(v.grad).all()


def test_minimal_rotation_antiparallel_fallback():
    flip_about_y = torch.diag(torch.tensor([-1.0, 1.0, -1.0], dtype=torch.float64))
    exact = sk.minimal_rotation_from_z(torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64))
    torch.testing.assert_close(exact, flip_about_y)
    # Approached by a pure flexion it is continuous with the fallback; any approach stays a
    # proper rotation with bounded entries.
    for eps in (1e-3, 1e-6, 1e-9):
        flexed = torch.tensor([math.sin(math.pi - eps), 0.0, math.cos(math.pi - eps)])
        torch.testing.assert_close(
            sk.minimal_rotation_from_z(flexed.double()), flip_about_y, atol=2 * eps, rtol=0
        )
        oblique = torch.tensor([eps * 0.6, eps * 0.8, -1.0], dtype=torch.float64)
        r = sk.minimal_rotation_from_z(oblique)
        torch.testing.assert_close(r.T @ r, torch.eye(3, dtype=torch.float64))
        assert torch.linalg.det(r).item() == pytest.approx(1.0)


def test_frames_equivariant_and_features_invariant_under_rigid_motion():
    kp = random_hands(8, seed=5, dtype=torch.float32)
    rng = np.random.default_rng(6)
    r, t = (torch.tensor(a, dtype=torch.float32) for a in random_rigid(rng))
    moved = kp @ r.T + t
    for rule in RULES:
        f0 = sk.skeleton_features(kp, level0_frames=rule)
        f1 = sk.skeleton_features(moved, level0_frames=rule)
        torch.testing.assert_close(f1.local_pose, f0.local_pose, atol=1e-5, rtol=0)
        torch.testing.assert_close(f1.part_lengths, f0.part_lengths, atol=1e-6, rtol=0)
        motion = sk.make_frames(r, t)
        torch.testing.assert_close(f1.bone_frames, motion @ f0.bone_frames, atol=1e-5, rtol=0)


# --- angles with known answers ------------------------------------------------------------
def test_flat_hand_spreads_and_zero_arch():
    kp = torch.tensor(template())
    f = sk.skeleton_features(kp)
    torch.testing.assert_close(f.spread, torch.tensor(PALMAR_ANGLES[:-1] - PALMAR_ANGLES[1:]))
    torch.testing.assert_close(f.arch, torch.zeros(3, dtype=torch.float64))
    # Right hand, thumb -> pinky ordering: the palm normals point out of the palm (-z).
    torch.testing.assert_close(f.palm_normals, torch.tensor(PALM_NORMAL).expand(4, 3))
    # The thumb's finger is bent 10 deg in the palm plane towards the pinky: abduction +10 deg.
    assert f.joint_angles[0, 0, 0].item() == pytest.approx(math.radians(10.0), abs=1e-12)
    torch.testing.assert_close(f.joint_angles[1:], torch.zeros(4, 3, 2, dtype=torch.float64))


def test_known_arch_reads_back():
    # Tilt the pinky (its palmar bone and finger) about the ring palmar bone by 0.3 rad: the
    # plane (ring, pinky) turns by 0.3 about their shared bone; spreads do not change.
    kp = template()
    ring_axis = kp[FINGER_KEYPOINTS[3, 0]] - kp[0]
    kp = rotate_about(kp, FINGER_KEYPOINTS[4], kp[0], ring_axis, 0.3)
    r, t = random_rigid(np.random.default_rng(7))
    f = sk.skeleton_features(torch.tensor(kp @ r.T + t))
    torch.testing.assert_close(f.arch, torch.tensor([0.0, 0.0, 0.3], dtype=torch.float64))
    expected = torch.tensor(PALMAR_ANGLES[:-1] - PALMAR_ANGLES[1:])
    torch.testing.assert_close(f.spread, expected)


def test_flexion_sign_is_towards_the_palm():
    kp = template()
    f = sk.skeleton_features(torch.tensor(kp))
    y = f.bone_frames[PALMAR_BONES[1] - 1, :3, 1].numpy()
    bent = rotate_about(kp, FINGER_KEYPOINTS[1, 1:], kp[5], y, 0.4)
    assert bent[8, 2] < 0  # index tip moved to the palm side (-z)
    g = sk.skeleton_features(torch.tensor(bent))
    torch.testing.assert_close(g.joint_angles[1, 0], torch.tensor([0.0, 0.4], dtype=torch.float64))
    # ... and the analytic pose generator agrees: flexion / abduction of the first joints.
    flex, abd = np.zeros((5, 3)), np.zeros((5, 3))
    flex[1:, 0], abd[1:, 0] = [0.3, 0.7, -0.2, 1.1], [0.1, -0.15, 0.2, 0.05]
    h = sk.skeleton_features(torch.tensor(pose_hand(flex, abd)))
    torch.testing.assert_close(h.joint_angles[1:, 0, 1], torch.tensor(flex[1:, 0]))
    torch.testing.assert_close(h.joint_angles[1:, 0, 0], torch.tensor(abd[1:, 0]))


@pytest.mark.parametrize("rule", RULES)
@pytest.mark.parametrize(("finger", "level"), JOINTS)
def test_known_flexion_and_abduction_read_back(rule, finger, level):
    kp = random_hands(6, seed=8 + finger, dtype=torch.float32)
    f0 = sk.skeleton_features(kp, level0_frames=rule)
    pb = parent_bone(finger, level) - 1
    joint = FINGER_KEYPOINTS[finger, level]
    distal = FINGER_KEYPOINTS[finger, level + 1 :]
    delta_f, delta_a = 0.2, 0.15
    flexed, abducted = kp.numpy().astype(np.float64), kp.numpy().astype(np.float64)
    for b in range(len(kp)):
        rp = f0.bone_frames[b, pb, :3, :3].double().numpy()
        a0, fl0 = f0.joint_angles[b, finger, level].double().numpy()
        flexed[b] = rotate_about(flexed[b], distal, flexed[b, joint], rp[:, 1], delta_f)
        # Abduction axis: the parent's x turned by the current flexion about the parent's y.
        ax = rp @ np.array([math.cos(fl0), 0.0, -math.sin(fl0)])
        abducted[b] = rotate_about(abducted[b], distal, abducted[b, joint], ax, delta_a)
    ff = sk.skeleton_features(torch.tensor(flexed, dtype=torch.float32), level0_frames=rule)
    fa = sk.skeleton_features(torch.tensor(abducted, dtype=torch.float32), level0_frames=rule)
    before = f0.joint_angles[:, finger, level]
    torch.testing.assert_close(
        ff.joint_angles[:, finger, level], before + torch.tensor([0.0, delta_f]), atol=1e-4, rtol=0
    )
    torch.testing.assert_close(
        fa.joint_angles[:, finger, level], before + torch.tensor([delta_a, 0.0]), atol=1e-4, rtol=0
    )


# --- gradients ----------------------------------------------------------------------------
@pytest.mark.parametrize("rule", RULES)
def test_gradcheck(rule):
    kp = random_hands(3, seed=9).requires_grad_(True)

    def fn(x):
        f = sk.skeleton_features(x, level0_frames=rule)
        return torch.cat(
            [
                f.local_pose[:, sk.POSE_MASK].flatten(),
                f.part_lengths[:, sk.LENGTH_MASK].flatten(),
                f.bone_frames[..., :3, :].flatten(),
            ]
        )

    assert torch.autograd.gradcheck(fn, (kp,), eps=1e-6, atol=1e-5, fast_mode=True)

    # Full Jacobian of θ on one hand.
    def pose(x):
        return sk.skeleton_features(x, level0_frames=rule).local_pose[:, sk.POSE_MASK]

    one = kp[:1].detach().clone().requires_grad_(True)
    assert torch.autograd.gradcheck(pose, (one,), eps=1e-6, atol=1e-5)


def test_gradients_finite_and_reach_every_keypoint():
    kp = random_hands(4, seed=10, dtype=torch.float32).requires_grad_(True)
    f = sk.skeleton_features(kp)
    w = torch.randn(f.local_pose.shape, generator=torch.Generator().manual_seed(0))
    (w * f.local_pose).sum().backward()
    assert torch.isfinite(kp.grad).all()
    assert (kp.grad.norm(dim=-1) > 0).all()  # every keypoint of every hand moves θ


# --- degenerate input ---------------------------------------------------------------------
def test_wrong_shape_and_type():
    with pytest.raises(ValueError, match=r"expected shape \(B, 21, 3\).*got shape \(4, 20, 3\)"):
        sk.skeleton_features(torch.zeros(4, 20, 3))
    with pytest.raises(ValueError, match=r"got shape \(21,\)"):
        sk.validate_keypoints(torch.zeros(21))
    with pytest.raises(ValueError, match=r"got shape \(2, 21, 2\)"):
        sk.skeleton_features(torch.zeros(2, 21, 2), validate=False)
    with pytest.raises(TypeError, match="expected a torch.Tensor, got ndarray"):
        sk.validate_keypoints(template())
    with pytest.raises(TypeError, match="floating-point"):
        sk.validate_keypoints(torch.zeros(1, 21, 3, dtype=torch.long))
    with pytest.raises(ValueError, match="level0_frames must be one of"):
        sk.skeleton_features(random_hands(1), level0_frames="twist")
    with pytest.raises(ValueError, match=r"is_left: expected a bool or a \(3,\) tensor"):
        sk.skeleton_features(random_hands(3), is_left=torch.tensor([True, False]))


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite(bad):
    kp = random_hands(4)
    kp[2, 7, 1] = bad
    kp[2, 9, 0] = bad
    kp[3, 0, 2] = bad
    msg = r"hand: sample 2 has non-finite .* keypoints \[7 \(index_dip\), 9 \(middle_mcp\)\]"
    with pytest.raises(ValueError, match=msg + r".*2 samples affected: 2, 3"):
        sk.validate_keypoints(kp, name="hand")


def test_zero_length_bone():
    kp = random_hands(3)
    kp[1, 6] = kp[1, 5]
    with pytest.raises(
        ValueError, match=r"sample 1: zero-length bone 6 \(index_mcp -> index_pip, keypoints 5 -> 6"
    ):
        sk.skeleton_features(kp)


def test_collinear_palmar_bones():
    kp = random_hands(4)
    kp[3, 9] = kp[3, 0] + 0.9 * (kp[3, 5] - kp[3, 0])  # middle MCP on the index palmar bone
    with pytest.raises(
        ValueError,
        match=r"sample 3: adjacent palmar bones 5 and 9 are collinear \(bone 5 \(wrist -> ",
    ):
        sk.skeleton_features(kp)


def test_folded_back_finger():
    kp = random_hands(2)
    kp[0, 8] = kp[0, 7] - 0.5 * (kp[0, 7] - kp[0, 6])  # index tip folded back onto the DIP bone
    with pytest.raises(ValueError, match=r"sample 0: bone 8 .* folds back onto its parent bone 7"):
        sk.skeleton_features(kp)


def test_level0_parallel_to_reference_normal():
    flex = np.zeros((5, 3))
    flex[1, 0] = math.pi / 2  # index MCP at exactly 90 deg: the bone lies along n1
    kp = torch.tensor(np.stack([template(), pose_hand(flex, np.zeros((5, 3)))]))
    with pytest.raises(ValueError, match=r"sample 1: level-0 index bone 6 .* parallel"):
        sk.skeleton_features(kp)
    f = sk.skeleton_features(kp, level0_frames="propagate")  # smooth under propagation
    assert f.joint_angles[1, 1, 0, 1].item() == pytest.approx(math.pi / 2)


def test_propagated_level0_frame_is_continuous_through_90_degrees():
    frames = {}
    for rule in RULES:
        xs = []
        for deg in (89.0, 91.0):
            flex = np.zeros((5, 3))
            flex[1, 0] = math.radians(deg)
            f = sk.skeleton_features(
                torch.tensor(pose_hand(flex, np.zeros((5, 3)))), level0_frames=rule
            )
            xs.append(f.bone_frames[5, :3, 0])
        frames[rule] = xs
    x89, x91 = frames["propagate"]
    assert torch.linalg.norm(x91 - x89) < 0.05  # turned by 2 deg only
    x89, x91 = frames["reference"]
    assert torch.linalg.norm(x91 - x89) > 1.9  # the reference rule flips x by 180 deg


def test_unchecked_degenerate_input_stays_finite():
    kp = random_hands(4)
    kp[0, 6] = kp[0, 5]  # zero-length bone
    kp[1, 9] = kp[1, 0] + 0.9 * (kp[1, 5] - kp[1, 0])  # collinear palmar bones
    kp[2, 8] = kp[2, 7] - 0.5 * (kp[2, 7] - kp[2, 6])  # folded back
    flex = np.zeros((5, 3))
    flex[1, 0] = math.pi / 2
    kp[3] = torch.tensor(pose_hand(flex, np.zeros((5, 3))))  # level-0 along its reference
    kp.requires_grad_(True)
    f = sk.skeleton_features(kp, validate=False)
    for field in ("bone_frames", "local_pose", "part_lengths", "palm_normals"):
        assert torch.isfinite(getattr(f, field)).all(), field
    rot_ = f.bone_frames[1:, :, :3, :3].detach()  # no zero-length bone there: still rotations
    torch.testing.assert_close(rot_.transpose(-1, -2) @ rot_, torch.eye(3).double().expand_as(rot_))


def test_validation_keeps_autograd():
    kp = random_hands(2).requires_grad_(True)
    sk.validate_keypoints(kp)
    f = sk.skeleton_features(kp)
    assert f.local_pose.requires_grad
    f.local_pose.sum().backward()
    assert torch.isfinite(kp.grad).all()


# --- mirroring and helpers ----------------------------------------------------------------
def test_left_hand_features_equal_the_right_hand():
    right = random_hands(4, seed=11)
    left = sk.mirror_keypoints(right)
    torch.testing.assert_close(sk.mirror_keypoints(left), right, atol=0, rtol=0)
    fr = sk.skeleton_features(right)
    fl = sk.skeleton_features(left, is_left=True)
    for name in ("local_pose", "part_lengths", "bone_frames", "part_frames", "palm_normals"):
        torch.testing.assert_close(getattr(fl, name), getattr(fr, name))
    # A mixed batch with per-sample flags.
    mixed = torch.where(torch.tensor([True, False, True, False])[:, None, None], left, right)
    fm = sk.skeleton_features(mixed, is_left=torch.tensor([True, False, True, False]))
    torch.testing.assert_close(fm.local_pose, fr.local_pose)
    # Mirrored frames map bone-local points back onto the left hand's own keypoints.
    back = sk.mirror_frames(fl.bone_frames)
    assert torch.allclose(torch.linalg.det(back[..., :3, :3]), torch.ones(4, 20).double())
    half = 0.5 * fl.bone_lengths
    tip = torch.stack([torch.zeros_like(half), torch.zeros_like(half), half], -1)[..., None, :]
    torch.testing.assert_close(sk.transform_points(back, tip)[..., 0, :], left[:, BONE_END])


def test_invert_and_transform_round_trip():
    frames = sk.skeleton_features(random_hands(3, seed=12)).bone_frames
    eye = torch.eye(4, dtype=torch.float64).expand_as(frames)
    torch.testing.assert_close(sk.invert_frames(frames) @ frames, eye)
    torch.testing.assert_close(frames @ sk.invert_frames(frames), eye)
    pts = torch.randn(3, 20, 7, 3, dtype=torch.float64)
    there = sk.transform_points(frames, pts)
    torch.testing.assert_close(sk.transform_points(sk.invert_frames(frames), there), pts)
    homo = torch.cat([pts, torch.ones_like(pts[..., :1])], -1)
    torch.testing.assert_close(there, (homo @ frames.transpose(-1, -2))[..., :3])


def test_angle_between_known_values():
    u = torch.tensor([[1.0, 0, 0], [1.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0]], dtype=torch.float64)
    v = torch.tensor([[0.0, 3, 0], [1.0, 1, 0], [-1.0, 0, 0], [5.0, 0, 0]], dtype=torch.float64)
    expected = torch.tensor([math.pi / 2, math.pi / 4, math.pi, 0.0], dtype=torch.float64)
    torch.testing.assert_close(sk.angle_between(u, v), expected)


def test_parse_is_left_keeps_scalars_scalar():
    assert parse_is_left(True, 3) is True
    assert parse_is_left(np.bool_(False), 3) is False
    assert parse_is_left(torch.tensor(True), 3) is True
    flags = parse_is_left([True, False, True], 3)
    assert flags.dtype == torch.bool and flags.tolist() == [True, False, True]
