"""Keypoint inputs: an explicit ``null`` is not an absent entry, and hands far from the origin
are reconstructed as accurately as at it (the layer is translation-equivariant)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from phrit.cli.infer import read_keypoints
from phrit.formats.mano_model import load_mano_model
from phrit.layer.model import HandModel, PhritNetwork, template_keypoints
from tests.helpers import SMALL, posed_hands, randomise_deformations

OFFSET_M = 1000.0  # 1 km
TOLERANCE_M = 1e-5  # 0.01 mm
# A float32 vertex near 1 km is stored to within half its spacing there (2**-14 m): ~0.03 mm.
F32_ROUNDING_AT_1KM_M = 0.5 * float(np.spacing(np.float32(OFFSET_M)))


# --- "is_left": null -----------------------------------------------------------------------------
@pytest.mark.parametrize("key", ["is_left", "gamma"])
def test_an_explicit_null_is_an_error_naming_the_file_and_key(tmp_path, key):
    kp = np.random.default_rng(0).normal(size=(21, 3)).tolist()
    path = tmp_path / "hands.json"
    path.write_text(json.dumps({"keypoints": kp, key: None}))
    with pytest.raises(ValueError, match=rf"hands\.json: {key}: .*null"):
        read_keypoints(path)
    path.write_text(json.dumps({"keypoints": kp}))  # absent: the default
    out = read_keypoints(path)
    assert out[key] is None and out["keypoints"].shape == (1, 21, 3)


# --- far from the origin -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def layer(tiny_world) -> HandModel:
    torch.manual_seed(0)
    m = load_mano_model(tiny_world / "mano" / "MANO_RIGHT.pkl")
    kp = template_keypoints(m.v_template, m.J_regressor, m.tip_vertex_ids)
    net = PhritNetwork(m.v_template, m.f, m.weights, kp, num_identities=3, **SMALL)
    randomise_deformations(net)
    return HandModel.from_network(net, resolution=24)


def _max_error(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a.double() - b.double()).abs().max())


@pytest.mark.parametrize("exact", [False, True])
def test_float64_keypoints_1km_away_give_the_mesh_at_the_origin(layer, exact):
    kp = posed_hands(layer.network, n=2).double()  # near the origin
    is_left = torch.tensor([False, True])
    kp[1] = kp[1] * torch.tensor([-1.0, 1.0, 1.0], dtype=torch.float64)  # a left hand
    offset = torch.tensor([OFFSET_M, -0.3 * OFFSET_M, 0.6 * OFFSET_M], dtype=torch.float64)
    with torch.no_grad():
        near = layer(kp, is_left=is_left, exact=exact).vertices
        far = layer(kp + offset, is_left=is_left, exact=exact).vertices
    assert far.dtype == layer.dtype
    err = _max_error(far.double() - offset, near)
    assert err <= TOLERANCE_M + F32_ROUNDING_AT_1KM_M, f"{err * 1e3:.4f} mm"


def test_float32_keypoints_1km_away_lose_only_their_own_rounding(layer):
    """The sweep's case: the input itself is rounded to float32 at 1 km; the mesh is that of
    the rounded keypoints, stored to float32 (nothing lost inside the layer)."""
    kp = posed_hands(layer.network, n=1).double()
    far32 = (kp + OFFSET_M).float()
    rounded_near = far32.double() - OFFSET_M  # exactly the keypoints the layer was given
    with torch.no_grad():
        far = layer(far32).vertices
        near = layer(rounded_near).vertices
    err = _max_error(far.double() - OFFSET_M, near)
    assert err <= TOLERANCE_M + F32_ROUNDING_AT_1KM_M, f"{err * 1e3:.4f} mm"


def test_recentring_keeps_the_gradient(layer):
    kp = posed_hands(layer.network, n=1).double() + OFFSET_M
    kp.requires_grad_(True)
    layer(kp).vertices.sum().backward()
    # The vertices move with a translation of the keypoints: the gradient of their sum with
    # respect to the summed x of all keypoints is the number of vertices.
    assert kp.grad is not None and kp.grad.dtype == torch.float64
    total = kp.grad[0, :, 0].sum().item()
    assert total == pytest.approx(layer.num_vertices, rel=1e-3)
