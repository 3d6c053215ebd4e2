"""DeformNets: identity at init, part independence, skip vs holistic, conditioning, shapes."""

from __future__ import annotations

import pytest
import torch

from phrit.layer.skeleton import LENGTH_MASK, POSE_MASK
from phrit.nets.deformnets import (
    CONDITION_DIM,
    DeformNet,
    GlobalBoneEncoder,
    PartMLP,
    ShapeCodes,
    part_conditioning,
)

B, P, N, C = 2, 16, 5, 7


def _inputs(seed=0):
    g = torch.Generator().manual_seed(seed)
    return 0.03 * torch.randn(B, P, N, 3, generator=g), torch.randn(B, P, C, generator=g)


@pytest.mark.parametrize("form", ["skip", "holistic"])
def test_identity_at_init_and_shape(form):
    net = DeformNet(cond_dim=C, hidden=16, form=form)
    x, c = _inputs()
    y = net(x, c)
    assert y.shape == (B, P, N, 3)
    torch.testing.assert_close(y, x)


def test_skip_and_holistic_have_the_same_depth():
    skip = DeformNet(cond_dim=C, hidden=16, layers_per_stage=2, stages=4, form="skip")
    hol = DeformNet(cond_dim=C, hidden=16, layers_per_stage=2, stages=4, form="holistic")
    assert skip.num_linear_layers == hol.num_linear_layers == 8
    assert len(skip.stages) == 4 and len(hol.stages) == 1


def test_weights_are_single_tensors_with_a_part_dimension():
    mlp = PartMLP(num_parts=P, in_dim=3, out_dim=3, hidden=16, layers=3, cond_dim=C)
    shapes = [tuple(w.shape) for w in mlp.weights]
    assert shapes == [(P, 3, 16), (P, 16, 16), (P, 16, 3)]
    assert tuple(mlp.cond_weight.shape) == (P, C, 16)
    assert all(b.shape[0] == P for b in mlp.biases)
    # and nothing else: every parameter has the leading part dimension
    assert all(p.shape[0] == P for p in mlp.parameters())


def test_part_mlp_equals_a_linear_on_the_concatenation():
    torch.manual_seed(0)
    mlp = PartMLP(num_parts=P, in_dim=3, out_dim=4, hidden=8, layers=1, cond_dim=C, zero_last=False)
    x, c = _inputs()
    out = mlp(x, c)
    i = 5  # part 5 as a plain affine map of [x, c]
    w = torch.cat([mlp.weights[0][i], mlp.cond_weight[i]], dim=0)  # (3 + C, 4)
    xc = torch.cat([x[:, i], c[:, i, None, :].expand(B, N, C)], dim=-1)
    torch.testing.assert_close(out[:, i], xc @ w + mlp.biases[0][i])


def _trained_copy(net, x, c):
    """One Adam step towards a non-trivial target; returns nothing (in place)."""
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    target = x + 0.01 * torch.sin(40 * x) + 0.01 * c[..., None, :3]
    ((net(x, c) - target) ** 2).mean().backward()
    opt.step()


def test_parts_are_independent():
    torch.manual_seed(0)
    net = DeformNet(cond_dim=C, hidden=16)
    x, c = _inputs()
    _trained_copy(net, x, c)
    before = net(x, c).detach()
    with torch.no_grad():
        for p in net.parameters():
            p[3] += 0.5 * torch.randn_like(p[3])
    after = net(x, c).detach()
    changed = (after - before).abs().amax(dim=(0, 2, 3)) > 1e-6
    assert changed.tolist() == [i == 3 for i in range(P)]


def test_conditioning_changes_the_output_after_a_training_step():
    torch.manual_seed(0)
    net = DeformNet(cond_dim=C, hidden=16)
    x, c = _inputs()
    c2 = c + 1.0
    torch.testing.assert_close(net(x, c), net(x, c2))  # identity: no dependence yet
    _trained_copy(net, x, c)
    assert (net(x, c) - net(x, c2)).abs().max() > 1e-5
    # and the points still matter per part
    assert (net(x, c) - x).abs().max() > 1e-5


def test_part_subset_uses_the_selected_parts_weights():
    torch.manual_seed(0)
    net = DeformNet(cond_dim=C, hidden=16)
    x, c = _inputs()
    _trained_copy(net, x, c)
    parts = torch.tensor([7, 2])
    full = net(x, c)
    sub = net(x[:, parts], c[:, parts], parts=parts)
    torch.testing.assert_close(sub, full[:, parts])


def test_gradients_flow_to_points_and_conditioning():
    torch.manual_seed(0)
    net = DeformNet(cond_dim=C, hidden=16)
    x, c = _inputs()
    _trained_copy(net, x, c)
    x.requires_grad_(True)
    c.requires_grad_(True)
    net(x, c).sum().backward()
    assert torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0
    assert torch.isfinite(c.grad).all() and c.grad.abs().sum() > 0


def test_deformnet_bad_input():
    net = DeformNet(cond_dim=C, hidden=8)
    x, c = _inputs()
    with pytest.raises(ValueError, match="form must be one of"):
        DeformNet(form="loop")
    with pytest.raises(ValueError, match=r"x: expected shape \(\*, 16, \*, 3\)"):
        net(x[:, :3], c)
    with pytest.raises(ValueError, match=r"cond: expected shape \(2, 16, 7\)"):
        net(x, c[..., :4])
    with pytest.raises(ValueError, match="parts: expected"):
        net(x[:, :1], c[:, :1], parts=torch.tensor([16]))


def test_global_bone_encoder_and_shape_codes():
    enc = GlobalBoneEncoder()
    assert enc(torch.full((3, 20), 0.04)).shape == (3, 16)
    with pytest.raises(ValueError, match="bone_lengths"):
        enc(torch.zeros(3, 21))
    torch.manual_seed(0)
    codes = ShapeCodes(num_identities=2000)
    w = codes.embedding.weight
    assert w.shape == (2000, 128)
    assert abs(w.std().item() - 0.01) < 5e-4 and abs(w.mean().item()) < 5e-4
    gamma = codes(torch.tensor([3, 0, 3]))
    torch.testing.assert_close(gamma[0], gamma[2])
    with pytest.raises(ValueError, match=r"sample\(s\) \[1\] have \[2000\]"):
        codes(torch.tensor([1, 2000]))


def test_part_conditioning_layout_and_masking():
    assert CONDITION_DIM == 166
    g = torch.Generator().manual_seed(0)
    theta = torch.randn(B, 16, 17, generator=g)
    lengths = torch.rand(B, 16, 5, generator=g)
    fg = torch.randn(B, 16, generator=g)
    gamma = torch.randn(B, 128, generator=g)
    cond = part_conditioning(theta, POSE_MASK, lengths, LENGTH_MASK, fg, gamma, length_scale=0.5)
    assert cond.shape == (B, 16, 166)
    torch.testing.assert_close(cond[..., :17], theta * POSE_MASK)
    assert (cond[..., :17][:, ~POSE_MASK] == 0).all()
    torch.testing.assert_close(cond[:, 4, 17:145], gamma)
    torch.testing.assert_close(cond[:, 9, 145:161], fg)
    torch.testing.assert_close(cond[..., 161:], lengths / 0.5 * LENGTH_MASK)
    assert (cond[:, 1:, 162:] == 0).all()  # a finger part has a single length
    with pytest.raises(ValueError, match=r"gamma: expected shape \(2, 128\)"):
        part_conditioning(theta, POSE_MASK, lengths, LENGTH_MASK, fg, gamma[:, :5])


def test_end_to_end_with_skeleton_features():
    from phrit.layer.skeleton import skeleton_features

    # a synthetic right hand: fingers along +y, spread in x, slightly curled
    kp = torch.zeros(21, 3)
    for f, x0 in enumerate([-0.03, -0.02, 0.0, 0.02, 0.035]):
        base = torch.tensor([x0, 0.08 if f else 0.03, 0.0])
        kp[4 * f + 1] = base if f else torch.tensor([-0.02, 0.02, 0.0])
        for k in range(1, 4):
            kp[4 * f + 1 + k] = base + torch.tensor([0.0, 0.025 * k, -0.004 * k * k])
    feats = skeleton_features(kp[None].repeat(B, 1, 1))
    enc, codes = GlobalBoneEncoder(), ShapeCodes(4)
    cond = part_conditioning(
        feats.local_pose,
        feats.pose_mask,
        feats.part_lengths,
        feats.length_mask,
        enc(feats.bone_lengths),
        codes(torch.tensor([0, 1])),
    )
    net = DeformNet(cond_dim=CONDITION_DIM, hidden=16)
    x = 0.02 * torch.randn(B, 16, N, 3)
    assert torch.isfinite(net(x, cond)).all()


@pytest.mark.parametrize("layers", [2, 3])
@pytest.mark.parametrize("cond_dim", [0, C])
def test_no_grad_form_equals_the_autograd_form(layers, cond_dim):
    """The inference form (β folded into the weights, the first bias inside the matmul) is the
    same function as the differentiable one: with and without a part subset."""
    torch.manual_seed(1)
    mlp = PartMLP(P, 3, 3, hidden=32, layers=layers, cond_dim=cond_dim, zero_last=False)
    x, c = _inputs(2)
    x = 3 * x / 0.03  # O(1) inputs, as a DeformNet stage sees them: pre-activations span ±10
    c = c if cond_dim else None
    parts = torch.tensor([4, 4, 15, 0])
    for kwargs in ({}, {"parts": parts, "cond_per_part": True}):
        xs = x if not kwargs else x[:, : len(parts)]
        with torch.enable_grad():
            ref = mlp(xs.requires_grad_(True), c, **kwargs).detach()
        with torch.no_grad():
            out = mlp(xs.detach(), c, **kwargs)
        assert out.shape == ref.shape
        torch.testing.assert_close(out, ref, rtol=1e-5, atol=1e-6)
        assert (ref - mlp.biases[-1][parts if kwargs else slice(None), None]).abs().max() > 1e-2


@pytest.mark.parametrize("layers", [2, 3])
def test_no_grad_jacobian_equals_the_autograd_jacobian(layers):
    """``forward_with_jacobian`` without autograd (β folded into the weights) gives the values
    and Jacobian of the differentiable form, and the Jacobian is the derivative (central
    differences in float64)."""
    torch.manual_seed(3)
    mlp = PartMLP(P, 3, 3, hidden=32, layers=layers, cond_dim=C, zero_last=False).double()
    x, c = (t.double() for t in _inputs(4))
    x = 3 * x / 0.03
    parts = torch.tensor([2, 9, 9, 11])
    xs = x[:, : len(parts)]
    with torch.enable_grad():
        ref, ref_jac = mlp.forward_with_jacobian(xs.requires_grad_(True), c, parts, True)
    with torch.no_grad():
        out, jac = mlp.forward_with_jacobian(xs.detach(), c, parts, True)
        torch.testing.assert_close(out, ref.detach(), rtol=1e-10, atol=1e-12)
        torch.testing.assert_close(jac, ref_jac.detach(), rtol=1e-10, atol=1e-12)
        eps = 1e-6
        for a in range(3):
            step = torch.zeros(3, dtype=torch.float64)
            step[a] = eps
            fd = (mlp(xs + step, c, parts, True) - mlp(xs - step, c, parts, True)) / (2 * eps)
            torch.testing.assert_close(jac[..., a, :], fd, rtol=1e-6, atol=1e-8)
        assert jac.abs().max() > 1e-2
