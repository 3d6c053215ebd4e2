"""Fitting the shape code to a scan with the network frozen (phrit.fitting.shape_code)."""

from __future__ import annotations

import numpy as np
import torch

from phrit.fitting.shape_code import fit_shape_codes
from phrit.training.objectives import (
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
    from phrit.layer.model import HandModel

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


def test_trimmed_mask_drops_each_scans_largest_residuals_and_keeps_padding_out():
    """Known answer: residuals 1..10 (scan 0) and 10..1 with two padded slots (scan 1)."""
    from phrit.fitting.shape_code import _trimmed

    res = torch.stack([torch.arange(1.0, 11.0), torch.arange(10.0, 0.0, -1.0)]).reshape(2, 1, 10)
    mask = torch.ones(2, 1, 10, dtype=torch.bool)
    mask[1, 0, :2] = False  # scan 1's real residuals are 8..1 (its 10 and 9 are padding)
    keep = _trimmed(res, mask, 0.25)
    # linear quantiles: q0.75 of 1..10 is 7.75, of 1..8 is 6.25
    assert res[0][keep[0]].tolist() == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]
    assert sorted(res[1][keep[1]].tolist()) == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]


def test_fit_shape_codes_rejects_a_trim_outside_0_1(tiny_world):
    import pytest

    net = small_network(tiny_world)
    kp = net.canonical_keypoints[None]
    pts = torch.zeros(1, 4, 3)
    parts = torch.zeros(1, 4, dtype=torch.long)
    with pytest.raises(ValueError, match="trim"):
        fit_shape_codes(net, kp, pts, parts, steps=1, trim=1.0)
