"""The PHRIT network wiring and the inference layer (phrit.model)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from phrit.metrics import chamfer_l1
from phrit.model import HandModel, PhritNetwork
from phrit.skeleton import mirror_keypoints
from tests.helpers import SMALL, randomise_deformations, small_network


def _rotation(axis, angle) -> torch.Tensor:
    a = torch.as_tensor(axis, dtype=torch.float32)
    a = a / a.norm()
    k = torch.tensor([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return torch.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


@pytest.fixture(scope="module")
def network(tiny_world):
    torch.manual_seed(0)
    return small_network(tiny_world)


@pytest.fixture(scope="module")
def layer(network):
    return HandModel.from_network(network, resolution=28)


def test_canonical_frames_are_rigid(network):
    rot = network.canonical_frames[:, :3, :3]
    eye = torch.eye(3).expand_as(rot)
    assert torch.allclose(rot.transpose(-1, -2) @ rot, eye, atol=1e-5)
    assert torch.allclose(torch.linalg.det(rot), torch.ones(16), atol=1e-5)


def test_rigidly_moved_skeleton_unposes_exactly(network):
    """Fresh g⁻¹ is the identity, so a rigid copy of K̄ maps every point back rigidly."""
    rot, t = _rotation([0.3, -1.0, 0.5], 0.9), torch.tensor([0.05, -0.02, 0.3])
    kp = (network.canonical_keypoints @ rot.T + t)[None]
    feats = network.skeleton(kp)
    cond = network.conditioning(feats, network.mean_code()[None])
    x = network.template_vertices[:50]
    posed = (x @ rot.T + t)[None, None].expand(1, 16, 50, 3)
    xc, _ = network.to_canonical(posed, feats.part_frames, cond)
    assert torch.allclose(xc, x[None, None].expand_as(xc), atol=1e-5)


def test_deformed_sdf_gradient_matches_finite_differences(network):
    net = _network_copy(network)
    randomise_deformations(net)
    kp = net.canonical_keypoints[None].double()
    net = net.double()
    feats = net.skeleton(kp)
    cond = net.conditioning(feats, net.mean_code()[None])
    x = net.template_vertices[:4].double()[None, None].expand(1, 16, 4, 3).contiguous()
    sdf, grad, _ = net.deformed_sdf(x, feats.part_frames, cond, create_graph=False)
    eps = 1e-6
    for axis in range(3):
        dx = torch.zeros_like(x)
        dx[..., axis] = eps
        with torch.no_grad():
            up = net.refnet(net.to_canonical(x + dx, feats.part_frames, cond)[0])
            down = net.refnet(net.to_canonical(x - dx, feats.part_frames, cond)[0])
        assert torch.allclose(grad[..., axis], (up - down) / (2 * eps), atol=1e-6)
    assert sdf.shape == (1, 16, 4)


def _network_copy(network: PhritNetwork) -> PhritNetwork:
    copy = PhritNetwork.from_state_dict(dict(SMALL), network.state_dict())
    return copy


def test_from_state_dict_round_trip(network):
    copy = _network_copy(network)
    for (k, a), (_, b) in zip(network.state_dict().items(), copy.state_dict().items(), strict=True):
        assert torch.equal(a, b), k


def test_layer_rigid_skeleton_moves_the_mesh_rigidly(network, layer):
    rot, t = _rotation([1.0, 0.2, -0.4], -1.1), torch.tensor([0.1, 0.0, -0.2])
    kp = (network.canonical_keypoints @ rot.T + t)[None]
    out = layer(kp)
    expected = layer.canonical_vertices @ rot.T + t
    assert out.vertices.shape == (1, layer.num_vertices, 3)
    assert torch.allclose(out.vertices[0], expected, atol=1e-5)
    assert torch.allclose(layer.skinning_weights.sum(1), torch.ones(layer.num_vertices))


def test_layer_is_differentiable_in_keypoints_and_gamma(network):
    net = _network_copy(network)
    randomise_deformations(net)
    layer = HandModel.from_network(net, resolution=24)
    kp = (net.canonical_keypoints + 0.002 * torch.randn(21, 3))[None].requires_grad_(True)
    gamma = (net.mean_code().detach() + 0.1 * torch.randn(128))[None].requires_grad_(True)
    layer(kp, gamma).vertices.square().sum().backward()
    for name, g in (("keypoints", kp.grad), ("gamma", gamma.grad)):
        assert torch.isfinite(g).all(), name
        assert g.abs().max() > 0, name


def test_left_hand_is_the_mirror_of_the_right(network):
    net = _network_copy(network)
    randomise_deformations(net)
    layer = HandModel.from_network(net, resolution=24)
    kp = (net.canonical_keypoints + 0.003 * torch.randn(21, 3))[None]
    right = layer(kp).vertices
    left = layer(mirror_keypoints(kp), is_left=True).vertices
    assert torch.allclose(left, mirror_keypoints(right), atol=1e-6)
    mixed = layer(torch.cat([kp, mirror_keypoints(kp)]), is_left=torch.tensor([False, True]))
    assert torch.allclose(mixed.vertices[1], left[0], atol=1e-6)
    assert torch.equal(mixed.faces[1], layer.faces(is_left=True))
    assert torch.equal(layer.faces(is_left=True)[:, 0], layer.faces()[:, 2])


def test_two_resolutions_give_the_same_surface(network):
    net = _network_copy(network)
    randomise_deformations(net)
    kp = (net.canonical_keypoints + 0.003 * torch.randn(21, 3))[None]
    meshes = []
    for res in (32, 56):
        layer = HandModel.from_network(net, resolution=res)
        meshes.append((layer(kp).vertices[0].detach().numpy(), layer.faces().numpy()))
    spacing = float((net.canonical_bounds[1] - net.canonical_bounds[0]).max()) / 31
    assert meshes[1][0].shape[0] > 2 * meshes[0][0].shape[0]
    assert chamfer_l1(meshes[0], meshes[1], n_samples=5000) < 0.25 * spacing


@pytest.mark.parametrize(
    "bad, match",
    [
        (lambda kp: kp.index_fill(1, torch.tensor([7]), float("nan")), "keypoint"),
        (lambda kp: kp[:, :20], "21"),
    ],
)
def test_bad_keypoints_are_rejected(layer, network, bad, match):
    kp = network.canonical_keypoints[None].clone()
    with pytest.raises(ValueError, match=match):
        layer(bad(kp))


def test_wrong_gamma_shape_is_named(layer, network):
    with pytest.raises(ValueError, match="gamma"):
        layer(network.canonical_keypoints[None], torch.zeros(2, 128))


def test_export_writes_a_readable_mesh(layer, network, tmp_path):
    import trimesh

    v = layer(network.canonical_keypoints[None]).vertices[0]
    path = layer.export(tmp_path / "hand.ply", v)
    mesh = trimesh.load(path, process=False)
    assert mesh.vertices.shape == (layer.num_vertices, 3)
    assert np.allclose(mesh.vertices, v.detach().numpy(), atol=1e-6)
