"""Packed rows by part (phrit.nets.segments) and the DeformNets on them, against the grouped
layout and per-part products."""

from __future__ import annotations

import pytest
import torch

from phrit.nets import DeformNet, fused
from phrit.nets.activations import softplus_and_slope_autograd
from phrit.nets.segments import PartSegments, segment_matmul


def _mask(bsz=3, parts=5, q=6, seed=0, empty_part=2):
    g = torch.Generator().manual_seed(seed)
    mask = torch.rand(bsz, parts, q, generator=g) < 0.6
    mask[:, empty_part] = False  # a part with no rows at all
    return mask


def test_packing_is_part_major_and_unpack_restores_the_real_slots():
    mask = _mask()
    seg = PartSegments.from_mask(mask)
    bsz, parts, q = mask.shape
    assert seg.num_rows == int(mask.sum())
    assert seg.counts == tuple(int(c) for c in mask.sum((0, 2)))
    assert seg.counts[2] == 0
    # the rows' (part, hand, slot) are in lexicographic order
    part, hand, slot = seg.slots // q % parts, seg.slots // (parts * q), seg.slots % q
    key = (part * bsz + hand) * q + slot
    assert torch.equal(key, key.sort().values)
    assert torch.equal(part, seg.part) and torch.equal(hand, seg.hand)
    values = torch.randn(bsz, parts, q, 2, 3)
    packed = seg.pack(values)
    assert packed.shape == (seg.num_rows, 2, 3)
    back = seg.unpack(packed)
    assert torch.equal(back[mask], values[mask])
    assert torch.equal(back[~mask], torch.zeros_like(back[~mask]))
    onehot = seg.hand_columns(torch.float32)
    assert torch.equal(onehot.argmax(1), seg.hand) and torch.equal(
        onehot.sum(1), torch.ones(len(onehot))
    )


def test_packing_rejects_bad_input_by_name():
    with pytest.raises(ValueError, match="mask"):
        PartSegments.from_mask(torch.ones(2, 3))
    seg = PartSegments.from_mask(_mask())
    with pytest.raises(ValueError, match="pack"):
        seg.pack(torch.zeros(3, 5, 7, 3))
    with pytest.raises(ValueError, match="unpack"):
        seg.unpack(torch.zeros(seg.num_rows + 1, 3))
    with pytest.raises(ValueError, match="segment_matmul"):
        segment_matmul(torch.zeros(seg.num_rows, 4), torch.zeros(4, 4, 2), seg)
    with pytest.raises(ValueError, match="bias"):
        segment_matmul(torch.zeros(seg.num_rows, 4), torch.zeros(5, 4, 2), seg, bias=torch.zeros(5))


def _per_part(x, w, bias, seg, repeat):
    out, at = [], 0
    for p, c in enumerate(seg.counts):
        rows = x[at : at + c * repeat]
        out.append(rows @ w[p] + (0 if bias is None else bias[p]))
        at += c * repeat
    return torch.cat(out)


# float32: grouped_mm (widths 3 and 9 are padded inside); float64: the loop of mm
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize(
    ("width_in", "width_out", "repeat", "with_bias"),
    [
        (3, 9, 1, False),
        (8, 3, 1, True),
        (16, 16, 3, False),
        (5, 7, 1, True),
    ],
)
def test_segment_matmul_equals_the_per_part_products_with_gradients(
    dtype, width_in, width_out, repeat, with_bias
):
    seg = PartSegments.from_mask(_mask())
    g = torch.Generator().manual_seed(1)
    x = torch.randn(seg.num_rows * repeat, width_in, generator=g, dtype=dtype)
    w = torch.randn(5, width_in, width_out, generator=g, dtype=dtype)
    b = torch.randn(5, width_out, generator=g, dtype=dtype) if with_bias else None
    leaves = [t.requires_grad_() for t in (x, w, b) if t is not None]
    out = segment_matmul(x, w, seg, bias=b, repeat=repeat)
    ref = _per_part(x, w, b, seg, repeat)
    tol = {"rtol": 1e-5, "atol": 1e-5} if dtype == torch.float32 else {"rtol": 1e-12, "atol": 1e-12}
    torch.testing.assert_close(out, ref, **tol)
    up = torch.randn(out.shape, generator=g, dtype=dtype)
    got = torch.autograd.grad((out * up).sum(), leaves)
    want = torch.autograd.grad((ref * up).sum(), leaves)
    for a, e in zip(got, want, strict=True):
        torch.testing.assert_close(a, e, **tol)
    # the part with no rows gets a zero weight gradient
    assert torch.equal(got[1][2], torch.zeros_like(got[1][2]))


def test_segment_matmul_gradcheck_and_no_silent_second_derivative():
    seg = PartSegments.from_mask(_mask(bsz=2, parts=3, q=3, empty_part=1))
    g = torch.Generator().manual_seed(2)
    x = torch.randn(seg.num_rows, 3, generator=g, dtype=torch.float64, requires_grad=True)
    w = torch.randn(3, 3, 2, generator=g, dtype=torch.float64, requires_grad=True)
    b = torch.randn(3, 2, generator=g, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x, w, b: segment_matmul(x, w, seg, bias=b), (x, w, b))
    (gx,) = torch.autograd.grad(segment_matmul(x, w, seg).pow(2).sum(), x, create_graph=True)
    with pytest.raises(RuntimeError):
        gx.sum().backward()


def _random_deformnet(form, dtype):
    torch.manual_seed(0)
    net = DeformNet(num_parts=5, cond_dim=7, hidden=16, form=form, stages=2).to(dtype)
    with torch.no_grad():
        for p in net.parameters():
            p.normal_(0.0, 0.4)  # a non-trivial deformation (the last layers start at zero)
    return net


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("form", ["skip", "holistic"])
def test_packed_deformnet_equals_the_grouped_layout_on_the_real_slots(form, dtype):
    net = _random_deformnet(form, dtype)
    mask = _mask()
    seg = PartSegments.from_mask(mask)
    g = torch.Generator().manual_seed(3)
    x = (0.03 * torch.randn(*mask.shape, 3, generator=g, dtype=dtype)).requires_grad_()
    cond = torch.randn(mask.shape[0], 5, 7, generator=g, dtype=dtype, requires_grad=True)
    y_ref, jac_ref = net.forward_with_jacobian(x, cond)
    y, jac = net.forward_with_jacobian_packed(seg.pack(x), cond, seg)
    y_only = net.forward_packed(seg.pack(x), cond, seg)
    tol = {"rtol": 2e-5, "atol": 1e-6} if dtype == torch.float32 else {"rtol": 1e-10, "atol": 1e-12}
    torch.testing.assert_close(y, seg.pack(y_ref), **tol)
    torch.testing.assert_close(y_only, y, **tol)
    torch.testing.assert_close(jac, seg.pack(jac_ref), **tol)
    assert (jac - torch.eye(3, dtype=dtype)).abs().max() > 0.05  # the Jacobian is not trivial
    leaves = [x, cond, *net.parameters()]
    up_y, up_j = torch.randn(y.shape, dtype=dtype), torch.randn(jac.shape, dtype=dtype)
    got = torch.autograd.grad((y * up_y).sum() + (jac * up_j).sum(), leaves)
    want = torch.autograd.grad(
        (seg.pack(y_ref) * up_y).sum() + (seg.pack(jac_ref) * up_j).sum(), leaves
    )
    for a, e in zip(got, want, strict=True):
        torch.testing.assert_close(a, e, rtol=tol["rtol"] * 10, atol=tol["atol"] * 10)
    # padded slots get no gradient: they were never evaluated
    assert torch.equal(got[0][~mask], torch.zeros_like(got[0][~mask]))


def test_packed_deformnet_rejects_a_mismatched_packing():
    net = _random_deformnet("skip", torch.float32)
    seg = PartSegments.from_mask(torch.ones(2, 4, 3, dtype=torch.bool))  # 4 parts, net has 5
    with pytest.raises(ValueError, match="segments"):
        net.forward_packed(torch.zeros(seg.num_rows, 3), torch.zeros(2, 5, 7), seg)
    seg = PartSegments.from_mask(_mask(bsz=2))
    with pytest.raises(ValueError, match="cond"):
        net.forward_packed(torch.zeros(seg.num_rows, 3), torch.zeros(2, 5, 6), seg)


@pytest.mark.skipif(not fused.available(), reason="the compiled kernel is not built here")
def test_kernel_pair_backward_equals_the_torch_formula():
    g = torch.Generator().manual_seed(4)
    beta = 100.0
    z = (0.05 * torch.randn(3000, generator=g)).requires_grad_()
    value, slope = softplus_and_slope_autograd(z, beta)
    up_v, up_s = torch.randn(3000, generator=g), torch.randn(3000, generator=g)
    (got,) = torch.autograd.grad((value * up_v).sum() + (slope * up_s).sum(), z)
    zd = z.detach().double().requires_grad_()
    ref_v = torch.nn.functional.softplus(zd, beta=beta)
    ref_s = torch.sigmoid(beta * zd)
    (want,) = torch.autograd.grad((ref_v * up_v.double()).sum() + (ref_s * up_s.double()).sum(), zd)
    torch.testing.assert_close(got.double(), want, rtol=1e-5, atol=1e-4)
    direct = fused.softplus_pair_backward(up_v, up_s, slope.detach(), beta)
    torch.testing.assert_close(direct, got)
