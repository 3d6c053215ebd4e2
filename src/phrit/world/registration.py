"""Registrations fitted as real ones are: to the scan's surface, from perturbed landmarks.

MANO's registrations were fitted to scans, not to a ground truth with known correspondence. The
world does the same for its scans:

1. **Landmarks**: the true 16 joints and the 5 fingertips where the model puts them (the
   true surface at the model's tip vertices: an annotator clicks the fingertip on the scan),
   plus isotropic Gaussian noise of ``landmark_std`` metres (a few mm: the spread of manually
   clicked or detected hand landmarks, e.g. ~3-5 mm for 3D hand keypoint annotation,
   Zimmermann et al. 2019, FreiHAND). The model in the prior's mean pose is aligned rigidly
   to the palm landmarks (Kabsch), then ``landmark_iters`` Levenberg-Marquardt iterations fit
   pose, shape and translation to all 21 under the priors below (the objective without its
   surface terms); the landmarks stay in the objective with ``landmark_weight``.
   (:func:`phrit.mano.fit_to_keypoints` from the flat mean pose left the fingers twisted by
   ~10 mm on the world's hands: 21 points do not fix a finger's twist, the prior does.)
2. **Point-to-surface ICP**: ``rounds`` times, each of ``num_points`` scan points is paired
   with its closest point on the model's surface (a face and barycentric coordinates, exact,
   :func:`phrit.benchmarks.metrics.closest_points_on_mesh`), and each model vertex with its nearest
   scan point, kept only within ``trim`` metres (a model vertex over a hole or past the wrist cut
   has no partner); then at most ``iters`` Levenberg-Marquardt iterations on

   ``mean_n d(s_n, p_n)² + model_weight · mean_kept d(v_i, q_i)²`` (mm²), where
   ``d(a, b)² = (n · (a - b))² + tangential |a - b|²`` (point-to-plane, which converges
   in few rounds, steadied by a little point-to-point),
   ``+ landmark_weight · mean_k |k_k - l_k|²`` (mm²)
   ``+ pose_prior (θ_hand - μ)ᵀ Σ⁻¹ (θ_hand - μ) + betas_prior |β|²``

   with the pairs fixed (``s_n`` the model surface point of scan point ``p_n``, ``n`` that
   model face's normal; ``q_i`` the nearest scan point of vertex ``i``, ``n`` the normal the
   scanner estimated there), using the layer's analytic Jacobian
   (:meth:`phrit.mano.ManoLayer.jacobian`). The pose prior is a Gaussian (μ, Σ) of the hand
   poses the model was fitted on (as SMPLify-style registrations use a prior learned from
   the model's poses): it pins the finger twist that a near-cylindrical surface leaves free.

Shapes: B scans, N points per scan used in the fit, V model vertices, P = 48 + 3 + S.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import scipy.sparse as sp
import torch
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from phrit.conventions import MM_PER_M
from phrit.geometry.closest import closest_points_on_mesh
from phrit.mano import ManoLayer
from phrit.world.model_template import barycentric
from phrit.world.progress import Progress


@dataclass(frozen=True)
class RegistrationConfig:
    """See the module docstring."""

    landmark_std: float = 0.005
    rounds: int = 6
    iters: int = 4
    num_points: int = 2000
    trim: float = 0.005
    model_weight: float = 0.5
    tangential: float = 0.1
    landmark_weight: float = 0.01
    landmark_iters: int = 20
    pose_prior: float = 0.003
    betas_prior: float = 0.03
    batch: int = 8


def _pairs(scan_pts, tree, scan_v, scan_n, verts, faces, trim):
    """One sample's pairs: scan point -> model surface as a sparse barycentric (N, V) operator
    and that model face's normal (N, 3); model vertex -> its nearest scan point (V, 3), that
    point's normal (V, 3), and whether it lies within ``trim`` (V,)."""
    _, cp, fid = closest_points_on_mesh(scan_pts, verts, faces)
    corners = faces[fid]
    bary = barycentric(cp, verts[corners])
    rows = np.repeat(np.arange(len(scan_pts)), 3)
    W = sp.csr_matrix((bary.ravel(), (rows, corners.ravel())), shape=(len(scan_pts), len(verts)))
    tri = verts[corners]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-12)
    d, nn = tree.query(verts)
    return W, fn, scan_v[nn], scan_n[nn], d < trim


def _surface_residuals(v, pts, pair, cfg, J=None):
    """Stacked residuals (R,) (mm) with their weights (R,) and, given the vertex Jacobian J
    (V, 3, P), their Jacobian (R, P): point-to-plane plus ``tangential`` x point-to-point, for
    scan point -> model surface (mean over points) and kept model vertex -> scan point
    (``model_weight``, mean over the kept vertices)."""
    W, fn, q, qn, kept = pair
    mm = MM_PER_M
    ds = (W @ v - pts) * mm  # (N, 3)
    dm = (v - q) * mm  # (V, 3)
    k = kept.astype(float)
    ws = 1.0 / len(pts)
    wm = cfg.model_weight * k / max(k.sum(), 1.0)
    r = np.concatenate([(ds * fn).sum(1), ds.ravel(), (dm * qn).sum(1), dm.ravel()])
    w = np.concatenate(
        [
            np.full(len(pts), ws),
            np.full(ds.size, cfg.tangential * ws),
            wm,
            cfg.tangential * np.repeat(wm, 3),
        ]
    )
    if J is None:
        return r, w, None
    Js = np.stack([W @ J[:, c, :] for c in range(3)], 1) * mm  # (N, 3, P)
    Jm = J * mm
    Jr = np.concatenate(
        [
            np.einsum("nc,ncp->np", fn, Js),
            Js.reshape(-1, J.shape[-1]),
            np.einsum("vc,vcp->vp", qn, Jm),
            Jm.reshape(-1, J.shape[-1]),
        ]
    )
    return r, w, Jr


def _lm(layer, x, pairs, pts, landmarks, cfg, prior_pose):
    """``cfg.iters`` Levenberg-Marquardt iterations with the pairs fixed; returns the new x.

    x (B, P) = [pose (48), transl (3), betas (S)], the column order of the layer's Jacobian;
    ``pairs`` None: the landmarks and the priors alone.
    """
    npose, S = 48, layer.num_betas
    nb = len(x)
    mm2 = MM_PER_M**2
    w_l = (cfg.landmark_weight if pairs is not None else 1.0) * mm2 / 21.0
    mu, precision = prior_pose
    P = np.zeros((x.shape[1], x.shape[1]))
    P[3:npose, 3:npose] = cfg.pose_prior * precision
    P[npose + 3 :, npose + 3 :] = cfg.betas_prior * np.eye(x.shape[1] - npose - 3)
    target = np.concatenate([np.zeros(3), mu, np.zeros(x.shape[1] - npose)])

    def forward(x, jac=False):
        t = torch.as_tensor(x)
        args = (t[:, :npose], t[:, npose + 3 : npose + 3 + S], t[:, npose : npose + 3])
        if jac:
            out, jv, jj = layer.jacobian(*args)
            return out, jv.numpy(), jj.numpy()
        return layer(pose=args[0], betas=args[1], transl=args[2]), None, None

    def cost(x):
        out = forward(x)[0]
        v, kp = out.vertices.numpy(), out.keypoints.numpy()
        c = w_l * ((kp - landmarks) ** 2).sum((1, 2))
        for b, pair in enumerate(pairs or []):
            r, w, _ = _surface_residuals(v[b], pts[b], pair, cfg)
            c[b] += (w * r**2).sum()
        d = x - target
        return c + np.einsum("bi,ij,bj->b", d, P, d)

    lam = np.full(nb, 1e-3)
    c = cost(x)
    tips = layer.tip_vertex_ids.cpu().numpy()
    order = layer.keypoint_order.cpu().numpy()
    for _ in range(cfg.iters):
        out, jv, jj = forward(x, jac=True)  # jv (B, V, 3, P), jj (B, 16, 3, P)
        v, kp = out.vertices.numpy(), out.keypoints.numpy()
        step = np.zeros_like(x)
        for b in range(nb):
            J = jv[b]  # (V, 3, P)
            jk = np.concatenate([jj[b], J[tips]], 0)[order].reshape(-1, x.shape[1])  # (63, P)
            h = w_l * jk.T @ jk + P
            g = w_l * jk.T @ (kp[b] - landmarks[b]).ravel() + P @ (x[b] - target)
            if pairs is not None:
                r, w, Jr = _surface_residuals(v[b], pts[b], pairs[b], cfg, J)
                h += (Jr * w[:, None]).T @ Jr
                g += Jr.T @ (w * r)
            d = np.maximum(np.diag(h), 1e-9)
            step[b] = -np.linalg.solve(h + np.diag(lam[b] * d), g)
        c_new = cost(x + step)
        accept = c_new < c
        x = np.where(accept[:, None], x + step, x)
        c = np.where(accept, c_new, c)
        lam = np.where(accept, lam / 3.0, lam * 4.0)
    return x


PALM_KEYPOINTS = [0, 1, 5, 9, 13, 17]  # wrist, thumb CMC, the four MCPs (OpenPose order)


def rigid_init(layer: ManoLayer, landmarks: np.ndarray, hand_pose: np.ndarray) -> np.ndarray:
    """(B, P) parameters: the hand in ``hand_pose`` (45,) with zero betas, rotated and moved
    so that its palm keypoints best match ``landmarks`` (B, 21, 3) (least squares, Kabsch)."""
    nb, S = len(landmarks), layer.num_betas
    x = np.zeros((nb, 51 + S))
    x[:, 3:48] = hand_pose
    t = torch.as_tensor(x)
    with torch.no_grad():
        out = layer(pose=t[:, :48], betas=t[:, 51:], transl=t[:, 48:51])
    kp, root = out.keypoints.numpy(), out.joints[:, 0].numpy()
    for b in range(nb):
        src, dst = kp[b, PALM_KEYPOINTS], landmarks[b, PALM_KEYPOINTS]
        ms, mt = src.mean(0), dst.mean(0)
        rot = Rotation.align_vectors(dst - mt, src - ms)[0]
        x[b, :3] = rot.as_rotvec()
        # R (v - J0) + J0 + t = R (v - ms) + mt
        x[b, 48:51] = mt - root[b] - rot.apply(ms - root[b])
    return x


def register_to_scans(
    layer: ManoLayer,
    scans: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
    landmarks_true: np.ndarray,
    pose_prior: tuple[np.ndarray, np.ndarray],
    rng: np.random.Generator,
    cfg: RegistrationConfig,
    progress: Progress | None = None,
) -> list[dict[str, np.ndarray]]:
    """Register the layer's model to each scan (points (N_b, 3), faces (M_b, 3), normals
    (N_b, 3)), starting from its true landmarks (B, 21, 3) perturbed (module docstring), with
    the Gaussian hand-pose prior ``pose_prior`` = (mean (45,), precision (45, 45)). Returns
    MANO-style registrations (pose, betas, trans, v, J_transformed), float64 numpy.
    ``progress`` advances by each batch's scans."""
    out = []
    faces = layer.faces().numpy()
    for start in range(0, len(scans), cfg.batch):
        chunk = scans[start : start + cfg.batch]
        kp = landmarks_true[start : start + cfg.batch]
        landmarks = kp + rng.normal(0.0, cfg.landmark_std, size=kp.shape)
        x = rigid_init(layer, landmarks, pose_prior[0])
        with torch.no_grad():
            x = _lm(
                layer,
                x,
                None,
                np.zeros((len(chunk), 1, 3)),
                landmarks,
                replace(cfg, iters=cfg.landmark_iters),
                pose_prior,
            )
        pts = np.stack(
            [
                p[rng.choice(len(p), size=cfg.num_points, replace=len(p) < cfg.num_points)]
                for p, _, _ in chunk
            ]
        )
        trees = [cKDTree(p) for p, _, _ in chunk]
        for _ in range(cfg.rounds):
            with torch.no_grad():
                t = torch.as_tensor(x)
                verts = layer(pose=t[:, :48], betas=t[:, 51:], transl=t[:, 48:51]).vertices
            pairs = [
                _pairs(pts[b], trees[b], sv, sn, verts[b].numpy(), faces, cfg.trim)
                for b, (sv, _, sn) in enumerate(chunk)
            ]
            with torch.no_grad():
                x = _lm(layer, x, pairs, pts, landmarks, cfg, pose_prior)
        t = torch.as_tensor(x)
        with torch.no_grad():
            res = layer(pose=t[:, :48], betas=t[:, 51:], transl=t[:, 48:51])
        for i in range(len(chunk)):
            out.append(
                {
                    "pose": x[i, :48].copy(),
                    "betas": x[i, 51:].copy(),
                    "trans": x[i, 48:51].copy(),
                    "v": res.vertices[i].numpy().copy(),
                    "J_transformed": res.joints[i].numpy().copy(),
                }
            )
        if progress is not None:
            progress.advance(len(chunk))
    return out


__all__ = ["RegistrationConfig", "register_to_scans"]
