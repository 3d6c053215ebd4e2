"""The inference layer's fused kernel (phrit.nets.fused) against the torch paths."""

from __future__ import annotations

import shutil
import tempfile
import warnings

import pytest
import torch

from phrit.layer.model import HandModel
from phrit.layer.skeleton import mirror_keypoints
from phrit.nets import DeformNet, fused
from tests.helpers import deformed_layer, posed_hands

HAS_COMPILER = shutil.which("cc") is not None


@pytest.fixture
def fresh_kernel_state(monkeypatch, tmp_path):
    """Forget the loaded kernel for one test (and restore it after); the temp folder, where a
    kernel is also looked for, is the test's own."""
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    saved = dict(fused._state)
    fused._state.clear()
    yield monkeypatch
    fused._state.clear()
    fused._state.update(saved)


@pytest.fixture(scope="module")
def deformed(tiny_world):
    return deformed_layer(tiny_world)


@pytest.mark.skipif(not HAS_COMPILER, reason="no C compiler: the layer runs the torch paths")
def test_the_kernel_builds_where_there_is_a_compiler():
    assert fused.available(), fused.unavailable_reason()
    assert fused.unavailable_reason() is None


@pytest.mark.skipif(not HAS_COMPILER, reason="no C compiler")
def test_fused_path_equals_the_exact_path(deformed):
    net, layer = deformed
    assert layer.inference_path == "fused"
    left = torch.tensor([False, True, False, True])
    kp = torch.where(
        left[:, None, None], mirror_keypoints(posed_hands(net, n=4)), posed_hands(net, n=4)
    )
    with torch.inference_mode():
        exact = layer(kp, is_left=left, exact=True).vertices
        out = layer(kp, is_left=left).vertices
        layer.fused = False
        node = layer(kp, is_left=left).vertices
        layer.fused = True
    assert (exact - layer.canonical_vertices).norm(dim=-1).max() > 0.01  # really posed
    assert (out - exact).norm(dim=-1).max() < 1e-6  # metres
    assert not torch.equal(out, node)  # it is not the node path


def _steep_deformnet(seed: int, last_bias_std: float | None = None) -> DeformNet:
    """A small DeformNet whose large first-layer weights drive the soft-plus over its whole
    range, with random output weights (and output biases of ``last_bias_std``)."""
    torch.manual_seed(seed)
    net = DeformNet(hidden=24, stages=3)
    with torch.no_grad():
        for stage in net.stages:
            stage.weights[0].mul_(8.0)
            stage.weights[-1].normal_(0.0, 0.5)
            if last_bias_std is not None:
                stage.biases[-1].normal_(0.0, last_bias_std)
    return net


@pytest.mark.skipif(not HAS_COMPILER, reason="no C compiler")
@pytest.mark.parametrize("points_per_slot", [32, 21])  # 16-point blocks; a remainder
def test_kernel_matches_the_deformnet_over_the_softplus_range(points_per_slot):
    """Large weights drive the pre-activations from 0 to far past the soft-plus's cap (|βz| >
    87); identity frames and unit weights make the blend return g_i(x) itself."""
    net = _steep_deformnet(seed=3, last_bias_std=0.1)
    parts = torch.tensor([0, 5, 5, 15])
    x = 0.04 * torch.randn(len(parts), points_per_slot, 3)
    cond = torch.randn(2, 16, net.cond_dim)
    frames = torch.eye(4).expand(2, 16, 4, 4)
    vertex = torch.arange(x.shape[0] * x.shape[1]).view(x.shape[:2])
    with torch.no_grad():
        want = net(x.expand(2, -1, -1, -1), cond, parts=parts, cond_per_part=True)
        z = x / net.point_scale @ net.stages[0].weights[0][parts] * 100.0
        got = fused.deform_blend(
            net, x, parts, vertex, torch.ones(x.shape[:2]), cond, frames, vertex.numel()
        )
    assert z.abs().max() > 87 and z.abs().min() < 1.0  # both ends of the soft-plus
    torch.testing.assert_close(got, want.flatten(1, 2), rtol=0, atol=2e-6)

    # the kernel's backward: gradients with respect to the conditioning and the frames equal
    # torch autograd's through the DeformNet and the blend, over the same range
    for p in net.parameters():
        p.requires_grad_(False)
    rot = torch.linalg.qr(torch.randn(2, 16, 3, 3))[0]
    posed = torch.eye(4).repeat(2, 16, 1, 1)
    posed[..., :3, :3], posed[..., :3, 3] = rot, 0.05 * torch.randn(2, 16, 3)
    weight = torch.rand(x.shape[:2])
    upstream = torch.randn(2, vertex.numel(), 3)
    grads = []
    for kernel in (True, False):
        c, f = cond.clone().requires_grad_(True), posed.clone().requires_grad_(True)
        if kernel:
            v = fused.deform_blend(net, x, parts, vertex, weight, c, f, vertex.numel())
        else:
            y = net(x.expand(2, -1, -1, -1), c, parts=parts, cond_per_part=True)
            world = y @ f[:, parts, :3, :3].transpose(-1, -2) + f[:, parts, None, :3, 3]
            v = (world * weight[None, :, :, None]).flatten(1, 2)
        (v * upstream).sum().backward()
        grads.append((c.grad, f.grad))
    (gc, gf), (wc, wf) = grads
    assert wc.abs().max() > 0 and wf.abs().max() > 0
    torch.testing.assert_close(gc, wc, rtol=1e-4, atol=1e-5 * wc.abs().max().item())
    torch.testing.assert_close(gf, wf, rtol=1e-4, atol=1e-5 * wf.abs().max().item())


@pytest.mark.skipif(not HAS_COMPILER, reason="no C compiler")
@pytest.mark.parametrize("num_points", [1, 150])  # one point; blocks of 64 and a remainder
def test_jacobian_kernel_matches_the_deformnet_and_autograd(num_points):
    """``deform_jacobian`` against the DeformNet's own Jacobian and against autograd, over
    the soft-plus's range, with the points' parts in any order."""
    net = _steep_deformnet(seed=4)
    part = torch.randint(0, 16, (num_points,))
    x = 0.04 * torch.randn(num_points, 3)
    cond = torch.randn(1, 16, net.cond_dim)
    g, jac = fused.deform_jacobian(net, x, part, cond)
    assert g.shape == (num_points, 3) and jac.shape == (num_points, 3, 3)
    for i in range(num_points):
        p = torch.tensor([int(part[i])])
        xi = x[i : i + 1][None, None]
        with torch.no_grad():
            want_g, want_j = net.forward_with_jacobian(xi, cond, parts=p, cond_per_part=True)
        torch.testing.assert_close(g[i], want_g[0, 0, 0], rtol=0, atol=2e-6)
        torch.testing.assert_close(jac[i], want_j[0, 0, 0], rtol=1e-4, atol=2e-5)
        auto = torch.autograd.functional.jacobian(
            lambda y, p=p: net(y.view(1, 1, 1, 3), cond, parts=p, cond_per_part=True).view(3),
            x[i],
        )  # auto[c, a] = ∂g_c/∂y_a
        torch.testing.assert_close(jac[i], auto.T, rtol=1e-4, atol=2e-5)
    assert (jac - torch.eye(3)).abs().max() > 0.1  # the points really deform


@pytest.mark.skipif(not HAS_COMPILER, reason="no C compiler")
def test_trilinear_kernel_is_grid_sample():
    """Channels of their own per point, points inside the grid and past its border."""
    torch.manual_seed(5)
    grid = torch.randn(3, 9, 7, 5)  # (C, z, y, x), each axis its own size
    unit = 2.6 * torch.rand(4000, 3) - 1.3
    channel = torch.randint(0, 3, (4000,))
    got = fused.trilinear(grid, unit, channel)
    want = torch.nn.functional.grid_sample(
        grid[None], unit.view(1, -1, 1, 1, 3), align_corners=True, padding_mode="border"
    )[0, :, :, 0, 0]
    torch.testing.assert_close(got, want[channel, torch.arange(4000)], rtol=0, atol=1e-6)
    first = fused.trilinear(grid, unit)  # no channels: channel 0
    torch.testing.assert_close(first, want[0], rtol=0, atol=1e-6)
    assert fused.trilinear(grid.double(), unit.double()) is None  # float32 CPU only


@pytest.mark.skipif(not HAS_COMPILER, reason="no C compiler")
def test_autograd_takes_the_fused_path_only_with_a_frozen_deformnet(deformed):
    """A trainable DeformNet under autograd gets the node path (its weights need gradients the
    kernel does not give); a frozen one the kernel and its backward, whose gradients with
    respect to keypoints and γ equal the exact torch path's."""
    net, layer = deformed
    kp = posed_hands(net, n=2).requires_grad_(True)
    assert layer.autograd_path == "node"
    out = layer(kp).vertices
    layer.fused = False
    ref = layer(kp).vertices
    layer.fused = True
    assert torch.equal(out, ref)  # the node path, as before the kernel existed
    out.sum().backward()
    assert torch.isfinite(kp.grad).all() and kp.grad.abs().sum() > 0
    assert net.deform.stages[0].weights[0].grad is not None  # the DeformNet was trained

    flags = [p.requires_grad for p in net.deform.parameters()]
    for p in net.deform.parameters():
        p.requires_grad_(False)
    try:
        assert layer.autograd_path == "fused"
        gamma = net.mean_code().detach()[None].expand(2, -1) + 0.05 * torch.randn(2, 128)
        upstream = torch.randn(2, layer.num_vertices, 3)
        grads = []
        for exact in (False, True):
            k = kp.detach().clone().requires_grad_(True)
            g = gamma.clone().requires_grad_(True)
            v = layer(k, g, exact=exact).vertices
            (v * upstream).sum().backward()
            grads.append((v.detach(), k.grad, g.grad))
        (v_f, k_f, g_f), (v_e, k_e, g_e) = grads
        assert (v_f - v_e).norm(dim=-1).max() < 1e-6  # metres
        assert k_e.abs().max() > 0 and g_e.abs().max() > 0
        assert (k_f - k_e).norm() < 1e-5 * k_e.norm()
        assert (g_f - g_e).norm() < 1e-5 * g_e.norm()
    finally:
        for p, flag in zip(net.deform.parameters(), flags, strict=True):
            p.requires_grad_(flag)


def test_a_float64_layer_does_not_take_the_fused_path(deformed):
    import copy

    net, _ = deformed
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        wide = HandModel.from_network(copy.deepcopy(net), 48, node_resolution=24).double()
    assert wide.inference_path == "node"


def test_turned_off_by_the_environment(fresh_kernel_state, deformed):
    """Without the kernel the layer runs its function in torch: the exact path (the node path
    only where the kernel would not run either, e.g. ``fused=False``)."""
    fresh_kernel_state.setenv("PHRIT_FUSED_KERNEL", "0")
    assert not fused.available()
    assert "PHRIT_FUSED_KERNEL" in fused.unavailable_reason()
    layer = deformed[1]
    assert layer.inference_path == "exact"
    layer.fused = False
    assert layer.inference_path == "node"
    layer.fused = True


def test_a_missing_compiler_leaves_no_cache_folder(fresh_kernel_state, deformed, tmp_path):
    fresh_kernel_state.setenv("PHRIT_KERNEL_CACHE", str(tmp_path / "cache"))
    fresh_kernel_state.setenv("CC", str(tmp_path / "no-such-compiler"))
    assert not fused.available()
    assert "no C compiler" in fused.unavailable_reason()
    assert deformed[1].inference_path == "exact"
    assert not (tmp_path / "cache").exists()
    assert not list(tmp_path.glob("phrit-kernels-*"))


def test_a_compiler_error_is_reported_and_leaves_no_file(fresh_kernel_state, tmp_path):
    """A compiler that fails (here: `false`) gives a reason naming it; no partial library."""
    false = shutil.which("false")
    if false is None:
        pytest.skip("no `false` command")
    cache = tmp_path / "cache"
    fresh_kernel_state.setenv("PHRIT_KERNEL_CACHE", str(cache))
    fresh_kernel_state.setenv("CC", false)
    assert not fused.available()
    assert "failed" in fused.unavailable_reason() and false in fused.unavailable_reason()
    assert list(cache.iterdir()) == []


@pytest.mark.skipif(not HAS_COMPILER, reason="no C compiler")
@pytest.mark.parametrize("beta", [1.0, 100.0])
def test_softplus_and_slope_match_torch_over_a_wide_range(beta):
    """Both branches (|βz| small and large, either sign) against torch's soft-plus without
    its linear cut-off, and σ(βz)."""
    z = torch.linspace(-60.0, 60.0, 100_003) / beta
    value, slope = fused.softplus_and_slope(z, beta)
    z64 = z.double()
    ref_value = torch.nn.functional.softplus(z64, beta=beta, threshold=1e9)
    ref_slope = torch.sigmoid(beta * z64)
    # an absolute floor of ~1e-7 / β (the log1p polynomial) plus a relative error of ~1e-7
    assert ((value.double() - ref_value).abs() - 2e-6 * ref_value).max() < 2e-7 / beta
    assert ((slope.double() - ref_slope).abs() / ref_slope).max() < 1e-5  # ~5e-6 in the tails
    assert slope.min() >= 0 and slope.max() <= 1


@pytest.mark.skipif(not HAS_COMPILER, reason="no C compiler")
@pytest.mark.parametrize("broadcast", [False, True])
def test_slope_adjoint_matches_its_formula(broadcast):
    g = torch.Generator().manual_seed(3)
    rows, hidden, beta = 257, 35, 100.0
    slope = torch.sigmoid(4 * torch.randn(rows, hidden, generator=g))
    dh = torch.randn(1 if broadcast else rows, hidden, generator=g)
    delta_bar = torch.randn(rows, hidden, generator=g)
    expected_z = beta * slope * (1 - slope) * delta_bar * dh
    expected_d = delta_bar * slope
    z_bar = fused.slope_adjoint_(delta_bar, slope, dh, beta)
    torch.testing.assert_close(z_bar, expected_z, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(delta_bar, expected_d, rtol=1e-6, atol=1e-7)  # overwritten


@pytest.mark.skipif(not HAS_COMPILER, reason="no C compiler")
def test_elementwise_kernels_decline_other_tensors_and_reject_mismatched_shapes():
    z = torch.randn(4, 8, dtype=torch.float64)
    assert fused.softplus_and_slope(z, 100.0) is None
    assert fused.softplus_and_slope(torch.randn(8, 4).t(), 100.0) is None  # not contiguous
    kept = z.clone()
    assert fused.slope_adjoint_(z, z, z, 100.0) is None
    assert torch.equal(z, kept)  # nothing written
    a = torch.rand(4, 8)
    with pytest.raises(ValueError, match=r"slope_adjoint_: shapes \(4, 8\), \(4, 8\), \(2, 8\)"):
        fused.slope_adjoint_(a, a.clone(), torch.rand(2, 8), 100.0)


@pytest.mark.skipif(not HAS_COMPILER, reason="no C compiler")
def test_refnet_value_and_gradient_kernel_path_equals_the_torch_path(fresh_kernel_state):
    """Float32: the kernel's activations give the same SDF, gradient and parameter gradients
    as the same hand-written pass in torch (the kernel turned off)."""
    from phrit.nets import RefNet

    torch.manual_seed(0)
    centre = torch.tensor([0.0, 0.05, 0.0])
    net = RefNet(hidden=64, layers=5, skip_in=(3,), centre=centre)
    x = centre + 0.08 * torch.randn(500, 3)

    def run():
        net.zero_grad()
        xi = x.clone().requires_grad_(True)
        d, grad = net.value_and_gradient(xi)
        loss = d.square().sum() + (grad.norm(dim=-1) - 1).square().sum()
        loss.backward()
        return d.detach(), grad.detach(), [p.grad.clone() for p in net.parameters()], xi.grad

    assert fused.available()
    with_kernel = run()
    fused._state.clear()
    fresh_kernel_state.setenv("PHRIT_FUSED_KERNEL", "0")
    assert not fused.available()
    without = run()
    torch.testing.assert_close(with_kernel[0], without[0], rtol=1e-5, atol=1e-7)
    torch.testing.assert_close(with_kernel[1], without[1], rtol=1e-5, atol=1e-6)
    for a, b in zip(with_kernel[2], without[2], strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5 * b.abs().max().item())
    torch.testing.assert_close(with_kernel[3], without[3], rtol=1e-4, atol=1e-5)
