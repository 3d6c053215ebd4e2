"""Evaluation metrics (design §5): Occupancy Networks, FreiHAND and DeepHandMesh definitions.

Pure numpy / scipy. Torch tensors are accepted everywhere and converted (detached, on the CPU,
float64). Inputs are in metres. The low-level functions return metres; the dict-level
evaluators (:func:`skeleton_recon_metrics`, :func:`pointcloud_metrics`,
:func:`image_recon_metrics`) return millimetres, with ``_mm`` in the key names
(:data:`phrit.conventions.MM_PER_M`). Sample counts are arguments with the Occupancy Networks
defaults (100k); randomness comes from an ``rng`` argument (a ``np.random.Generator`` or an int
seed; ``None`` means the fixed seed 0, so that repeated evaluations of a mesh agree).

Shape letters::

    V  vertices of a mesh            F  faces (triangles) of a mesh
    N  query / source points         M  target points
    B  batch (samples)               J  joints / keypoints (or vertices of a shared topology)
    K  thresholds

A *mesh* argument is a ``(vertices (V,3), faces (F,3))`` pair or a ``trimesh.Trimesh``.

Definitions and the choices made where docs/design.md and the paper leave one:

* **Surface samples**: area-weighted uniform points on the triangles, each with the unit normal
  of its face (as Occupancy Networks' ``mesh.sample`` + ``face_normals``), by
  :func:`phrit.geometry.sample_surface`. Faces are oriented counter-clockwise seen from outside.
* **Inside test**: generalised winding number > 1/2 (:func:`phrit.geometry.contains`: tree
  accelerated, exact where the approximation is unsure; closed, outward meshes only). 100k
  points against the ~37k-face hand: ~4 s on 2 cores (scripts/bench_metrics.py).
* **IoU** (:func:`iou`): ``n_points`` uniform points in the joint axis-aligned bounding box of
  both meshes grown on every side by ``padding / 2`` times its longest side (Occupancy Networks
  samples a cube of side ``1 + padding`` around a unit-normalised shape; the estimate of
  ``|A∩B| / |A∪B|`` does not depend on the box as long as it holds both shapes, a tighter box only
  lowers the variance).
* **Chamfer-L1 / normal consistency** (:func:`surface_distance_metrics`): as Occupancy Networks'
  ``eval_pointcloud``: ``n_samples`` surface samples on each mesh, point-to-point nearest
  neighbours by KD-tree; accuracy = mean unsquared distance pred → gt, completeness = gt → pred,
  Chamfer-L1 = ½(accuracy + completeness); normal consistency = ½(mean |n·n_nn| both ways).
  Sampling makes the self-distance of a mesh positive, of the order of the sample spacing
  ``1 / (2 sqrt(n / area))``.
* **V2V** (:func:`v2v`): mean distance from each source point to its nearest target point.
  **V2S** (:func:`v2s`): mean distance from each source point to the nearest point of the
  target *surface*, computed exactly (:func:`phrit.geometry.closest_points_on_mesh`).
* **MPJPE / MPVPE**: mean Euclidean distance over corresponding points; **PA-**: after the
  similarity Procrustes alignment of each sample (:func:`procrustes_align`, FreiHAND's
  ``align_w_scale``: rotation + uniform scale + translation in the least-squares sense; unlike
  FreiHAND's ``scipy.linalg.orthogonal_procrustes`` a reflection is excluded (Umeyama 1991)).
* **F-score** (:func:`f_score`): FreiHAND's ``calculate_fscore``: with nearest-neighbour
  distances in both directions, precision = fraction of predicted points within the threshold
  (strictly less) of a ground-truth point, recall = fraction of ground-truth points within it of
  a predicted point, ``F = 2PR / (P + R)``, 0 when both are 0 or either set is empty. (FreiHAND's
  code names the two the other way round; F is symmetric.) As on the FreiHAND leaderboard, the
  evaluator's ``f_at_5mm`` / ``f_at_15mm`` are computed after Procrustes alignment of the
  vertices; the unaligned ones are reported as ``*_unaligned``. When prediction and ground
  truth do not share a topology, the similarity estimated on the keypoints is applied to the
  predicted vertices (FreiHAND's ``align_by_trafo`` re-centres on the vertex mean and reuses the
  normalised-keypoint scale; we apply the keypoint transform itself).
* **DHM's P_err / M_err** (:func:`dhm_errors`, DeepHandMesh, Moon, Shiratori & Lee, ECCV 2020):
  the 3D joint distance error — mean Euclidean distance between predicted and ground-truth 3D
  joints, no alignment (= MPJPE), over valid joints; and the 3D mesh error — the output mesh and
  the ground-truth 3D reconstruction (a multi-view-stereo scan) do not share a topology, so for
  each vertex of the ground-truth reconstruction the distance to the closest vertex of the
  output mesh is taken and averaged. The official DeepHandMesh repository ships no evaluation
  script; these definitions are our reading of the paper's evaluation section and should be
  checked against it before numbers are compared with published ones
  (``mesh_error_to="surface"`` gives the point-to-surface variant).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree

from phrit.conventions import MM_PER_M
from phrit.geometry.closest import closest_points_on_mesh
from phrit.geometry.sampling import sample_surface
from phrit.geometry.winding import InsideTest, contains_checked
from phrit.util.arrays import as_array as _array
from phrit.util.arrays import as_count as _count
from phrit.util.arrays import as_mesh as _mesh
from phrit.util.arrays import as_mesh_arrays as _mesh_arrays
from phrit.util.arrays import as_points as _points
from phrit.util.arrays import as_positive as _positive
from phrit.util.arrays import as_rng as _rng

__all__ = [
    "iou",
    "surface_distance_metrics",
    "chamfer_l1",
    "normal_consistency",
    "v2v",
    "v2s",
    "mpjpe",
    "mpvpe",
    "procrustes_align",
    "pa_mpjpe",
    "pa_mpvpe",
    "f_score",
    "f_score_batch",
    "dhm_errors",
    "skeleton_recon_metrics",
    "SkeletonReconReference",
    "pointcloud_metrics",
    "image_recon_metrics",
    "correspondence_error",
    "vertex_locations",
]

#: Largest N x M distance block of the brute-force nearest neighbours (F-score batches).
_BRUTE_MAX = 1 << 22


# --------------------------------------------------------------------------------------------
# Input handling
# --------------------------------------------------------------------------------------------
def _batched(x, name: str) -> np.ndarray:
    """(B, J, 3) finite float64; a single (J, 3) sample becomes B = 1."""
    p = _array(x, name)
    if p.ndim == 2:
        p = p[None]
    if p.ndim != 3 or p.shape[2] != 3:
        raise ValueError(f"{name}: expected shape (B, J, 3) or (J, 3), got {p.shape}")
    if p.shape[0] == 0 or p.shape[1] == 0:
        raise ValueError(f"{name}: empty (shape {p.shape})")
    bad = ~np.isfinite(p).all(axis=(1, 2))
    if bad.any():
        raise ValueError(
            f"{name}: non-finite coordinates in samples {np.flatnonzero(bad)[:10].tolist()}"
        )
    return p


def _pair(pred, gt, pred_name: str, gt_name: str) -> tuple[np.ndarray, np.ndarray]:
    p, g = _batched(pred, pred_name), _batched(gt, gt_name)
    if p.shape != g.shape:
        raise ValueError(f"{pred_name} and {gt_name}: shapes differ, {p.shape} vs {g.shape}")
    return p, g


# --------------------------------------------------------------------------------------------
# IoU
# --------------------------------------------------------------------------------------------
def iou(mesh_a, mesh_b, n_points: int = 100_000, padding: float = 0.1, rng=None) -> float:
    """Volumetric IoU |A∩B| / |A∪B| of two closed meshes by uniform points in their padded box."""
    va, fa = _mesh(mesh_a, "mesh_a")
    vb, fb = _mesh(mesh_b, "mesh_b")
    n_points = _count(n_points, "n_points")
    if not np.isfinite(padding) or padding < 0:
        raise ValueError(f"padding: expected a non-negative number, got {padding!r}")
    both = np.concatenate([va, vb])
    lo, hi = both.min(axis=0), both.max(axis=0)
    grow = 0.5 * padding * (hi - lo).max()
    q = _rng(rng).uniform(lo - grow, hi + grow, size=(n_points, 3))
    occ_a = contains_checked(va, fa, q, "mesh_a")
    occ_b = contains_checked(vb, fb, q, "mesh_b")
    union = np.count_nonzero(occ_a | occ_b)
    if union == 0:
        raise ValueError(
            f"iou: none of the n_points={n_points} samples fell inside either mesh; "
            "their volumes are too small for this sample count"
        )
    return float(np.count_nonzero(occ_a & occ_b) / union)


# --------------------------------------------------------------------------------------------
# Chamfer-L1 and normal consistency (Occupancy Networks)
# --------------------------------------------------------------------------------------------
def surface_distance_metrics(pred_mesh, gt_mesh, n_samples: int = 100_000, rng=None) -> dict:
    """Occupancy Networks' point-cloud metrics between two meshes, in metres.

    Returns a dict with ``accuracy`` (pred → gt), ``completeness`` (gt → pred), ``chamfer_l1``
    = ½(accuracy + completeness), ``normals_accuracy``, ``normals_completeness`` and
    ``normal_consistency`` = ½ of their sum. ``n_samples`` surface samples on each mesh, drawn
    from ``rng`` (pred first, then gt).
    """
    vp, fp = _mesh(pred_mesh, "pred_mesh")
    vg, fg = _mesh(gt_mesh, "gt_mesh")
    n = _count(n_samples, "n_samples")
    gen = _rng(rng)
    p_pts, p_nrm = sample_surface(vp, fp, n, gen)
    g_pts, g_nrm = sample_surface(vg, fg, n, gen)
    return _surface_distances(p_pts, p_nrm, g_pts, g_nrm, gt_tree=cKDTree(g_pts))


def _surface_distances(p_pts, p_nrm, g_pts, g_nrm, gt_tree: cKDTree) -> dict:
    """:func:`surface_distance_metrics` of drawn samples (n, 3) and normals; ``gt_tree`` the
    KD-tree of ``g_pts``."""
    d_acc, i_acc = gt_tree.query(p_pts, workers=-1)
    d_cmp, i_cmp = cKDTree(p_pts).query(g_pts, workers=-1)
    n_acc = np.abs(np.einsum("ni,ni->n", p_nrm, g_nrm[i_acc])).mean()
    n_cmp = np.abs(np.einsum("ni,ni->n", g_nrm, p_nrm[i_cmp])).mean()
    acc, cmp_ = float(d_acc.mean()), float(d_cmp.mean())
    return {
        "accuracy": acc,
        "completeness": cmp_,
        "chamfer_l1": 0.5 * (acc + cmp_),
        "normals_accuracy": float(n_acc),
        "normals_completeness": float(n_cmp),
        "normal_consistency": float(0.5 * (n_acc + n_cmp)),
    }


def chamfer_l1(mesh_a, mesh_b, n_samples: int = 100_000, rng=None) -> float:
    """Chamfer-L1 (metres): ½(accuracy + completeness), see :func:`surface_distance_metrics`."""
    return surface_distance_metrics(mesh_a, mesh_b, n_samples, rng)["chamfer_l1"]


def normal_consistency(mesh_a, mesh_b, n_samples: int = 100_000, rng=None) -> float:
    """Normal consistency ½(mean |n·n_nn| both ways), see :func:`surface_distance_metrics`."""
    return surface_distance_metrics(mesh_a, mesh_b, n_samples, rng)["normal_consistency"]


# --------------------------------------------------------------------------------------------
# V2V / V2S
# --------------------------------------------------------------------------------------------
def v2v(src_points, dst_points) -> float:
    """Mean distance (metres) from each src point (N,3) to its nearest dst point (M,3)."""
    src = _points(src_points, "src_points")
    dst = _points(dst_points, "dst_points")
    d, _ = cKDTree(dst).query(src, workers=-1)
    return float(d.mean())


def v2s(src_points, dst_vertices, dst_faces) -> float:
    """Mean distance (metres) from each src point (N,3) to the dst surface (V,3), (F,3); exact."""
    d, _, _ = closest_points_on_mesh(src_points, dst_vertices, dst_faces)
    return float(d.mean())


# --------------------------------------------------------------------------------------------
# Joint / vertex errors, Procrustes, F-score (FreiHAND)
# --------------------------------------------------------------------------------------------
def _valid_mask(valid, shape: tuple[int, int]) -> np.ndarray | None:
    if valid is None:
        return None
    m = _array(valid, "valid", dtype=np.float64)
    if m.ndim == 1 and shape[0] == 1:
        m = m[None]
    if m.shape != shape:
        raise ValueError(f"valid: expected shape {shape}, got {m.shape}")
    m = m > 0.5
    if not m.any():
        raise ValueError("valid: no valid entries")
    return m


def _mean_error(p: np.ndarray, g: np.ndarray, valid, reduction: str):
    err = np.linalg.norm(p - g, axis=2)  # (B, J)
    m = _valid_mask(valid, err.shape)
    if reduction == "mean":
        return float(err.mean() if m is None else err[m].mean())
    if reduction == "none":
        if m is None:
            return err.mean(axis=1)
        cnt = m.sum(axis=1)
        if (cnt == 0).any():
            empty = np.flatnonzero(cnt == 0)[:10].tolist()
            raise ValueError(f"valid: samples {empty} have no valid entry")
        return (err * m).sum(axis=1) / cnt
    raise ValueError(f"reduction: expected 'mean' or 'none', got {reduction!r}")


def mpjpe(pred, gt, valid=None, reduction: str = "mean"):
    """Mean per-joint position error (metres) of pred (B,J,3) vs gt (B,J,3) (or (J,3)).

    ``valid`` (B,J) optionally masks joints out. ``reduction="none"`` gives (B,) per-sample means.
    """
    p, g = _pair(pred, gt, "pred", "gt")
    return _mean_error(p, g, valid, reduction)


def mpvpe(pred, gt, valid=None, reduction: str = "mean"):
    """Mean per-vertex position error (metres) of pred (B,V,3) vs gt (B,V,3), same topology."""
    p, g = _pair(pred, gt, "pred", "gt")
    return _mean_error(p, g, valid, reduction)


def _similarity(p: np.ndarray, g: np.ndarray, pred_name: str, gt_name: str):
    """Least-squares s, R, t with g ≈ s p Rᵀ + t per sample; p, g (B,J,3)."""
    mu_p, mu_g = p.mean(axis=1, keepdims=True), g.mean(axis=1, keepdims=True)
    x, y = p - mu_p, g - mu_g
    var_p = np.einsum("bji,bji->b", x, x)
    var_g = np.einsum("bji,bji->b", y, y)
    for var, name in ((var_p, pred_name), (var_g, gt_name)):
        tiny = var <= 1e-24 * max(1.0, float(var.max()))
        if tiny.any():
            raise ValueError(
                f"{name}: all points coincide in samples {np.flatnonzero(tiny)[:10].tolist()}, "
                "no similarity alignment exists"
            )
    h = np.einsum("bji,bjk->bik", x, y)  # Σ x yᵀ (B,3,3)
    u, sv, vt = np.linalg.svd(h)
    d = np.ones_like(sv)
    d[:, 2] = np.where(np.linalg.det(np.swapaxes(vt, 1, 2) @ np.swapaxes(u, 1, 2)) < 0, -1.0, 1.0)
    rot = np.swapaxes(vt, 1, 2) @ (d[:, :, None] * np.swapaxes(u, 1, 2))  # V D Uᵀ
    scale = (sv * d).sum(axis=1) / var_p
    trans = mu_g[:, 0] - scale[:, None] * np.einsum("bij,bj->bi", rot, mu_p[:, 0])
    return scale, rot, trans


def procrustes_align(pred, gt, return_transform: bool = False):
    """Align pred (B,J,3) onto gt (B,J,3) by a per-sample similarity (FreiHAND ``align_w_scale``).

    Minimises Σ_j |s R p_j + t - g_j|² over rotations R (det +1, no reflection), scales s > 0 and
    translations t (Umeyama 1991). A single (J,3) sample is accepted (B = 1 in the outputs).

    Returns:
        aligned (B,J,3) = s pred Rᵀ + t; with ``return_transform`` also the transform
        (s (B,), R (B,3,3), t (B,3)).
    """
    p, g = _pair(pred, gt, "pred", "gt")
    s, r, t = _similarity(p, g, "pred", "gt")
    aligned = s[:, None, None] * np.einsum("bij,bkj->bki", r, p) + t[:, None]
    return (aligned, (s, r, t)) if return_transform else aligned


def pa_mpjpe(pred, gt, reduction: str = "mean"):
    """MPJPE (metres) after per-sample similarity Procrustes alignment of pred onto gt."""
    return mpjpe(procrustes_align(pred, gt), _batched(gt, "gt"), reduction=reduction)


def pa_mpvpe(pred, gt, reduction: str = "mean"):
    """MPVPE (metres) after per-sample similarity Procrustes alignment of pred onto gt."""
    return mpvpe(procrustes_align(pred, gt), _batched(gt, "gt"), reduction=reduction)


def _fscore_from(d_pred: np.ndarray, d_gt: np.ndarray, th: float) -> tuple[float, float, float]:
    precision = float(np.mean(d_pred < th))
    recall = float(np.mean(d_gt < th))
    f = 2.0 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return f, precision, recall


def f_score(pred_points, gt_points, threshold: float) -> tuple[float, float, float]:
    """FreiHAND's F-score of pred (N,3) vs gt (M,3) at ``threshold`` metres.

    Returns (F, precision, recall): precision = fraction of pred points closer than the
    threshold to gt, recall = fraction of gt points closer than it to pred.
    """
    th = _positive(threshold, "threshold")
    p, g = _points(pred_points, "pred_points"), _points(gt_points, "gt_points")
    d_pred, _ = cKDTree(g).query(p, workers=-1)
    d_gt, _ = cKDTree(p).query(g, workers=-1)
    return _fscore_from(d_pred, d_gt, th)


def _nn_dist_batched(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances (B,N) from each a point (B,N,3) to its nearest b point (B,M,3).

    Chunked brute force over the batch for small sets (FreiHAND's 778 vertices); a KD-tree per
    sample once N x M would not fit a block.
    """
    if a.shape[1] * b.shape[1] > _BRUTE_MAX:
        return np.stack([cKDTree(bb).query(aa, workers=-1)[0] for aa, bb in zip(a, b, strict=True)])
    out = np.empty(a.shape[:2])
    step = max(1, _BRUTE_MAX // (a.shape[1] * b.shape[1]))
    for s in range(0, a.shape[0], step):
        centre = b[s : s + step].mean(axis=1, keepdims=True)  # conditioning of |a|²+|b|²-2ab
        aa, bb = a[s : s + step] - centre, b[s : s + step] - centre
        d2 = (
            np.einsum("bni,bni->bn", aa, aa)[:, :, None]
            + np.einsum("bmi,bmi->bm", bb, bb)[:, None, :]
            - 2.0 * aa @ np.swapaxes(bb, 1, 2)
        )
        out[s : s + step] = np.sqrt(np.maximum(d2.min(axis=2), 0.0))
    return out


def f_score_batch(pred, gt, thresholds) -> np.ndarray:
    """Per-sample F-scores (B,K) of pred (B,N,3) vs gt (B,M,3) at thresholds (K,) metres.

    Vectorised (chunked brute-force nearest neighbours); same definition as :func:`f_score`.
    """
    p, g = _batched(pred, "pred"), _batched(gt, "gt")
    if p.shape[0] != g.shape[0]:
        raise ValueError(f"pred and gt: batch sizes differ, {p.shape[0]} vs {g.shape[0]}")
    th = np.atleast_1d(_array(thresholds, "thresholds"))
    if th.ndim != 1 or th.size == 0 or not np.isfinite(th).all() or (th <= 0).any():
        raise ValueError(f"thresholds: expected positive numbers, got {th.tolist()}")
    d_pred, d_gt = _nn_dist_batched(p, g), _nn_dist_batched(g, p)
    prec = (d_pred[:, :, None] < th).mean(axis=1)  # (B, K)
    rec = (d_gt[:, :, None] < th).mean(axis=1)
    tot = prec + rec
    return np.where(tot > 0, 2.0 * prec * rec / np.where(tot > 0, tot, 1.0), 0.0)


# --------------------------------------------------------------------------------------------
# DeepHandMesh
# --------------------------------------------------------------------------------------------
def _point_sets(x, name: str) -> list[np.ndarray]:
    """A (B,N,3) array or a sequence of (N_b,3) arrays -> list of (N_b,3) arrays."""
    if isinstance(x, (list, tuple)):
        if len(x) == 0:
            raise ValueError(f"{name}: empty sequence")
        return [_points(s, f"{name}[{i}]") for i, s in enumerate(x)]
    return list(_batched(x, name))


def dhm_errors(
    pred_joints,
    gt_joints,
    pred_vertices,
    gt_scan_points,
    *,
    joint_valid=None,
    mesh_error_to: str = "vertex",
    pred_faces=None,
) -> dict:
    """DeepHandMesh's P_err and M_err (metres), see the module docstring.

    Args:
        pred_joints, gt_joints: (B,J,3). joint_valid: optional (B,J) mask.
        pred_vertices: (B,V,3) or a sequence of (V_b,3). gt_scan_points: (B,S,3) or a sequence
            of (S_b,3): the vertices of the ground-truth 3D reconstructions.
        mesh_error_to: "vertex" (DHM: scan vertex → closest output vertex) or "surface"
            (scan vertex → output surface; needs ``pred_faces`` (F,3)).

    Returns:
        {"p_err": mean joint distance, "m_err": mean over samples of the per-sample mesh error}.
    """
    p_err = mpjpe(pred_joints, gt_joints, valid=joint_valid)
    preds = _point_sets(pred_vertices, "pred_vertices")
    scans = _point_sets(gt_scan_points, "gt_scan_points")
    if len(preds) != len(scans):
        raise ValueError(f"pred_vertices and gt_scan_points: {len(preds)} vs {len(scans)} samples")
    if mesh_error_to == "vertex":
        m = [v2v(s, p) for p, s in zip(preds, scans, strict=True)]
    elif mesh_error_to == "surface":
        if pred_faces is None:
            raise ValueError("pred_faces: required when mesh_error_to='surface'")
        m = [v2s(s, p, pred_faces) for p, s in zip(preds, scans, strict=True)]
    else:
        raise ValueError(f"mesh_error_to: expected 'vertex' or 'surface', got {mesh_error_to!r}")
    return {"p_err": p_err, "m_err": float(np.mean(m))}


# --------------------------------------------------------------------------------------------
# Dict-level evaluators (millimetres)
# --------------------------------------------------------------------------------------------
def skeleton_recon_metrics(
    pred_mesh,
    gt_mesh,
    *,
    n_points: int = 100_000,
    n_samples: int = 100_000,
    padding: float = 0.1,
    rng=None,
) -> dict:
    """YT3D / skeleton-driven reconstruction metrics (paper Tab. 1).

    Returns {"iou", "chamfer_l1_mm", "normal_consistency"}; both meshes closed. IoU points are
    drawn from ``rng`` first, then the surface samples.
    """
    gen = _rng(rng)
    iou_value = iou(pred_mesh, gt_mesh, n_points=n_points, padding=padding, rng=gen)
    surf = surface_distance_metrics(pred_mesh, gt_mesh, n_samples=n_samples, rng=gen)
    return {
        "iou": iou_value,
        "chamfer_l1_mm": surf["chamfer_l1"] * MM_PER_M,
        "normal_consistency": surf["normal_consistency"],
    }


class SkeletonReconReference:
    """:func:`skeleton_recon_metrics` against one ground-truth mesh, its half done once.

    Every method of the skeleton-driven benchmark is scored against the same ground truth with
    the same random stream, so what depends on the ground truth alone is shared: its closedness
    check and winding-number hierarchy (:class:`phrit.geometry.winding.InsideTest`), the unit
    uniforms of the IoU points (scaled to each pair's box as ``low + (high - low) u``, which is
    exactly numpy's ``uniform``), its ``n_samples`` surface samples and their KD-tree (the
    sampler draws a fixed count of numbers whatever the mesh, so the ground truth's samples
    come after the same stream position for every prediction). :meth:`score` gives
    :func:`skeleton_recon_metrics` ``(pred, gt, rng=<the same rng>)``, number for number
    (``tests/benchmarks/test_metrics.py``).

    Args: ``gt_mesh`` and ``n_points``, ``n_samples``, ``padding``, ``rng`` as
    :func:`skeleton_recon_metrics` (``rng`` is consumed here, once).
    """

    def __init__(
        self,
        gt_mesh,
        *,
        n_points: int = 100_000,
        n_samples: int = 100_000,
        padding: float = 0.1,
        rng=None,
    ) -> None:
        self.vertices, self.faces = _mesh(gt_mesh, "mesh_b")
        self.n_points = _count(n_points, "n_points")
        self.n_samples = _count(n_samples, "n_samples")
        if not np.isfinite(padding) or padding < 0:
            raise ValueError(f"padding: expected a non-negative number, got {padding!r}")
        self.padding = float(padding)
        gen = _rng(rng)
        self._unit = gen.random((self.n_points, 3))  # iou()'s uniform draw, unscaled
        self._pred_rng = copy.deepcopy(gen)  # where the prediction's surface samples start
        gen.random(3 * self.n_samples)  # sample_surface's n + 2n numbers for the prediction
        self._inside = InsideTest(self.vertices, self.faces, "mesh_b")
        self._samples = sample_surface(self.vertices, self.faces, self.n_samples, gen)
        self._tree = cKDTree(self._samples[0])

    def score(self, pred_mesh) -> dict:
        """{"iou", "chamfer_l1_mm", "normal_consistency"} of ``pred_mesh`` (closed)."""
        vp, fp = _mesh(pred_mesh, "mesh_a")
        vg = self.vertices
        both = np.concatenate([vp, vg])
        lo, hi = both.min(axis=0), both.max(axis=0)
        grow = 0.5 * self.padding * (hi - lo).max()
        low, high = lo - grow, hi + grow
        q = low + (high - low) * self._unit
        occ_a = contains_checked(vp, fp, q, "mesh_a")
        occ_b = self._inside(q)
        union = np.count_nonzero(occ_a | occ_b)
        if union == 0:
            raise ValueError(
                f"iou: none of the n_points={self.n_points} samples fell inside either mesh; "
                "their volumes are too small for this sample count"
            )
        iou_value = float(np.count_nonzero(occ_a & occ_b) / union)
        p_pts, p_nrm = sample_surface(vp, fp, self.n_samples, copy.deepcopy(self._pred_rng))
        surf = _surface_distances(p_pts, p_nrm, *self._samples, gt_tree=self._tree)
        return {
            "iou": iou_value,
            "chamfer_l1_mm": surf["chamfer_l1"] * MM_PER_M,
            "normal_consistency": surf["normal_consistency"],
        }


def pointcloud_metrics(recon_vertices, recon_faces, scan_points, scan_faces=None) -> dict:
    """Point-cloud reconstruction metrics (paper Tab. 2), millimetres.

    ``v2v_recon_to_scan_mm`` / ``v2v_scan_to_recon_mm``: vertex → nearest vertex / scan point.
    ``v2s_scan_to_recon_mm``: scan point → reconstructed surface (exact). ``v2s_recon_to_scan_mm``
    needs a surface to project onto, so it is present only when ``scan_faces`` is given (a scan
    that is a bare point cloud has no surface; the key is then omitted rather than faked).
    """
    rv, rf = _mesh_arrays(recon_vertices, recon_faces, "recon")
    scan = _points(scan_points, "scan_points")
    out = {
        "v2v_recon_to_scan_mm": v2v(rv, scan) * MM_PER_M,
        "v2v_scan_to_recon_mm": v2v(scan, rv) * MM_PER_M,
        "v2s_scan_to_recon_mm": v2s(scan, rv, rf) * MM_PER_M,
    }
    if scan_faces is not None:
        out["v2s_recon_to_scan_mm"] = v2s(rv, scan, scan_faces) * MM_PER_M
    return out


def truth_metrics(recon_vertices, recon_faces, true_vertices, true_faces) -> dict:
    """V2S against the true surface (the open world's closed true hands), both ways, mm:
    ``v2s_recon_to_true_mm`` (reconstructed vertex → true surface) and
    ``v2s_true_to_recon_mm`` (true vertex → reconstructed surface), exact point-to-triangle."""
    rv, rf = _mesh_arrays(recon_vertices, recon_faces, "recon")
    tv, tf = _mesh_arrays(true_vertices, true_faces, "truth")
    return {
        "v2s_recon_to_true_mm": float(closest_points_on_mesh(rv, tv, tf)[0].mean() * MM_PER_M),
        "v2s_true_to_recon_mm": float(closest_points_on_mesh(tv, rv, rf)[0].mean() * MM_PER_M),
    }


def vertex_locations(template_faces, num_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Each template vertex's own template location: a face ``(T,)`` holding it (its first)
    and one-hot barycentric coordinates ``(T, 3)`` there (a mesh on the template's topology,
    e.g. the LBS model's, sits at these locations). A vertex in no face is a ValueError."""
    tf = np.asarray(template_faces, dtype=np.int64)
    n = _count(num_vertices, "num_vertices")
    if tf.ndim != 2 or tf.shape[1] != 3 or tf.min(initial=0) < 0 or tf.max(initial=0) >= n:
        raise ValueError(f"template_faces: expected (G, 3) indices below {n}, got {tf.shape}")
    used, corner = np.unique(tf.ravel(), return_index=True)  # each vertex's first corner
    if len(used) < n:
        missing = np.setdiff1d(np.arange(n), used)
        raise ValueError(f"template_faces: vertex {int(missing[0])} is in no face")
    first = np.empty(n, np.int64)
    first[used] = corner
    bary = np.zeros((n, 3))
    bary[np.arange(n), first % 3] = 1.0
    return first // 3, bary


def correspondence_error(vertices, face, barycentric, template_faces, true_template) -> dict:
    """Dense-correspondence error, mm: the distance of each of ``vertices (V, 3)`` from the
    true hand at its predicted template location.

    A location is a template face ``face (V,)`` (into ``template_faces (G, 3)``) and
    ``barycentric (V, 3)`` coordinates there; it is mapped through the true hand of the same
    sample given as ``true_template (T, 3)``, the true hand at the template's vertices (all true
    hands share the template's topology; in the open world ``mt.correspondence @ true_vertices``,
    :mod:`phrit.world.model_template`): the point ``Σ_k b_k true_template[template_faces[face,
    k]]``. A model on the template's topology (the LBS model) uses :func:`vertex_locations`.

    Returns ``{"corr_mean_mm", "corr_p95_mm"}``: the mean and 95th percentile over vertices.
    """
    v = _points(vertices, "vertices")
    tt = _points(true_template, "true_template")
    tf = np.asarray(template_faces, dtype=np.int64)
    f = np.asarray(face, dtype=np.int64)
    b = np.asarray(barycentric, dtype=np.float64)
    if tf.ndim != 2 or tf.shape[1] != 3 or tf.min(initial=0) < 0 or tf.max(initial=0) >= len(tt):
        raise ValueError(
            f"template_faces: expected (G, 3) indices below {len(tt)} (true_template's "
            f"vertices), got {tf.shape}"
        )
    if f.shape != (len(v),) or f.min(initial=0) < 0 or f.max(initial=0) >= len(tf):
        raise ValueError(f"face: expected ({len(v)},) indices below {len(tf)}, got {f.shape}")
    if b.shape != (len(v), 3) or not np.isfinite(b).all():
        raise ValueError(f"barycentric: expected finite ({len(v)}, 3), got {b.shape}")
    target = np.einsum("vk,vkc->vc", b, tt[tf[f]])
    d = np.linalg.norm(v - target, axis=1) * MM_PER_M
    return {"corr_mean_mm": float(d.mean()), "corr_p95_mm": float(np.percentile(d, 95))}


def image_recon_metrics(
    pred_keypoints,
    gt_keypoints,
    pred_vertices,
    gt_vertices,
    *,
    keypoint_valid=None,
    f_thresholds_mm: Sequence[float] = (5.0, 15.0),
) -> dict:
    """Single-view reconstruction metrics (paper Tab. 3 FreiHAND, Tab. 4 DHM), millimetres.

    Args:
        pred_keypoints, gt_keypoints: (B,J,3). keypoint_valid: optional (B,J) mask (P_err only).
        pred_vertices: (B,V,3) or a sequence of (V_b,3). gt_vertices: (B,V',3) or a sequence:
            the ground-truth mesh vertices (FreiHAND: MANO; DHM: the 3D reconstruction).

    Returns, as FreiHAND's ``eval.py`` (per-sample values averaged over samples):
        ``mpjpe_mm``, ``pa_mpjpe_mm``; when pred and gt share the vertex count (same topology)
        ``mpvpe_mm`` and ``pa_mpvpe_mm`` (vertices aligned by their own Procrustes), otherwise
        the vertices are aligned by the keypoints' transform and the MPVPE keys are omitted;
        ``f_at_<t>mm`` on the aligned vertices and ``f_at_<t>mm_unaligned``; DHM's ``p_err_mm``
        and ``m_err_mm`` (:func:`dhm_errors`, gt vertices as the reconstruction).
    """
    kp, kg = _pair(pred_keypoints, gt_keypoints, "pred_keypoints", "gt_keypoints")
    preds = _point_sets(pred_vertices, "pred_vertices")
    gts = _point_sets(gt_vertices, "gt_vertices")
    if not (len(preds) == len(gts) == kp.shape[0]):
        raise ValueError(
            f"batch sizes differ: {kp.shape[0]} keypoint samples, {len(preds)} pred_vertices, "
            f"{len(gts)} gt_vertices"
        )
    th = np.asarray([_positive(t, "f_thresholds_mm") for t in f_thresholds_mm]) / MM_PER_M
    out = {
        "mpjpe_mm": mpjpe(kp, kg) * MM_PER_M,
        "pa_mpjpe_mm": pa_mpjpe(kp, kg) * MM_PER_M,
    }
    same = len({p.shape for p in preds} | {g.shape for g in gts}) == 1
    if same:
        vp, vg = np.stack(preds), np.stack(gts)
        aligned = procrustes_align(vp, vg)
        out["mpvpe_mm"] = mpvpe(vp, vg) * MM_PER_M
        out["pa_mpvpe_mm"] = mpvpe(aligned, vg) * MM_PER_M
        f_al = f_score_batch(aligned, vg, th).mean(axis=0)
        f_raw = f_score_batch(vp, vg, th).mean(axis=0)
    else:
        s, r, t = _similarity(kp, kg, "pred_keypoints", "gt_keypoints")
        f_al, f_raw = np.zeros(th.size), np.zeros(th.size)
        for b, (p, g) in enumerate(zip(preds, gts, strict=True)):
            pa = s[b] * p @ r[b].T + t[b]
            f_al += [f_score(pa, g, x)[0] for x in th]
            f_raw += [f_score(p, g, x)[0] for x in th]
        f_al, f_raw = f_al / len(preds), f_raw / len(preds)
    for x, fa, fr in zip(f_thresholds_mm, f_al, f_raw, strict=True):
        tag = f"{float(x):g}".replace(".", "p")
        out[f"f_at_{tag}mm"] = float(fa)
        out[f"f_at_{tag}mm_unaligned"] = float(fr)
    dhm = dhm_errors(kp, kg, preds, gts, joint_valid=keypoint_valid)
    out["p_err_mm"] = dhm["p_err"] * MM_PER_M
    out["m_err_mm"] = dhm["m_err"] * MM_PER_M
    return out
