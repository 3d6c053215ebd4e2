"""Fitting PHRIT's shape code γ to a scan with the network frozen (test scans, point clouds).

Shape letters: ``B`` scans, ``N`` surface points per scan, ``S`` = 128 code width.

Choice made here: γ (one per scan, from the mean trained code) minimises
``mean |f(C_i g_i⁻¹(D_i⁻¹ x))| + w_r ‖γ‖`` over the scan's surface points x (E_SDF + E_regu with
the paper's training weights' ratio), by Adam; the keypoints (skeleton) are given. E_norm is
left out: it needs a second-order graph per step and E_SDF alone pins the surface. The prior
``w_r`` = 1e-3 (with E_SDF in metres) is 100× stronger, relative to E_SDF, than the default
training's (w_S 1 per 0.1 m, w_r 1e-4); measured on training scans refitted from the mean code,
1e-5 lets γ leave the trained codes' region and 1e-2 pins it at the mean, both ~0.2 mm worse
(scripts/fidelity_fitting.py).
"""

from __future__ import annotations

import torch
from torch import Tensor

from phrit.layer.model import PhritNetwork
from phrit.layer.parts import gather_grouped, group_by_part
from phrit.training.losses import code_regularizer, sdf_loss
from phrit.util.frozen import frozen

__all__ = ["fit_shape_codes"]


def fit_shape_codes(
    network: PhritNetwork,
    keypoints: Tensor,
    surface_points: Tensor,
    surface_parts: Tensor,
    steps: int = 200,
    lr: float = 1e-2,
    regu_weight: float = 1e-3,
    cap: int = 128,
    init: Tensor | None = None,
    trim: float = 0.0,
) -> tuple[Tensor, list[float]]:
    """γ ``(B, S)`` fitted to ``surface_points (B, N, 3)`` labelled ``surface_parts (B, N)``.

    ``trim`` in [0, 1): at every step, each scan's fraction ``trim`` of points with the largest
    ``|f|`` is left out of E_SDF (a trimmed L1: outlying scan points do not pull γ). Off by
    default: on the calibrated world's training scans refitted from the mean code, trim 0.1 was
    not better (README, "PHRIT's fidelity").

    Returns ``(gamma, history)`` with the objective's value at every step. The network's
    parameters are not changed (nor their ``.grad``).
    """
    if steps < 0:
        raise ValueError(f"steps must be >= 0, got {steps}")
    if not 0.0 <= trim < 1.0:
        raise ValueError(f"trim must lie in [0, 1), got {trim}")
    bsz = keypoints.shape[0]
    start = network.mean_code().detach().expand(bsz, -1) if init is None else init.detach()
    gamma = start.clone().requires_grad_(True)
    optim = torch.optim.Adam([gamma], lr=lr)
    was_training = network.training
    network.eval()
    history = []
    try:
        with frozen(network), torch.enable_grad():
            feats = network.skeleton(keypoints)
            frames = feats.part_frames
            index, mask = group_by_part(surface_parts, frames.shape[1], cap)
            pts = gather_grouped(surface_points, index)
            for _ in range(steps):
                cond = network.conditioning(feats, gamma)
                xc, _ = network.to_canonical(pts, frames, cond)
                f = network.refnet(xc)
                keep = _trimmed(f.detach().abs(), mask, trim) if trim > 0 else mask
                loss = sdf_loss(f, keep) + regu_weight * code_regularizer(gamma)
                optim.zero_grad()
                loss.backward()
                optim.step()
                history.append(float(loss.detach()))
    finally:
        network.train(was_training)
    return gamma.detach(), history


def _trimmed(residual: Tensor, mask: Tensor, trim: float) -> Tensor:
    """``mask (B, P, Q)`` without each scan's fraction ``trim`` of largest ``residual``."""
    bsz = residual.shape[0]
    flat = torch.where(mask, residual, residual.new_tensor(float("nan"))).reshape(bsz, -1)
    thr = torch.nanquantile(flat, 1.0 - trim, dim=1)  # (B,)
    return mask & (residual <= thr[:, None, None])
