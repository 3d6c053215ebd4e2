"""Loss terms on cases with known values (exact sphere SDF, identical points, masks)."""

from __future__ import annotations

import math

import pytest
import torch

from phrit.training.losses import (
    code_regularizer,
    cycle_loss,
    eikonal_loss,
    mano_loss,
    masked_mean,
    normal_loss,
    off_surface_loss,
    sdf_loss,
    total_loss,
)

R = 0.08


def sphere_sdf(x):
    return x.norm(dim=-1) - R


def _sphere(n=200, seed=0):
    g = torch.Generator().manual_seed(seed)
    d = torch.randn(n, 3, generator=g, dtype=torch.float64)
    return d / d.norm(dim=-1, keepdim=True)


def _sdf_and_grad(x):
    x = x.clone().requires_grad_(True)
    f = sphere_sdf(x)
    (grad,) = torch.autograd.grad(f.sum(), x, create_graph=True)
    return f, grad


def test_exact_sphere_sdf_gives_zero_sdf_normal_and_eikonal_losses():
    n = _sphere()
    f, grad = _sdf_and_grad(R * n)
    assert sdf_loss(f) < 1e-12
    assert normal_loss(grad, n) < 1e-12
    assert eikonal_loss(grad) < 1e-12
    # eikonal is 0 everywhere for an exact SDF, not only on the surface
    _, grad_far = _sdf_and_grad(0.3 * torch.randn(100, 3, dtype=torch.float64) + 0.01)
    assert eikonal_loss(grad_far) < 1e-12


def test_flipped_normals_give_two_and_sdf_loss_is_the_mean_distance():
    n = _sphere()
    _, grad = _sdf_and_grad(R * n)
    torch.testing.assert_close(normal_loss(grad, -n), torch.tensor(2.0, dtype=torch.float64))
    f, _ = _sdf_and_grad(1.5 * R * n)  # every point 0.5 R off the surface
    torch.testing.assert_close(sdf_loss(f), torch.tensor(0.5 * R, dtype=torch.float64))
    # a scaled field (2 x SDF) has ‖∇‖ = 2: eikonal (2-1)^2 = 1, raw-gradient normal loss 1
    g2 = 2 * grad
    torch.testing.assert_close(eikonal_loss(g2), torch.tensor(1.0, dtype=torch.float64))
    torch.testing.assert_close(normal_loss(g2, n), torch.tensor(1.0, dtype=torch.float64))


def test_off_surface_loss_values():
    assert off_surface_loss(torch.zeros(10)) == 1.0
    f = torch.tensor([0.01, -0.01, 0.02])
    expected = (2 * math.exp(-1.0) + math.exp(-2.0)) / 3
    torch.testing.assert_close(off_surface_loss(f, alpha=100.0), torch.tensor(expected))
    with pytest.raises(ValueError, match="alpha must be > 0"):
        off_surface_loss(f, alpha=0.0)


def test_cycle_and_mano_losses():
    x = torch.randn(2, 16, 5, 3)
    assert cycle_loss(x, x.clone()) == 0
    shift = torch.tensor([0.003, 0.0, 0.004])  # |shift| = 5 mm
    torch.testing.assert_close(cycle_loss(x, x + shift), torch.tensor(0.005))
    torch.testing.assert_close(mano_loss(x + shift, x), torch.tensor(0.005))
    with pytest.raises(ValueError, match="x and x_cycled"):
        cycle_loss(x, x[..., :2])


def test_code_regularizer_is_the_mean_unsquared_norm():
    gamma = torch.zeros(2, 128)
    gamma[0, 0], gamma[0, 1] = 3.0, 4.0  # norm 5
    gamma[1, 5] = 1.0  # norm 1
    torch.testing.assert_close(code_regularizer(gamma), torch.tensor(3.0))
    with pytest.raises(ValueError, match="gamma"):
        code_regularizer(torch.zeros(128))


def test_masked_mean_ignores_padding_even_nan():
    values = torch.tensor([[1.0, 3.0, float("nan")], [5.0, 1e9, 7.0]], requires_grad=True)
    mask = torch.tensor([[True, True, False], [True, False, True]])
    out = masked_mean(values, mask)
    torch.testing.assert_close(out, torch.tensor(4.0))
    out.backward()
    assert torch.isfinite(values.grad).all()
    assert (values.grad[~mask] == 0).all()
    # a per-point term with a (B, P, N) mask over (B, P, N, 3) vectors
    x = torch.zeros(1, 2, 3, 3)
    y = x.clone()
    y[0, 1, 2] = 100.0  # padded point, far off
    pad = torch.ones(1, 2, 3, dtype=torch.bool)
    pad[0, 1, 2] = False
    assert cycle_loss(x, y, mask=pad) == 0
    assert cycle_loss(x, y) > 0
    assert masked_mean(values.detach(), torch.zeros_like(mask)) == 0
    with pytest.raises(ValueError, match="mask: expected a bool or floating"):
        masked_mean(values, mask.long())
    with pytest.raises(ValueError, match="does not broadcast"):
        masked_mean(values, torch.ones(3, 2, dtype=torch.bool))


def test_total_loss_is_the_weighted_sum_and_names_bad_terms():
    weights = {"sdf": 0.1, "normal": 1.0, "regu": 1e-4, "igr": 7.0}  # igr: no term, ignored
    terms = {
        "sdf": torch.tensor(2.0, requires_grad=True),
        "normal": torch.tensor(0.5, requires_grad=True),
        "regu": torch.tensor(10.0, requires_grad=True),
    }
    total = total_loss(terms, weights)
    torch.testing.assert_close(total, torch.tensor(0.1 * 2.0 + 1.0 * 0.5 + 1e-4 * 10.0))
    total.backward()
    for k, v in terms.items():  # d total / d term_k = w_k
        torch.testing.assert_close(v.grad, torch.tensor(weights[k]), msg=k)
    with pytest.raises(ValueError, match=r"no weight for loss term\(s\) \['extra'\]"):
        total_loss({"extra": torch.tensor(1.0)}, weights)
    with pytest.raises(ValueError, match="non-scalar"):
        total_loss({"sdf": torch.ones(3)}, weights)
    with pytest.raises(ValueError, match="no loss terms"):
        total_loss({}, weights)


def test_masked_mean_with_weights_is_the_weighted_mean():
    values = torch.tensor([1.0, 3.0, float("nan"), 10.0], requires_grad=True)
    w = torch.tensor([3.0, 1.0, 0.0, 0.0])  # NaN entry weighted 0: excluded, no NaN gradient
    out = masked_mean(values, w)
    torch.testing.assert_close(out, torch.tensor((3 * 1.0 + 1 * 3.0) / 4))
    out.backward()
    torch.testing.assert_close(values.grad, torch.tensor([0.75, 0.25, 0.0, 0.0]))
    assert masked_mean(values.detach(), torch.zeros(4)) == 0
    with pytest.raises(ValueError, match="non-negative"):
        masked_mean(values, torch.tensor([1.0, -1.0, 0.0, 0.0]))
