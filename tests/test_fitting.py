"""Fitting the shape code to a scan with the network frozen (phrit.fitting)."""

from __future__ import annotations

import numpy as np
import torch

from phrit.fitting import fit_shape_codes
from phrit.objectives import (
    fit_refnet_to_template,
)
from tests.helpers import randomise_deformations, small_network


def test_fit_shape_codes_recovers_a_code(tiny_world):
    """Points on the zero set of f through g⁻¹ with a known γ*: fitting from the mean code
    brings E_SDF down and leaves the network untouched."""
    torch.manual_seed(0)
    net = small_network(tiny_world)
    fit_refnet_to_template(net, steps=40, num_points=512)
    randomise_deformations(net, scale=0.2)
    kp = net.canonical_keypoints[None]
    gamma_true = net.mean_code().detach()[None] + 0.5 * torch.randn(1, 128)
    # scan points: the deformed template under γ*, by the inference-direction network g
    from phrit.model import HandModel

    layer = HandModel.from_network(net, resolution=32)
    with torch.no_grad():
        verts = layer(kp, gamma_true).vertices
    parts = layer.skinning_weights.argmax(1)[None]
    before = [p.detach().clone() for p in net.parameters()]
    gamma, history = fit_shape_codes(net, kp, verts, parts, steps=60, lr=0.05, regu_weight=0.0)
    assert history[-1] < 0.7 * history[0]
    assert gamma.shape == (1, 128)
    for a, b in zip(before, net.parameters(), strict=True):
        assert torch.equal(a, b) and b.grad is None
    assert np.isfinite(history).all()
