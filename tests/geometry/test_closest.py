"""Exact closest points on a mesh (phrit.geometry.closest)."""

from __future__ import annotations

import numpy as np
import trimesh

from phrit import geometry as G
from tests.helpers import box, directions, sphere


def test_closest_points_off_a_box():
    v, f = box()  # half side 0.5
    rng = np.random.default_rng(8)
    h = rng.uniform(0.0, 0.3, 200)
    top = np.column_stack([rng.uniform(-0.5, 0.5, (200, 2)), 0.5 + h])
    d, cp, _ = G.closest_points_on_mesh(top, v, f)
    np.testing.assert_allclose(d, h, atol=1e-12)
    np.testing.assert_allclose(cp[:, 2], 0.5, atol=1e-12)
    corner = 0.5 + rng.uniform(0.01, 0.2, (50, 3))  # nearest point is the corner (.5, .5, .5)
    np.testing.assert_allclose(
        G.closest_points_on_mesh(corner, v, f)[0], np.linalg.norm(corner - 0.5, axis=1), atol=1e-12
    )
    inner = rng.uniform(-0.45, 0.45, (100, 3))  # inside: distance to the nearest face plane
    d, _, _ = G.closest_points_on_mesh(inner, v, f)
    np.testing.assert_allclose(d, (0.5 - np.abs(inner)).min(axis=1), atol=1e-12)


def test_closest_points_are_exact_against_brute_force():
    # fine sphere facets plus a few large box faces: several face-radius classes
    vs, fs = sphere(1.0, 2)
    vb, fb = box((3.0, 3.0, 3.0), shift=(2.5, 0.0, 0.0))
    v, f = np.concatenate([vs, vb]), np.concatenate([fs, fb + len(vs)])
    rng = np.random.default_rng(9)
    q = directions(300, rng) * rng.uniform(0.0, 2.5, (300, 1))
    d, cp, face = G.closest_points_on_mesh(q, v, f)
    tri = v[f]
    pairs = trimesh.triangles.closest_point(
        np.tile(tri, (len(q), 1, 1)), np.repeat(q, len(tri), axis=0)
    )
    brute = np.linalg.norm(np.repeat(q, len(tri), axis=0) - pairs, axis=1).reshape(len(q), -1)
    np.testing.assert_allclose(d, brute.min(axis=1), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(q - cp, axis=1), d, atol=1e-12)
    np.testing.assert_allclose(brute[np.arange(len(q)), face], d, atol=1e-12)


def test_closest_points_on_degenerate_triangles():
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 3, 3]], dtype=float)
    f = np.array([[0, 1, 2], [3, 3, 3]])  # a collinear sliver and a point-triangle
    q = np.array([[0.5, 1.0, 0.0], [2.5, 0.0, 0.0], [3.0, 3.0, 4.0]])
    d, cp, face = G.closest_points_on_mesh(q, v, f)
    np.testing.assert_allclose(d, [1.0, 0.5, 1.0], atol=1e-12)
    np.testing.assert_allclose(cp, [[0.5, 0, 0], [2, 0, 0], [3, 3, 3]], atol=1e-12)
    np.testing.assert_array_equal(face, [0, 0, 1])
