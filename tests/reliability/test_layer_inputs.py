"""Hand-layer inputs that used to be silently wrong: left/right flags, units, chirality, dtypes,
shape codes (issue 11, items 3 and 8)."""

from __future__ import annotations

import json
import re
import warnings

import numpy as np
import pytest
import torch

from phrit.conventions import MANO21_TO_OPENPOSE
from phrit.formats.mano_model import load_mano_model
from phrit.mano import ManoLayer
from phrit.model import HandModel, PhritNetwork, template_keypoints
from phrit.skeleton import (
    HandInputWarning,
    mirror_keypoints,
    parse_is_left,
    sanity_check_hands,
    skeleton_features,
)

SMALL = dict(
    refnet=dict(hidden=32, layers=3, skip_in=[2], sphere_radius=0.03),
    deformnet=dict(hidden=16, stages=2),
    bone_encoder=dict(hidden=16),
)

#: Inputs that are not left/right flags (strings, None, floats, ints other than 0/1, nesting).
NOT_FLAGS = ["false", "true", None, 0.5, 2, -1, [1.0, 0.0], ["no", "yes"], [[True], [False]]]


@pytest.fixture(scope="module")
def network(tiny_world) -> PhritNetwork:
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
def layer(network) -> HandModel:
    return HandModel.from_network(network, resolution=24)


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
def test_per_hand_flags_in_any_container_mirror_only_the_flagged_hand(layer, network, flags):
    kp = torch.cat([_kp(network), mirror_keypoints(_kp(network))])
    want = layer(kp, is_left=torch.tensor([False, True]))
    got = layer(kp, is_left=flags)
    assert torch.equal(got.vertices, want.vertices)
    assert torch.equal(got.faces, want.faces)
    # the right hand is not mirrored (a list used to be truthy: every hand mirrored)
    assert torch.allclose(got.vertices[0], layer(_kp(network)).vertices[0])


@pytest.mark.parametrize("flags", NOT_FLAGS, ids=repr)
def test_hand_layer_rejects_non_boolean_flags(layer, network, flags):
    with pytest.raises(ValueError, match="is_left"):
        layer(_kp(network, 2), is_left=flags)


@pytest.mark.parametrize("flags", [[True], [True, False, True], torch.ones(2, 1, dtype=bool)])
def test_hand_layer_rejects_flags_of_the_wrong_length(layer, network, flags):
    with pytest.raises(ValueError, match=r"is_left: expected a bool or a \(2,\)"):
        layer(_kp(network, 2), is_left=flags)


@pytest.mark.parametrize("flags", NOT_FLAGS, ids=repr)
def test_skeleton_features_rejects_non_boolean_flags(network, flags):
    with pytest.raises(ValueError, match="is_left"):
        skeleton_features(_kp(network, 2), is_left=flags)


def test_skeleton_features_takes_a_list_per_hand(network):
    kp = _kp(network, 2)
    feats = skeleton_features(kp, is_left=[True, False])
    assert torch.allclose(feats.keypoints[0], mirror_keypoints(kp[0]))
    assert torch.allclose(feats.keypoints[1], kp[1])


def test_mano_layer_flags(tiny_world):
    mano = ManoLayer(tiny_world / "mano" / "MANO_RIGHT.pkl")
    transl = torch.zeros(2, 3)
    want = mano(transl=transl, is_left=torch.tensor([False, True])).vertices
    assert torch.equal(mano(transl=transl, is_left=[0, 1]).vertices, want)
    for bad in ("false", None, 2, [True]):
        with pytest.raises(ValueError, match="is_left"):
            mano(transl=transl, is_left=bad)


def test_parse_is_left_keeps_scalars_scalar():
    assert parse_is_left(True, 3) is True
    assert parse_is_left(np.bool_(False), 3) is False
    assert parse_is_left(torch.tensor(True), 3) is True
    flags = parse_is_left([True, False, True], 3)
    assert flags.dtype == torch.bool and flags.tolist() == [True, False, True]


# --- item 8: units, chirality, keypoint order -----------------------------------------------
@pytest.mark.parametrize(
    "scale, unit", [(1000.0, "millimetres"), (100.0, "centimetres"), (10.0, "not the size")]
)
def test_keypoints_in_other_units_are_named(layer, network, scale, unit):
    with pytest.raises(ValueError, match=f"keypoints: sample 0: .*{unit}"):
        layer(_kp(network) * scale)


def test_unit_error_names_the_sample(layer, network):
    kp = _kp(network, 3)
    kp[2] *= 1000.0
    with pytest.raises(ValueError, match=r"sample 2: .*millimetres.*0\.001"):
        layer(kp)


def test_right_hands_give_no_warning(layer, network, posed):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        layer(_kp(network))
        layer(posed)
        layer(mirror_keypoints(posed), is_left=True)
        sanity_check_hands(posed * 0.6)  # a child's hand is still a hand in metres


def test_left_hand_passed_as_right_is_named(layer, network, posed):
    with pytest.warns(HandInputWarning, match="looks like a left hand; pass is_left=True"):
        layer(mirror_keypoints(_kp(network)))
    with pytest.warns(HandInputWarning, match=r"sample 1 .*looks like a left hand"):
        layer(torch.stack([posed[0], mirror_keypoints(posed[1])]))


def test_right_hand_passed_as_left_is_named(layer, posed):
    with pytest.warns(HandInputWarning, match="looks like a right hand; pass is_left=False"):
        layer(posed[:1], is_left=True)


def test_mano_joint_order_is_named(posed):
    mano21 = posed[:, np.argsort(MANO21_TO_OPENPOSE)]
    with pytest.warns(HandInputWarning, match="OpenPose order"):
        sanity_check_hands(mano21)


def test_checks_can_be_turned_off(layer, network):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        layer(mirror_keypoints(_kp(network)), sanity_checks=False)


# --- item 8: dtypes and shape codes ---------------------------------------------------------
@pytest.mark.parametrize("dtype, atol", [(torch.float64, 1e-6), (torch.float16, 2e-3)])
def test_keypoints_of_other_float_dtypes_are_cast(layer, network, dtype, atol):
    kp = _kp(network)
    want = layer(kp).vertices
    got = layer(kp.to(dtype))
    assert got.vertices.dtype == torch.float32  # the network's dtype (documented)
    assert torch.allclose(got.vertices, want, atol=atol)


def test_float64_keypoints_keep_their_gradient(layer, network):
    kp = _kp(network).double().requires_grad_(True)
    layer(kp).vertices.sum().backward()
    assert kp.grad is not None and kp.grad.dtype == torch.float64
    assert torch.isfinite(kp.grad).all() and kp.grad.abs().max() > 0


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_non_finite_gamma_is_rejected(layer, network, value):
    gamma = torch.zeros(2, 128)
    gamma[1, 5] = value
    with pytest.raises(ValueError, match=r"gamma: sample 1 .*NaN"):
        layer(_kp(network, 2), gamma)


@pytest.mark.parametrize("shape", [(1, 64), (1, 256), (128,), (2, 128), (1, 128, 1)])
def test_gamma_of_the_wrong_shape_names_expected_and_got(layer, network, shape):
    want = re.escape(f"gamma: expected shape (1, 128), got {shape}")
    with pytest.raises(ValueError, match=want):
        layer(_kp(network), torch.zeros(shape))


def test_float64_gamma_is_cast(layer, network):
    gamma = 0.01 * torch.randn(1, 128)
    want = layer(_kp(network), gamma).vertices
    assert torch.allclose(layer(_kp(network), gamma.double()).vertices, want, atol=1e-6)
