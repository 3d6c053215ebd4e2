"""RefNet: geometric (sphere) initialisation, shapes, gradients, positional encoding."""

from __future__ import annotations

import math

import pytest
import torch

from phrit.nets.refnet import RefNet, positional_encoding

CENTRE = torch.tensor([0.01, -0.02, 0.03])
RADIUS = 0.08


def _sphere_points(n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    d = torch.randn(n, 3, generator=g)
    return d / d.norm(dim=-1, keepdim=True)


@pytest.mark.parametrize("pos_enc_freqs", [0, 4])
@pytest.mark.parametrize("seed", [0, 1])
def test_initial_sdf_is_the_sphere(pos_enc_freqs, seed):
    torch.manual_seed(seed)
    net = RefNet(pos_enc_freqs=pos_enc_freqs, sphere_radius=RADIUS, centre=CENTRE)
    dirs = _sphere_points(1000, seed=10 + seed)
    d, grad = net.gradient(CENTRE + RADIUS * dirs)
    assert d.abs().mean() < 0.15 * RADIUS
    assert d.abs().max() < 0.5 * RADIUS
    gnorm = grad.norm(dim=-1)
    assert (gnorm - 1).abs().mean() < 0.2
    # the gradient points outwards, and inside/outside have the right sign
    assert ((grad * dirs).sum(-1) > 0).float().mean() > 0.95
    assert net(CENTRE) < -0.5 * RADIUS
    assert (net(CENTRE + 2 * RADIUS * dirs) > 0.3 * RADIUS).all()  # true value: RADIUS


def test_output_shape_and_finite_gradient():
    net = RefNet(hidden=32, layers=4, skip_in=(2,), pos_enc_freqs=2)
    x = 0.05 * torch.randn(2, 7, 3)
    d = net(x)
    assert d.shape == (2, 7)
    d2, grad = net.gradient(x)
    assert torch.equal(d, d2)
    assert grad.shape == (2, 7, 3)
    assert torch.isfinite(grad).all()


def test_gradient_matches_finite_differences_and_keeps_graph():
    torch.manual_seed(0)
    net = RefNet(hidden=32, layers=3, skip_in=(2,)).double()
    x = 0.05 * torch.randn(5, 3, dtype=torch.float64)
    _, grad = net.gradient(x)
    eps = 1e-6
    fd = torch.stack(
        [(net(x + eps * e) - net(x - eps * e)) / (2 * eps) for e in torch.eye(3, dtype=x.dtype)],
        dim=-1,
    )
    torch.testing.assert_close(grad, fd, rtol=1e-5, atol=1e-7)
    # create_graph: an eikonal-style loss on the gradient back-propagates to the weights
    ((grad.norm(dim=-1) - 1) ** 2).mean().backward()
    assert net.linears[0].weight.grad is not None
    assert net.linears[0].weight.grad.abs().sum() > 0


def test_gradient_wrt_upstream_input_and_under_no_grad():
    net = RefNet(hidden=16, layers=2, skip_in=()).double()
    a = torch.tensor([[0.02, 0.0, 0.01]], dtype=torch.float64, requires_grad=True)
    x = 2.0 * a  # an upstream mapping; ∇ is taken w.r.t. x, the graph to `a` survives
    d, grad = net.gradient(x)
    # chain rule through the upstream map: ∂d/∂a = 2 ∇d(x)
    (dd_da,) = torch.autograd.grad(d.sum(), a, retain_graph=True)
    torch.testing.assert_close(dd_da, 2.0 * grad.detach())
    # and the gradient itself reaches `a`: ∂(Σ ∇d)/∂a = 2 H(x) 1, against central differences
    grad.sum().backward()
    eps = 1e-6
    fd = torch.stack(
        [
            (
                net.gradient(2.0 * (a + eps * e))[1].sum()
                - net.gradient(2.0 * (a - eps * e))[1].sum()
            )
            / (2 * eps)
            for e in torch.eye(3, dtype=a.dtype)
        ]
    )
    torch.testing.assert_close(a.grad[0], fd.detach(), rtol=1e-5, atol=1e-6)
    with torch.no_grad():
        d, grad2 = net.gradient(x.detach())
    assert torch.isfinite(grad2).all() and d.shape == (1,)


def test_units_scale_invariance_of_gradient():
    # f(x) = scale * mlp((x - c) / scale): the same weights with scale s give an SDF scaled by s
    torch.manual_seed(0)
    a = RefNet(hidden=16, layers=2, skip_in=(), scale=0.1)
    b = RefNet(hidden=16, layers=2, skip_in=(), scale=0.2)
    b.load_state_dict(a.state_dict())
    x = 0.05 * torch.randn(4, 3)
    torch.testing.assert_close(b(2 * x), 2 * a(x))
    torch.testing.assert_close(b.gradient(2 * x)[1], a.gradient(x)[1])


def test_positional_encoding_values():
    u = torch.tensor([[0.25, -0.5, 1.0]])
    enc = positional_encoding(u, 2)
    assert enc.shape == (1, 15)
    torch.testing.assert_close(enc[:, :3], u)
    torch.testing.assert_close(enc[0, 3:6], torch.sin(math.pi * u[0]))
    torch.testing.assert_close(enc[0, 6:9], torch.sin(2 * math.pi * u[0]))
    torch.testing.assert_close(enc[0, 9:12], torch.cos(math.pi * u[0]))
    assert torch.equal(positional_encoding(u, 0), u)


def test_centre_is_a_buffer_in_the_state_dict():
    net = RefNet(hidden=16, layers=2, skip_in=(), centre=CENTRE)
    assert torch.equal(net.state_dict()["centre"], CENTRE)


def test_bad_arguments():
    with pytest.raises(ValueError, match="skip_in"):
        RefNet(layers=4, skip_in=(5,))
    with pytest.raises(ValueError, match="centre"):
        RefNet(centre=[0.0, 1.0])
    with pytest.raises(ValueError, match="scale"):
        RefNet(scale=0.0)
    with pytest.raises(ValueError, match=r"x: expected shape \(\.\.\., 3\)"):
        RefNet(hidden=16, layers=2, skip_in=())(torch.zeros(4, 2))


@pytest.mark.parametrize("skip_in", [(3,), (2, 4), ()])
def test_value_and_gradient_equals_autograd_double_backward(skip_in):
    """The hand-written gradient pass and its adjoint against autograd, float64: f, ∇f, and
    every parameter's and the input's gradient of a loss on both."""
    torch.manual_seed(0)
    net = RefNet(hidden=32, layers=5, skip_in=skip_in, centre=CENTRE).double()
    with torch.no_grad():  # move off the initial sphere, so every layer matters
        for lin in net.linears:
            lin.bias.add_(0.05 * torch.randn_like(lin.bias))
    g = torch.Generator().manual_seed(1)
    x0 = CENTRE.double() + 0.1 * torch.randn(200, 3, generator=g, dtype=torch.float64)
    a = torch.randn(200, generator=g, dtype=torch.float64)
    b = torch.randn(200, 3, generator=g, dtype=torch.float64)

    def loss_and_grads(fn):
        x = x0.clone().requires_grad_(True)
        d, grad = fn(x)
        loss = (a * d).sum() + (b * grad).sum() + (grad.norm(dim=-1) - 1).square().sum()
        params = list(net.parameters())
        grads = torch.autograd.grad(loss, [x, *params])
        return d.detach(), grad.detach(), grads

    d_new, g_new, grads_new = loss_and_grads(net.value_and_gradient)
    # the reference without torch's linear cut-off above βz = 20 (slope 1 there, not σ)
    net.activation = torch.nn.Softplus(beta=net.activation.beta, threshold=1e9)
    d_ref, g_ref, grads_ref = loss_and_grads(lambda x: net.gradient(x, create_graph=True))
    torch.testing.assert_close(d_new, d_ref, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(g_new, g_ref, rtol=1e-10, atol=1e-12)
    assert g_ref.abs().max() > 0.1  # a real gradient
    for ref, new in zip(grads_ref, grads_new, strict=True):
        assert ref.abs().max() > 0  # every parameter (and x) takes part
        torch.testing.assert_close(new, ref, rtol=1e-9, atol=1e-11)


def test_value_and_gradient_rejects_bad_shape_and_falls_back_with_encoding():
    net = RefNet(hidden=32, layers=3, skip_in=(2,), centre=CENTRE)
    with pytest.raises(ValueError, match=r"x: expected shape \(N, 3\)"):
        net.value_and_gradient(torch.zeros(2, 5, 3))
    enc = RefNet(hidden=64, layers=3, skip_in=(2,), pos_enc_freqs=2, centre=CENTRE)
    x = CENTRE + 0.05 * torch.randn(10, 3)
    d, grad = enc.value_and_gradient(x)
    d_ref, g_ref = enc.gradient(x)
    torch.testing.assert_close(d, d_ref)
    torch.testing.assert_close(grad, g_ref)
    assert grad.requires_grad
