"""The inference soft-plus: the denormal cap leaves its values bitwise unchanged."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from phrit.nets.activations import Softplus, exp_cut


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
