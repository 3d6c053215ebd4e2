"""Tests of the MANO-format LBS layer (phrit.mano.layer), on a small synthetic MANO-format
model with hand-like structure (16 joints along MANO's kinematic tree)."""

from __future__ import annotations

import sys
import types
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from phrit.conventions import MANO21_TO_OPENPOSE
from phrit.mano import (
    ManoLayer,
    axis_angle_to_matrix,
    mirror_axis_angle,
)
from tests.helpers import NUM_BETAS, make_model, rand_params, rotation_about_axis


def mirror_x(x: torch.Tensor) -> torch.Tensor:
    return x * x.new_tensor([-1.0, 1.0, 1.0])


def reference_lbs(model, pose, betas, trans):
    """MANO's LBS written out independently, per joint, with 4x4 matrices (numpy, one hand):
    pose (48,) full axis-angle, betas (S,), trans (3,) -> vertices (V, 3), joints (16, 3)."""
    v_shaped = model.v_template + model.shapedirs @ betas
    joints = model.J_regressor @ v_shaped
    rots = Rotation.from_rotvec(pose.reshape(16, 3)).as_matrix()
    v_posed = v_shaped + model.posedirs @ (rots[1:] - np.eye(3)).ravel()
    parents = model.kintree_table[0]
    world = []
    for i in range(16):
        local = np.eye(4)
        local[:3, :3] = rots[i]
        local[:3, 3] = joints[i] - (joints[parents[i]] if i else 0.0)
        world.append(world[parents[i]] @ local if i else local)
    skin = []
    for i in range(16):
        rel = world[i].copy()
        rel[:3, 3] -= world[i][:3, :3] @ joints[i]
        skin.append(rel)
    blend = np.einsum("vk,kab->vab", model.weights, np.asarray(skin))
    verts = np.einsum("vab,vb->va", blend, np.c_[v_posed, np.ones(len(v_posed))])[:, :3]
    return verts + trans, np.asarray([w[:3, 3] for w in world]) + trans


# --- the layer ----------------------------------------------------------------------------
def test_zero_params_give_template_and_regressed_joints(model):
    layer = ManoLayer(model, flat_hand_mean=True, dtype=torch.float64)
    out = layer(betas=torch.zeros(2, NUM_BETAS))
    assert out.vertices.shape == (2, model.v_template.shape[0], 3)
    assert out.joints.shape == (2, 16, 3) and out.keypoints.shape == (2, 21, 3)
    # exact up to round-off (the skinning weights sum to 1 only to machine precision)
    np.testing.assert_allclose(out.vertices[0].numpy(), model.v_template, rtol=0, atol=1e-16)
    np.testing.assert_allclose(
        out.joints[1].numpy(), model.J_regressor @ model.v_template, atol=1e-15
    )
    # keypoints: joints + tip vertices in OpenPose order
    mano21 = np.concatenate(
        [model.J_regressor @ model.v_template, model.v_template[model.tip_vertex_ids]]
    )
    np.testing.assert_allclose(out.keypoints[0].numpy(), mano21[MANO21_TO_OPENPOSE], atol=1e-15)
    np.testing.assert_allclose(out.full_pose.numpy(), 0.0)


def test_matches_independent_reference_lbs(model, layer64):
    p = rand_params(2, 19, scale=0.6)
    out = layer64(**p)
    for i in range(2):
        verts, joints = reference_lbs(
            model, out.full_pose[i].numpy(), p["betas"][i].numpy(), p["transl"][i].numpy()
        )
        np.testing.assert_allclose(out.vertices[i].numpy(), verts, atol=1e-14, rtol=0)
        np.testing.assert_allclose(out.joints[i].numpy(), joints, atol=1e-14, rtol=0)


def test_not_flat_hand_mean_zero_hand_pose_is_mean_pose(model, layer64):
    out = layer64(hand_pose=torch.zeros(1, 45))
    np.testing.assert_allclose(out.full_pose[0, 3:].numpy(), model.hands_mean)
    flat = ManoLayer(model, flat_hand_mean=True, dtype=torch.float64)
    ref = flat(pose=out.full_pose)
    torch.testing.assert_close(ref.vertices, out.vertices, rtol=0, atol=1e-15)
    assert not torch.allclose(out.vertices, flat().vertices)


def test_global_rotation_turns_about_root(model):
    layer = ManoLayer(model, flat_hand_mean=True, dtype=torch.float64)
    axis_angle = np.array([0.4, -1.1, 0.8])
    rot = rotation_about_axis(axis_angle, np.linalg.norm(axis_angle))
    transl = np.array([[0.01, -0.2, 0.05]])
    out = layer(global_orient=axis_angle[None], transl=transl)
    v = model.v_template
    j0 = (model.J_regressor @ v)[0]
    expected = (v - j0) @ rot.T + j0 + transl
    np.testing.assert_allclose(out.vertices[0].numpy(), expected, atol=1e-14)
    joints = model.J_regressor @ v
    np.testing.assert_allclose(
        out.joints[0].numpy(), (joints - j0) @ rot.T + j0 + transl, atol=1e-14
    )


def test_single_joint_rotation_moves_its_subtree_rigidly(model):
    """Rotating index1 (joint 1) by R at zero posedirs moves the index joints 2, 3 by
    R about joint 1 and leaves every other joint where it was."""
    m = SimpleNamespace(**vars(model))
    m.posedirs = np.zeros_like(model.posedirs)
    layer = ManoLayer(m, flat_hand_mean=True, dtype=torch.float64)
    pose = torch.zeros(1, 48, dtype=torch.float64)
    pose[0, 3:6] = torch.tensor([0.2, 0.1, 1.0])
    out = layer(pose=pose)
    rot = axis_angle_to_matrix(pose[0, 3:6]).numpy()
    j = model.J_regressor @ model.v_template
    expected = j.copy()
    expected[2:4] = (j[2:4] - j[1]) @ rot.T + j[1]
    np.testing.assert_allclose(out.joints[0].numpy(), expected, atol=1e-14)


def test_betas_act_linearly(layer64):
    g = torch.Generator().manual_seed(3)
    b1, b2 = torch.randn(2, 1, NUM_BETAS, generator=g, dtype=torch.float64)
    # flat_hand_mean=False: "zero pose" is the zero full pose.
    zero = torch.zeros(1, 48, dtype=torch.float64)
    v0 = layer64(pose=zero).vertices
    v1 = layer64(pose=zero, betas=b1).vertices
    v2 = layer64(pose=zero, betas=b2).vertices
    v12 = layer64(pose=zero, betas=b1 + b2).vertices
    torch.testing.assert_close(v12 - v0, (v1 - v0) + (v2 - v0), rtol=0, atol=1e-15)
    assert (v1 - v0).abs().max() > 1e-4
    # fewer betas than S are zero-padded
    padded = torch.cat([b1[:, :4], torch.zeros(1, 6, dtype=torch.float64)], 1)
    torch.testing.assert_close(layer64(betas=b1[:, :4]).vertices, layer64(betas=padded).vertices)


def test_pca_path_equals_axis_angle_path(model):
    comps = torch.as_tensor(model.hands_components)
    coeffs = torch.randn(3, 6, generator=torch.Generator().manual_seed(4), dtype=torch.float64)
    p = rand_params(3, 5)
    for flat in (False, True):
        pca = ManoLayer(
            model, use_pca=True, num_pca_comps=6, flat_hand_mean=flat, dtype=torch.float64
        )
        aa = ManoLayer(model, use_pca=False, flat_hand_mean=flat, dtype=torch.float64)
        out_pca = pca(p["global_orient"], coeffs, p["betas"], p["transl"])
        out_aa = aa(p["global_orient"], coeffs @ comps[:6], p["betas"], p["transl"])
        torch.testing.assert_close(out_pca.vertices, out_aa.vertices, rtol=0, atol=1e-14)
        mean = 0.0 if flat else torch.as_tensor(model.hands_mean)
        torch.testing.assert_close(out_pca.full_pose[:, 3:], coeffs @ comps[:6] + mean)


def test_batched_equals_per_sample(layer64):
    p = rand_params(4, 6)
    out = layer64(**p)
    for i in range(4):
        one = layer64(**{k: v[i : i + 1] for k, v in p.items()})
        torch.testing.assert_close(one.vertices[0], out.vertices[i], rtol=0, atol=1e-15)


def test_left_is_exact_mirror_of_right(model, layer64):
    p = rand_params(3, 7)
    right = layer64(**p)
    left = layer64(
        global_orient=mirror_axis_angle(p["global_orient"]),
        hand_pose=mirror_axis_angle(p["hand_pose"]),
        betas=p["betas"],
        transl=mirror_x(p["transl"]),
        is_left=True,
    )
    for a, b in (
        (left.vertices, right.vertices),
        (left.joints, right.joints),
        (left.keypoints, right.keypoints),
    ):
        torch.testing.assert_close(a, mirror_x(b), rtol=0, atol=1e-15)
    torch.testing.assert_close(left.full_pose, mirror_axis_angle(right.full_pose))
    # the full-pose form and a per-sample mask agree with it
    left48 = layer64(
        pose=left.full_pose, betas=p["betas"], transl=mirror_x(p["transl"]), is_left=True
    )
    torch.testing.assert_close(left48.vertices, left.vertices, rtol=0, atol=1e-15)
    mixed = layer64(
        pose=torch.cat([right.full_pose[:1], left.full_pose[1:]]),
        betas=p["betas"],
        transl=torch.cat([p["transl"][:1], mirror_x(p["transl"][1:])]),
        is_left=torch.tensor([False, True, True]),
    )
    torch.testing.assert_close(mixed.vertices[0], right.vertices[0], rtol=0, atol=1e-15)
    torch.testing.assert_close(mixed.vertices[1:], left.vertices[1:], rtol=0, atol=1e-15)
    # PCA coefficients are shared between the hands
    pca = ManoLayer(model, use_pca=True, num_pca_comps=8, dtype=torch.float64)
    c = torch.randn(3, 8, generator=torch.Generator().manual_seed(8), dtype=torch.float64)
    r = pca(p["global_orient"], c, p["betas"])
    lft = pca(mirror_axis_angle(p["global_orient"]), c, p["betas"], is_left=True)
    torch.testing.assert_close(lft.vertices, mirror_x(r.vertices), rtol=0, atol=1e-15)


def test_left_faces_keep_orientation(layer64):
    """Mirroring reverses orientation; the flipped winding restores it: the signed volume of
    the left mesh with faces(is_left=True) equals the right mesh's."""
    right = layer64(**rand_params(1, 9))
    v_r = right.vertices[0]
    v_l = mirror_x(v_r)

    def signed_volume(v, f):
        a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
        return (a * torch.cross(b, c, dim=-1)).sum() / 6.0

    f_r, f_l = layer64.faces(False), layer64.faces(True)
    torch.testing.assert_close(f_l, f_r[:, [0, 2, 1]])
    vol = signed_volume(v_r, f_r)
    assert abs(float(vol)) > 1e-9
    torch.testing.assert_close(signed_volume(v_l, f_l), vol)
    torch.testing.assert_close(signed_volume(v_l, f_r), -vol)


@pytest.mark.parametrize("at_zero", [True, False])
def test_gradients_finite_and_nonzero(model, at_zero):
    layer = ManoLayer(model, flat_hand_mean=True)
    p = {k: v.float() for k, v in rand_params(2, 10).items()}
    if at_zero:
        p = {k: torch.zeros_like(v) for k, v in p.items()}
    for v in p.values():
        v.requires_grad_(True)
    out = layer(**p)
    target = torch.randn_like(out.vertices)  # a generic loss, non-zero gradient everywhere
    ((out.vertices * target).sum() + (out.keypoints**2).sum()).backward()
    for name, v in p.items():
        assert torch.isfinite(v.grad).all(), name
        assert (v.grad.abs().sum(1) > 0).all(), name


def test_float64_end_to_end_and_buffers(model, layer64):
    out = layer64(**rand_params(2, 11, dtype=torch.float32))  # inputs cast to the layer dtype
    assert out.vertices.dtype == torch.float64 and out.full_pose.dtype == torch.float64
    names = dict(layer64.named_buffers())
    assert {"v_template", "shapedirs", "posedirs", "J_regressor", "weights"} <= set(names)
    assert all(b.dtype == torch.float64 for k, b in names.items() if b.is_floating_point())
    assert layer64.num_betas == NUM_BETAS and layer64.num_vertices == model.v_template.shape[0]


def test_registration_pose_reproduces_v_float64(model, layer64):
    """A registration written from the layer (pose = full pose, betas, trans, v) is reproduced
    from its own pose/betas/trans to 1e-6 m by any layer on the same model (whatever its
    flat_hand_mean / use_pca), also from numpy 1-D arrays."""
    p = rand_params(3, 12, scale=0.5)
    out = layer64(**p)
    regs = [
        {
            "pose": out.full_pose[i].numpy(),
            "betas": p["betas"][i].numpy(),
            "trans": p["transl"][i].numpy(),
            "v": out.vertices[i].numpy(),
            "J_transformed": out.joints[i].numpy(),
        }
        for i in range(3)
    ]
    flat = ManoLayer(model, flat_hand_mean=True, dtype=torch.float64)
    pca = ManoLayer(model, use_pca=True, dtype=torch.float64)
    for lay in (layer64, flat, pca):
        for reg in regs:
            rec = lay.forward_registration(reg)
            assert np.abs(rec.vertices[0].numpy() - reg["v"]).max() < 1e-6
            assert np.abs(rec.joints[0].numpy() - reg["J_transformed"]).max() < 1e-6
    batched = {k: np.stack([r[k] for r in regs]) for k in ("pose", "betas", "trans")}
    np.testing.assert_allclose(
        flat.forward_registration(batched).vertices.numpy(), out.vertices.numpy(), atol=1e-12
    )


def test_full_pose_helper(model, layer64):
    p = rand_params(2, 13)
    full = layer64.full_pose(p["global_orient"], p["hand_pose"])
    torch.testing.assert_close(full[:, 3:], p["hand_pose"] + torch.as_tensor(model.hands_mean))
    torch.testing.assert_close(full[:, :3], p["global_orient"])
    left = layer64.full_pose(
        mirror_axis_angle(p["global_orient"]), mirror_axis_angle(p["hand_pose"]), is_left=True
    )
    torch.testing.assert_close(left, mirror_axis_angle(full))


@pytest.mark.filterwarnings("ignore:`torch.jit.script` is deprecated:DeprecationWarning")
def test_analytic_jacobian_matches_autograd(layer64):
    p = rand_params(2, 17, scale=0.5)
    pose = layer64.full_pose(p["global_orient"], p["hand_pose"])
    pose[1, 9:12] = 0.0  # a joint at exactly zero rotation
    pose[0, 15:18] = 1e-3 * pose[0, 15:18]  # and one in the small-angle series
    x = torch.cat([pose, p["transl"], p["betas"]], 1)
    nv = layer64.num_vertices
    for is_left in (False, True):
        out, jv, jj = layer64.jacobian(pose, p["betas"], p["transl"], is_left=is_left)
        assert jv.shape == (2, nv, 3, 61) and jj.shape == (2, 16, 3, 61)

        def f(x, is_left=is_left):
            o = layer64(pose=x[:, :48], transl=x[:, 48:51], betas=x[:, 51:], is_left=is_left)
            return torch.cat([o.vertices.flatten(1), o.joints.flatten(1)], 1)

        full = torch.autograd.functional.jacobian(f, x, vectorize=True, strategy="forward-mode")
        ref = torch.stack([full[i, :, i] for i in range(2)])
        torch.testing.assert_close(jv.reshape(2, 3 * nv, 61), ref[:, : 3 * nv], atol=1e-13, rtol=0)
        torch.testing.assert_close(jj.reshape(2, 48, 61), ref[:, 3 * nv :], atol=1e-13, rtol=0)
        torch.testing.assert_close(out.vertices, f(x)[:, : 3 * nv].reshape(2, nv, 3))


# --- errors -------------------------------------------------------------------------------
def test_wrong_shapes_batch_and_nan_name_the_argument(layer64):
    with pytest.raises(ValueError, match=r"global_orient: expected shape \(B, 3\)"):
        layer64(global_orient=torch.zeros(2, 4))
    with pytest.raises(ValueError, match=r"hand_pose: expected shape \(B, 45\)"):
        layer64(hand_pose=torch.zeros(2, 6))
    with pytest.raises(ValueError, match=r"hand_pose: expected shape"):
        layer64(hand_pose=torch.zeros(45))
    with pytest.raises(ValueError, match=r"betas: expected shape \(B, 1\.\.10\)"):
        layer64(betas=torch.zeros(1, 11))
    with pytest.raises(ValueError, match=r"pose: expected shape \(B, 48\)"):
        layer64(pose=torch.zeros(1, 45))
    with pytest.raises(ValueError, match="pose: give either"):
        layer64(global_orient=torch.zeros(1, 3), pose=torch.zeros(1, 48))
    with pytest.raises(ValueError, match="batch size mismatch: global_orient has B=2, betas has"):
        layer64(global_orient=torch.zeros(2, 3), betas=torch.zeros(3, 10))
    bad = torch.zeros(3, 3)
    bad[2, 1] = float("nan")
    with pytest.raises(ValueError, match="transl: NaN or inf at sample index 2"):
        layer64(transl=bad)
    with pytest.raises(ValueError, match="is_left: expected a bool"):
        layer64(transl=torch.zeros(2, 3), is_left=torch.tensor([True]))


def test_bad_models_are_rejected(model, tmp_path):
    no_tips = make_model(with_tips=False)
    with pytest.raises(ValueError, match="no tip_vertex_ids"):
        ManoLayer(no_tips)
    ManoLayer(no_tips, tip_vertex_ids=model.tip_vertex_ids)  # an explicit override works
    bad = SimpleNamespace(**vars(model))
    bad.weights = model.weights[:, :15]
    with pytest.raises(ValueError, match=r"model.weights: expected shape \(\d+, 16\)"):
        ManoLayer(bad)
    bad = SimpleNamespace(**vars(model))
    bad.kintree_table = model.kintree_table.copy()
    bad.kintree_table[0, 3] = 0
    with pytest.raises(ValueError, match="kintree_table: parents"):
        ManoLayer(bad)
    bad = SimpleNamespace(**vars(model))
    del bad.posedirs
    with pytest.raises(ValueError, match="no attribute 'posedirs'"):
        ManoLayer(bad)
    with pytest.raises(ValueError, match="num_pca_comps: expected 1..45"):
        ManoLayer(model, use_pca=True, num_pca_comps=46)
    with pytest.raises(ValueError, match="dtype"):
        ManoLayer(model, dtype=torch.float16)
    missing = tmp_path / "MANO_RIGHT.pkl"
    with pytest.raises(FileNotFoundError, match="MANO_RIGHT.pkl"):
        ManoLayer(missing)


def test_path_goes_through_load_mano_model(model, tmp_path, monkeypatch):
    path = tmp_path / "model.pkl"
    path.write_bytes(b"stub")
    seen = []

    def load_mano_model(p):
        seen.append(p)
        return model

    fake = types.ModuleType("phrit.formats.mano_model")
    fake.load_mano_model = load_mano_model
    monkeypatch.setitem(sys.modules, "phrit.formats.mano_model", fake)
    layer = ManoLayer(str(path), dtype=torch.float64)
    assert seen == [path]
    np.testing.assert_array_equal(layer.v_template.numpy(), model.v_template)


# --- joint frames (the bone transformations of NASA / HALO) --------------------------------
def test_joint_frames_are_rigid_and_sit_on_the_posed_joints(model, layer64):
    p = rand_params(3, seed=5)
    out = layer64(**p)
    frames = layer64.joint_frames(out.full_pose, p["betas"], p["transl"])
    assert frames.shape == (3, 16, 4, 4)
    rot = frames[..., :3, :3]
    eye = torch.eye(3, dtype=torch.float64).expand_as(rot)
    assert torch.allclose(rot @ rot.transpose(-1, -2), eye, atol=1e-12)
    assert torch.allclose(torch.linalg.det(rot), torch.ones(3, 16, dtype=torch.float64))
    assert torch.allclose(frames[..., :3, 3], out.joints, atol=1e-12)
    assert torch.equal(frames[..., 3, :], torch.tensor([0, 0, 0, 1.0]).double().expand(3, 16, 4))


def test_joint_frames_of_one_rotated_joint_rotate_its_subtree(model):
    """Rotating index1 (joint 1) by R gives joints 1-3 the rotation R, every other joint I, and
    frame 1 maps the rest neighbourhood of J_1 onto the posed one."""
    layer = ManoLayer(model, flat_hand_mean=True, dtype=torch.float64)
    pose = torch.zeros(1, 48, dtype=torch.float64)
    pose[0, 3:6] = torch.tensor([0.2, 0.1, 1.0])
    frames = layer.joint_frames(pose)[0]
    rot = axis_angle_to_matrix(pose[0, 3:6])
    for k in range(16):
        want = rot if k in (1, 2, 3) else torch.eye(3, dtype=torch.float64)
        assert torch.allclose(frames[k, :3, :3], want, atol=1e-14), k
    j = torch.as_tensor(model.J_regressor @ model.v_template)
    # joint 2 in joint 1's frame: rest offset J_2 - J_1, mapped by frame 1 onto the posed J_2
    posed_j2 = frames[1, :3, :3] @ (j[2] - j[1]) + frames[1, :3, 3]
    assert torch.allclose(posed_j2, frames[2, :3, 3], atol=1e-14)


def test_mano_layer_flags(tiny_world):
    mano = ManoLayer(tiny_world / "mano" / "MANO_RIGHT.pkl")
    transl = torch.zeros(2, 3)
    want = mano(transl=transl, is_left=torch.tensor([False, True])).vertices
    assert torch.equal(mano(transl=transl, is_left=[0, 1]).vertices, want)
    for bad in ("false", None, 2, [True]):
        with pytest.raises(ValueError, match="is_left"):
            mano(transl=transl, is_left=bad)
