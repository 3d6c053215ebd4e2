"""DeformNets ``g_i`` / InvDeformNets ``g_i⁻¹``, bone encoder and shape codes (paper §3.1–3.2).

Shape letters
-------------
``B`` batch (hands), ``P`` parts (16, or a subset selected by ``parts``), ``N`` points per part,
``C`` conditioning width (166 for PHRIT), ``I`` / ``O`` / ``H`` input / output / hidden width,
``J`` = 20 bones, ``G`` = 16 global bone features, ``S`` = 128 shape-code width.

Conventions and choices (where SPEC §3 and the paper leave them open)
---------------------------------------------------------------------
* All 16 parts live in one module: every linear layer is one weight tensor ``(P, I, O)`` and one
  bias ``(P, O)``, applied with a broadcast batched matmul (no Python loop over parts).
* The conditioning ``c_i = [θ_i ⊕ γ ⊕ F_g ⊕ L_i]`` is constant per (hand, part), so the first
  layer splits its weight into a point block ``(P, I, H)`` and a conditioning block
  ``(P, C, H)``; the conditioning block is applied once per (hand, part) and broadcast over the
  ``N`` points. This is exactly ``Linear([x, c])``.
* :class:`DeformNet` ``form="skip"`` (the paper's deformation skip connections):
  ``y⁰ = x``, ``yⁿ⁺¹ = yⁿ + hⁿ⁺¹([yⁿ, c])`` for ``stages`` stages (the paper's N + 1), each
  ``hⁿ`` a :class:`PartMLP` of ``layers_per_stage`` linear layers. ``form="holistic"`` (the
  ablation): ``y = x + h([x, c])`` with one PartMLP of ``stages * layers_per_stage`` linear
  layers, i.e. the same number of linear layers and the same hidden width.
* The last linear layer of every stage starts at zero (weights and bias), so a fresh DeformNet
  is the identity; the hidden layers use ``nn.Linear``'s default (Kaiming-uniform) init, per
  part.
* Points are in metres in the part's local frame. Inside, ``x`` is divided by ``point_scale``
  (default 0.05 m, a finger segment's half-size order) and each stage's residual multiplied by
  it, so the MLP sees O(1) inputs; the mapping is still metres -> metres.
* Activation ``softplus(β=100)`` (smooth, as E_norm differentiates through ``g_i⁻¹``), as
  :class:`phrit.nets.activations.Softplus` (torch's under autograd, a faster form without).
* Bone lengths enter :func:`part_conditioning` and :class:`GlobalBoneEncoder` divided by
  ``length_scale`` (default 0.1 m) so that they are O(1) like θ in radians; the code's inputs
  are still metres.
* Padding: a DeformNet maps every point it is given; padded points are meaningless but finite,
  and the losses ignore them through their masks (:func:`phrit.training.losses.masked_mean`).
* InvDeformNets are a second :class:`DeformNet` with the same arguments.
* Packed rows (:meth:`DeformNet.forward_packed`, the fused training step): the real slots of
  the grouped layout in (part, hand, slot) order (:class:`phrit.nets.segments.PartSegments`),
  each part's layers applied to its own rows by :func:`phrit.nets.segments.segment_matmul`, so
  padding costs nothing; the same function as :meth:`DeformNet.forward` on those slots, up to
  float round-off. First-order differentiable only.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from phrit.conventions import NUM_BONES, NUM_PARTS
from phrit.layer.skeleton import LENGTH_DIM, POSE_DIM
from phrit.nets.activations import (
    Softplus,
    softplus_and_slope_autograd,
    softplus_unit_,
    softplus_unit_and_slope_,
    softplus_value_and_slope,
)
from phrit.nets.segments import PartSegments, segment_matmul

SHAPE_CODE_DIM = 128
GLOBAL_BONE_DIM = 16
#: Width of ``[θ_i ⊕ γ ⊕ F_g ⊕ L_i]`` = 17 + 128 + 16 + 5.
CONDITION_DIM = POSE_DIM + SHAPE_CODE_DIM + GLOBAL_BONE_DIM + LENGTH_DIM
DEFORM_FORMS = ("skip", "holistic")


def _check_shape(name: str, t: Tensor, shape: tuple) -> None:
    """``shape`` entries of None match anything."""
    ok = t.ndim == len(shape) and all(
        s is None or s == d for s, d in zip(shape, t.shape, strict=True)
    )
    if not ok:
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name}: expected shape {want}, got {tuple(t.shape)}")


class PartMLP(nn.Module):
    """``P`` independent MLPs in one module: ``(B, P, N, I), (B, P, C) -> (B, P, N, O)``.

    Args:
        num_parts: ``P``.
        in_dim: per-point input width ``I``.
        out_dim: output width ``O``.
        hidden: hidden width ``H``.
        layers: number of linear layers (>= 1).
        cond_dim: per-part conditioning width ``C`` (0 = none).
        softplus_beta: β of the soft-plus between layers.
        zero_last: initialise the last layer to zero (output 0).

    Attributes:
        weights: ParameterList, layer ``l`` of shape ``(P, in_l, out_l)``.
        biases: ParameterList, layer ``l`` of shape ``(P, out_l)``.
        cond_weight: ``(P, C, H_0)``, the conditioning block of the first layer (``H_0`` the
            first layer's output width).
    """

    def __init__(
        self,
        num_parts: int = NUM_PARTS,
        in_dim: int = 3,
        out_dim: int = 3,
        hidden: int = 128,
        layers: int = 2,
        cond_dim: int = 0,
        softplus_beta: float = 100.0,
        zero_last: bool = True,
    ) -> None:
        super().__init__()
        for name, val, low in (
            ("num_parts", num_parts, 1),
            ("in_dim", in_dim, 1),
            ("out_dim", out_dim, 1),
            ("hidden", hidden, 1),
            ("layers", layers, 1),
            ("cond_dim", cond_dim, 0),
        ):
            if int(val) != val or val < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {val}")
        self.num_parts, self.in_dim, self.out_dim = num_parts, in_dim, out_dim
        self.cond_dim = cond_dim
        dims = [in_dim] + [hidden] * (layers - 1) + [out_dim]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for i, (d_in, d_out) in enumerate(zip(dims[:-1], dims[1:], strict=True)):
            fan_in = d_in + (cond_dim if i == 0 else 0)
            bound = 1.0 / math.sqrt(fan_in)
            self.weights.append(
                nn.Parameter(torch.empty(num_parts, d_in, d_out).uniform_(-bound, bound))
            )
            self.biases.append(nn.Parameter(torch.empty(num_parts, d_out).uniform_(-bound, bound)))
            if i == 0:
                self.cond_weight = nn.Parameter(
                    torch.empty(num_parts, cond_dim, d_out).uniform_(-bound, bound)
                )
        if zero_last:
            with torch.no_grad():
                self.weights[-1].zero_()
                self.biases[-1].zero_()
                if layers == 1:
                    self.cond_weight.zero_()
        self.activation = Softplus(beta=softplus_beta)

    @property
    def num_linear_layers(self) -> int:
        return len(self.weights)

    def _first_bias(
        self, i: int, cond, parts, sel, n_parts: int, bsz: int, cond_per_part: bool = False
    ) -> Tensor:
        """Bias of layer ``i``: ``(P, 1, O)``, or for the first layer with conditioning the
        per-(hand, part) ``b + c W_c`` ``(B, P, 1, O)`` (computed once, broadcast over N).
        ``cond_per_part``: ``cond`` is ``(B, num_parts, C)``, one row per part rather than per
        slot; ``b + c W_c`` is then formed per part and gathered for the slots (no ``(P, C, O)``
        weight gather)."""
        b = sel(self.biases[i])[:, None, :]
        if i != 0 or self.cond_dim == 0:
            return b
        rows = self.num_parts if cond_per_part else n_parts
        if cond is None:
            raise ValueError(f"cond: expected a (B, {rows}, {self.cond_dim}) tensor")
        _check_shape("cond", cond, (bsz, rows, self.cond_dim))
        if cond_per_part and parts is not None:
            per_part = self.biases[0][:, None, :] + cond[:, :, None, :] @ self.cond_weight
            return per_part[:, parts]  # (B, P, 1, O)
        # once per (hand, part): (B, P, 1, C) @ (P, C, O) -> (B, P, 1, O), broadcast over N
        return b + cond[:, :, None, :] @ sel(self.cond_weight)

    def forward(
        self,
        x: Tensor,
        cond: Tensor | None = None,
        parts: Tensor | None = None,
        cond_per_part: bool = False,
    ) -> Tensor:
        """``x (B, P, N, I)``, ``cond (B, P, C)`` -> ``(B, P, N, O)``.

        ``parts`` (optional, ``(P,)`` long): which parts' weights to use for the ``P`` slots of
        ``x`` (default all parts in order; repeats allowed). ``cond_per_part``: ``cond`` is
        ``(B, num_parts, C)``, indexed by ``parts`` inside (see :meth:`_first_bias`).
        """
        sel = (lambda w: w) if parts is None else (lambda w: w[parts])
        n_parts = self.num_parts if parts is None else parts.shape[0]
        _check_shape("x", x, (None, n_parts, None, self.in_dim))
        no_grad = not torch.is_grad_enabled()
        if no_grad and len(self.weights) >= 2:
            return self._forward_folded(x, cond, parts, cond_per_part, sel, n_parts)
        h = x
        last = len(self.weights) - 1
        for i, w in enumerate(self.weights):
            # (B, P, N, I) @ (P, I, O) -> (B, P, N, O), plus the (hand, part) bias
            h = h @ sel(w)
            b = self._first_bias(i, cond, parts, sel, n_parts, x.shape[0], cond_per_part)
            # without autograd, in place on the fresh product (same values, fewer allocations)
            owned = no_grad and torch.broadcast_shapes(h.shape, b.shape) == h.shape
            h = h.add_(b) if owned else h + b
            if i < last:
                h = self.activation(h, inplace=owned)
        return h

    def _first_layer_folded(self, x, cond, parts, cond_per_part, sel, n_parts) -> Tensor:
        """``β (x W_0 + b)`` ``(B, P, N, H)``, the per-(hand, part) bias ``b`` (conditioning
        included) as a fourth row of the weight against a column of ones (no autograd)."""
        bsz, _, n, _ = x.shape
        beta = self.activation.beta
        bias = self._first_bias(0, cond, parts, sel, n_parts, bsz, cond_per_part)
        w0 = (sel(self.weights[0]) * beta).expand(bsz, n_parts, self.in_dim, -1)
        w0 = torch.cat([w0, (bias * beta).expand(bsz, n_parts, 1, -1)], dim=-2)
        ones = x.new_ones(()).expand(bsz, n_parts, n, 1)
        return torch.cat([x, ones], dim=-1) @ w0

    def _forward_folded(self, x, cond, parts, cond_per_part, sel, n_parts) -> Tensor:
        """:meth:`forward` without autograd, with fewer passes over the ``(B, P, N, H)`` hidden
        tensors (they dominate the inference layer's cost): β is folded into the weights
        (``u_0 = x (β W_0) + β b``, ``u_l = s_{l-1} W_l + β b_l``, ``s_l = softplus_1(u_l)``,
        output ``s (W_last / β) + b_last``: the same function, as ``softplus_β(z) =
        softplus_1(β z) / β``), and the first layer's per-(hand, part) bias rides in the
        matmul as a fourth input row against a column of ones. Equal to the autograd form up
        to float round-off (``tests/nets/test_deformnets.py``)."""
        beta = self.activation.beta
        last = len(self.weights) - 1
        u = self._first_layer_folded(x, cond, parts, cond_per_part, sel, n_parts)
        for i in range(1, last + 1):
            s = softplus_unit_(u)
            w, b = sel(self.weights[i]), sel(self.biases[i])[:, None, :]
            if i < last:
                u = (s @ w).add_(b * beta)
            else:
                return (s @ (w / beta)).add_(b)

    def _packed_first_weight(self, cond: Tensor | None, bsz: int) -> Tensor:
        """``(P, I + B, O_0)``: ``W_0`` over the per-(hand, part) biases ``b_0 + c W_c`` (one row
        per hand), for packed rows ``[x, onehot(hand)]`` (:mod:`phrit.nets.segments`)."""
        bias = self.biases[0][:, None, :]  # (P, 1, O_0)
        if self.cond_dim == 0:
            bias = bias.expand(-1, bsz, -1)
        else:
            if cond is None:
                raise ValueError(f"cond: expected a (B, {self.num_parts}, {self.cond_dim}) tensor")
            _check_shape("cond", cond, (bsz, self.num_parts, self.cond_dim))
            # (P, B, C) @ (P, C, O_0): one product per part, the weight not broadcast over B
            bias = torch.baddbmm(bias, cond.transpose(0, 1), self.cond_weight)
        return torch.cat([self.weights[0], bias], dim=1)

    def _check_packed(self, x: Tensor, segments: PartSegments) -> None:
        if len(segments.counts) != self.num_parts:
            raise ValueError(
                f"segments: expected {self.num_parts} parts, got {len(segments.counts)}"
            )
        _check_shape("x", x, (segments.num_rows, self.in_dim))

    def forward_packed(
        self, x: Tensor, cond: Tensor | None, segments: PartSegments, hands: Tensor
    ) -> Tensor:
        """:meth:`forward` on packed rows: ``x (M, I)``, ``cond (B, P, C)``, ``hands (M, B)``
        (``segments.hand_columns``) -> ``(M, O)``. All ``P`` parts, first-order
        differentiable."""
        self._check_packed(x, segments)
        first = self._packed_first_weight(cond, segments.shape[0])
        h = segment_matmul(torch.cat([x, hands], 1), first, segments)
        for i in range(1, len(self.weights)):
            h = self.activation(h)
            h = segment_matmul(h, self.weights[i], segments, bias=self.biases[i])
        return h

    def forward_with_jacobian_packed(
        self, x: Tensor, cond: Tensor | None, segments: PartSegments, hands: Tensor
    ) -> tuple[Tensor, Tensor]:
        """:meth:`forward_with_jacobian` on packed rows (as :meth:`forward_packed`):
        ``h (M, O)`` and ``∂h/∂x (M, I, O)``."""
        self._check_packed(x, segments)
        m, beta = x.shape[0], self.activation.beta
        first = self._packed_first_weight(cond, segments.shape[0])
        z = segment_matmul(torch.cat([x, hands], 1), first, segments)
        last = len(self.weights) - 1
        if last == 1:  # one hidden layer (the default): σ_0 @ M, as forward_with_jacobian
            w0, w1 = self.weights
            mix = (w0[:, :, :, None] * w1[:, None, :, :]).transpose(1, 2)  # (P, H, I, O)
            h, slope = softplus_and_slope(z, beta)
            jac = segment_matmul(slope, mix.flatten(2, 3), segments)  # (M, I·O)
            out = segment_matmul(h, w1, segments, bias=self.biases[1])
            return out, jac.view(m, self.in_dim, self.out_dim)
        eye = torch.eye(self.in_dim, dtype=x.dtype, device=x.device).repeat(m, 1)  # (M·I, I)
        dh = segment_matmul(eye, self.weights[0], segments, repeat=self.in_dim)
        h = z
        for i in range(1, last + 1):
            h, slope = softplus_and_slope(h, beta)
            dh = (dh.view(m, self.in_dim, -1) * slope[:, None, :]).view(m * self.in_dim, -1)
            w = self.weights[i]
            h = segment_matmul(h, w, segments, bias=self.biases[i])
            dh = segment_matmul(dh, w, segments, repeat=self.in_dim)
        return h, dh.view(m, self.in_dim, self.out_dim)

    def forward_with_jacobian(
        self,
        x: Tensor,
        cond: Tensor | None = None,
        parts: Tensor | None = None,
        cond_per_part: bool = False,
    ) -> tuple[Tensor, Tensor]:
        """:meth:`forward` and its exact Jacobian with respect to ``x``.

        Returns ``h (B, P, N, O)`` and ``∂h/∂x (B, P, N, I, O)`` (row ``a`` = the derivative
        along input axis ``a``). For the hidden layers ``l`` with activation slopes ``σ_l`` it is
        ``W_0 diag(σ_0) W_1 ... W_last``; with one hidden layer (two linear layers, the default)
        it is ``σ_0 @ M``, ``M[j, (a, o)] = W_0[a, j] W_1[j, o]`` precomputed per part, so no
        ``(N, I, H)`` tensor is formed. Differentiable itself (autograd records it).
        """
        sel = (lambda w: w) if parts is None else (lambda w: w[parts])
        n_parts = self.num_parts if parts is None else parts.shape[0]
        _check_shape("x", x, (None, n_parts, None, self.in_dim))
        bsz, _, n, _ = x.shape
        beta = self.activation.beta
        if len(self.weights) == 2:
            w0, w1 = sel(self.weights[0]), sel(self.weights[1])
            b1 = sel(self.biases[1])[:, None, :]
            mix = (w0[:, :, :, None] * w1[:, None, :, :]).transpose(1, 2)  # (P, H, I, O)
            if not torch.is_grad_enabled():  # β folded into the weights (see _forward_folded)
                u = self._first_layer_folded(x, cond, parts, cond_per_part, sel, n_parts)
                s, slope = softplus_unit_and_slope_(u)
                jac = slope @ mix.flatten(2, 3)  # (B, P, N, I·O)
                out = (s @ (w1 / beta)).add_(b1)
                return out, jac.view(bsz, n_parts, n, self.in_dim, self.out_dim)
            z = x @ w0 + self._first_bias(0, cond, parts, sel, n_parts, bsz, cond_per_part)
            h, slope = softplus_and_slope(z, beta)
            jac = slope @ mix.flatten(2, 3)  # (B, P, N, I·O)
            out = h @ w1 + b1
            return out, jac.view(bsz, n_parts, n, self.in_dim, self.out_dim)
        h = x
        dh = torch.eye(self.in_dim, dtype=x.dtype, device=x.device).expand(
            bsz, n_parts, n, self.in_dim, self.in_dim
        )
        dh = dh.reshape(bsz, n_parts, n * self.in_dim, self.in_dim)
        last = len(self.weights) - 1
        for i, w in enumerate(self.weights):
            w = sel(w)
            h = h @ w + self._first_bias(i, cond, parts, sel, n_parts, bsz, cond_per_part)
            dh = dh @ w  # (B, P, N·I, ·) @ (P, ·, O)
            if i < last:
                h, slope = softplus_and_slope(h, beta)
                dh = (dh.view(bsz, n_parts, n, self.in_dim, -1) * slope[:, :, :, None, :]).view(
                    bsz, n_parts, n * self.in_dim, -1
                )
        return h, dh.view(bsz, n_parts, n, self.in_dim, -1)


def softplus_and_slope(z: Tensor, beta: float) -> tuple[Tensor, Tensor]:
    """``softplus_β(z)`` and its derivative ``σ(β z)``, elementwise (any shape): both from one
    exponential without autograd (:func:`phrit.nets.activations.softplus_value_and_slope`),
    ``F.softplus`` and ``torch.sigmoid`` (both differentiable) with it."""
    if torch.is_grad_enabled() and z.requires_grad:
        pair = softplus_and_slope_autograd(z, beta)  # the kernel's pass, where it is built
        return (F.softplus(z, beta=beta), torch.sigmoid(beta * z)) if pair is None else pair
    return softplus_value_and_slope(z, beta)


class DeformNet(nn.Module):
    """Per-part deformation ``g_i`` (or ``g_i⁻¹``): ``(B, P, N, 3), (B, P, C) -> (B, P, N, 3)``.

    Args:
        num_parts: ``P`` (16).
        cond_dim: conditioning width ``C`` (:data:`CONDITION_DIM` for PHRIT).
        hidden: hidden width of every stage.
        layers_per_stage: linear layers per stage (skip form).
        stages: number of stages (the paper's N + 1) for ``form="skip"``; the holistic MLP has
            ``stages * layers_per_stage`` linear layers.
        form: ``"skip"`` or ``"holistic"`` (see the module docstring).
        point_scale: metres per network unit for the points.
        softplus_beta: β of the soft-plus activations.
    """

    def __init__(
        self,
        num_parts: int = NUM_PARTS,
        cond_dim: int = CONDITION_DIM,
        hidden: int = 128,
        layers_per_stage: int = 2,
        stages: int = 4,
        form: str = "skip",
        point_scale: float = 0.05,
        softplus_beta: float = 100.0,
    ) -> None:
        super().__init__()
        if form not in DEFORM_FORMS:
            raise ValueError(f"form must be one of {DEFORM_FORMS}, got {form!r}")
        if int(stages) != stages or stages < 1:
            raise ValueError(f"stages must be an integer >= 1, got {stages}")
        if int(layers_per_stage) != layers_per_stage or layers_per_stage < 1:
            raise ValueError(f"layers_per_stage must be an integer >= 1, got {layers_per_stage}")
        if not point_scale > 0:
            raise ValueError(f"point_scale must be > 0, got {point_scale}")
        self.form = form
        self.num_parts = num_parts
        self.cond_dim = cond_dim
        self.point_scale = float(point_scale)
        n_mlps, depth = (
            (stages, layers_per_stage) if form == "skip" else (1, stages * layers_per_stage)
        )
        self.stages = nn.ModuleList(
            PartMLP(num_parts, 3, 3, hidden, depth, cond_dim, softplus_beta, zero_last=True)
            for _ in range(n_mlps)
        )

    @property
    def num_linear_layers(self) -> int:
        return sum(m.num_linear_layers for m in self.stages)

    def _check_parts(self, parts, device) -> Tensor | None:
        if parts is None:
            return None
        parts = torch.as_tensor(parts, dtype=torch.long, device=device)
        if parts.ndim != 1 or ((parts < 0) | (parts >= self.num_parts)).any():
            raise ValueError(
                f"parts: expected a 1-D tensor of indices in 0..{self.num_parts - 1}, "
                f"got {parts.tolist()}"
            )
        return parts

    def forward(
        self, x: Tensor, cond: Tensor, parts: Tensor | None = None, cond_per_part: bool = False
    ) -> Tensor:
        """Deform ``x (B, P, N, 3)`` (metres, each part's local frame) given ``cond (B, P, C)``.

        ``parts`` (optional ``(P,)`` long) selects which parts' networks the ``P`` slots use;
        with ``cond_per_part`` the conditioning is ``(B, num_parts, C)`` and is indexed by
        ``parts`` inside (cheaper than gathering it per slot). Returns ``y (B, P, N, 3)``,
        metres, same frames.
        """
        parts = self._check_parts(parts, x.device)
        y = x / self.point_scale
        for mlp in self.stages:
            y = y + mlp(y, cond, parts, cond_per_part)
        return y * self.point_scale

    def forward_with_jacobian(
        self, x: Tensor, cond: Tensor, parts: Tensor | None = None, cond_per_part: bool = False
    ) -> tuple[Tensor, Tensor]:
        """:meth:`forward` and its exact Jacobian (forward-mode chain rule through the stages).

        Returns ``y (B, P, N, 3)`` and ``jac (B, P, N, 3, 3)`` with ``jac[..., a, c] =
        ∂y_c / ∂x_a`` (row ``a`` = derivative along input axis ``a``; dimensionless, as both are
        metres). About twice the work of :meth:`forward`; used by the inference layer's fast
        path (:class:`phrit.layer.model.HandModel`), which interpolates ``y`` between evaluated
        points.
        """
        parts = self._check_parts(parts, x.device)
        return self._chain_stages(
            x, lambda mlp, y: mlp.forward_with_jacobian(y, cond, parts, cond_per_part)
        )

    def _chain_stages(self, x: Tensor, stage_with_jacobian) -> tuple[Tensor, Tensor]:
        """The stages' steps and the forward-mode chain rule through them: ``x (..., 3)``
        metres, ``stage_with_jacobian(mlp, y) -> (step (..., 3), ∂step/∂y (..., 3, 3))`` ->
        ``(y (..., 3) metres, ∂y/∂x (..., 3, 3))``."""
        y = x / self.point_scale
        jac = None  # the identity
        for mlp in self.stages:
            step, dstep = stage_with_jacobian(mlp, y)
            # ∂y'/∂x = ∂y/∂x (I + ∂step/∂y)
            eye = torch.eye(3, dtype=x.dtype, device=x.device)
            jac = eye + dstep if jac is None else jac + jac @ dstep
            y = y + step
        return y * self.point_scale, jac

    def forward_packed(self, x: Tensor, cond: Tensor, segments: PartSegments) -> Tensor:
        """:meth:`forward` on the packed real slots of a grouped layout (module docstring):
        ``x (M, 3)`` metres in ``segments``' order, ``cond (B, P, C)`` -> ``y (M, 3)``."""
        hands = segments.hand_columns(x.dtype)
        y = x / self.point_scale
        for mlp in self.stages:
            y = y + mlp.forward_packed(y, cond, segments, hands)
        return y * self.point_scale

    def forward_with_jacobian_packed(
        self, x: Tensor, cond: Tensor, segments: PartSegments
    ) -> tuple[Tensor, Tensor]:
        """:meth:`forward_with_jacobian` on packed rows: ``x (M, 3)`` -> ``y (M, 3)``,
        ``jac (M, 3, 3)`` (``jac[m, a, c] = ∂y_c / ∂x_a``)."""
        hands = segments.hand_columns(x.dtype)
        return self._chain_stages(
            x, lambda mlp, y: mlp.forward_with_jacobian_packed(y, cond, segments, hands)
        )


class GlobalBoneEncoder(nn.Module):
    """Global bone features ``F_g``: bone lengths ``(B, 20)`` metres -> ``(B, 16)``.

    An MLP ``in -> hidden -> hidden -> out`` with ReLU, on ``lengths / length_scale``.
    """

    def __init__(
        self,
        in_dim: int = NUM_BONES,
        out_dim: int = GLOBAL_BONE_DIM,
        hidden: int = 64,
        length_scale: float = 0.1,
    ) -> None:
        super().__init__()
        if not length_scale > 0:
            raise ValueError(f"length_scale must be > 0, got {length_scale}")
        self.in_dim = in_dim
        self.length_scale = float(length_scale)
        self.mlp = nn.Sequential(
            nn.Linear(in_dim, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, out_dim),
        )

    def forward(self, bone_lengths: Tensor) -> Tensor:
        """``(B, J) -> (B, G)``."""
        _check_shape("bone_lengths", bone_lengths, (None, self.in_dim))
        return self.mlp(bone_lengths / self.length_scale)


class ShapeCodes(nn.Module):
    """One trainable shape code ``γ`` per hand identity: ids ``(B,)`` -> ``(B, dim)``.

    ``nn.Embedding`` initialised ``N(0, 0.01²)``.
    """

    def __init__(self, num_identities: int, dim: int = SHAPE_CODE_DIM) -> None:
        super().__init__()
        if int(num_identities) != num_identities or num_identities < 1:
            raise ValueError(f"num_identities must be an integer >= 1, got {num_identities}")
        self.num_identities = int(num_identities)
        self.embedding = nn.Embedding(self.num_identities, dim)
        nn.init.normal_(self.embedding.weight, 0.0, 0.01)

    def forward(self, ids: Tensor) -> Tensor:
        """``ids (B,)`` long in ``0..num_identities-1`` -> ``γ (B, dim)``."""
        ids = torch.as_tensor(ids, device=self.embedding.weight.device)
        if ids.dtype not in (torch.int32, torch.int64) or ids.ndim != 1:
            raise ValueError(
                f"ids: expected a 1-D integer tensor, got {ids.dtype} {tuple(ids.shape)}"
            )
        bad = ((ids < 0) | (ids >= self.num_identities)).nonzero().flatten()
        if bad.numel():
            raise ValueError(
                f"ids: identity ids must lie in 0..{self.num_identities - 1}; sample(s) "
                f"{bad.tolist()} have {ids[bad].tolist()}"
            )
        return self.embedding(ids)


def part_conditioning(
    theta: Tensor,
    pose_mask: Tensor,
    part_lengths: Tensor,
    length_mask: Tensor,
    global_bone: Tensor,
    gamma: Tensor,
    length_scale: float = 0.1,
) -> Tensor:
    """Per-part conditioning ``[θ_i ⊕ γ ⊕ F_g ⊕ L_i]`` -> ``(B, 16, 166)``.

    Args:
        theta: ``(B, 16, 17)`` local poses θ (radians), as ``skeleton_features().local_pose``.
        pose_mask: ``(16, 17)`` bool, True = real entry (padding is zeroed).
        part_lengths: ``(B, 16, 5)`` bone-length features ``L_i``, metres.
        length_mask: ``(16, 5)`` bool.
        global_bone: ``(B, 16)`` ``F_g`` from :class:`GlobalBoneEncoder`.
        gamma: ``(B, 128)`` shape codes γ.
        length_scale: ``L_i`` enters as ``L_i / length_scale``.

    Returns:
        ``(B, 16, C)``, ``C = 17 + 128 + 16 + 5 = 166`` (:data:`CONDITION_DIM`); columns
        ``[0:17]`` θ, ``[17:145]`` γ, ``[145:161]`` F_g, ``[161:166]`` L, γ and F_g repeated over
        the parts.
    """
    _check_shape("theta", theta, (None, NUM_PARTS, POSE_DIM))
    bsz = theta.shape[0]
    _check_shape("pose_mask", pose_mask, (NUM_PARTS, POSE_DIM))
    _check_shape("part_lengths", part_lengths, (bsz, NUM_PARTS, LENGTH_DIM))
    _check_shape("length_mask", length_mask, (NUM_PARTS, LENGTH_DIM))
    _check_shape("global_bone", global_bone, (bsz, GLOBAL_BONE_DIM))
    _check_shape("gamma", gamma, (bsz, SHAPE_CODE_DIM))
    zero = theta.new_zeros(())
    th = torch.where(pose_mask.to(torch.bool), theta, zero)
    lengths = torch.where(length_mask.to(torch.bool), part_lengths / length_scale, zero)
    return torch.cat(
        [
            th,
            gamma[:, None, :].expand(bsz, NUM_PARTS, SHAPE_CODE_DIM),
            global_bone[:, None, :].expand(bsz, NUM_PARTS, GLOBAL_BONE_DIM),
            lengths,
        ],
        dim=-1,
    )
