"""Surface sampling (phrit.geometry.sampling): area weighting, seeding, the generator contract."""

from __future__ import annotations

import numpy as np
import pytest

from phrit import geometry as G
from tests.helpers import box, sphere


def test_sample_surface_is_area_weighted_on_a_box():
    ext = np.array([1.0, 2.0, 4.0])
    v, f = box(ext)
    pts, nrm = G.sample_surface(v, f, 20_000, np.random.default_rng(0))
    half = ext / 2
    on_face = np.isclose(np.abs(pts), half, atol=1e-12)  # which face pair each point is on
    assert on_face.any(axis=1).all()
    assert (np.abs(pts) <= half + 1e-12).all()
    # face-pair areas: x: 2*2*4 = 16, y: 2*1*4 = 8, z: 2*1*2 = 4 of 28; binomial sd <= 0.0035
    np.testing.assert_allclose(on_face.mean(axis=0), np.array([16, 8, 4]) / 28, atol=0.015)
    axis = on_face.argmax(axis=1)
    expected = np.zeros_like(nrm)
    expected[np.arange(len(pts)), axis] = np.sign(pts[np.arange(len(pts)), axis])
    np.testing.assert_allclose(nrm, expected, atol=1e-12)


def test_sample_surface_on_a_sphere_is_outward_and_seeded():
    v, f = sphere(0.5, 3)
    pts, nrm = G.sample_surface(v, f, 5000, 3)
    r = np.linalg.norm(pts, axis=1)
    assert (r <= 0.5 + 1e-12).all() and (r > 0.5 * 0.99).all()  # on the inscribed facets
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-12)
    assert (np.einsum("ni,ni->n", nrm, pts) > 0).all()
    again, _ = G.sample_surface(v, f, 5000, np.random.default_rng(3))
    other, _ = G.sample_surface(v, f, 5000, 4)
    np.testing.assert_array_equal(pts, again)
    assert not np.allclose(pts, other)


def test_sample_barycentric_consumes_the_generator_as_rng_choice():
    v, f = sphere(0.3, 2)
    tri = v[f]
    area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    fid, bary = G.sample_barycentric(v, f, 3000, np.random.default_rng(5))
    ref = np.random.default_rng(5)
    np.testing.assert_array_equal(fid, ref.choice(len(f), size=3000, p=area / area.sum()))
    r1, r2 = ref.random((2, 3000))
    s = np.sqrt(r1)
    np.testing.assert_array_equal(bary, np.stack([1 - s, s * (1 - r2), s * r2], 1))
    # and sample_surface draws the same faces / coordinates from the same generator
    pts, _ = G.sample_surface(v, f, 3000, np.random.default_rng(5))
    np.testing.assert_allclose(pts, np.einsum("nk,nkc->nc", bary, tri[fid]), atol=1e-15)


def test_sample_surface_never_draws_a_zero_area_face():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 2, 2]], dtype=float)
    f = np.array([[3, 3, 3], [0, 1, 2], [1, 1, 3]])  # zero-area faces first and last
    fid, _ = G.sample_barycentric(v, f, 5000, 0)
    np.testing.assert_array_equal(fid, 1)


def test_sample_surface_blends_vertex_normals():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=float)
    f = np.array([[0, 1, 2]])
    vn = np.array([[0, 0, 1], [1, 0, 0], [0, 1, 0]], dtype=float)
    pts, nrm = G.sample_surface(v, f, 500, 1, vertex_normals=vn)
    # barycentric coordinates of p in this triangle are (1 - x - y, x, y)
    blend = np.stack([pts[:, 0], pts[:, 1], 1 - pts[:, 0] - pts[:, 1]], 1)
    np.testing.assert_allclose(
        nrm, blend / np.linalg.norm(blend, axis=1, keepdims=True), atol=1e-12
    )
    with pytest.raises(ValueError, match=r"vertex_normals: expected shape \(3, 3\)"):
        G.sample_surface(v, f, 5, vertex_normals=vn[:2])


def test_sampling_rejects_bad_input():
    v, f = box()
    with pytest.raises(ValueError, match=r"mesh faces: face indices must lie in \[0, 8\)"):
        G.sample_surface(v, f + 1, 10)
    with pytest.raises(ValueError, match="mesh faces: no faces"):
        G.sample_surface(v, np.zeros((0, 3), dtype=int), 10)
    with pytest.raises(ValueError, match="total surface area is zero"):
        G.sample_surface(np.zeros((3, 3)), [[0, 1, 2]], 10)
    with pytest.raises(ValueError, match="n: expected a positive integer"):
        G.sample_surface(v, f, 0)
    with pytest.raises(ValueError, match="rng: expected a numpy Generator"):
        G.sample_surface(v, f, 10, rng="seed")


@pytest.mark.parametrize("with_vertex_normals", [False, True])
def test_surface_sampler_repeats_sample_surface_to_the_bit(with_vertex_normals):
    v, f = sphere(0.4, 2)
    vn = v / np.linalg.norm(v, axis=1, keepdims=True) if with_vertex_normals else None
    sampler = G.SurfaceSampler(v, f, vertex_normals=vn)
    gen, ref = np.random.default_rng(11), np.random.default_rng(11)
    for n in (700, 1300):  # consecutive draws consume one generator as sample_surface does
        pts, nrm = sampler.sample(n, gen)
        want_pts, want_nrm = G.sample_surface(v, f, n, ref, vertex_normals=vn)
        np.testing.assert_array_equal(pts, want_pts)
        np.testing.assert_array_equal(nrm, want_nrm)
    r = np.linalg.norm(pts, axis=1)
    assert (r <= 0.4 + 1e-12).all() and (r > 0.4 * 0.97).all()  # on the sphere's facets


def test_surface_sampler_rejects_a_mesh_without_area_by_name():
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], dtype=float)  # collinear: zero area
    with pytest.raises(ValueError, match="scan_07.ply: total surface area is zero"):
        G.SurfaceSampler(v, [[0, 1, 2]], name="scan_07.ply")
    with pytest.raises(ValueError, match="vertex_normals"):
        G.SurfaceSampler(*sphere(0.1, 1), vertex_normals=np.zeros((2, 3)))
