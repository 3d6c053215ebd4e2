"""Fitting the MANO-format layer to vertices, keypoints and points (phrit.mano.fit), on the small
synthetic MANO-format model."""

from __future__ import annotations

import pytest
import torch

from phrit.mano import (
    ManoLayer,
    fit_to_keypoints,
    fit_to_points,
    fit_to_vertices,
)
from tests.helpers import NUM_BETAS, rand_params


# --- fitting ------------------------------------------------------------------------------
def test_fit_to_vertices_recovers_known_parameters(model):
    layer = ManoLayer(model, flat_hand_mean=False)
    p = {k: v.float() for k, v in rand_params(3, 14, scale=0.4).items()}
    p["betas"] = p["betas"].clamp(-2, 2)
    with torch.no_grad():
        target = layer(**p)
    fit = fit_to_vertices(layer, target.vertices)
    assert fit.pose.shape == (3, 48) and fit.betas.shape == (3, NUM_BETAS)
    assert fit.trans.shape == (3, 3) and fit.mean_error.shape == (3,)
    err = (fit.vertices - target.vertices).norm(dim=-1).mean(-1)
    assert (err < 1e-4).all(), err
    torch.testing.assert_close(fit.mean_error, err)
    # the returned pose is the registration form: it reproduces the fitted vertices
    reg = fit.registrations()[1]
    rec = layer.forward_registration(reg).vertices[0]
    assert (rec - fit.vertices[1]).abs().max() < 1e-6
    assert set(reg) == {"pose", "betas", "trans", "v", "J_transformed"}


def test_fit_to_vertices_hard_poses_float32_and_fixed_betas(model):
    """Large articulations and arbitrary global rotations still converge from the Kabsch
    start; a float32 layer reaches the same accuracy; fit_betas=False keeps given betas."""
    layer = ManoLayer(model)
    p = {k: v.float() for k, v in rand_params(6, 18, scale=0.8).items()}
    p["global_orient"] = 2.0 * p["global_orient"]
    with torch.no_grad():
        target = layer(**p).vertices
    fit = fit_to_vertices(layer, target)
    assert (fit.mean_error < 1e-4).all(), fit.mean_error
    fixed = fit_to_vertices(layer, target, init={"betas": p["betas"]}, fit_betas=False)
    torch.testing.assert_close(fixed.betas, p["betas"], rtol=0, atol=0)
    assert (fixed.mean_error < 1e-4).all(), fixed.mean_error


def test_fit_to_vertices_left_hand(model):
    layer = ManoLayer(model, dtype=torch.float64)
    p = rand_params(2, 15, scale=0.3)
    with torch.no_grad():
        target = layer(**p, is_left=True).vertices
    fit = fit_to_vertices(layer, target, is_left=True)
    assert (fit.mean_error < 1e-4).all(), fit.mean_error


def test_fit_to_keypoints_then_points(model):
    layer = ManoLayer(model, dtype=torch.float64)
    p = rand_params(2, 16, scale=0.25)
    p["betas"] = 0.5 * p["betas"]
    with torch.no_grad():
        target = layer(**p)
    kp = fit_to_keypoints(layer, target.keypoints)
    assert (kp.mean_error < 1e-3).all(), kp.mean_error
    # correspondence-free: shuffled vertices as the point cloud, initialised from keypoints
    perm = torch.randperm(target.vertices.shape[1], generator=torch.Generator().manual_seed(0))
    points = target.vertices[:, perm]
    fit = fit_to_points(layer, points, init=kp)
    v2v = (fit.vertices - target.vertices).norm(dim=-1).mean(-1)
    v2v_init = (kp.vertices - target.vertices).norm(dim=-1).mean(-1)
    assert (v2v_init > 1e-3).all()  # keypoints leave twist and shape open ...
    assert (v2v < 1e-4).all(), v2v  # ... the surface pins them down
    assert (fit.mean_error < 1e-4).all(), fit.mean_error
    torch.testing.assert_close(fit.mean_error, 0.5 * (v2v + v2v), atol=1e-6, rtol=0)


def test_fit_to_points_one_sided_scan_needs_normals_and_trimming(tiny_world):
    """A one-sided point set (the vertices facing one way along the hand's thin axis), the
    start 7 mm towards it: plain two-way ICP stays there (the points, midway between the two
    faces of each finger, pull on both); with the points' normals and trimming it comes back."""
    from phrit.mano.fit import _vertex_normals

    layer = ManoLayer(tiny_world / "mano" / "MANO_RIGHT.pkl", dtype=torch.float64)
    p = rand_params(1, 22, scale=0.15)
    p["betas"] = 0.5 * p["betas"][:, : layer.num_betas]
    with torch.no_grad():
        truth = layer(**p)
    v = truth.vertices
    normals = _vertex_normals(v, layer.faces_right, None)
    view = torch.linalg.svd(v[0] - v[0].mean(0), full_matrices=False)[2][2]
    seen = normals[0] @ view > 0.2
    init = {"pose": layer.full_pose(p["global_orient"], p["hand_pose"]), "betas": p["betas"]}
    init["trans"] = p["transl"] + 0.007 * view

    def error_mm(**kw) -> float:
        fit = fit_to_points(layer, v[:, seen], init=init, rounds=10, **kw)
        return float((fit.vertices - v).norm(dim=-1).mean() * 1000)

    assert error_mm() > 10.0  # the start is 7 mm off: the known local minimum, and worse
    assert error_mm(trim=4.0, target_normals=normals[:, seen]) < 2.5  # 1.5 (unseen side free)
    with pytest.raises(ValueError, match="target_normals: expected shape"):
        fit_to_points(layer, v[:, seen], target_normals=normals)
    with pytest.raises(ValueError, match="trim: expected a positive factor"):
        fit_to_points(layer, v, trim=0.0)


def test_fit_errors_name_the_input(layer64):
    nv = layer64.num_vertices
    with pytest.raises(ValueError, match=rf"target_vertices: expected shape \(B, {nv}, 3\)"):
        fit_to_vertices(layer64, torch.zeros(1, nv - 1, 3))
    bad = torch.zeros(2, nv, 3)
    bad[1, 5, 0] = float("inf")
    with pytest.raises(ValueError, match="target_vertices: NaN or inf at sample index 1"):
        fit_to_vertices(layer64, bad)
    with pytest.raises(ValueError, match="pose_prior_weight"):
        fit_to_vertices(layer64, torch.zeros(1, nv, 3), pose_prior_weight=-1.0)
    with pytest.raises(ValueError, match=r"init\['pose'\]: expected shape \(1, 48\)"):
        fit_to_vertices(layer64, torch.zeros(1, nv, 3), init={"pose": torch.zeros(1, 45)})
    with pytest.raises(ValueError, match=r"target_points: expected shape \(B, N, 3\)"):
        fit_to_points(layer64, torch.zeros(10, 3))
