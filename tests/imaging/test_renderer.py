"""The renderer: analytic images of a square, both backends against each other, the fallback."""

import logging

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from phrit.imaging import renderer as rmod
from phrit.imaging.renderer import Camera, GLRenderer, Light, Lighting, RayRenderer, make_renderer

needs_gl = pytest.mark.skipif(not rmod.egl_available(), reason="no EGL context here")

K = np.array([[100.0, 0.0, 31.5], [0.0, 100.0, 31.5], [0.0, 0.0, 1.0]])
FLAT = Lighting(
    ambient=(0.2, 0.2, 0.2), lights=(Light((0, 0, -1), (0.5, 0.5, 0.5)),), specular=0.0, wrap=0.3
)


def square(half: float, z: float, x0: float = 0.0, y0: float = 0.0):
    v = np.array([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]])
    v = v + [x0, y0, z]
    return v, np.array([[0, 1, 2], [0, 2, 3]])


def backends():
    out = [RayRenderer(supersample=1), RayRenderer(supersample=3)]
    if rmod.egl_available():
        out += [GLRenderer(samples=1), GLRenderer(samples=4)]
    return out


@pytest.mark.parametrize("r", backends(), ids=lambda r: f"{r.name}")
def test_square_mask_depth_and_colour(r):
    # u = 100 x / 0.5 + 31.5 over x in [-0.051, 0.051] -> [21.3, 41.7]: pixel centres 22..41
    v, f = square(0.051, 0.5)
    albedo = 0.6
    out = r.render(v, f, np.full((4, 3), albedo), Camera(K, 64, 64), FLAT)
    rows, cols = np.nonzero(out.mask)
    assert (rows.min(), rows.max(), cols.min(), cols.max()) == (22, 41, 22, 41)
    assert out.mask.sum() == 400
    inner = np.zeros_like(out.mask)
    inner[23:41, 23:41] = True
    np.testing.assert_allclose(out.depth[inner], 0.5, atol=1e-6)
    assert (out.depth[~out.mask] == 0).all()
    # diffuse only, normal facing the light: (a^2.2 (ambient + light))^(1/2.2)
    want = (albedo**2.2 * 0.7) ** (1 / 2.2)
    np.testing.assert_allclose(out.rgb[inner], want, atol=2e-3)
    np.testing.assert_allclose(out.alpha[inner], 1.0, atol=1e-6)
    assert out.alpha[0, 0] == 0


@pytest.mark.parametrize("r", backends(), ids=lambda r: f"{r.name}")
def test_rows_grow_downwards_and_extrinsics_apply(r):
    # a square above the optical axis (y < 0) lies in the top rows
    v, f = square(0.02, 0.5, x0=0.03, y0=-0.06)
    cam = Camera(K, 64, 64)
    out = r.render(v, f, np.full((4, 3), 0.5), cam, FLAT)
    rows, cols = np.nonzero(out.mask)
    uv, _ = cam.project(v)
    assert rows.max() < 31.5 and cols.min() > 31.5
    assert rows.min() >= np.floor(uv[:, 1].min()) and rows.max() <= np.ceil(uv[:, 1].max())
    # the same square in a world frame seen through (R, t): the same image
    R = Rotation.from_rotvec([0.3, -0.5, 0.2]).as_matrix()
    t = np.array([0.1, -0.2, 0.3])
    world = (v - t) @ R  # x_cam = R x_world + t
    light = Lighting(FLAT.ambient, FLAT.lights, specular=0.0)
    moved = r.render(world, f, np.full((4, 3), 0.5), Camera(K, 64, 64, R, t), light)
    np.testing.assert_array_equal(moved.mask, out.mask)
    np.testing.assert_allclose(moved.depth, out.depth, atol=1e-6)


@pytest.mark.parametrize("r", backends(), ids=lambda r: f"{r.name}")
def test_subject_marks_the_mask_not_the_coverage(r):
    a, fa = square(0.02, 0.5, x0=-0.04)
    b, fb = square(0.02, 0.5, x0=0.04)
    v, f = np.concatenate([a, b]), np.concatenate([fa, fb + 4])
    subject = np.array([True] * 4 + [False] * 4)
    out = r.render(v, f, np.full((8, 3), 0.5), Camera(K, 64, 64), FLAT, subject=subject)
    cols = np.nonzero(out.mask)[1]
    assert cols.max() < 31.5  # only the left square is the subject
    assert (out.alpha[:, 32:] > 0.5).sum() == out.mask.sum()  # the right one is rendered too


@pytest.fixture(scope="module")
def hand():
    from phrit.world.template import load_webxr_hand
    from phrit.world.true_hand import TrueHandModel

    tm = TrueHandModel(load_webxr_hand(), refine_iterations=1)
    v = tm.rest_vertices - tm.rest_vertices.mean(0) + [0, 0, 0.45]
    colors = 0.3 + 0.5 * (v - v.min(0)) / np.ptp(v, axis=0)
    return v, tm.faces, colors


@needs_gl
def test_gl_and_ray_casting_agree_on_a_hand(hand):
    v, f, c = hand
    cam = Camera(np.array([[240.0, 0, 63.5], [0, 240.0, 63.5], [0, 0, 1]]), 128, 128)
    light = Lighting()
    gl = GLRenderer(samples=4).render(v, f, c, cam, light)
    ray = RayRenderer(supersample=3).render(v, f, c, cam, light)
    assert gl.mask.sum() > 1500
    assert np.abs(gl.alpha - ray.alpha).mean() < 0.005
    both = gl.mask & ray.mask
    assert both.sum() / (gl.mask | ray.mask).sum() > 0.98
    assert np.abs(gl.rgb - ray.rgb)[both].mean() < 0.01
    from scipy.ndimage import binary_erosion

    inner = binary_erosion(both, iterations=2)
    assert np.median(np.abs(gl.depth - ray.depth)[inner]) < 1e-4


def test_fallback_is_chosen_and_said_once(monkeypatch, caplog):
    monkeypatch.setattr(rmod, "_GL_STATE", {"available": False, "error": "RuntimeError: none"})
    monkeypatch.setattr(rmod, "_FALLBACK_WARNED", [])
    with caplog.at_level(logging.WARNING, logger="phrit.imaging.renderer"):
        first, second = make_renderer("auto"), make_renderer("auto")
    assert first.name == second.name == "ray"
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "ray casting" in warnings[0].getMessage()
    with pytest.raises(RuntimeError, match="no EGL context"):
        make_renderer("gl")


def test_bad_inputs_are_named():
    v, f = square(0.02, 0.5)
    r = RayRenderer()
    cam = Camera(K, 32, 32)
    with pytest.raises(ValueError, match="face index"):
        r.render(v, f + 3, np.zeros((4, 3)), cam, FLAT)
    with pytest.raises(ValueError, match="colors"):
        r.render(v, f, np.zeros((3, 3)), cam, FLAT)
    with pytest.raises(ValueError, match="subject"):
        r.render(v, f, np.zeros((4, 3)), cam, FLAT, subject=np.ones(4))
    with pytest.raises(ValueError, match="K needs"):
        Camera(np.diag([1.0, -1.0, 1.0]), 8, 8)
    with pytest.raises(ValueError, match="backend"):
        make_renderer("vulkan")
    with pytest.raises(ValueError, match="at most"):
        Lighting(lights=(Light((0, 0, -1), (1, 1, 1)),) * 5)


@needs_gl
def test_triangles_crossing_the_camera_plane_never_give_negative_depth():
    # random triangles in front of and behind the camera: without the fragment shader's
    # near-plane guard, llvmpipe let through a few fragments behind the camera (3 of 300)
    rng = np.random.default_rng(0)
    r = GLRenderer(samples=4)
    cam = Camera(K, 64, 64)
    worst = np.inf
    for _ in range(300):
        v = rng.normal(0, 0.3, (30, 3))
        v[:, 2] = rng.uniform(-0.5, 0.6, 30)
        f = rng.integers(0, 30, (40, 3))
        f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
        out = r.render(v, f, np.full((30, 3), 0.5), cam, Lighting())
        worst = min(worst, out.depth[out.mask].min(initial=np.inf))
        assert (out.depth >= 0).all()
    assert worst >= r.near * 0.999
