"""The FreiHAND samples' generation helpers: left hands (mirror, share) and the coarser true
hands of the image sets (refinement, correspondence)."""

import numpy as np
import pytest
import torch

from phrit.mano import ManoLayer
from phrit.world.generate import (
    HandSample,
    coarse_correspondence,
    image_hand_model,
    left_sample,
    mirror_sample,
)
from phrit.world.model_template import decimated_template
from phrit.world.template import load_webxr_hand
from phrit.world.true_hand import TrueHandModel
from tests.helpers import make_model


def test_left_share_is_exact_and_evenly_spread():
    assert [left_sample(i, 0.5) for i in range(6)] == [False, True] * 3
    assert not any(left_sample(i, 0.0) for i in range(50))
    assert all(left_sample(i, 1.0) for i in range(50))
    picks = np.array([left_sample(i, 0.3) for i in range(100)])
    assert picks.sum() == 30 and np.diff(np.flatnonzero(picks)).max() <= 4


def test_mirrored_sample_is_what_the_left_layer_gives():
    """mirror_sample's registration, evaluated by ManoLayer(is_left=True), is the mirrored
    right-hand registration; keypoints and vertices are mirrored x -> -x."""
    layer = ManoLayer(make_model(), flat_hand_mean=True, dtype=torch.float64)
    rng = np.random.default_rng(0)
    pose, betas, trans = rng.normal(0, 0.3, 48), rng.normal(0, 1, 10), np.array([0.02, -0.01, 0.6])
    out = layer(
        pose=torch.tensor(pose[None]),
        betas=torch.tensor(betas[None]),
        transl=torch.tensor(trans[None]),
    )
    v, j = out.vertices[0].numpy(), out.joints[0].numpy()
    kp = rng.normal(size=(21, 3))
    reg = {"pose": pose, "betas": betas, "trans": trans, "v": v, "J_transformed": j}
    s = HandSample(0, 0, v.copy(), kp, pose.copy(), trans.copy(), dict(reg))
    mirror_sample(s)
    m = np.array([-1.0, 1.0, 1.0])
    assert s.is_left
    np.testing.assert_array_equal(s.keypoints, kp * m)
    np.testing.assert_array_equal(s.vertices, v * m)
    np.testing.assert_array_equal(s.registration["betas"], betas)
    left = layer(
        pose=torch.tensor(s.registration["pose"][None]),
        betas=torch.tensor(betas[None]),
        transl=torch.tensor(s.registration["trans"][None]),
        is_left=True,
    )
    np.testing.assert_allclose(left.vertices[0].numpy(), s.registration["v"], atol=1e-12)
    np.testing.assert_allclose(left.vertices[0].numpy(), v * m, atol=1e-12)
    np.testing.assert_allclose(left.joints[0].numpy(), s.registration["J_transformed"], atol=1e-12)


def test_coarse_correspondence_is_exact_on_the_refined_rest_template():
    """The model template's points on a Loop x1 hand, carried up to Loop x2, are the points
    on the Loop x2 hand (exactly, for the rest template, which refines linearly)."""
    fine = TrueHandModel(load_webxr_hand(), refine_iterations=2)
    coarse = image_hand_model(fine, 1)
    assert len(coarse.rest_vertices) == 4630 and image_hand_model(fine, 2) is fine
    mt = decimated_template(
        fine.template.vertices,
        fine.template.faces,
        fine.rest_vertices,
        fine.faces,
        fine.weights,
        400,
    )
    C = coarse_correspondence(mt, fine, coarse)
    assert C.shape == (len(mt.vertices), 4630)
    np.testing.assert_allclose(
        C @ coarse.rest_vertices, mt.correspondence @ fine.rest_vertices, atol=1e-12
    )
    with pytest.raises(ValueError, match=r"expected 0\.\.2 \(world.refine_iterations\), got 3"):
        image_hand_model(fine, 3)
