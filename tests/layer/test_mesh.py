"""Tests of phrit.layer.mesh: marching cubes extraction, barycentric weights, sparse weights."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from phrit.layer.mesh import (
    barycentric_coordinates,
    close_holes,
    cluster_decimate,
    extract_mesh,
    extract_mesh_mise,
    largest_component,
    signed_volume,
    sparse_weights,
    upsample_weights,
)

R = 0.05
LO, HI = np.full(3, -0.08), np.full(3, 0.08)


def sphere_sdf(centre=(0.0, 0.0, 0.0), radius=R):
    c = torch.tensor(centre, dtype=torch.float32)
    return lambda p: torch.linalg.norm(p - c, dim=1) - radius


@pytest.fixture(scope="module")
def sphere_mesh():
    return extract_mesh(sphere_sdf(), LO, HI, 48)


def test_sphere_closed_on_radius_positive_volume(sphere_mesh):
    v, f = sphere_mesh
    assert v.dtype == np.float64 and f.dtype == np.int64
    spacing = (HI[0] - LO[0]) / 47
    mesh = trimesh.Trimesh(v, f, process=False)
    assert mesh.is_watertight
    assert np.abs(np.linalg.norm(v, axis=1) - R).max() < spacing
    vol = signed_volume(v, f)
    assert vol == pytest.approx(4 / 3 * np.pi * R**3, rel=0.03)
    # outward normals: face normals point away from the centre
    cent = v[f].mean(axis=1)
    assert (np.einsum("fi,fi->f", mesh.face_normals, cent) > 0).all()


def test_offset_sphere_small_chunks():
    # chunk=1000 does not divide 24**3: chunk boundaries must not shift grid points
    v, f = extract_mesh(sphere_sdf(centre=(0.01, -0.01, 0.0)), LO, HI, 24, chunk=1000)
    assert signed_volume(v, f) > 0
    assert np.abs(v.mean(axis=0) - [0.01, -0.01, 0.0]).max() < 2e-3


def test_two_spheres_keep_bigger():
    small, big = sphere_sdf((-0.05, 0, 0), 0.02), sphere_sdf((0.04, 0, 0), 0.035)

    def sdf(p):
        return torch.minimum(small(p), big(p))

    lo, hi = np.array([-0.09, -0.05, -0.05]), np.array([0.09, 0.05, 0.05])
    v, f = extract_mesh(sdf, lo, hi, 40)
    assert trimesh.Trimesh(v, f, process=False).is_watertight
    d_big = np.linalg.norm(v - [0.04, 0, 0], axis=1)
    assert np.abs(d_big - 0.035).max() < (hi[0] - lo[0]) / 39
    assert signed_volume(v, f) == pytest.approx(4 / 3 * np.pi * 0.035**3, rel=0.05)


def test_empty_level_set_raises():
    with pytest.raises(ValueError, match=r"empty level set.*SDF min"):
        extract_mesh(sphere_sdf(centre=(1.0, 1.0, 1.0)), LO, HI, 8)


def test_extract_mesh_bad_inputs():
    with pytest.raises(ValueError, match="bounds_max must exceed bounds_min"):
        extract_mesh(sphere_sdf(), HI, LO, 8)
    with pytest.raises(ValueError, match="resolution"):
        extract_mesh(sphere_sdf(), LO, HI, 1)
    with pytest.raises(ValueError, match="sdf_fn: expected 512 values"):
        extract_mesh(lambda p: p, LO, HI, 8)
    with pytest.raises(ValueError, match="sdf_fn: non-finite"):
        extract_mesh(lambda p: p[:, 0] / 0.0, LO, HI, 8)


def test_largest_component_reindexes():
    tet_v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    tet_f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    v = np.concatenate([tet_v * 0.1, tet_v + 5.0])
    f = np.concatenate([tet_f, tet_f + 4])
    kv, kf = largest_component(v, f)
    np.testing.assert_array_equal(kv, tet_v + 5.0)
    np.testing.assert_array_equal(kf, tet_f)
    assert signed_volume(kv, kf) == pytest.approx(1 / 6)


def test_barycentric_corners_centroid_and_off_plane():
    rng = np.random.default_rng(0)
    tri = rng.normal(size=(5, 3, 3))
    for c in range(3):
        np.testing.assert_allclose(
            barycentric_coordinates(tri[:, c], tri), np.eye(3)[[c] * 5], atol=1e-12
        )
    np.testing.assert_allclose(barycentric_coordinates(tri.mean(axis=1), tri), 1 / 3, atol=1e-12)
    # points pushed off the plane along the normal keep their in-plane coordinates
    b = rng.dirichlet(np.ones(3), size=5)
    p = np.einsum("nc,nci->ni", b, tri)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    np.testing.assert_allclose(barycentric_coordinates(p + 0.3 * n, tri), b, atol=1e-10)


def test_barycentric_degenerate_and_errors():
    tri = np.array([[[0, 0, 0], [1, 0, 0], [2, 0, 0.0]]])  # collinear: longest edge 2 -> 0
    np.testing.assert_allclose(barycentric_coordinates([[0.5, 1.0, 0]], tri), [[0.75, 0, 0.25]])
    with pytest.raises(ValueError, match="counts differ"):
        barycentric_coordinates(np.zeros((2, 3)), tri)
    with pytest.raises(ValueError, match=r"triangles: expected shape \(N, 3, 3\)"):
        barycentric_coordinates(np.zeros((1, 3)), np.zeros((1, 3)))


@pytest.fixture(scope="module")
def template():
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=0.05)
    rng = np.random.default_rng(1)
    w = rng.random((len(mesh.vertices), 5)) ** 4
    return np.asarray(mesh.vertices), np.asarray(mesh.faces), w / w.sum(axis=1, keepdims=True)


def test_upsample_on_template_vertices_is_identity(template):
    tv, tf, tw = template
    np.testing.assert_allclose(upsample_weights(tv, tv, tf, tw), tw, atol=1e-12)


def test_upsample_at_face_centroids_is_corner_mean(template):
    tv, tf, tw = template
    cent = tv[tf].mean(axis=1)
    w = upsample_weights(cent, tv, tf, tw)
    np.testing.assert_allclose(w, tw[tf].mean(axis=1), atol=1e-12)
    # points pushed outward along the face normal project back onto the same face
    n = trimesh.Trimesh(tv, tf, process=False).face_normals
    np.testing.assert_allclose(upsample_weights(cent + 1e-4 * n, tv, tf, tw), w, atol=1e-9)
    assert (w >= 0).all()
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-12)


def test_upsample_errors(template):
    tv, tf, tw = template
    with pytest.raises(ValueError, match="template_weights: expected shape"):
        upsample_weights(tv, tv, tf, tw[:-1])
    bad = tw.copy()
    bad[3, 0] = -0.5
    with pytest.raises(ValueError, match=r"negative weights at template vertices \[3\]"):
        upsample_weights(tv, tv, tf, bad)


def test_sparse_weights_top_parts():
    w = np.array(
        [
            [0.5, 0.3, 0.1, 0.06, 0.04, 0.0],
            [0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
            [0.0005, 0.9995, 0.0, 0.0, 0.0, 0.0],
        ]
    )
    idx, val = sparse_weights(w, threshold=1e-3, max_parts=4)
    assert idx.shape == val.shape == (3, 4) and idx.dtype == np.int64
    np.testing.assert_array_equal(idx[0], [0, 1, 2, 3])
    np.testing.assert_allclose(val[0], np.array([0.5, 0.3, 0.1, 0.06]) / 0.96)
    np.testing.assert_array_equal(idx[1], [2, 2, 2, 2])
    np.testing.assert_allclose(val[1], [1, 0, 0, 0])
    np.testing.assert_array_equal(idx[2, 0], 1)
    np.testing.assert_allclose(val[2], [1, 0, 0, 0])  # 0.0005 is below the threshold
    np.testing.assert_allclose(val.sum(axis=1), 1.0)
    # K shrinks to the largest live count
    idx2, val2 = sparse_weights(w[1:], threshold=1e-3)
    assert idx2.shape == (2, 1)
    # dense reconstruction: a gather with the kept values equals the renormalised top weights
    t_idx, t_val = sparse_weights(torch.tensor(w, dtype=torch.float32), max_parts=2)
    assert t_idx.dtype == torch.int64 and t_val.dtype == torch.float32
    np.testing.assert_allclose(t_val[0].numpy(), [0.625, 0.375], rtol=1e-6)


def test_sparse_weights_errors():
    with pytest.raises(ValueError, match="max_parts"):
        sparse_weights(np.ones((2, 3)) / 3, max_parts=0)
    with pytest.raises(ValueError, match="threshold"):
        sparse_weights(np.ones((2, 3)) / 3, threshold=1.5)
    with pytest.raises(ValueError, match=r"weights: negative weights at rows \[1\]"):
        sparse_weights(np.array([[1.0, 0.0], [1.2, -0.2]]))


def test_level_offsets_the_surface():
    v, f = extract_mesh(sphere_sdf(), LO, HI, 32, level=0.01)
    assert np.abs(np.linalg.norm(v, axis=1) - (R + 0.01)).max() < (HI[0] - LO[0]) / 31


def test_inward_winding_from_marching_cubes_is_flipped(monkeypatch):
    import phrit.layer.mesh as mesh_mod

    real = mesh_mod.measure.marching_cubes

    def inward(*args, **kwargs):
        v, f, n, val = real(*args, **kwargs)
        return v, f[:, ::-1].copy(), n, val

    monkeypatch.setattr(mesh_mod.measure, "marching_cubes", inward)
    v, f = extract_mesh(sphere_sdf(), LO, HI, 24)
    assert signed_volume(v, f) == pytest.approx(4 / 3 * np.pi * R**3, rel=0.1)


# --- coarse-to-fine extraction and hole capping ---------------------------------------------
def test_mise_gives_the_dense_mesh_with_fewer_evaluations(sphere_mesh):
    calls = []

    def counted(p):
        calls.append(p.shape[0])
        return sphere_sdf()(p)

    stats = {}
    v, f = extract_mesh_mise(counted, LO, HI, 45, initial_resolution=12, stats=stats)
    dense_v, dense_f = extract_mesh(sphere_sdf(), LO, HI, 45)
    np.testing.assert_allclose(v, dense_v, atol=1e-7)
    np.testing.assert_array_equal(f, dense_f)
    assert stats == {"evaluations": sum(calls), "resolution": 45}
    assert sum(calls) < 0.6 * 45**3


def test_mise_rejects_a_resolution_off_the_refinement_ladder():
    with pytest.raises(ValueError, match=r"resolution - 1 \(47\) must be initial_resolution - 1"):
        extract_mesh_mise(sphere_sdf(), LO, HI, 48, initial_resolution=17)
    with pytest.raises(ValueError, match="resolution"):
        extract_mesh_mise(sphere_sdf(), LO, HI, 9, initial_resolution=17)


def _box_without_top():
    box = trimesh.creation.box(extents=(1.0, 2.0, 3.0))
    top = np.flatnonzero(np.isclose(box.face_normals[:, 2], 1.0))
    assert top.size == 2
    return box, np.delete(box.faces, top, axis=0)


def test_close_holes_caps_an_open_box_back_to_its_volume():
    box, open_faces = _box_without_top()
    v, f = close_holes(box.vertices, open_faces)
    assert v.shape == (9, 3) and f.shape == (14, 3)
    np.testing.assert_allclose(v[-1], [0.0, 0.0, 1.5])  # the top loop's centroid
    assert signed_volume(v, f) == pytest.approx(6.0)  # planar loop: the exact volume
    assert trimesh.Trimesh(v, f, process=False).is_watertight


def test_close_holes_leaves_a_closed_mesh_alone(sphere_mesh):
    v, f = close_holes(*sphere_mesh)
    np.testing.assert_array_equal(v, sphere_mesh[0])
    np.testing.assert_array_equal(f, sphere_mesh[1])


def test_close_at_bounds_caps_a_surface_cut_by_the_box():
    """A sphere of radius 0.05 cut by the plane z = 0.03: open without, a watertight capped
    sphere with, capped within one spacing beyond the box."""
    lo, hi = np.full(3, -0.08), np.array([0.08, 0.08, 0.03])
    v, f = extract_mesh(sphere_sdf(), lo, hi, 41)
    assert not trimesh.Trimesh(v, f, process=False).is_watertight
    v, f = extract_mesh(sphere_sdf(), lo, hi, 41, close_at_bounds=True)
    mesh = trimesh.Trimesh(v, f, process=False)
    assert mesh.is_watertight and signed_volume(v, f) > 0
    spacing = (hi - lo) / 40
    assert 0.03 < v[:, 2].max() < 0.03 + spacing[2]  # capped between the box and the pad
    h = R - 0.03  # the cap removes a spherical cap of height h (analytic volume)
    cut_volume = 4 / 3 * np.pi * R**3 - np.pi * h**2 * (3 * R - h) / 3
    assert signed_volume(v, f) == pytest.approx(cut_volume, rel=0.08)


def test_cluster_decimate_bounds_faces_and_keeps_the_shape():
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=0.1)  # 20480 faces
    v, f = cluster_decimate(sphere.vertices, sphere.faces, max_faces=3000)
    assert 0 < len(f) <= 3000
    r = np.linalg.norm(v, axis=1)
    assert np.abs(r - 0.1).max() < 0.01
    same_v, same_f = cluster_decimate(sphere.vertices, sphere.faces, max_faces=10**6)
    assert len(same_f) == len(sphere.faces)
