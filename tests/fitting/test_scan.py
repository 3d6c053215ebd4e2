"""Tests of the scan fitter (phrit.fitting.scan): known answers on scans made by the models
themselves, in arbitrary placement, millimetres and mirrored, and every bad input's error."""

from __future__ import annotations

import json
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from phrit.fitting.scan import (
    MIN_SCAN_POINTS,
    TIP_FAR_MM,
    ScanFitConfig,
    ScanFitError,
    ScanFitWarning,
    check_fit,
    fit_lbs,
    fit_phrit,
    fit_quality,
    is_closed,
    load_scan,
    orient_faces,
    prepare_scan,
    registration_keypoints,
    select_inliers,
    vertex_normals,
)
from phrit.formats.ply import write_ply
from phrit.mano import ManoLayer

#: A quick protocol for tests (fewer points and steps; the same code).
FAST = ScanFitConfig(
    num_points=800,
    steps=40,
    icp_rounds=12,
    search_iters=8,
    placement_candidates=2,
    start_poses=("mean",),
)


@pytest.fixture(scope="module")
def lbs(tiny_world) -> ManoLayer:
    return ManoLayer(tiny_world / "mano" / "MANO_RIGHT.pkl", dtype=torch.float64)


def _lbs_hand(layer: ManoLayer, seed: int = 0):
    """A posed, shaped MANO-format hand (vertices (V, 3) m) and its keypoints, parameters."""
    rng = np.random.default_rng(seed)
    pose = torch.cat([torch.zeros(3, dtype=torch.float64), layer.hands_mean])[None].clone()
    pose[0, 3:] += torch.as_tensor(rng.normal(0, 0.15, 45))
    betas = torch.as_tensor(rng.normal(0, 0.5, (1, layer.num_betas)))
    with torch.no_grad():
        out = layer(pose=pose, betas=betas)
    return out.vertices[0].numpy(), out.keypoints[0].numpy()


def _placed(vertices: np.ndarray, seed: int = 1, scale: float = 1.0, left: bool = False):
    """The vertices under a random rotation and translation, scaled (file units), mirrored."""
    rot = Rotation.random(random_state=seed).as_matrix()
    v = vertices @ rot.T + np.array([0.3, -0.2, 0.5])
    if left:
        v = v * np.array([-1.0, 1.0, 1.0])
    return v * scale


def _vertex_error_mm(fit_vertices: np.ndarray, true_vertices: np.ndarray) -> float:
    return float(np.linalg.norm(fit_vertices - true_vertices, axis=1).mean() * 1000)


# --- the LBS model, scan-only -----------------------------------------------------------------
def test_lbs_scan_only_recovers_a_placed_millimetre_hand(lbs):
    verts, _ = _lbs_hand(lbs)
    faces = lbs.faces().numpy()
    scan = prepare_scan(_placed(verts, scale=1000.0), faces=faces, name="mm-scan")
    assert scan.scale == pytest.approx(1e-3)  # millimetres detected
    fit = fit_lbs(lbs, scan, config=FAST)
    back = scan.from_file_frame(_placed(verts, scale=1000.0))  # truth in the fitting frame
    assert fit.quality.v2s_scan_to_fit_mm < 1.0  # from ~5 mm after the rigid placement
    assert fit.quality.explained > 0.99
    assert _vertex_error_mm(fit.vertices, back) < 5.0  # ICP slides a little


def test_a_forearm_does_not_drag_the_placed_hand_up_the_arm(lbs):
    """The mean-pose hand's own surface plus a 12 cm forearm (an elliptic cylinder below its
    wrist, as many points per area): with ``arm_cut_mm`` the placement puts the model's wrist
    on the hand's wrist; without it the arm's points pull the hand onto the arm."""
    from phrit.benchmarks.metrics import sample_surface
    from phrit.fitting.scan import place_lbs

    pose = torch.cat([torch.zeros(3, dtype=torch.float64), lbs.hands_mean])[None]
    with torch.no_grad():
        out = lbs(pose=pose)
    v, j = out.vertices[0].numpy(), out.joints[0].numpy()
    hand, hand_n = sample_surface(v, lbs.faces().numpy(), 6000, rng=0)
    axis = (j[4] - j[0]) / np.linalg.norm(j[4] - j[0])
    side = np.cross(axis, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    up = np.cross(axis, side)
    rng = np.random.default_rng(0)
    n_arm = 3000
    phi, along = rng.uniform(0, 2 * np.pi, n_arm), rng.uniform(0.0, 0.12, n_arm)
    ring = np.cos(phi)[:, None] * side * 0.03 + np.sin(phi)[:, None] * up * 0.02
    arm = j[0] - along[:, None] * axis + ring
    arm_n = ring / np.linalg.norm(ring, axis=1, keepdims=True)
    rot = Rotation.random(random_state=3).as_matrix()
    pts = np.concatenate([hand, arm]) @ rot.T
    nrm = np.concatenate([hand_n, arm_n]) @ rot.T
    errors = {}
    for cut in (None, 15.0):
        scan = prepare_scan(pts, nrm, name="arm")
        config = replace(FAST, arm_cut_mm=cut, start_poses=("mean",))
        params = place_lbs(lbs, scan, config=config)
        with torch.no_grad():
            wrist = lbs(pose=params["pose"], betas=params["betas"], transl=params["trans"])
        errors[cut] = np.linalg.norm(wrist.joints[0, 0].numpy() - rot @ j[0]) * 1000
    assert errors[15.0] < 5.0  # mm: on the hand's wrist
    assert errors[None] > 10.0  # dragged up the arm


def test_placement_candidates_are_every_start_annealed_best_first_and_place_lbs_keeps_the_first(
    lbs,
):
    """Scan-only: the ``placement_candidates`` best rigid placements of each start pose, annealed
    and named by its pose, sorted by placement error; the known hand is placed within a few mm
    by the best (what :func:`place_lbs` refines)."""
    from phrit.fitting.scan import _lbs_eval, _lbs_to_world, placement_candidates

    verts, _ = _lbs_hand(lbs, seed=5)
    target = _placed(verts, seed=6)
    scan = prepare_scan(target, faces=lbs.faces().numpy(), name="cands")
    config = replace(FAST, start_poses=("mean", "flat"), placement_candidates=1)
    found = placement_candidates(lbs, scan, config=config)
    assert sorted(c[1] for c in found) == ["flat", "mean"]
    errors = [c[0] for c in found]
    assert errors == sorted(errors) and errors[-1] > errors[0]  # best first; the starts differ
    _, _, frame, params, _ = found[0]
    best = _lbs_to_world(lbs, params, frame)
    with torch.no_grad():
        v, _ = _lbs_eval(lbs, best["pose"], best["betas"], best["trans"])
    assert _vertex_error_mm(scan.to_file_frame(v[0].numpy()), target) < 10.0  # the hand found


def test_fist_start_bends_every_joint_by_its_angle_towards_the_palm(lbs):
    """The "fist" start pose turns each finger's MCP bone by exactly its fist angle (the
    joints move rigidly, whatever the skinning), towards the palm (the side the model's mean
    pose bends to); every joint turns by its angle about an axis across its rest bone; the
    thumb's base turns across the palm, its tip to the palm's side and across it."""
    from phrit.fitting.scan import (
        _CHAIN_TIPS,
        _CHAINS,
        FIST_FINGER_DEG,
        FIST_THUMB_DEG,
        START_POSES,
    )

    def posed(hand_pose):
        pose = torch.cat([torch.zeros(3, dtype=torch.float64), hand_pose])[None]
        with torch.no_grad():
            out = lbs(pose=pose)
        return out.joints[0].numpy(), out.keypoints[0].numpy()

    def angle(a, b):
        return np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))

    rest_j, rest_k = posed(START_POSES["flat"](lbs))
    mean_j, mean_k = posed(START_POSES["mean"](lbs))
    hand_pose = START_POSES["fist"](lbs)
    fist_j, fist_k = posed(hand_pose)
    hand_pose = hand_pose.numpy().reshape(15, 3)
    long_axis = rest_j[4] - rest_j[0]
    normal = (mean_k[[8, 12, 16, 20]] - rest_k[[8, 12, 16, 20]]).mean(0)
    normal -= (normal @ long_axis) / (long_axis @ long_axis) * long_axis
    for finger, (chain, tip) in enumerate(zip(_CHAINS, _CHAIN_TIPS, strict=True)):
        degrees = FIST_THUMB_DEG if finger == 0 else FIST_FINGER_DEG
        rest = [*rest_j[list(chain)], rest_k[tip]]
        fist = [*fist_j[list(chain)], fist_k[tip]]
        if finger > 0:  # the MCP bone (the thumb's base turns about the hand's axis instead)
            turn = angle(rest[1] - rest[0], fist[1] - fist[0])
            assert turn == pytest.approx(degrees[0], abs=1e-6)
        # every joint turns by its angle about an axis across its own rest bone (MANO's
        # axis-angles are in rest coordinates), for a finger also across the palm's normal
        for level, j in enumerate(chain):
            axis_angle = hand_pose[j - 1]
            assert np.degrees(np.linalg.norm(axis_angle)) == pytest.approx(degrees[level])
            bone = rest[level + 1] - rest[level]
            if finger > 0 or level > 0:
                assert abs(axis_angle @ bone) < 1e-9
            if finger > 0:
                assert abs(axis_angle @ normal) < 1e-9
        # towards the palm: the fist's middle joint is nearer the palm's side than the flat one's
        palmar = (mean_k[tip] - rest_k[tip]) if finger > 0 else (mean_k[8] - rest_k[8])
        assert (fist[2] - rest[2]) @ palmar > 0
    # the thumb's tip moves to the palm's side and across it, towards the little finger
    moved = fist_k[4] - rest_k[4]
    assert moved @ normal > 0 and moved @ (rest_j[7] - rest_j[1]) > 0
    # curled: every fingertip nearer the wrist than in the flat hand
    tips = [8, 12, 16, 20]
    to_wrist = np.linalg.norm(fist_k[tips] - fist_j[0], axis=1)
    assert (to_wrist < np.linalg.norm(rest_k[tips] - rest_j[0], axis=1)).all()


def test_lbs_left_hand_is_the_mirror_of_the_right(lbs):
    verts, _ = _lbs_hand(lbs, seed=3)
    faces = lbs.faces().numpy()
    left_file = _placed(verts, seed=4, left=True)
    scan = prepare_scan(left_file, faces=faces[:, [0, 2, 1]], name="left", is_left=True)
    fit = fit_lbs(lbs, scan, config=FAST)
    in_file = scan.to_file_frame(fit.vertices)
    assert _vertex_error_mm(in_file, left_file) < 6.0  # FAST: 5.7 mm (the default fits closer)
    # the registration is in the left convention: the layer reproduces it with is_left
    reg = fit.registration(scan)
    with torch.no_grad():
        out = lbs(
            pose=reg["pose"][None],
            betas=reg["betas"][None],
            transl=reg["trans"][None],
            is_left=True,
        )
    assert np.abs(out.vertices[0].numpy() - in_file).max() < 1e-6


# --- closed meshes, face winding and what a poor fit is called --------------------------------
def _true_hand(world: Path):
    """A world's first true test hand: its closed mesh (V, 3) m, (F, 3), keypoints (21, 3)."""
    from phrit.formats.ply import read_ply

    path = sorted((world / "truth" / "test").glob("*.ply"))[0]
    mesh = read_ply(path)
    keypoints = json.loads((world / "truth" / "test_keypoints.json").read_text())[path.stem]
    return mesh.vertices.astype(np.float64), mesh.faces.astype(np.int64), np.asarray(keypoints)


def _signed_volume(v: np.ndarray, f: np.ndarray) -> float:
    return float(np.einsum("fi,fi->f", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6)


def test_closed_meshes_are_told_and_wound_outward_whatever_the_corner_order(tiny_world):
    """A true hand is closed; cut open (or one face fewer) it is not, and split seams (every
    face with its own corners) do not open it. Its faces come out wound outward (positive
    volume) and the same, as given, reversed, rotated or with a third of them reversed."""
    v, f, kp = _true_hand(tiny_world)
    assert is_closed(v, f) and not is_closed(v, f[1:])
    tip_cut = f[np.linalg.norm(v[f].mean(1) - kp[8], axis=1) > 0.01]  # index fingertip off
    assert not is_closed(v, tip_cut)
    split = v[f].reshape(-1, 3)
    assert is_closed(split, np.arange(len(split)).reshape(-1, 3))
    outward = orient_faces(v, f)
    assert _signed_volume(v, outward) > 1e-5  # m³: a hand's 200-600 cm³
    some = np.random.default_rng(0).random(len(f)) < 0.3
    mixed = np.where(some[:, None], f[:, ::-1], f)
    for faces in (f[:, ::-1], f[:, [0, 2, 1]], f[:, [1, 2, 0]], mixed):
        assert np.array_equal(orient_faces(v, faces), outward)
    scan = prepare_scan(v, faces=f[:, ::-1], name="inside-out")
    assert scan.closed and np.array_equal(scan.faces, outward)
    assert np.array_equal(scan.normals, vertex_normals(v, outward))  # outward normals
    assert not prepare_scan(v, faces=tip_cut, name="cut").closed


def _lift_index(v: np.ndarray, kp: np.ndarray):
    """The hand with its index finger (the vertices nearest its PIP, DIP and tip keypoints)
    moved 60 mm along the palm's normal, to the side where its tip ends farther from the
    hand: a misplaced finger. Vertices (V, 3), keypoints (21, 3)."""
    from scipy.spatial import cKDTree

    finger = np.isin(cKDTree(kp).query(v)[1], [6, 7, 8])
    normal = np.cross(kp[5] - kp[0], kp[17] - kp[0])
    normal *= 0.06 / np.linalg.norm(normal)
    tree = cKDTree(v)
    shift = max((normal, -normal), key=lambda n: tree.query(kp[8] + n)[0])
    moved_v, moved_kp = v.copy(), kp.copy()
    moved_v[finger] += shift
    moved_kp[[6, 7, 8]] += shift
    return moved_v, moved_kp


def test_a_closed_mesh_poorly_covered_is_a_misfit_naming_the_finger(tiny_world):
    """A fit with the index finger lifted off a closed true hand: a misfit, never a partial
    scan, naming the index (its tip tens of mm from the hand, the others' a few mm); the same
    fit of the hand cut open at the wrist is a partial scan, and the index is still named."""
    v, f, kp = _true_hand(tiny_world)
    fit_v, fit_kp = _lift_index(v, kp)
    closed = prepare_scan(v, faces=f, name="closed")
    q = fit_quality(fit_v, f, closed, 5.0, fit_kp)
    assert q.tips_mm["index"] > 2 * TIP_FAR_MM
    assert all(d < TIP_FAR_MM for name, d in q.tips_mm.items() if name != "index")
    assert q.coverage < 0.97
    config = ScanFitConfig(partial_coverage=0.97)  # above what the bent finger leaves covered
    with pytest.warns(ScanFitWarning) as seen:
        check_fit(q, closed, "LBS fit", config)
    [message] = [str(w.message) for w in seen]
    assert message.startswith(
        f"closed: misfit: only {100 * q.coverage:.0f} % of the LBS fit lies within 5 mm of "
        "the input, a closed mesh (complete: not a partial scan); fingertips farther than "
        f"10 mm from any input point: index {q.tips_mm['index']:.0f} mm"
    )
    assert "partial scan)" not in message.replace("not a partial scan", "")
    with pytest.warns(ScanFitWarning, match=r"closed: misfit: fingertips .*: index \d+ mm"):
        check_fit(q, closed, "LBS fit", ScanFitConfig(partial_coverage=0.5))  # the tip alone
    wrist_cut = f[np.linalg.norm(v[f].mean(1) - kp[0], axis=1) > 0.02]
    cut = prepare_scan(v, faces=wrist_cut, name="cut")
    assert not cut.closed
    q = fit_quality(fit_v, f, cut, 5.0, fit_kp)
    with pytest.warns(ScanFitWarning) as seen:
        check_fit(q, cut, "LBS fit", config)
    messages = [str(w.message) for w in seen]
    assert len(messages) == 2 and not any("misfit" in m for m in messages)
    assert messages[0].startswith("cut: the scan covers only") and "(a partial scan)" in messages[0]
    assert "index" in messages[1] and "did not see" in messages[1]
    assert "thumb" not in messages[1] and "middle" not in messages[1]


# --- bad input ----------------------------------------------------------------------------------
def test_empty_and_tiny_clouds_are_errors():
    with pytest.raises(ScanFitError, match=r"only 0 points"):
        prepare_scan(np.zeros((0, 3)), name="empty")
    with pytest.raises(ScanFitError, match=rf"tiny: only 50 points.*at least {MIN_SCAN_POINTS}"):
        prepare_scan(np.random.default_rng(0).normal(size=(50, 3)) * 0.03, name="tiny")


def test_nan_points_are_an_error_naming_them():
    pts = np.random.default_rng(0).normal(size=(500, 3)) * 0.03
    pts[[7, 9]] = np.nan
    with pytest.raises(ScanFitError, match=r"nan-scan: 2 of 500 points are NaN or inf.*\[7, 9\]"):
        prepare_scan(pts, name="nan-scan")


def test_degenerate_and_wrongly_sized_clouds_are_errors():
    line = np.linspace(0, 0.15, 400)[:, None] * np.array([[1.0, 0.5, 0.2]])
    with pytest.raises(ScanFitError, match="lie on a line"):
        prepare_scan(line, name="line")
    cloud = np.random.default_rng(0).normal(size=(500, 3)) * np.array([0.05, 0.02, 0.01])
    with pytest.raises(ScanFitError, match="cannot tell the units"):
        prepare_scan(cloud * 5000.0, name="huge")  # ~1,100 units long: no unit makes it a hand
    with pytest.raises(ScanFitError, match="wrong units"):
        prepare_scan(cloud, name="mm?", units="mm")


def test_scan_without_normals_gets_estimated_normals_and_fits(lbs):
    verts, _ = _lbs_hand(lbs, seed=7)
    faces = lbs.faces().numpy()
    from phrit.benchmarks.metrics import sample_surface

    pts, _ = sample_surface(verts, faces, 3000, rng=0)
    scan = prepare_scan(_placed(pts), name="bare")
    assert scan.normals_estimated and scan.faces is None
    fit = fit_lbs(lbs, scan, config=FAST)
    assert fit.quality.v2s_scan_to_fit_mm < 0.6
    # after the fit the estimated normals point outward, as the true ones
    true_n = vertex_normals(scan.from_file_frame(_placed(verts)), faces)
    from scipy.spatial import cKDTree

    _, nn = cKDTree(scan.from_file_frame(_placed(verts))).query(scan.points)
    agree = np.einsum("ni,ni->n", scan.normals, true_n[nn]) > 0
    assert agree.mean() > 0.9


def test_outliers_are_set_aside_and_reported(lbs):
    verts, _ = _lbs_hand(lbs, seed=8)
    faces = lbs.faces().numpy()
    from phrit.benchmarks.metrics import sample_surface

    rng = np.random.default_rng(0)
    pts, nrm = sample_surface(verts, faces, 3000, rng=0)
    far = verts.mean(0) + rng.uniform(-0.15, 0.15, (90, 3))  # 3 % far points
    far = far[np.linalg.norm(far - verts.mean(0), axis=1) > 0.12]
    scan = prepare_scan(
        np.concatenate([pts, far]),
        np.concatenate([nrm, rng.normal(size=far.shape)]),
        name="outliers",
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ScanFitWarning)
        # FAST's placement with the default ICP rounds (FAST's 12 stop short on this hand)
        fit = fit_lbs(lbs, scan, config=replace(FAST, icp_rounds=ScanFitConfig.icp_rounds))
    assert fit.quality.outliers >= len(far)
    assert not scan.inlier[len(pts) :].any()
    assert fit.quality.explained == pytest.approx(len(pts) / (len(pts) + len(far)), abs=0.01)
    assert _vertex_error_mm(fit.vertices, verts) < 5.0


def test_select_inliers_by_a_given_hand_mesh(lbs):
    """Scan points within outlier_mm of a given fit are the inliers (points ≤ 5 mm from the
    hand in, a cluster ≥ 20 mm beyond its bounding box out); estimated normals are oriented by
    it; too few inliers is an error naming the scan."""
    verts, _ = _lbs_hand(lbs, seed=3)
    faces = lbs.faces().numpy()
    from phrit.benchmarks.metrics import sample_surface

    rng = np.random.default_rng(1)
    pts, nrm = sample_surface(verts, faces, 2000, rng=0)
    near = pts + rng.uniform(0.0, 0.005, (len(pts), 1)) * nrm  # ≤ 5 mm from the hand
    far = verts.max(0) + 0.02 + rng.uniform(0.0, 0.01, (40, 3))  # ≥ 20 mm from every point
    scan = prepare_scan(np.concatenate([near, far]), None, None, name="offset")
    assert scan.normals_estimated
    select_inliers(scan, verts, faces, ScanFitConfig(outlier_mm=10.0))
    assert scan.inlier[: len(near)].all() and not scan.inlier[len(near) :].any()
    # oriented outwards: the estimated normals now agree with the hand's (PCA signs are random)
    agree = np.einsum("ni,ni->n", scan.normals[: len(near)], nrm) > 0
    assert agree.mean() > 0.95
    with pytest.raises(ScanFitError, match="offset: only 0 scan points"):
        select_inliers(scan, verts + np.array([0.5, 0.0, 0.0]), faces)


@pytest.mark.parametrize("side", [1.0, -1.0], ids=["front", "back"])
def test_partial_scan_fits_and_warns_about_coverage(lbs, side):
    """A one-sided scan (either side of the hand's thin axis) is fitted as well as the whole
    hand -- not pulled onto the seen side -- and the fit says the scan covers only part of it."""
    verts, _ = _lbs_hand(lbs, seed=9)
    faces = lbs.faces().numpy()
    from phrit.benchmarks.metrics import sample_surface

    pts, nrm = sample_surface(verts, faces, 4000, rng=0)
    view = side * np.linalg.svd(verts - verts.mean(0))[2][2]  # the thin axis: one side only
    keep = nrm @ view > 0.2
    scan = prepare_scan(pts[keep], nrm[keep], name="one-side")
    with pytest.warns(ScanFitWarning, match=r"one-side: the scan covers only \d+ % of the"):
        fit = fit_lbs(lbs, scan, config=FAST)
    # before normal-compatible, trimmed ICP: 14-16 mm, the hand ~7 mm towards the seen side
    assert _vertex_error_mm(fit.vertices, verts) < 6.5  # the whole scan: 4.5 mm
    offset_mm = float((fit.vertices - verts).mean(0) @ view * 1000)
    assert abs(offset_mm) < 4.0
    q = fit.quality
    assert q.explained > 0.95 and q.coverage < 0.8  # the report says what the fit is


def test_not_a_hand_is_an_error_not_a_mesh(lbs):
    box = np.random.default_rng(0).uniform(-0.1, 0.1, (4000, 3))  # a hand-sized box of noise
    scan = prepare_scan(box, name="blob")
    with pytest.raises(ScanFitError, match="blob: .*explains only|blob: only"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ScanFitWarning)
            fit_lbs(lbs, scan, config=FAST)


def test_readers_ply_obj_npz_and_their_errors(tmp_path: Path, lbs):
    verts, _ = _lbs_hand(lbs)
    faces = lbs.faces().numpy()
    write_ply(tmp_path / "hand.ply", verts * 1000, faces)
    np.savez(tmp_path / "hand.npz", points=verts, faces=faces)
    with open(tmp_path / "hand.obj", "w") as fh:
        fh.writelines(f"v {x} {y} {z}\n" for x, y, z in verts * 100)
        fh.writelines(f"f {a + 1}/1 {b + 1}/1 {c + 1}/1\n" for a, b, c in faces)
    for name, scale in (("hand.ply", 1e-3), ("hand.npz", 1.0), ("hand.obj", 1e-2)):
        scan = load_scan(tmp_path / name)
        assert scan.scale == pytest.approx(scale)
        assert np.allclose(scan.points, verts, atol=1e-6)
        assert np.allclose(scan.normals, vertex_normals(verts, faces), atol=1e-4)
    (tmp_path / "bad.obj").write_text("v 1 2\n")
    with pytest.raises(ValueError, match=r"bad.obj: line 1"):
        load_scan(tmp_path / "bad.obj")
    np.savez(tmp_path / "bad.npz", xyz=verts)
    with pytest.raises(ValueError, match=r"bad.npz: no 'points'"):
        load_scan(tmp_path / "bad.npz")
    with pytest.raises(ValueError, match="unsupported scan type '.stl'"):
        (tmp_path / "x.stl").write_text("solid")
        load_scan(tmp_path / "x.stl")
    with pytest.raises(FileNotFoundError, match="missing.ply: scan not found"):
        load_scan(tmp_path / "missing.ply")


# --- PHRIT ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def phrit_layer(trained_run):
    from phrit.layer.model import HandModel

    ckpt = Path(trained_run["log_dir"]) / "checkpoints" / "last.ckpt"
    return HandModel.from_checkpoint(ckpt, resolution=32, cache=False)


def _own_scan(layer, kp, gamma):
    """A scan made by the PHRIT layer itself: 8,000 surface samples with normals."""
    from phrit.benchmarks.metrics import sample_surface

    with torch.no_grad():
        verts = layer(kp[None], gamma[None]).vertices[0].double().numpy()
    pts, nrm = sample_surface(verts, layer.faces().numpy(), 8000, rng=0)
    return prepare_scan(pts, nrm, name="self")


#: The explicit mesh's data terms only (no priors): the scan is the layer's own mesh, so the
#: answer is exact. (E_SDF goes through the InvDeformNets, which a few-step network has not
#: yet made the inverse of the DeformNets (E_cycle): its zero set is not the layer's mesh.)
MESH_TERMS = dict(num_points=3000, w_sdf=0.0, w_gamma=0.0, w_keypoint=0.0, w_bone=0.0)


def test_phrit_recovers_keypoints_of_its_own_scan(phrit_layer, lbs):
    """Keypoints moved rigidly off the truth (3 mm, 4°, what a placement gets wrong) come back
    (γ held at the true, mean code); the residual falls to a fraction of the start's."""
    layer = phrit_layer
    _, kp = _lbs_hand(lbs, seed=11)
    gamma = layer.network.mean_code().detach()
    scan = _own_scan(layer, torch.as_tensor(kp, dtype=torch.float32), gamma)
    rot = Rotation.from_rotvec(np.radians(4.0) * np.array([0.6, 0.0, 0.8])).as_matrix()
    start = (kp - kp.mean(0)) @ rot.T + kp.mean(0) + np.array([0.003, -0.001, 0.0])
    config = ScanFitConfig(steps=150, lr_gamma=0.0, **MESH_TERMS)
    fit = fit_phrit(layer, scan, start, config=config)
    err0 = np.linalg.norm(start - kp, axis=1).mean()
    err1 = np.linalg.norm(fit.keypoints - kp, axis=1).mean()
    v2s0 = _start_v2s(layer, start, scan)
    with torch.no_grad():
        vt = layer(torch.as_tensor(kp, dtype=torch.float32)[None], gamma[None]).vertices[0]
        vs = layer(torch.as_tensor(start, dtype=torch.float32)[None], gamma[None]).vertices[0]
    ve0 = _vertex_error_mm(vs.double().numpy(), vt.double().numpy())
    ve1 = _vertex_error_mm(fit.vertices, vt.double().numpy())
    assert err1 < 0.5 * err0
    assert ve1 < 0.3 * ve0  # the mesh itself comes back (vertex correspondence: same layer)
    assert fit.quality.v2s_scan_to_fit_mm < 0.5 * v2s0
    assert np.allclose(fit.gamma, gamma.numpy(), atol=1e-6)  # lr 0: γ untouched


def test_phrit_recovers_gamma_of_its_own_scan(phrit_layer, lbs):
    """A shape code off the mean: fitted from the mean with the keypoints known (their lr 0),
    γ moves towards the truth and the residual falls."""
    import copy

    layer = copy.deepcopy(phrit_layer)
    net = layer.network
    gen = torch.Generator().manual_seed(0)
    with torch.no_grad():  # a randomly initialised deformation, so that γ shapes the hand
        for stage in net.deform.stages:
            stage.weights[-1].normal_(0.0, 0.1, generator=gen)
    _, kp = _lbs_hand(lbs, seed=13)
    rng = np.random.default_rng(0)
    gamma_true = net.mean_code().detach() + torch.as_tensor(
        rng.normal(0, 0.3, 128), dtype=torch.float32
    )
    scan = _own_scan(layer, torch.as_tensor(kp, dtype=torch.float32), gamma_true)
    config = ScanFitConfig(steps=120, lr_keypoints_mm=0.0, **MESH_TERMS)
    fit = fit_phrit(layer, scan, kp, config=config)
    g0 = float((net.mean_code().detach() - gamma_true).norm())
    g1 = float((torch.as_tensor(fit.gamma, dtype=torch.float32) - gamma_true).norm())
    v2s0 = _start_v2s(layer, kp, scan)
    assert g1 < 0.95 * g0  # towards the truth (much of a 128-d code is not seen in a mesh)
    assert fit.quality.v2s_scan_to_fit_mm < 0.4 * v2s0
    assert np.allclose(fit.keypoints, kp, atol=1e-9)


def test_phrit_recovers_the_girth_of_a_hand_thinner_than_its_bones_say(phrit_layer, lbs):
    """The layer's own hand made 15 % thinner for its skeleton (scaled_hand: the same
    keypoints, every part's girth × 0.85): the fitted global scale finds 0.85 with the
    keypoints and γ held, and the fit beats the same fit without the scale."""
    from phrit.fitting.scan import scaled_hand

    layer = phrit_layer
    _, kp = _lbs_hand(lbs, seed=17)
    kp_t = torch.as_tensor(kp, dtype=torch.float32)[None]
    gamma = layer.network.mean_code().detach()[None]
    with torch.no_grad():
        v = scaled_hand(layer, kp_t, gamma, 0.85)[0]
        np.testing.assert_allclose(  # the skeleton is kept: the wrist does not move
            scaled_hand(layer, kp_t, gamma, 1.0)[0].numpy(), layer(kp_t, gamma).vertices[0].numpy()
        )
    from phrit.benchmarks.metrics import sample_surface

    pts, nrm = sample_surface(v.double().numpy(), layer.faces().numpy(), 8000, rng=0)
    scan = prepare_scan(pts, nrm, name="thin")
    config = ScanFitConfig(steps=150, lr_keypoints_mm=0.0, lr_gamma=0.0, **MESH_TERMS)
    fit = fit_phrit(layer, scan, kp, config=config, check=False)
    held = fit_phrit(layer, scan, kp, config=replace(config, fit_scale=False), check=False)
    assert fit.scale == pytest.approx(0.85, abs=0.03)
    assert held.scale == 1.0
    assert fit.quality.v2s_scan_to_fit_mm < 0.5 * held.quality.v2s_scan_to_fit_mm
    np.testing.assert_allclose(fit.keypoints, kp, atol=1e-7)  # lr 0: held (float32 frames)


def _start_v2s(layer, kp, scan) -> float:
    from phrit.fitting.scan import fit_quality

    with torch.no_grad():
        v = layer(torch.as_tensor(kp, dtype=torch.float32)[None]).vertices[0].double().numpy()
    return fit_quality(v, layer.faces().numpy(), scan, 5.0).v2s_scan_to_fit_mm


# --- invariance: corner order, side, placement ------------------------------------------------
#: 1e-4 mm: the same fit.
SAME_M = 1e-7


def _both_fits(lbs, phrit_layer, scan):
    """The scan-only track on ``scan``: the LBS fit (FAST) and PHRIT from its keypoints."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ScanFitWarning)
        lbs_fit = fit_lbs(lbs, scan, config=FAST, check=False)
        phrit_fit = fit_phrit(phrit_layer, scan, lbs_fit.keypoints, config=FAST, check=False)
    return lbs_fit, phrit_fit


def _assert_same(fits, others, move=lambda x: x) -> None:
    for fit, other in zip(fits, others, strict=True):
        assert np.abs(move(fit.vertices) - other.vertices).max() < SAME_M
        assert np.abs(move(fit.keypoints) - other.keypoints).max() < SAME_M


def test_fit_does_not_depend_on_the_faces_corner_order(lbs, phrit_layer, tiny_world):
    """A closed true hand without normals and the same mesh with every face's corners
    reversed (inside out: normals from the faces point inwards) fit the same, LBS and PHRIT."""
    v, f, _ = _true_hand(tiny_world)
    fits = _both_fits(lbs, phrit_layer, prepare_scan(v, faces=f, name="hand"))
    _assert_same(fits, _both_fits(lbs, phrit_layer, prepare_scan(v, faces=f[:, ::-1])))


def test_mirrored_left_hand_fits_as_the_mirror_of_the_right(lbs, phrit_layer, tiny_world):
    """A world scan (open, normals from its faces) mirrored x -> -x into a left hand, its faces
    reversed or not: fitted as a left hand, the fit is the right hand's, mirrored."""
    from phrit.formats.mano_scans import list_mano_scans, read_scan

    s = read_scan(list_mano_scans(tiny_world / "scans", "test")[0].scan_path)
    flip = np.array([-1.0, 1.0, 1.0])
    fits = _both_fits(lbs, phrit_layer, prepare_scan(s.vertices, faces=s.faces, name="right"))
    for faces in (s.faces, s.faces[:, [0, 2, 1]]):
        scan = prepare_scan(s.vertices * flip, faces=faces, name="left", is_left=True)
        left = _both_fits(lbs, phrit_layer, scan)
        for fit, other in zip(fits, left, strict=True):
            mirrored = scan.to_file_frame(other.vertices)
            assert np.abs(fit.vertices * flip - mirrored).max() < SAME_M


def test_rigidly_moved_hand_fits_as_the_moved_fit(lbs, phrit_layer, tiny_world):
    """A true hand turned by an arbitrary rotation and moved: its fit is the first one's,
    moved the same way (the placement search, the ICP and the refinements run in frames
    their starts define)."""
    v, f, _ = _true_hand(tiny_world)
    rot = Rotation.random(random_state=7).as_matrix()
    shift = np.array([0.2, -0.4, 0.1])
    fits = _both_fits(lbs, phrit_layer, prepare_scan(v, faces=f, name="hand"))
    moved = _both_fits(lbs, phrit_layer, prepare_scan(v @ rot.T + shift, faces=f, name="moved"))
    _assert_same(fits, moved, lambda x: x @ rot.T + shift)


def test_phrit_start_keypoints_are_checked(phrit_layer):
    scan = prepare_scan(np.random.default_rng(0).normal(size=(500, 3)) * 0.03, name="s")
    with pytest.raises(ValueError, match="start keypoints: expected .21, 3."):
        fit_phrit(phrit_layer, scan, np.zeros((20, 3)))
    with pytest.raises(ValueError, match="non-finite"):
        fit_phrit(phrit_layer, scan, np.full((21, 3), np.nan))


def test_registration_keypoints_are_the_layers_keypoints(lbs):
    pose = torch.cat([torch.zeros(3, dtype=torch.float64), lbs.hands_mean])[None]
    with torch.no_grad():
        out = lbs(pose=pose + 0.1)
    verts, joints, kp = (t[0].numpy() for t in (out.vertices, out.joints, out.keypoints))
    assert np.abs(registration_keypoints(lbs, verts, joints) - kp).max() < 1e-12
    # without joints they are regressed from the vertices: exact where the layer regresses them
    # the same way, at the rest pose (J = J_regressor v_shaped; a posed hand's regressed joints
    # differ from its kinematic ones by as much as the model's regressor is off)
    betas = torch.full((1, lbs.num_betas), 0.5, dtype=torch.float64)
    with torch.no_grad():
        rest = lbs(pose=torch.zeros_like(pose), betas=betas)
    rest_v, rest_kp = rest.vertices[0].numpy(), rest.keypoints[0].numpy()
    assert np.abs(registration_keypoints(lbs, rest_v) - rest_kp).max() < 1e-9
    with pytest.raises(ScanFitError, match="registration: 10 vertices"):
        registration_keypoints(lbs, verts[:10])


# --- phrit-fit ----------------------------------------------------------------------------------
def test_phrit_fit_cli_on_a_moved_millimetre_left_hand(trained_run, tiny_world, tmp_path, capsys):
    """A world scan as someone else's file: rotated, moved, in millimetres, mirrored to a left
    hand, an .obj with no normals and no registration; phrit-fit finds all of that."""
    from phrit.cli.fit import main
    from phrit.cli.infer import read_keypoints
    from phrit.formats.mano_scans import list_mano_scans, read_scan

    rec = list_mano_scans(tiny_world / "scans", "test")[0]
    scan = read_scan(rec.scan_path)
    moved = _placed(scan.vertices, seed=2, scale=1000.0, left=True)
    obj = tmp_path / "someone's hand.obj"
    with open(obj, "w") as fh:
        fh.writelines(f"v {x:.4f} {y:.4f} {z:.4f}\n" for x, y, z in moved)
        fh.writelines(f"f {a + 1} {c + 1} {b + 1}\n" for a, b, c in scan.faces)  # mirrored
    ckpt = Path(trained_run["log_dir"]) / "checkpoints" / "last.ckpt"
    out = tmp_path / "fit"
    main(
        [
            "--checkpoint",
            str(ckpt),
            "--scan",
            str(obj),
            "--left",
            "--out",
            str(out),
            "--resolution",
            "32",
            "--fit-resolution",
            "24",
            "--steps",
            "10",
            "--min-explained",
            "0.2",
            "--start-poses",
            "mean",
        ]
    )  # a 4-step PHRIT explains ~50 %
    printed = capsys.readouterr().out
    assert "MANO-format LBS" in printed and "PHRIT" in printed and "(mm, left hand)" in printed
    report = json.loads((out / "fit.json").read_text())
    assert report["units"] == "mm" and report["is_left"] and report["track"] == "scan-only"
    assert report["closed"] is False  # a scan: open
    assert sorted(report["lbs"]["tips_mm"]) == sorted(("thumb", "index", "middle", "ring", "pinky"))
    # placed right (a wrong placement is > 5 mm); 10 refinement steps on a tiny world
    assert report["lbs"]["v2s_scan_to_fit_mm"] < 2.5 and report["lbs"]["explained"] > 0.9
    from phrit.formats.ply import read_ply

    lbs_mesh = read_ply(out / "lbs.ply")  # in the file's frame: millimetres, left
    from phrit.benchmarks.metrics import closest_points_on_mesh

    d = closest_points_on_mesh(moved, lbs_mesh.vertices, lbs_mesh.faces)[0]
    assert d.mean() < 2.5  # mm
    kp = read_keypoints(out / "keypoints.json")  # phrit-infer reads it back
    assert kp["is_left"].all() and kp["gamma"].shape == (1, 128)
    assert np.abs(kp["keypoints"][0] * 1000 - moved.mean(0)).max() < 150  # metres, same place
    assert read_ply(out / "phrit.ply").faces is not None
    assert (out / "mano_fit.pkl").is_file()
    # phrit-infer makes the fitted mesh again from keypoints.json (keypoints, γ, the scale)
    assert kp["scale"].shape == (1,) and kp["scale"][0] == report["phrit"]["scale"] != 1.0
    from phrit.cli.infer import run as infer

    (again,) = infer(ckpt, out / "keypoints.json", tmp_path / "again", resolution=32)
    np.testing.assert_allclose(
        read_ply(again).vertices * 1000, read_ply(out / "phrit.ply").vertices, atol=1e-3
    )


def test_phrit_fit_on_the_webxr_left_hand_asset(trained_run, tiny_world, tmp_path, capsys):
    """A hand mesh made by other people, as a new user has it: the WebXR left-hand glb (1,360
    vertices with split seams, open at the wrist, not a world scan), exported by trimesh as a
    millimetre point cloud without normals, rotated and moved; ``--left``."""
    import trimesh

    from phrit.cli.fit import main

    asset = Path(__file__).resolve().parents[2] / "data" / "webxr-generic-hand" / "left.glb"
    hand = trimesh.load(asset).to_geometry()
    points = np.asarray(hand.sample(4000, seed=0))
    cloud = _placed(points, seed=5, scale=1000.0)
    trimesh.PointCloud(cloud).export(tmp_path / "left_hand.ply")
    ckpt = Path(trained_run["log_dir"]) / "checkpoints" / "last.ckpt"
    main(
        [
            *("--checkpoint", str(ckpt), "--scan", str(tmp_path / "left_hand.ply"), "--left"),
            *("--out", str(tmp_path / "fit"), "--resolution", "24", "--fit-resolution", "24"),
            # the tiny run's PHRIT is a few steps old: 15 % of this hand from the LBS fit's
            # keypoints (the LBS fit explains 100 %); the LBS fit is what is checked here
            *("--steps", "5", "--min-explained", "0.1"),  # the default search, as a user's
            *("--mano-model", str(tiny_world / "mano" / "MANO_RIGHT.pkl")),
        ]
    )
    printed = capsys.readouterr().out
    for name in ("MANO-format LBS", "PHRIT"):
        line = next(x for x in printed.splitlines() if x.startswith(name))
        assert "V2S scan->fit" in line and "fit->scan" in line
    report = json.loads((tmp_path / "fit" / "fit.json").read_text())
    assert report["units"] == "mm" and report["is_left"] and report["normals_estimated"]
    assert report["points"] == 4000
    # placed on it: the tiny world's LBS model (made from the right asset) explains most of it
    assert report["lbs"]["explained"] > 0.95 and report["lbs"]["v2s_scan_to_fit_mm"] < 4.0


def test_phrit_fit_with_registration_or_keypoints(trained_run, tiny_world, tmp_path):
    """The registration-given track: the registration's parameters place the LBS model and
    its keypoints start PHRIT; keypoints alone (scan units) start both."""
    from phrit.cli.fit import run
    from phrit.formats.mano_scans import list_mano_scans, read_registration

    rec = list_mano_scans(tiny_world / "scans", "test")[0]
    ckpt = Path(trained_run["log_dir"]) / "checkpoints" / "last.ckpt"
    common = dict(resolution=24, fit_resolution=24, steps=3, min_explained=0.2, echo=lambda s: s)
    report = run(ckpt, rec.scan_path, tmp_path / "r", registration=rec.registration_path, **common)
    assert report["track"] == "registration"
    assert report["lbs"]["v2s_scan_to_fit_mm"] < 2.0
    reg = read_registration(rec.registration_path)
    layer = ManoLayer(tiny_world / "mano" / "MANO_RIGHT.pkl", dtype=torch.float64)
    kp = registration_keypoints(layer, reg.v, reg.J_transformed)
    (tmp_path / "kp.json").write_text(json.dumps({"keypoints": kp.tolist()}))
    both = dict(keypoints=tmp_path / "kp.json", registration=rec.registration_path)
    with pytest.raises(ValueError, match="not both"):
        run(ckpt, rec.scan_path, tmp_path / "x", **both, **common)
    report = run(ckpt, rec.scan_path, tmp_path / "k", keypoints=tmp_path / "kp.json", **common)
    assert report["track"] == "keypoints"
    assert report["lbs"]["explained"] > 0.9


def test_phrit_fit_cli_bad_scan_is_one_line(trained_run, tmp_path, capsys):
    from phrit.cli.fit import main

    ckpt = Path(trained_run["log_dir"]) / "checkpoints" / "last.ckpt"
    bad = tmp_path / "few.npz"
    np.savez(bad, points=np.zeros((10, 3)))
    with pytest.raises(SystemExit) as exc:
        main(["--checkpoint", str(ckpt), "--scan", str(bad), "--out", str(tmp_path / "o")])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"phrit-fit: error: {bad}: only 10 points; a hand scan needs at least 200"]


# --- the benchmark ------------------------------------------------------------------------------
def _pointcloud_config(tmp_path: Path, overrides: list[str]):
    from tests.helpers import compose_config

    return compose_config("pointcloud", overrides, tmp_path)


def test_pointcloud_sizes_come_from_the_size_group(tmp_path):
    """``size=cpu|paper`` picks the benchmark's sizes (and the world), as for training."""
    cpu = _pointcloud_config(tmp_path, [])
    paper = _pointcloud_config(tmp_path, ["size=paper"])
    assert cpu.pointcloud.scans is None and cpu.pointcloud.device == "cpu"
    assert (cpu.pointcloud.resolution, cpu.pointcloud.steps) == (128, 100)
    assert paper.pointcloud.scans == 50 and paper.pointcloud.device == "cuda"
    assert (paper.pointcloud.resolution, paper.pointcloud.steps) == (256, 300)
    assert Path(cpu.paths.world).name == "world"
    assert Path(paper.paths.world).name == "world-full"
    assert Path(cpu.checkpoint).parts[-4:] == ("bench-yt3d", "phrit", "checkpoints", "last.ckpt")
    from phrit.benchmarks.pointcloud import check_sizes

    with pytest.raises(ValueError, match=r"missing \['steps'\], unknown \['step'\]"):
        sizes = dict(cpu.pointcloud)
        sizes["step"] = sizes.pop("steps")
        check_sizes(sizes)
    # the scan-only search is phrit-fit's by default, and a pose it does not know is named
    default = ScanFitConfig()
    sizes = check_sizes(cpu.pointcloud)
    assert tuple(sizes["start_poses"]) == default.start_poses
    assert sizes["placement_candidates"] == default.placement_candidates
    with pytest.raises(ValueError, match=r"pointcloud.start_poses \['mean', 'claw'\]"):
        check_sizes({**sizes, "start_poses": ["mean", "claw"]})


def test_pointcloud_benchmark_writes_every_row_table_and_figure(tiny_world, bench_dir, tmp_path):
    """``make bench-pointcloud``'s entry (the composed config) on the tiny world and the tiny
    trained runs: one row per (method, scan), the table with every method and the paper's
    rows, the figure; run again, it fits only the missing rows; with other sizes, the rows of
    the methods run are refitted and the others kept."""
    from phrit.benchmarks.pointcloud import LABELS, PAPER, bench

    out = tmp_path / "pc"
    overrides = [
        f"paths.world={tiny_world}",
        f"bench_dir={bench_dir}",
        f"out={out}",
        "pointcloud.scans=1",
        "pointcloud.steps=3",
        "pointcloud.start_poses=[mean]",  # the scan-only search of FAST
        "pointcloud.placement_candidates=2",
        "pointcloud.igr_steps=5",
        "pointcloud.resolution=32",
        "pointcloud.fit_resolution=24",
        "pointcloud.occupancy_resolution=33",
        "pointcloud.igr_resolution=24",
    ]
    result = bench(_pointcloud_config(tmp_path, overrides))
    rows_path = out / "pointcloud_rows.jsonl"
    rows = [json.loads(x) for x in rows_path.read_text().splitlines()]
    assert sorted(r["method"] for r in rows) == sorted(LABELS)  # NASA, HALO, HALO (kp) too
    for r in rows:
        if "failed" not in r:
            assert r["vertices"] > 0 and r["v2s_scan_to_recon_mm"] >= 0
            assert "v2s_recon_to_true_mm" in r  # the world has the true surfaces
            assert 0 <= r["past_cut"] < 1 and r["v2s_recon_to_scan_in_cut_mm"] >= 0
            # dense correspondence for the models with a template, none for the others
            template = r["method"] in (
                "lbs",
                "lbs_registration",
                "phrit_registration",
                "phrit_scan",
            )
            assert ("corr_mean_mm" in r) == template
            if template:
                assert 0 < r["corr_mean_mm"] <= r["corr_p95_mm"] * 1.5
    # the registration sits at its own vertices' template locations: its error is its vertices'
    # distance from the true hand's template vertices
    from phrit.formats.mano_scans import list_mano_scans, read_registration
    from phrit.formats.ply import read_ply
    from phrit.world.generate import world_model_template

    rec = list_mano_scans(tiny_world / "scans", "test")[0]
    mt = world_model_template(tiny_world)
    true = np.asarray(
        mt.correspondence @ read_ply(tiny_world / "truth" / "test" / f"{rec.name}.ply").vertices
    )
    d = np.linalg.norm(read_registration(rec.registration_path).v - true, axis=1) * 1000
    (reg_row,) = [r for r in rows if r["method"] == "lbs_registration"]
    assert reg_row["corr_mean_mm"] == pytest.approx(d.mean())
    assert "correspondence mean / p95" in result["table"]
    assert json.loads((out / "pointcloud_metrics.json").read_text())["rows"] == rows
    table = (out / "pointcloud_table.md").read_text()
    assert table == result["table"]
    for label, _ in LABELS.values():
        assert f"| {label} |" in table
    assert all(name in table for name in PAPER) and "reported, not reproduced" in table.lower()
    assert (out / "pointcloud_figure.png").stat().st_size > 0
    # resume: only the missing rows are fitted (the others are kept as they were)
    kept = [r for r in rows if r["method"] != "halo"]
    rows_path.write_text("".join(json.dumps(r) + "\n" for r in kept))
    (out / "pointcloud_figure.png").unlink()
    bench(_pointcloud_config(tmp_path, overrides))
    again = [json.loads(x) for x in rows_path.read_text().splitlines()]
    assert again[: len(kept)] == kept and [r["method"] for r in again[len(kept) :]] == ["halo"]
    assert (out / "pointcloud_figure.png").stat().st_size > 0  # from the kept meshes
    bench(_pointcloud_config(tmp_path, [*overrides, "pointcloud.steps=4", "methods=[lbs]"]))
    refit = [json.loads(x) for x in rows_path.read_text().splitlines()]
    assert [r["provenance"]["sizes"]["steps"] for r in refit if r["method"] == "lbs"] == [4]
    assert [r for r in refit if r["method"] != "lbs"] == [r for r in again if r["method"] != "lbs"]


def test_wrist_cut_metric_drops_only_what_lies_past_the_scans_cut():
    """A unit-square "scan" (z = 0, x in [0, 1]) and a reconstruction that is the same square
    plus a stub past x = 0 at 2 mm height: the in-cut r→s ignores the stub, the paper's r→s
    does not; the past-cut share is the stub's vertex share."""
    from phrit.benchmarks.pointcloud import _row_metrics, wrist_cut
    from phrit.fitting.scan import Scan

    g = np.linspace(0.0, 1.0, 11)
    xx, yy = np.meshgrid(g, g, indexing="ij")
    pts = np.stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)], axis=1)
    quads = [(i * 11 + j, (i + 1) * 11 + j, i * 11 + j + 1) for i in range(10) for j in range(10)]
    quads += [
        ((i + 1) * 11 + j, (i + 1) * 11 + j + 1, i * 11 + j + 1)
        for i in range(10)
        for j in range(10)
    ]
    faces = np.array(quads)
    scan = Scan(pts, np.tile([0.0, 0.0, 1.0], (len(pts), 1)), faces, name="square")
    kp = np.zeros((21, 3))
    kp[9] = [1.0, 0.0, 0.0]  # wrist at the origin, middle MCP along +x
    axis, offset = wrist_cut(scan.points, kp)
    np.testing.assert_allclose(axis, [1.0, 0.0, 0.0])
    assert offset == 0.0
    stub = np.array([[-0.5, 0.5, 0.002], [-0.25, 0.5, 0.002]])  # 0.25-0.5 m past the cut
    recon = np.concatenate([pts, stub])
    tri = np.array([[0, 1, 11]])
    row = _row_metrics(recon, tri, scan, None, (axis, offset))
    assert row["v2s_recon_to_scan_in_cut_mm"] == pytest.approx(0.0, abs=1e-9)
    assert row["past_cut"] == pytest.approx(2 / len(recon))
    assert row["v2s_recon_to_scan_mm"] > 0.0  # the paper's r→s counts the stub
