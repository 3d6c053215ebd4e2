"""Soft-plus for PHRIT's networks: ``torch.nn.Softplus`` under autograd, a faster form without.

``softplus_β(z) = log(1 + exp(β z)) / β``, slope ``σ(β z)``. Under autograd (training, the
differentiable layer) :class:`Softplus` is exactly ``F.softplus(z, beta)`` (threshold 20).
Without autograd (marching cubes, the inference layer under ``no_grad`` / ``inference_mode``)
it computes ``max(βz, 0) + log(1 + e)`` with ``e = exp(-β|z|)`` in place: ``torch``'s CPU
``softplus`` uses a scalar ``log1p``, 2-3x slower. It differs from ``F.softplus`` by float32
round-off: ``log(1 + e)`` for ``log1p(e)`` (at most ``eps / β`` absolute, ~1e-9 for β = 100)
and no linear cut-off above the threshold (a few ulp relative). (A custom twice-differentiable
autograd function was tried for training and was slower on CPU than torch's own derivatives:
more elementwise passes.)

Denormals: with β = 100, ``exp(-β|z|)`` is subnormal for ``|z| > 0.87`` (float32), and a
subnormal result or operand costs the CPU a micro-code assist (``exp_`` ran 5x slower on such
inputs; it dominated NASA / HALO's marching cubes). :class:`Softplus` therefore caps the
exponent's argument at :func:`exp_cut` (``-log(tiny) - 1``: 86.3 in float32): below it ``e``
is still a normal number, and any ``e < eps / 2`` gives ``1 + e == 1`` exactly, so the values
are bitwise those of the uncapped formula (``tests/nets/test_activations.py``).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = [
    "Softplus",
    "exp_cut",
    "softplus_unit_",
    "softplus_unit_and_slope_",
    "softplus_value_and_slope",
]


def exp_cut(dtype: torch.dtype) -> float:
    """Largest ``a`` with ``exp(-a)`` still a normal number of ``dtype``, less a margin of 1:
    ``-log(tiny) - 1`` (86.3 for float32, 707.4 for float64). Every such ``exp(-a)`` is below
    ``eps / 2``, so ``1 + exp(-a)`` rounds to 1 (module docstring)."""
    return -math.log(torch.finfo(dtype).tiny) - 1.0


def softplus_unit_(u: Tensor) -> Tensor:
    """``log(1 + exp(u))`` (β = 1) in place on ``u`` (no autograd), the denormal-free form of
    :class:`Softplus`: ``max(u, 0) + log(1 + exp(-min(|u|, exp_cut)))``. Returns ``u``."""
    e = u.abs().clamp_(max=exp_cut(u.dtype)).neg_().exp_().add_(1.0).log_()
    return u.clamp_(min=0.0).add_(e)


def softplus_unit_and_slope_(u: Tensor) -> tuple[Tensor, Tensor]:
    """``(log(1 + exp(u)), σ(u))`` (β = 1), the value in place on ``u`` (no autograd).

    The slope is ``torch.sigmoid`` (one vectorised pass), taken before ``u`` is overwritten:
    3x faster on CPU than deriving it from the soft-plus's own exponential with a ``where``
    (measured: 3.7 vs 10.4 ms per million values)."""
    slope = torch.sigmoid(u)
    return softplus_unit_(u), slope


def softplus_value_and_slope(z: Tensor, beta: float) -> tuple[Tensor, Tensor]:
    """``(softplus_β(z), σ(β z))`` elementwise (no autograd; see
    :func:`softplus_unit_and_slope_`)."""
    value, slope = softplus_unit_and_slope_(z * beta)
    return value.mul_(1.0 / beta), slope


class Softplus(nn.Module):
    """``nn.Softplus(beta)``; without autograd the faster in-place form (module docstring)."""

    def __init__(self, beta: float = 1.0) -> None:
        super().__init__()
        self.beta = float(beta)

    def forward(self, z: Tensor, inplace: bool = False) -> Tensor:
        """``softplus_β(z)``; ``inplace`` (no autograd only): overwrite ``z`` with it, for a
        caller that owns ``z`` (one large allocation fewer; the same values)."""
        if torch.is_grad_enabled() and z.requires_grad:
            return F.softplus(z, beta=self.beta)
        bz = z.mul_(self.beta) if inplace else z * self.beta
        return softplus_unit_(bz).mul_(1.0 / self.beta)

    def extra_repr(self) -> str:
        return f"beta={self.beta}"
