"""Tests for phrit.benchmarks.metrics on shapes with analytic answers (spheres, boxes, grids).

The geometry under the metrics (sampling, inside test, closest points) is tested in
tests/geometry/."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from phrit.benchmarks import metrics as M
from phrit.conventions import MM_PER_M
from tests.helpers import box, directions, grid, random_rotation, sphere


# --------------------------------------------------------------------------------------------
# IoU
# --------------------------------------------------------------------------------------------
def test_iou_of_a_mesh_with_itself_is_one():
    v, f = sphere(0.05, 3)
    assert M.iou((v, f), trimesh.Trimesh(v, f, process=False), n_points=5000, rng=0) == 1.0


def test_iou_of_concentric_spheres_is_the_volume_ratio():
    v, f = sphere(1.0, 3)
    r = 0.6  # a scaled copy: the volume ratio is exactly r^3 despite tessellation
    value = M.iou((v * r, f), (v, f), n_points=20_000, rng=np.random.default_rng(4))
    assert value == pytest.approx(r**3, abs=0.02)  # binomial sd ~0.005


@pytest.mark.parametrize("d", [0.25, 0.5])
def test_iou_of_a_cube_and_its_shifted_copy(d):
    a, b = box(), box(shift=(d, 0.0, 0.0))
    value = M.iou(a, b, n_points=20_000, rng=5)
    assert value == pytest.approx((1 - d) / (1 + d), abs=0.02)


def test_iou_of_disjoint_cubes_is_zero():
    assert M.iou(box(), box(shift=(2.0, 0.0, 0.0)), n_points=5000, rng=0) == 0.0


# --------------------------------------------------------------------------------------------
# Chamfer-L1 / normal consistency
# --------------------------------------------------------------------------------------------
def test_chamfer_of_a_mesh_with_itself_is_the_sample_spacing():
    v, f = sphere(1.0, 3)
    n = 20_000
    out = M.surface_distance_metrics((v, f), (v, f), n_samples=n, rng=6)
    area = trimesh.Trimesh(v, f, process=False).area
    spacing = 1 / (2 * np.sqrt(n / area))  # mean nearest-neighbour distance, 2D Poisson
    assert out["chamfer_l1"] == pytest.approx(spacing, rel=0.15)
    assert out["accuracy"] > 0 and out["completeness"] > 0
    assert out["normal_consistency"] > 0.99


def test_chamfer_of_concentric_spheres_is_the_radius_gap():
    v, f = sphere(1.0, 4)
    r, big = 0.8, 1.0
    out = M.surface_distance_metrics((v * r, f), (v * big, f), n_samples=20_000, rng=7)
    assert out["chamfer_l1"] == pytest.approx(big - r, abs=0.005)
    assert out["accuracy"] == pytest.approx(big - r, abs=0.005)
    assert out["completeness"] == pytest.approx(big - r, abs=0.005)
    assert out["normal_consistency"] > 0.99
    assert M.chamfer_l1((v * r, f), (v, f), 20_000, 7) == out["chamfer_l1"]
    assert M.normal_consistency((v * r, f), (v, f), 20_000, 7) == out["normal_consistency"]


def test_normal_consistency_of_orthogonal_planes_is_zero():
    # two thin boxes whose large faces are orthogonal: nearly all normals are perpendicular
    a, b = box((1.0, 1.0, 1e-4)), box((1.0, 1e-4, 1.0))
    assert M.normal_consistency(a, b, n_samples=5000, rng=0) < 0.01


# --------------------------------------------------------------------------------------------
# V2V / V2S
# --------------------------------------------------------------------------------------------
def test_v2v_against_itself_and_a_shifted_copy():
    p = grid(0.05)
    assert M.v2v(p, p) == 0.0
    shift = 0.01 * np.array([0.6, 0.0, 0.8])  # |shift| = 1 cm, far below half the spacing
    assert M.v2v(p, p + shift) == pytest.approx(0.01, abs=1e-12)
    assert M.v2v(torch.as_tensor(p + shift), p) == pytest.approx(0.01, abs=1e-12)


def test_v2s_of_points_at_a_known_distance_off_a_sphere():
    v, f = sphere(1.0, 4)  # facets within radius [0.9988, 1]
    q = directions(2000, np.random.default_rng(10)) * 1.1
    assert M.v2s(q, v, f) == pytest.approx(0.1, abs=0.002)


def test_v2s_of_points_inside_a_box_is_the_distance_to_the_nearest_face():
    v, f = box()  # half side 0.5
    inner = np.random.default_rng(8).uniform(-0.45, 0.45, (100, 3))
    assert M.v2s(inner, v, f) == pytest.approx((0.5 - np.abs(inner)).min(axis=1).mean(), abs=1e-12)


# --------------------------------------------------------------------------------------------
# MPJPE / Procrustes / F-score
# --------------------------------------------------------------------------------------------
def test_mpjpe_and_mpvpe_of_a_translated_copy():
    gt = np.random.default_rng(11).normal(size=(4, 21, 3))
    pred = gt + [0.003, 0.004, 0.0]
    assert M.mpjpe(pred, gt) == pytest.approx(0.005, abs=1e-12)
    assert M.mpvpe(torch.as_tensor(pred), gt) == pytest.approx(0.005, abs=1e-12)
    np.testing.assert_allclose(M.mpjpe(pred, gt, reduction="none"), 0.005, atol=1e-12)
    valid = np.ones((4, 21), dtype=bool)
    pred[:, 0] += 1.0  # a wildly wrong joint, masked out
    valid[:, 0] = False
    assert M.mpjpe(pred, gt, valid=valid) == pytest.approx(0.005, abs=1e-12)


def test_procrustes_recovers_a_similarity_transform():
    rng = np.random.default_rng(12)
    b = 5
    pred = rng.normal(size=(b, 21, 3)) * 0.05
    rot = np.stack([random_rotation(rng) for _ in range(b)])
    scale = rng.uniform(0.5, 2.0, b)
    trans = rng.normal(size=(b, 3))
    gt = scale[:, None, None] * np.einsum("bij,bkj->bki", rot, pred) + trans[:, None]
    aligned, (s, r, t) = M.procrustes_align(pred, gt, return_transform=True)
    np.testing.assert_allclose(s, scale, atol=1e-6)
    np.testing.assert_allclose(r, rot, atol=1e-6)
    np.testing.assert_allclose(t, trans, atol=1e-6)
    np.testing.assert_allclose(aligned, gt, atol=1e-9)
    assert M.pa_mpjpe(pred, gt) < 1e-9
    assert M.pa_mpvpe(torch.as_tensor(pred), torch.as_tensor(gt)) < 1e-9
    single = M.procrustes_align(pred[0], gt[0])
    assert single.shape == (1, 21, 3)
    np.testing.assert_allclose(single[0], gt[0], atol=1e-9)


def test_procrustes_excludes_reflections():
    pred = np.random.default_rng(13).normal(size=(21, 3))
    mirrored = pred * [-1.0, 1.0, 1.0]
    _, (_, r, _) = M.procrustes_align(pred, mirrored, return_transform=True)
    assert np.linalg.det(r[0]) == pytest.approx(1.0, abs=1e-9)
    assert M.pa_mpjpe(pred, mirrored) > 0.1


def test_f_score_of_a_shifted_copy():
    gt = grid(0.05)
    assert M.f_score(gt + [0.004, 0.0, 0.0], gt, 0.005) == (1.0, 1.0, 1.0)
    assert M.f_score(gt + [0.006, 0.0, 0.0], gt, 0.005) == (0.0, 0.0, 0.0)
    half = gt.copy()
    half[::2] += [0.0, 0.006, 0.0]  # half the points beyond the threshold
    f, precision, recall = M.f_score(half, gt, 0.005)
    assert (f, precision, recall) == pytest.approx((0.5, 0.5, 0.5))
    batch = M.f_score_batch(np.stack([gt + [0.004, 0, 0], half]), np.stack([gt, gt]), [0.005, 0.01])
    np.testing.assert_allclose(batch, [[1.0, 1.0], [0.5, 1.0]], atol=1e-12)


@pytest.mark.parametrize("n", [300, 2100])  # brute-force blocks / KD-tree per sample
def test_f_score_batch_matches_f_score(n):
    rng = np.random.default_rng(16)
    pred, gt = rng.normal(size=(2, n, 3)) * 0.05, rng.normal(size=(2, n + 7, 3)) * 0.05
    batch = M.f_score_batch(pred, gt, [0.005, 0.015])
    single = [
        [M.f_score(p, g, t)[0] for t in (0.005, 0.015)] for p, g in zip(pred, gt, strict=True)
    ]
    np.testing.assert_allclose(batch, single, atol=1e-12)
    assert 0.0 < batch.min() and batch.max() < 1.0


# --------------------------------------------------------------------------------------------
# DHM and the dict-level evaluators
# --------------------------------------------------------------------------------------------
def test_dhm_errors():
    rng = np.random.default_rng(14)
    joints = rng.normal(size=(2, 22, 3))
    pred_v = np.stack([grid(0.05), grid(0.05) + 1.0])
    scan = pred_v + [0.0, 0.0, 0.002]  # each scan vertex 2 mm from its own output vertex
    out = M.dhm_errors(joints + [0.0, 0.003, 0.0], joints, pred_v, scan)
    assert out == pytest.approx({"p_err": 0.003, "m_err": 0.002}, abs=1e-12)
    v, f = box()
    above = np.column_stack([rng.uniform(-0.5, 0.5, (50, 2)), np.full(50, 0.51)])
    surf = M.dhm_errors(joints[:1], joints[:1], [v], [above], mesh_error_to="surface", pred_faces=f)
    assert surf["m_err"] == pytest.approx(0.01, abs=1e-12)
    with pytest.raises(ValueError, match="pred_faces: required"):
        M.dhm_errors(joints[:1], joints[:1], [v], [above], mesh_error_to="surface")


def test_skeleton_recon_metrics_keys_and_units():
    v, f = sphere(0.05, 3)
    same = M.skeleton_recon_metrics((v, f), (v, f), n_points=5000, n_samples=5000, rng=0)
    assert set(same) == {"iou", "chamfer_l1_mm", "normal_consistency"}
    assert same["iou"] == 1.0
    area = trimesh.Trimesh(v, f, process=False).area
    spacing_mm = MM_PER_M / (2 * np.sqrt(5000 / area))  # sampling-limited self-distance
    assert same["chamfer_l1_mm"] == pytest.approx(spacing_mm, rel=0.2)
    assert same["normal_consistency"] > 0.99
    grown = M.skeleton_recon_metrics((v * 0.9, f), (v, f), n_points=5000, n_samples=5000, rng=0)
    assert grown["chamfer_l1_mm"] == pytest.approx(0.005 * MM_PER_M, abs=0.3)
    assert grown["iou"] == pytest.approx(0.9**3, abs=0.03)


def test_a_shared_reference_scores_every_prediction_as_skeleton_recon_metrics_does():
    gv, gf = sphere(0.05, 3)
    preds = [
        (gv * 0.9, gf),
        (gv + [0.004, -0.002, 0.001], gf),
        box((0.08, 0.07, 0.09), (0.002, 0.0, -0.003)),
        (gv * 1.3, gf),  # holds the whole ground truth: a different IoU box
    ]
    kw = {"n_points": 4000, "n_samples": 3000, "padding": 0.1}
    ref = M.SkeletonReconReference((gv, gf), rng=np.random.default_rng([0, 7]), **kw)
    for pred in preds:  # one reference, many predictions, any order
        alone = M.skeleton_recon_metrics(pred, (gv, gf), rng=np.random.default_rng([0, 7]), **kw)
        assert ref.score(pred) == alone
    # the rng is consumed as skeleton_recon_metrics consumes it
    a, b = np.random.default_rng(3), np.random.default_rng(3)
    M.SkeletonReconReference((gv, gf), rng=a, **kw)
    M.skeleton_recon_metrics(preds[0], (gv, gf), rng=b, **kw)
    assert a.random() == b.random()


def test_pointcloud_metrics_on_nested_boxes():
    rv, rf = box()  # half side 0.5
    sv, sf = box((1.02, 1.02, 1.02))  # half side 0.51
    out = M.pointcloud_metrics(rv, rf, sv, sf)
    assert set(out) == {
        "v2v_recon_to_scan_mm",
        "v2v_scan_to_recon_mm",
        "v2s_recon_to_scan_mm",
        "v2s_scan_to_recon_mm",
    }
    corner_gap = 0.01 * np.sqrt(3) * MM_PER_M  # the corners pair up
    assert out["v2v_recon_to_scan_mm"] == pytest.approx(corner_gap, abs=1e-9)
    assert out["v2v_scan_to_recon_mm"] == pytest.approx(corner_gap, abs=1e-9)
    assert out["v2s_scan_to_recon_mm"] == pytest.approx(corner_gap, abs=1e-9)
    assert out["v2s_recon_to_scan_mm"] == pytest.approx(10.0, abs=1e-9)  # to the face planes
    points_only = M.pointcloud_metrics(rv, rf, sv)
    assert "v2s_recon_to_scan_mm" not in points_only
    assert points_only["v2s_scan_to_recon_mm"] == out["v2s_scan_to_recon_mm"]


def test_truth_metrics_on_nested_boxes():
    inner, outer = box(), box((1.02, 1.02, 1.02))  # half sides 0.5 and 0.51
    out = M.truth_metrics(*inner, *outer)
    assert out["v2s_recon_to_true_mm"] == pytest.approx(10.0, abs=1e-9)  # to the face planes
    assert out["v2s_true_to_recon_mm"] == pytest.approx(0.01 * np.sqrt(3) * MM_PER_M, abs=1e-9)
    assert M.truth_metrics(*inner, *inner) == {
        "v2s_recon_to_true_mm": 0.0,
        "v2s_true_to_recon_mm": 0.0,
    }
    with pytest.raises(ValueError, match="truth faces"):
        M.truth_metrics(*inner, outer[0], outer[1][:, :2])


def test_image_recon_metrics_of_a_translated_prediction():
    rng = np.random.default_rng(15)
    b = 3
    kp = rng.normal(size=(b, 21, 3)) * 0.05
    verts = np.stack([grid(0.05) + rng.normal(size=3) for _ in range(b)])
    off = np.array([0.0, 0.006, 0.0])  # 6 mm: outside F@5 unaligned, inside F@15
    out = M.image_recon_metrics(kp + off, kp, verts + off, verts)
    assert out["mpjpe_mm"] == pytest.approx(6.0, abs=1e-9)
    assert out["mpvpe_mm"] == pytest.approx(6.0, abs=1e-9)
    assert out["pa_mpjpe_mm"] < 1e-6 and out["pa_mpvpe_mm"] < 1e-6
    assert out["f_at_5mm"] == 1.0 and out["f_at_15mm"] == 1.0
    assert out["f_at_5mm_unaligned"] == 0.0 and out["f_at_15mm_unaligned"] == 1.0
    assert out["p_err_mm"] == pytest.approx(6.0, abs=1e-9)
    assert out["m_err_mm"] == pytest.approx(6.0, abs=1e-9)
    # a different topology (e.g. a DHM scan): no MPVPE, vertices aligned by the keypoints
    other = M.image_recon_metrics(kp + off, kp, list(verts[:, :40] + off), list(verts))
    assert "mpvpe_mm" not in other and "pa_mpvpe_mm" not in other
    assert other["f_at_5mm_unaligned"] < 1.0
    assert other["p_err_mm"] == pytest.approx(6.0, abs=1e-9)


# --------------------------------------------------------------------------------------------
# Bad input
# --------------------------------------------------------------------------------------------
def test_bad_inputs_raise_clear_errors():
    v, f = box()
    with pytest.raises(ValueError, match=r"src_points: expected shape \(N, 3\), got \(5, 2\)"):
        M.v2v(np.zeros((5, 2)), np.zeros((5, 3)))
    with pytest.raises(ValueError, match="dst_points: empty point set"):
        M.v2v(np.zeros((5, 3)), np.zeros((0, 3)))
    with pytest.raises(ValueError, match="mesh_b: expected a \\(vertices, faces\\) pair"):
        M.iou((v, f), v)
    with pytest.raises(ValueError, match="pred and gt: shapes differ"):
        M.mpjpe(np.zeros((2, 21, 3)), np.zeros((2, 20, 3)))
    with pytest.raises(ValueError, match=r"pred: expected shape \(B, J, 3\)"):
        M.mpjpe(np.zeros((2, 21, 2)), np.zeros((2, 21, 2)))
    with pytest.raises(ValueError, match=r"pred: all points coincide in samples \[1\]"):
        M.procrustes_align(np.stack([np.eye(3), np.ones((3, 3))]), np.stack([np.eye(3)] * 2))
    with pytest.raises(ValueError, match="threshold: expected a positive number"):
        M.f_score(v, v, -0.005)
    with pytest.raises(ValueError, match="reduction: expected 'mean' or 'none'"):
        M.mpjpe(v, v, reduction="sum")
    with pytest.raises(ValueError, match=r"valid: expected shape \(1, 8\)"):
        M.mpjpe(v, v, valid=np.ones((2, 8)))
    with pytest.raises(ValueError, match="none of the n_points=10 samples fell inside"):
        tiny = box((1e-3, 1e-3, 1e-3))
        M.iou(tiny, box((1e-3, 1e-3, 1e-3), shift=(5.0, 5.0, 5.0)), n_points=10, rng=0)
    with pytest.raises(ValueError, match=r"pred_vertices\[1\]: expected shape \(N, 3\)"):
        M.dhm_errors(v[None], v[None], [v, v[:, :2]], [v, v])


# --- dense correspondence ---------------------------------------------------------------------
def _two_triangles():
    faces = np.array([[0, 1, 2], [1, 3, 2]])
    true_template = np.array([[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0], [0.01, 0.01, 0]], float)
    return faces, true_template


def test_correspondence_error_known_offsets():
    """Vertices at known template locations, moved by 1, 2, 3 and 10 mm off the true hand."""
    from phrit.benchmarks.metrics import correspondence_error

    faces, true_template = _two_triangles()
    face = np.array([0, 1, 0, 1])
    bary = np.array([[1, 0, 0], [0, 0.5, 0.5], [1 / 3] * 3, [0, 1, 0]])
    exact = np.einsum("vk,vkc->vc", bary, true_template[faces[face]])
    # face 1's (0, 0.5, 0.5) is the midpoint of vertices 3 and 2: (0.005, 0.01, 0)
    np.testing.assert_allclose(exact[1], [0.005, 0.01, 0])
    offsets = np.array([1.0, 2.0, 3.0, 10.0]) * 1e-3
    moved = exact + offsets[:, None] * np.array([0.0, 0.0, 1.0])
    got = correspondence_error(moved, face, bary, faces, true_template)
    assert got["corr_mean_mm"] == pytest.approx(4.0)
    assert got["corr_p95_mm"] == pytest.approx(np.percentile([1, 2, 3, 10], 95))  # 8.95
    zero = correspondence_error(exact, face, bary, faces, true_template)
    assert zero["corr_mean_mm"] == pytest.approx(0.0, abs=1e-12)


def test_vertex_locations_give_each_template_vertex_back():
    from phrit.benchmarks.metrics import correspondence_error, vertex_locations

    faces, true_template = _two_triangles()
    face, bary = vertex_locations(faces, 4)
    np.testing.assert_array_equal(face, [0, 0, 0, 1])
    np.testing.assert_array_equal(bary.argmax(1), [0, 1, 2, 1])
    shifted = true_template + [0.0, 0.0, 0.002]
    got = correspondence_error(shifted, face, bary, faces, true_template)
    assert got["corr_mean_mm"] == pytest.approx(2.0) and got["corr_p95_mm"] == pytest.approx(2.0)
    with pytest.raises(ValueError, match="vertex 4 is in no face"):
        vertex_locations(faces, 5)


def test_correspondence_error_bad_inputs_are_named():
    from phrit.benchmarks.metrics import correspondence_error

    faces, true_template = _two_triangles()
    v = true_template[:2]
    bary = np.full((2, 3), 1 / 3)
    with pytest.raises(ValueError, match=r"face: expected \(2,\) indices below 2"):
        correspondence_error(v, np.array([0, 2]), bary, faces, true_template)
    with pytest.raises(ValueError, match=r"barycentric: expected finite \(2, 3\)"):
        correspondence_error(v, np.array([0, 1]), bary[:, :2], faces, true_template)
    with pytest.raises(ValueError, match="template_faces: expected .* below 3"):
        correspondence_error(v, np.array([0, 1]), bary, faces, true_template[:3])
