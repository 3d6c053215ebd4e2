"""Skin maps and tones, lights, the forearm, backgrounds and occluders."""

import numpy as np
import pytest

from phrit.imaging.appearance import (
    DISTAL_PARTS,
    forearm_mesh,
    kelvin_to_rgb,
    sample_lighting,
    sample_skin_tone,
    skin_colors,
    skin_maps,
    tone_at,
)
from phrit.imaging.backgrounds import (
    BACKGROUND_KINDS,
    Backgrounds,
    add_occluders,
    camera_effects,
    skimage_photos,
)


@pytest.fixture(scope="module")
def true_model():
    from phrit.world.template import load_webxr_hand
    from phrit.world.true_hand import TrueHandModel

    return TrueHandModel(load_webxr_hand(), refine_iterations=1)


@pytest.fixture(scope="module")
def maps(true_model):
    return skin_maps(true_model)


def luminance(rgb):
    return rgb @ np.array([0.2126, 0.7152, 0.0722])


def test_maps_put_nails_on_the_backs_of_the_fingertips(true_model, maps):
    w = true_model.weights
    nails = maps.nail > 0.5
    assert 50 < nails.sum() < 0.05 * len(w)
    assert (w[nails][:, list(DISTAL_PARTS)].sum(1) > 0.4).all()
    assert (maps.palmar[nails] < 0.2).all()  # dorsal side
    assert (maps.nail_edge <= maps.nail + 1e-12).all()
    assert 0.3 < (maps.palmar > 0.5).mean() < 0.6  # about half the hand faces palmwards
    creased = maps.crease > 0.3
    assert creased.any() and (maps.palmar[creased] > 0.2).mean() > 0.9  # creases are palmar


def test_tones_span_light_to_dark_and_palms_are_lighter(maps):
    assert luminance(tone_at(0.0)) / luminance(tone_at(1.0)) > 3.0
    rng = np.random.default_rng(0)
    tones = [sample_skin_tone(rng) for _ in range(200)]
    lum = np.array([luminance(t.base) for t in tones])
    assert lum.min() < 0.3 and lum.max() > 0.7
    dark = min(tones, key=lambda t: luminance(t.base))
    col = skin_colors(maps, dark, np.random.default_rng(1))
    palm, back = maps.palmar > 0.8, maps.palmar < 0.05
    clean = (maps.crease < 0.05) & (maps.nail < 0.05) & (maps.knuckle < 0.05)
    assert luminance(col[palm & clean]).mean() > 1.2 * luminance(col[back & clean]).mean()
    assert luminance(col[maps.nail > 0.9]).mean() > luminance(col[back & clean]).mean()
    creased = (maps.crease > 0.8) & palm
    assert luminance(col[creased]).mean() < luminance(col[palm & clean]).mean()
    # low-frequency variation: not one flat colour
    assert np.std(luminance(col[back & clean])) > 0.005


def test_colour_temperatures_and_lights():
    warm, white, cool = kelvin_to_rgb(2700), kelvin_to_rgb(6600), kelvin_to_rgb(9000)
    assert warm[0] == 1 and warm[2] < 0.6
    assert np.all(white > 0.95)
    assert cool[2] == 1 and cool[0] < 0.95
    counts = set()
    for s in range(60):
        light = sample_lighting(np.random.default_rng(s))
        d, c = light.arrays()
        counts.add(len(d))
        assert np.isfinite(d).all() and (c >= 0).all() and light.specular > 0
    assert counts == {1, 2, 3}


def test_forearm_continues_the_wrist(true_model):
    v, kp = true_model.rest_vertices, true_model.template.keypoints
    av, af, dist = forearm_mesh(v, kp, length=0.25)
    axis = (kp[0] - kp[9]) / np.linalg.norm(kp[0] - kp[9])
    along = (av - kp[0]) @ axis
    assert along.min() < 0 and abs(along.max() - 0.25) < 1e-9  # starts inside the hand
    np.testing.assert_allclose(along, dist, atol=1e-9)
    tri = av[af]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    centre = kp[0] + np.outer((tri.mean(1) - kp[0]) @ axis, axis)
    assert ((tri.mean(1) - centre) * n).sum(1).min() > 0  # every face points outwards


@pytest.mark.parametrize("kind", BACKGROUND_KINDS)
def test_backgrounds(kind):
    bg = Backgrounds()
    img = bg.sample(np.random.default_rng(3), kind, 40, 56)
    assert img.shape == (40, 56, 3) and img.min() >= 0 and img.max() <= 1
    assert img.std() > 0.005
    if kind == "green_screen":
        assert img[..., 1].mean() > img[..., 0].mean() + 0.2
    with pytest.raises(ValueError, match="background kind"):
        bg.sample(np.random.default_rng(0), "sky", 4, 4)


def test_photos_ship_with_scikit_image():
    photos = skimage_photos()
    assert len(photos) >= 10
    assert all(p.is_file() for p in photos)


def test_occluders_cut_the_mask_where_they_paint():
    mask = np.zeros((64, 64), bool)
    mask[16:48, 16:48] = True
    img = np.full((64, 64, 3), 0.5)
    out, visible = add_occluders(img, mask, np.random.default_rng(0), 2)
    painted = np.abs(out - img).sum(2) > 1e-6
    assert visible.sum() < mask.sum()
    assert ((mask & ~visible) <= painted).all()  # every removed pixel was painted over
    assert (visible <= mask).all()
    same, m = add_occluders(img, mask, np.random.default_rng(0), 0)
    assert same is img and m is mask


def test_camera_effects_stay_in_range_and_vary():
    img = np.random.default_rng(0).uniform(0, 1, (32, 32, 3))
    outs = [camera_effects(img, np.random.default_rng(s), 1.0) for s in range(5)]
    assert all(o.min() >= 0 and o.max() <= 1 for o in outs)
    assert np.std([o.mean() for o in outs]) > 0.005
