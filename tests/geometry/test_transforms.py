"""The kinematic chain (phrit.geometry.transforms): known answers, numpy == torch."""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from phrit.conventions import MANO_PARENTS
from phrit.geometry.transforms import (
    axis_angle_to_matrix,
    kinematic_chain,
    lbs_transforms,
    skinning_transforms,
)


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
    np.testing.assert_allclose(a[..., :3, 3], g[..., :3, 3] - np.einsum(
        "nkij,nkj->nki", g[..., :3, :3], joints), atol=1e-15)  # fmt: skip
