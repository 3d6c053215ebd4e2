"""The true hands' fine detail: nail plates with their folds, dorsal knuckle wrinkles that
smooth out with flexion (phrit.world.true_hand; off in the frozen world, a candidate)."""

import dataclasses

import numpy as np
import pytest

from phrit.conventions import NUM_PARTS, PART_FINGER, PART_LEVEL
from phrit.world.poses import DEG
from phrit.world.template import load_webxr_hand
from phrit.world.true_hand import IdentityRanges, TrueHandModel, sample_identities


@pytest.fixture(scope="module")
def models():
    """(with the fine detail, without it) on Loop x2 (the fold is narrower than Loop x1 edges)."""
    on = TrueHandModel(load_webxr_hand(), refine_iterations=2)
    plain = dataclasses.replace(on.tissue, nail_height=0.0, nail_fold_depth=0.0, wrinkle_depth=0.0)
    return on, TrueHandModel(on.template, refine_iterations=2, tissue=plain)


@pytest.fixture(scope="module")
def subject():
    return sample_identities(1, np.random.default_rng(4), IdentityRanges())[0]


def test_the_nail_plate_stands_its_thickness_above_the_distal_dorsal_skin(models, subject):
    on, off = models
    v_on, kp_on = on.shape(subject)
    v_off, kp_off = off.shape(subject)
    np.testing.assert_array_equal(kp_on, kp_off)  # the detail does not move the skeleton
    wrist = on.template.keypoints[0]  # shape() scales the subject about it last

    def unscaled(x):
        return (x - wrist) / subject.scale + wrist

    plate, fold, wrinkle = on.detail_profiles(unscaled(v_off), unscaled(kp_off), subject.nail)
    top = (plate > 0.999) & (fold < 1e-6) & (wrinkle.max(1) < 1e-6)
    assert top.sum() > 50
    moved = (v_on - v_off)[top]
    normals = on.vertex_normals(unscaled(v_off))[top]
    outward = np.einsum("nc,nc->n", moved, normals) / subject.scale
    np.testing.assert_allclose(outward, on.tissue.nail_height, rtol=1e-3)
    # on the distal segments' dorsal side only
    part = on.weights[top].argmax(1)
    assert set(PART_LEVEL[part]) == {2}
    assert set(PART_FINGER[part]) == {0, 1, 2, 3, 4}
    dorsal = on.template.part_rotations[part][:, :, 1]
    assert (np.einsum("nc,nc->n", normals, dorsal) > 0.3).all()
    # the folds are grooves just outside the plate
    groove = (fold > 0.99) & (plate < 1e-6)
    assert groove.sum() > 10
    n_groove = on.vertex_normals(unscaled(v_off))[groove]
    inward = -np.einsum("nc,nc->n", (v_on - v_off)[groove], n_groove)
    assert (inward > 0.5 * on.tissue.nail_fold_depth * subject.scale).all()


def test_a_bigger_subject_nail_covers_more_of_the_segment(models, subject):
    on, _ = models
    v, kp = on.shape(subject)
    small = on.detail_profiles(v, kp, 0.9)[0].sum()
    big = on.detail_profiles(v, kp, 1.1)[0].sum()
    assert big > 1.15 * small
    assert 0.9 <= subject.nail <= 1.1


def test_dorsal_wrinkles_are_filled_in_by_flexion(models, subject):
    on, off = models
    v, kp = on.shape(subject)
    wrinkle = on.detail_profiles(v, kp)[2]
    assert (wrinkle[:, PART_LEVEL == 0] == 0).all()  # none over the MCP joints
    # folds over every PIP / DIP (thumb MCP / IP) joint; Loop x2's 1.6 mm edges sample the
    # 0.6 mm folds coarsely (at worst exp(-(0.8 / 0.6)^2) = 0.17 of their depth)
    assert (wrinkle[:, PART_LEVEL >= 1].max(0) > 0.15).all()
    rest_fill = on.wrinkle_fill(v, kp, np.zeros((NUM_PARTS, 2)))
    np.testing.assert_array_equal(rest_fill, 0.0)  # at rest the wrinkles are all there
    lp = np.zeros((NUM_PARTS, 2))
    lp[1:, 0] = 90 * DEG
    full = np.einsum("nc,nc->n", on.wrinkle_fill(v, kp, lp), on.vertex_normals(v))
    np.testing.assert_allclose(full, on.tissue.wrinkle_depth * wrinkle.max(1), atol=1e-12)
    lp[1:, 0] = 45 * DEG
    half = np.einsum("nc,nc->n", on.wrinkle_fill(v, kp, lp), on.vertex_normals(v))
    np.testing.assert_allclose(half, 0.5 * full, atol=1e-12)
    # only flexion fills them: the posed hands differ from the plain model's by the wrinkles
    # left at 45 degrees (and the nails), not by the skeleton
    _, pk_on, _ = on.pose(v, kp, lp, np.zeros(3), np.zeros(3))
    v_plain, kp_plain = off.shape(subject)
    _, pk_off, _ = off.pose(v_plain, kp_plain, lp, np.zeros(3), np.zeros(3))
    np.testing.assert_allclose(pk_on, pk_off, atol=1e-12)


def test_the_frozen_world_has_no_fine_detail():
    from phrit.world.true_hand import SoftTissue
    from tests.helpers import compose_world

    cfg = compose_world("/tmp/unused")
    tissue = SoftTissue(**cfg.tissue)
    assert not TrueHandModel(load_webxr_hand(), refine_iterations=0, tissue=tissue).has_fine_detail
    # and its candidate row switches all three on, on the finer refinement
    on = dict(item.split("=") for item in cfg.audit.candidates.fine_detail)
    assert int(on["refine_iterations"]) == 3
    assert all(
        float(on[f"tissue.{k}"]) > 0 for k in ("nail_height", "nail_fold_depth", "wrinkle_depth")
    )
