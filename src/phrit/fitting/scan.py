"""Fitting hand models to a scan (paper §4.3, "hand reconstruction from point clouds").

Pure PyTorch / numpy, no Lightning. A scan (points with normals, from ``.ply`` / ``.obj`` /
``.npz`` or the MANO test-scan layout) goes in; a fitted mesh and its parameters come out, for
the MANO-format LBS model (:class:`phrit.mano.ManoLayer`: pose, betas, translation) and for
PHRIT (:class:`phrit.layer.model.HandModel`: 21 keypoints and the shape code γ). Nothing assumes
vertex correspondence between the scan and a model, a complete scan, or the scan's placement,
units or side.

Shape letters: ``N`` scan points, ``F`` scan faces, ``V`` model vertices, ``K = 21`` keypoints
(OpenPose order), ``S`` shape-code width (128), ``P = 16`` parts.

The protocol (the paper does not say how PHRIT was fitted; this is the choice, the same for
every method of the benchmark)
----------------------------------------------------------------------------------------------
1. **The scan** (:func:`prepare_scan`). Non-finite points, fewer than :data:`MIN_SCAN_POINTS`
   points, points all at one place or on one line are errors naming the scan. Units: with
   ``units="auto"`` the file unit is the one of metres / centimetres / millimetres that makes the
   cloud's longest extent (1st–99th percentile along its principal axis) a hand's,
   :data:`HAND_EXTENT_M`; none fits -> an error asking for ``units``. A left hand
   (``is_left``) is mirrored x -> -x and fitted as a right hand; every output is mirrored back.
   A mesh scan's faces are wound outward whatever their corner order (:func:`orient_faces`:
   coherently, then by its ``nx ny nz`` where it has them, else by the flux away from the
   centroid -- the signed volume for a closed mesh) and each starts at its lowest vertex, so
   that a mesh and the same mesh with its faces' corners in another order fit alike. (Left
   as given, reversed faces turn the normals inwards, and the normal-compatible pairs and
   normal terms with them: measured on the world's true hand 07_01r, fits 23 mm apart on
   average, and so for a mirrored left hand with unreversed faces; rotated corners move the
   area-uniform fitting samples: 0.9 mm.) Whether the mesh is closed
   (:func:`is_closed`) decides what a low coverage means (step 5). A mesh scan's normals are
   its area-weighted vertex normals (its own ``nx ny nz`` if it has them); a point cloud
   without normals gets PCA normals of its 16 nearest neighbours, whose sign is unknown: the
   normal terms are then unsigned, and once the LBS model is placed each estimated normal is
   flipped to agree with the fitted surface. Fits use
   :attr:`ScanFitConfig.num_points` points (area-uniform samples of a mesh scan, a random subset
   of a cloud); metrics use the whole scan.

   **The shape test** (:func:`check_hand_shape`; ``phrit-fit`` runs it before any fitting):
   of the scan's points (isolated ones set aside, at most :data:`SHAPE_POINTS`), the extents
   along the principal axes (1st-99th percentile) e1 >= e2 >= e3 and the share of points
   (each the mean of its 8 nearest) deeper than :data:`CONCAVE_DEPTH` × e1 inside their
   convex hull (*concave*). Below
   :data:`HAND_SHAPE_LIMITS` the scan is refused as line-like (e2 / e1 < 0.2), flat (e3 / e1
   < 0.06) or convex (concave < 0.03: a sphere, box, cylinder, ellipsoid -- what a hand's
   palm and the gaps between its fingers are not). Measured (``scripts/fit_shape_test.py``;
   e2 / e1, e3 / e1, concave):

   * hands: 49 world scans (the tiny world's 5, and a world with the default world's scan
     counts and scanner, 44) 0.47-0.90, 0.34-0.63, 0.44-0.66; 195 world-like scans made by
     the world's hand model and scanner (3 identities × flat, fingers together, spread,
     half-closed, 3 fists, 6 random natural poses × 5 / 2 / 1 cameras, the whole surface,
     1 mm noise) e2 / e1 0.49-0.98, e3 / e1 0.21-0.77 (fists 0.52-0.93, 0.40-0.77); concave
     on 180 others (another seed, 8 random poses; 5 / 2 / 1 cameras, 1 mm noise) 0.14-0.71,
     the lowest values one-camera (one-sided) scans, 5 cameras 0.47 and up;
   * not hands, 1,000-20,000 points: discs and rectangles (0-3 mm thick) e3 / e1
     0.008-0.032; 18 cm lines and rods e2 / e1 0.03-0.06; spheres, boxes (cubes of 10-20 cm,
     18 × 9 × 3-15 × 10 × 7 cm), cylinders (12-20 cm), ellipsoids of hand size concave
     0.000 with 0.3 mm noise, 0.000-0.001 with 1 mm (without the 8-neighbour mean up to
     0.46: the noise's outermost points make the hull), up to 0.12 with 2 mm (those above the
     limit pass, and are left to the fit's quality check, step 5, as a torus, 0.35, is).
2. **Outliers.** Before placement, points whose 8th-nearest-neighbour distance exceeds
   8 × the median are set aside (isolated far points); after the LBS fit, every scan point
   farther than :attr:`ScanFitConfig.outlier_mm` from the fitted surface is an outlier for the
   rest of the fit (not for the metrics).
3. **Placement of the LBS model (scan-only track).** The hand in each of the
   :attr:`ScanFitConfig.start_poses` (the model's mean hand pose, the flat hand, twice the
   mean's flexion: :data:`START_POSES`, which also has a clenched fist,
   :func:`fist_hand_pose`, not in the default set: on the stress corpus it finds a fist's
   thumb but not its fingers, docs/benchmarks.md) is aligned to the scan's principal axes in
   all 24 proper axis assignments (the rotation group of the cube), centroid on centroid (and, for
   a scan longer than the hand by more than :data:`ARM_MIN_EXCESS`, also at either end of
   it); each candidate is refined by a rigid two-way ICP. The
   :attr:`ScanFitConfig.placement_candidates` (3) lowest-error candidates of each start pose
   are each articulated step by step, ICP (:func:`phrit.mano.fit_to_points`) with pose and
   shape priors 10, 1, 0.1 (4 rounds each), and the one with the lowest error then wins and
   gets :attr:`ScanFitConfig.icp_rounds` rounds with the default (weak) priors: one ICP from
   the mean pose falls into local minima (measured on the world's test scans: 1.5 mm V2S
   against 0.8 mm annealed), and for a strongly posed hand the best *rigid* fit of the mean
   pose is often a wrong orientation (2 of the calibrated world's 8 test scans: 4.9 / 4.3 mm
   V2S scan -> fit with the single best, 1.7 / 2.3 mm with 5; the world's 8: 1.61 mm mean,
   2.29 mm before these changes). **A forearm** (:attr:`ScanFitConfig.arm_cut_mm`, 15 mm):
   the scan points farther than that below the placed model's wrist (along its wrist ->
   middle MCP axis) are not paired, in the rigid search (where each costs
   :data:`ARM_POINT_COST`, 5 mm, in the error) and in the articulation. The world's scans are
   cut 0-10 mm below the wrist, so they lose nothing. **Measured** on the stress corpus
   (``make stress-fit``'s 20 cases, the LBS fit alone: its tip vertices against the truth's
   tip points), cases with a fingertip more than 20 mm off: 16 with the mean pose alone and
   5 candidates; 15 with the flat start added (the rest poses come right: 23 -> 6 mm on a
   small thin hand); 15 with all three start poses; 10 with the forearm cut too (every rest
   and spread pose with a forearm came right; fists and fist-like natural poses did not).
   The root-mean-square error instead of the Chamfer to choose the winner changed nothing.
   Every ICP here pairs points and
   vertices only where their normals are less than 90° apart (not for estimated normals,
   whose sign is unknown), and leaves out of the vertex -> point term the vertices farther
   than :attr:`ScanFitConfig.trim` (4) × the median point -> vertex distance from their
   partner: the unseen side of a partial scan. Without both, a one-sided scan pulls the hand
   half a finger's thickness onto the seen side, the points midway between each finger's
   two faces, a local minimum (measured: 10-16 mm mean vertex error on one-sided scans of
   the LBS model's own hands, against 4-8 mm; whole scans 2-8 mm either way). The side is
   not detected: a left hand needs ``is_left``. The side check (:func:`compare_sides`,
   ``phrit-fit`` runs it before the LBS fit) repeats the rigid search on the mirrored scan
   and warns when the other side's best Chamfer is lower. Measured on the tiny world's 5
   scans, each as built (right) and mirrored: the true side was the lower in all 10, by
   3-31 % (5.6-7.1 mm against 6.0-7.7 mm): a small margin, so the check warns and does not
   refuse (a mirrored hand fitted as the wrong side also explains less of the scan, which
   the quality check reports; after a full fit of one of them, 2.17 mm V2S as the right side
   against 2.74 mm as the wrong one). Given keypoints, the
   placement is :func:`~phrit.mano.fit_to_keypoints` instead; given a parametric
   registration, its parameters.

   **Equivariance.** Each articulation (every candidate's, the last ICP, the refinement of
   step 4) runs in its start's own frame -- the candidate's rigid placement, the placed
   model's global rotation about its root joint, PHRIT's start keypoints' palm (wrist; the
   middle MCP; the palm plane's normal) -- and is moved back: Levenberg-Marquardt and Adam
   act per coordinate and on an axis-angle global rotation, so in the scan's own frame a
   rigidly moved scan fits differently (measured, the world's true hand 07_01r and a
   rotated, moved copy, LBS with few steps: vertices 0.09 mm apart on average, 0.19 mm at
   most, once moved back). The candidates' own search
   (principal axes × the cube's rotations, rigid ICP) is equivariant already. A rigidly
   moved scan therefore fits as the first one's fit moved, a mirrored left hand (``is_left``)
   as the mirror of the right's, to round-off.
4. **Refinement, every model** (:func:`refine_lbs`, :func:`fit_phrit`): Adam on the model's
   parameters, :attr:`ScanFitConfig.steps` steps, learning rates decayed to 10 %, minimising
   in millimetres

   * ``E_s→m``: scan inlier -> nearest model vertex, point-to-plane (the vertex's normal),
     Huber (1 mm);
   * ``E_m→s``: model vertex -> nearest scan inlier, point-to-plane (the point's normal),
     Huber, only for vertices with one within :attr:`ScanFitConfig.visible_mm` (a partial
     scan says nothing about its unseen side). Point-to-plane both ways: point-to-point
     distances have a floor of about the sample spacing, whose gradients are noise;
   * ``E_n``: ``1 − n_scan · n_model`` (unsigned ``1 − |·|`` for estimated normals), weight
     :attr:`ScanFitConfig.w_normal`;
   * PHRIT only: ``E_SDF`` = mean Huber(``f / |∇f|``) of ``f(C_i g_i⁻¹(D_i⁻¹ x))`` at the
     scan inliers (a first-order distance: a RefNet whose gradient is not unit does not
     reweigh it), through the
     InvDeformNets (each point's part = the argmax skinning weight of its nearest posed vertex,
     re-assigned every 10 steps; at most :attr:`ScanFitConfig.sdf_cap` points per part), and
     ``E_n`` with the SDF's gradient as the model normal;
   * priors: LBS ``|θ_hand − mean|²`` and ``|β|²``; PHRIT ``mean (log L_b / L_b⁰)²`` over the 20
     bone lengths (from the starting keypoints), ``|Δkeypoints|²`` (mm²) and ``‖γ‖`` (the
     training regulariser, as :mod:`phrit.fitting.shape_code`).

   PHRIT starts from keypoints (the registration's -- *registration-given* track --, the
   user's, or the fitted LBS model's -- *scan-only* track) and the mean trained γ; it runs on a
   canonical mesh of :attr:`ScanFitConfig.fit_resolution` and is meshed at the output layer's
   resolution at the end. **A global scale** ``s`` about the wrist is fitted with them
   (:attr:`ScanFitConfig.fit_scale`; Adam on ``log s``, learning rate
   :attr:`ScanFitConfig.lr_log_scale`, prior :attr:`ScanFitConfig.w_log_scale` ``(log s)²``):
   the mesh is :func:`scaled_hand`, ``s`` × the layer's hand at the keypoints scaled by
   ``1 / s``, so the bones keep the lengths the keypoints give and every part's girth scales
   by ``s``. γ spans only the training subjects (six in the CPU default), and the layer takes
   a hand's thickness from γ alone: without the scale, a small thin hand (scale 0.8, girth
   0.8 of the world's) fitted 1.32 times its volume and 2.34 / 1.77 mm V2S against the truth,
   with it 1.05 and 0.92 / 0.88 (stress corpus case 00, from the same LBS keypoints).
   ``phrit-fit`` writes ``s`` to ``keypoints.json`` and ``phrit-infer`` reads it back.
5. **Quality** (:class:`FitQuality`, in every result): V2S both ways against the scan, the
   fraction of scan points within :attr:`ScanFitConfig.explained_mm` of the fitted surface
   (*explained*) and of fitted vertices within it of the scan (*coverage*). A fit explaining
   less than :attr:`ScanFitConfig.min_explained` of the scan raises :class:`ScanFitError`
   (wrong units, the other side, not a hand, heavy outliers); explained < 90 % or coverage
   < :attr:`ScanFitConfig.partial_coverage` (80 %: a partial scan) is a
   :class:`ScanFitWarning`. A closed input mesh (:attr:`Scan.closed`) is complete, so there a
   low coverage is a *misfit* ("misfit: only X % of the fit lies within 5 mm of the input"),
   never a partial scan. Each fitted fingertip's distance to the scan (its surface, for a
   mesh) is in :attr:`FitQuality.tips_mm`; the fingers whose tips lie farther than
   :data:`TIP_FAR_MM` (10 mm, half a finger's width and more) from it are named in a warning
   (for a closed mesh, in the misfit's). A finger laid in another's place keeps its tip near
   the input: the coverage and explained fractions, not this test, see that. Never a silent
   garbage mesh. (Measured: whole scans of the
   calibrated world 87-97 % coverage, one-sided scans 57-69 %.)
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import Tensor

from phrit.benchmarks.metrics import closest_points_on_mesh, pointcloud_metrics
from phrit.conventions import FINGER_KEYPOINTS, FINGERS, MANO21_TO_OPENPOSE, MM_PER_M, NUM_PARTS
from phrit.layer.parts import gather_grouped, group_by_part
from phrit.layer.skeleton import bone_lengths, sanity_check_hands, validate_keypoints
from phrit.mano import (
    ManoLayer,
    axis_angle_to_matrix,
    fit_to_keypoints,
    fit_to_points,
    matrix_to_axis_angle,
    mirror_axis_angle,
)

__all__ = [
    "CONCAVE_DEPTH",
    "HAND_EXTENT_M",
    "HAND_SHAPE_LIMITS",
    "MIN_SCAN_POINTS",
    "FitQuality",
    "HandShape",
    "LbsFit",
    "PhritFit",
    "SHAPE_POINTS",
    "TIP_FAR_MM",
    "Scan",
    "ScanFitConfig",
    "ScanFitError",
    "ScanFitWarning",
    "check_fit",
    "check_hand_shape",
    "compare_sides",
    "estimate_normals",
    "fit_lbs",
    "fit_phrit",
    "fit_quality",
    "hand_shape",
    "is_closed",
    "load_scan",
    "orient_faces",
    "place_lbs",
    "prepare_scan",
    "refine_lbs",
    "registration_keypoints",
    "scaled_hand",
    "scan_metrics",
    "select_inliers",
    "vertex_normals",
]

#: Fewer scan points than this is an error: a hand cannot be placed from them.
MIN_SCAN_POINTS = 200
#: A hand scan's longest extent (metres): wrist crop to fingertip, fist to spread hand.
HAND_EXTENT_M = (0.06, 0.45)
_UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
#: The shape test's limits (:func:`check_hand_shape`): a hand scan has ``line`` (second /
#: longest extent), ``flat`` (smallest / longest) and ``concave`` (share of points deeper than
#: :data:`CONCAVE_DEPTH` × the longest extent inside the convex hull) at least these. Measured
#: in the module docstring (step 1); ``scripts/fit_shape_test.py`` reproduces it.
HAND_SHAPE_LIMITS = {"line": 0.2, "flat": 0.06, "concave": 0.03}
#: The depth (× the longest extent) past which a point counts as inside the convex hull.
CONCAVE_DEPTH = 0.02
#: Points the shape statistics are computed from (a seeded random subset of a larger scan).
SHAPE_POINTS = 4000
#: A fitted fingertip farther than this (mm) from the scan is named in a warning (step 5).
TIP_FAR_MM = 10.0


class ScanFitError(ValueError):
    """A scan that cannot be fitted, or a fit that does not explain the scan."""


class ScanFitWarning(UserWarning):
    """A fit that explains the scan only in part (outliers, a partial scan, the other side)."""


@dataclass
class ScanFitConfig:
    """The fitting protocol's settings (see the module docstring)."""

    num_points: int = 3000
    outlier_mm: float = 10.0
    visible_mm: float = 5.0
    explained_mm: float = 5.0
    min_explained: float = 0.5
    partial_coverage: float = 0.8
    steps: int = 100
    sdf_cap: int = 128
    fit_resolution: int = 64
    w_normal: float = 0.5
    w_sdf: float = 1.0
    w_model_to_scan: float = 1.0
    w_bone: float = 10.0
    w_keypoint: float = 1e-3
    w_gamma: float = 1.0
    w_pose: float = 1e-2
    w_betas: float = 1e-2
    lr_keypoints_mm: float = 0.3
    lr_gamma: float = 1e-2
    fit_scale: bool = True
    lr_log_scale: float = 5e-3
    w_log_scale: float = 1.0
    lr_pose: float = 5e-3
    lr_trans_mm: float = 0.2
    lr_betas: float = 2e-2
    search_iters: int = 15
    icp_rounds: int = 30
    placement_candidates: int = 3
    start_poses: tuple[str, ...] = ("mean", "flat", "curled")
    arm_cut_mm: float | None = 15.0
    trim: float = 4.0
    seed: int = 0


# --------------------------------------------------------------------------------------------
# The scan
# --------------------------------------------------------------------------------------------
@dataclass
class Scan:
    """A scan in the fitting frame: metres, right-handed (a left scan mirrored).

    Attributes:
        points: (N, 3) float64. normals: (N, 3) unit. faces: (F, 3) int64 or None.
        name: how messages call it. scale: file unit -> metres (1, 0.01, 0.001).
        is_left: mirrored x -> -x from the file. normals_estimated: PCA normals (sign unknown).
        inlier: (N,) bool, points kept by the fits. closed: a closed (watertight) mesh
        (:func:`is_closed`): a complete surface, never a partial scan.
    """

    points: np.ndarray
    normals: np.ndarray
    faces: np.ndarray | None
    name: str
    scale: float = 1.0
    is_left: bool = False
    normals_estimated: bool = False
    inlier: np.ndarray | None = None
    closed: bool = False

    def to_file_frame(self, vertices: np.ndarray) -> np.ndarray:
        """(V, 3) fitting-frame metres -> the file's frame and units."""
        v = np.array(vertices, dtype=np.float64, copy=True)
        if self.is_left:
            v[:, 0] = -v[:, 0]
        return v / self.scale

    def from_file_frame(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) in the file's frame and units -> fitting-frame metres."""
        p = np.asarray(points, dtype=np.float64) * self.scale
        if self.is_left:
            p = p * np.array([-1.0, 1.0, 1.0])
        return p

    def file_faces(self, faces: np.ndarray) -> np.ndarray:
        """Faces with outward winding in the file's frame (reversed for a mirrored scan)."""
        faces = np.asarray(faces, dtype=np.int64)
        return faces[:, [0, 2, 1]] if self.is_left else faces


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) area-weighted unit vertex normals of a mesh (0 for unused vertices)."""
    tri = vertices[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    vn = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(vn, faces[:, k], fn)
    return vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-30)


def _welded(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3) faces with vertices at the same position merged (split seams joined)."""
    rows = np.ascontiguousarray(points, dtype=np.float64).view(np.dtype((np.void, 24)))
    _, ids = np.unique(rows.reshape(-1), return_inverse=True)
    return ids.reshape(-1)[faces]


def _manifold_edge_pairs(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """The faces on either side of every edge that exactly two faces share.

    Returns (E,) face ids ``a``, ``b``, (E,) bool ``same`` (both traverse the edge in the same
    direction: their windings disagree), and the number of boundary edges (one face)."""
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    face_id = np.tile(np.arange(len(faces)), 3)
    proper = directed[:, 0] != directed[:, 1]  # a degenerate face's repeated corner: no edge
    directed, face_id = directed[proper], face_id[proper]
    forward = directed[:, 0] < directed[:, 1]
    ends = np.sort(directed, axis=1)
    key = ends[:, 0] * (int(faces.max(initial=0)) + 1) + ends[:, 1]
    _, edge, counts = np.unique(key, return_inverse=True, return_counts=True)
    edge = edge.reshape(-1)
    order = np.argsort(edge, kind="stable")
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    two = first[counts == 2]
    i, j = order[two], order[two + 1]
    return face_id[i], face_id[j], forward[i] == forward[j], int((counts == 1).sum())


def is_closed(points: np.ndarray, faces: np.ndarray) -> bool:
    """Whether a triangle mesh ``points (N, 3), faces (F, 3)`` is closed (watertight): no edge
    belongs to one face only, once vertices at the same position are merged."""
    return _manifold_edge_pairs(_welded(points, faces))[3] == 0


def orient_faces(
    points: np.ndarray, faces: np.ndarray, normals: np.ndarray | None = None
) -> np.ndarray:
    """(F, 3) the faces of a triangle mesh ``points (N, 3)`` wound outward, whatever the
    corner order given.

    1. Each connected part (faces joined by edges two faces share, vertices at the same
       position merged) is wound coherently: the faces of the part that disagree with the
       majority of it are reversed.
    2. One sign for the whole mesh: with ``normals (N, 3)``, the faces' normals agree with
       them on the whole (area-weighted); without, the faces' flux away from the points'
       centroid, ``Σ (c_f - c̄) · n_f A_f`` (3 × the signed volume for a closed mesh), is
       positive.
    3. Each face starts at its lowest vertex index (the cyclic order kept).

    A mesh and the same mesh with every face's corner order reversed, or any faces' corners
    rotated, give the same array; for a mesh of one part, also with any faces reversed. (A
    non-orientable part, e.g. a Möbius strip, keeps its given windings in step 1.)
    """
    f = np.asarray(faces, dtype=np.int64).copy()
    a, b, same, _ = _manifold_edge_pairs(_welded(points, f))
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    nf = len(f)
    # nodes: face k as given (k) and reversed (nf + k); disagreeing neighbours join k to nf + l
    rows = np.concatenate([a, a + nf])
    cols = np.concatenate([np.where(same, b + nf, b), np.where(same, b, b + nf)])
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(2 * nf, 2 * nf))
    _, label = connected_components(graph, directed=False)
    # a part's faces fall in two winding classes (one the other reversed); keep the class
    # holding most of its faces as given (ties: the lower label), reverse the other's faces
    kept, flipped = label[:nf], label[nf:]
    votes = np.bincount(kept, minlength=2 * nf)
    reverse = (votes[flipped] > votes[kept]) | ((votes[flipped] == votes[kept]) & (flipped < kept))
    reverse &= kept != flipped  # non-orientable: as given
    f[reverse] = f[reverse][:, [0, 2, 1]]
    f = np.take_along_axis(f, (np.arange(3) + f.argmin(1)[:, None]) % 3, axis=1)
    tri = points[f]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    if normals is not None:
        score = float((fn * normals[f].sum(1)).sum())
    else:
        score = float((fn * (tri.mean(1) - points.mean(0))).sum())
    return f[:, [0, 2, 1]] if score < 0 else f


def estimate_normals(points: np.ndarray, k: int = 16) -> np.ndarray:
    """(N, 3) unit normals by PCA of each point's ``k`` nearest neighbours, pointing away from
    the cloud's centroid (their sign is a guess: the fit treats them as unsigned)."""
    k = min(k, len(points))
    _, idx = cKDTree(points).query(points, k=k)
    nb = points[idx] - points[idx].mean(1, keepdims=True)  # (N, k, 3)
    _, vecs = np.linalg.eigh(np.einsum("nki,nkj->nij", nb, nb))
    n = vecs[:, :, 0]
    flip = np.einsum("ni,ni->n", n, points - points.mean(0)) < 0
    n[flip] = -n[flip]
    return n


def _obj_arrays(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """Vertices and (fan-triangulated) faces of a Wavefront OBJ (``v`` and ``f`` lines)."""
    verts, faces = [], []
    with open(path, encoding="utf-8", errors="replace") as fh:
        for lineno, line in enumerate(fh, 1):
            parts = line.split()
            if not parts:
                continue
            try:
                if parts[0] == "v":
                    verts.append([float(x) for x in parts[1:4]])
                    if len(verts[-1]) != 3:
                        raise ValueError("a vertex needs 3 coordinates")
                elif parts[0] == "f":
                    ids = [int(c.split("/")[0]) for c in parts[1:]]
                    if len(ids) < 3:
                        raise ValueError("a face needs at least 3 corners")
                    ids = [i - 1 if i > 0 else len(verts) + i for i in ids]
                    faces += [[ids[0], ids[j], ids[j + 1]] for j in range(1, len(ids) - 1)]
            except ValueError as err:
                raise ValueError(f"{path}: line {lineno}: {err} ({line.strip()[:60]!r})") from None
    v = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3) if faces else None
    if f is not None and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError(f"{path}: face index out of range for {len(v)} vertices")
    return v, f


def load_scan(path: str | Path, units: str = "auto", is_left: bool = False) -> Scan:
    """Read a scan file and :func:`prepare_scan` it.

    ``.ply`` (mesh or point cloud, optional ``nx ny nz``), ``.obj`` (``v`` / ``f`` lines; its
    normals are recomputed from the faces) or ``.npz`` (``points`` or ``vertices`` (N, 3), and
    optionally ``normals`` (N, 3), ``faces`` (F, 3)).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: scan not found")
    suffix = path.suffix.lower()
    normals = faces = None
    if suffix == ".ply":
        from phrit.formats.ply import read_ply

        mesh = read_ply(path)
        points, normals, faces = mesh.vertices, mesh.normals, mesh.faces
    elif suffix == ".obj":
        points, faces = _obj_arrays(path)
    elif suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except Exception as err:  # BadZipFile, EOFError, pickled arrays, ...
            raise ValueError(f"{path}: not a readable .npz ({type(err).__name__}: {err})") from None
        key = "points" if "points" in data else "vertices" if "vertices" in data else None
        if key is None:
            raise ValueError(f"{path}: no 'points' (or 'vertices') array; it has {sorted(data)}")
        points, normals, faces = data[key], data.get("normals"), data.get("faces")
    else:
        raise ValueError(f"{path}: unsupported scan type {suffix!r} (use .ply, .obj or .npz)")
    return prepare_scan(points, normals, faces, name=str(path), units=units, is_left=is_left)


def _principal_extent(points: np.ndarray) -> float:
    c = points - np.median(points, 0)
    _, vecs = np.linalg.eigh(c.T @ c)
    t = c @ vecs[:, -1]
    lo, hi = np.percentile(t, [1, 99])
    return float(hi - lo)


@dataclass
class HandShape:
    """The shape statistics of :func:`hand_shape` (see :data:`HAND_SHAPE_LIMITS`).

    ``extents_m`` (3,) the cloud's extents along its principal axes, longest first (1st-99th
    percentile, metres); ``line`` = second / longest, ``flat`` = smallest / longest;
    ``concave`` the fraction of points deeper inside the cloud's convex hull than
    :data:`CONCAVE_DEPTH` × the longest extent.
    """

    extents_m: tuple[float, float, float]
    line: float
    flat: float
    concave: float

    def to_dict(self) -> dict:
        return {
            "extents_mm": [round(e * MM_PER_M, 2) for e in self.extents_m],
            "line": self.line,
            "flat": self.flat,
            "concave": self.concave,
        }


def hand_shape(points: np.ndarray, max_points: int = SHAPE_POINTS, seed: int = 0) -> HandShape:
    """:class:`HandShape` of (N, 3) points (any unit), from at most ``max_points`` of them
    (a seeded random subset). A cloud whose extents do not span 3-D (a plane) has
    ``concave`` 0."""
    from scipy.spatial import ConvexHull, QhullError

    pts = np.asarray(points, dtype=np.float64)
    if len(pts) > max_points:
        pts = pts[np.random.default_rng(seed).choice(len(pts), max_points, replace=False)]
    c = pts - pts.mean(0)
    _, vecs = np.linalg.eigh(c.T @ c)
    lo, hi = np.percentile(c @ vecs, [1, 99], axis=0)
    e = np.sort(hi - lo)[::-1]
    longest = max(float(e[0]), 1e-300)
    concave = 0.0
    if e[2] > 1e-6 * longest:
        # each point the mean of its 8 nearest: noise would otherwise make the hull (its
        # outermost points), and put a noisy sphere's points inside it
        smooth = pts[cKDTree(pts).query(pts, k=min(8, len(pts)))[1]].mean(1)
        try:
            hull = ConvexHull(smooth)
        except QhullError:  # numerically flat
            hull = None
        if hull is not None:
            # depth inside a convex hull = the distance to its nearest facet plane
            depth = -(smooth @ hull.equations[:, :3].T + hull.equations[:, 3]).max(1)
            concave = float((depth > CONCAVE_DEPTH * longest).mean())
    return HandShape(
        (float(e[0]), float(e[1]), float(e[2])),
        float(e[1] / longest),
        float(e[2] / longest),
        concave,
    )


def check_hand_shape(scan: Scan) -> HandShape:
    """The shape test of step 1 (what ``phrit-fit`` runs before fitting): the
    :class:`HandShape` of the scan's points (outliers set aside), or an error naming the scan
    when it is line-like, flat or convex (:data:`HAND_SHAPE_LIMITS`).

    Raises:
        ScanFitError: the scan is not shaped like a hand.
    """
    keep = scan.inlier if scan.inlier is not None else slice(None)
    shape = hand_shape(scan.points[keep])
    lim = HAND_SHAPE_LIMITS
    e1, e2, e3 = (x * MM_PER_M for x in shape.extents_m)
    if shape.line < lim["line"]:
        raise ScanFitError(
            f"{scan.name}: line-like, not a hand: {e2:.0f} mm across for {e1:.0f} mm long "
            f"({100 * shape.line:.0f} %; a hand scan is at least {100 * lim['line']:.0f} %)"
        )
    if shape.flat < lim["flat"]:
        raise ScanFitError(
            f"{scan.name}: flat, not a hand: {e3:.1f} mm thick for {e1:.0f} mm long "
            f"({100 * shape.flat:.1f} %; a hand scan is at least {100 * lim['flat']:.0f} %)"
        )
    if shape.concave < lim["concave"]:
        raise ScanFitError(
            f"{scan.name}: convex (a sphere, box, cylinder or the like), not a hand: "
            f"{100 * shape.concave:.1f} % of its points lie more than "
            f"{CONCAVE_DEPTH * e1:.1f} mm inside its convex hull; a hand scan's palm and "
            f"fingers put at least {100 * lim['concave']:.0f} % there"
        )
    return shape


def _isolated(points: np.ndarray, k: int = 8, factor: float = 8.0) -> np.ndarray:
    """(N,) True for points whose k-th neighbour is > ``factor`` × the median such distance."""
    d, _ = cKDTree(points).query(points, k=min(k + 1, len(points)))
    dk = d[:, -1]
    return dk > factor * max(float(np.median(dk)), 1e-12)


def prepare_scan(
    points: Any,
    normals: Any = None,
    faces: Any = None,
    name: str = "scan",
    units: str = "auto",
    is_left: bool = False,
) -> Scan:
    """Check a scan and bring it to the fitting frame (metres, right hand); see the protocol.

    Raises:
        ScanFitError: wrong shapes, non-finite values, too few points, a degenerate cloud,
            units not detectable (``units="auto"``) or not a hand's size in the given unit.
    """
    try:
        pts = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError):
        raise ScanFitError(f"{name}: points are not an array of numbers") from None
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ScanFitError(f"{name}: points must have shape (N, 3), got {pts.shape}")
    bad = ~np.isfinite(pts).all(1)
    if bad.any():
        first = np.flatnonzero(bad)[:5].tolist()
        raise ScanFitError(
            f"{name}: {int(bad.sum())} of {len(pts)} points are NaN or inf "
            f"(first at rows {first}); remove them first"
        )
    if len(pts) < MIN_SCAN_POINTS:
        raise ScanFitError(
            f"{name}: only {len(pts)} points; a hand scan needs at least {MIN_SCAN_POINTS}"
        )
    f = None
    if faces is not None:
        f = np.asarray(faces)
        if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
            raise ScanFitError(f"{name}: faces must be (F, 3) integers, got {f.shape} {f.dtype}")
        f = f.astype(np.int64)
        if len(f) == 0:
            f = None
        elif f.min() < 0 or f.max() >= len(pts):
            raise ScanFitError(f"{name}: face index out of range for {len(pts)} points")
    nrm = None
    if normals is not None:
        nrm = np.asarray(normals, dtype=np.float64)
        if nrm.shape != pts.shape:
            raise ScanFitError(f"{name}: normals must have shape {pts.shape}, got {nrm.shape}")
        length = np.linalg.norm(nrm, axis=1)
        if not np.isfinite(nrm).all() or (length < 1e-8).mean() > 0.01:
            nrm = None  # unusable normals: recomputed below
        else:
            nrm = nrm / np.maximum(length[:, None], 1e-12)
    if units not in ("auto", *_UNITS):
        raise ScanFitError(f"units: expected 'auto', 'm', 'cm' or 'mm', got {units!r}")
    keep = ~_isolated(pts)
    extent = _principal_extent(pts[keep])
    if extent <= 0:
        raise ScanFitError(f"{name}: the points are degenerate (all at one place)")
    cov = np.cov((pts[keep] - pts[keep].mean(0)).T)
    ev = np.sort(np.linalg.eigvalsh(cov))
    if ev[1] < 1e-6 * ev[2]:
        raise ScanFitError(f"{name}: the points lie on a line; not a hand scan")
    lo, hi = HAND_EXTENT_M
    if units == "auto":
        fits = [u for u, s in _UNITS.items() if lo <= extent * s <= hi]
        if not fits:
            raise ScanFitError(
                f"{name}: cannot tell the units: the scan is {extent:.4g} (file units) long, "
                f"not a hand's {lo}-{hi} m in metres, centimetres or millimetres; pass units "
                "(--units m|cm|mm) or check that it is a hand"
            )
        scale = _UNITS[fits[0]]
    else:
        scale = _UNITS[units]
        if not lo <= extent * scale <= hi:
            raise ScanFitError(
                f"{name}: {extent * scale:.4g} m long in {units}: not a hand's "
                f"size ({lo}-{hi} m); wrong units?"
            )
    pts = pts * scale
    mirrored = bool(is_left)
    if mirrored:
        pts = pts * np.array([-1.0, 1.0, 1.0])
        if nrm is not None:
            nrm = nrm * np.array([-1.0, 1.0, 1.0])
    closed = False
    if f is not None:  # wound outward: the mirror, and any corner order, do not matter
        f = orient_faces(pts, f, nrm)
        closed = is_closed(pts, f)
    estimated = False
    if nrm is None:
        if f is not None:
            nrm = vertex_normals(pts, f)
            unused = np.linalg.norm(nrm, axis=1) < 0.5
            if unused.any():
                nrm[unused] = estimate_normals(pts)[unused]
        else:
            nrm, estimated = estimate_normals(pts), True
    return Scan(pts, nrm, f, name, scale, mirrored, estimated, keep, closed)


def _sample(scan: Scan, n: int, rng: np.random.Generator):
    """``n`` fitting points and normals: area-uniform on a mesh scan (faces whose corners are
    all inliers), a random subset of a cloud's inliers."""
    keep = scan.inlier if scan.inlier is not None else np.ones(len(scan.points), dtype=bool)
    if scan.faces is not None:
        f = scan.faces[keep[scan.faces].all(1)]
        if len(f):
            tri = scan.points[f]
            area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
            if area.sum() > 0:
                fid = rng.choice(len(f), size=n, p=area / area.sum())
                r1, r2 = rng.random((2, n))
                s = np.sqrt(r1)
                bary = np.stack([1 - s, s * (1 - r2), s * r2], 1)
                p = np.einsum("nk,nkc->nc", bary, tri[fid])
                nn = np.einsum("nk,nkc->nc", bary, scan.normals[f[fid]])
                return p, nn / np.maximum(np.linalg.norm(nn, axis=1, keepdims=True), 1e-12)
    ids = np.flatnonzero(keep)
    sel = rng.choice(ids, size=min(n, len(ids)), replace=False)
    return scan.points[sel], scan.normals[sel]


# --------------------------------------------------------------------------------------------
# Quality of a fit
# --------------------------------------------------------------------------------------------
@dataclass
class FitQuality:
    """How well a fitted mesh explains a scan (the whole scan, outliers included), in mm.

    ``v2s_scan_to_fit_mm`` / ``v2s_fit_to_scan_mm`` (the latter only for a mesh scan, else
    the vertex -> nearest point distance), ``explained`` (fraction of scan points within
    ``tolerance_mm`` of the fitted surface), ``coverage`` (fraction of fitted vertices within it
    of a scan point), ``outliers`` (scan points the fit set aside), ``tips_mm`` (where the
    fit's keypoints were given: each fitted fingertip's distance to the scan, the surface of a
    mesh scan, ``{finger: mm}`` thumb -> pinky).
    """

    v2s_scan_to_fit_mm: float
    v2s_fit_to_scan_mm: float
    explained: float
    coverage: float
    outliers: int
    tolerance_mm: float
    tips_mm: dict[str, float] | None = None

    def line(self) -> str:
        return (
            f"V2S scan->fit {self.v2s_scan_to_fit_mm:.3f} mm, fit->scan "
            f"{self.v2s_fit_to_scan_mm:.3f} mm; explains {100 * self.explained:.1f} % of "
            f"the scan within {self.tolerance_mm:g} mm, covers "
            f"{100 * self.coverage:.1f} % of the fit; {self.outliers} outlier points"
        )

    def to_dict(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k != "tips_mm" or v is not None}


def _distance_to_scan(points: np.ndarray, scan: Scan) -> np.ndarray:
    """(M,) metres from each of ``points`` (M, 3) to the scan's surface (a mesh scan) or its
    nearest point (a cloud)."""
    if scan.faces is not None:
        return closest_points_on_mesh(points, scan.points, scan.faces)[0]
    return cKDTree(scan.points).query(points)[0]


def fit_quality(
    vertices: np.ndarray,
    faces: np.ndarray,
    scan: Scan,
    tolerance_mm: float,
    keypoints: np.ndarray | None = None,
) -> FitQuality:
    """:class:`FitQuality` of a mesh (fitting frame, metres) against ``scan``; with the fit's
    ``keypoints`` (21, 3) (OpenPose order), its fingertips' distances to the scan too."""
    d_scan, _, _ = closest_points_on_mesh(scan.points, vertices, faces)
    d_fit = _distance_to_scan(vertices, scan)
    tol = tolerance_mm / MM_PER_M
    outliers = int((~scan.inlier).sum()) if scan.inlier is not None else 0
    tips = None
    if keypoints is not None:
        d_tip = _distance_to_scan(np.asarray(keypoints)[FINGER_KEYPOINTS[:, -1]], scan)
        tips = {f: float(d * MM_PER_M) for f, d in zip(FINGERS, d_tip, strict=True)}
    return FitQuality(
        float(d_scan.mean() * MM_PER_M),
        float(d_fit.mean() * MM_PER_M),
        float((d_scan < tol).mean()),
        float((d_fit < tol).mean()),
        outliers,
        float(tolerance_mm),
        tips,
    )


def check_fit(
    quality: FitQuality, scan: Scan, what: str = "fit", config: ScanFitConfig | None = None
) -> None:
    """Step 5's verdict on a fit (``what``, e.g. "LBS fit") of ``scan`` whose
    :func:`fit_quality` is ``quality``: an error, or warnings (:class:`ScanFitWarning`) that
    say what happened -- outliers, a partial scan, a misfit of a closed mesh, the fingers whose
    tips lie far from the scan.

    Raises:
        ScanFitError: the fit explains less than ``config.min_explained`` of the scan.
    """
    config = config or ScanFitConfig()
    if quality.explained < config.min_explained:
        raise ScanFitError(
            f"{scan.name}: the {what} explains only {100 * quality.explained:.0f} % of the scan "
            f"within {quality.tolerance_mm:g} mm (needs {100 * config.min_explained:.0f} %): "
            "wrong units, the other hand (--left), heavy outliers, or not a hand"
        )
    if quality.explained < 0.9:
        warnings.warn(
            f"{scan.name}: the {what} explains {100 * quality.explained:.0f} % of the "
            f"scan within {quality.tolerance_mm:g} mm (outliers or detail the model "
            "cannot carry)",
            ScanFitWarning,
            stacklevel=3,
        )
    far = {f: d for f, d in (quality.tips_mm or {}).items() if d > TIP_FAR_MM}
    tips = ", ".join(f"{f} {d:.0f} mm" for f, d in far.items())
    low = quality.coverage < config.partial_coverage
    tol = f"{quality.tolerance_mm:g} mm"
    if scan.closed and (low or far):
        said = []
        if low:
            said.append(
                f"only {100 * quality.coverage:.0f} % of the {what} lies within {tol} of the "
                "input, a closed mesh (complete: not a partial scan)"
            )
        if far:
            said.append(
                f"fingertips farther than {TIP_FAR_MM:g} mm from any input point: {tips} "
                "(misplaced fingers)"
            )
        warnings.warn(f"{scan.name}: misfit: {'; '.join(said)}", ScanFitWarning, stacklevel=3)
        return
    if low:
        warnings.warn(
            f"{scan.name}: the scan covers only {100 * quality.coverage:.0f} % of the "
            f"fitted {what} within {tol} (a partial scan): its unseen side is the model's guess",
            ScanFitWarning,
            stacklevel=3,
        )
    if far:
        warnings.warn(
            f"{scan.name}: the {what}'s fingertips farther than {TIP_FAR_MM:g} mm from any scan "
            f"point: {tips} (misplaced fingers, or parts the scan did not see)",
            ScanFitWarning,
            stacklevel=3,
        )


# --------------------------------------------------------------------------------------------
# Shared data terms (millimetres)
# --------------------------------------------------------------------------------------------
def _torch_vertex_normals(verts: Tensor, faces: Tensor) -> Tensor:
    tri = verts[faces]
    fn = torch.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], dim=-1)
    vn = torch.zeros_like(verts).index_add(0, faces.reshape(-1), fn.repeat_interleave(3, 0))
    return vn / vn.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def _huber(x: Tensor, delta: float = 1.0) -> Tensor:
    a = x.abs()
    return torch.where(a < delta, 0.5 * a**2 / delta, a - 0.5 * delta)


class _Pairs:
    """Nearest-neighbour pairs between a model mesh and the fitting points (no gradient)."""

    def __init__(self, verts: Tensor, points: np.ndarray, visible_mm: float) -> None:
        v = verts.detach().double().cpu().numpy()
        _, self.s2m = cKDTree(v).query(points)
        d, self.m2s = cKDTree(points).query(v)
        self.visible = torch.as_tensor(d * MM_PER_M < visible_mm, device=verts.device)
        self.s2m = torch.as_tensor(self.s2m, device=verts.device)
        self.m2s = torch.as_tensor(self.m2s, device=verts.device)


def _surface_terms(verts, faces, pts, nrm, pairs: _Pairs, unsigned: bool) -> dict[str, Tensor]:
    """E_s→m (scan point -> nearest vertex along the vertex normal), E_m→s (visible vertex ->
    nearest scan point along the point's normal), both Huber (1 mm); E_n (mesh normals)."""
    vn = _torch_vertex_normals(verts, faces)
    v, n = verts[pairs.s2m], vn[pairs.s2m]
    plane = ((pts - v) * n).sum(-1) * MM_PER_M
    cos = (n * nrm).sum(-1)
    back = ((verts - pts[pairs.m2s]) * nrm[pairs.m2s]).sum(-1) * MM_PER_M
    vis = pairs.visible.to(verts.device)
    return {
        "scan_to_model": _huber(plane).mean(),
        "model_to_scan": (_huber(back) * vis).sum() / vis.sum().clamp_min(1),
        "normal": (1 - (cos.abs() if unsigned else cos)).mean(),
    }


def _decayed(optim: torch.optim.Optimizer, steps: int) -> torch.optim.lr_scheduler.LRScheduler:
    return torch.optim.lr_scheduler.LambdaLR(optim, lambda i: 0.1 ** (i / max(steps, 1)))


# --------------------------------------------------------------------------------------------
# The MANO-format LBS model
# --------------------------------------------------------------------------------------------
@dataclass
class LbsFit:
    """A fitted MANO-format model in the fitting frame (metres, right hand).

    pose (48,) full axis-angle; betas (S,); trans (3,); vertices (V, 3); keypoints (21, 3);
    quality; history (the refinement's objective per step).
    """

    pose: np.ndarray
    betas: np.ndarray
    trans: np.ndarray
    vertices: np.ndarray
    keypoints: np.ndarray
    faces: np.ndarray
    quality: FitQuality | None = None
    history: list[float] = field(default_factory=list)

    def registration(self, scan: Scan) -> dict[str, np.ndarray]:
        """MANO registration fields ``pose, betas, trans, v`` in the scan file's frame, in
        metres; a left hand's in the left convention of :class:`ManoLayer` (``is_left``)."""
        pose, trans = self.pose.copy(), self.trans.copy()
        if scan.is_left:
            pose = mirror_axis_angle(torch.as_tensor(pose)).numpy()
            trans[0] = -trans[0]
        v = scan.to_file_frame(self.vertices) * scan.scale
        return {"pose": pose, "betas": self.betas.copy(), "trans": trans, "v": v}


@dataclass
class _Frame:
    """A rigid frame in the fitting frame: ``x = rot @ x_local + origin``; rot (3, 3),
    origin (3,) metres. Every fit runs in a frame its start defines (the LBS model's placement,
    PHRIT's start keypoints): the optimisers (Levenberg-Marquardt, Adam) act per coordinate
    and on an axis-angle global rotation, so run in the scan's own frame a rigidly moved scan
    would fit differently."""

    rot: np.ndarray
    origin: np.ndarray

    def local(self, points: np.ndarray) -> np.ndarray:
        """(M, 3) fitting-frame points -> this frame."""
        return (points - self.origin) @ self.rot

    def turn(self, normals: np.ndarray) -> np.ndarray:
        """(M, 3) fitting-frame directions -> this frame."""
        return normals @ self.rot

    def world(self, points: np.ndarray) -> np.ndarray:
        """(M, 3) points of this frame -> the fitting frame."""
        return points @ self.rot.T + self.origin


def _keypoint_frame(keypoints: np.ndarray, name: str) -> _Frame:
    """The palm's frame of (21, 3) keypoints (OpenPose order): origin the wrist, x towards the
    middle finger's MCP, z the normal of the plane of the wrist and the index and pinky MCPs.

    Raises:
        ScanFitError: a degenerate palm (those keypoints on a line).
    """
    kp = np.asarray(keypoints, dtype=np.float64)
    x = kp[9] - kp[0]
    z = np.cross(kp[5] - kp[0], kp[17] - kp[0])
    z = z - (z @ x) / max(x @ x, 1e-300) * x
    if np.linalg.norm(x) < 1e-9 or np.linalg.norm(z) < 1e-18:
        raise ScanFitError(f"{name}: the wrist and the index, middle and pinky MCPs are on a line")
    x, z = x / np.linalg.norm(x), z / np.linalg.norm(z)
    return _Frame(np.stack([x, np.cross(z, x), z], axis=1), kp[0].copy())


def _lbs_root(layer: ManoLayer, betas: Tensor) -> np.ndarray:
    """(3,) the rest root joint of shape ``betas`` (1, S), about which the global rotation
    turns."""
    with torch.no_grad():
        return layer(betas=betas).joints[0, 0].double().cpu().numpy()


def _lbs_frame(layer: ManoLayer, params: dict) -> tuple[_Frame, dict]:
    """The frame of LBS parameters ``{pose (1, 48), betas (1, S), trans (1, 3)}``: in it
    they have no global rotation and no translation. Returns it and the parameters there."""
    rot = axis_angle_to_matrix(params["pose"][0, :3].detach().double()).cpu().numpy()
    root = _lbs_root(layer, params["betas"])
    origin = params["trans"][0].detach().double().cpu().numpy() + root - rot @ root
    pose = params["pose"].detach().clone()
    pose[:, :3] = 0.0
    local = {
        "pose": pose,
        "betas": params["betas"].detach().clone(),
        "trans": torch.zeros_like(params["trans"]),
    }
    return _Frame(rot, origin), local


def _lbs_to_world(layer: ManoLayer, params: dict, frame: _Frame) -> dict:
    """LBS parameters in ``frame`` -> the fitting frame (the same mesh, moved by it)."""
    dt = params["pose"].dtype
    rot = axis_angle_to_matrix(params["pose"][0, :3].detach().double()).cpu().numpy()
    root = _lbs_root(layer, params["betas"])
    pose = params["pose"].detach().clone()
    pose[0, :3] = matrix_to_axis_angle(torch.as_tensor(frame.rot @ rot, dtype=dt))
    # R_f (R (x - J) + J + t) + o = R_f R (x - J) + J + [R_f (J + t) + o - J]
    trans = frame.rot @ (root + params["trans"][0].detach().double().cpu().numpy())
    trans = trans + frame.origin - root
    return {
        "pose": pose,
        "betas": params["betas"].detach().clone(),
        "trans": torch.as_tensor(trans, dtype=dt)[None],
    }


def _lbs_eval(layer: ManoLayer, pose, betas, trans):
    out = layer(pose=pose, betas=betas, transl=trans)
    return out.vertices, out.keypoints


def _rotation_candidates() -> np.ndarray:
    """(24, 3, 3) the proper signed permutation matrices (the cube's rotation group)."""
    import itertools

    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            m = np.zeros((3, 3))
            m[np.arange(3), perm] = signs
            if np.linalg.det(m) > 0:
                out.append(m)
    return np.stack(out)


def _proper_frame(points: np.ndarray) -> np.ndarray:
    c = points - points.mean(0)
    _, vecs = np.linalg.eigh(c.T @ c)
    frame = vecs[:, ::-1].copy()  # columns: largest variance first
    if np.linalg.det(frame) < 0:
        frame[:, 2] = -frame[:, 2]
    return frame


def _kabsch_np(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rotation and translation of (M, 3) ``a`` onto ``b``: ``b ≈ a Rᵀ + t``."""
    ma, mb = a.mean(0), b.mean(0)
    u, _, vt = np.linalg.svd((a - ma).T @ (b - mb))
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    rot = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return rot, mb - rot @ ma


def _compatible_nearest(
    tree: cKDTree, points: np.ndarray, normals, tree_normals, k: int = 16
) -> tuple[np.ndarray, np.ndarray]:
    """Distances and indices of each of ``points`` (M, 3)'s nearest neighbour in ``tree``;
    with unit normals of both, the nearest of its ``k`` nearest whose normal is less than 90°
    from its own (the nearest of all where none is)."""
    d, i = tree.query(points)
    if normals is None or tree_normals is None:
        return d, i
    # only the points whose nearest neighbour faces the other way look further (most do not)
    far = np.flatnonzero(np.einsum("mc,mc->m", normals, tree_normals[i]) <= 0)
    if len(far) and tree.n > 1:
        dk, ik = tree.query(points[far], k=min(k, tree.n))
        ok = np.einsum("mc,mkc->mk", normals[far], tree_normals[ik]) > 0
        first = np.where(ok.any(1), ok.argmax(1), 0)
        rows = np.arange(len(far))
        d[far], i[far] = dk[rows, first], ik[rows, first]
    return d, i


def _placement_error(
    cur: np.ndarray,
    cur_normals: np.ndarray | None,
    dst: np.ndarray,
    dst_normals: np.ndarray | None,
    trim: float | None,
    tree: cKDTree | None = None,
    arm: tuple[np.ndarray, np.ndarray, float] | None = None,
):
    """Normal-compatible, trimmed two-way pairs of a model (V, 3) and the points (N, 3):
    (Chamfer-L1 in metres, model -> point indices (V,), point -> model indices (N,), kept
    model vertices (V,) bool, kept points (N,) bool). Model vertices farther than ``trim`` ×
    the median point -> model distance from their partner are not kept (as
    :func:`phrit.mano.fit_to_points`). With ``arm`` (the model's wrist (3,), its unit axis
    towards the fingers (3,), a cut in metres): points farther than the cut below the wrist
    (a forearm) are not paired, and each counts :data:`ARM_POINT_COST` in the error."""
    tree = tree if tree is not None else cKDTree(dst)
    d1, i1 = _compatible_nearest(tree, cur, cur_normals, dst_normals)
    d2, i2 = _compatible_nearest(cKDTree(cur), dst, dst_normals, cur_normals)
    kept_p = np.ones(len(dst), dtype=bool)
    if arm is not None:
        wrist, axis, cut = arm
        kept_p = (dst - wrist) @ axis >= -cut
        if kept_p.sum() < 10:
            kept_p[:] = True
    d2k = d2[kept_p]
    kept = d1 <= trim * np.median(d2k) if trim else np.ones(len(cur), dtype=bool)
    term2 = (d2k.sum() + ARM_POINT_COST * (~kept_p).sum()) / len(dst)
    return 0.5 * (d1[kept].mean() + term2), i1, i2, kept, kept_p


def _rigid_icp(
    src: np.ndarray,
    dst: np.ndarray,
    rot: np.ndarray,
    iters: int,
    src_normals: np.ndarray | None = None,
    dst_normals: np.ndarray | None = None,
    trim: float | None = None,
    shift: np.ndarray | None = None,
    arm: tuple[np.ndarray, np.ndarray, float] | None = None,
):
    """Two-way point-to-point rigid ICP of ``src`` (V, 3) onto ``dst`` (N, 3) from ``rot``
    (centroid on centroid, plus ``shift`` (3,)), pairs by :func:`_placement_error` (``arm``:
    the model's own wrist, axis and cut, moved with it); returns (R, t, its error in
    metres)."""
    tree = cKDTree(dst)

    def pairs(rot, t):
        cur_n = None if src_normals is None else src_normals @ rot.T
        moved = None if arm is None else (rot @ arm[0] + t, rot @ arm[1], arm[2])
        return _placement_error(src @ rot.T + t, cur_n, dst, dst_normals, trim, tree, moved)

    t = dst.mean(0) - rot @ src.mean(0) + (0.0 if shift is None else shift)
    for _ in range(iters):
        _, i1, i2, kept, kept_p = pairs(rot, t)
        rot, t = _kabsch_np(
            np.concatenate([src[kept], src[i2[kept_p]]]),
            np.concatenate([dst[i1[kept]], dst[kept_p]]),
        )
    return rot, t, pairs(rot, t)[0]


#: A scan point more than :attr:`ScanFitConfig.arm_cut_mm` below the placed model's wrist (a
#: forearm) costs this (metres) in the placement error instead of its distance.
ARM_POINT_COST = 0.005
#: A scan longer than the mean-pose model by more than this (metres, along their first
#: principal axes) is also searched with the model at either end of it (a forearm).
ARM_MIN_EXCESS = 0.02

#: A clenched fist's flexion (degrees) of each finger's MCP, PIP and DIP joint, about the
#: axis across its bone and the palm's normal (our choice, inside the normal active ranges
#: MCP 0-90, PIP 0-100, DIP 0-90 degrees), and the thumb's: its base turned across the palm
#: about the hand's long axis, then its MCP and IP joints flexed.
FIST_FINGER_DEG = (85.0, 100.0, 60.0)
FIST_THUMB_DEG = (45.0, 40.0, 45.0)
#: MANO's finger chains (MANO joint order; thumb, index, middle, ring, pinky) and the OpenPose
#: tip keypoint of each.
_CHAINS = ((13, 14, 15), (1, 2, 3), (4, 5, 6), (10, 11, 12), (7, 8, 9))
_CHAIN_TIPS = (4, 8, 12, 16, 20)


def fist_hand_pose(layer: ManoLayer) -> Tensor:
    """(45,) the LBS model's hand pose (axis-angle, MANO's absolute convention) of a clenched
    fist (:data:`FIST_FINGER_DEG`, :data:`FIST_THUMB_DEG`), built from the model's own flat
    hand: each joint turns about the axis across its bone and the palm's normal (the side the
    model's mean pose bends its fingers to), so the same code serves any MANO-format model."""
    dt = layer.dtype
    zero = layer.v_template.new_zeros(1, 48).to(dt)
    mean = torch.cat([layer.v_template.new_zeros(3), layer.hands_mean]).to(dt)[None]
    with torch.no_grad():
        flat, bent = layer(pose=zero), layer(pose=mean)
    joints = flat.joints[0].double().cpu().numpy()
    tips = flat.keypoints[0].double().cpu().numpy()[list(_CHAIN_TIPS)]
    bent_tips = bent.keypoints[0].double().cpu().numpy()[list(_CHAIN_TIPS)]
    long_axis = joints[4] - joints[0]  # wrist -> middle MCP
    long_axis /= np.linalg.norm(long_axis)
    palmar = (bent_tips[1:] - tips[1:]).mean(0)
    palmar -= (palmar @ long_axis) * long_axis
    palmar /= np.linalg.norm(palmar)
    pose = np.zeros((16, 3))
    for finger, (chain, tip) in enumerate(zip(_CHAINS, tips, strict=True)):
        points = [*joints[list(chain)], tip]
        degrees = FIST_THUMB_DEG if finger == 0 else FIST_FINGER_DEG
        for level, j in enumerate(chain):
            bone = points[level + 1] - points[level]
            if finger == 0 and level == 0:  # the thumb's base: across the palm
                axis = long_axis.copy()
                turn = axis_angle_to_matrix(torch.as_tensor(axis * math.radians(degrees[0])))
                moved = turn.numpy() @ bone
                axis = axis if (moved - bone) @ palmar > 0 else -axis
            else:  # flexion towards the palm
                axis = np.cross(bone, palmar)
                axis /= np.linalg.norm(axis)
            # MANO's axis-angles are in rest coordinates and turn with the joints above, so
            # a rest axis stays the joint's own axis in the posed hand
            pose[j] = axis * math.radians(degrees[level])
    return torch.as_tensor(pose[1:].reshape(45), dtype=dt)


def mean_hand_pose_times(factor: float):
    """A start pose (:data:`START_POSES`): ``layer -> (45,)`` the model's mean hand pose
    times ``factor``."""
    return lambda layer: factor * layer.hands_mean


#: The scan-only placement's start hand poses (:attr:`ScanFitConfig.start_poses`): name ->
#: the LBS model's (45,) hand pose. "mean" the model's mean hand pose, "flat" every finger
#: straight, "curled" twice the mean's flexion, "fist" a clenched fist
#: (:func:`fist_hand_pose`).
START_POSES = {
    "mean": mean_hand_pose_times(1.0),
    "flat": mean_hand_pose_times(0.0),
    "curled": mean_hand_pose_times(2.0),
    "fist": fist_hand_pose,
}


def _search_orientation(
    layer: ManoLayer,
    pts: np.ndarray,
    iters: int,
    normals: np.ndarray | None = None,
    trim: float | None = None,
    keep: int = 1,
    hand_pose: str = "mean",
    arm_cut: float | None = None,
) -> list[tuple[dict, float]]:
    """The ``keep`` best of the 24 principal-axis placements of the hand in ``hand_pose``
    (:data:`START_POSES`) on ``pts`` (N, 3) after a rigid two-way ICP (normal-compatible with
    the points' outward ``normals`` (N, 3), trimmed by ``trim``): [(LBS params, Chamfer-L1 in
    metres)], best first."""
    dt = layer.dtype
    start_pose = torch.cat(
        [layer.v_template.new_zeros(3).to(dt), START_POSES[hand_pose](layer).to(dt)]
    )[None]
    with torch.no_grad():
        out = layer(pose=start_pose)
    rest, root = out.vertices[0].double().numpy(), out.joints[0, 0].double().numpy()
    rest_n = None if normals is None else vertex_normals(rest, layer.faces().cpu().numpy())
    f_t, f_s = _proper_frame(rest), _proper_frame(pts)
    shifts, arm = [None], None
    if arm_cut is not None:
        joints = out.joints[0].double().numpy()
        axis = joints[4] - joints[0]  # wrist -> middle MCP (MANO joint order)
        arm = (joints[0], axis / np.linalg.norm(axis), float(arm_cut))
        # a scan longer than the hand (a forearm): the hand at either end of it too
        ext_s = np.ptp((pts - pts.mean(0)) @ f_s[:, 0])
        ext_t = np.ptp((rest - rest.mean(0)) @ f_t[:, 0])
        if ext_s > ext_t + ARM_MIN_EXCESS:
            half = 0.5 * (ext_s - ext_t) * f_s[:, 0]
            shifts = [None, half, -half]
    found = []
    for q in _rotation_candidates():
        for shift in shifts:
            found.append(
                _rigid_icp(rest, pts, f_s @ q @ f_t.T, iters, rest_n, normals, trim, shift, arm)
            )
    found.sort(key=lambda c: c[2])
    out = []
    for rot, t, err in found[:keep]:
        pose = start_pose.clone()
        pose[:, :3] = matrix_to_axis_angle(torch.as_tensor(rot, dtype=dt))
        # R v + t = R (v - J0) + J0 + trans  =>  trans = t + R J0 - J0
        trans = torch.as_tensor(t + rot @ root - root, dtype=dt)[None]
        betas = layer.v_template.new_zeros(1, layer.num_betas)
        out.append(({"pose": pose, "betas": betas, "trans": trans}, err))
    return out


def _wrist_axis(layer: ManoLayer, params: dict) -> tuple[np.ndarray, np.ndarray]:
    """The LBS hand's wrist (3,) and unit wrist -> middle-MCP axis (3,) at ``params``."""
    with torch.no_grad():
        j = layer(pose=params["pose"], betas=params["betas"], transl=params["trans"])
    j = j.joints[0].double().cpu().numpy()
    return j[0], (j[4] - j[0]) / np.linalg.norm(j[4] - j[0])


def _anneal(
    layer: ManoLayer,
    params: dict,
    pts: np.ndarray,
    nrm: np.ndarray | None,
    trim: float | None,
    arm_cut: float | None,
) -> tuple[float, _Frame, dict, dict]:
    """One placement start refined with the articulation freed step by step (one ICP from the
    mean pose falls into local minima), in the start's frame, on the points ``pts`` (N, 3)
    (outward ``nrm`` or None); returns the :func:`_placement_error`, the frame, the parameters
    there and the ICP's targets there (without the points below the start's wrist, a forearm,
    when ``arm_cut`` (metres) is set)."""
    dt = layer.dtype
    frame, params = _lbs_frame(layer, params)
    p, n = frame.local(pts), None if nrm is None else frame.turn(nrm)
    hand = np.ones(len(p), dtype=bool)
    if arm_cut is not None:
        wrist, axis = _wrist_axis(layer, params)
        hand = (p - wrist) @ axis >= -arm_cut
        hand = hand if hand.sum() >= MIN_SCAN_POINTS else np.ones(len(p), dtype=bool)
    icp = dict(
        target_points=torch.as_tensor(p[hand], dtype=dt)[None],
        trim=trim,
        target_normals=None if n is None else torch.as_tensor(n[hand], dtype=dt)[None],
    )
    for weight in (10.0, 1.0, 0.1):
        params = fit_to_points(
            layer, init=params, rounds=4, pose_prior_weight=weight, betas_weight=weight, **icp
        ).params()
    with torch.no_grad():
        v = layer(pose=params["pose"], betas=params["betas"], transl=params["trans"])
    v = v.vertices[0].double().cpu().numpy()
    vn = None if n is None else vertex_normals(v, layer.faces().cpu().numpy())
    arm = None if arm_cut is None else (*_wrist_axis(layer, params), arm_cut)
    return _placement_error(v, vn, p, n, trim, arm=arm)[0], frame, params, icp


def placement_candidates(
    layer: ManoLayer,
    scan: Scan,
    keypoints: np.ndarray | None = None,
    registration: dict | None = None,
    config: ScanFitConfig | None = None,
) -> list[tuple[float, str, _Frame, dict, dict]]:
    """Every start of step 3, annealed (:func:`place_lbs` keeps the first): ``(placement error
    in metres, where it started, frame, parameters in that frame, ICP targets)``, best first.
    A start is the registration's parameters (``"registration"``), a fit to ``keypoints``
    (``"keypoints"``), or, scan-only, each of the ``config.placement_candidates`` best rigid
    placements of each of ``config.start_poses`` (named by its pose)."""
    config = config or ScanFitConfig()
    rng = np.random.default_rng(config.seed)
    pts, nrm = _sample(scan, min(config.num_points, 1500), rng)
    nrm = None if scan.normals_estimated else nrm  # an estimated normal's sign is a guess
    trim = config.trim or None
    dt = layer.dtype

    arm_cut = None if config.arm_cut_mm is None or keypoints is not None else config.arm_cut_mm
    arm_cut = None if arm_cut is None or registration is not None else arm_cut / MM_PER_M

    if registration is not None and registration.get("pose") is not None:
        starts = [
            (
                "registration",
                {
                    k: torch.as_tensor(np.asarray(registration[k]), dtype=dt)[None]
                    for k in ("pose", "betas", "trans")
                },
            )
        ]
    elif keypoints is not None:
        kp_frame = _keypoint_frame(keypoints, f"{scan.name}: keypoints")
        kp = torch.as_tensor(kp_frame.local(np.asarray(keypoints)), dtype=dt)[None]
        starts = [
            ("keypoints", _lbs_to_world(layer, fit_to_keypoints(layer, kp).params(), kp_frame))
        ]
    else:
        starts = [  # the best few rigid placements of each start pose
            (hand_pose, params)
            for hand_pose in config.start_poses
            for params, _ in _search_orientation(
                layer,
                pts,
                config.search_iters,
                nrm,
                trim,
                config.placement_candidates,
                hand_pose,
                arm_cut,
            )
        ]
    out = []
    for name, params in starts:
        err, frame, annealed, icp = _anneal(layer, params, pts, nrm, trim, arm_cut)
        out.append((err, name, frame, annealed, icp))
    out.sort(key=lambda c: c[0])  # stable: ties keep the start order
    return out


def place_lbs(
    layer: ManoLayer,
    scan: Scan,
    keypoints: np.ndarray | None = None,
    registration: dict | None = None,
    config: ScanFitConfig | None = None,
) -> dict:
    """Step 3 of the protocol: the LBS model's starting parameters ``{pose (1, 48), betas,
    trans}`` (fitting frame): the best of :func:`placement_candidates`, refined by ICP."""
    config = config or ScanFitConfig()
    _, _, frame, params, icp = placement_candidates(layer, scan, keypoints, registration, config)[0]
    params = fit_to_points(layer, init=params, rounds=config.icp_rounds, **icp).params()
    return _lbs_to_world(layer, params, frame)


def refine_lbs(
    layer: ManoLayer, scan: Scan, init: dict, config: ScanFitConfig | None = None
) -> tuple[dict, list[float]]:
    """Step 4 for the LBS model: Adam on pose, betas and trans (the shared data terms + the
    pose / shape priors), from ``init`` ``{pose (1, 48), betas (1, S), trans (1, 3)}``."""
    config = config or ScanFitConfig()
    rng = np.random.default_rng(config.seed + 1)
    pts_np, nrm_np = _sample(scan, config.num_points, rng)
    frame, init = _lbs_frame(layer, init)  # fitted in the frame of the start
    pts_np, nrm_np = frame.local(pts_np), frame.turn(nrm_np)
    dt = layer.dtype
    pts, nrm = torch.as_tensor(pts_np, dtype=dt), torch.as_tensor(nrm_np, dtype=dt)
    faces = layer.faces()
    pose = init["pose"].detach().clone().to(dt).requires_grad_(True)
    betas = init["betas"].detach().clone().to(dt).requires_grad_(True)
    dtrans = torch.zeros(1, 3, dtype=dt, requires_grad=True)  # mm
    trans0 = init["trans"].detach().to(dt)
    mean = layer.hands_mean.to(dt)
    optim = torch.optim.Adam(
        [
            {"params": [pose], "lr": config.lr_pose},
            {"params": [betas], "lr": config.lr_betas},
            {"params": [dtrans], "lr": config.lr_trans_mm},
        ]
    )
    sched = _decayed(optim, config.steps)
    history, pairs = [], None
    for step in range(config.steps):
        verts, _ = _lbs_eval(layer, pose, betas, trans0 + dtrans / MM_PER_M)
        if step % 5 == 0:
            pairs = _Pairs(verts[0], pts_np, config.visible_mm)
        t = _surface_terms(verts[0], faces, pts, nrm, pairs, scan.normals_estimated)
        loss = (
            t["scan_to_model"]
            + config.w_model_to_scan * t["model_to_scan"]
            + config.w_normal * t["normal"]
            + config.w_pose * ((pose[:, 3:] - mean) ** 2).sum()
            + config.w_betas * (betas**2).sum()
        )
        optim.zero_grad()
        loss.backward()
        optim.step()
        sched.step()
        history.append(float(loss.detach()))
    fitted = {
        "pose": pose.detach(),
        "betas": betas.detach(),
        "trans": trans0 + dtrans.detach() / MM_PER_M,
    }
    return _lbs_to_world(layer, fitted, frame), history


def _trim_outliers(scan: Scan, vertices: np.ndarray, faces: np.ndarray, outlier_mm: float) -> None:
    d, _, _ = closest_points_on_mesh(scan.points, vertices, faces)
    scan.inlier = d * MM_PER_M < outlier_mm


def _orient_estimated_normals(scan: Scan, vertices: np.ndarray, faces: np.ndarray) -> None:
    if not scan.normals_estimated:
        return
    vn = vertex_normals(vertices, faces)
    _, nn = cKDTree(vertices).query(scan.points)
    flip = np.einsum("ni,ni->n", scan.normals, vn[nn]) < 0
    scan.normals[flip] = -scan.normals[flip]


def select_inliers(
    scan: Scan, vertices: np.ndarray, faces: np.ndarray, config: ScanFitConfig | None = None
) -> None:
    """Mark as outliers the scan points farther than ``config.outlier_mm`` from a hand mesh
    ``vertices (V, 3), faces (F, 3)`` already fitted to the scan (e.g. its registration), and
    orient estimated normals by it: what :func:`fit_lbs` does with its own fit, for a
    :func:`fit_phrit` started from a given registration. Changes ``scan.inlier``.

    Raises:
        ScanFitError: fewer than :data:`MIN_SCAN_POINTS` inliers.
    """
    config = config or ScanFitConfig()
    v = np.asarray(vertices, dtype=np.float64)
    _trim_outliers(scan, v, faces, config.outlier_mm)
    if scan.inlier.sum() < MIN_SCAN_POINTS:
        raise ScanFitError(
            f"{scan.name}: only {int(scan.inlier.sum())} scan points lie within "
            f"{config.outlier_mm:g} mm of the given hand mesh"
        )
    _orient_estimated_normals(scan, v, faces)


def fit_lbs(
    layer: ManoLayer,
    scan: Scan,
    keypoints: np.ndarray | None = None,
    registration: dict | None = None,
    config: ScanFitConfig | None = None,
    check: bool = True,
) -> LbsFit:
    """Fit the MANO-format model to ``scan`` (steps 3-5): placement, outlier trimming,
    refinement, quality. ``keypoints`` (21, 3) / ``registration`` (``pose, betas, trans``) are in
    the fitting frame. Changes ``scan.inlier`` (and orients estimated normals).

    Raises:
        ScanFitError: the fit explains less than ``config.min_explained`` of the scan
            (``check``).
    """
    config = config or ScanFitConfig()
    params = place_lbs(layer, scan, keypoints, registration, config)
    faces = layer.faces().cpu().numpy()
    with torch.no_grad():
        verts, _ = _lbs_eval(layer, params["pose"], params["betas"], params["trans"])
    _trim_outliers(scan, verts[0].double().numpy(), faces, config.outlier_mm)
    if scan.inlier.sum() < MIN_SCAN_POINTS:
        raise ScanFitError(
            f"{scan.name}: only {int(scan.inlier.sum())} scan points lie within "
            f"{config.outlier_mm:g} mm of the placed hand model; not a hand scan, "
            "or the wrong units / side"
        )
    _orient_estimated_normals(scan, verts[0].double().numpy(), faces)
    params, history = refine_lbs(layer, scan, params, config)
    with torch.no_grad():
        verts, kp = _lbs_eval(layer, params["pose"], params["betas"], params["trans"])
    v = verts[0].double().numpy()
    _trim_outliers(scan, v, faces, config.outlier_mm)
    result = LbsFit(
        params["pose"][0].double().numpy(),
        params["betas"][0].double().numpy(),
        params["trans"][0].double().numpy(),
        v,
        kp[0].double().numpy(),
        faces,
        fit_quality(v, faces, scan, config.explained_mm, kp[0].double().numpy()),
        history,
    )
    if check:
        check_fit(result.quality, scan, "LBS fit", config)
    return result


def compare_sides(layer: ManoLayer, scan: Scan, config: ScanFitConfig | None = None) -> dict:
    """The side check of step 3: the mean-pose LBS model's best rigid placement (the
    scan-only track's search, :func:`_search_orientation`) on the scan and on its mirror x ->
    -x (the other side), and a :class:`ScanFitWarning` naming the other side when it fits
    better.

    Returns:
        ``{"given": "right" | "left", "given_mm", "other_mm"}``: the two placements'
        Chamfer-L1 (mm).
    """
    config = config or ScanFitConfig()
    pts, nrm = _sample(scan, min(config.num_points, 1500), np.random.default_rng(config.seed))
    nrm = None if scan.normals_estimated else nrm
    flip = np.array([-1.0, 1.0, 1.0])
    trim = config.trim or None
    errors = [
        _search_orientation(layer, p, config.search_iters, n, trim, keep=1)[0][1] * MM_PER_M
        for p, n in ((pts, nrm), (pts * flip, None if nrm is None else nrm * flip))
    ]
    given, flipped = ("left", "right") if scan.is_left else ("right", "left")
    result = {"given": given, "given_mm": errors[0], "other_mm": errors[1]}
    if errors[1] < errors[0]:
        warnings.warn(
            f"{scan.name}: this looks like a {flipped} hand, not a {given} one: the mean-pose "
            f"model placed rigidly on it is {errors[1]:.2f} mm from it (Chamfer) as a "
            f"{flipped} hand, {errors[0]:.2f} mm as a {given} hand; "
            + ("drop --left" if scan.is_left else "pass --left (is_left)"),
            ScanFitWarning,
            stacklevel=2,
        )
    return result


def registration_keypoints(
    layer: ManoLayer, vertices: np.ndarray, joints: np.ndarray | None = None
) -> np.ndarray:
    """(21, 3) OpenPose keypoints of a registration: its posed joints ``joints (16, 3)``
    (``J_transformed``; default ``J_regressor @ vertices``) + its tip vertices (V, 3)."""
    v = np.asarray(vertices, dtype=np.float64)
    if v.shape != (layer.num_vertices, 3):
        raise ScanFitError(
            f"registration: {v.shape[0]} vertices, the MANO-format model has {layer.num_vertices}"
        )
    if joints is None:
        joints = layer.J_regressor.double().cpu().numpy() @ v
    tips = v[layer.tip_vertex_ids.cpu().numpy()]
    return np.concatenate([np.asarray(joints, dtype=np.float64), tips])[MANO21_TO_OPENPOSE]


# --------------------------------------------------------------------------------------------
# PHRIT
# --------------------------------------------------------------------------------------------
@dataclass
class PhritFit:
    """A fitted PHRIT hand in the fitting frame (metres, right hand).

    keypoints (21, 3), gamma (S,), vertices (V, 3), faces (F, 3) of the output layer; quality;
    history (the objective per step); start_keypoints (21, 3) where the fit began; scale (the
    fitted global scale about the wrist: the mesh is ``scale`` × the layer's hand for the
    keypoints scaled by 1 / ``scale`` about the wrist, :func:`scaled_hand`).
    """

    keypoints: np.ndarray
    gamma: np.ndarray
    vertices: np.ndarray
    faces: np.ndarray
    start_keypoints: np.ndarray
    quality: FitQuality | None = None
    history: list[float] = field(default_factory=list)
    scale: float = 1.0


def scaled_hand(layer, keypoints: Tensor, gamma: Tensor, scale, **kwargs) -> Tensor:
    """(B, V, 3) vertices of ``layer``'s hand at ``keypoints`` (B, 21, 3) and ``gamma`` (B, S)
    scaled by ``scale`` (a float or a tensor broadcasting to (B, 1, 1)) about each hand's
    wrist: the layer evaluated at the keypoints scaled by 1 / ``scale`` about the wrist, its
    vertices scaled back. The bones keep the lengths ``keypoints`` give; the girth of every
    part (which the layer takes from γ alone) scales by ``scale`` -- a hand thicker or thinner
    for its size than the training subjects."""
    wrist = keypoints[:, :1]
    inner = wrist + (keypoints - wrist) / scale
    return wrist + scale * (layer(inner, gamma, **kwargs).vertices - wrist)


def _check_start_keypoints(keypoints: Any, name: str) -> Tensor:
    kp = torch.as_tensor(np.asarray(keypoints, dtype=np.float64))
    if kp.shape != (21, 3):
        raise ScanFitError(f"{name}: expected (21, 3) keypoints, got {tuple(kp.shape)}")
    validate_keypoints(kp, name=name, level0_frames="propagate")
    sanity_check_hands(kp, False, name=name)
    return kp


def fit_phrit(
    layer,
    scan: Scan,
    keypoints: Any,
    config: ScanFitConfig | None = None,
    output_layer=None,
    check: bool = True,
) -> PhritFit:
    """Fit PHRIT's keypoints and γ jointly to ``scan`` from ``keypoints (21, 3)`` (fitting
    frame, metres) and the mean trained γ (step 4 of the protocol), then mesh it.

    Args:
        layer: the :class:`~phrit.layer.model.HandModel` the fit runs on (its canonical mesh at
            ``config.fit_resolution`` is enough).
        scan: the prepared scan; its ``inlier`` mask (from :func:`fit_lbs`) is used.
        output_layer: the layer of the output mesh (default ``layer``); same network.
        check: raise :class:`ScanFitError` for a fit that explains too little of the scan.
    """
    config = config or ScanFitConfig()
    output_layer = output_layer or layer
    net = layer.network
    dt, dev = layer.dtype, layer.canonical_vertices.device
    name = f"{scan.name}: start keypoints"
    start = _check_start_keypoints(keypoints, name).numpy()
    if scan.inlier is None or scan.inlier.sum() < MIN_SCAN_POINTS:
        raise ScanFitError(f"{scan.name}: fewer than {MIN_SCAN_POINTS} inlier points to fit")
    frame = _keypoint_frame(start, name)  # fitted in the frame of the start keypoints' palm
    kp0 = torch.as_tensor(frame.local(start), dtype=dt, device=dev)
    rng = np.random.default_rng(config.seed + 2)
    pts_np, nrm_np = _sample(scan, config.num_points, rng)
    pts_np, nrm_np = frame.local(pts_np), frame.turn(nrm_np)
    pts = torch.as_tensor(pts_np, dtype=dt, device=dev)
    nrm = torch.as_tensor(nrm_np, dtype=dt, device=dev)
    faces = layer.faces()
    part_of_vertex = layer.skinning_weights.argmax(1)
    length0 = bone_lengths(kp0[None]).detach()
    delta = torch.zeros(21, 3, dtype=dt, device=dev, requires_grad=True)  # mm
    gamma = net.mean_code().detach().clone()[None].requires_grad_(True)
    log_scale = torch.zeros((), dtype=dt, device=dev, requires_grad=config.fit_scale)
    groups = [
        {"params": [delta], "lr": config.lr_keypoints_mm},
        {"params": [gamma], "lr": config.lr_gamma},
    ]
    if config.fit_scale:
        groups.append({"params": [log_scale], "lr": config.lr_log_scale})
    optim = torch.optim.Adam(groups)
    sched = _decayed(optim, config.steps)
    history, pairs = [], None
    gen = torch.Generator(device=dev).manual_seed(config.seed)
    with layer.frozen():  # the inputs' gradients only (and the fused kernel's backward)
        for step in range(config.steps):
            kp = (kp0 + delta / MM_PER_M)[None]
            scale = log_scale.exp()
            verts = scaled_hand(layer, kp, gamma, scale, sanity_checks=False)[0]
            if step % 10 == 0:
                pairs = _Pairs(verts, pts_np, config.visible_mm)
                parts = part_of_vertex[pairs.s2m][None]
                index, mask = group_by_part(parts, NUM_PARTS, cap=config.sdf_cap, generator=gen)
                grouped_pts = gather_grouped(pts[None], index)
                grouped_nrm = gather_grouped(nrm[None], index)
            t = _surface_terms(verts, faces, pts, nrm, pairs, scan.normals_estimated)
            e_sdf = e_sdf_n = verts.new_zeros(())
            if (
                config.w_sdf > 0
            ):  # in the scaled hand's frame: f(x) = scale f'(wrist + (x - wrist) / scale)
                wrist = kp[:, :1]
                feats = net.skeleton(wrist + (kp - wrist) / scale)
                cond = net.conditioning(feats, gamma)
                inner = wrist[:, None] + (grouped_pts - wrist[:, None]) / scale
                sdf, grad, _ = net.deformed_sdf(inner, feats.part_frames, cond)
                m = mask.to(dt)
                gnorm = grad.norm(dim=-1).clamp_min(1e-3)
                e_sdf = (_huber(scale * sdf * MM_PER_M / gnorm) * m).sum() / m.sum()
                cos = (grad * grouped_nrm).sum(-1) / gnorm
                e_sdf_n = ((1 - (cos.abs() if scan.normals_estimated else cos)) * m).sum() / m.sum()
            bones = ((torch.log(bone_lengths(kp) / length0)) ** 2).mean()
            loss = (
                config.w_sdf * e_sdf
                + t["scan_to_model"]
                + config.w_model_to_scan * t["model_to_scan"]
                + config.w_normal * (t["normal"] + e_sdf_n) / (2 if config.w_sdf > 0 else 1)
                + config.w_bone * bones
                + config.w_keypoint * (delta**2).sum(-1).mean()
                + config.w_gamma * gamma.norm(dim=-1).mean()
                + config.w_log_scale * log_scale**2
            )
            optim.zero_grad()
            loss.backward()
            optim.step()
            sched.step()
            history.append(float(loss.detach()))
    kp = (kp0 + delta.detach() / MM_PER_M)[None]
    scale = float(log_scale.detach().exp())
    with torch.no_grad():
        odt = output_layer.dtype
        v = scaled_hand(
            output_layer, kp.to(odt), gamma.detach().to(odt), scale, sanity_checks=False
        )[0]
    v = frame.world(v.double().cpu().numpy())
    f = output_layer.faces().cpu().numpy()
    kp = frame.world(kp[0].double().cpu().numpy())
    result = PhritFit(
        kp,
        gamma.detach()[0].double().cpu().numpy(),
        v,
        f,
        start,
        fit_quality(v, f, scan, config.explained_mm, kp),
        history,
        scale,
    )
    if check:
        check_fit(result.quality, scan, "PHRIT fit", config)
    return result


def _finite_or_nan(x: float) -> float:
    return x if math.isfinite(x) else float("nan")


def scan_metrics(vertices: np.ndarray, faces: np.ndarray, scan: Scan) -> dict:
    """The paper's four numbers (mm) of a fitted mesh against the whole scan (fitting frame):
    :func:`phrit.benchmarks.metrics.pointcloud_metrics`, V2S fit -> scan only for a mesh scan."""
    m = pointcloud_metrics(vertices, faces, scan.points, scan.faces)
    return {k: _finite_or_nan(float(v)) for k, v in m.items()}
