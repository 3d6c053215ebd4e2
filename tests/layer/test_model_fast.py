"""The inference layer's node path (phrit.layer.model.HandModel, node-mesh interpolation); the
layers here have ``fused=False`` (the compiled kernel: tests/layer/test_model_fused.py)."""

from __future__ import annotations

import copy
import warnings

import pytest
import torch

from phrit.layer.model import FAST_PATH_TOLERANCE_M, HandModel
from tests.helpers import posed_hands, randomise_deformations, small_network


def _layer(net, resolution=64, node_resolution=32) -> HandModel:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # torch's "sparse CSR is beta" notice
        return HandModel.from_network(
            net, resolution=resolution, node_resolution=node_resolution, fused=False
        )


@pytest.fixture(scope="module")
def deformed(tiny_world):
    torch.manual_seed(0)
    net = small_network(tiny_world)
    randomise_deformations(net, scale=0.3)
    return net, _layer(net)


def test_fast_path_matches_the_exact_path(deformed):
    net, layer = deformed
    assert layer.has_fast_path
    assert 0 < layer.num_nodes < 0.4 * int((layer.slot_weight > 0).sum())
    kp = posed_hands(net)
    with torch.inference_mode():
        exact = layer(kp, exact=True).vertices
        fast = layer(kp).vertices
    moved = (exact - layer.canonical_vertices).norm(dim=-1).max()
    assert moved > 0.01  # the hands really are posed
    assert (fast - exact).norm(dim=-1).max() < FAST_PATH_TOLERANCE_M


def test_fast_path_is_exact_for_constant_displacements(tiny_world):
    """Zero last-layer weights, random biases: each g_i is a translation, which the
    interpolation (and its Jacobian term, here zero) reproduces to round-off."""
    torch.manual_seed(1)
    net = small_network(tiny_world)
    with torch.no_grad():
        for stage in net.deform.stages:
            stage.biases[-1].copy_(0.1 * torch.randn(stage.biases[-1].shape))
    layer = _layer(net, resolution=48, node_resolution=24)
    kp = posed_hands(net, n=2, seed=1)
    with torch.no_grad():
        exact = layer(kp, exact=True).vertices
        fast = layer(kp).vertices
        offsets = (layer(kp, exact=True).vertices - _layer(net, 48, None)(kp).vertices).abs()
    assert offsets.max() == 0  # exact=True is the layer without a fast path
    assert (fast - exact).abs().max() < 1e-6


def test_fast_path_gradients_match_finite_differences(deformed):
    net, _ = deformed
    layer = _layer(copy.deepcopy(net)).double()
    kp = posed_hands(net, n=1, seed=2).double().requires_grad_(True)
    gamma = (net.mean_code().detach().double() + 0.1 * torch.randn(128))[None]
    gamma.requires_grad_(True)
    probe = torch.randn(1, layer.num_vertices, 3, dtype=torch.float64)

    def objective(k, g):
        return (layer(k, g).vertices * probe).sum()

    objective(kp, gamma).backward()
    eps = 1e-6
    checks = [(kp, (0, j, a)) for j in (0, 5, 8, 20) for a in range(3)]
    checks += [(gamma, (0, c)) for c in (0, 17, 100)]
    with torch.no_grad():
        for tensor, index in checks:
            grad = (kp.grad if tensor is kp else gamma.grad)[index]
            step = torch.zeros_like(tensor)
            step[index] = eps
            up = objective(kp + step, gamma) if tensor is kp else objective(kp, gamma + step)
            down = objective(kp - step, gamma) if tensor is kp else objective(kp, gamma - step)
            fd = (up - down) / (2 * eps)
            assert abs(float(grad - fd)) <= 1e-5 * max(1.0, abs(float(fd))), index


def test_no_fast_path_when_the_node_mesh_is_not_coarser(deformed):
    net, _ = deformed
    layer = _layer(net, resolution=24, node_resolution=48)
    assert not layer.has_fast_path
    kp = posed_hands(net, n=1)
    with torch.no_grad():
        assert torch.equal(layer(kp).vertices, layer(kp, exact=True).vertices)


def test_per_part_conditioning_equals_per_slot_conditioning():
    from phrit.nets import DeformNet

    torch.manual_seed(0)
    net = DeformNet(hidden=16, stages=2)
    with torch.no_grad():
        for stage in net.stages:
            stage.weights[-1].normal_(0.0, 0.3)
    parts = torch.tensor([3, 3, 0, 15, 7])
    x = 0.03 * torch.randn(2, 5, 6, 3)
    cond = torch.randn(2, 16, net.cond_dim)
    per_slot = net(x, cond[:, parts], parts=parts)
    assert torch.allclose(net(x, cond, parts=parts, cond_per_part=True), per_slot, atol=1e-6)
    y, jac = net.forward_with_jacobian(x, cond, parts=parts, cond_per_part=True)
    y_ref, jac_ref = net.forward_with_jacobian(x, cond[:, parts], parts=parts)
    assert torch.allclose(y, per_slot, atol=1e-6)
    assert torch.allclose(jac, jac_ref, atol=1e-6)
    with pytest.raises(ValueError, match="cond"):
        net(x, cond[:, :4], parts=parts, cond_per_part=True)


def test_fast_path_follows_the_layers_dtype(deformed):
    """The interpolation matrix is not a buffer: it is cast with the layer (here to float64)."""
    net, layer = deformed
    wide = _layer(copy.deepcopy(net)).double()
    kp = posed_hands(net, n=1)
    with torch.no_grad():
        out = wide(kp.double()).vertices
        ref = layer(kp).vertices
    assert out.dtype == torch.float64
    assert (out - ref.double()).abs().max() < 1e-5


def test_state_dict_with_another_slot_size_loads_and_agrees(deformed):
    """A state dict saved with slots of 1024 (the old default; image-head checkpoints contain
    a layer) loads into a layer with slots of 128 and gives the same hands."""
    net, _ = deformed
    old = HandModel.from_network(net, resolution=48, node_resolution=None, slot_size=1024)
    new = HandModel.from_network(net, resolution=48, node_resolution=None, slot_size=128)
    assert new.slot_points.shape != old.slot_points.shape
    kp = posed_hands(net, n=2)
    with torch.no_grad():
        ref = old(kp).vertices
        new.load_state_dict(old.state_dict())
        assert new.slot_points.shape == old.slot_points.shape
        torch.testing.assert_close(new(kp).vertices, ref, rtol=0, atol=1e-6)
