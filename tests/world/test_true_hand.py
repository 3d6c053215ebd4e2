import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from phrit.world.poses import DEG, local_rotations, sample_local_poses
from phrit.world.template import load_webxr_hand
from phrit.world.true_hand import (
    IdentityRanges,
    TrueHandModel,
    dual_quaternion_skinning,
    sample_identities,
)


@pytest.fixture(scope="module")
def model():
    return TrueHandModel(load_webxr_hand(), refine_iterations=1)


def test_dqs_of_one_rigid_transform_is_that_transform():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(50, 3))
    A = np.tile(np.eye(4), (3, 1, 1))
    R = Rotation.random(random_state=1).as_matrix()
    A[:, :3, :3], A[:, :3, 3] = R, [0.1, -0.2, 0.3]
    w = rng.dirichlet(np.ones(3), size=50)
    np.testing.assert_allclose(dual_quaternion_skinning(v, w, A), v @ R.T + A[0, :3, 3], atol=1e-12)


def test_zero_pose_is_rest_and_hands_stay_closed(model):
    rng = np.random.default_rng(0)
    ident = sample_identities(2, rng, IdentityRanges())
    for i, lp in zip(ident, sample_local_poses(2, rng), strict=True):
        v, kp = model.shape(i)
        v0, kp0, _ = model.pose(v, kp, np.zeros((16, 2)), np.zeros(3), np.zeros(3))
        np.testing.assert_allclose(v0, v, atol=1e-12)
        np.testing.assert_allclose(kp0, kp, atol=1e-12)
        posed, _, _ = model.pose(v, kp, lp, np.zeros(3), np.zeros(3))
        assert trimesh.Trimesh(posed, model.faces, process=False).is_watertight


def test_flexing_a_joint_bends_the_bone_by_that_angle(model):
    v, kp = model.shape(sample_identities(1, np.random.default_rng(1), IdentityRanges())[0])
    lp = np.zeros((16, 2))
    lp[2, 0] = 60 * DEG  # index2: the PIP joint
    _, pk, _ = model.pose(v, kp, lp, np.zeros(3), np.zeros(3))
    before = kp[7] - kp[6]
    after = pk[7] - pk[6]
    axis = model.template.part_rotations[2][:, 0]  # the joint's X axis (flexion is about -X)

    def flat(u):
        return u - (u @ axis) * axis

    b, a = flat(before), flat(after)
    angle = np.arctan2(np.linalg.norm(np.cross(b, a)), b @ a)
    assert angle == pytest.approx(60 * DEG, abs=1e-9)
    assert np.cross(b, a) @ axis < 0  # a rotation about -X
    assert np.linalg.norm(after) == pytest.approx(np.linalg.norm(before), rel=1e-12)
    # flexion moves the fingertip towards the palm (-Y of the joint frame)
    palmar = -model.template.part_rotations[2][:, 1]
    assert (pk[8] - kp[8]) @ palmar > 0


def test_global_rotation_and_translation_are_rigid(model):
    v, kp = model.shape(sample_identities(1, np.random.default_rng(2), IdentityRanges())[0])
    lp = sample_local_poses(1, np.random.default_rng(3))[0]
    go, tr = np.array([0.3, -1.0, 0.5]), np.array([0.1, 0.2, -0.3])
    a, ka, _ = model.pose(v, kp, lp, np.zeros(3), np.zeros(3))
    b, kb, mano = model.pose(v, kp, lp, go, tr)
    R = Rotation.from_rotvec(go).as_matrix()
    np.testing.assert_allclose(b, (a - kp[0]) @ R.T + kp[0] + tr, atol=1e-10)
    np.testing.assert_allclose(mano[:3], go, atol=1e-12)


def test_identity_changes_bone_lengths_as_sampled(model):
    ident = sample_identities(1, np.random.default_rng(4), IdentityRanges())[0]
    ident.scale, ident.palm_width, ident.palm_thickness = 1.0, 1.0, 1.0
    _, kp = model.shape(ident)
    t = model.template.keypoints
    for bone in (2, 6, 10, 20):  # finger bones of several fingers (start -> end keypoints)
        start = {2: 1, 6: 5, 10: 9, 20: 19}[bone]
        got = np.linalg.norm(kp[bone] - kp[start]) / np.linalg.norm(t[bone] - t[start])
        assert got == pytest.approx(ident.bone_scale[bone - 1], rel=1e-9)


def test_local_rotation_flexes_about_minus_x():
    R = local_rotations(np.array([[0.4, 0.0]]))[0]
    np.testing.assert_allclose(R, Rotation.from_rotvec([-0.4, 0, 0]).as_matrix(), atol=1e-12)


def test_sampled_poses_are_in_anatomical_ranges():
    lp = sample_local_poses(500, np.random.default_rng(0))
    assert np.all(lp[:, 0] == 0)
    assert lp[:, 1:, 0].max() <= 100 * DEG + 1e-9 and lp[:, 1:, 0].min() >= -15 * DEG - 1e-9
    assert np.abs(lp[:, 1:, 1]).max() < 45 * DEG
    # synergy: index and middle closures are strongly correlated
    assert np.corrcoef(lp[:, 2, 0], lp[:, 5, 0])[0, 1] > 0.6


def test_the_palm_arch_flexes_the_little_ray_with_its_mcp(model):
    import dataclasses

    v, kp = model.shape(sample_identities(1, np.random.default_rng(5), IdentityRanges())[0])
    lp = np.zeros((16, 2))
    lp[7, 0] = 90 * DEG  # pinky1: the little finger's MCP, fully flexed
    _, pk, mano = model.pose(v, kp, lp, np.zeros(3), np.zeros(3))
    palmar = -model.template.part_rotations[0][:, 1]
    cmc = kp[0] + 0.15 * (kp[17] - kp[0])
    moved = pk[17] - kp[17]
    # the MCP turns 30 degrees about an axis through the metacarpal base, palmar
    assert moved @ palmar > 0
    axis = model.template.part_rotations[7][:, 0]
    arm = (kp[17] - cmc) - ((kp[17] - cmc) @ axis) * axis  # off the rotation axis
    assert np.linalg.norm(moved) == pytest.approx(2 * np.sin(15 * DEG) * np.linalg.norm(arm))
    # the MANO-format pose folds the arch into the MCP joint: 90 + 30 degrees about one axis
    assert np.linalg.norm(mano[21:24]) == pytest.approx(120 * DEG, abs=1e-9)
    flat = dataclasses.replace(
        model, tissue=dataclasses.replace(model.tissue, arch_ring_deg=0.0, arch_pinky_deg=0.0)
    )
    _, pk0, mano0 = flat.pose(v, kp, lp, np.zeros(3), np.zeros(3))
    np.testing.assert_allclose(pk0[17], kp[17], atol=1e-12)
    assert np.linalg.norm(mano0[21:24]) == pytest.approx(90 * DEG, abs=1e-9)
