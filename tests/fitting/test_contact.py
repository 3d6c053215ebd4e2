"""Hand–object contact (phrit.fitting.contact): the objects' signed distances and surface samples,
the penetration and prior terms, the mesh SDF of an LBS hand, placement, the push-out of a PHRIT
and an LBS hand, and the input checks."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from phrit.fitting.contact import (
    Box,
    MeshObject,
    Sphere,
    cylinder,
    intersection_volume,
    keypoint_prior,
    mesh_signed_distance,
    penetration_depth,
    penetration_loss,
    place_object,
    push_out,
    push_out_lbs,
)


@pytest.fixture(scope="module")
def layer(trained_run):
    from phrit.layer.model import HandModel

    ckpt = Path(trained_run["log_dir"]) / "checkpoints" / "last.ckpt"
    return HandModel.from_checkpoint(ckpt, resolution=32)


def _pressed_sphere(vertices: torch.Tensor, normals: np.ndarray, index: int, depth: float):
    """A 2 cm sphere pressed ``depth`` into the mesh at vertex ``index`` along its normal."""
    anchor = vertices[index].double().numpy()
    return place_object(Sphere(np.zeros(3), 0.02), vertices, anchor, normals[index], depth)


# -- objects -----------------------------------------------------------------------------------
def test_sphere_sdf_and_surface_samples():
    s = Sphere([0.1, -0.2, 0.3], 0.05)
    p = torch.tensor([[0.1, -0.2, 0.3], [0.1, -0.2, 0.37], [0.13, -0.2, 0.3]], dtype=torch.float64)
    assert torch.allclose(s.sdf(p), torch.tensor([-0.05, 0.02, -0.02], dtype=torch.float64))
    pts = s.sample_surface(4000, seed=1)
    assert pts.shape == (4000, 3) and pts.dtype == torch.float64
    assert torch.allclose(s.sdf(pts), torch.zeros(4000, dtype=torch.float64), atol=1e-12)
    # uniform on the sphere: the mean is the centre, each coordinate's variance r²/3
    assert np.allclose(pts.mean(0).numpy(), s.centre, atol=0.003)
    assert np.allclose(pts.var(0).numpy(), 0.05**2 / 3, rtol=0.1)
    assert s.support([0.0, 1.0, 0.0]) == 0.05
    assert np.allclose(s.bounds, [[0.05, -0.25, 0.25], [0.15, -0.15, 0.35]])


def test_box_sdf_known_values():
    b = Box([0.0, 0.0, 0.0], [0.01, 0.02, 0.03])
    p = torch.tensor(
        [[0.0, 0.0, 0.0], [0.008, 0.0, 0.0], [0.02, 0.0, 0.0], [0.02, 0.03, 0.0]],
        dtype=torch.float64,
    )
    want = torch.tensor([-0.01, -0.002, 0.01, math.hypot(0.01, 0.01)], dtype=torch.float64)
    assert torch.allclose(b.sdf(p), want)
    pts = b.sample_surface(500, seed=0)
    assert b.sdf(pts).abs().max() < 1e-12
    assert math.isclose(b.support([0.6, 0.0, 0.8]), 0.6 * 0.01 + 0.8 * 0.03)


def test_cylinder_mesh_sdf():
    c = cylinder([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], 0.01, 0.1, sections=64)
    p = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 0.02], [0.07, 0.0, 0.0]], dtype=torch.float64)
    d = c.sdf(p)
    # the 64-gon's inradius is r cos(π/64), 12 µm inside the circle; (0, 0, 2 cm) faces a corner
    want = torch.tensor([-0.01 * math.cos(math.pi / 64), 0.01, 0.02], dtype=torch.float64)
    assert torch.allclose(d, want, rtol=0, atol=1e-9)
    assert np.allclose(c.bounds, [[-0.05, -0.01, -0.01], [0.05, 0.01, 0.01]], atol=1e-9)
    pts = c.sample_surface(300)
    assert c.sdf(pts).abs().max() < 2e-9  # |d| is floored at 1 nm (a finite gradient)
    moved = c.moved([0.0, 0.5, 0.0])
    assert torch.allclose(moved.sdf(p + torch.tensor([0.0, 0.5, 0.0])), d, atol=1e-12)


def test_intersection_volume_of_a_half_ball():
    """Ball ∩ half-space x < 0: half the ball, (2/3) π r³."""
    s = Sphere([0.0, 0.0, 0.0], 0.03)
    vol = intersection_volume(
        lambda q: q[:, 0] < 0, s, np.array([[-1.0, -1, -1], [1.0, 1, 1]]), 40_000, seed=0
    )
    want = 2 / 3 * math.pi * 0.03**3 * 1e6  # cm³
    assert abs(vol - want) < 0.03 * want
    far = np.array([[0.5, 0.5, 0.5], [0.6, 0.6, 0.6]])  # boxes apart: nothing shared
    assert intersection_volume(lambda q: q[:, 0] < 1, s, far, 100) == 0.0


# -- terms -------------------------------------------------------------------------------------
def test_penetration_depth_of_points_at_known_depth():
    s = Sphere([0.0, 0.0, 0.0], 0.02)
    depth = torch.tensor([0.0005, 0.003, 0.008, -0.004], dtype=torch.float64)  # < 0: outside
    pts = torch.zeros(4, 3, dtype=torch.float64)
    pts[:, 2] = 0.02 - depth
    got = penetration_depth(s.sdf(pts))
    assert torch.allclose(got, depth.clamp_min(0), atol=1e-12)
    # mm²: (0.25 + 9 + 64) / 4, and the mean over a set of 8 of which these were evaluated
    assert math.isclose(float(penetration_loss(s.sdf(pts))), 73.25 / 4, rel_tol=1e-9)
    assert math.isclose(float(penetration_loss(s.sdf(pts), 8)), 73.25 / 8, rel_tol=1e-9)


def test_keypoint_prior_known_values():
    torch.manual_seed(0)
    k0 = torch.randn(21, 3, dtype=torch.float64) * 0.05
    assert float(keypoint_prior(k0, k0)) == 0.0
    shift = torch.tensor([0.003, 0.0, -0.004], dtype=torch.float64)  # 5 mm: bones unchanged
    assert math.isclose(float(keypoint_prior(k0 + shift, k0)), 25.0, rel_tol=1e-9)
    from phrit.layer.skeleton import bone_lengths

    grown = k0 * 1.1  # about the origin: every bone 10 % longer, keypoints move too
    move = (0.1 * k0).square().sum(-1).mean() * 1e6
    bones = (0.1 * bone_lengths(k0)).square().mean() * 1e6
    assert math.isclose(float(keypoint_prior(grown, k0, 0.0)), float(move), rel_tol=1e-9)
    assert math.isclose(
        float(keypoint_prior(grown, k0, 2.0)), float(move + 2 * bones), rel_tol=1e-9
    )


def test_mesh_signed_distance_values_and_gradients():
    m = trimesh.creation.icosphere(subdivisions=4, radius=0.02)
    v = torch.tensor(m.vertices, dtype=torch.float64, requires_grad=True)
    dirs = torch.tensor([[0.0, 0.0, 1.0], [0.6, 0.8, 0.0], [-1.0, 0.0, 0.0]], dtype=torch.float64)
    p = dirs * torch.tensor([[0.03], [0.015], [0.021]], dtype=torch.float64)
    p.requires_grad_(True)
    d = mesh_signed_distance(p, v, m.faces)
    assert torch.allclose(d, torch.tensor([0.01, -0.005, 0.001], dtype=torch.float64), atol=1e-4)
    # moving the mesh by t changes each distance by -n·t: the vertex gradients sum to -n;
    # the point gradient is +n (n the outward normal at the closest point, ~ the direction)
    for i in range(3):
        gv, gp = torch.autograd.grad(d[i], (v, p), retain_graph=True)
        assert torch.allclose(gv.sum(0), -dirs[i], atol=0.02)
        assert torch.allclose(gp[i], dirs[i], atol=0.02)


def test_place_object_reaches_the_depth():
    """A ball pressed onto a flat slab of points: its deepest point is ``depth`` below."""
    g = np.linspace(-0.05, 0.05, 41)
    x, y = np.meshgrid(g, g)
    slab = torch.tensor(np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], 1))
    s = place_object(Sphere(np.zeros(3), 0.02), slab, [0.0, 0.0, 0.0], [0.0, 0.0, 2.0], 0.006)
    assert np.allclose(s.centre, [0.0, 0.0, 0.014], atol=1e-6)
    b = place_object(Box(np.zeros(3), [0.01] * 3), slab, [0.01, 0.0, 0.0], [0, 0, -1], 0.004)
    assert np.allclose(b.centre, [0.01, 0.0, -0.006], atol=1e-6)


# -- the push-out --------------------------------------------------------------------------------
def test_push_out_reduces_penetration(layer):
    kp = layer.rest_keypoints.double()
    with torch.no_grad():
        out = layer(kp[None])
    verts = out.vertices[0].double()
    mesh = trimesh.Trimesh(verts.numpy(), out.faces.numpy(), process=False)
    tip = int((verts - kp[8]).norm(dim=-1).argmin())  # the index fingertip
    ball = _pressed_sphere(verts, mesh.vertex_normals, tip, 0.004)
    pts = ball.sample_surface(400, seed=0)
    r = push_out(layer, kp, pts, 25, ball, lr=4e-4, volume_points=4000)
    assert math.isclose(r.before.hand_depth_mm, 4.0, abs_tol=1e-3)
    assert r.before.max_depth_mm > 1.0 and r.before.volume_cm3 > 0
    assert r.after.hand_depth_mm < 0.5 * r.before.hand_depth_mm
    assert r.after.max_depth_mm < 0.5 * r.before.max_depth_mm
    assert r.after.volume_cm3 < 0.5 * r.before.volume_cm3
    assert 0 < r.displacement_mm < 10
    assert r.keypoints.shape == (21, 3) and r.steps == 25 and r.seconds > 0
    assert r.vertices_after.shape == r.vertices_before.shape == tuple(verts.shape)


def test_push_out_lbs_reduces_penetration(tiny_world):
    from phrit.mano import ManoLayer

    mano = ManoLayer(tiny_world / "mano" / "MANO_RIGHT.pkl", dtype=torch.float64)
    params = {"pose": torch.zeros(1, 48), "betas": torch.zeros(1, 10), "trans": torch.zeros(1, 3)}
    with torch.no_grad():
        out = mano(pose=params["pose"], betas=params["betas"])
    verts = out.vertices[0]
    mesh = trimesh.Trimesh(verts.numpy(), mano.faces().numpy(), process=False)
    tip = int(mano.tip_vertex_ids[1])  # the index fingertip
    ball = _pressed_sphere(verts, mesh.vertex_normals, tip, 0.004)
    pts = ball.sample_surface(400, seed=0)
    r = push_out_lbs(mano, params, pts, 40, ball, volume_points=4000)
    assert math.isclose(r.before.hand_depth_mm, 4.0, abs_tol=1e-3)
    assert r.before.max_depth_mm > 1.0
    assert r.after.hand_depth_mm < 0.5 * r.before.hand_depth_mm
    assert r.after.max_depth_mm < 0.5 * r.before.max_depth_mm
    assert 0 < r.displacement_mm < 10


# -- input checks --------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: Sphere([0, 0, 0], 0.0), "radius"),
        (lambda: Sphere([0, 0, 0], -0.01), "radius"),
        (lambda: Sphere([0, 0, 0], float("nan")), "radius"),
        (lambda: Sphere([0, 0], 0.01), r"centre: expected shape \(3,\)"),
        (lambda: Sphere([0, float("nan"), 0], 0.01), "centre: contains NaN"),
        (lambda: Box([0, 0, 0], [0.01, 0.0, 0.01]), "half_extents"),
        (lambda: cylinder([0, 0, 0], [0, 0, 0], 0.01, 0.05), "axis"),
        (lambda: cylinder([0, 0, 0], [0, 0, 1], 0.01, -0.05), "height"),
    ],
)
def test_bad_objects_raise_naming_the_input(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_open_mesh_object_is_refused():
    m = trimesh.creation.icosphere(subdivisions=1)
    with pytest.raises(ValueError, match="cup"):
        MeshObject(m.vertices, m.faces[:-1], name="cup")


def test_bad_points_raise_naming_the_input():
    s = Sphere([0, 0, 0], 0.01)
    pts = torch.zeros(5, 3)
    pts[3, 1] = float("nan")
    with pytest.raises(ValueError, match=r"points: non-finite .* index 3"):
        s.sdf(pts)
    with pytest.raises(ValueError, match=r"points: expected a floating \(N, 3\)"):
        s.sdf(torch.zeros(5, 2))
    with pytest.raises(ValueError, match="points"):
        mesh_signed_distance(torch.zeros(0, 3), torch.zeros(3, 3), [[0, 1, 2]])


def test_bad_push_out_arguments_raise(layer):
    kp = layer.rest_keypoints
    ball = Sphere(kp[8].double().numpy(), 0.01)
    pts = ball.sample_surface(50)
    bad = pts.clone()
    bad[7] = float("inf")
    with pytest.raises(ValueError, match="object_points: non-finite"):
        push_out(layer, kp, bad, 5, ball)
    with pytest.raises(ValueError, match=r"keypoints: expected a floating \(21, 3\)"):
        push_out(layer, kp[:20], pts, 5, ball)
    nan_kp = kp.clone()
    nan_kp[4, 0] = float("nan")
    with pytest.raises(ValueError, match="keypoints: keypoint 4 is not finite"):
        push_out(layer, nan_kp, pts, 5, ball)
    with pytest.raises(ValueError, match="steps"):
        push_out(layer, kp, pts, 0, ball)
    with pytest.raises(ValueError, match="lr"):
        push_out(layer, kp, pts, 5, ball, lr=-1.0)
    with pytest.raises(ValueError, match="direction"):
        place_object(ball, torch.zeros(4, 3), [0, 0, 0], [0, 0, 0], 0.005)
    with pytest.raises(ValueError, match="depth"):
        place_object(ball, torch.zeros(4, 3), [0, 0, 0], [0, 0, 1], 0.0)


# -- the example script --------------------------------------------------------------------------
SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "contact_example.py"


def _run_script(*args: str):
    import os
    import subprocess
    import sys

    env = dict(os.environ, PYTHONPATH=str(SCRIPT.parents[1] / "src"), OMP_NUM_THREADS="1")
    return subprocess.run(
        [sys.executable, str(SCRIPT), *args], capture_output=True, text=True, env=env
    )


def test_contact_example_reports_a_missing_world_in_one_line(tmp_path):
    r = _run_script("--checkpoint", "x.ckpt", "--world", str(tmp_path), "--out", str(tmp_path))
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0
    assert r.stderr.startswith("contact_example: error: --world:")
    assert "test_keypoints.json not found" in r.stderr


def _example_module():
    import importlib.util

    spec = importlib.util.spec_from_file_location("contact_example", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _flat_hand(flex: float = 0.0) -> np.ndarray:
    """A right hand's keypoints (21, 3): the palm in the xy plane facing +z, the fingers along
    +y, every finger joint flexed by ``flex`` radians towards the palm (+z)."""
    kp = np.zeros((21, 3))
    for f, x in enumerate([0.04, 0.03, 0.01, -0.01, -0.03]):
        base = np.array([x, 0.08 if f else 0.03, 0.0])
        kp[1 + 4 * f] = base
        direction, point = np.array([0.0, 1.0, 0.0]), base
        for j in range(2, 5):
            angle = flex * (j - 1)
            direction = np.array([0.0, np.cos(angle), np.sin(angle)])
            point = point + 0.025 * direction
            kp[4 * f + j] = point
    return kp


def test_contact_example_pad_direction_and_straightest_hand():
    ex = _example_module()
    flat, bent = _flat_hand(), _flat_hand(np.pi / 4)
    assert np.allclose(ex.pad_direction(flat, 10, 11), [0.0, 0.0, 1.0])
    # the middle phalanx of the bent hand points along (0, cos 90°, sin 90°): its pad faces -y
    assert np.allclose(ex.pad_direction(bent, 10, 11), [0.0, -1.0, 0.0], atol=1e-12)
    assert ex.straightest({"a": bent.tolist(), "b": flat.tolist()}) == "b"
