"""Soft-plus for PHRIT's networks: ``torch.nn.Softplus`` under autograd, a faster form without.

``softplus_β(z) = log(1 + exp(β z)) / β``, slope ``σ(β z)``. Under autograd (training, the
differentiable layer) :class:`Softplus` is ``F.softplus(z, beta)`` (threshold 20), or, where
the compiled kernel is built (:mod:`phrit.nets.fused`) and ``z`` is a contiguous float32 CPU
tensor, :func:`softplus_autograd`: the kernel's one pass for the value (and the slope it saves),
``z̄ = ḡ σ`` for the backward, and under a double backward (``create_graph``) the same
formula in differentiable torch ops from the saved ``z``. Values differ from ``F.softplus`` by
the kernel's polynomial error (~1e-7 / β absolute).
Without autograd (marching cubes, the inference layer under ``no_grad`` / ``inference_mode``)
it computes ``max(βz, 0) + log(1 + e)`` with ``e = exp(-β|z|)`` in place: ``torch``'s CPU
``softplus`` uses a scalar ``log1p``, 2-3x slower. It differs from ``F.softplus`` by float32
round-off: ``log(1 + e)`` for ``log1p(e)`` (at most ``eps / β`` absolute, ~1e-9 for β = 100)
and no linear cut-off above the threshold (a few ulp relative). (A custom twice-differentiable
autograd function of torch operators was tried for training and was slower on CPU than torch's
own derivatives: more elementwise passes. The kernel's single pass for value and slope is what
makes :func:`softplus_autograd` faster.)

Denormals: with β = 100, ``exp(-β|z|)`` is subnormal for ``|z| > 0.87`` (float32), and a
subnormal result or operand costs the CPU a micro-code assist (``exp_`` ran 5x slower on such
inputs; it dominated NASA / HALO's marching cubes). :class:`Softplus` therefore caps the
exponent's argument at :func:`exp_cut` (``-log(tiny) - 1``: 86.3 in float32): below it ``e``
is still a normal number, and any ``e < eps / 2`` gives ``1 + e == 1`` exactly, so the values
are bitwise those of the uncapped formula (``tests/nets/test_activations.py``).
"""

from __future__ import annotations

import contextlib
import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from phrit.nets import fused

__all__ = [
    "Softplus",
    "exp_cut",
    "kernel_under_autograd",
    "softplus_unit_",
    "softplus_and_slope_autograd",
    "softplus_autograd",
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


_KERNEL_UNDER_AUTOGRAD = [True]


@contextlib.contextmanager
def kernel_under_autograd(enabled: bool):
    """Within the block, the soft-plus under autograd uses the kernel (``True``, the default
    outside any block) or ``F.softplus`` / ``torch.sigmoid`` (``False``: the form before the
    kernel, e.g. the reference of ``scripts/bench_train_step.py``)."""
    before = _KERNEL_UNDER_AUTOGRAD[0]
    _KERNEL_UNDER_AUTOGRAD[0] = bool(enabled)
    try:
        yield
    finally:
        _KERNEL_UNDER_AUTOGRAD[0] = before


def _kernel_pair(z: Tensor, beta: float) -> tuple[Tensor, Tensor] | None:
    if not _KERNEL_UNDER_AUTOGRAD[0]:
        return None
    return fused.softplus_and_slope(z, beta)


class _KernelSoftplusAndSlope(torch.autograd.Function):
    """``(softplus_β(z), σ(βz))`` from the kernel's one pass; backward
    ``z̄ = ḡ σ + ḡ_σ β σ (1 − σ)`` (the second term only where the slope is used: grads are not
    materialised), one kernel pass when both are there. Under a double backward
    (``create_graph``) ``σ`` is recomputed from ``z`` in torch operators, so the backward is
    itself differentiable."""

    @staticmethod
    def forward(ctx, z: Tensor, beta: float, pair: tuple[Tensor, Tensor]):
        value, slope = pair
        ctx.set_materialize_grads(False)
        ctx.save_for_backward(z, slope)
        ctx.beta = beta
        return value, slope  # saved as an output: an in-place change of it would be caught

    @staticmethod
    def backward(ctx, grad_value: Tensor | None, grad_slope: Tensor | None):
        z, slope = ctx.saved_tensors
        beta = ctx.beta
        if torch.is_grad_enabled():  # create_graph: differentiable in z and the incoming grads
            slope = torch.sigmoid(beta * z)
        elif grad_value is not None and grad_slope is not None:
            grad_z = fused.softplus_pair_backward(
                grad_value.contiguous(), grad_slope.contiguous(), slope, beta
            )  # one pass
            if grad_z is not None:
                return grad_z, None, None
        grad_z = None if grad_value is None else grad_value * slope
        if grad_slope is not None:
            curvature = grad_slope * slope * (1.0 - slope) * beta
            grad_z = curvature if grad_z is None else grad_z + curvature
        return grad_z, None, None


def softplus_and_slope_autograd(z: Tensor, beta: float) -> tuple[Tensor, Tensor] | None:
    """``(softplus_β(z), σ(βz))`` under autograd, both differentiable, from one kernel pass
    (module docstring); None where the kernel is not built (or is turned off by
    :func:`kernel_under_autograd`) or ``z`` is not a contiguous float32 CPU tensor."""
    pair = _kernel_pair(z.detach(), beta)
    return None if pair is None else _KernelSoftplusAndSlope.apply(z, beta, pair)


def softplus_autograd(z: Tensor, beta: float) -> Tensor | None:
    """``softplus_β(z)`` under autograd from the compiled kernel (its slope unused, so the
    backward is ``ḡ σ`` alone); None where :func:`softplus_and_slope_autograd` is."""
    pair = softplus_and_slope_autograd(z, beta)
    return None if pair is None else pair[0]


class Softplus(nn.Module):
    """``nn.Softplus(beta)``; without autograd the faster in-place form (module docstring)."""

    def __init__(self, beta: float = 1.0) -> None:
        super().__init__()
        self.beta = float(beta)

    def forward(self, z: Tensor, inplace: bool = False) -> Tensor:
        """``softplus_β(z)``; ``inplace`` (no autograd only): overwrite ``z`` with it, for a
        caller that owns ``z`` (one large allocation fewer; the same values)."""
        if torch.is_grad_enabled() and z.requires_grad:
            out = softplus_autograd(z, self.beta)
            return F.softplus(z, beta=self.beta) if out is None else out
        bz = z.mul_(self.beta) if inplace else z * self.beta
        return softplus_unit_(bz).mul_(1.0 / self.beta)

    def extra_repr(self) -> str:
        return f"beta={self.beta}"
