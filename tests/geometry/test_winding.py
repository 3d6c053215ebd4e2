"""Winding number and inside test (phrit.geometry.winding) against analytic answers."""

from __future__ import annotations

import numpy as np
import pytest

from phrit import geometry as G
from tests.helpers import box, directions, sphere


def test_winding_number_of_a_square_matches_the_analytic_solid_angle():
    # Square of half-side a = 1 in z = 0, normal +z. Seen from (0, 0, h): Ω = 4 asin(a²/(a²+h²)).
    v = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], dtype=float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    h = np.array([0.5, 1.0, 3.0])
    q = np.stack([np.zeros(3), np.zeros(3), h], axis=1)
    expected = 4 * np.arcsin(1 / (1 + h**2)) / (4 * np.pi)
    # in front of an outward face counts negative, behind it positive (inside of a closed mesh)
    np.testing.assert_allclose(G.winding_number(v, f, q, exact=True), -expected, atol=1e-12)
    below = G.winding_number(v, f, q * [1, 1, -1], exact=True)
    np.testing.assert_allclose(below, expected, atol=1e-12)
    # libigl's fast winding number (far-field expansion) is close, not exact
    np.testing.assert_allclose(G.winding_number(v, f, q * [1, 1, -1]), expected, atol=0.005)


@pytest.mark.parametrize("shape", ["sphere", "box"])
def test_fast_winding_number_matches_exact_sum(shape):
    v, f = sphere(1.0, 3) if shape == "sphere" else box((1.0, 2.0, 0.5))
    q = np.random.default_rng(1).uniform(-1.3, 1.3, size=(1500, 3))
    exact = G.winding_number(v, f, q, exact=True)
    fast = G.winding_number(v, f, q)
    np.testing.assert_allclose(exact, np.round(exact), atol=1e-9)  # closed: integers 0 / 1
    assert np.abs(fast - exact).max() < 0.01  # measured <= 0.002 here; contains tolerates 0.75


def test_contains_on_a_sphere_by_radius():
    v, f = sphere(1.0, 3)  # facets lie within radius [0.995, 1]
    rng = np.random.default_rng(2)
    d = directions(2000, rng)
    radius = np.concatenate([rng.uniform(0.0, 0.97, 1000), rng.uniform(1.03, 3.0, 1000)])
    inside = G.contains(v, f, d * radius[:, None])
    np.testing.assert_array_equal(inside, radius < 1.0)


def test_contains_on_a_box_is_exact():
    half = np.array([0.5, 0.75, 0.35])
    v, f = box(2 * half, shift=(0.1, -0.2, 0.3))
    q = np.random.default_rng(3).uniform(-1, 1, size=(5000, 3))
    rel = np.abs(q - [0.1, -0.2, 0.3])
    keep = (np.abs(rel - half) > 1e-9).all(axis=1)
    np.testing.assert_array_equal(G.contains(v, f, q[keep]), (rel[keep] < half).all(axis=1))


def test_contains_rejects_open_and_inside_out_meshes():
    v, f = box()
    q = np.zeros((1, 3))
    with pytest.raises(ValueError, match="mesh: mesh is not closed"):
        G.contains(v, f[1:], q)
    with pytest.raises(ValueError, match="inside out"):
        G.contains(v, f[:, ::-1], q)
    unwelded = v[f].reshape(-1, 3)  # each face with its own copies of the corners
    with pytest.raises(ValueError, match="weld duplicate vertices"):
        G.contains(unwelded, np.arange(len(unwelded)).reshape(-1, 3), q)


def test_contains_rejects_non_finite_points():
    v, f = box()
    with pytest.raises(ValueError, match=r"points: non-finite coordinates at rows \[1\]"):
        G.contains(v, f, np.array([[0, 0, 0], [np.nan, 0, 0]]))


def test_contains_recomputes_unsure_points_exactly(monkeypatch):
    # a fast winding number that is useless (0.5 everywhere) must not change the answer
    from phrit.geometry import winding

    monkeypatch.setattr(winding, "_tree_winding", lambda bvh, q: np.full(len(q), 0.5))
    v, f = sphere(1.0, 2)
    d = directions(300, np.random.default_rng(4))
    radius = np.concatenate([np.full(150, 0.9), np.full(150, 1.1)])
    np.testing.assert_array_equal(G.contains(v, f, d * radius[:, None]), radius < 1.0)


def test_inside_test_queries_only_the_bounding_box_and_matches_the_exact_winding(monkeypatch):
    from phrit.geometry import winding
    from phrit.util.arrays import as_mesh_arrays

    v, f = as_mesh_arrays(*sphere(1.0, 2), "sphere")
    q = np.random.default_rng(5).uniform(-1.6, 1.6, (3000, 3))
    in_box = ((q >= v.min(0)) & (q <= v.max(0))).all(axis=1)
    asked = []
    real = winding._tree_winding
    monkeypatch.setattr(
        winding, "_tree_winding", lambda bvh, x: asked.append(len(x)) or real(bvh, x)
    )
    test = winding.InsideTest(v, f, "sphere")
    got = np.concatenate([test(q[:1000]), test(q[1000:])])  # one hierarchy, two query sets
    assert asked == [int(in_box[:1000].sum()), int(in_box[1000:].sum())]
    np.testing.assert_array_equal(got, G.winding_number(v, f, q, exact=True) > 0.5)
    assert not got[~in_box].any()
    # the cached hierarchy gives libigl's one-shot numbers
    import igl

    np.testing.assert_array_equal(
        real(test._bvh, np.ascontiguousarray(q)), igl.fast_winding_number(v, f, q)
    )
