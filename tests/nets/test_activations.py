"""The soft-plus: the denormal cap leaves its values bitwise unchanged; the kernel form under
autograd matches torch to second order."""

from __future__ import annotations

import shutil

import pytest
import torch
import torch.nn.functional as F

from phrit.nets.activations import (
    Softplus,
    exp_cut,
    kernel_under_autograd,
    softplus_and_slope_autograd,
    softplus_autograd,
)


def _uncapped(z: torch.Tensor, beta: float) -> torch.Tensor:
    """The same operations without the cap: ``(max(βz, 0) + log(1 + exp(-β|z|))) · (1/β)``."""
    bz = z * beta
    return (bz.clamp(min=0.0) + (torch.exp(-bz.abs()) + 1.0).log()) * (1.0 / beta)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_capped_softplus_is_bitwise_the_uncapped_formula(dtype):
    torch.manual_seed(0)
    beta = 100.0
    # |βz| up to 2000: far past the subnormal range of exp(-β|z|) in both dtypes
    z = torch.cat([torch.randn(20000, dtype=dtype) * s for s in (0.01, 0.3, 3.0, 20.0)])
    tiny = torch.finfo(dtype).tiny
    e = torch.exp(-(z * beta).abs())
    assert ((e > 0) & (e < tiny)).any() and (e == 0).any()  # the inputs do hit subnormals
    with torch.no_grad():
        out = Softplus(beta)(z)
    assert torch.equal(out, _uncapped(z, beta))
    # log(1 + e) for log1p(e): ~eps / β apart
    assert torch.allclose(out, F.softplus(z, beta=beta), rtol=2e-7, atol=1e-9)


def test_exp_cut_keeps_exp_normal_and_below_half_an_ulp_of_one():
    for dtype in (torch.float16, torch.bfloat16, torch.float32, torch.float64):
        info = torch.finfo(dtype)
        e = torch.exp(torch.tensor(-exp_cut(dtype), dtype=torch.float64)).item()
        assert info.tiny < e < info.eps / 2
        assert torch.tensor(1.0, dtype=dtype) + torch.tensor(e, dtype=dtype) == 1.0


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler: F.softplus is used")
def test_kernel_softplus_under_autograd_matches_torch_to_second_order():
    """The kernel's soft-plus (training path): values, gradients and, through a double
    backward (create_graph), second derivatives as F.softplus / torch.sigmoid give them."""
    torch.manual_seed(1)
    beta = 100.0
    z = (torch.randn(4000, 64) * 0.05).requires_grad_()
    value = softplus_autograd(z, beta)
    assert value is not None, "the kernel is built where there is a compiler"
    ref = F.softplus(z, beta=beta)
    torch.testing.assert_close(value, ref, atol=2e-7, rtol=0)
    g = torch.randn_like(z)
    (grad,) = torch.autograd.grad(value, z, g, create_graph=True)
    (grad_ref,) = torch.autograd.grad(ref, z, g, create_graph=True)
    torch.testing.assert_close(grad, grad_ref, atol=1e-5, rtol=1e-5)
    (second,) = torch.autograd.grad((grad**2).sum(), z)
    (second_ref,) = torch.autograd.grad((grad_ref**2).sum(), z)
    assert second_ref.abs().max() > 1.0  # a real curvature term, not zeros
    torch.testing.assert_close(second, second_ref, atol=1e-3, rtol=1e-4)
    # value and slope together: both outputs carry gradient
    h, s = softplus_and_slope_autograd(z, beta)
    torch.testing.assert_close(s, torch.sigmoid(beta * z), atol=1e-6, rtol=0)
    gh, gs = torch.randn_like(z), torch.randn_like(z)
    (gz,) = torch.autograd.grad((h * gh + s * gs).sum(), z)
    href, sref = F.softplus(z, beta=beta), torch.sigmoid(beta * z)
    (gz_ref,) = torch.autograd.grad((href * gh + sref * gs).sum(), z)
    torch.testing.assert_close(gz, gz_ref, atol=1e-3, rtol=1e-5)
    assert gz_ref.abs().max() > 10.0  # the slope's own derivative, β σ (1 − σ), dominates


def test_kernel_softplus_declines_what_it_cannot_take():
    """Not float32 / not contiguous: None, and Softplus then falls back to F.softplus."""
    z64 = torch.randn(10, 8, dtype=torch.float64, requires_grad=True)
    assert softplus_autograd(z64, 100.0) is None
    zt = torch.randn(8, 10, requires_grad=True).t()
    assert softplus_and_slope_autograd(zt, 100.0) is None
    torch.testing.assert_close(Softplus(100.0)(z64), F.softplus(z64, beta=100.0))


def test_kernel_under_autograd_false_is_torch_softplus_to_the_bit():
    z = (torch.randn(500, 64) * 0.05).requires_grad_()
    with kernel_under_autograd(False):
        assert softplus_autograd(z, 100.0) is None
        out = Softplus(100.0)(z)
    assert torch.equal(out, F.softplus(z, beta=100.0))
    assert out.grad_fn.name().startswith("Softplus")  # torch's own node, not the kernel's
