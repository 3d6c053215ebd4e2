"""Rotations and the kinematic chain (torch, batched; the chain also runs on numpy arrays).

Shape letters: ``...`` any batch shape, ``B`` batch, ``J`` joints.

* **Rodrigues** (:func:`axis_angle_to_matrix`) is ``I + a K + b K²`` with ``K = [r]x``,
  ``a = sin θ / θ``, ``b = 2 sin²(θ/2) / θ²`` and their Taylor series below θ² = 1e-6, so values
  and gradients are exact and finite at θ = 0.
* **Kinematic chain** (:func:`kinematic_chain`, MANO's / SMPL's, smplx ``lbs.py``):
  ``G_k = G_parent(k) · [R_k | J_k - J_parent(k)]``, ``G_0 = [R_0 | J_0]``, with ``R_k`` the
  local rotations and ``J_k`` the rest joints; the skinning transform of joint ``k`` is
  ``A_k = G_k · [I | -J_k]`` (:func:`skinning_transforms`). One implementation serves the
  differentiable MANO layer (torch) and the world's numpy model fitting
  (:func:`lbs_transforms`).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

__all__ = [
    "axis_angle_to_matrix",
    "batch_rodrigues",
    "kinematic_chain",
    "lbs_transforms",
    "matrix_to_axis_angle",
    "mirror_axis_angle",
    "skew",
    "skinning_transforms",
    "so3_left_jacobian",
]

_SMALL_ANGLE2 = 1e-6


def skew(r: Tensor) -> Tensor:
    """(..., 3) -> (..., 3, 3) cross-product matrices [r]x."""
    zero = torch.zeros_like(r[..., 0])
    rx, ry, rz = r.unbind(-1)
    rows = (zero, -rz, ry, rz, zero, -rx, -ry, rx, zero)
    return torch.stack(rows, dim=-1).reshape(*r.shape[:-1], 3, 3)


def axis_angle_to_matrix(rotvec: Tensor) -> Tensor:
    """Rodrigues' formula, batched: axis-angle (..., 3) -> rotation matrices (..., 3, 3).

    ``R = I + a K + b K²``, ``K = [r]x``, ``a = sin θ / θ``, ``b = 2 sin²(θ/2) / θ²`` (no
    cancellation), Taylor series below θ² = 1e-6. Values and gradients are finite at θ = 0,
    where ``dR/dr_i = [e_i]x``.
    """
    theta2 = (rotvec * rotvec).sum(-1)[..., None, None]
    small = theta2 < _SMALL_ANGLE2
    theta2_safe = torch.where(small, torch.ones_like(theta2), theta2)
    theta = theta2_safe.sqrt()
    half = 0.5 * theta
    a = torch.where(small, 1.0 - theta2 / 6.0 + theta2 * theta2 / 120.0, torch.sin(theta) / theta)
    b = torch.where(
        small,
        0.5 - theta2 / 24.0 + theta2 * theta2 / 720.0,
        0.5 * (torch.sin(half) / half) ** 2,
    )
    k = skew(rotvec)
    eye = torch.eye(3, dtype=rotvec.dtype, device=rotvec.device)
    return eye + a * k + b * (k @ k)


def so3_left_jacobian(rotvec: Tensor) -> Tensor:
    """Left Jacobian of SO(3), (..., 3) -> (..., 3, 3): ``R(r + δ) ≈ R([J_l(r) δ]x) R(r)``.

    ``J_l = I + b K + c K²``, ``b = (1 - cos θ) / θ²``, ``c = (θ - sin θ) / θ³`` (Taylor
    series below θ² = 1e-2, where the closed form cancels)."""
    theta2 = (rotvec * rotvec).sum(-1)[..., None, None]
    small = theta2 < 1e-2
    theta2_safe = torch.where(small, torch.ones_like(theta2), theta2)
    theta = theta2_safe.sqrt()
    half = 0.5 * theta
    t2, t4 = theta2, theta2 * theta2
    b = torch.where(
        small, 0.5 - t2 / 24.0 + t4 / 720.0 - t4 * t2 / 40320.0, 0.5 * (torch.sin(half) / half) ** 2
    )
    c = torch.where(
        small,
        1.0 / 6.0 - t2 / 120.0 + t4 / 5040.0 - t4 * t2 / 362880.0,
        (theta - torch.sin(theta)) / (theta2_safe * theta),
    )
    k = skew(rotvec)
    eye = torch.eye(3, dtype=rotvec.dtype, device=rotvec.device)
    return eye + b * k + c * (k @ k)


#: smplx / manopth name for the same function.
batch_rodrigues = axis_angle_to_matrix


def matrix_to_axis_angle(rot: Tensor) -> Tensor:
    """Rotation matrices (..., 3, 3) -> axis-angle (..., 3), angle in [0, π].

    Through the quaternion (Shepperd's method: the best-conditioned of the four candidate
    formulas per matrix), so it is accurate near 0 and near π.
    """
    m = rot
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    # Four candidates of 4*q_i*q (w, x, y, z); pick the one with the largest |q_i|.
    cands = torch.stack(
        [
            torch.stack(
                [1 + m00 + m11 + m22, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0],
                 m[..., 1, 0] - m[..., 0, 1]], -1),
            torch.stack(
                [m[..., 2, 1] - m[..., 1, 2], 1 + m00 - m11 - m22, m[..., 0, 1] + m[..., 1, 0],
                 m[..., 0, 2] + m[..., 2, 0]], -1),
            torch.stack(
                [m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0], 1 - m00 + m11 - m22,
                 m[..., 1, 2] + m[..., 2, 1]], -1),
            torch.stack(
                [m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0],
                 m[..., 1, 2] + m[..., 2, 1], 1 - m00 - m11 + m22], -1),
        ],
        dim=-2,
    )  # fmt: skip
    diag = torch.stack(
        [1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1
    )
    best = diag.argmax(-1)
    q = torch.take_along_dim(cands, best[..., None, None].expand(*best.shape, 1, 4), dim=-2)
    q = q[..., 0, :]
    q = q / q.norm(dim=-1, keepdim=True)
    q = torch.where(q[..., :1] < 0, -q, q)  # w >= 0: angle in [0, pi]
    w, v = q[..., 0], q[..., 1:]
    n = v.norm(dim=-1)
    angle = 2.0 * torch.atan2(n, w)
    small = n < 1e-7
    factor = torch.where(small, 2.0 / w.clamp_min(1e-12), angle / torch.where(small, 1.0, n))
    return v * factor[..., None]


def mirror_axis_angle(rotvec: Tensor) -> Tensor:
    """The x -> -x mirror of rotations: (..., 3k) axis-angle, each (rx, ry, rz) -> (rx, -ry, -rz).

    For ``M = diag(-1, 1, 1)``, ``M R(r) M = R(mirror(r))``.
    """
    shape = rotvec.shape
    sign = rotvec.new_tensor([1.0, -1.0, -1.0])
    return (rotvec.reshape(*shape[:-1], -1, 3) * sign).reshape(shape)


def kinematic_chain(rot, rest_joints, parents) -> tuple:
    """Posed joint frames of a kinematic tree, torch tensors or numpy arrays.

    Args:
        rot: (B, J, 3, 3) local rotations R_k. rest_joints: (B, J, 3) rest joints J_k.
        parents: (J,) parent index of each joint, parents preceding children; joint 0 is the
            root (its entry is ignored).

    Returns:
        ``(g_rot (B, J, 3, 3), g_t (B, J, 3))``: the rotation and translation of
        ``G_k = G_parent(k) · [R_k | J_k - J_parent(k)]``, ``G_0 = [R_0 | J_0]``; ``g_t`` are the
        posed joints. Same array type as ``rot``.
    """
    g_rot, g_t = [rot[:, 0]], [rest_joints[:, 0]]
    for k in range(1, rot.shape[1]):
        p = int(parents[k])
        rel = rest_joints[:, k] - rest_joints[:, p]
        g_rot.append(g_rot[p] @ rot[:, k])
        g_t.append(g_t[p] + (g_rot[p] @ rel[..., None])[..., 0])
    stack = torch.stack if isinstance(rot, Tensor) else np.stack
    return stack(g_rot, 1), stack(g_t, 1)


def skinning_transforms(g_rot, g_t, rest_joints):
    """Translations (B, J, 3) of the skinning transforms ``A_k = G_k · [I | -J_k]`` (their
    rotations are ``g_rot``), from :func:`kinematic_chain`'s output and the rest joints."""
    return g_t - (g_rot @ rest_joints[..., None])[..., 0]


def lbs_transforms(joints: np.ndarray, pose: np.ndarray, parents) -> np.ndarray:
    """Homogeneous skinning transforms (N, J, 4, 4) of numpy rest joints (N, J, 3) and full
    axis-angle poses (N, 3J), float64: rotations by scipy, then :func:`kinematic_chain`."""
    from scipy.spatial.transform import Rotation

    n, nj = joints.shape[:2]
    rot = Rotation.from_rotvec(np.asarray(pose).reshape(-1, 3)).as_matrix().reshape(n, nj, 3, 3)
    g_rot, g_t = kinematic_chain(rot, joints, parents)
    out = np.zeros((n, nj, 4, 4))
    out[:, :, :3, :3] = g_rot
    out[:, :, :3, 3] = skinning_transforms(g_rot, g_t, joints)
    out[:, :, 3, 3] = 1.0
    return out
