"""The inference layer's fused kernel (phrit.nets.fused) against the torch paths."""

from __future__ import annotations

import shutil
import warnings

import pytest
import torch

from phrit.model import HandModel
from phrit.nets import DeformNet, fused
from phrit.skeleton import mirror_keypoints
from tests.helpers import posed_hands, randomise_deformations, small_network

HAS_COMPILER = shutil.which("cc") is not None


@pytest.fixture
def fresh_kernel_state(monkeypatch):
    """Forget the loaded kernel for one test (and restore it after)."""
    saved = dict(fused._state)
    fused._state.clear()
    yield monkeypatch
    fused._state.clear()
    fused._state.update(saved)


@pytest.fixture(scope="module")
def deformed(tiny_world):
    torch.manual_seed(0)
    net = small_network(tiny_world)
    randomise_deformations(net, scale=0.3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # torch's "sparse CSR is beta" notice
        return net, HandModel.from_network(net, resolution=48, node_resolution=24)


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


@pytest.mark.skipif(not HAS_COMPILER, reason="no C compiler")
@pytest.mark.parametrize("points_per_slot", [32, 21])  # 16-point blocks; a remainder
def test_kernel_matches_the_deformnet_over_the_softplus_range(points_per_slot):
    """Large weights drive the pre-activations from 0 to far past the soft-plus's cap (|βz| >
    87); identity frames and unit weights make the blend return g_i(x) itself."""
    torch.manual_seed(3)
    net = DeformNet(hidden=24, stages=3)
    with torch.no_grad():
        for stage in net.stages:
            stage.weights[0].mul_(8.0)
            stage.weights[-1].normal_(0.0, 0.5)
            stage.biases[-1].normal_(0.0, 0.1)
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


@pytest.mark.skipif(not HAS_COMPILER, reason="no C compiler")
def test_autograd_never_takes_the_fused_path(deformed):
    net, layer = deformed
    kp = posed_hands(net, n=2).requires_grad_(True)
    out = layer(kp).vertices
    assert out.requires_grad  # a graph exists: the kernel (no backward) did not run
    layer.fused = False
    ref = layer(kp).vertices
    layer.fused = True
    assert torch.equal(out, ref)  # the node path, as before the kernel existed
    out.sum().backward()
    assert torch.isfinite(kp.grad).all() and kp.grad.abs().sum() > 0


def test_a_float64_layer_does_not_take_the_fused_path(deformed):
    import copy

    net, _ = deformed
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        wide = HandModel.from_network(copy.deepcopy(net), 48, node_resolution=24).double()
    assert wide.inference_path == "node"


def test_turned_off_by_the_environment(fresh_kernel_state, deformed):
    fresh_kernel_state.setenv("PHRIT_FUSED_KERNEL", "0")
    assert not fused.available()
    assert "PHRIT_FUSED_KERNEL" in fused.unavailable_reason()
    assert deformed[1].inference_path == "node"


def test_a_failed_build_falls_back_silently(fresh_kernel_state, deformed, tmp_path):
    net, layer = deformed
    fresh_kernel_state.setenv("PHRIT_KERNEL_CACHE", str(tmp_path / "cache"))
    fresh_kernel_state.setenv("CC", str(tmp_path / "no-such-compiler"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # silent: no warning either
        assert not fused.available()
        assert "no C compiler" in fused.unavailable_reason()
        assert layer.inference_path == "node"
        kp = posed_hands(net, n=1)
        with torch.no_grad():
            out = layer(kp).vertices
            exact = layer(kp, exact=True).vertices
    assert (out - exact).norm(dim=-1).max() < 5e-5
    assert not (tmp_path / "cache").exists()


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
