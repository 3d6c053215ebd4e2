"""The simulated scanner: what cameras see, noise along the ray, the wrist cut, PCA normals."""

import numpy as np
import trimesh

from phrit.world.scanner import ScannerConfig, estimate_normals, fibonacci_directions, scan_surface


def _sphere_keypoints(r):
    kp = np.zeros((21, 3))
    kp[9] = [0.0, 0.0, r]  # the "hand axis" (wrist -> middle MCP) along +z
    return kp


def test_cameras_all_round_see_a_whole_sphere_and_noise_runs_along_the_rays():
    s = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    cfg = ScannerConfig(cameras=8, noise_std=2e-4, crop_mm=None)
    scan = scan_surface(s.vertices, s.faces, _sphere_keypoints(0.05), np.random.default_rng(0), cfg)
    assert len(scan.points) == len(s.vertices) and len(scan.faces) == len(s.faces)
    offset = scan.points - s.vertices[scan.source]
    # along the ray from a camera 0.5 m away: nearly radial on a 5 cm sphere facing it
    radial = np.abs((offset * s.vertex_normals[scan.source]).sum(1))
    assert np.std(np.linalg.norm(offset, axis=1)) > 0
    assert radial.sum() / np.linalg.norm(offset, axis=1).sum() > 0.8
    assert 1.5e-4 < np.sqrt((offset**2).sum(1).mean()) < 2.5e-4


def test_one_camera_sees_one_side_only():
    s = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    cfg = ScannerConfig(cameras=1, noise_std=0.0, crop_mm=None, max_incidence_deg=89.0)
    scan = scan_surface(s.vertices, s.faces, _sphere_keypoints(0.05), np.random.default_rng(1), cfg)
    # from 0.5 m a 5 cm sphere shows a cap of a little under half its surface
    assert 0.35 < len(scan.points) / len(s.vertices) < 0.5
    np.testing.assert_allclose(scan.points, s.vertices[scan.source], atol=1e-12)


def test_a_hidden_inner_sphere_is_not_scanned():
    outer = trimesh.creation.icosphere(subdivisions=2, radius=0.05)
    inner = trimesh.creation.icosphere(subdivisions=2, radius=0.02)
    both = trimesh.util.concatenate([outer, inner])
    cfg = ScannerConfig(cameras=6, noise_std=0.0, crop_mm=None)
    scan = scan_surface(
        both.vertices, both.faces, _sphere_keypoints(0.05), np.random.default_rng(2), cfg
    )
    assert scan.source.max() < len(outer.vertices)  # no inner vertex seen
    assert len(scan.points) == len(outer.vertices)


def test_the_wrist_cut_removes_what_lies_behind_it():
    s = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    cfg = ScannerConfig(cameras=0, noise_std=0.0, crop_mm=(-10.0, -10.0))
    scan = scan_surface(s.vertices, s.faces, _sphere_keypoints(0.05), np.random.default_rng(3), cfg)
    assert scan.points[:, 2].min() > -0.010
    assert (s.vertices[:, 2] > -0.010).sum() == len(scan.points)


def test_pca_normals_match_a_sphere_and_face_the_camera():
    d = fibonacci_directions(2000)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    assert np.abs(d.mean(0)).max() < 0.01  # spread evenly
    n = estimate_normals(0.05 * d, d, k=10)
    assert np.min((n * d).sum(1)) > 0.99
