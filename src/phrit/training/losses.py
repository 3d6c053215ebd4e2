"""The seven training terms of the paper §3.2 as pure functions on tensors.

Shape letters
-------------
``...`` any leading dimensions (e.g. ``B, P, N`` = hands, parts, points per part), ``B`` batch,
``S`` shape-code width.

Conventions and choices
-----------------------
* Every term is a *mean* over its (valid) elements, not the paper's sum over scans, parts and
  points; the sum only rescales the weights by the number of points, and means keep the paper's
  weights meaningful for any batch / sample size. The weights are configuration
  (``conf/task/hand_model.yaml``: the paper's, but w_S 1; ``fidelity=sdf_paper``: w_S 0.1), not
  constants here.
* Every per-point term takes an optional ``mask`` (broadcastable to the values without the
  vector dimension): bool (True = real point) or non-negative float weights (0 = padding).
  Padded entries are ignored even if they are NaN/inf (:func:`masked_mean` selects with
  ``torch.where``, it does not multiply).
  A mask with no True entry gives 0 (with a gradient of 0), not NaN.
* E_norm compares the *raw* gradient ``∇f`` with the unit normal, as the paper writes it
  (‖∇f − N‖, not normalised): it also pulls ``‖∇f‖`` to 1 on the surface. Both must be in the
  same frame (the caller's job; the deformed scan frame in PHRIT).
* Norms are Euclidean and unsquared (E_SDF, E_norm, E_cycle, E_mano, E_regu = ‖γ‖, as in the
  paper); E_IGR is squared, ``(‖∇f‖ − 1)²``.
* E_O ``= mean exp(−α |f|)`` with ``α`` in 1/metre (``f`` is in metres). The default
  α = 1000 / m is SIREN's α = 100 for coordinates in [−1, 1], i.e. per 0.1 m (RefNet's
  normalisation length): e⁻¹ at 1 mm from the surface. α = 100 / m (e⁻¹ at 1 cm, a finger's
  radius) pushes |f| up throughout the hand and pulls the surface ~1 mm inwards (README,
  fidelity experiments).
* Lengths in metres throughout.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import Tensor


def masked_mean(values: Tensor, mask: Tensor | None = None) -> Tensor:
    """Mean of ``values (...)`` over entries where ``mask`` (broadcastable) selects them.

    ``mask=None`` is the plain mean. A bool ``mask`` selects entries (True = real); a floating
    ``mask`` holds non-negative per-entry weights (a weighted mean; weight 0 = excluded), e.g.
    the area weights that make a capped part count by its true share of the surface. Excluded
    entries never reach the result or its gradient (even NaN ones); nothing selected gives 0.
    """
    if mask is None:
        return values.mean()
    if mask.dtype != torch.bool and not mask.is_floating_point():
        raise ValueError(f"mask: expected a bool or floating tensor, got {mask.dtype}")
    try:
        mask = torch.broadcast_to(mask, values.shape)
    except RuntimeError as err:
        raise ValueError(
            f"mask: shape {tuple(mask.shape)} does not broadcast to the values' shape "
            f"{tuple(values.shape)}"
        ) from err
    zero = values.new_zeros(())
    if mask.dtype == torch.bool:
        total = torch.where(mask, values, zero).sum()
        return total / mask.sum().clamp_min(1).to(values.dtype)
    if not torch.isfinite(mask).all() or (mask < 0).any():
        raise ValueError("mask: weights must be finite and non-negative")
    w = mask.to(values.dtype)
    total = (torch.where(w > 0, values, zero) * w).sum()
    return total / w.sum().clamp_min(torch.finfo(values.dtype).tiny)


def _check_vectors(name_a: str, a: Tensor, name_b: str, b: Tensor) -> None:
    if a.shape != b.shape or a.shape[-1:] != (3,):
        raise ValueError(
            f"{name_a} and {name_b}: expected the same shape (..., 3), got {tuple(a.shape)} "
            f"and {tuple(b.shape)}"
        )


def sdf_loss(f_vals: Tensor, mask: Tensor | None = None) -> Tensor:
    """E_SDF: ``mean |f|`` over surface points; ``f_vals (...)`` metres."""
    return masked_mean(f_vals.abs(), mask)


def normal_loss(grad: Tensor, normals: Tensor, mask: Tensor | None = None) -> Tensor:
    """E_norm: ``mean ‖∇f − N‖``; ``grad, normals (..., 3)`` in the same frame, ``N`` unit.

    The raw (unnormalised) gradient is compared, as in the paper.
    """
    _check_vectors("grad", grad, "normals", normals)
    return masked_mean(torch.linalg.vector_norm(grad - normals, dim=-1), mask)


def cycle_loss(x: Tensor, x_cycled: Tensor, mask: Tensor | None = None) -> Tensor:
    """E_cycle: ``mean ‖g(g⁻¹(x)) − x‖``; ``x, x_cycled (..., 3)`` metres."""
    _check_vectors("x", x, "x_cycled", x_cycled)
    return masked_mean(torch.linalg.vector_norm(x_cycled - x, dim=-1), mask)


def mano_loss(
    pred_canonical: Tensor, target_canonical: Tensor, mask: Tensor | None = None
) -> Tensor:
    """E_mano: ``mean ‖g⁻¹(x̄) − ȳ‖``; ``(..., 3)`` metres, in the parts' local frames."""
    _check_vectors("pred_canonical", pred_canonical, "target_canonical", target_canonical)
    return masked_mean(torch.linalg.vector_norm(pred_canonical - target_canonical, dim=-1), mask)


def code_regularizer(gamma: Tensor) -> Tensor:
    """E_regu: ``mean_b ‖γ_b‖`` (unsquared, as in the paper); ``gamma (B, S)``."""
    if gamma.ndim != 2:
        raise ValueError(f"gamma: expected shape (B, S), got {tuple(gamma.shape)}")
    return torch.linalg.vector_norm(gamma, dim=-1).mean()


def off_surface_loss(f_off: Tensor, alpha: float = 1000.0, mask: Tensor | None = None) -> Tensor:
    """E_O: ``mean exp(−α |f|)`` over off-surface points; ``f_off (...)`` metres, α in 1/m."""
    if not alpha > 0:
        raise ValueError(f"alpha must be > 0, got {alpha}")
    return masked_mean(torch.exp(-alpha * f_off.abs()), mask)


def eikonal_loss(grad: Tensor, mask: Tensor | None = None) -> Tensor:
    """E_IGR: ``mean (‖∇f‖ − 1)²``; ``grad (..., 3)``."""
    if grad.shape[-1:] != (3,):
        raise ValueError(f"grad: expected shape (..., 3), got {tuple(grad.shape)}")
    return masked_mean((torch.linalg.vector_norm(grad, dim=-1) - 1.0) ** 2, mask)


def total_loss(terms: Mapping[str, Tensor], weights: Mapping[str, float]) -> Tensor:
    """``Σ_k weights[k] * terms[k]`` over the terms given.

    Every term needs a weight (ValueError naming the missing ones); weights without a term are
    ignored, so one weight table can weigh any subset (e.g. an ablation without E_norm).
    """
    if not terms:
        raise ValueError("terms: no loss terms given")
    missing = sorted(set(terms) - set(weights))
    if missing:
        raise ValueError(f"weights: no weight for loss term(s) {missing}")
    bad = [k for k, v in terms.items() if torch.as_tensor(v).ndim != 0]
    if bad:
        raise ValueError(f"terms: expected scalar tensors, got non-scalar term(s) {bad}")
    return sum(float(weights[k]) * v for k, v in terms.items())
