"""A MANO-format linear model fitted to the world's true hands, as MANO was fitted to scans.

Topology: the welded WebXR template (V = 1,159, F = 2,314); the model's vertex i corresponds to
vertex i of every true (refined) hand. Skinning weights are the template's folded WebXR weights
(kept fixed, as MANO's artist-initialised weights would be before refinement). Fitted:

* ``J_regressor`` (16, V), sparse: per joint, non-negative weights over its 24 nearest template
  vertices, summing to one, by NNLS against the true rest joints of the fitting identities;
* ``shapedirs`` (V, 3, S): PCA of the identities' rest shapes, each direction scaled by its
  standard deviation so that betas are ~N(0, 1) (MANO's convention); ``v_template`` = the mean;
* ``posedirs`` (V, 3, 135): ridge least squares of the unposed residuals (true posed vertices
  pulled back through the model's LBS with the true pose) on MANO's pose feature (R_k - I),
  k = 1..15, flattened row-major;
* ``hands_components`` (45, 45) / ``hands_mean`` (45,): PCA of the fitted registrations' hand
  poses (rows are components, as in MANO_RIGHT.pkl);
* ``tip_vertex_ids`` (5,): per finger (thumb -> pinky), the vertex of its distal part that lies
  furthest along the distal bone (an extension key that real MANO files lack).

Shapes: N samples, V model vertices, S shape components, P = 16 parts.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.optimize import nnls
from scipy.spatial.transform import Rotation

from phrit.conventions import BONE_PART, BONE_START, FINGER_KEYPOINTS, MANO_PARENTS, NUM_PARTS
from phrit.geometry.transforms import lbs_transforms


def fit_joint_regressor(
    template_vertices: np.ndarray, rest_vertices: np.ndarray, rest_joints: np.ndarray, k: int = 24
) -> sp.csc_matrix:
    """Sparse (16, V) regressor from rest vertices (N, V, 3) to rest joints (N, 16, 3)."""
    n, num_v, _ = rest_vertices.shape
    template_joints = rest_joints.mean(0)
    rows, cols, vals = [], [], []
    for j in range(len(template_joints)):
        cand = np.argsort(np.linalg.norm(template_vertices - template_joints[j], axis=1))[:k]
        A = rest_vertices[:, cand, :].transpose(0, 2, 1).reshape(n * 3, k)  # (3N, k)
        b = rest_joints[:, j, :].reshape(n * 3)
        scale = 1e2 * np.sqrt(n)  # the sum-to-one row, weighted to hold (nearly) exactly
        w, _ = nnls(np.vstack([A, scale * np.ones((1, k))]), np.concatenate([b, [scale]]))
        w /= w.sum()
        keep = w > 1e-8
        rows += [j] * int(keep.sum())
        cols += cand[keep].tolist()
        vals += w[keep].tolist()
    return sp.csc_matrix((vals, (rows, cols)), shape=(len(template_joints), num_v))


def fit_shape_space(rest_vertices: np.ndarray, num_betas: int) -> tuple[np.ndarray, np.ndarray]:
    """PCA of (N, V, 3) rest shapes -> (v_template (V, 3), shapedirs (V, 3, S)).

    Directions beyond the data's rank (N - 1 < S) are zero.
    """
    n, num_v, _ = rest_vertices.shape
    mean = rest_vertices.mean(0)
    X = (rest_vertices - mean).reshape(n, -1)
    _, s, vt = np.linalg.svd(X, full_matrices=False)
    std = s / np.sqrt(max(n - 1, 1))
    dirs = np.zeros((num_v * 3, num_betas))
    m = min(num_betas, len(s))
    dirs[:, :m] = (vt[:m] * std[:m, None]).T
    return mean, dirs.reshape(num_v, 3, num_betas)


def project_betas(
    rest_vertices: np.ndarray, v_template: np.ndarray, shapedirs: np.ndarray
) -> np.ndarray:
    """Least-squares betas (N, S) of rest shapes (N, V, 3) in the shape space."""
    D = shapedirs.reshape(-1, shapedirs.shape[-1])
    X = (rest_vertices - v_template).reshape(len(rest_vertices), -1)
    return np.linalg.lstsq(D, X.T, rcond=None)[0].T


def pose_feature(mano_pose: np.ndarray) -> np.ndarray:
    """(N, 48) axis-angles -> (N, 135) MANO pose feature (R_k - I), k = 1..15, row-major."""
    R = (
        Rotation.from_rotvec(mano_pose.reshape(-1, 3))
        .as_matrix()
        .reshape(len(mano_pose), NUM_PARTS, 3, 3)
    )
    return (R[:, 1:] - np.eye(3)).reshape(len(mano_pose), -1)


def fit_pose_correctives(
    posed_vertices: np.ndarray,
    shaped_vertices: np.ndarray,
    joints: np.ndarray,
    mano_pose: np.ndarray,
    transl: np.ndarray,
    weights: np.ndarray,
    ridge: float = 1e-3,
) -> np.ndarray:
    """Ridge least-squares posedirs (V, 3, 135).

    Args:
        posed_vertices: (N, V, 3) true posed vertices; shaped_vertices: (N, V, 3) the model's
            v_shaped for each sample's betas; joints: (N, 16, 3) J_regressor @ v_shaped;
            mano_pose: (N, 48); transl: (N, 3); weights: (V, 16).
    """
    A = lbs_transforms(joints, mano_pose, MANO_PARENTS)  # (N, 16, 4, 4)
    T = np.einsum("vk,nkij->nvij", weights, A)  # (N, V, 4, 4)
    Rinv = np.linalg.inv(T[..., :3, :3])
    unposed = np.einsum("nvij,nvj->nvi", Rinv, posed_vertices - transl[:, None] - T[..., :3, 3])
    residual = (unposed - shaped_vertices).reshape(len(posed_vertices), -1)  # (N, 3V)
    F = pose_feature(mano_pose)  # (N, 135)
    P = np.linalg.solve(F.T @ F + ridge * len(F) * np.eye(F.shape[1]), F.T @ residual)  # (135, 3V)
    return P.T.reshape(-1, 3, F.shape[1])


def fit_pose_space(hand_poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """PCA of (N, 45) hand poses -> (hands_components (45, 45) rows = components, hands_mean)."""
    mean = hand_poses.mean(0)
    _, _, vt = np.linalg.svd(hand_poses - mean, full_matrices=True)
    comps = np.zeros((45, 45))
    comps[: len(vt)] = vt
    return comps, mean


def tip_vertex_ids(
    template_vertices: np.ndarray, weights: np.ndarray, keypoints: np.ndarray
) -> np.ndarray:
    """(5,) the fingertip vertices, thumb -> pinky (see module docstring)."""
    ids = []
    for f in range(5):
        tip = FINGER_KEYPOINTS[f, -1]
        part = BONE_PART[tip - 1]
        d = keypoints[tip] - keypoints[BONE_START[tip - 1]]
        d /= np.linalg.norm(d)
        cand = np.flatnonzero(weights.argmax(1) == part)
        ids.append(int(cand[np.argmax(template_vertices[cand] @ d)]))
    return np.array(ids)


def kintree_table() -> np.ndarray:
    """MANO's (2, 16) kintree table (root parent stored as 2**32 - 1, as in MANO_RIGHT.pkl)."""
    parents = MANO_PARENTS.astype(np.int64).copy()
    parents[0] = 2**32 - 1
    return np.stack([parents, np.arange(NUM_PARTS)])


__all__ = [
    "fit_joint_regressor",
    "fit_shape_space",
    "project_betas",
    "pose_feature",
    "fit_pose_correctives",
    "fit_pose_space",
    "tip_vertex_ids",
    "kintree_table",
]
