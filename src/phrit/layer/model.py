"""The PHRIT hand model: networks + canonical template (training), and the inference layer.

Paper §3.1 and §3.3; SPEC §3. Two plain ``nn.Module`` classes, no Lightning inside:

* :class:`PhritNetwork` holds RefNet ``f``, the part DeformNets ``g_i`` and InvDeformNets
  ``g_i⁻¹`` (one part-batched module each), the global bone encoder, the per-identity shape-code
  table γ, and the canonical template (the MANO-format model's rest mesh, skinning weights and
  skeleton ``K̄``) as buffers, so that a checkpoint is self-contained.
* :class:`HandModel` is the layer users import: marching cubes on ``f`` once, skinning weights
  upsampled from the template to the new vertices, then
  ``keypoints (B, 21, 3), γ (B, 128) -> vertices (B, V, 3)``, differentiable w.r.t. both.

Shape letters
-------------
``B`` hands, ``P`` = 16 parts (or slots, see below), ``N`` points per part, ``T`` template
vertices, ``V`` canonical-mesh vertices, ``F`` faces, ``C`` conditioning width (166),
``S`` = 128 shape-code width, ``L`` slots of the inference layout, ``Q`` points per slot.

Frames (SPEC §3)
----------------
``D_i`` = ``LCS_i`` of the input skeleton (``skeleton_features(...).part_frames``, part-local ->
world) and ``C_i`` = the same construction on the canonical skeleton ``K̄`` (the template's
joints). Training query of a scan point ``x`` on part ``i``: ``x_c = C_i · g_i⁻¹(D_i⁻¹ x)``,
then ``f(x_c)``. Inference for a canonical vertex ``v``: ``v'_i = D_i · g_i(C_i⁻¹ v)``, blended
``v' = Σ_i w_i v'_i`` over the vertex's parts with non-negligible weight.

Choices made here (the paper and SPEC leave them open)
------------------------------------------------------
* Level-0 finger frames use ``level0_frames="propagate"`` by default (the minimal rotation from
  the palmar frame, as HALO's code does): SPEC's reference-normal rule flips by 180° about the
  bone at 90° MCP flexion (a fist), which would tear the deformation there. Canonical and posed
  frames always use the same rule (it is a network hyper-parameter, saved in checkpoints).
* The canonical template is the MANO-format model's ``v_template`` (zero pose, mean shape), its
  skeleton ``K̄`` = ``J_regressor @ v_template`` + the tip vertices, in OpenPose order.
* The inference-time shape code for "no γ" is the mean of the trained identities' codes
  (:meth:`PhritNetwork.mean_code`), the paper's skeleton-driven setting.
* Inference layout: each vertex's (part, weight) pairs are grouped by part and cut into slots of
  at most ``slot_size`` points, one DeformNet call over all slots (``parts`` selects each slot's
  network), so nothing is padded to the largest part. ``slot_size`` 128 (was 1024): each part's
  last slot is padded, and the padded points cost as much as live ones; at 76³ (9,756 vertices,
  24,379 live pairs) 1024 evaluated 32,768 points, 128 evaluates 25,472 (~20 % less time, no
  measurable cost from the extra slots).
* Fast inference path (:class:`HandModel`, :func:`node_layout`): the per-part displacement
  ``g_i(y) - y`` is a smooth field, so it is evaluated (with its Jacobian) on a coarse node
  mesh (marching cubes at 56³) and interpolated to the dense mesh; the rigid part ``D_i C_i⁻¹``
  is applied exactly. ``exact=True`` evaluates every (vertex, part) pair as the paper does.
* Fused inference path (:mod:`phrit.nets.fused`): without autograd on CPU the default is every
  (vertex, part) pair through a compiled kernel (the exact path's function, float32 round-off
  apart), faster than both torch paths; the node path serves autograd with a trainable
  DeformNet. Where the kernel would run but is unavailable (no C compiler and no built
  library, no writable cache, a failed build: :func:`phrit.nets.fused.unavailable_reason`),
  the layer runs the **exact** torch path in its place and warns once per process
  (:class:`KernelFallbackWarning`), rather than the node path: the node path is up to 0.24 mm
  from the exact result on trained checkpoints (5× :data:`FAST_PATH_TOLERANCE_M`), and the
  exact path costs only 2.7-3.1× the node path's forward time at the default sizes (128³,
  batch 1 / 64: 74 ms / 4.6 s against 27 ms / 1.5 s, ``make bench`` on 2 idle threads; the
  fused kernel 13 ms / 0.54 s) and 0.9-2.0× its forward + backward when fitting (batch 1 / 8).
* Left hands: keypoints are mirrored ``x -> -x`` (right-hand space), deformed, and the vertices
  mirrored back; :meth:`HandModel.faces` reverses the winding for left hands so that normals
  still point outward.
"""

from __future__ import annotations

import hashlib
import warnings
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from phrit.conventions import BONE_END, BONE_START, NUM_PARTS, PART_BONE
from phrit.layer.mesh import extract_mesh, sparse_weights, upsample_weights
from phrit.layer.skeleton import (
    SkeletonFeatures,
    invert_frames,
    mirror_keypoints,
    parse_is_left,
    sanity_check_hands,
    skeleton_features,
    transform_points,
)
from phrit.nets import DeformNet, GlobalBoneEncoder, RefNet, ShapeCodes, part_conditioning

__all__ = [
    "FAST_PATH_TOLERANCE_M",
    "HandModel",
    "HandOutput",
    "KernelFallbackWarning",
    "PointCorrespondence",
    "PhritNetwork",
    "layer_paths",
    "node_layout",
    "template_keypoints",
    "VertexCorrespondence",
]


#: Salt of the canonical-mesh cache key: changes whenever the extraction rule does (now: capped
#: at the canonical box, ``extract_mesh(close_at_bounds=True)``), so stale caches are rebuilt.
_CANONICAL_MESH_RULE = b"marching-cubes/largest-component/closed-at-bounds"

#: The default path's accuracy target (metres): the largest distance of a vertex from the exact
#: evaluation, measured on the trained default checkpoint by ``scripts/bench_layer.py``. The
#: fused kernel is ~3e-5 mm off; the node path (under autograd) 0.085-0.112 mm on today's
#: default at 128³ (see :class:`HandModel`).
FAST_PATH_TOLERANCE_M = 5e-5

#: How many :meth:`HandModel.forward` calls took each path in this process (:func:`layer_paths`).
_PATHS_RUN: dict[str, int] = {}
#: Whether a forward ran the exact path in place of the unavailable kernel (warned once).
_KERNEL_MISSING = {"warned": False}


class KernelFallbackWarning(UserWarning):
    """The fused kernel is unavailable; the layer runs the exact torch path (slower)."""


def _warn_kernel_missing() -> None:
    """Warn, once per process, that the exact path stands in for the fused kernel, and why."""
    if _KERNEL_MISSING["warned"]:
        return
    _KERNEL_MISSING["warned"] = True
    from phrit.nets import fused

    warnings.warn(
        f"the fused kernel is unavailable ({fused.unavailable_reason()}); the hand layer runs "
        "its exact torch path instead: the same vertices, 2.5-9x slower than the kernel (about "
        "3x the node path, which would be up to 0.24 mm off)",
        KernelFallbackWarning,
        stacklevel=3,
    )


def layer_paths() -> str:
    """The paths :class:`HandModel` forwards took in this process, for a CLI's summary line:
    ``"layer path: fused"``, ``"layer path: exact (fused kernel unavailable: <why>)"``,
    ``"layer path: fused, exact"``, or ``"layer path: none"`` before any forward."""
    paths = sorted(_PATHS_RUN, key=lambda p: (-_PATHS_RUN[p], p))
    text = "layer path: " + (", ".join(paths) or "none")
    if _KERNEL_MISSING["warned"]:
        from phrit.nets import fused

        text += f" (fused kernel unavailable: {fused.unavailable_reason()})"
    return text


def template_keypoints(v_template, j_regressor, tip_vertex_ids) -> np.ndarray:
    """(21, 3) OpenPose keypoints of a rest mesh: ``J_regressor @ v`` + tip vertices."""
    from phrit.mano import registration_keypoints

    v = np.asarray(v_template, dtype=np.float64)
    return registration_keypoints(v, None, j_regressor, np.asarray(tip_vertex_ids))


class PhritNetwork(nn.Module):
    """RefNet + DeformNets + InvDeformNets + bone encoder + shape codes + the canonical template.

    Args:
        template_vertices: (T, 3) rest mesh (zero pose, mean shape), metres.
        template_faces: (F, 3) its triangles.
        template_weights: (T, 16) its skinning weights (MANO joint order = part order).
        canonical_keypoints: (21, 3) its skeleton ``K̄`` (OpenPose order).
        num_identities: rows of the shape-code table (training subjects).
        refnet, deformnet: keyword arguments of :class:`~phrit.nets.RefNet` (``centre`` is the
            template's centroid) and :class:`~phrit.nets.DeformNet`.
        inv_deformnet: those of the InvDeformNets (default: the same as ``deformnet``).
        bone_encoder: keyword arguments of :class:`~phrit.nets.GlobalBoneEncoder`.
        level0_frames: the skeleton's level-0 frame rule (see the module docstring).
        box_padding: the canonical box (marching cubes, off-surface samples) is the template's
            bounding box grown by this fraction of its extent on each side.
    """

    def __init__(
        self,
        template_vertices,
        template_faces,
        template_weights,
        canonical_keypoints,
        num_identities: int,
        refnet: dict | None = None,
        deformnet: dict | None = None,
        inv_deformnet: dict | None = None,
        bone_encoder: dict | None = None,
        level0_frames: str = "propagate",
        box_padding: float = 0.15,
    ) -> None:
        super().__init__()
        tv = torch.as_tensor(np.asarray(template_vertices), dtype=torch.float32)
        tf = torch.as_tensor(np.asarray(template_faces), dtype=torch.int64)
        tw = torch.as_tensor(np.asarray(template_weights), dtype=torch.float32)
        kp = torch.as_tensor(np.asarray(canonical_keypoints), dtype=torch.float32)
        if tv.ndim != 2 or tv.shape[1] != 3:
            raise ValueError(f"template_vertices: expected (T, 3), got {tuple(tv.shape)}")
        if tw.shape != (tv.shape[0], NUM_PARTS):
            raise ValueError(
                f"template_weights: expected ({tv.shape[0]}, {NUM_PARTS}), got {tuple(tw.shape)}"
            )
        if kp.shape != (21, 3):
            raise ValueError(f"canonical_keypoints: expected (21, 3), got {tuple(kp.shape)}")
        self.level0_frames = level0_frames
        self.register_buffer("template_vertices", tv)
        self.register_buffer("template_faces", tf)
        self.register_buffer("template_weights", tw)
        self.register_buffer("canonical_keypoints", kp)
        feats = skeleton_features(kp, level0_frames=level0_frames)
        self.register_buffer("canonical_frames", feats.part_frames.clone())  # (16, 4, 4)
        lo, hi = tv.min(0).values, tv.max(0).values
        pad = box_padding * (hi - lo)
        self.register_buffer("canonical_bounds", torch.stack([lo - pad, hi + pad]))  # (2, 3)
        self.refnet = RefNet(centre=tv.mean(0), **(refnet or {}))
        self.deform = DeformNet(**(deformnet or {}))
        self.inv_deform = DeformNet(**(inv_deformnet or deformnet or {}))
        self.bone_encoder = GlobalBoneEncoder(**(bone_encoder or {}))
        self.shape_codes = ShapeCodes(num_identities)

    @classmethod
    def from_state_dict(cls, config: dict, state_dict: dict) -> PhritNetwork:
        """Rebuild from a saved ``config`` (the constructor's keyword arguments without the
        template) and a ``state_dict`` (which carries the template buffers)."""
        net = cls(
            state_dict["template_vertices"].numpy(),
            state_dict["template_faces"].numpy(),
            state_dict["template_weights"].numpy(),
            state_dict["canonical_keypoints"].numpy(),
            num_identities=state_dict["shape_codes.embedding.weight"].shape[0],
            **config,
        )
        net.load_state_dict(state_dict)
        return net

    # ---------------------------------------------------------------------------------------
    def skeleton(self, keypoints: Tensor, is_left: bool | Tensor = False) -> SkeletonFeatures:
        """:func:`~phrit.layer.skeleton.skeleton_features` of ``keypoints (B, 21, 3)``
        (validated)."""
        return skeleton_features(keypoints, is_left=is_left, level0_frames=self.level0_frames)

    def mean_code(self) -> Tensor:
        """(S,) the mean of the trained identities' shape codes."""
        return self.shape_codes.embedding.weight.mean(0)

    def conditioning(self, feats: SkeletonFeatures, gamma: Tensor) -> Tensor:
        """``[θ_i ⊕ γ ⊕ F_g ⊕ L_i]`` ``(B, 16, C)`` for batched features and ``gamma (B, S)``."""
        return part_conditioning(
            feats.local_pose,
            feats.pose_mask,
            feats.part_lengths,
            feats.length_mask,
            self.bone_encoder(feats.bone_lengths),
            gamma,
        )

    def to_canonical(self, points: Tensor, frames: Tensor, cond: Tensor) -> tuple[Tensor, Tensor]:
        """Training query: deformed points ``(B, P, N, 3)`` (world) of part ``p`` -> canonical.

        ``frames (B, P, 4, 4)`` are the posed ``D_i``. Returns ``(x_c (B, P, N, 3)`` in the
        canonical global frame, ``y (B, P, N, 3)`` = ``g⁻¹(D⁻¹ x)`` in the canonical part frames).
        """
        local = transform_points(invert_frames(frames), points)
        y = self.inv_deform(local, cond)
        return transform_points(self.canonical_frames, y), y

    def deformed_sdf(
        self, points: Tensor, frames: Tensor, cond: Tensor, create_graph: bool = True
    ) -> tuple[Tensor, Tensor, Tensor]:
        """``f(C_i g_i⁻¹(D_i⁻¹ x))`` and its gradient w.r.t. the deformed point ``x``.

        Returns ``(sdf (B, P, N), grad (B, P, N, 3)`` world frame, ``y (B, P, N, 3))``.
        """
        with torch.enable_grad():
            x = points if points.requires_grad else points.detach().requires_grad_(True)
            xc, y = self.to_canonical(x, frames, cond)
            sdf = self.refnet(xc)
            (grad,) = torch.autograd.grad(
                sdf, x, grad_outputs=torch.ones_like(sdf), create_graph=create_graph
            )
        return sdf, grad, y

    #: Cells per axis of :meth:`canonical_weights`' grid over the canonical box.
    WEIGHT_GRID = 48

    def _weight_grid(self) -> Tensor:
        """``(16, 1, R, R, R)`` the template's skinning weights at the closest template-surface
        point (:func:`phrit.layer.mesh.upsample_weights`, the layer's upsampling), on an ``R`` =
        :attr:`WEIGHT_GRID` grid over the canonical box, indexed ``[part, 0, z, y, x]``
        (``grid_sample``'s order); built once per device (~2 s), not saved."""
        from phrit.layer.mesh import upsample_weights

        cache = self.__dict__.setdefault("_weight_grid_cache", {})
        dev = self.canonical_bounds.device
        if dev not in cache:
            lo, hi = self.canonical_bounds.detach().cpu().double().numpy()
            r = self.WEIGHT_GRID
            axes = [np.linspace(lo[a], hi[a], r) for a in range(3)]
            z, y, x = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
            w = upsample_weights(
                np.stack([x, y, z], axis=-1).reshape(-1, 3),
                self.template_vertices.detach().cpu().double().numpy(),
                self.template_faces.cpu().numpy(),
                self.template_weights.detach().cpu().double().numpy(),
            )
            grid = torch.as_tensor(w.T.reshape(NUM_PARTS, 1, r, r, r), dtype=torch.float32)
            cache[dev] = grid.to(dev)
        return cache[dev]

    def canonical_weights(self, xc: Tensor) -> Tensor:
        """The template's skinning weights at canonical points ``xc (..., 3)`` metres ->
        ``(..., 16)``, no autograd: those of the closest template-surface point
        (:func:`phrit.layer.mesh.upsample_weights`, how the inference layer weights its canonical
        vertices; ~40 ms per 16k points on CPU). :meth:`grid_weights` reads them trilinearly
        from a grid, for many points at once."""
        from phrit.layer.mesh import upsample_weights

        pts = xc.detach().reshape(-1, 3).cpu().double().numpy()
        if len(pts) == 0:
            return xc.new_zeros(*xc.shape[:-1], NUM_PARTS)
        w = upsample_weights(
            pts,
            self.template_vertices.detach().cpu().double().numpy(),
            self.template_faces.cpu().numpy(),
            self.template_weights.detach().cpu().double().numpy(),
        )
        out = torch.as_tensor(w, dtype=xc.dtype, device=xc.device)
        return out.reshape(*xc.shape[:-1], NUM_PARTS)

    def grid_weights(self, xc: Tensor, dtype: torch.dtype) -> Tensor:
        """Trilinear weights ``(N, 16)`` on :meth:`_weight_grid` at ``xc (N, 3)`` (clamped at
        the box), sampled in ``dtype``; differentiable in ``xc``. Approximate where the closest
        template point jumps between fingers: measured at a 48³ layer's vertices on the tiny
        test world, the L1 distance to :meth:`canonical_weights` is 0.006 at the median, 0.11
        at the 95th percentile."""
        lo, hi = self.canonical_bounds.to(xc.dtype)
        unit = (2 * (xc - lo) / (hi - lo) - 1).to(dtype).reshape(1, -1, 1, 1, 3)
        grid = self._weight_grid().to(dtype)
        out = torch.nn.functional.grid_sample(
            grid.view(1, NUM_PARTS, *grid.shape[2:]),
            unit,
            mode="bilinear",
            padding_mode="border",
            align_corners=True,
        )  # (1, 16, N, 1, 1)
        return out[0, :, :, 0, 0].T

    def canonical_mesh(self, resolution: int, chunk: int = 65536) -> tuple[np.ndarray, np.ndarray]:
        """Marching cubes on ``f`` over the canonical box: vertices (V, 3), faces (F, 3);
        watertight (a surface the box cuts is capped at the box, ``close_at_bounds``)."""
        lo, hi = self.canonical_bounds.detach().cpu().numpy().astype(np.float64)
        device = self.canonical_bounds.device
        return extract_mesh(
            self.refnet, lo, hi, resolution, chunk=chunk, device=device, close_at_bounds=True
        )


@dataclass
class HandOutput:
    """Output of :class:`HandModel`: ``vertices (B, V, 3)`` metres, ``faces (F, 3)`` (or
    ``(B, F, 3)`` when ``is_left`` was a per-hand tensor), the input ``keypoints (B, 21, 3)``."""

    vertices: Tensor
    faces: Tensor
    keypoints: Tensor


@dataclass
class VertexCorrespondence:
    """Where every output vertex of :class:`HandModel` sits in the canonical space and on the
    template (the network's MANO-format rest mesh ``template_vertices (T, 3)`` /
    ``template_faces (G, 3)``), the same for every hand, pose, shape code and side:

    * ``canonical`` ``(V, 3)`` metres: the canonical-mesh vertex the output vertex is deformed
      from (right-hand canonical space; a left hand's vertex ``v`` is the mirror image of the
      deformed ``canonical[v]``).
    * ``face`` ``(V,)`` int64: the template face holding the template-surface point closest to
      ``canonical[v]``; ``barycentric`` ``(V, 3)``: its coordinates in that face's corners
      ``template_faces[face]`` (non-negative, summing to 1), so the point is
      ``Σ_k barycentric[v, k] · template_vertices[template_faces[face[v], k]]``.
    """

    canonical: Tensor
    face: Tensor
    barycentric: Tensor


@dataclass
class PointCorrespondence:
    """Posed points mapped to the canonical space (:meth:`HandModel.canonical_points`), for
    ``B`` hands of ``N`` points:

    * ``canonical`` ``(B, N, 3)`` metres, right-hand canonical space (a left hand's points are
      mirrored first), differentiable w.r.t. the points, keypoints and γ;
    * ``part`` ``(B, N)`` int64: the part whose inverse map gave it (the combination rule of
      :meth:`HandModel.sdf`);
    * ``face`` ``(B, N)`` int64 and ``barycentric`` ``(B, N, 3)``: the closest template-surface
      point to ``canonical``, as in :class:`VertexCorrespondence` (not differentiable);
    * ``sdf`` ``(B, N)`` metres: the signed distance :meth:`HandModel.sdf` returns.
    """

    canonical: Tensor
    part: Tensor
    face: Tensor
    barycentric: Tensor
    sdf: Tensor


def template_location(points, template_vertices, template_faces) -> tuple[np.ndarray, np.ndarray]:
    """The closest template-surface point of each of ``points (N, 3)``: its face ``(N,)`` int64
    and barycentric coordinates ``(N, 3)`` (clipped to the face, summing to 1)."""
    from phrit.layer.mesh import barycentric_coordinates

    tv = np.asarray(template_vertices, dtype=np.float64)
    tf = np.asarray(template_faces, dtype=np.int64)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0:
        return np.zeros(0, np.int64), np.zeros((0, 3))
    from phrit.geometry.closest import closest_points_on_mesh

    _, closest, face = closest_points_on_mesh(pts, tv, tf)
    bary = np.clip(barycentric_coordinates(closest, tv[tf[face]]), 0.0, 1.0)
    return face, bary / bary.sum(axis=1, keepdims=True)


def _slot_layout(idx: np.ndarray, val: np.ndarray, slot_size: int):
    """Group (vertex, part, weight) triples by part into slots of at most ``slot_size``.

    Returns ``slot_part (L,)``, ``slot_vertex (L, Q)``, ``slot_weight (L, Q)`` (0 on padding,
    whose vertex index is 0)."""
    v_ids = np.repeat(np.arange(idx.shape[0]), idx.shape[1])
    parts, weights = idx.reshape(-1), val.reshape(-1)
    live = weights > 0
    v_ids, parts, weights = v_ids[live], parts[live], weights[live]
    order = np.argsort(parts, kind="stable")
    v_ids, parts, weights = v_ids[order], parts[order], weights[order]
    slot_part, slot_vertex, slot_weight = [], [], []
    for p in np.unique(parts):
        sel = np.flatnonzero(parts == p)
        for start in range(0, len(sel), slot_size):
            chunk = sel[start : start + slot_size]
            sv = np.zeros(slot_size, dtype=np.int64)
            sw = np.zeros(slot_size, dtype=np.float64)
            sv[: len(chunk)], sw[: len(chunk)] = v_ids[chunk], weights[chunk]
            slot_part.append(p)
            slot_vertex.append(sv)
            slot_weight.append(sw)
    return np.array(slot_part), np.stack(slot_vertex), np.stack(slot_weight)


@dataclass
class NodeLayout:
    """The fast path's precomputed interpolation (see :class:`HandModel`), all numpy.

    ``slot_part (L,)``; ``slot_points (L, Q, 3)`` part-local node points (padding: the part
    frame's origin, referenced by no row); ``matrix`` a scipy CSR ``(V, 4·(16 + L·Q))`` whose
    row ``v`` gives vertex ``v`` as ``Σ_j coef_j Φ_j``, ``Φ`` the per-hand ``(16 + L·Q, 4, 3)``
    stack of the 16 parts' ``[t_i; R_iᵀ]`` (``D_i = [R_i, t_i]``) and of every node slot's
    ``[δ R_iᵀ; J R_iᵀ]``; ``num_nodes`` the evaluated (node, part) pairs; ``num_exact`` the
    dense vertices evaluated as their own node (too far from the node mesh).
    """

    slot_part: np.ndarray
    slot_points: np.ndarray
    matrix: object
    num_nodes: int
    num_exact: int


def node_layout(
    vertices: np.ndarray,
    idx: np.ndarray,
    val: np.ndarray,
    node_vertices: np.ndarray,
    node_faces: np.ndarray,
    inv_canonical: np.ndarray,
    max_node_distance: float,
    slot_size: int,
) -> NodeLayout:
    """The fast path's interpolation of the per-part deformation from a coarse node mesh.

    For dense vertex ``v`` (``(V, 3)`` canonical, sparse weights ``idx, val (V, K)``) with
    nearest node-mesh point ``p̄ = Σ_k λ_k c_k`` on face ``(c_0, c_1, c_2)`` (``node_vertices
    (M, 3)``, ``node_faces (G, 3)``) and part ``i`` (part-local coordinates ``y = C_i⁻¹ ·``,
    ``inv_canonical (16, 4, 4)``), the displacement ``δ_i = g_i(y) - y`` is

        ``δ_i(y_v) ≈ Σ_k λ_k [δ_i(y_k) + (½ (y_p̄ - y_k) + (y_v - y_p̄)) J_i(y_k)]``

    with ``J_i = ∂δ_i/∂y`` (rows = input axes): the mean of the barycentric interpolation and of
    the corners' first-order Taylor expansions, whose second-order errors are equal and opposite
    (third-order accurate in the node spacing along the surface), plus a first-order step off
    the node mesh. Vertices farther than ``max_node_distance`` (metres) from the node mesh (a
    gap between fingers the coarse mesh closes) are nodes themselves (exact). Node-part pairs
    are those some dense (vertex, part) pair needs, grouped by part into slots of
    ``slot_size``.
    """
    import scipy.sparse as sp

    from phrit.geometry.closest import closest_points_on_mesh
    from phrit.layer.mesh import barycentric_coordinates

    v = np.asarray(vertices, dtype=np.float64)
    nv = np.asarray(node_vertices, dtype=np.float64)
    nf = np.asarray(node_faces, dtype=np.int64)
    dist, foot, face = closest_points_on_mesh(v, nv, nf)
    corners = nf[face]  # (V, 3)
    lam = np.clip(barycentric_coordinates(foot, nv[corners]), 0.0, None)
    lam /= lam.sum(axis=1, keepdims=True)
    far = np.flatnonzero(dist > max_node_distance)
    points = np.concatenate([nv, v[far]])  # node points, canonical
    corners[far] = (len(nv) + np.arange(len(far)))[:, None]
    lam[far] = [1.0, 0.0, 0.0]
    foot = (lam[:, :, None] * points[corners]).sum(1)
    foot[far] = v[far]
    # live (vertex, part, weight) triples, then their (corner node, part) pairs
    live = val > 0
    pv, pk = np.nonzero(live)
    pi, pw = idx[pv, pk], val[pv, pk]
    node_part = corners[pv] * 16 + pi[:, None]  # (n, 3) keys
    keys, inverse = np.unique(node_part.reshape(-1), return_inverse=True)
    k_node, k_part = keys // 16, keys % 16
    slot_part, slot_of_key = [], np.empty(len(keys), np.int64)
    for p in np.unique(k_part):
        sel = np.flatnonzero(k_part == p)
        for start in range(0, len(sel), slot_size):
            chunk = sel[start : start + slot_size]
            slot_of_key[chunk] = len(slot_part) * slot_size + np.arange(len(chunk))
            slot_part.append(p)
    slot_part = np.array(slot_part, dtype=np.int64)
    rot, trans = inv_canonical[:, :3, :3], inv_canonical[:, :3, 3]

    def local(x, parts):
        return np.einsum("nab,nb->na", rot[parts], x) + trans[parts]

    local_nodes = np.zeros((len(slot_part) * slot_size, 3))  # padding: the part frame's origin
    local_nodes[slot_of_key] = local(points[k_node], k_part)
    y_v = local(v[pv], pi)  # (n, 3)
    y_foot = local(foot[pv], pi)
    y_k = local_nodes[slot_of_key[inverse.reshape(-1, 3)]]  # (n, 3 corners, 3)
    lam_p = lam[pv]  # (n, 3)
    u = lam_p[:, :, None] * (0.5 * (y_foot[:, None] - y_k) + (y_v - y_foot)[:, None])
    # rows: rigid [w, w y_v] on part columns, corners [w λ, w u] on node columns
    n_pairs = len(pv)
    col_rigid = (4 * pi)[:, None] + np.arange(4)  # (n, 4)
    val_rigid = pw[:, None] * np.concatenate([np.ones((n_pairs, 1)), y_v], axis=1)
    node_col = 16 + slot_of_key[inverse.reshape(-1, 3)]  # (n, 3)
    col_node = (4 * node_col)[:, :, None] + np.arange(4)  # (n, 3, 4)
    val_node = pw[:, None, None] * np.concatenate([lam_p[:, :, None], u], axis=2)
    rows = np.concatenate([np.repeat(pv, 4), np.repeat(pv, 12)])
    cols = np.concatenate([col_rigid.reshape(-1), col_node.reshape(-1)])
    vals = np.concatenate([val_rigid.reshape(-1), val_node.reshape(-1)])
    width = 4 * (16 + len(slot_part) * slot_size)
    matrix = sp.csr_matrix((vals, (rows, cols)), shape=(len(v), width))
    matrix.sum_duplicates()
    return NodeLayout(
        slot_part,
        local_nodes.reshape(len(slot_part), slot_size, 3),
        matrix,
        num_nodes=len(keys),
        num_exact=len(far),
    )


def _first_line(err: BaseException, limit: int = 160) -> str:
    text = (str(err).strip().splitlines() or [""])[0]
    text = text if len(text) <= limit else text[: limit - 3] + "..."
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


def _check_checkpoint(path: Path) -> tuple[dict, dict]:
    """``(hyper-parameters, state dict)`` of a PHRIT training checkpoint, after checking that
    the file is one.

    Every way the file can be unusable (empty, truncated, not a checkpoint, objects that
    ``weights_only`` refuses, another task's checkpoint, a name outside the allow-lists of
    :mod:`phrit.layer.registry`) is a one-line ``ValueError`` naming the file.
    """
    if path.stat().st_size == 0:
        raise ValueError(f"{path}: empty file (0 bytes), not a checkpoint")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except OSError:
        raise
    except Exception as err:  # any failure to deserialise: an unreadable file
        raise ValueError(
            f"{path}: not a readable PyTorch checkpoint (truncated, corrupt, or holding "
            f"objects torch.load(weights_only=True) refuses; {_first_line(err)})"
        ) from None
    if not isinstance(ckpt, dict):
        raise ValueError(
            f"{path}: not a PHRIT training checkpoint (it holds a {type(ckpt).__name__}, "
            "not a dict)"
        )
    hparams, state_dict = ckpt.get("hyper_parameters"), ckpt.get("state_dict")
    if isinstance(hparams, dict):
        other = _other_task(hparams)
        if other:
            raise ValueError(f"{path}: {other}, not a PHRIT layer checkpoint")
    if not isinstance(hparams, dict) or "network" not in hparams:
        raise ValueError(
            f"{path}: not a PHRIT training checkpoint (missing 'hyper_parameters."
            "network', the network config)"
        )
    if not isinstance(hparams["network"], dict):
        raise ValueError(
            f"{path}: not a PHRIT training checkpoint ('hyper_parameters.network' is a "
            f"{type(hparams['network']).__name__}, not a dict)"
        )
    if not isinstance(state_dict, dict):
        raise ValueError(f"{path}: not a PHRIT training checkpoint (missing 'state_dict')")
    if "_instantiator" in hparams:
        raise ValueError(
            f"{path}: 'hyper_parameters._instantiator' names code to run; a PHRIT checkpoint "
            "carries data only"
        )
    if "correspondence" in hparams:
        from phrit.layer.registry import correspondence_builder

        try:
            correspondence_builder(hparams["correspondence"], "hyper_parameters.correspondence")
        except ValueError as err:
            raise ValueError(f"{path}: {err}") from None
    return hparams, state_dict


def _other_task(hparams: dict) -> str | None:
    """What a checkpoint of another of the project's tasks is (with how to load it), from its
    hyper-parameters; None for anything else."""
    network = hparams.get("network")
    if isinstance(network, dict) and "frames" in network and {"loss", "optimizer"} <= set(hparams):
        return (
            "a NASA/HALO occupancy-baseline checkpoint (phrit.tasks.occupancy.OccupancyTask); "
            "load it with phrit.baselines.occupancy.PartOccupancyNetwork.from_checkpoint, or "
            "mesh it in the skeleton-driven benchmark (make bench-yt3d)"
        )
    if {"backbone", "head"} <= set(hparams):
        return (
            "an image-reconstruction checkpoint (phrit.tasks.image_recon.ImageReconTask); "
            "run it with phrit-image"
        )
    return None


#: Buffers of :class:`PhritNetwork` that carry the template (the network is built from them).
_TEMPLATE_BUFFERS = (
    "template_vertices",
    "template_faces",
    "template_weights",
    "canonical_keypoints",
    "shape_codes.embedding.weight",
)


def _network_from_checkpoint(path: Path, map_location) -> PhritNetwork:
    """The network of a :class:`phrit.tasks.hand_model.HandModelTask` checkpoint, built from
    the checkpoint's ``network`` config and state dict alone (the template travels as buffers:
    no Lightning, no MANO-format file, nothing the checkpoint names is called); its failures a
    one-line ``ValueError`` naming ``path``."""
    hparams, state_dict = _check_checkpoint(path)
    prefix = "network."
    state = {k[len(prefix) :]: v for k, v in state_dict.items() if k.startswith(prefix)}
    for key in _TEMPLATE_BUFFERS:
        if not isinstance(state.get(key), Tensor):
            raise ValueError(
                f"{path}: not a PHRIT training checkpoint (no tensor 'state_dict.{prefix}{key}')"
            )
    try:
        network = PhritNetwork.from_state_dict(hparams["network"], state)
    except (TypeError, ValueError, RuntimeError, KeyError, AttributeError, IndexError) as err:
        raise ValueError(
            f"{path}: the checkpoint's config and weights do not build a PHRIT network "
            f"({_first_line(err)})"
        ) from None
    return network.to(map_location)


def _read_mesh_cache(path: Path, digest: str) -> tuple[np.ndarray, np.ndarray] | None:
    """``(vertices, faces)`` of a canonical-mesh cache made for ``digest``; None, with a warning
    naming the file, when it is unreadable (truncated, not an ``.npz``), malformed or made for
    other weights -- the caller then rebuilds it."""
    import warnings

    try:
        with np.load(path, allow_pickle=False) as data:
            stored, v, f = str(data["digest"]), data["vertices"], data["faces"]
    except Exception as err:  # BadZipFile, EOFError, KeyError, ValueError, OSError, ...
        warnings.warn(
            f"{path}: unreadable canonical-mesh cache ({type(err).__name__}: {err}); rebuilding it",
            stacklevel=3,
        )
        return None
    if stored != digest:
        warnings.warn(
            f"{path}: canonical-mesh cache of other RefNet weights or another "
            "extraction rule; rebuilding it",
            stacklevel=3,
        )
        return None
    ok = (
        v.ndim == 2
        and v.shape[1] == 3
        and len(v) > 0
        and np.issubdtype(v.dtype, np.floating)
        and np.isfinite(v).all()
        and f.ndim == 2
        and f.shape[1] == 3
        and len(f) > 0
        and np.issubdtype(f.dtype, np.integer)
        and f.min() >= 0
        and f.max() < len(v)
    )
    if not ok:
        warnings.warn(
            f"{path}: malformed canonical-mesh cache (vertices {v.shape} {v.dtype}, "
            f"faces {f.shape} {f.dtype}); rebuilding it",
            stacklevel=3,
        )
        return None
    return v, f


def _as_tensor(value, name: str) -> Tensor:
    """``value`` as a tensor (a NumPy array converted); anything else is a TypeError naming it."""
    if isinstance(value, np.ndarray):
        value = torch.as_tensor(value)
    if not isinstance(value, Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(value).__name__}")
    return value


class HandModel(nn.Module):
    """PHRIT's differentiable hand layer (paper §3.3).

    Build it with :meth:`from_checkpoint` (a training checkpoint) or :meth:`from_network`.
    The canonical mesh is extracted once at ``resolution`` (the paper's "infinite resolution":
    any value), its vertices get skinning weights upsampled from the template, and per vertex
    only the parts with weight above ``weight_threshold`` (at most ``max_parts``) are evaluated.

    :meth:`forward` has three paths; ``exact=True`` always takes the first, otherwise the
    fastest that applies (:attr:`inference_path` says which):

    * **exact** (the paper's layer): the DeformNets in torch at every live (vertex, part) pair.
    * **fused** (CPU, float32, ``fused=True``, and autograd off or the DeformNet frozen): the
      same pairs through the compiled kernel of :mod:`phrit.nets.fused` (each point through
      all DeformNet stages and the blend in one pass; equal to the exact path to float32
      round-off, ~1e-8 m), with its own backward for the keypoints' and γ's gradients (fitting,
      the image heads' frozen layer). It is built with the system C compiler on first use
      and cached (a cached one is used without a compiler); where it is unavailable the
      exact path runs in its place, with one :class:`KernelFallbackWarning` per process
      (the module docstring says why not the node path). On 2 CPU threads it is
      3-7× faster than the exact path and faster than the node path at 128³ as well, forward
      and backward (``make bench``).
    * **node** (everything else, e.g. under autograd with a trainable DeformNet): the
      DeformNets and their exact Jacobians are evaluated at the vertices of a second, coarse
      canonical mesh (marching cubes at ``node_resolution``, 56: ~5.5k vertices; 48 was
      0.069 mm off over a batch of 64 hands on the calibrated world's default) only, for the
      (node, part) pairs some (vertex, part) pair needs, and interpolated to the dense
      vertices by one precomputed sparse product (:func:`node_layout`: the mean of
      barycentric interpolation and of the corners' first-order Taylor expansions,
      third-order accurate; vertices farther than ``max_node_distance`` from the node mesh,
      between fingers, are nodes themselves). On the 2026-12-15 default checkpoint at 128³ it
      stayed within :data:`FAST_PATH_TOLERANCE_M` of the exact path (0.044 mm); on today's
      (E_norm weight 0.3) it does not: 0.085-0.112 mm over batches of 64 hands, 0.047-0.055
      mm with ``node_resolution=64``, 0.024-0.031 mm with 72 (``scripts/bench_layer.py``
      measures the default's every run; 56 stays the default, as the node buffers' shapes
      are part of saved layers; ``--node-resolutions`` sweeps it). It is built only when it
      needs under 40 % of the exact path's evaluations (a dense mesh much finer than the
      node mesh); otherwise :attr:`has_fast_path` is False and the path is exact.

    Attributes:
        network: the :class:`PhritNetwork` (put in eval mode; its parameters are not frozen,
            so the layer can be fine-tuned).
        canonical_vertices: (V, 3) buffer, the canonical mesh.
        canonical_faces: (F, 3) buffer, outward winding for right hands.
        skinning_weights: (V, 16) buffer, the upsampled weights.
    """

    def __init__(
        self,
        network: PhritNetwork,
        canonical_vertices,
        canonical_faces,
        weight_threshold: float = 1e-3,
        max_parts: int = 4,
        slot_size: int = 128,
        node_resolution: int | None = 56,
        max_node_distance: float = 1e-3,
        node_slot_size: int = 128,
        fused: bool = True,
    ) -> None:
        super().__init__()
        self.network = network.eval()
        self.fused = bool(fused)
        self.weight_threshold, self.max_parts = float(weight_threshold), int(max_parts)
        cv = np.asarray(canonical_vertices, dtype=np.float64)
        cf = np.asarray(canonical_faces, dtype=np.int64)
        weights = upsample_weights(
            cv,
            network.template_vertices.detach().cpu().double().numpy(),
            network.template_faces.detach().cpu().numpy(),
            network.template_weights.detach().cpu().double().numpy(),
        )
        idx, val = sparse_weights(weights, threshold=weight_threshold, max_parts=max_parts)
        slot_part, slot_vertex, slot_weight = _slot_layout(idx, val, slot_size)
        dev = network.canonical_frames.device
        f32 = dict(dtype=torch.float32, device=dev)
        self.register_buffer("canonical_vertices", torch.as_tensor(cv, **f32))
        self.register_buffer("canonical_faces", torch.as_tensor(cf, device=dev))
        self.register_buffer("skinning_weights", torch.as_tensor(weights, **f32))
        self.register_buffer("slot_part", torch.as_tensor(slot_part, device=dev))
        self.register_buffer("slot_vertex", torch.as_tensor(slot_vertex, device=dev))
        self.register_buffer("slot_weight", torch.as_tensor(slot_weight, **f32))
        # canonical part-local coordinates C_i⁻¹ v of every slot's vertices: (L, Q, 3)
        inv_c = invert_frames(network.canonical_frames)[self.slot_part]
        local = transform_points(inv_c, self.canonical_vertices[self.slot_vertex])
        self.register_buffer("slot_points", local)
        # each vertex's place on the template (VertexCorrespondence); derived, not saved
        face, bary = template_location(
            cv, network.template_vertices.detach().cpu(), network.template_faces.cpu()
        )
        self.register_buffer("template_face", torch.as_tensor(face, device=dev), persistent=False)
        self.register_buffer("template_barycentric", torch.as_tensor(bary, **f32), persistent=False)
        self.num_nodes = self.num_exact_nodes = 0
        self._node_matrix = None
        if node_resolution is not None:
            self._build_fast_path(idx, val, int(node_resolution), max_node_distance, node_slot_size)

    def _build_fast_path(self, idx, val, resolution, max_node_distance, node_slot_size) -> None:
        """The node mesh (marching cubes at ``resolution``) and its interpolation; none when
        it would not have fewer evaluations than the exact path (a coarse dense mesh)."""
        net = self.network
        try:
            with torch.no_grad():
                nv, nf = net.canonical_mesh(resolution)
        except ValueError:  # no zero level set at that resolution: the exact path only
            return
        if len(nv) >= 0.5 * self.num_vertices:  # not coarser than the mesh: nothing to gain
            return
        inv_c = invert_frames(net.canonical_frames).detach().cpu().double().numpy()
        layout = node_layout(
            self.canonical_vertices.cpu().double().numpy(),
            np.asarray(idx),
            np.asarray(val),
            nv,
            nf,
            inv_c,
            max_node_distance,
            node_slot_size,
        )
        # a (node, part) evaluation with its Jacobian costs ~2-2.5 exact ones: worth it only
        # below 40 % of the exact path's pairs
        if layout.num_nodes >= 0.4 * int((np.asarray(val) > 0).sum()):
            return
        dev = net.canonical_frames.device
        coo = layout.matrix.tocoo()
        indices = torch.as_tensor(np.stack([coo.row, coo.col]), dtype=torch.int64, device=dev)
        matrix = torch.sparse_coo_tensor(
            indices,
            torch.as_tensor(coo.data, dtype=torch.float32),
            size=coo.shape,
            device=dev,
            check_invariants=True,
        ).coalesce()
        self.register_buffer("node_part", torch.as_tensor(layout.slot_part, device=dev))
        points = torch.as_tensor(layout.slot_points, dtype=torch.float32, device=dev)
        self.register_buffer("node_points", points)
        self._node_matrix = matrix  # float32 COO on the network's device
        self.num_nodes, self.num_exact_nodes = layout.num_nodes, layout.num_exact

    #: The exact path's slot layout: a state dict carries its own (see _load_from_state_dict).
    _SLOT_BUFFERS = ("slot_part", "slot_vertex", "slot_weight", "slot_points")

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs) -> None:
        """A state dict saved with another ``slot_size`` (e.g. 1024, the default before 128)
        holds the same (vertex, part) pairs in other slots: its layout is adopted (the slot
        buffers take its shapes), so checkpoints that contain a layer keep loading."""
        for name in self._SLOT_BUFFERS:
            saved = state_dict.get(prefix + name)
            if saved is not None and saved.shape != getattr(self, name).shape:
                setattr(self, name, torch.empty_like(getattr(self, name)).resize_(saved.shape))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def _interpolation(self, like: Tensor) -> Tensor:
        """The interpolation matrix on ``like``'s device and dtype (cached; not a buffer, as
        sparse buffers do not follow ``.to()``): CSR without autograd, COO (whose product
        has a backward) with it."""
        kind = "coo" if torch.is_grad_enabled() else "csr"
        key = (kind, like.device, like.dtype)
        cache = self.__dict__.setdefault("_interpolation_cache", {})
        if key not in cache:
            coo = self._node_matrix.to(device=like.device, dtype=like.dtype)
            if kind == "csr":
                with warnings.catch_warnings():  # torch: "Sparse CSR tensor support is in beta"
                    warnings.filterwarnings("ignore", message="Sparse CSR", category=UserWarning)
                    coo = coo.to_sparse_csr()
            cache[key] = coo
        return cache[key]

    def _fused_wanted(self, device: torch.device) -> bool:
        """Whether a forward without ``exact`` is one for :mod:`phrit.nets.fused` (see the
        class docstring): enabled, CPU, float32, a DeformNet of the kernel's form, and either
        autograd off or the DeformNet frozen (the kernel's backward gives the keypoints' and
        γ's gradients, not the DeformNet weights')."""
        from phrit.nets import fused

        return (
            self.fused
            and (not torch.is_grad_enabled() or not self._deform_trainable())
            and device.type == "cpu"
            and self.dtype == torch.float32
            and fused.supports(self.network.deform)
        )

    def _path(self, device: torch.device) -> tuple[str, bool]:
        """The path of a forward without ``exact`` under the current grad mode, and whether it
        stands in for the kernel (wanted, but :func:`phrit.nets.fused.available` is False: the
        exact path, the kernel's function)."""
        from phrit.nets import fused

        if self._fused_wanted(device):
            return ("fused", False) if fused.available() else ("exact", True)
        return ("node" if self.has_fast_path else "exact"), False

    def _deform_trainable(self) -> bool:
        return any(p.requires_grad for p in self.network.deform.parameters())

    @contextmanager
    def frozen(self):
        """Inside, the network's parameters take no gradients (:func:`phrit.util.frozen.frozen`):
        for optimising the layer's inputs (keypoints, γ, points), where the weights' gradients
        would be computed for nothing, and where the fused kernel, whose backward gives the
        inputs' gradients only, can then serve :meth:`forward` under autograd."""
        from phrit.util.frozen import frozen

        with frozen(self.network):
            yield self

    @property
    def inference_path(self) -> str:
        """What :meth:`forward` runs without autograd and without ``exact``: ``"fused"`` (the
        compiled kernel, every pair), ``"node"`` (the node-mesh interpolation) or ``"exact"``
        (the torch per-pair path; also where the kernel is wanted but unavailable:
        :func:`phrit.nets.fused.unavailable_reason` says why). Under autograd:
        :attr:`autograd_path`."""
        with torch.no_grad():
            return self._path(self.canonical_vertices.device)[0]

    @property
    def autograd_path(self) -> str:
        """What :meth:`forward` runs under autograd without ``exact``: ``"fused"`` (the kernel
        and its backward: keypoints' and γ's gradients, e.g. fitting) while the DeformNet is
        frozen (``"exact"`` where the kernel is unavailable), else ``"node"`` or ``"exact"``
        (torch; the DeformNet weights get gradients)."""
        with torch.enable_grad():
            return self._path(self.canonical_vertices.device)[0]

    @property
    def has_fast_path(self) -> bool:
        """Whether :meth:`forward` interpolates from a node mesh (else it is always exact)."""
        return self._node_matrix is not None

    @property
    def num_vertices(self) -> int:
        return int(self.canonical_vertices.shape[0])

    @classmethod
    def from_network(cls, network: PhritNetwork, resolution: int = 128, **kwargs) -> HandModel:
        """Extract the canonical mesh of ``network`` at ``resolution`` and build the layer."""
        with torch.no_grad():
            v, f = network.canonical_mesh(resolution)
        return cls(network, v, f, **kwargs)

    @classmethod
    def from_checkpoint(
        cls,
        path: str | Path,
        resolution: int = 128,
        map_location: str | torch.device = "cpu",
        cache: bool = True,
        **kwargs,
    ) -> HandModel:
        """Load a training checkpoint (``.ckpt`` of :class:`phrit.tasks.hand_model.HandModelTask`):
        the network is built from its ``network`` config and state dict (the template is in
        its buffers), without Lightning and without the MANO-format model it was trained on.
        Hyper-parameters that name code (a correspondence builder outside
        :mod:`phrit.layer.registry`'s allow-list, a Lightning ``_instantiator``) are refused.

        With ``cache=True`` the canonical mesh is stored beside the checkpoint as
        ``<name>.canonical-r<resolution>.npz`` (keyed by the checkpoint's RefNet weights) and
        reused by later calls; an unwritable folder just skips the cache. The cache is written
        atomically (:mod:`phrit.util.atomic`: a failed write leaves none), and one that cannot be
        read, is malformed or belongs to other weights is rebuilt with a warning naming it.
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"checkpoint not found: {path}")
        network = _network_from_checkpoint(path, map_location)
        state = network.state_dict()
        weights = b"".join(t.cpu().numpy().tobytes() for k, t in state.items() if "refnet" in k)
        digest = hashlib.sha1(_CANONICAL_MESH_RULE + weights).hexdigest()[:16]
        cache_path = path.with_name(f"{path.stem}.canonical-r{int(resolution)}.npz")
        if cache and cache_path.is_file():
            cached = _read_mesh_cache(cache_path, digest)
            if cached is not None:
                layer = cls(network, *cached, **kwargs)
                layer._attach_cache(cache_path, digest)
                return layer
        with torch.no_grad():
            v, f = network.canonical_mesh(resolution)
        layer = cls(network, v, f, **kwargs)
        if cache:
            from phrit.util.atomic import savez

            try:
                savez(cache_path, vertices=v, faces=f, digest=np.array(digest))
            except OSError:  # an unwritable folder, a full disk: no cache (and no partial one)
                return layer
            layer._attach_cache(cache_path, digest)
        return layer

    def _attach_cache(self, path: Path, digest: str) -> None:
        """Keep :meth:`_refnet_grid` in the canonical-mesh cache ``path`` (made for the RefNet
        weights of ``digest``): read from it when it holds one of :attr:`SDF_GRID` points per
        axis, added to it when the grid is first built, as long as RefNet's weights are those
        it was loaded with (their version counters)."""
        versions = tuple(t._version for t in self.network.refnet.parameters())
        self.__dict__["_grid_file"] = (Path(path), digest, versions)

    def faces(self, is_left: bool = False) -> Tensor:
        """(F, 3) faces with outward winding for a right (or, ``is_left``, a left) hand."""
        return (
            self.canonical_faces.flip(-1) if parse_is_left(is_left, None) else self.canonical_faces
        )

    @property
    def dtype(self) -> torch.dtype:
        """The network's floating dtype: inputs are cast to it, outputs come in it."""
        return self.slot_points.dtype

    def _conditioned(self, kp: Tensor, gamma, is_left, sanity_checks: bool, unbatched: bool):
        """The per-hand network inputs of batched keypoints ``kp (B, 21, 3)``: the keypoints
        recentred on the wrist in the layer's dtype, the wrists ``origin (B, 1, 3)`` float64
        (None for input the checks reject; the layer is translation-equivariant), the side
        flags, the skeleton features and the DeformNets' conditioning ``(B, 16, C)``."""
        origin = None
        if kp.is_floating_point() and kp.ndim == 3 and kp.shape[1:] == (21, 3):
            kp64 = kp.to(torch.float64)
            origin = kp64[:, :1]
            kp = kp64 - origin
        if kp.is_floating_point():
            kp = kp.to(self.dtype)
        bsz = kp.shape[0]
        left = parse_is_left(is_left, bsz)
        feats = self.network.skeleton(kp, is_left=left)
        if sanity_checks:
            sanity_check_hands(kp, left)
        gamma = self._shape_codes(gamma, bsz, unbatched)
        return kp, origin, left, feats, self.network.conditioning(feats, gamma)

    def _shape_codes(self, gamma, bsz: int, unbatched: bool) -> Tensor:
        """``gamma`` checked: ``(B, S)`` finite, in the network's dtype (None: the mean code)."""
        width = self.network.shape_codes.embedding.weight.shape[1]
        if gamma is None:
            return self.network.mean_code().expand(bsz, -1).to(self.dtype)
        if isinstance(gamma, np.ndarray):
            gamma = torch.as_tensor(gamma)
        if not isinstance(gamma, Tensor):
            raise TypeError(f"gamma: expected a torch.Tensor or None, got {type(gamma).__name__}")
        if unbatched and gamma.ndim == 1:
            gamma = gamma.unsqueeze(0)
        if tuple(gamma.shape) != (bsz, width):
            raise ValueError(f"gamma: expected shape ({bsz}, {width}), got {tuple(gamma.shape)}")
        bad = ~torch.isfinite(gamma.detach()).all(-1)
        if bad.any():
            b = int(bad.nonzero()[0])
            cols = (~torch.isfinite(gamma[b].detach())).nonzero().flatten()[:10].tolist()
            raise ValueError(
                f"gamma: sample {b} has non-finite (NaN/inf) entries at {cols} "
                f"({int(bad.sum())} sample(s) affected)"
            )
        return gamma.to(self.dtype)

    def forward(
        self,
        keypoints: Tensor,
        gamma: Tensor | None = None,
        is_left: bool | Tensor = False,
        sanity_checks: bool = True,
        exact: bool = False,
    ) -> HandOutput:
        """Deform the canonical mesh to ``keypoints (B, 21, 3)`` (metres, OpenPose order).

        Args:
            keypoints: (B, 21, 3) or (21, 3) floating tensor (or numpy array); any floating
                dtype, cast to the network's (:attr:`dtype`, float32 unless the layer was
                converted) -- differentiably, so a float64 input gets a float64 gradient.
                Each hand is deformed about its wrist (subtracted in float64 before the cast,
                added back to the vertices in float64): a hand 1 km from the origin loses
                nothing inside the layer, only the rounding of its vertices to :attr:`dtype`.
                Validated (NaN, zero-length bones, ... raise a ValueError naming the sample
                and keypoint).
            gamma: (B, 128) finite shape codes, or None for the mean trained code.
            is_left: bool, or (B,) flags: a bool tensor / array / list (see
                :func:`~phrit.layer.skeleton.parse_is_left`; strings etc. are a ValueError); left
                hands are produced as mirror images.
            sanity_checks: run :func:`~phrit.layer.skeleton.sanity_check_hands`: a ValueError for
                keypoints whose scale is not a hand's in metres (naming the likely unit), a
                :class:`~phrit.layer.skeleton.HandInputWarning` for a hand that looks like the other
                side than ``is_left`` says, or not in OpenPose order.
            exact: evaluate the DeformNets at every (vertex, part) pair (the paper's layer)
                instead of interpolating them from the node mesh (:attr:`has_fast_path`; the
                two agree within :data:`FAST_PATH_TOLERANCE_M` on the trained default).

        Returns:
            :class:`HandOutput` with ``vertices (B, V, 3)`` (unbatched input: ``(V, 3)``) in
            the network's dtype.
        """
        keypoints = _as_tensor(keypoints, "keypoints")
        unbatched = keypoints.ndim == 2
        kp = keypoints.unsqueeze(0) if unbatched else keypoints
        kp, origin, left, feats, cond = self._conditioned(
            kp, gamma, is_left, sanity_checks, unbatched
        )
        bsz = kp.shape[0]
        path, instead_of_kernel = ("exact", False) if exact else self._path(kp.device)
        if instead_of_kernel:
            _warn_kernel_missing()
        _PATHS_RUN[path] = _PATHS_RUN.get(path, 0) + 1
        if path == "fused":
            deform, step = self._deform_fused, self.FUSED_CHUNK_HANDS
        else:
            fast = path == "node"
            deform = self._deform_fast if fast else self._deform_exact
            step = self._chunk(bsz, kp.device, self.node_points if fast else self.slot_points)
        frames = feats.part_frames
        verts = torch.cat(
            [deform(frames[i : i + step], cond[i : i + step]) for i in range(0, max(bsz, 1), step)]
        )
        if isinstance(left, bool):
            if left:
                verts = mirror_keypoints(verts)
            faces = self.faces(left)
        else:
            left = left.to(kp.device)
            verts = torch.where(left[:, None, None], mirror_keypoints(verts), verts)
            faces = torch.where(
                left[:, None, None], self.faces(True)[None], self.faces(False)[None]
            )
        if origin is not None:
            verts = (verts.to(torch.float64) + origin).to(self.dtype)
        if unbatched:
            verts = verts[0]
        return HandOutput(vertices=verts, faces=faces, keypoints=keypoints)

    def _deform_exact(self, frames: Tensor, cond: Tensor) -> Tensor:
        """``v' = Σ_i w_i D_i g_i(C_i⁻¹ v)`` at every live (vertex, part): ``(B, V, 3)``.

        On CPU the slots go through the DeformNets in groups of about :attr:`GROUP_POINTS`
        points (over the chunk's hands), so that the ``(points, hidden)`` activations stay in
        cache; the contributions are summed into the vertices group by group."""
        bsz, slots = cond.shape[0], self.slot_part.shape[0]
        group = slots
        if cond.device.type == "cpu":
            group = max(1, self.GROUP_POINTS // (bsz * self.slot_points.shape[1]))
        verts = cond.new_zeros(bsz, self.num_vertices, 3)
        for start in range(0, slots, group):
            part = self.slot_part[start : start + group]
            x = self.slot_points[start : start + group].to(cond.dtype)
            y = self.network.deform(x.expand(bsz, -1, -1, -1), cond, parts=part, cond_per_part=True)
            world = transform_points(frames[:, part], y)  # (B, G, Q, 3)
            weight = self.slot_weight[start : start + group].to(cond.dtype)
            contrib = (world * weight[None, :, :, None]).flatten(1, 2)
            verts = verts.index_add(1, self.slot_vertex[start : start + group].flatten(), contrib)
        return verts

    def _deform_fused(self, frames: Tensor, cond: Tensor) -> Tensor:
        """The same sum over every live (vertex, part) pair by the compiled kernel
        (:func:`phrit.nets.fused.deform_blend`; no autograd, CPU, float32): ``(B, V, 3)``."""
        from phrit.nets import fused

        return fused.deform_blend(
            self.network.deform,
            self.slot_points,
            self.slot_part,
            self.slot_vertex,
            self.slot_weight,
            cond,
            frames,
            self.num_vertices,
        )

    #: Fused path: hands per kernel call (bounds its (hands, slots, Q, 3) scratch: 14 MB at
    #: 128³).
    FUSED_CHUNK_HANDS = 16

    #: CPU exact path: points per DeformNet call (hands x slot points); the hidden activations
    #: of 8,192 points (4 MB) stay in cache: at 76³, 16 hands, 17 % faster than a whole hand
    #: (25k points) per call, and no slower for one hand.
    GROUP_POINTS = 8192

    #: On CPU both paths run over hands in chunks of about this many evaluated points: past
    #: the caches, batching costs more per hand than it saves (measured: 4 hands a chunk 1.6x
    #: faster per hand than 32 at once, fast path at 128³). On CUDA all hands go at once.
    CHUNK_POINTS = 65536

    def _chunk(self, bsz: int, device: torch.device, points: Tensor) -> int:
        """Hands per chunk for ``points (L, Q, 3)`` evaluated per hand."""
        if device.type != "cpu":
            return max(bsz, 1)
        return max(1, self.CHUNK_POINTS // points[..., 0].numel())

    def _deform_fast(self, frames: Tensor, cond: Tensor) -> Tensor:
        """The same, with ``g_i`` evaluated (with its Jacobian) at the node mesh only and
        interpolated to the vertices by one sparse product (:func:`node_layout`): ``(B, V, 3)``."""
        bsz, parts = cond.shape[0], self.node_part
        x = self.node_points.to(cond.dtype).expand(bsz, -1, -1, -1)  # (B, L, Q, 3)
        y, jac = self.network.deform.forward_with_jacobian(x, cond, parts=parts, cond_per_part=True)
        eye = torch.eye(3, dtype=cond.dtype, device=cond.device)
        feat = torch.cat([(y - x).unsqueeze(-2), jac - eye], dim=-2)  # (B, L, Q, 4, 3)
        rot_t = frames[..., :3, :3].transpose(-1, -2)  # (B, 16, 3, 3): R_iᵀ
        feat = (feat.flatten(2, 3) @ rot_t[:, parts]).view(bsz, -1, 4, 3)  # (B, L·Q, 4, 3)
        rigid = torch.cat([frames[..., None, :3, 3], rot_t], dim=-2)  # (B, 16, 4, 3)
        phi = torch.cat([rigid, feat], dim=1).flatten(1, 2)  # (B, 4·(16 + L·Q), 3)
        phi = phi.permute(1, 0, 2).reshape(phi.shape[1], bsz * 3)
        out = torch.sparse.mm(self._interpolation(phi), phi)  # (V, B·3)
        return out.view(self.num_vertices, bsz, 3).transpose(0, 1)

    # --- correspondence and posed-space signed distance ------------------------------------
    @property
    def rest_keypoints(self) -> Tensor:
        """(21, 3) metres, OpenPose order: the template's skeleton ``K̄`` (a right hand at rest,
        the canonical pose), a pose to start from; a copy."""
        return self.network.canonical_keypoints.detach().clone()

    def correspondence(self) -> VertexCorrespondence:
        """Every output vertex's canonical position ``(V, 3)`` and template location (face
        ``(V,)``, barycentric ``(V, 3)``): :class:`VertexCorrespondence`. Computed once with
        the canonical mesh; the same for every hand (any pose, γ or side), so vertex ``v`` of
        :meth:`forward`'s output carries whatever is defined at that template point (a
        texture, a label)."""
        return VertexCorrespondence(
            canonical=self.canonical_vertices,
            face=self.template_face,
            barycentric=self.template_barycentric,
        )

    #: :meth:`sdf`: a canonical candidate counts for its part when the template's skinning
    #: weight of that part at the candidate (the weight of its closest template-surface point)
    #: is at least this (measured: 0.1 / 0.3 / 0.5 give 1.53 / 1.30 / 2.34 mm mean error at
    #: |d| < 2 mm against the layer's mesh and 96.2 / 98.2 / 97.6 % sign at 2-30 mm).
    REGION_WEIGHT = 0.3
    #: :meth:`sdf`: Newton steps that solve ``D_p g_p(y) = x`` from the InvDeformNet's ``y``
    #: (residual 2.6 mm -> 0.055 mm -> 0.001 mm on the trained default).
    NEWTON_STEPS = 2
    #: :meth:`sdf`: Newton steps on the layer's blended map ``Σ_k w_k D_k g_k(C_k⁻¹ y) = x``
    #: after the part's own solution, then one more that carries the gradients.
    BLEND_NEWTON_STEPS = 1
    #: :meth:`sdf`: the blended map's Newton steps only where the part's own solution is
    #: within this of the surface (farther out they can jump into the hand: a point 5 cm away
    #: taken inside; measured on 4 test hands, 20k box points each: 51-119 points of each
    #: hand > 5 mm outside called inside without this, 2-29 with it as without the blend).
    BLEND_NEAR_M = 0.01
    #: :meth:`sdf`: ... nor where they would take a point more than this outside the surface
    #: (by the part's own solution) to inside it.
    BLEND_SIGN_MARGIN_M = 0.003
    #: :meth:`sdf`: the gradients go through the fixed weights' Jacobian where the full one's
    #: determinant is below this fraction of its.
    MIN_JACOBIAN_RATIO = 0.1
    #: :meth:`sdf`: points per chunk and hand (:attr:`SDF_CANDIDATE_PARTS` candidates each).
    SDF_CHUNK_POINTS = 32768
    #: :meth:`sdf`: Newton's method (step 4) only for points whose chosen candidate is within
    #: this of the surface, or inside; farther out the candidate is the answer (``inf``:
    #: every point; measured on 4 test hands, near and box points: 0.015 / 0.01 m give the
    #: same errors to 0.01 mm and the same sign at 2-30 mm to 0.01 %).
    NEWTON_NEAR_M = 0.01
    #: :meth:`sdf`: RefNet sampled once on a grid of this many points per axis over the
    #: canonical box (:meth:`_refnet_grid`), read trilinearly for the choice of part (step 3),
    #: for the tests of step 4 and for the distance of the points past
    #: :attr:`NEWTON_NEAR_M`; the points refined by Newton get RefNet's own value. ``None``:
    #: RefNet everywhere.
    SDF_GRID = 64
    #: :meth:`sdf`: candidates (step 1) of this many parts per point, the palm and the finger
    #: parts whose bones pass nearest (:meth:`_candidate_parts`); ``None``: all 16. Measured
    #: on 4 test hands against the layer's mesh (|d| < 2 / 2-10 / 10-30 mm): 16 parts 0.390 /
    #: 0.813 / 2.515 mm, 6 parts 0.376 / 0.739 / 2.150, 4 parts 0.416 / 0.759 / 2.042 (the
    #: farther parts' maps only add wrong candidates).
    SDF_CANDIDATE_PARTS = 6

    def sdf(
        self,
        points: Tensor,
        keypoints: Tensor,
        gamma: Tensor | None = None,
        is_left: bool | Tensor = False,
        sanity_checks: bool = True,
    ) -> Tensor:
        """Signed distance of posed points to the hand of ``keypoints``: ``(B, N)`` metres,
        negative inside.

        Args:
            points: ``(B, N, 3)`` (or ``(N, 3)`` with unbatched keypoints) finite, metres, in
                the keypoints' frame.
            keypoints, gamma, is_left, sanity_checks: as :meth:`forward` (left hands: the
                points are mirrored with the keypoints; the distance is the mirror hand's).

        How a point ``x`` is taken back to the canonical space, where RefNet ``f`` gives the
        distance (the combination of the 16 parts):

        1. the InvDeformNets of :attr:`SDF_CANDIDATE_PARTS` parts -- the palm and the finger
           parts whose bones pass nearest ``x`` -- give candidates
           ``x_c^i = C_i g_i⁻¹(D_i⁻¹ x)`` (the fused kernel where :meth:`forward` would use
           it, else torch);
        2. a candidate counts for part ``i`` only when it lies in that part's region: the
           template's skinning weight of part ``i`` at the candidate
           (:meth:`PhritNetwork.canonical_weights`, read from its grid) is at least
           :attr:`REGION_WEIGHT`, or it is the point's best such weight; a part that maps the
           point into another part's region (the middle finger's map of a point beside the
           index finger, say) is out;
        3. the part ``p`` with the smallest distance among them is taken (the hand is the
           union of its parts; the distances read from RefNet's grid, :attr:`SDF_GRID`);
           past :attr:`NEWTON_NEAR_M` outside, that candidate and its grid distance are the
           answer (step 5); nearer, and inside,
        4. its candidate is refined by Newton's method on that part's forward map,
           ``D_p g_p(y) = x`` (:attr:`NEWTON_STEPS`; InvDeformNets are trained to invert the
           DeformNets, not exactly), and from there on the layer's own blended map,
           ``Σ_k w_k(y) D_k g_k(C_k⁻¹ y) = x`` with the weights the layer gives a canonical
           vertex at ``y`` (:attr:`BLEND_NEWTON_STEPS`), so that the distance is to the surface
           the layer's meshes lie on, blends between parts included -- within
           :attr:`BLEND_NEAR_M` of the surface, and unless that takes a point more than
           :attr:`BLEND_SIGN_MARGIN_M` outside to inside (farther out the blended map's steps
           can jump into the hand); the last step carries the gradients (implicit
           differentiation: ``∂y/∂x = (∂F/∂y)⁻¹``), and RefNet itself gives its distance;
        5. ``sdf = max(f(x_c), d_box(x_c))``, ``d_box`` the signed distance to the canonical
           box, where the layer's canonical mesh is capped (the wrist); outside the box
           ``f`` is taken at the closest box point ``b`` and combined as
           ``√(f(b)² + d_box²)`` (or ``d_box`` where ``f(b) ≤ 0``), so points far from the hand
           are positive.

        Measured on the trained default (``scripts/bench_sdf.py``, docs/layer.md): the rules
        "min over every part" and "argmax region weight" are far worse (4.8 / 21.5 mm at
        |d| < 2 mm, 67 / 82 % sign), skinning-weighted means worse still; the blended map of
        step 4 takes the error against the layer's own mesh at |d| < 2 mm from 0.90 to
        0.19 mm on one test hand (1 step; 2 steps: 0.17 mm there, but worse between the
        fingers and at 10-30 mm). Steps 1 and 3's shortcuts (6 parts, the grid, no Newton
        past 10 mm) made 100k points of a test hand 11× faster (9.1 -> 0.80 s, one thread) and
        the errors smaller in every shell (docs/layer.md).

        Differentiable w.r.t. ``points``, ``keypoints`` and ``gamma`` (a.e.: the part choice is
        piecewise constant), in chunks of :attr:`SDF_CHUNK_POINTS` points per hand.
        """
        return self._unpose(points, keypoints, gamma, is_left, sanity_checks, locate=False).sdf

    def canonical_points(
        self,
        points: Tensor,
        keypoints: Tensor,
        gamma: Tensor | None = None,
        is_left: bool | Tensor = False,
        sanity_checks: bool = True,
    ) -> PointCorrespondence:
        """Posed points near the hand of ``keypoints`` in the canonical space and on the
        template: :class:`PointCorrespondence` (canonical ``(B, N, 3)``, part ``(B, N)``,
        face ``(B, N)``, barycentric ``(B, N, 3)``, sdf ``(B, N)``), by :meth:`sdf`'s rule.
        Arguments as :meth:`sdf`. The template location is meaningful near the surface
        (where ``|sdf|`` is small); for an output vertex it agrees with
        :meth:`correspondence` up to the layer's blend between parts."""
        return self._unpose(points, keypoints, gamma, is_left, sanity_checks, locate=True)

    def _region_weights(self, xc: Tensor, parts: Tensor) -> Tensor:
        """``xc (M, K, 3)`` canonical candidates of parts ``parts (M, K)`` -> ``(M, K)`` the
        template's weight of each candidate's own part there
        (:meth:`PhritNetwork.grid_weights`' grid, no autograd)."""
        from phrit.nets import fused

        net = self.network
        lo, hi = net.canonical_bounds.to(xc.dtype)
        unit = (2 * (xc.detach() - lo) / (hi - lo) - 1).to(torch.float32).reshape(-1, 3)
        grid = net._weight_grid()  # (16, 1, R, R, R)
        out = fused.trilinear(grid[:, 0], unit, parts.reshape(-1)) if self.fused else None
        if out is None:
            w = torch.nn.functional.grid_sample(
                grid.view(1, NUM_PARTS, *grid.shape[2:]),
                unit.reshape(1, -1, 1, 1, 3),
                mode="bilinear",
                padding_mode="border",
                align_corners=True,
            )[0, :, :, 0, 0]  # (16, K·M)
            out = w.gather(0, parts.reshape(1, -1))[0]
        return out.view(parts.shape).to(xc.dtype)

    def _refnet_grid(self) -> Tensor | None:
        """``(1, 1, R, R, R)`` RefNet at an ``R`` = :attr:`SDF_GRID` grid over the canonical box
        (``grid_sample``'s ``[z, y, x]`` order), in the layer's dtype, no autograd; built on
        the first call (~2.5 s at 64³ on one thread) and again when RefNet's weights change
        (their version counters), per device, or read from the canonical-mesh cache of
        :meth:`from_checkpoint` (:meth:`_attach_cache`). None when :attr:`SDF_GRID` is None."""
        if self.SDF_GRID is None:
            return None
        net = self.network
        ref = net.refnet
        lo, hi = net.canonical_bounds.detach()
        key = (
            int(self.SDF_GRID),
            lo.device,
            self.dtype,
            tuple((t.data_ptr(), t._version) for t in ref.parameters()),
        )
        cache = self.__dict__.setdefault("_refnet_grid_cache", {})
        if key not in cache:
            cache.clear()
            stored = self._stored_refnet_grid()
            if stored is not None:
                cache[key] = stored.to(device=lo.device, dtype=self.dtype)
                return cache[key]
            r = int(self.SDF_GRID)
            axes = [
                torch.linspace(float(lo[a]), float(hi[a]), r, dtype=self.dtype) for a in range(3)
            ]
            z, y, x = torch.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
            pts = torch.stack([x, y, z], dim=-1).reshape(-1, 3).to(lo.device)
            with torch.no_grad():
                f = torch.cat([ref(c) for c in pts.split(65536)])
            cache[key] = f.view(1, 1, r, r, r)
            self._store_refnet_grid(cache[key])
        return cache[key]

    def _grid_file_current(self) -> tuple[Path, str] | None:
        """The cache file and digest of :meth:`_attach_cache` while RefNet's weights are
        those it was loaded with; None otherwise."""
        entry = self.__dict__.get("_grid_file")
        if entry is None:
            return None
        path, digest, versions = entry
        if versions != tuple(t._version for t in self.network.refnet.parameters()):
            return None
        return path, digest

    def _stored_refnet_grid(self) -> Tensor | None:
        """The grid kept in the canonical-mesh cache, ``(1, 1, R, R, R)`` float32, when it is
        one for these weights and :attr:`SDF_GRID`; None otherwise (then it is built)."""
        current = self._grid_file_current()
        if current is None:
            return None
        path, digest = current
        r = int(self.SDF_GRID)
        try:
            with np.load(path, allow_pickle=False) as data:
                if str(data["digest"]) != digest or "refnet_grid" not in data.files:
                    return None
                grid = np.asarray(data["refnet_grid"])
        except Exception:  # unreadable now: build the grid (the mesh was read at load time)
            return None
        if grid.shape != (r, r, r) or not np.isfinite(grid).all():
            return None
        return torch.as_tensor(grid, dtype=torch.float32).view(1, 1, r, r, r)

    def _store_refnet_grid(self, grid: Tensor) -> None:
        """Add ``grid`` to the canonical-mesh cache (rewritten atomically); nothing when the
        layer has none, its weights changed or the file cannot be written."""
        current = self._grid_file_current()
        if current is None:
            return
        path, digest = current
        from phrit.util.atomic import savez

        try:
            with np.load(path, allow_pickle=False) as data:
                if str(data["digest"]) != digest:
                    return
                arrays = {k: data[k] for k in data.files if k != "refnet_grid"}
            arrays["refnet_grid"] = grid.detach().cpu().to(torch.float32).numpy()[0, 0]
            savez(path, **arrays)
        except Exception:  # unreadable, unwritable, a full disk: the grid stays in memory only
            pass

    def _canonical_sdf(self, xc: Tensor, coarse: bool = False) -> Tensor:
        """RefNet's distance ``(...)`` at ``xc (..., 3)``, cut by the canonical box (step 5 of
        :meth:`sdf`); ``coarse``: read trilinearly from :meth:`_refnet_grid` instead
        (differentiable in ``xc``; RefNet itself when :attr:`SDF_GRID` is None)."""
        lo, hi = self.network.canonical_bounds.to(xc.dtype)
        inside_box = xc.clamp(lo, hi)
        grid = self._refnet_grid() if coarse else None
        if grid is None:
            f = self.network.refnet(inside_box)
        else:
            from phrit.nets import fused

            unit = 2 * (inside_box - lo) / (hi - lo) - 1
            f = None
            if self.fused and not (torch.is_grad_enabled() and xc.requires_grad):
                f = fused.trilinear(grid[0], unit.reshape(-1, 3))
            if f is None:
                f = torch.nn.functional.grid_sample(
                    grid.to(xc.dtype),
                    unit.reshape(1, -1, 1, 1, 3),
                    mode="bilinear",
                    padding_mode="border",
                    align_corners=True,
                )
            f = f.reshape(xc.shape[:-1])
        q = torch.maximum(lo - xc, xc - hi)
        outside = q.clamp_min(0).norm(dim=-1)
        d_box = outside + q.amax(-1).clamp_max(0)
        far = torch.where(f > 0, torch.sqrt(f.clamp_min(0) ** 2 + outside**2 + 1e-30), outside)
        return torch.where(outside > 0, far, torch.maximum(f, d_box))

    def _candidate_parts(self, x: Tensor, keypoints: Tensor) -> Tensor:
        """The parts whose candidates :meth:`sdf` computes for posed points ``x (M, 3)`` of
        the hand of ``keypoints (21, 3)`` (both right-hand space, wrist at the origin):
        ``(M, K)`` part indices, the palm and the ``K - 1`` finger parts whose bones (segment
        from the part's joint to the next keypoint) pass nearest the point, K =
        :attr:`SDF_CANDIDATE_PARTS` (all 16 when it is None or 16)."""
        k = self.SDF_CANDIDATE_PARTS
        if k is None or k >= NUM_PARTS:
            return torch.arange(NUM_PARTS, device=x.device)[None].expand(x.shape[0], -1)
        bones = torch.as_tensor(PART_BONE[1:] - 1, device=x.device)
        start = keypoints[torch.as_tensor(BONE_START, device=x.device)[bones]]  # (15, 3)
        end = keypoints[torch.as_tensor(BONE_END, device=x.device)[bones]]
        seg = end - start
        t = ((x[:, None] - start) * seg).sum(-1) / (seg * seg).sum(-1).clamp_min(1e-12)
        foot = start + t.clamp(0, 1)[..., None] * seg  # (M, 15, 3)
        dist = (x[:, None] - foot).norm(dim=-1)
        nearest = dist.topk(k - 1, dim=1, largest=False).indices + 1  # (M, K - 1)
        return torch.cat([torch.zeros_like(nearest[:, :1]), nearest], dim=1)

    def _candidates(
        self, x: Tensor, inv_posed: Tensor, cond: Tensor, parts: Tensor, exact: bool = False
    ) -> Tensor:
        """Posed points ``x (M, 3)`` of one hand (inverse posed part frames ``(16, 4, 4)``,
        ``cond (1, 16, C)``) and ``parts (M, K)`` (:meth:`_candidate_parts`) -> ``(M, K, 3)``
        the canonical candidates ``C_i g_i⁻¹(D_i⁻¹ x)`` of those parts; through the fused
        kernel when the layer's forward would use it (no gradients of ``x``), or with
        ``exact`` in torch, differentiable in ``x``, the frames and ``cond``."""
        from phrit.nets import fused

        net = self.network
        frames = net.canonical_frames.to(x.dtype)
        num_pairs = parts.numel()
        pair_part, order = parts.reshape(-1).sort(stable=True)  # the pairs by part
        pair_point = order // parts.shape[1]
        counts = torch.bincount(pair_part, minlength=NUM_PARTS)
        runs = [(p, int(n)) for p, n in enumerate(counts.tolist()) if n]
        local = x.new_empty(num_pairs, 3)
        done = 0
        for p, n in runs:  # part-local points D_p⁻¹ x
            local[done : done + n] = transform_points(inv_posed[p], x[pair_point[done : done + n]])
            done += n
        res = x.new_empty(num_pairs, 3)
        if exact or not self._kernel_for(net.inv_deform, x):
            done = 0
            for p, n in runs:
                pp = torch.tensor([p], device=x.device)
                y = net.inv_deform(
                    local[None, None, done : done + n], cond, parts=pp, cond_per_part=True
                )
                res[done : done + n] = transform_points(frames[p], y[0, 0])
                done += n
        else:
            # each part's run padded to slots of q points
            q = 128
            slots = (counts + q - 1) // q
            first_slot = torch.cumsum(slots, 0) - slots
            first_pair = torch.cumsum(counts, 0) - counts
            rank = torch.arange(num_pairs, device=x.device) - first_pair[pair_part]
            where = first_slot[pair_part] * q + rank  # each pair's place in the slots
            total = int(slots.sum())
            pts = x.new_zeros(total * q, 3)
            pts[where] = local
            slot_part = torch.arange(NUM_PARTS, device=x.device).repeat_interleave(slots)
            slot_vertex = torch.arange(total * q, device=x.device).view(-1, q)
            out = fused.deform_blend(
                net.inv_deform,
                pts.view(total, q, 3),
                slot_part,
                slot_vertex,
                torch.ones(total, q, dtype=torch.float32, device=x.device),
                cond,
                frames[None],
                total * q,
            )[0]
            res = out[where]
        cand = x.new_empty(num_pairs, 3)
        cand[order] = res
        return cand.view(*parts.shape, 3)

    def _unpose(self, points, keypoints, gamma, is_left, sanity_checks, locate: bool):
        """:meth:`sdf` / :meth:`canonical_points` for validated inputs (see there)."""
        keypoints, points = _as_tensor(keypoints, "keypoints"), _as_tensor(points, "points")
        unbatched = keypoints.ndim == 2
        kp = keypoints.unsqueeze(0) if unbatched else keypoints
        pts = points.unsqueeze(0) if unbatched and points.ndim == 2 else points
        if not pts.is_floating_point() or pts.ndim != 3 or pts.shape[-1] != 3:
            raise ValueError(
                f"points: expected a floating (B, N, 3) tensor (B = {kp.shape[0]} hands), got "
                f"{pts.dtype} {tuple(points.shape)}"
            )
        if kp.ndim == 3 and pts.shape[0] != kp.shape[0]:
            raise ValueError(
                f"points: expected (B, N, 3) with B = {kp.shape[0]} (the keypoints' hands), got "
                f"{tuple(points.shape)}"
            )
        bad = ~torch.isfinite(pts.detach()).all(-1)
        if bad.any():
            b, n = (int(i) for i in bad.nonzero()[0])
            raise ValueError(
                f"points: hand {b} has a non-finite (NaN/inf) point at index {n} "
                f"({int(bad.sum())} point(s) affected)"
            )
        kp, origin, left, feats, cond = self._conditioned(
            kp, gamma, is_left, sanity_checks, unbatched
        )
        bsz = kp.shape[0]
        x = pts.to(torch.float64) - origin if origin is not None else pts
        x = x.to(self.dtype)
        flags = torch.full((bsz,), left) if isinstance(left, bool) else left.to(torch.bool)
        flags = flags.to(x.device)
        x = torch.where(flags[:, None, None], mirror_keypoints(x), x)
        step = self.SDF_CHUNK_POINTS
        chunks = [
            self._unpose_hand(
                x[b, i : i + step], feats.part_frames[b], cond[b : b + 1], feats.keypoints[b]
            )
            for b in range(bsz)
            for i in range(0, x.shape[1], step)
        ]
        n = x.shape[1]
        per = max(1, -(-n // step))
        canonical = (
            torch.stack(
                [torch.cat([c[0] for c in chunks[b * per : (b + 1) * per]]) for b in range(bsz)]
            )
            if n
            else x.new_zeros(bsz, 0, 3)
        )
        part = (
            torch.stack(
                [torch.cat([c[1] for c in chunks[b * per : (b + 1) * per]]) for b in range(bsz)]
            )
            if n
            else torch.zeros(bsz, 0, dtype=torch.int64)
        )
        dist = (
            torch.stack(
                [torch.cat([c[2] for c in chunks[b * per : (b + 1) * per]]) for b in range(bsz)]
            )
            if n
            else x.new_zeros(bsz, 0)
        )
        face = bary = None
        if locate:
            net = self.network
            face, bary = template_location(
                canonical.detach().cpu().reshape(-1, 3).numpy(),
                net.template_vertices.detach().cpu(),
                net.template_faces.cpu(),
            )
            face = torch.as_tensor(face, device=x.device).view(bsz, n)
            bary = torch.as_tensor(bary, dtype=self.dtype, device=x.device).view(bsz, n, 3)
        if unbatched:
            canonical, part, dist = canonical[0], part[0], dist[0]
            face, bary = (None, None) if face is None else (face[0], bary[0])
        return PointCorrespondence(canonical, part, face, bary, dist)

    def _unpose_hand(self, x: Tensor, frames: Tensor, cond: Tensor, keypoints: Tensor):
        """One hand's chunk: ``x (M, 3)`` (right-hand space, wrist at the origin), posed part
        frames ``(16, 4, 4)``, ``cond (1, 16, C)``, ``keypoints (21, 3)`` -> canonical
        ``(M, 3)``, part ``(M,)``, sdf ``(M,)`` (:meth:`sdf`'s steps 1-5)."""
        net = self.network
        m = x.shape[0]
        ar = torch.arange(m, device=x.device)
        inv_posed = invert_frames(frames)  # (16, 4, 4)
        canon = net.canonical_frames.to(x.dtype)
        with torch.no_grad():
            parts = self._candidate_parts(x.detach(), keypoints.detach())  # (M, K)
            cand = self._candidates(x.detach(), inv_posed.detach(), cond.detach(), parts)
            region = self._region_weights(cand, parts)  # (M, K)
            valid = region >= self.REGION_WEIGHT
            valid[ar, region.argmax(1)] = True
            idx_n, idx_k = valid.nonzero(as_tuple=True)
            d = torch.full_like(region, float("inf"))
            d[idx_n, idx_k] = self._canonical_sdf(cand[idx_n, idx_k], coarse=True)
            best = d.argmin(1)  # (M,)
            part, f_cand, cand = parts[ar, best], d[ar, best], cand[ar, best]  # (M,) (M, 3)
            # Newton's method (step 4) near the surface and inside; farther out the candidate
            solve = (f_cand <= self.NEWTON_NEAR_M).nonzero().flatten()
            part_s = part[solve]
            inv_c = invert_frames(canon)[part_s]  # (S, 4, 4)
            y = transform_points(inv_c, cand[solve][:, None])[:, 0]
            target = transform_points(inv_posed.detach()[part_s], x.detach()[solve][:, None])[:, 0]
            for _ in range(self.NEWTON_STEPS):
                y = y - self._newton_step(y, target, part_s, cond)[0]
            # from part p's own solution on to the layer's blended map (step 4), near the
            # surface only: far from the hand (where several parts' maps disagree and the
            # blended map's Newton steps can jump into the hand) the part's own solution is
            # kept; so is it where the blended one would turn a point clearly outside into one
            # inside
            yc0 = transform_points(canon[part_s], y[:, None])[:, 0]
            f0 = self._canonical_sdf(yc0, coarse=True)
            near = (f0.abs() <= self.BLEND_NEAR_M).nonzero().flatten()
            yc = yc0.clone()
            jump = torch.ones(len(solve), dtype=torch.bool, device=x.device)
            if len(near):
                yn, xn = yc0[near], x.detach()[solve[near]]
                for _ in range(self.BLEND_NEWTON_STEPS):
                    yn = yn - self._blend_newton_step(yn, xn, frames.detach(), cond.detach())[0]
                yc[near] = yn
                jump[near] = ~torch.isfinite(yn).all(-1) | (
                    (f0[near] > self.BLEND_SIGN_MARGIN_M)
                    & (self._canonical_sdf(yn, coarse=True) < 0)
                )
            blended, own = (~jump).nonzero().flatten(), jump.nonzero().flatten()
            unsolved = torch.ones(m, dtype=torch.bool, device=x.device)
            unsolved[solve] = False
            far = unsolved.nonzero().flatten()
        # the last step, with gradients (y and J held fixed): on the blended map
        # y* = y - (∂F/∂y)⁻¹ (F(y) - x), on the part's own y* = y - J⁻ᵀ (g_p(y) - D_p⁻¹ x)
        xc = x.new_zeros(m, 3) if x.requires_grad else yc.new_zeros(m, 3)
        dist = x.new_zeros(m)
        if len(blended):
            rows = solve[blended]
            delta, _ = self._blend_newton_step(yc[blended], x[rows], frames, cond)
            xc = xc.index_put((rows,), yc[blended] - delta)
        if len(own):
            rows = solve[own]
            target = transform_points(inv_posed[part[rows]], x[rows][:, None])[:, 0]
            delta, _ = self._newton_step(y[own], target, part[rows], cond)
            y_own = (y[own] - delta)[:, None]
            xc = xc.index_put((rows,), transform_points(canon[part[rows]], y_own)[:, 0])
        if len(solve):
            dist = dist.index_put((solve,), self._canonical_sdf(xc[solve]))
        if len(far):
            xc_far = self._candidate_of(x[far], part[far], inv_posed, cond)
            if xc_far is None:  # no gradients wanted: the candidate and its distance as found
                xc = xc.index_put((far,), cand[far])
                dist = dist.index_put((far,), f_cand[far])
            else:
                xc = xc.index_put((far,), xc_far)
                dist = dist.index_put((far,), self._canonical_sdf(xc_far, coarse=True))
        return xc, part, dist

    def _candidate_of(self, x: Tensor, part: Tensor, inv_posed: Tensor, cond: Tensor):
        """The candidates ``C_p g_p⁻¹(D_p⁻¹ x)`` ``(M, 3)`` of posed points ``x (M, 3)`` for
        their parts ``part (M,)``, with the gradients of ``x``, the frames and ``cond``; None
        when none are wanted (autograd off, or nothing requires them)."""
        if not torch.is_grad_enabled() or not (
            x.requires_grad or inv_posed.requires_grad or cond.requires_grad
        ):
            return None
        return self._candidates(x, inv_posed, cond, part[:, None], exact=True)[:, 0]

    def _kernel_for(self, deform, like: Tensor) -> bool:
        """Whether :mod:`phrit.nets.fused` computes ``deform`` for tensors like ``like``
        (the layer's kernel on, CPU, float32, a DeformNet of the kernel's form, built)."""
        from phrit.nets import fused

        return (
            self.fused
            and like.device.type == "cpu"
            and like.dtype == torch.float32
            and fused.supports(deform)
            and fused.available()
        )

    def _deform_jacobian(self, y: Tensor, part: Tensor, cond: Tensor) -> tuple[Tensor, Tensor]:
        """``g_p(y) (M, 3)`` and ``J (M, 3, 3)`` (``J[i, a, c] = ∂g_c/∂y_a``) of part-local
        points ``y (M, 3)`` of parts ``part (M,)``, no autograd: the fused kernel where it
        applies, else one torch call per part present."""
        from phrit.nets import fused

        deform = self.network.deform
        if self._kernel_for(deform, y):
            return fused.deform_jacobian(deform, y, part, cond)
        g, jac = y.new_zeros(y.shape[0], 3), y.new_zeros(y.shape[0], 3, 3)
        with torch.no_grad():
            for p in torch.unique(part).tolist():
                sel = (part == p).nonzero().flatten()
                pp = torch.tensor([p], device=y.device)
                gp, jp = deform.forward_with_jacobian(
                    y[sel][None, None], cond.detach(), parts=pp, cond_per_part=True
                )
                g[sel], jac[sel] = gp[0, 0], jp[0, 0]
        return g, jac

    def _newton_step(self, y: Tensor, target: Tensor, part: Tensor, cond: Tensor):
        """The Newton update ``δ (M, 3)`` of ``g_p(y) = target`` (part-local; ``y`` and the
        Jacobian without gradients, ``g_p(y)`` and ``target`` with them), and the residual
        ``(M, 3)``."""
        deform = self.network.deform
        g, jac = self._deform_jacobian(y.detach(), part, cond.detach())
        if torch.is_grad_enabled() and (target.requires_grad or cond.requires_grad):
            g = torch.zeros_like(target)
            for p in torch.unique(part).tolist():
                sel = (part == p).nonzero().flatten()
                pp = torch.tensor([p], device=y.device)
                yp = y.detach()[sel][None, None]  # (1, 1, n, 3)
                g = g.index_put((sel,), deform(yp, cond, parts=pp, cond_per_part=True)[0, 0])
        residual = g - target
        # jac[a, c] = ∂g_c/∂y_a: g(y + δ) ≈ g(y) + δ J, so δ solves Jᵀ δ = residual
        delta = torch.linalg.solve(jac.transpose(-1, -2), residual[..., None])[..., 0]
        return delta, residual

    def _blend_weights(
        self, yc: Tensor, derivatives: bool = True
    ) -> tuple[Tensor, Tensor, Tensor | None]:
        """The layer's weights at canonical points ``yc (M, 3)``: the template's
        (:meth:`PhritNetwork.grid_weights`), the ``max_parts`` largest, those
        at or below ``weight_threshold`` zeroed (the largest kept), renormalised -- as the
        layer's vertices' (:func:`~phrit.layer.mesh.sparse_weights`). Returns parts ``(M, K)``,
        weights ``(M, K)`` and their derivatives ``(M, K, 3)`` in ``yc`` (the choice of parts
        held fixed; None unless ``derivatives``), all without autograd."""
        net = self.network
        with torch.set_grad_enabled(derivatives):
            y = yc.detach().requires_grad_(derivatives)
            w = net.grid_weights(y, yc.dtype)  # (M, 16)
            val, idx = w.clamp_min(0).topk(min(self.max_parts, NUM_PARTS), dim=-1)
            keep = val > self.weight_threshold
            keep[:, 0] = True
            val = torch.where(keep, val, torch.zeros_like(val))
            val = val / val.sum(-1, keepdim=True).clamp_min(1e-12)
            if not derivatives:
                return idx, val, None
            dval = torch.stack(
                [
                    torch.autograd.grad(val[:, k].sum(), y, retain_graph=True)[0]
                    for k in range(val.shape[1])
                ],
                dim=1,
            )  # (M, K, 3)
        return idx, val.detach(), dval

    def _blend_newton_step(self, yc: Tensor, x: Tensor, frames: Tensor, cond: Tensor):
        """The Newton update ``δ (M, 3)`` (canonical) of the layer's blended map
        ``F(y) = Σ_k w_k(y) D_k g_k(C_k⁻¹ y) = x``, and the residual ``F(y) - x`` ``(M, 3)``.

        ``w`` are the layer's weights at ``y`` (:meth:`_blend_weights`). The step is taken with
        the weights held fixed, ``J = Σ_k w_k R(D_k) J_kᵀ R(C_k)ᵀ`` (robust where the weights
        turn fast); its gradients -- ``F(y)`` carries those of ``x``, ``frames (16, 4, 4)`` and
        ``cond (1, 16, C)`` -- go through the full Jacobian ``J + Σ_k D_k g_k ⊗ ∂w_k/∂y``, the
        implicit derivatives of ``F(y) = x`` (``∂y/∂x = (∂F/∂y)⁻¹``), or through ``J`` where
        the full one is near-singular (:attr:`MIN_JACOBIAN_RATIO`). Returns
        ``(δ, residual)``."""
        net, deform = self.network, self.network.deform
        m = yc.shape[0]
        canon = net.canonical_frames.to(yc.dtype)
        inv_c = invert_frames(canon)
        grad = torch.is_grad_enabled() and (
            x.requires_grad or frames.requires_grad or cond.requires_grad
        )
        idx, val, dval = self._blend_weights(yc, derivatives=grad)
        f = x.new_zeros(m, 3) if grad else yc.new_zeros(m, 3)
        jac = yc.new_zeros(m, 3, 3)  # the weights held fixed
        jac_w = yc.new_zeros(m, 3, 3)  # the weights' own variation
        rows, slot = (val > 0).nonzero(as_tuple=True)  # every (point, part) pair in the blend
        pair_part = idx[rows, slot]
        wp = val[rows, slot]
        with torch.no_grad():
            local = transform_points(inv_c[pair_part], yc.detach()[rows][:, None])[:, 0]
            gp, jp = self._deform_jacobian(local, pair_part, cond.detach())
            fr = frames.detach()
            posed0 = transform_points(fr[pair_part], gp[:, None])[:, 0]  # (n, 3)
            # jp[a, c] = ∂g_c/∂y_a, so ∂(D_p g_p)/∂y = R(D_p) jpᵀ R(C_p)ᵀ
            part_jac = fr[pair_part, :3, :3] @ jp.transpose(-1, -2)
            part_jac = part_jac @ canon[pair_part, :3, :3].transpose(-1, -2)
            jac = jac.index_add(0, rows, wp[:, None, None] * part_jac)
            if grad:
                dwp = dval[rows, slot]
                jac_w = jac_w.index_add(0, rows, posed0[:, :, None] * dwp[:, None, :])
        if grad:
            for p in torch.unique(pair_part).tolist():
                sel = (pair_part == p).nonzero().flatten()
                pp = torch.tensor([p], device=yc.device)
                gq = deform(local[sel][None, None], cond, parts=pp, cond_per_part=True)[0]
                posed = transform_points(frames[p : p + 1], gq)[0]  # (n, 3)
                f = f.index_add(0, rows[sel], wp[sel, None] * posed)
        else:
            f = f.index_add(0, rows, wp[:, None] * posed0)
        residual = f - x
        # the step itself with the weights held fixed: where they change fast (between
        # fingers, on the weight grid) the full Jacobian is near-singular and Newton jumps;
        # the gradients through the full one (the implicit derivatives of F(y) = x)
        delta = torch.linalg.solve(jac, residual.detach()[..., None])[..., 0]
        if grad:
            full = jac + jac_w
            # near-singular (the weights turn faster than the parts move): the fixed weights' J
            full = torch.where(
                (full.det().abs() < self.MIN_JACOBIAN_RATIO * jac.det().abs())[:, None, None],
                jac,
                full,
            )
            change = residual - residual.detach()  # zero, with the gradients of F(y) - x
            delta = delta + torch.linalg.solve(full, change[..., None])[..., 0]
        return delta, residual

    def texture_layout(self):
        """The output mesh's UV layout, split along the seams
        (:class:`phrit.layer.texture.TexturedLayout`, built once from :meth:`correspondence` and the
        template's UVs, :func:`phrit.layer.texture.template_uv`); the same for every hand."""
        cache = self.__dict__.setdefault("_texture_cache", {})
        if "layout" not in cache:
            from phrit.layer.texture import template_uv, textured_layout

            net = self.network
            tuv = template_uv(
                net.template_vertices.detach().cpu().double().numpy(),
                net.template_faces.cpu().numpy(),
            )
            cache["layout"] = textured_layout(
                self.template_face.cpu().numpy(),
                self.template_barycentric.cpu().double().numpy(),
                self.canonical_faces.cpu().numpy(),
                tuv,
            )
        return cache["layout"]

    def export(
        self, path: str | Path, vertices: Tensor, is_left: bool = False, texture=None
    ) -> Path:
        """Write one hand ``vertices (V, 3)`` as .ply / .obj / any format trimesh knows.

        With ``texture`` the mesh is written textured (:mod:`phrit.layer.texture`):

        * an image (a path or an ``(H, W, 3)`` uint8 array) in the template's UV layout: split
          along the UV seams (:meth:`texture_layout`), ``.obj`` with ``<stem>.mtl`` and
          ``<stem>.png`` beside it, or ``.glb`` with ``TEXCOORD_0``;
        * per-vertex colours of a hand mesh registered to the template
          (:class:`~phrit.layer.texture.VertexColours`, a ``(T, 3|4)`` uint8 array, or a
          ``.ply`` / ``.obj`` / ``.off`` / ``.glb`` / ``.gltf`` mesh path): each output vertex
          gets the colour at its template location (:meth:`correspondence`), written as
          ``.ply``, ``.obj`` or ``.glb`` with vertex colours.

        A left hand (``is_left``: its vertices are already mirrored) gets reversed faces and
        the same texture."""
        import trimesh

        path = Path(path)
        v = vertices.detach().cpu().numpy()
        if v.shape != (self.num_vertices, 3):
            raise ValueError(f"vertices: expected ({self.num_vertices}, 3), got {v.shape}")
        if texture is not None:
            from phrit.layer import texture as tx

            source = tx.load_texture_source(texture)
            if isinstance(source, tx.VertexColours):
                c = self.correspondence()
                colours = source.on(
                    self.network.template_faces.cpu().numpy(),
                    c.face.cpu().numpy(),
                    c.barycentric.cpu().numpy(),
                )
                tx.write_coloured_mesh(path, v, self.faces(is_left).cpu().numpy(), colours)
                return path
            layout = self.texture_layout()
            split_v, split_f = layout.mesh(v, is_left=bool(is_left))
            tx.write_textured_mesh(path, split_v, split_f, layout.uv, source)
            return path
        mesh = trimesh.Trimesh(v, self.faces(is_left).cpu().numpy(), process=False)
        from phrit.util.atomic import atomic_path

        with atomic_path(path) as tmp:  # written whole or not at all; keeps the suffix
            mesh.export(tmp)
        return path
