"""Rotations and the kinematic chain (phrit.geometry.transforms): known answers, numpy ==
torch."""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from phrit.conventions import MANO_PARENTS
from phrit.geometry.transforms import (
    axis_angle_to_matrix,
    kinematic_chain,
    lbs_transforms,
    matrix_to_axis_angle,
    mirror_axis_angle,
    skinning_transforms,
)
from tests.helpers import rotation_about_axis


def test_chain_of_a_bent_arm():
    # root at the origin, elbow at x = 1, wrist at x = 2; the elbow turns 90° about z
    parents = [-1, 0, 1]
    joints = np.array([[[0.0, 0, 0], [1, 0, 0], [2, 0, 0]]])
    rot = np.stack([np.eye(3), Rotation.from_rotvec([0, 0, np.pi / 2]).as_matrix(), np.eye(3)])
    g_rot, g_t = kinematic_chain(rot[None], joints, parents)
    np.testing.assert_allclose(g_t[0], [[0, 0, 0], [1, 0, 0], [1, 1, 0]], atol=1e-15)
    np.testing.assert_allclose(g_rot[0, 2], rot[1], atol=1e-15)
    # A_k maps rest points near joint k rigidly: the rest wrist lands on the posed wrist
    a_t = skinning_transforms(g_rot, g_t, joints)
    np.testing.assert_allclose(g_rot[0, 2] @ joints[0, 2] + a_t[0, 2], [1, 1, 0], atol=1e-15)


def test_numpy_and_torch_chains_agree_and_lbs_transforms_is_homogeneous():
    rng = np.random.default_rng(0)
    joints = rng.normal(size=(4, 16, 3)) * 0.05
    pose = rng.normal(size=(4, 48)) * 0.5
    a = lbs_transforms(joints, pose, MANO_PARENTS)
    rot = axis_angle_to_matrix(torch.as_tensor(pose).reshape(4, 16, 3))
    g_rot, g_t = kinematic_chain(rot, torch.as_tensor(joints), MANO_PARENTS)
    a_t = skinning_transforms(g_rot, g_t, torch.as_tensor(joints))
    np.testing.assert_allclose(a[:, :, :3, :3], g_rot.numpy(), atol=1e-14)
    np.testing.assert_allclose(a[:, :, :3, 3], a_t.numpy(), atol=1e-14)
    np.testing.assert_array_equal(a[:, :, 3], np.broadcast_to([0, 0, 0, 1.0], (4, 16, 4)))
    # composed homogeneous matrices: G_k = G_parent [R_k | J_k - J_parent]
    r = Rotation.from_rotvec(pose.reshape(-1, 3)).as_matrix().reshape(4, 16, 3, 3)
    g = np.zeros((4, 16, 4, 4))
    g[..., 3, 3] = 1
    for k in range(16):
        local = np.zeros((4, 4, 4))
        local[:, :3, :3], local[:, 3, 3] = r[:, k], 1
        p = MANO_PARENTS[k]
        local[:, :3, 3] = joints[:, k] - (joints[:, p] if p >= 0 else 0)
        g[:, k] = local if p < 0 else g[:, p] @ local
    np.testing.assert_allclose(
        a[..., :3, 3],
        g[..., :3, 3] - np.einsum("nkij,nkj->nki", g[..., :3, :3], joints),
        atol=1e-15,
    )


# --- rotations ----------------------------------------------------------------------------
def test_rodrigues_matches_closed_form_and_round_trips():
    angles = [1e-9, 1e-4, 0.3, 1.0, 2.5, 3.1]
    axes = np.random.default_rng(1).normal(size=(len(angles), 3))
    rotvecs = [a * ax / np.linalg.norm(ax) for a, ax in zip(angles, axes, strict=True)]
    r = torch.tensor(np.array(rotvecs))
    mats = axis_angle_to_matrix(r)
    for m, a, ax in zip(mats, angles, axes, strict=True):
        np.testing.assert_allclose(m.numpy(), rotation_about_axis(ax, a), atol=1e-14)
    np.testing.assert_allclose(axis_angle_to_matrix(torch.zeros(3)).numpy(), np.eye(3))
    np.testing.assert_allclose(matrix_to_axis_angle(mats).numpy(), np.array(rotvecs), atol=1e-9)


def test_matrix_to_axis_angle_near_pi():
    r = torch.tensor([[np.pi - 1e-7, 0.0, 0.0], [0.0, 0.0, np.pi], [2.0, -1.0, 1.5]])
    r = r.double()
    back = axis_angle_to_matrix(matrix_to_axis_angle(axis_angle_to_matrix(r)))
    np.testing.assert_allclose(back.numpy(), axis_angle_to_matrix(r).numpy(), atol=1e-9)


def test_rodrigues_gradient_at_zero_is_skew_basis():
    r = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    jac = torch.autograd.functional.jacobian(axis_angle_to_matrix, r)  # (3, 3, 3)
    assert torch.isfinite(jac).all()
    # dR/dr_x at 0 = [e_x]x
    expected = torch.tensor([[0.0, 0, 0], [0, 0, -1], [0, 1, 0]], dtype=torch.float64)
    torch.testing.assert_close(jac[..., 0], expected)


def test_mirror_axis_angle_conjugates_by_mirror():
    r = torch.tensor([[0.3, -1.2, 0.7]], dtype=torch.float64)
    m = torch.diag(torch.tensor([-1.0, 1.0, 1.0], dtype=torch.float64))
    torch.testing.assert_close(
        m @ axis_angle_to_matrix(r)[0] @ m, axis_angle_to_matrix(mirror_axis_angle(r))[0]
    )
