"""The pose sampler's collision test: segment distances with known answers, digits that pass
through each other resolved (the thumb stops at contact), the world with it, and fingertips
against the palm measured."""

import numpy as np
import pytest
from omegaconf import OmegaConf

from phrit.conventions import PART_FINGER, PART_LEVEL
from phrit.world.collision import DigitCapsules, fingertip_palm_depths, segment_distances
from phrit.world.poses import _draw, sample_local_poses
from phrit.world.template import load_webxr_hand

DEG = np.pi / 180.0


@pytest.fixture(scope="module")
def capsules():
    return DigitCapsules(load_webxr_hand())


def _seg(*points):
    return [np.array([p], dtype=float) for p in points]


@pytest.mark.parametrize(
    ("p1", "q1", "p2", "q2", "expected"),
    [
        ((0, 0, 0), (1, 0, 0), (0, 0, 0.3), (1, 0, 0.3), 0.3),  # parallel, side by side
        ((0, 0, 0), (1, 0, 0), (2, 0, 0.4), (3, 0, 0.4), np.hypot(1, 0.4)),  # parallel, apart
        ((-1, 0, 0), (1, 0, 0), (0, -1, 0.5), (0, 1, 0.5), 0.5),  # skew, crossing over
        ((0, 0, 0), (1, 0, 0), (2, -1, 0.0), (2, 1, 0.0), 1.0),  # a T: end to the middle
        ((0, 0, 0), (1, 0, 0), (0.5, 0.7, 0), (0.5, 0.7, 0), 0.7),  # a point over a segment
        ((0, 0, 0), (0, 0, 0), (3, 4, 0), (3, 4, 0), 5.0),  # two points
        ((0, 0, 0), (1, 1, 1), (0.5, 0.5, 0.5), (2, 0, 0), 0.0),  # meeting
    ],
)
def test_segment_distances_have_their_known_values(p1, q1, p2, q2, expected):
    assert segment_distances(*_seg(p1, q1, p2, q2))[0] == pytest.approx(expected, abs=1e-12)
    # symmetric in the two segments and in each one's direction
    assert segment_distances(*_seg(q2, p2, p1, q1))[0] == pytest.approx(expected, abs=1e-12)


def test_segment_distances_match_dense_sampling():
    rng = np.random.default_rng(3)
    p1, q1, p2, q2 = (rng.normal(size=(60, 3)) for _ in range(4))
    got = segment_distances(p1, q1, p2, q2)
    s = np.linspace(0.0, 1.0, 301)[:, None, None]
    a, b = p1 + s * (q1 - p1), p2 + s * (q2 - p2)  # (301, 60, 3)
    brute = np.linalg.norm(a[:, None] - b[None], axis=-1).min((0, 1))
    assert np.all(got <= brute + 1e-12)  # never above a sampled pair
    assert np.allclose(got, brute, atol=5e-3)


def _fist(thumb_flexion_deg):
    lp = np.zeros((16, 2))
    for part in range(1, 16):
        level = PART_LEVEL[part]
        if PART_FINGER[part] == 0:
            lp[part, 0] = thumb_flexion_deg[level] * DEG
        else:
            lp[part, 0] = (85.0, 100.0, 67.0)[level] * DEG
    return lp


def _finger_fist(flexion_deg):
    """The four fingers flexed by (MCP, PIP, DIP) degrees, the thumb at rest."""
    lp = np.zeros((16, 2))
    for part in range(1, 16):
        if PART_FINGER[part] > 0:
            lp[part, 0] = flexion_deg[PART_LEVEL[part]] * DEG
    return lp


def test_fingertips_enter_the_palm_deeper_the_further_the_fingers_flex():
    fists = [(60, 100, 67), (85, 100, 75), (85, 110, 90), (90, 120, 100)]
    poses = np.stack([np.zeros((16, 2))] + [_finger_fist(f) for f in fists])
    depth = fingertip_palm_depths(load_webxr_hand(), poses)
    assert depth.shape == (5, 5)
    assert np.all(depth[:2] == 0.0)  # at rest, and with the MCPs at 60 deg: short of the palm
    assert np.all(depth[:, 0] == 0.0)  # the thumb, at rest, never
    middle = depth[1:, 2]  # the longest finger reaches the palm first
    assert 0.0 < middle[1] < 0.006  # the sampler's full range: within two pads' contact
    assert np.all(np.diff(middle) > 0.0)  # flexed past it (110 / 120 deg PIPs): deeper
    assert depth[4, 2] > 0.009
    with pytest.raises(ValueError, match="local_poses"):
        fingertip_palm_depths(load_webxr_hand(), np.zeros((16, 2)))


def test_digits_apart_at_rest_and_a_thumb_through_the_fist_stops_at_contact(capsules):
    assert np.all(capsules.radii > 0.005) and np.all(capsules.radii < 0.012)  # a digit's skin
    assert capsules.overlap(np.zeros((1, 16, 2)))[0] < 0.0  # the rest pose: no two touch
    fists = np.stack([_fist((0, 0, 0)), _fist((40, 55, 75))])
    beside, through = capsules.overlap(fists)
    assert 0.0 < beside < 0.006  # a fist, the thumb along the index: shallow contact
    assert through > 0.012  # the thumb flexed through the flexed fingers
    kept, stopped = capsules.resolve(fists, 0.006)
    assert np.array_equal(kept, fists[0])  # within the limit: untouched
    thumb = capsules.thumb_parts
    factor = stopped[thumb, 0] / fists[1][thumb, 0]
    assert np.allclose(factor, factor[0]) and 0.0 < factor[0] < 1.0  # the thumb, scaled back
    others = np.setdiff1d(np.arange(16), thumb)
    assert np.array_equal(stopped[others], fists[1][others])  # the fingers as they were
    # ... to contact, not short of it: within the limit, and past it a bisection step further
    assert capsules.overlap(stopped[None])[0] == pytest.approx(0.006, abs=1e-4)
    further = fists[1].copy()
    further[thumb, 0] *= factor[0] + 2.0**-12
    assert capsules.overlap(further[None])[0] > 0.006


def test_crossing_fingers_are_spread_back(capsules):
    """Two fingers crossing with their spread (the index and middle adducted into each other)
    get their MCP abductions scaled back, not the thumb's flexion."""
    lp = np.zeros((16, 2))
    index_mcp, middle_mcp = capsules.finger_mcp_parts[:2]
    lp[index_mcp, 1], lp[middle_mcp, 1] = -25 * DEG, 25 * DEG
    lp[capsules.thumb_parts, 0] = 20 * DEG
    if capsules.overlap(lp[None])[0] <= 0.006:  # the sign of abduction towards each other
        lp[index_mcp, 1], lp[middle_mcp, 1] = 25 * DEG, -25 * DEG
    assert capsules.overlap(lp[None])[0] > 0.006
    out = capsules.resolve(lp[None], 0.006)[0]
    assert capsules.overlap(out[None])[0] <= 0.006
    assert np.array_equal(out[capsules.thumb_parts], lp[capsules.thumb_parts])
    assert abs(out[index_mcp, 1]) < abs(lp[index_mcp, 1])


def test_the_sampler_with_the_resolution_draws_the_same_stream(capsules):
    plain = sample_local_poses(60, np.random.default_rng(7))
    assert np.array_equal(plain, _draw(60, np.random.default_rng(7), 1.0))
    overlap = capsules.overlap(plain)
    assert np.any(overlap > 0.006)  # the synergy model alone makes digits cross
    resolved = sample_local_poses(60, np.random.default_rng(7), resolve=capsules.resolver(0.006))
    assert np.all(capsules.overlap(resolved) <= 0.006 + 1e-12)
    fine = overlap <= 0.006
    assert np.array_equal(resolved[fine], plain[fine])  # the others as drawn
    assert not np.any(np.all(resolved[~fine] == plain[~fine], axis=(1, 2)))
    # the generator is left where the plain sampler leaves it (nothing is redrawn)
    a, b = np.random.default_rng(7), np.random.default_rng(7)
    sample_local_poses(60, a)
    sample_local_poses(60, b, resolve=capsules.resolver(0.006))
    assert a.random() == b.random()


def test_bad_thresholds_and_shapes_are_named(capsules):
    with pytest.raises(ValueError, match="world.poses.max_overlap"):
        capsules.resolver(0.0)
    with pytest.raises(ValueError, match=r"local_poses: expected \(n, 16, 2\)"):
        capsules.overlap(np.zeros((16, 2)))


def test_the_world_has_the_test_and_no_crossing_digits_and_its_element_row_undoes_it(capsules):
    from phrit.world.audit import _apply
    from phrit.world.generate import generate_world
    from tests.helpers import CONF_DIR, compose_world

    default = OmegaConf.load(f"{CONF_DIR}/world/default.yaml")
    assert default.poses.max_overlap == pytest.approx(2 * default.tissue.contact_cap)  # 6 mm
    cfg = compose_world("/tmp/unused")
    assert _apply(cfg, list(default.audit.elements.collision_free)).poses.max_overlap is None
    world = generate_world(cfg)
    image_sets = generate_world(cfg, part="image_sets")
    frames = [f for seqs in world.sequences.values() for seq in seqs for f in seq]
    freihand = [s for v in image_sets.freihand.values() for s in v]
    samples = world.train + world.test + frames + freihand
    assert len(frames) > 0 and len(samples) > len(frames) + len(world.train + world.test)
    poses = np.stack([s.local_pose for s in samples])
    assert np.all(capsules.overlap(poses) <= 0.006 + 1e-12)
