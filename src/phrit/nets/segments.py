"""Points packed by part, and the per-part matmul over them (the training step's DeformNet calls).

The part-grouped layout ``(B, P, Q)`` of :func:`phrit.layer.parts.group_by_part` pads every
(hand, part) row to the same ``Q``: on the default world 42 % of the surface slots and 30 % of
the correspondence slots are padding, and a DeformNet evaluates them all. :class:`PartSegments`
packs the real slots into rows sorted by part (then hand, then slot), ``(M, D)``, and
:func:`segment_matmul` applies each part's weight to its own rows, so the padding is never
computed. :meth:`PartSegments.unpack` puts the results back in the grouped layout (zero at
padding), so everything downstream sees the same tensors as before.

Shape letters: ``B`` hands, ``P`` parts, ``Q`` slots per (hand, part), ``M`` real slots,
``I`` / ``O`` input / output width.

Choices
-------
* :func:`segment_matmul` is ``torch.nn.functional.grouped_mm`` for float32 CPU tensors (one
  call over all parts; it needs row strides that are multiples of 16 bytes, so widths are
  zero-padded to a multiple of 4 inside and the result sliced back), and a loop of ``mm`` over
  the parts' row ranges otherwise (float64 tests, other devices, a torch without it). Both
  give the same values up to float round-off.
* Its gradient is first order only (``once_differentiable``): the fused training step needs no
  double backward through a DeformNet (E_norm's Jacobian is formed forward, first-order
  differentiable). A second derivative through it raises instead of being silently wrong.
* The per-(hand, part) conditioning bias of a DeformNet's first layer rides in the matmul:
  the packed rows carry a one-hot column of their hand (:attr:`PartSegments.hand_columns`),
  and part ``p``'s first-layer weight gets the rows ``b_{h,p}`` (one per hand) below ``W_0``,
  so ``[x, onehot(h)] [W_0; b_{·,p}] = x W_0 + b_{h,p}`` with no gather or scatter of a
  ``(M, H)`` tensor.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor
from torch.autograd.function import once_differentiable

__all__ = ["PartSegments", "segment_matmul"]

_ALIGN = 4  # float32 elements per 16 bytes: grouped_mm's stride requirement


def _pad_to(t: Tensor, dim: int, multiple: int = _ALIGN) -> Tensor:
    extra = -t.shape[dim] % multiple
    if extra == 0:
        return t.contiguous()
    pad = [0, 0] * (t.ndim - 1 - dim % t.ndim) + [0, extra]
    return F.pad(t, pad)


def _grouped(x: Tensor) -> bool:
    return hasattr(F, "grouped_mm") and x.device.type == "cpu" and x.dtype == torch.float32


def _forward(x: Tensor, w: Tensor, ends: Tensor, bounds: list[tuple[int, int]]) -> Tensor:
    """``(M, I) @ (P, I, O)`` by part -> ``(M, O)``."""
    if _grouped(x):
        out = F.grouped_mm(_pad_to(x, 1), _pad_to(_pad_to(w, 1), 2), offs=ends)
        return out[:, : w.shape[2]]
    out = x.new_empty(x.shape[0], w.shape[2])
    for p, (a, b) in enumerate(bounds):
        torch.mm(x[a:b], w[p], out=out[a:b])
    return out


def _weight_grad(x: Tensor, g: Tensor, ends: Tensor, bounds: list[tuple[int, int]]) -> Tensor:
    """``Σ_rows of part p  xᵀ g`` -> ``(P, I, O)``."""
    if _grouped(x):
        xt = _pad_to(x, 1).t()  # (I', M), unit stride along M
        out = F.grouped_mm(xt, _pad_to(g, 1), offs=ends)
        return out[:, : x.shape[1], : g.shape[1]]
    return torch.stack([x[a:b].t() @ g[a:b] for a, b in bounds])


class _SegmentMatmul(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, w, bias, ends, bounds, row_part):
        ctx.save_for_backward(x, w, row_part)
        ctx.ends, ctx.bounds, ctx.with_bias = ends, bounds, bias is not None
        out = _forward(x, w, ends, bounds)
        if bias is not None:
            out += bias[row_part]  # (M, O) gathered: one pass, the widths here are small
        return out

    @staticmethod
    @once_differentiable
    def backward(ctx, grad: Tensor):
        x, w, row_part = ctx.saved_tensors
        grad = grad.contiguous()
        grad_x = grad_w = grad_b = None
        if ctx.needs_input_grad[0]:
            grad_x = _forward(grad, w.transpose(1, 2), ctx.ends, ctx.bounds)
        if ctx.needs_input_grad[1]:
            grad_w = _weight_grad(x, grad, ctx.ends, ctx.bounds)
        if ctx.with_bias and ctx.needs_input_grad[2]:
            grad_b = grad.new_zeros(w.shape[0], w.shape[2]).index_add_(0, row_part, grad)
        return grad_x, grad_w, grad_b, None, None, None


def segment_matmul(
    x: Tensor, w: Tensor, segments: PartSegments, bias: Tensor | None = None, repeat: int = 1
) -> Tensor:
    """Each part's rows times its weight (plus its bias): ``x (M·repeat, I)``, ``w (P, I, O)``,
    ``bias (P, O)`` or None -> ``(M·repeat, O)``.

    Rows are in ``segments``' order, each packed row repeated ``repeat`` times in a row (e.g.
    the 3 rows of a Jacobian). Differentiable to first order in ``x``, ``w`` and ``bias``.
    """
    ends, bounds = segments.ends(repeat)
    rows = bounds[-1][1] if bounds else 0
    if x.ndim != 2 or x.shape[0] != rows or w.ndim != 3 or w.shape[0] != len(bounds):
        raise ValueError(
            f"segment_matmul: expected x ({rows}, I) and w ({len(bounds)}, I, O), "
            f"got {tuple(x.shape)} and {tuple(w.shape)}"
        )
    if w.shape[1] != x.shape[1]:
        raise ValueError(f"segment_matmul: x {tuple(x.shape)} does not match w {tuple(w.shape)}")
    if bias is not None and tuple(bias.shape) != (w.shape[0], w.shape[2]):
        raise ValueError(
            f"segment_matmul: expected bias ({w.shape[0]}, {w.shape[2]}), got {tuple(bias.shape)}"
        )
    row_part = segments.part if bias is not None else None
    return _SegmentMatmul.apply(x, w, bias, ends, bounds, row_part)


@dataclass(frozen=True)
class PartSegments:
    """The real slots of a ``(B, P, Q)`` grouped layout, packed in (part, hand, slot) order.

    Attributes:
        slots: ``(M,)`` long, each packed row's flat index into the ``B·P·Q`` slots.
        part: ``(M,)`` long, each row's part.
        hand: ``(M,)`` long, each row's hand.
        counts: the rows of each part, ``P`` Python ints.
        shape: ``(B, P, Q)``.
    """

    slots: Tensor
    part: Tensor
    hand: Tensor
    counts: tuple[int, ...]
    shape: tuple[int, int, int]

    @classmethod
    def from_mask(cls, mask: Tensor) -> PartSegments:
        """Pack the True slots of ``mask (B, P, Q)`` bool."""
        if mask.ndim != 3 or mask.dtype != torch.bool:
            raise ValueError(
                f"mask: expected a (B, P, Q) bool tensor, got {tuple(mask.shape)} {mask.dtype}"
            )
        bsz, parts, q = mask.shape
        p, b, s = mask.permute(1, 0, 2).nonzero(as_tuple=True)  # sorted by (p, b, s)
        counts = torch.bincount(p, minlength=parts).tolist()
        return cls((b * parts + p) * q + s, p, b, tuple(counts), (bsz, parts, q))

    @property
    def num_rows(self) -> int:
        return self.slots.shape[0]

    def ends(self, repeat: int = 1) -> tuple[Tensor, list[tuple[int, int]]]:
        """Cumulative row ends ``(P,)`` int32 and the ``(start, end)`` of each part's rows,
        with every row repeated ``repeat`` times."""
        ends, bounds, at = [], [], 0
        for c in self.counts:
            bounds.append((at, at + c * repeat))
            at += c * repeat
            ends.append(at)
        return torch.tensor(ends, dtype=torch.int32, device=self.slots.device), bounds

    def pack(self, grouped: Tensor) -> Tensor:
        """``(B, P, Q, *D)`` -> ``(M, *D)``, the real slots in packed order."""
        if tuple(grouped.shape[:3]) != self.shape:
            raise ValueError(f"pack: expected shape {self.shape} + (...), got {grouped.shape}")
        return grouped.reshape(-1, *grouped.shape[3:])[self.slots]

    def unpack(self, packed: Tensor) -> Tensor:
        """``(M, *D)`` -> ``(B, P, Q, *D)``, zero at the padded slots (differentiable)."""
        if packed.shape[0] != self.num_rows:
            raise ValueError(f"unpack: expected {self.num_rows} rows, got {packed.shape[0]}")
        flat = packed.reshape(self.num_rows, -1)
        full = flat.new_zeros(self.shape[0] * self.shape[1] * self.shape[2], flat.shape[1])
        full = full.index_copy(0, self.slots, flat)
        return full.view(*self.shape, *packed.shape[1:])

    def hand_columns(self, dtype: torch.dtype) -> Tensor:
        """``(M, B)``: each row's one-hot hand (the first layer's bias rows, module docstring)."""
        return F.one_hot(self.hand, self.shape[0]).to(dtype)
