"""PHRIT's training objective through the deformation field (paper §3.2), without Lightning.

:func:`loss_terms` evaluates the seven terms for one batch of scans; the LightningModule only
weighs and logs them. Also here: the sparse (E_mano) and dense (E_mano+) template
correspondences and the canonical off-surface sample pool. The scan points go to the
part-batched layout by :mod:`phrit.layer.parts`.

Shape letters: ``B`` scans, ``N`` surface points per scan, ``P`` = 16 parts, ``Q`` points per
part after grouping (``cap``), ``T`` template vertices, ``M`` correspondence points, ``U``
off-surface points.

Choices made here (the paper and docs/design.md leave them open)
------------------------------------------------------
* **Part grouping** of the scan points: :func:`phrit.layer.parts.group_by_part`.
* **E_mano** uses the registration's vertices, each assigned to its argmax-weight part; per step
  a random ``cap`` of them per part. **E_mano+** (ablation ``mano_plus``) uses ``factor × T``
  fixed barycentric points on the registration's faces (area-uniform, seeded) with the same
  barycentric points on the template as targets, part = argmax of the interpolated weights,
  the same per-step ``cap``: denser correspondences over training at equal cost per step.
* **Canonical domain Ω₀** (E_O is over ``Ω \\ Ω₀``): points within ``domain_radius`` of the
  template surface. A fixed pool of uniform points in the canonical box is drawn once, with
  each point's distance to the template surface; per step ``U`` are drawn from it. E_O uses the
  pool points outside Ω₀; E_IGR uses all of them plus ``U`` of the canonical images of the
  surface points jittered by ``near_std``.
* E_cycle is ``g(g⁻¹(x))`` vs ``x`` in the deformed part frame, both networks trained.
  With argmax part assignment part ``i``'s g_i then only sees points of its own region, but
  the inference layer blends every part with weight on a vertex (paper §3.3), so in a blend
  region it evaluates neighbouring parts' g_j where they were never trained
  (docs/capacity.md: on one scan that blend costs 0.17 mm of scan→recon). ``cycle="blend"``
  trains the map the layer uses: the cycle goes through the skinning-weighted sum of the
  parts' forward maps at the point's canonical image (:func:`blended_posing`), with the
  template's weights there (:meth:`PhritNetwork.canonical_weights`).
* **E_template** (not one of the paper's seven; weighted 1 by default since 2026-12-18,
  ``fidelity=no_template`` turns it off):
  ``mean |f|`` on ``num_template`` points per step drawn from the template's surface (the
  :class:`OffSurfacePool`'s surface samples), in ``length_unit``. The paper *defines* the
  canonical mesh to have the MANO template's shape (§3.1: same skeleton and shape, more
  vertices) but no term of its objective looks at f on the template: only the warm start does,
  and E_mano ties g⁻¹, not f. The anchor keeps the warm start's objective alive at a weight,
  so that RefNet's surface cannot drift inside the template while the DeformNets move.
* **Length unit.** E_SDF, E_cycle and E_mano are lengths, E_norm and E_IGR are unitless, so the
  paper's weights only mean something in a stated unit. They are applied with lengths in
  ``length_unit`` = 0.1 m, RefNet's normalisation (a hand is ~2 units long, the scale at which
  IGR-style SDF weights are usually set). In metres the L1 terms' parameter gradients are 10×
  smaller and, measured on the default world, E_norm then wins: E_SDF rose from 4 to 13 mm
  and E_mano from 2.4 to 4.9 mm over the first 140 steps while E_norm fell.
  E_O's ``alpha`` stays in 1/metre.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from phrit.geometry.sampling import sample_barycentric, sample_surface
from phrit.layer.model import PhritNetwork
from phrit.layer.parts import gather_grouped, group_by_part, part_area_weights
from phrit.layer.skeleton import invert_frames, transform_points
from phrit.nets.segments import PartSegments
from phrit.training.losses import (
    code_regularizer,
    cycle_loss,
    eikonal_loss,
    mano_loss,
    normal_loss,
    off_surface_loss,
    sdf_loss,
)

#: E_cycle's forward map (:func:`loss_terms`' ``cycle``)
CYCLE_MAPS = ("part", "blend")

__all__ = [
    "CYCLE_MAPS",
    "Correspondences",
    "OffSurfacePool",
    "barycentric_correspondences",
    "blended_posing",
    "fit_refnet_to_template",
    "loss_terms",
    "vertex_correspondences",
]


@dataclass
class Correspondences:
    """Fixed points on the template topology: ``corners (M, 3)`` vertex ids, ``bary (M, 3)``,
    ``parts (M,)``. A point of a mesh ``(..., T, 3)`` is ``Σ_k bary_k · v[corners_k]``."""

    corners: Tensor
    bary: Tensor
    parts: Tensor

    def to(self, device) -> Correspondences:
        return Correspondences(self.corners.to(device), self.bary.to(device), self.parts.to(device))

    def points(self, vertices: Tensor) -> Tensor:
        """``vertices (..., T, 3)`` -> ``(..., M, 3)``."""
        corner_pts = vertices[..., self.corners, :]  # (..., M, 3, 3)
        return (corner_pts * self.bary.to(vertices.dtype)[..., None]).sum(-2)


def vertex_correspondences(vertices, faces, weights) -> Correspondences:
    """E_mano: every template vertex, its part the argmax of its skinning weights."""
    t = np.asarray(vertices).shape[0]
    ids = torch.arange(t)
    bary = torch.zeros(t, 3)
    bary[:, 0] = 1.0
    parts = torch.as_tensor(np.asarray(weights).argmax(1), dtype=torch.long)
    return Correspondences(ids[:, None].expand(t, 3).clone(), bary, parts)


def barycentric_correspondences(vertices, faces, weights, factor: int = 10, seed: int = 0):
    """E_mano+: ``factor × T`` area-uniform barycentric points of the template's faces."""
    v, f, w = np.asarray(vertices), np.asarray(faces), np.asarray(weights)
    m = int(factor) * v.shape[0]
    fid, bary = sample_barycentric(v, f, m, np.random.default_rng(seed))
    corners = f[fid]
    parts = np.einsum("mk,mkp->mp", bary, w[corners]).argmax(1)
    return Correspondences(
        torch.as_tensor(corners, dtype=torch.long),
        torch.as_tensor(bary, dtype=torch.float32),
        torch.as_tensor(parts, dtype=torch.long),
    )


class OffSurfacePool:
    """Uniform points of the canonical box with their distance to the template surface, and
    area-uniform points of the template surface itself.

    Args:
        network: gives the canonical box and the template mesh.
        size: pool size.
        domain_radius: Ω₀ = points closer than this to the template surface, metres.
        seed: of the pool.
    """

    def __init__(
        self, network: PhritNetwork, size: int = 100_000, domain_radius: float = 0.01, seed: int = 0
    ) -> None:
        from scipy.spatial import cKDTree

        lo, hi = network.canonical_bounds.detach().cpu().double().numpy()
        rng = np.random.default_rng(seed)
        pts = rng.uniform(lo, hi, size=(size, 3))
        tv = network.template_vertices.detach().cpu().double().numpy()
        tf = network.template_faces.detach().cpu().numpy()
        dense, _ = sample_surface(tv, tf, 200_000, rng=rng)
        dist, _ = cKDTree(dense).query(pts, workers=-1)
        self.points = torch.as_tensor(pts, dtype=torch.float32)
        self.outside_domain = torch.as_tensor(dist > domain_radius)
        self.domain_radius = float(domain_radius)
        #: (50000, 3) area-uniform points of the template surface (E_template's draws)
        self.surface_points = torch.as_tensor(dense[:50_000], dtype=torch.float32)

    def sample(self, n: int, device, generator: torch.Generator | None = None):
        """``(points (n, 3), outside_domain (n,) bool)``."""
        idx = torch.randint(0, len(self.points), (n,), generator=generator)
        return self.points[idx].to(device), self.outside_domain[idx].to(device)

    def sample_surface(self, n: int, device, generator: torch.Generator | None = None) -> Tensor:
        """``(n, 3)`` points of the template surface (canonical space, metres)."""
        idx = torch.randint(0, len(self.surface_points), (n,), generator=generator)
        return self.surface_points[idx].to(device)


def loss_terms(
    network: PhritNetwork,
    batch: dict[str, Tensor],
    correspondences: Correspondences,
    pool: OffSurfacePool,
    cap: int = 128,
    mano_cap: int = 64,
    num_off: int = 2048,
    near_std: float = 0.005,
    alpha: float = 1000.0,
    with_normals: bool = True,
    length_unit: float = 0.1,
    part_weighting: str = "area",
    fused: bool = True,
    num_template: int = 0,
    cycle: str = "part",
) -> dict[str, Tensor]:
    """The seven terms (scalars, unweighted) for a batch of the scan datamodule.

    Length-valued terms (E_SDF, E_cycle, E_mano) are in units of ``length_unit`` metres (see
    the module docstring); ``with_normals=False`` skips E_norm's second-order graph (its weight
    is 0). ``part_weighting``: ``"area"`` weighs the capped parts' points by
    :func:`part_area_weights` in E_SDF, E_norm and E_cycle (every surface point counts by its
    share of the scan's area), ``"uniform"`` counts every kept point once.
    ``num_template > 0`` adds ``template``: E_template, ``mean |f|`` on that many template
    surface points drawn from ``pool`` (module docstring), in ``length_unit``.
    Keys: ``sdf, normal, cycle, mano, regu, off_surface, igr`` (``normal`` absent when skipped)
    and ``template`` when asked for.

    ``cycle``: ``"part"`` is the paper's E_cycle, ``‖g_p(g_p⁻¹(x)) − x‖`` with the point's own
    part ``p``; ``"blend"`` cycles through the inference layer's blended map instead,
    ``‖Σ_j w_j D_j g_j(C_j⁻¹ C_p g_p⁻¹(D_p⁻¹ x)) − x‖`` (:func:`blended_posing`; equal to
    ``"part"`` where one part has all the weight), so every part's DeformNet is trained
    wherever the layer blends it (module docstring).

    ``fused=True`` (training) computes the same terms with fewer, larger network calls: one
    InvDeformNet call for the surface and correspondence points, it and the DeformNet call of
    E_cycle on the real slots only (packed by part, :class:`phrit.nets.segments.PartSegments`),
    and one RefNet call (and one gradient) for the *real* surface points (padding skipped) and
    the E_O / E_IGR points together, its gradient from
    :meth:`~phrit.nets.RefNet.value_and_gradient` (hand-written, no double backward through
    RefNet). ``fused=False`` evaluates term by term (the reference;
    equal up to float round-off, ``scripts/bench_train_step.py``).
    """
    if num_template < 0:
        raise ValueError(f"num_template must be >= 0, got {num_template}")
    if cycle not in CYCLE_MAPS:
        raise ValueError(f"cycle: expected one of {list(CYCLE_MAPS)}, got {cycle!r}")
    if fused:
        args = (cap, mano_cap, num_off, near_std, alpha, with_normals, length_unit)
        return _loss_terms_fused(
            network, batch, correspondences, pool, *args, part_weighting, num_template, cycle
        )
    kp = batch["keypoints"]
    feats = network.skeleton(kp)
    gamma = network.shape_codes(batch["identity"])
    cond = network.conditioning(feats, gamma)  # (B, 16, C)
    frames = feats.part_frames  # (B, 16, 4, 4)
    num_parts = frames.shape[1]

    # surface points of the deformed scans, through the deformation field
    index, mask = group_by_part(batch["surface_parts"], num_parts, cap)
    pts = gather_grouped(batch["surface_points"], index)  # (B, P, Q, 3)
    nrm = gather_grouped(batch["surface_normals"], index)
    if part_weighting == "area":
        weight = part_area_weights(batch["surface_parts"], mask)
    elif part_weighting == "uniform":
        weight = mask
    else:
        raise ValueError(f"part_weighting: expected 'area' or 'uniform', got {part_weighting!r}")
    if with_normals:
        sdf, grad, y = network.deformed_sdf(pts, frames, cond, create_graph=True)
    else:
        xc, y = network.to_canonical(pts, frames, cond)
        sdf = network.refnet(xc)
    terms = {"sdf": sdf_loss(sdf, weight) / length_unit}
    if with_normals:
        terms["normal"] = normal_loss(grad, nrm, weight)
    if cycle == "blend":
        posed = blended_posing(network, y, mask, frames, cond)
        terms["cycle"] = cycle_loss(pts, posed, weight) / length_unit
    else:
        local = transform_points(invert_frames(frames), pts)
        terms["cycle"] = cycle_loss(local, network.deform(y, cond), weight) / length_unit

    # sparse correspondences with the MANO-format registration (local frames)
    corr = correspondences
    c_parts = corr.parts[None].expand(kp.shape[0], -1)
    c_index, c_mask = group_by_part(c_parts, num_parts, mano_cap)
    reg_pts = gather_grouped(corr.points(batch["registration"]), c_index)  # (B, P, Qm, 3)
    tmpl = corr.points(network.template_vertices)[None].expand(kp.shape[0], -1, -1)
    tmpl_pts = gather_grouped(tmpl, c_index)
    reg_local = transform_points(invert_frames(frames), reg_pts)
    target = transform_points(invert_frames(network.canonical_frames), tmpl_pts)
    terms["mano"] = mano_loss(network.inv_deform(reg_local, cond), target, c_mask) / length_unit
    terms["regu"] = code_regularizer(gamma)

    # canonical SDF regularisers
    off, outside = pool.sample(num_off, kp.device)
    near = y.new_zeros(0, 3)
    if near_std > 0:
        xc = transform_points(network.canonical_frames, y.detach())[mask]
        xc = xc[torch.randperm(len(xc), device=xc.device)[:num_off]]
        near = xc + near_std * torch.randn_like(xc)
    eik_pts = torch.cat([off, near], 0)
    f_eik, g_eik = network.refnet.gradient(eik_pts, create_graph=True)
    f_off = f_eik[: len(off)]
    terms["off_surface"] = off_surface_loss(f_off, alpha=alpha, mask=outside)
    terms["igr"] = eikonal_loss(g_eik)
    if num_template > 0:
        on_template = pool.sample_surface(num_template, kp.device)
        terms["template"] = sdf_loss(network.refnet(on_template)) / length_unit
    return terms


def _surface_weight(batch, mask, part_weighting: str) -> Tensor:
    if part_weighting == "area":
        return part_area_weights(batch["surface_parts"], mask)
    if part_weighting == "uniform":
        return mask
    raise ValueError(f"part_weighting: expected 'area' or 'uniform', got {part_weighting!r}")


def _pull_back(
    grad_canon: Tensor, mask: Tensor, jac: Tensor, network: PhritNetwork, inv_frames: Tensor
) -> Tensor:
    """∇f at the canonical images of the surface points, pulled back to the scan points
    through ``x_c = C_p y + t_p`` (canonical part frame), ``y = g⁻¹(l)`` and
    ``l = A_b x + c_b`` (the scan's part frame): ``∇ₓ f = A_bᵀ J Cᵀ ∇f``.

    ``grad_canon (n, 3)`` at the ``mask (B, P, Q)`` slots, ``jac (B, P, Q, 3, 3)`` with
    ``jac[..., a, c] = ∂y_c/∂l_a`` (:meth:`DeformNet.forward_with_jacobian`) -> ``(B, P, Q, 3)``
    (zero at padding). Everything here is first-order differentiable, so E_norm needs no
    double backward through g⁻¹ either.
    """
    slots = mask[..., None].expand(*mask.shape, 3)
    g = grad_canon.new_zeros(slots.shape).masked_scatter(slots, grad_canon)
    g = g @ network.canonical_frames[:, :3, :3].to(g.dtype)  # rows: (Cᵀ ∇f)ᵀ, (B, P, Q, 3)
    g = (jac * g[..., None, :]).sum(-1)  # J (Cᵀ ∇f)
    return g @ inv_frames[..., :3, :3]  # (A_bᵀ J Cᵀ ∇f)ᵀ


def blended_posing(
    network: PhritNetwork,
    y: Tensor,
    mask: Tensor,
    frames: Tensor,
    cond: Tensor,
    threshold: float = 1e-3,
    max_parts: int = 4,
) -> Tensor:
    """The inference layer's forward map at the canonical images of grouped surface points:
    ``Σ_j w_j D_j g_j(C_j⁻¹ x_c)``, ``x_c = C_p y`` (paper §3.3's blend, as
    :meth:`phrit.layer.model.HandModel.forward` poses a canonical vertex).

    ``y (B, P, Q, 3)`` part-local canonical points of each slot's part ``p``, ``mask (B, P, Q)``
    the real slots, posed part frames ``frames (B, P, 4, 4)``, ``cond (B, P, C)`` -> posed
    points ``(B, P, Q, 3)``, zero at padding. The weights ``w`` are the template's at ``x_c``
    (:meth:`PhritNetwork.canonical_weights`, exact: those of the closest template-surface
    point, not differentiated), sparsified like the layer's
    (:func:`phrit.layer.mesh.sparse_weights`: ``threshold``, at most ``max_parts``); the
    (point, part) pairs go through the DeformNets packed by part. Differentiable in ``y`` and
    the DeformNets' parameters and ``cond`` (first order).
    """
    from phrit.layer.mesh import sparse_weights

    bsz, num_parts = mask.shape[:2]
    xc = transform_points(network.canonical_frames, y)[mask]  # (n, 3)
    hand = mask.nonzero(as_tuple=True)[0]  # (n,)
    parts, values = sparse_weights(
        network.canonical_weights(xc).double(), threshold=threshold, max_parts=max_parts
    )
    row, k = (values > 0).nonzero(as_tuple=True)  # the live (point, part) pairs
    part = parts[row, k]
    order = torch.argsort(part * bsz + hand[row], stable=True)  # packed by (part, hand)
    row, part, weight = row[order], part[order], values[row, k][order].to(y.dtype)
    pair_hand = hand[row]
    counts = torch.bincount(part, minlength=num_parts).tolist()
    segments = PartSegments(
        torch.arange(len(row), device=y.device), part, pair_hand, tuple(counts), (bsz, num_parts, 1)
    )
    inv_canonical = invert_frames(network.canonical_frames)
    local = transform_points(inv_canonical[part], xc[row][:, None])[:, 0]  # (m, 3)
    posed_local = network.deform.forward_packed(local, cond, segments)
    posed = transform_points(frames[pair_hand, part], posed_local[:, None])[:, 0]
    blended = posed.new_zeros(xc.shape).index_add(0, row, weight[:, None] * posed)
    slots = mask[..., None].expand(*mask.shape, 3)
    return blended.new_zeros(slots.shape).masked_scatter(slots, blended)


def _loss_terms_fused(
    network,
    batch,
    correspondences,
    pool,
    cap,
    mano_cap,
    num_off,
    near_std,
    alpha,
    with_normals,
    length_unit,
    part_weighting,
    num_template=0,
    cycle="part",
) -> dict[str, Tensor]:
    """:func:`loss_terms` with shared network calls (same random draws, same order)."""
    kp = batch["keypoints"]
    bsz = kp.shape[0]
    feats = network.skeleton(kp)
    gamma = network.shape_codes(batch["identity"])
    cond = network.conditioning(feats, gamma)  # (B, 16, C)
    frames = feats.part_frames  # (B, 16, 4, 4)
    num_parts = frames.shape[1]
    inv_frames = invert_frames(frames)

    index, mask = group_by_part(batch["surface_parts"], num_parts, cap)
    pts = gather_grouped(batch["surface_points"], index)  # (B, P, Q, 3)
    nrm = gather_grouped(batch["surface_normals"], index)
    weight = _surface_weight(batch, mask, part_weighting)
    corr = correspondences
    c_index, c_mask = group_by_part(corr.parts[None].expand(bsz, -1), num_parts, mano_cap)
    reg_pts = gather_grouped(corr.points(batch["registration"]), c_index)  # (B, P, Qm, 3)
    tmpl = corr.points(network.template_vertices)[None].expand(bsz, -1, -1)
    target = transform_points(
        invert_frames(network.canonical_frames), gather_grouped(tmpl, c_index)
    )

    with torch.enable_grad():
        local = transform_points(inv_frames, pts)
        reg_local = transform_points(inv_frames, reg_pts)
        q = local.shape[2]
        # one InvDeformNet call: the surface points, then the correspondences, per part;
        # E_norm also takes its Jacobian (forward mode, first-order differentiable)
        # on the real slots only, packed by part (padding is never evaluated; zero in y_all)
        both = PartSegments.from_mask(torch.cat([mask, c_mask], dim=2))
        x_both = both.pack(torch.cat([local, reg_local], dim=2))
        if with_normals:
            y_all, jac_all = network.inv_deform.forward_with_jacobian_packed(x_both, cond, both)
            jac_all = both.unpack(jac_all)
        else:
            y_all = network.inv_deform.forward_packed(x_both, cond, both)
        y_all = both.unpack(y_all)
        y, y_reg = y_all[:, :, :q], y_all[:, :, q:]
        xc = transform_points(network.canonical_frames, y)  # (B, P, Q, 3)
        off, outside = pool.sample(num_off, kp.device)
        near = y.new_zeros(0, 3)
        if near_std > 0:
            xn = xc.detach()[mask]
            xn = xn[torch.randperm(len(xn), device=xn.device)[:num_off]]
            near = xn + near_std * torch.randn_like(xn)
        eik_pts = torch.cat([off, near], 0)
        surf = xc[mask]  # (n, 3): the real surface points only
        n = surf.shape[0]
        # (num_template, 3) template surface points for E_template (no input gradient needed)
        on_template = pool.sample_surface(num_template, kp.device) if num_template else off[:0]
        if with_normals:
            # ∇f at the surface and E_IGR points from one hand-written gradient pass
            f_grad, g_canon = network.refnet.value_and_gradient(torch.cat([surf, eik_pts], 0))
            f_surf, f_eik, g_eik = f_grad[:n], f_grad[n:], g_canon[n:]
            g_scan = _pull_back(g_canon[:n], mask, jac_all[:, :, :q], network, inv_frames)
            f_rest = network.refnet(on_template)
        else:
            f_eik, g_eik = network.refnet.value_and_gradient(eik_pts)
            f_rest = network.refnet(torch.cat([surf, on_template], 0))
            f_surf, f_rest = f_rest[:n], f_rest[n:]
    sdf = f_surf.new_zeros(mask.shape).masked_scatter(mask, f_surf)
    terms = {"sdf": sdf_loss(sdf, weight) / length_unit}
    if with_normals:
        terms["normal"] = normal_loss(g_scan, nrm, weight)
    if cycle == "blend":
        posed = blended_posing(network, y, mask, frames, cond)
        terms["cycle"] = cycle_loss(pts, posed, weight) / length_unit
    else:
        surface = PartSegments.from_mask(mask)
        cycled = surface.unpack(network.deform.forward_packed(surface.pack(y), cond, surface))
        terms["cycle"] = cycle_loss(local, cycled, weight) / length_unit
    terms["mano"] = mano_loss(y_reg, target, c_mask) / length_unit
    terms["regu"] = code_regularizer(gamma)
    terms["off_surface"] = off_surface_loss(f_eik[: len(off)], alpha=alpha, mask=outside)
    terms["igr"] = eikonal_loss(g_eik)
    if num_template > 0:
        terms["template"] = sdf_loss(f_rest) / length_unit
    return terms


def fit_refnet_to_template(
    network: PhritNetwork,
    steps: int = 300,
    lr: float = 1e-3,
    num_points: int = 4096,
    alpha: float = 1000.0,
    length_unit: float = 0.1,
    off_surface_weight: float = 0.1,
    final_lr_fraction: float = 1.0,
    seed: int = 0,
) -> list[float]:
    """Warm start: fit RefNet alone to the canonical template mesh (zero pose, mean shape).

    Minimises ``mean |f| + mean ‖∇f − n‖`` on template surface samples (with their face
    normals) ``+ E_IGR + E_O`` on the canonical off-surface pool, for ``steps`` Adam steps.
    Returns the objective per step. ``steps=0`` leaves the geometric (sphere) initialisation.

    Why: from the sphere, the cheapest way for E_SDF / E_norm to fall in the first steps is
    for g⁻¹ to warp every scan onto the sphere (E_mano, in metres, is too weak to stop it),
    a detour the short CPU schedule never recovers from. Starting f at the template's SDF
    makes the rigid part-wise unposing (g = identity) already nearly right.
    """
    if steps <= 0:
        return []
    gen = torch.Generator().manual_seed(seed)
    rng = np.random.default_rng(seed)
    tv = network.template_vertices.detach().cpu().double().numpy()
    tf = network.template_faces.detach().cpu().numpy()
    pts, nrm = sample_surface(tv, tf, 20 * num_points, rng=rng)
    dev = network.template_vertices.device
    pts_t = torch.as_tensor(pts, dtype=torch.float32, device=dev)
    nrm_t = torch.as_tensor(nrm, dtype=torch.float32, device=dev)
    pool = OffSurfacePool(network, size=50_000, seed=seed)
    optim = torch.optim.Adam(network.refnet.parameters(), lr=lr)
    decay = float(final_lr_fraction) ** (1.0 / max(steps - 1, 1))
    sched = torch.optim.lr_scheduler.ExponentialLR(optim, gamma=decay)
    history = []
    for _ in range(steps):
        idx = torch.randint(0, len(pts_t), (num_points,), generator=gen).to(dev)
        off, outside = pool.sample(num_points, dev, generator=gen)
        x = torch.cat([pts_t[idx], off])
        sdf, grad = network.refnet.gradient(x, create_graph=True)
        n = num_points
        loss = (
            sdf_loss(sdf[:n]) / length_unit
            + normal_loss(grad[:n], nrm_t[idx])
            + eikonal_loss(grad)
            + off_surface_weight * off_surface_loss(sdf[n:], alpha=alpha, mask=outside)
        )
        optim.zero_grad()
        loss.backward()
        optim.step()
        sched.step()
        history.append(float(loss.detach()))
    optim.zero_grad(set_to_none=True)
    return history
