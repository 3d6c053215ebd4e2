"""Fitting a MANO-format layer (:mod:`phrit.mano.layer`) to targets.

The fits (:func:`fit_to_vertices`, :func:`fit_to_keypoints`, :func:`fit_to_points`) optimise
the full pose (48), trans and betas by batched Levenberg-Marquardt (one damping per sample,
Marquardt's diagonal scaling) on the layer's exact analytic Jacobian
(:meth:`ManoLayer.jacobian`); samples do not interact, and a fit typically takes 5-20
iterations. Costs are mean *squared* distances in mm² (the geometry is metres; the cost is
scaled by 1000² so that tolerances are meaningful) plus the priors
``pose_prior_weight · |θ_hand - mean|²`` (rad², about the layer's mean pose, mirrored for
left hands) and ``betas_weight · |betas|²``. Without ``init`` the rigid part is initialised by
a batched Kabsch alignment of the mean-pose hand onto the target. Fits return a
:class:`ManoFit` whose ``pose`` is the full pose (registration form).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from phrit.geometry.transforms import matrix_to_axis_angle
from phrit.mano.layer import NUM_POSE, ManoLayer, ManoOutput

__all__ = ["ManoFit", "chamfer_l1", "fit_to_keypoints", "fit_to_points", "fit_to_vertices"]

_MM2 = 1e6  # (mm per m)^2: the fits' data terms are in mm^2


@dataclass
class ManoFit:
    """Fitted parameters (detached) in the registration form, and their result.

    pose (B, 48) full axis-angle; betas (B, S); trans (B, 3); vertices (B, V, 3);
    joints (B, 16, 3); mean_error (B,) metres (the fit's per-sample error, see each fit).
    """

    pose: Tensor
    betas: Tensor
    trans: Tensor
    vertices: Tensor
    joints: Tensor
    mean_error: Tensor

    def params(self) -> dict[str, Tensor]:
        """``{'pose', 'betas', 'trans'}`` -- usable as ``init`` of another fit."""
        return {"pose": self.pose, "betas": self.betas, "trans": self.trans}

    def registrations(self) -> list[dict[str, np.ndarray]]:
        """One MANO-style registration dict per sample (float64 numpy): pose (48,),
        betas (S,), trans (3,), v (V, 3), J_transformed (16, 3)."""

        def arr(t: Tensor) -> np.ndarray:
            return t.detach().cpu().to(torch.float64).numpy()

        pose, betas, trans, v, j = map(
            arr, (self.pose, self.betas, self.trans, self.vertices, self.joints)
        )
        return [
            {
                "pose": pose[i],
                "betas": betas[i],
                "trans": trans[i],
                "v": v[i],
                "J_transformed": j[i],
            }
            for i in range(pose.shape[0])
        ]


def _check_target(name: str, target: Any, layer: ManoLayer, count: int | None) -> Tensor:
    t = target if isinstance(target, Tensor) else torch.as_tensor(np.asarray(target))
    t = t.detach().to(dtype=layer.dtype, device=layer.v_template.device)
    want = f"(B, {count}, 3)" if count is not None else "(B, N, 3)"
    if t.ndim != 3 or t.shape[2] != 3 or (count is not None and t.shape[1] != count):
        raise ValueError(f"{name}: expected shape {want}, got {tuple(t.shape)}")
    if t.shape[0] == 0 or t.shape[1] == 0:
        raise ValueError(f"{name}: empty, shape {tuple(t.shape)}")
    finite = torch.isfinite(t).flatten(1).all(dim=1)
    if not bool(finite.all()):
        idx = int((~finite).nonzero()[0, 0])
        raise ValueError(f"{name}: NaN or inf at sample index {idx}")
    return t


def _check_fit_args(iters: int, **weights: float) -> None:
    if int(iters) != iters or iters < 1:
        raise ValueError(f"iters: expected a positive integer, got {iters}")
    for name, w in weights.items():
        if not (np.isfinite(w) and w >= 0):
            raise ValueError(f"{name}: expected a finite weight >= 0, got {w}")


def _mean_pose(layer: ManoLayer, batch: int, sign: Tensor | None) -> Tensor:
    """(B, 48) the layer's mean pose (zero orient + hands_mean) in the caller's frame."""
    pose = torch.cat([layer.v_template.new_zeros(batch, 3), layer.hands_mean.expand(batch, -1)], 1)
    return pose if sign is None else layer._mirror(pose, sign)


def _init_params(layer: ManoLayer, init: Any, batch: int, sign: Tensor | None) -> dict:
    """Initial pose (B, 48), betas (B, S), trans (B, 3) from ``init`` or the mean pose."""
    zeros = layer.v_template.new_zeros
    out = {
        "pose": _mean_pose(layer, batch, sign),
        "betas": zeros(batch, layer.num_betas),
        "trans": zeros(batch, 3),
    }
    if init is None:
        return out
    if isinstance(init, ManoFit):
        init = init.params()
    if not isinstance(init, Mapping):
        raise ValueError(f"init: expected a mapping with pose/betas/trans, got {type(init)}")
    unknown = set(init) - {"pose", "betas", "trans", "v", "J_transformed"}
    if unknown:
        raise ValueError(f"init: unknown keys {sorted(unknown)} (expected pose, betas, trans)")
    for key, width in (("pose", NUM_POSE), ("betas", layer.num_betas), ("trans", 3)):
        value = init.get(key)
        if value is None:
            continue
        value = value if isinstance(value, Tensor) else torch.as_tensor(np.asarray(value))
        value = value.detach().to(dtype=layer.dtype, device=layer.v_template.device)
        if value.ndim == 1:
            value = value[None].expand(batch, -1)
        if key == "betas" and value.ndim == 2 and value.shape[1] < width:
            value = torch.cat([value, zeros(value.shape[0], width - value.shape[1])], dim=1)
        if tuple(value.shape) != (batch, width):
            raise ValueError(
                f"init[{key!r}]: expected shape ({batch}, {width}), got {tuple(value.shape)}"
            )
        if not bool(torch.isfinite(value).all()):
            raise ValueError(f"init[{key!r}]: contains NaN or inf")
        out[key] = value.clone()
    return out


def _kabsch(source: Tensor, target: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Batched least-squares rotation of (B, N, 3) onto (B, N, 3):
    ``target ≈ R (source - ms) + mt``; returns R (B, 3, 3), ms (B, 3), mt (B, 3)."""
    ms, mt = source.mean(1, keepdim=True), target.mean(1, keepdim=True)
    h = (source - ms).transpose(1, 2) @ (target - mt)  # (B, 3, 3)
    u, _, vh = torch.linalg.svd(h)
    d = torch.sign(torch.linalg.det(vh.transpose(1, 2) @ u.transpose(1, 2)))
    d = torch.where(d == 0, torch.ones_like(d), d)
    diag = torch.cat([torch.ones_like(h[:, 0, :2]), d[:, None]], dim=1)
    rot = vh.transpose(1, 2) @ torch.diag_embed(diag) @ u.transpose(1, 2)
    return rot, ms[:, 0], mt[:, 0]


def _rigid_init(layer, params: dict, target: Tensor, which: str, sign) -> None:
    """Set the global orient and trans by aligning the hand (at its initial articulation)
    onto ``target``: Kabsch on 'vertices' / 'keypoints' correspondences, or the centroids
    only ('centroid', orient zero)."""
    with torch.no_grad():
        pose = params["pose"].clone()
        pose[:, :3] = 0.0
        out = layer._evaluate(pose, params["betas"], torch.zeros_like(params["trans"]), sign)
        src = out.keypoints if which == "keypoints" else out.vertices
        params["pose"] = pose
        if which == "centroid":
            params["trans"] = target.mean(1) - src.mean(1)
            return
        rot, ms, mt = _kabsch(src, target)
        root = out.joints[:, 0]
        # R (v - J0) + J0 + t = R (v - ms) + mt  =>  t = mt - J0 - R (ms - J0); this holds in
        # the left frame too, since M R(mirror(r)) M = R(r).
        pose[:, :3] = matrix_to_axis_angle(rot)
        params["trans"] = mt - root - (rot @ (ms - root)[..., None])[..., 0]


class _Params:
    """Packs pose (48), trans (3) and, when fitted, betas (S) into one (B, P) vector, the
    column order of :meth:`ManoLayer.jacobian`."""

    def __init__(self, params: dict, fit_betas: bool) -> None:
        self.fixed_betas = None if fit_betas else params["betas"]
        parts = [params["pose"], params["trans"]] + ([params["betas"]] if fit_betas else [])
        self.x0 = torch.cat(parts, dim=1)
        self.size = self.x0.shape[1]

    def unpack(self, x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        pose, trans = x[:, :NUM_POSE], x[:, NUM_POSE : NUM_POSE + 3]
        betas = x[:, NUM_POSE + 3 :] if self.fixed_betas is None else self.fixed_betas
        return pose, betas, trans


class _Prior:
    """``wp |θ_hand - mean|² + wb |β|²`` (B,) with its gradient and (diagonal) Hessian
    (Gauss-Newton halves: g = Jᵀr, H = JᵀJ for r = (√wp (θ_hand - mean), √wb β))."""

    def __init__(self, mean_pose: Tensor, packer: _Params, wp: float, wb: float) -> None:
        self.mean, self.packer = mean_pose, packer
        diag = mean_pose.new_zeros(packer.size)
        diag[3:NUM_POSE] = wp
        if packer.fixed_betas is None:
            diag[NUM_POSE + 3 :] = wb
        self.diag = diag
        self.target = torch.cat(
            [mean_pose, mean_pose.new_zeros(mean_pose.shape[0], packer.size - NUM_POSE)], 1
        )

    def cost(self, x: Tensor) -> Tensor:
        return (self.diag * (x - self.target) ** 2).sum(1)

    def normal(self, x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        return self.cost(x), torch.diag_embed(self.diag.expand_as(x)), self.diag * (x - self.target)


def _levenberg_marquardt(cost_fn, normal_fn, x0: Tensor, iters: int, rtol: float | None = None):
    """Batched Levenberg-Marquardt on per-sample least-squares costs (B,).

    ``cost_fn(x) -> (B,)``; ``normal_fn(x) -> (cost, H = JᵀJ (B, P, P), g = Jᵀr (B, P))``.
    One damping per sample with Marquardt's diagonal scaling (so the parameters' units do not
    matter); a sample stops once an accepted step lowers its cost by less than ``rtol``
    (relative; default max(1e-10, 10 eps of the dtype)), or its damping exceeds 1e12."""
    if rtol is None:
        rtol = max(1e-10, 10 * torch.finfo(x0.dtype).eps)
    x = x0.detach().clone()
    cost, h, g = normal_fn(x)
    lam = torch.full_like(cost, 1e-3)
    done = torch.zeros_like(cost, dtype=torch.bool)
    for _ in range(iters):
        d = torch.diagonal(h, dim1=1, dim2=2)
        d = d.clamp_min(1e-12 * d.amax(1, keepdim=True).clamp_min(1e-30))
        step = -torch.linalg.solve(h + torch.diag_embed(lam[:, None] * d), g[..., None])[..., 0]
        step = torch.where(torch.isfinite(step) & ~done[:, None], step, torch.zeros_like(step))
        cost_new = cost_fn(x + step)
        accept = (cost_new < cost) & torch.isfinite(cost_new) & ~done
        small = (cost - cost_new) <= rtol * cost
        done = done | (accept & small) | (lam > 1e12) | (cost <= 1e-30)
        x = torch.where(accept[:, None], x + step, x)
        lam = torch.where(accept, (lam / 3.0).clamp_min(1e-12), lam * 4.0)
        if bool(done.all()):
            break
        if bool(accept.any()):
            cost, h, g = normal_fn(x)
    return x


def _finish(layer, packer: _Params, x: Tensor, sign, error_fn) -> ManoFit:
    pose, betas, trans = (t.detach().clone() for t in packer.unpack(x))
    with torch.no_grad():
        out = layer._evaluate(pose, betas, trans, sign)
        err = error_fn(out)
    return ManoFit(pose, betas, trans, out.vertices, out.joints, err)


def _keypoint_jacobian(layer: ManoLayer, jv_t: Tensor, jj_t: Tensor) -> Tensor:
    """(B, P, 3, 21) from the transposed vertex and joint Jacobians, like the keypoints."""
    return torch.cat([jj_t, jv_t[..., layer.tip_vertex_ids]], dim=-1)[..., layer.keypoint_order]


def _normal_terms(jac_t: Tensor, res: Tensor, weight: Tensor | None = None):
    """H = Jᵀ diag(weight) J (B, P, P) and g = Jᵀ res (B, P) from the transposed Jacobian
    (B, P, 3, N), residuals (B, N, 3) (already weighted) and row weights (B, N) or None."""
    j = jac_t.flatten(2)  # (B, P, 3N)
    jw = j if weight is None else (jac_t * weight[:, None, None, :]).flatten(2)
    h = jw @ j.transpose(1, 2)
    g = (j @ res.transpose(1, 2).reshape(res.shape[0], -1, 1))[..., 0]
    return h, g


def _fit_correspondences(
    layer, target, which, init, iters, pose_prior_weight, betas_weight, is_left, fit_betas
) -> ManoFit:
    batch = target.shape[0]
    sign = layer._mirror_sign(is_left, batch)
    with torch.no_grad():
        params = _init_params(layer, init, batch, sign)
        if init is None:
            _rigid_init(layer, params, target, which, sign)
        packer = _Params(params, fit_betas)
        prior = _Prior(_mean_pose(layer, batch, sign), packer, pose_prior_weight, betas_weight)
        scale2 = _MM2 / target.shape[1]  # cost = mean squared distance in mm² + priors

        def points(out: ManoOutput) -> Tensor:
            return out.keypoints if which == "keypoints" else out.vertices

        def cost_fn(x: Tensor) -> Tensor:
            out = layer._evaluate(*packer.unpack(x), sign)
            return scale2 * ((points(out) - target) ** 2).sum((1, 2)) + prior.cost(x)

        def normal_fn(x: Tensor):
            out, jv, jj = layer._evaluate_jacobian(*packer.unpack(x), sign)
            jac = _keypoint_jacobian(layer, jv, jj) if which == "keypoints" else jv
            res = points(out) - target
            h, g = _normal_terms(jac[:, : packer.size], res)
            p_cost, p_h, p_g = prior.normal(x)
            cost = scale2 * (res**2).sum((1, 2)) + p_cost
            return cost, scale2 * h + p_h, scale2 * g + p_g

        x = _levenberg_marquardt(cost_fn, normal_fn, packer.x0, iters)
        return _finish(
            layer, packer, x, sign, lambda out: (points(out) - target).norm(dim=-1).mean(-1)
        )


def fit_to_vertices(
    layer: ManoLayer,
    target_vertices: Any,
    init: Any = None,
    iters: int = 50,
    pose_prior_weight: float = 1e-4,
    betas_weight: float = 1e-4,
    is_left: Any = False,
    fit_betas: bool = True,
) -> ManoFit:
    """Register the layer's model to target surfaces with known vertex correspondence.

    Minimises, per sample, ``mean_v |v(θ, β, t) - target_v|²`` (mm²)
    ``+ pose_prior_weight |θ_hand - mean|²`` (rad²) ``+ betas_weight |β|²`` over the full pose
    (48), trans and betas (unless ``fit_betas`` is False) by batched Levenberg-Marquardt with
    the layer's analytic Jacobian (at most ``iters`` iterations; typically 5-20 are used).
    Without ``init`` the hand starts in the mean pose with zero betas and a Kabsch alignment
    of its vertices onto the target. The default priors are weak: they only pin directions
    the vertices leave free and bias an exact fit by far less than 1e-4 m.

    Args:
        layer: the :class:`ManoLayer` (its dtype is the fit's; float64 for registrations).
        target_vertices: (B, V, 3) metres, in the layer's vertex order.
        init: ``{'pose' (B, 48) | (48,), 'betas', 'trans'}`` (registration form) or a
            :class:`ManoFit`.
        is_left: fit a left hand (parameters in the left convention).
    Returns:
        :class:`ManoFit`; ``mean_error`` (B,) is the mean vertex distance in metres.
    """
    _check_fit_args(iters, pose_prior_weight=pose_prior_weight, betas_weight=betas_weight)
    target = _check_target("target_vertices", target_vertices, layer, layer.num_vertices)
    return _fit_correspondences(
        layer,
        target,
        "vertices",
        init,
        iters,
        pose_prior_weight,
        betas_weight,
        is_left,
        fit_betas,
    )


def fit_to_keypoints(
    layer: ManoLayer,
    target_keypoints: Any,
    init: Any = None,
    iters: int = 50,
    pose_prior_weight: float = 1e-2,
    betas_weight: float = 1e-2,
    is_left: Any = False,
    fit_betas: bool = True,
) -> ManoFit:
    """Fit to 21 keypoints (B, 21, 3), OpenPose order, metres -- e.g. to initialise
    :func:`fit_to_points`. The objective and solver of :func:`fit_to_vertices` on the
    keypoints (mm²); the priors are stronger by default, since 21 points leave finger twist
    and most of the shape free. ``mean_error`` is the mean keypoint distance in metres."""
    _check_fit_args(iters, pose_prior_weight=pose_prior_weight, betas_weight=betas_weight)
    target = _check_target("target_keypoints", target_keypoints, layer, 21)
    return _fit_correspondences(
        layer,
        target,
        "keypoints",
        init,
        iters,
        pose_prior_weight,
        betas_weight,
        is_left,
        fit_betas,
    )


def _nearest(
    src: Tensor,
    dst: Tensor,
    chunk: int = 4096,
    src_normals: Tensor | None = None,
    dst_normals: Tensor | None = None,
) -> Tensor:
    """Index (B, P) into dst (B, Q, 3) of the nearest neighbour of each src (B, P, 3) point.

    With unit normals of both (B, P, 3), (B, Q, 3): the nearest *normal-compatible* one
    (normals less than 90° apart; the nearest of all where none is)."""
    idx = []
    for s in range(0, src.shape[1], chunk):
        d = torch.cdist(src[:, s : s + chunk], dst)
        if src_normals is not None and dst_normals is not None:
            facing = src_normals[:, s : s + chunk] @ dst_normals.transpose(1, 2) > 0
            d = d + (~facing) * (d.amax((1, 2), keepdim=True) + 1.0)
        idx.append(d.argmin(-1))
    return torch.cat(idx, dim=1)


def _vertex_normals(verts: Tensor, faces: Tensor, sign: Tensor | None) -> Tensor:
    """(B, V, 3) outward unit vertex normals (area-weighted) of posed vertices (B, V, 3);
    ``sign`` (B, 1) -1 for mirrored (left) samples, whose right-hand winding points inward."""
    tri = verts[:, faces]  # (B, F, 3, 3)
    fn = torch.cross(tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0], dim=-1)
    vn = torch.zeros_like(verts)
    for k in range(3):
        vn = vn.index_add(1, faces[:, k], fn)
    vn = vn / vn.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return vn if sign is None else vn * sign[..., None]


def _gather(points: Tensor, idx: Tensor) -> Tensor:
    """points (B, Q, 3), idx (B, P) -> (B, P, 3)."""
    return torch.take_along_dim(points, idx[..., None], dim=1)


def chamfer_l1(a: Tensor, b: Tensor) -> Tensor:
    """(B,) symmetric Chamfer-L1 between point sets a (B, P, 3) and b (B, Q, 3):
    ½ (mean_a min_b |a - b| + mean_b min_a |a - b|), unsquared distances."""
    ab = (a - _gather(b, _nearest(a, b))).norm(dim=-1).mean(-1)
    ba = (b - _gather(a, _nearest(b, a))).norm(dim=-1).mean(-1)
    return 0.5 * (ab + ba)


def fit_to_points(
    layer: ManoLayer,
    target_points: Any,
    init: Any = None,
    rounds: int = 10,
    iters: int = 5,
    pose_prior_weight: float = 1e-3,
    betas_weight: float = 1e-3,
    is_left: Any = False,
    fit_betas: bool = True,
    trim: float | None = None,
    target_normals: Any = None,
) -> ManoFit:
    """Correspondence-free fit to point sets (B, N, 3) metres (e.g. scans), ICP-style.

    ``rounds`` times: pair every model vertex with its nearest target point and every target
    point with its nearest model vertex (no gradient through the pairing), then at most
    ``iters`` Levenberg-Marquardt iterations on
    ``½ (mean_v |v - p(v)|² + mean_n |p_n - v(n)|²)`` (mm²) + the priors of
    :func:`fit_to_vertices`, the pairs fixed. Nearest-neighbour fits converge only from
    nearby: pass ``init`` from :func:`fit_to_keypoints` or :func:`fit_to_vertices` (without it
    the hand starts in the mean pose, unrotated, centred on the points). ``mean_error`` (B,)
    is :func:`chamfer_l1` between the model vertices and the points, metres.

    ``trim`` (for partial scans): each round, a vertex -> point pair longer than ``trim`` ×
    the median point -> vertex distance of that round is left out of the vertex -> point
    term. Every scan point has its counterpart on the hand, so that median measures the
    current misfit whatever the scan covers, while the vertices of a side the scan did not
    see have no point to go to: paired with the seen side's nearest points they would pull
    the hand onto it (the mean is then over the kept vertices).

    ``target_normals`` (B, N, 3), outward unit normals of the points: pairs only join a point
    and a vertex whose normals are less than 90° apart (the vertex normals of the posed
    model). Without them, a hand offset towards a one-sided scan by half a finger's
    thickness is a local minimum: the points, midway between the finger's two sides, pull
    on both.
    """
    _check_fit_args(iters, pose_prior_weight=pose_prior_weight, betas_weight=betas_weight)
    if int(rounds) != rounds or rounds < 1:
        raise ValueError(f"rounds: expected a positive integer, got {rounds}")
    if trim is not None and not trim > 0:
        raise ValueError(f"trim: expected a positive factor or None, got {trim}")
    target = _check_target("target_points", target_points, layer, None)
    batch, npts = target.shape[:2]
    normals = None
    if target_normals is not None:
        normals = _check_target("target_normals", target_normals, layer, npts)
        if normals.shape != target.shape:
            raise ValueError(
                f"target_normals: expected shape {tuple(target.shape)}, got {tuple(normals.shape)}"
            )
    sign = layer._mirror_sign(is_left, batch)
    with torch.no_grad():
        params = _init_params(layer, init, batch, sign)
        if init is None:
            _rigid_init(layer, params, target, "centroid", sign)
        packer = _Params(params, fit_betas)
        prior = _Prior(_mean_pose(layer, batch, sign), packer, pose_prior_weight, betas_weight)
        w_n = 0.5 * _MM2 / npts  # point -> nearest vertex term
        x = packer.x0
        for _ in range(rounds):
            verts = layer._evaluate(*packer.unpack(x), sign).vertices
            vn = None if normals is None else _vertex_normals(verts, layer.faces_right, sign)
            to_target = _gather(target, _nearest(verts, target, 4096, vn, normals))  # (B, V, 3)
            to_model = _nearest(target, verts, 4096, normals, vn)  # (B, N)
            kept = torch.ones_like(verts[..., 0])  # (B, V): vertices in the vertex -> point term
            if trim is not None:
                gap = (target - _gather(verts, to_model)).norm(dim=-1).median(-1).values
                kept = ((verts - to_target).norm(dim=-1) <= trim * gap[:, None]).to(verts.dtype)
            # vertex -> nearest point term, a mean over the kept vertices (B, V)
            w_v = 0.5 * _MM2 * kept / kept.sum(-1, keepdim=True).clamp_min(1.0)
            # per vertex: how many points pair with it, and the sum of those points
            count = torch.zeros_like(verts[..., 0]).scatter_add_(
                1, to_model, torch.ones_like(target[..., 0])
            )
            point_sum = torch.zeros_like(verts).scatter_add_(
                1, to_model[..., None].expand(-1, -1, 3), target
            )

            def cost_fn(x: Tensor, to_target=to_target, to_model=to_model, w_v=w_v) -> Tensor:
                v = layer._evaluate(*packer.unpack(x), sign).vertices
                ab = (w_v * ((v - to_target) ** 2).sum(-1)).sum(-1)
                ba = ((target - _gather(v, to_model)) ** 2).sum((1, 2))
                return ab + w_n * ba + prior.cost(x)

            def normal_fn(
                x: Tensor, to_target=to_target, count=count, point_sum=point_sum, w_v=w_v
            ):
                out, jv, _ = layer._evaluate_jacobian(*packer.unpack(x), sign)
                v = out.vertices
                # sum over the pairs of each vertex: residual v_i - p and Jacobian J_i
                res = w_v[..., None] * (v - to_target) + w_n * (count[..., None] * v - point_sum)
                weight = w_v + w_n * count  # (B, V)
                p_cost, p_h, p_g = prior.normal(x)
                cost = cost_fn(x)
                h, g = _normal_terms(jv[:, : packer.size], res, weight)
                return cost, h + p_h, g + p_g

            x = _levenberg_marquardt(cost_fn, normal_fn, x, iters)
        return _finish(layer, packer, x, sign, lambda out: chamfer_l1(out.vertices, target))
