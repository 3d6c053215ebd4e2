"""The PHRIT network wiring and the inference layer (phrit.layer.model)."""

from __future__ import annotations

import json
import re
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from phrit.benchmarks.metrics import chamfer_l1
from phrit.conventions import MANO21_TO_OPENPOSE
from phrit.formats.mano_model import load_mano_model
from phrit.layer.model import HandModel, PhritNetwork, template_keypoints
from phrit.layer.skeleton import (
    HandInputWarning,
    mirror_keypoints,
    sanity_check_hands,
    skeleton_features,
)
from tests.helpers import SMALL, randomise_deformations, small_network, torch_rotation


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
    rot, t = torch_rotation([0.3, -1.0, 0.5], 0.9), torch.tensor([0.05, -0.02, 0.3])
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
    rot, t = torch_rotation([1.0, 0.2, -0.4], -1.1), torch.tensor([0.1, 0.0, -0.2])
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

    v = layer(network.canonical_keypoints[None]).vertices[0]
    path = layer.export(tmp_path / "hand.ply", v)
    mesh = trimesh.load(path, process=False)
    assert mesh.vertices.shape == (layer.num_vertices, 3)
    assert np.allclose(mesh.vertices, v.detach().numpy(), atol=1e-6)


@pytest.fixture(scope="module")
def checkpoint(trained_run) -> Path:
    return Path(trained_run["log_dir"]) / "checkpoints" / "last.ckpt"


def test_from_checkpoint_caches_the_canonical_mesh(checkpoint):
    layer = HandModel.from_checkpoint(checkpoint, resolution=24)
    cache = checkpoint.with_name("last.canonical-r24.npz")
    assert cache.is_file()
    again = HandModel.from_checkpoint(checkpoint, resolution=24)
    assert torch.equal(layer.canonical_vertices, again.canonical_vertices)
    kp = layer.network.canonical_keypoints[None]
    assert torch.allclose(layer(kp).vertices, again(kp).vertices)


def test_the_refnet_grid_is_kept_in_the_mesh_cache(checkpoint, tmp_path):
    """HandModel.sdf's RefNet grid is added to the canonical-mesh cache when first built and
    read from it by a later layer, never for RefNet weights other than the checkpoint's."""
    ckpt = tmp_path / "last.ckpt"
    shutil.copy(checkpoint, ckpt)
    layer = HandModel.from_checkpoint(ckpt, resolution=24)
    cache = tmp_path / "last.canonical-r24.npz"
    with np.load(cache) as data:
        assert "refnet_grid" not in data.files
    grid = layer._refnet_grid()
    r = layer.SDF_GRID
    assert grid.shape == (1, 1, r, r, r)
    with np.load(cache) as data:
        assert np.array_equal(data["refnet_grid"], grid[0, 0].numpy())
        assert "vertices" in data.files and "faces" in data.files

    again = HandModel.from_checkpoint(ckpt, resolution=24)

    def refnet_called(*args, **kwargs):
        raise AssertionError("the grid was rebuilt instead of read")

    again.network.refnet.forward = refnet_called
    assert torch.equal(again._refnet_grid(), grid)

    moved = HandModel.from_checkpoint(ckpt, resolution=24)
    with torch.no_grad():
        moved.network.refnet.linears[-1].bias += 0.01 / moved.network.refnet.scale
    rebuilt = moved._refnet_grid()
    assert (rebuilt - grid).abs().max() > 5e-3  # its own weights', not the file's
    with np.load(cache) as data:  # and the file keeps the checkpoint's
        assert np.array_equal(data["refnet_grid"], grid[0, 0].numpy())


def test_frozen_takes_the_gradients_off_the_weights_and_gives_them_back(layer):
    params = list(layer.network.parameters())
    params[0].requires_grad_(False)  # a flag of its own, kept as it was
    before = [p.requires_grad for p in params]
    assert any(before) and not all(before)
    with pytest.raises(RuntimeError, match="inside"):
        with layer.frozen():
            assert not any(p.requires_grad for p in params)
            raise RuntimeError("inside")
    assert [p.requires_grad for p in params] == before
    params[0].requires_grad_(True)


def test_from_checkpoint_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.ckpt"):
        HandModel.from_checkpoint(tmp_path / "nope.ckpt")
    bogus = tmp_path / "bogus.ckpt"
    torch.save({"state_dict": {}}, bogus)
    with pytest.raises(ValueError, match="bogus.ckpt"):
        HandModel.from_checkpoint(bogus)


# --- Hand-layer inputs that used to be silently wrong (issue 11, items 3 and 8). -----------------
# left/right flags, units, chirality, dtypes, shape codes
#: Inputs that are not left/right flags (strings, None, floats, ints other than 0/1, nesting).
NOT_FLAGS = ["false", "true", None, 0.5, 2, -1, [1.0, 0.0], ["no", "yes"], [[True], [False]]]


@pytest.fixture(scope="module")
def deformed_network(tiny_world) -> PhritNetwork:
    torch.manual_seed(0)
    m = load_mano_model(tiny_world / "mano" / "MANO_RIGHT.pkl")
    kp = template_keypoints(m.v_template, m.J_regressor, m.tip_vertex_ids)
    net = PhritNetwork(m.v_template, m.f, m.weights, kp, num_identities=3, **SMALL)
    g = torch.Generator().manual_seed(0)  # non-identity DeformNets, so left != right matters
    with torch.no_grad():
        for deform in (net.deform, net.inv_deform):
            for stage in deform.stages:
                stage.weights[-1].copy_(0.05 * torch.randn(stage.weights[-1].shape, generator=g))
    return net


@pytest.fixture(scope="module")
def deformed_layer(deformed_network) -> HandModel:
    return HandModel.from_network(deformed_network, resolution=24)


@pytest.fixture(scope="module")
def posed(tiny_world) -> torch.Tensor:
    """The world's true right-hand keypoints (posed, globally rotated), (B, 21, 3)."""
    data = json.loads((tiny_world / "truth" / "train_keypoints.json").read_text())
    return torch.as_tensor(np.stack(list(data.values())), dtype=torch.float32)


def _kp(network, n: int = 1) -> torch.Tensor:
    return network.canonical_keypoints[None].repeat(n, 1, 1)


# --- item 3: is_left ------------------------------------------------------------------------
@pytest.mark.parametrize(
    "flags", [[False, True], (False, True), np.array([False, True]), [0, 1], np.array([0, 1])]
)
def test_per_hand_flags_in_any_container_mirror_only_the_flagged_hand(
    deformed_layer, deformed_network, flags
):
    kp = torch.cat([_kp(deformed_network), mirror_keypoints(_kp(deformed_network))])
    want = deformed_layer(kp, is_left=torch.tensor([False, True]))
    got = deformed_layer(kp, is_left=flags)
    assert torch.equal(got.vertices, want.vertices)
    assert torch.equal(got.faces, want.faces)
    # the right hand is not mirrored (a list used to be truthy: every hand mirrored)
    assert torch.allclose(got.vertices[0], deformed_layer(_kp(deformed_network)).vertices[0])


@pytest.mark.parametrize("flags", NOT_FLAGS, ids=repr)
def test_hand_layer_rejects_non_boolean_flags(deformed_layer, deformed_network, flags):
    with pytest.raises(ValueError, match="is_left"):
        deformed_layer(_kp(deformed_network, 2), is_left=flags)


@pytest.mark.parametrize("flags", [[True], [True, False, True], torch.ones(2, 1, dtype=bool)])
def test_hand_layer_rejects_flags_of_the_wrong_length(deformed_layer, deformed_network, flags):
    with pytest.raises(ValueError, match=r"is_left: expected a bool or a \(2,\)"):
        deformed_layer(_kp(deformed_network, 2), is_left=flags)


@pytest.mark.parametrize("flags", NOT_FLAGS, ids=repr)
def test_skeleton_features_rejects_non_boolean_flags(deformed_network, flags):
    with pytest.raises(ValueError, match="is_left"):
        skeleton_features(_kp(deformed_network, 2), is_left=flags)


def test_skeleton_features_takes_a_list_per_hand(deformed_network):
    kp = _kp(deformed_network, 2)
    feats = skeleton_features(kp, is_left=[True, False])
    assert torch.allclose(feats.keypoints[0], mirror_keypoints(kp[0]))
    assert torch.allclose(feats.keypoints[1], kp[1])


# --- item 8: units, chirality, keypoint order -----------------------------------------------
@pytest.mark.parametrize(
    "scale, unit", [(1000.0, "millimetres"), (100.0, "centimetres"), (10.0, "not the size")]
)
def test_keypoints_in_other_units_are_named(deformed_layer, deformed_network, scale, unit):
    with pytest.raises(ValueError, match=f"keypoints: sample 0: .*{unit}"):
        deformed_layer(_kp(deformed_network) * scale)


def test_unit_error_names_the_sample(deformed_layer, deformed_network):
    kp = _kp(deformed_network, 3)
    kp[2] *= 1000.0
    with pytest.raises(ValueError, match=r"sample 2: .*millimetres.*0\.001"):
        deformed_layer(kp)


def test_right_hands_give_no_warning(deformed_layer, deformed_network, posed):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        deformed_layer(_kp(deformed_network))
        deformed_layer(posed)
        deformed_layer(mirror_keypoints(posed), is_left=True)
        sanity_check_hands(posed * 0.6)  # a child's hand is still a hand in metres


def test_left_hand_passed_as_right_is_named(deformed_layer, deformed_network, posed):
    with pytest.warns(HandInputWarning, match="looks like a left hand; pass is_left=True"):
        deformed_layer(mirror_keypoints(_kp(deformed_network)))
    with pytest.warns(HandInputWarning, match=r"sample 1 .*looks like a left hand"):
        deformed_layer(torch.stack([posed[0], mirror_keypoints(posed[1])]))


def test_right_hand_passed_as_left_is_named(deformed_layer, posed):
    with pytest.warns(HandInputWarning, match="looks like a right hand; pass is_left=False"):
        deformed_layer(posed[:1], is_left=True)


def test_mano_joint_order_is_named(posed):
    mano21 = posed[:, np.argsort(MANO21_TO_OPENPOSE)]
    with pytest.warns(HandInputWarning, match="OpenPose order"):
        sanity_check_hands(mano21)


def test_checks_can_be_turned_off(deformed_layer, deformed_network):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        deformed_layer(mirror_keypoints(_kp(deformed_network)), sanity_checks=False)


# --- item 8: dtypes and shape codes ---------------------------------------------------------
@pytest.mark.parametrize("dtype, atol", [(torch.float64, 1e-6), (torch.float16, 2e-3)])
def test_keypoints_of_other_float_dtypes_are_cast(deformed_layer, deformed_network, dtype, atol):
    kp = _kp(deformed_network)
    want = deformed_layer(kp).vertices
    got = deformed_layer(kp.to(dtype))
    assert got.vertices.dtype == torch.float32  # the network's dtype (documented)
    assert torch.allclose(got.vertices, want, atol=atol)


def test_float64_keypoints_keep_their_gradient(deformed_layer, deformed_network):
    kp = _kp(deformed_network).double().requires_grad_(True)
    deformed_layer(kp).vertices.sum().backward()
    assert kp.grad is not None and kp.grad.dtype == torch.float64
    assert torch.isfinite(kp.grad).all() and kp.grad.abs().max() > 0


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_non_finite_gamma_is_rejected(deformed_layer, deformed_network, value):
    gamma = torch.zeros(2, 128)
    gamma[1, 5] = value
    with pytest.raises(ValueError, match=r"gamma: sample 1 .*NaN"):
        deformed_layer(_kp(deformed_network, 2), gamma)


@pytest.mark.parametrize("shape", [(1, 64), (1, 256), (128,), (2, 128), (1, 128, 1)])
def test_gamma_of_the_wrong_shape_names_expected_and_got(deformed_layer, deformed_network, shape):
    want = re.escape(f"gamma: expected shape (1, 128), got {shape}")
    with pytest.raises(ValueError, match=want):
        deformed_layer(_kp(deformed_network), torch.zeros(shape))


def test_float64_gamma_is_cast(deformed_layer, deformed_network):
    gamma = 0.01 * torch.randn(1, 128)
    want = deformed_layer(_kp(deformed_network), gamma).vertices
    assert torch.allclose(
        deformed_layer(_kp(deformed_network), gamma.double()).vertices, want, atol=1e-6
    )
