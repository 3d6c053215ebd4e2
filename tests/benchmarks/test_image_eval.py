"""The image-benchmark evaluators score known perturbations of the ground truth exactly."""

import json

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from phrit.benchmarks.image_eval import (
    auc_pck,
    dhm_test_frames,
    evaluate_dhm,
    evaluate_freihand,
    freihand_scores,
    main,
    write_dhm_predictions,
    write_freihand_predictions,
)
from phrit.formats.dhm import dhm_keypoints_path, dhm_scan_path, read_dhm_keypoints, read_dhm_scan
from phrit.formats.freihand import read_freihand


@pytest.fixture(scope="module")
def fh(tiny_world):
    root = tiny_world / "freihand"
    return root, read_freihand(root, "evaluation")


def test_auc_of_known_errors():
    assert auc_pck(np.zeros(10)) == pytest.approx(1.0)
    assert auc_pck(np.full(10, 1.0)) == 0.0
    # errors uniform at 25 mm: PCK is 0 below and 1 from 25 mm on -> about half the area
    assert auc_pck(np.full(4, 0.025)) == pytest.approx(0.5, abs=0.02)


def test_freihand_ground_truth_scores_perfectly(fh, tmp_path):
    root, gt = fh
    write_freihand_predictions(tmp_path / "pred.json", gt.xyz, gt.verts)
    s = evaluate_freihand(root, tmp_path / "pred.json")
    assert s["samples"] == len(gt)
    for k in ("mpjpe_mm", "pa_mpjpe_mm", "mpvpe_mm", "pa_mpvpe_mm"):
        assert s[k] == pytest.approx(0.0, abs=1e-9)
    for k in ("f_at_5mm", "f_at_15mm", "f_at_5mm_unaligned"):
        assert s[k] == pytest.approx(1.0)
    # the PCK curve starts at threshold 0, where an aligned error of 1e-17 m counts as a miss
    for k in ("auc_pa_xyz", "auc_pa_mesh"):
        assert s[k] == pytest.approx(1.0, abs=0.5 / 99 + 1e-9)


def test_a_similarity_transform_costs_nothing_aligned(fh, tmp_path):
    root, gt = fh
    R = Rotation.from_rotvec([0.2, -0.4, 0.3]).as_matrix()
    move = lambda x: 1.15 * x @ R.T + [0.03, -0.01, 0.05]  # noqa: E731
    write_freihand_predictions(tmp_path / "pred.json", move(gt.xyz), move(gt.verts))
    s = evaluate_freihand(root, tmp_path / "pred.json")
    assert s["pa_mpjpe_mm"] == pytest.approx(0.0, abs=1e-6)
    assert s["pa_mpvpe_mm"] == pytest.approx(0.0, abs=1e-6)
    assert s["f_at_5mm"] == pytest.approx(1.0) and s["f_at_15mm"] == pytest.approx(1.0)
    want = np.linalg.norm(move(gt.xyz) - gt.xyz, axis=2).mean() * 1000
    assert s["mpjpe_mm"] == pytest.approx(want) and want > 20
    assert s["f_at_5mm_unaligned"] < 0.5


def test_a_known_offset_gives_a_known_error(fh, tmp_path):
    root, gt = fh
    offset = np.array([0.003, 0.0, 0.004])  # 5 mm
    write_freihand_predictions(tmp_path / "pred.json", gt.xyz + offset, gt.verts + offset)
    s = evaluate_freihand(root, tmp_path / "pred.json")
    assert s["mpjpe_mm"] == pytest.approx(5.0) and s["mpvpe_mm"] == pytest.approx(5.0)
    assert s["pa_mpjpe_mm"] == pytest.approx(0.0, abs=1e-6)
    # one keypoint moved by 21 mm: MPJPE = 21 / 21 = 1 mm
    xyz = gt.xyz.copy()
    xyz[:, 8, 0] += 0.021
    assert freihand_scores(xyz, gt.xyz)["mpjpe_mm"] == pytest.approx(1.0)


def test_a_mirrored_prediction_is_not_exact(fh):
    _, gt = fh
    mirrored = gt.xyz * [-1.0, 1.0, 1.0]
    assert freihand_scores(mirrored, gt.xyz)["pa_mpjpe_mm"] > 3.0


def test_keypoints_only_and_other_topologies(fh, tmp_path):
    root, gt = fh
    write_freihand_predictions(tmp_path / "kp.json", gt.xyz)
    s = evaluate_freihand(root, tmp_path / "kp.json")
    assert "mpvpe_mm" not in s and s["pa_mpjpe_mm"] == pytest.approx(0.0, abs=1e-9)
    # a denser mesh on the same surface (every vertex plus the edge midpoints of a few) gets
    # F-scores but no MPVPE
    dense = np.concatenate([gt.verts, 0.5 * (gt.verts[:, :-1] + gt.verts[:, 1:])], 1)
    s = freihand_scores(gt.xyz, gt.xyz, dense, gt.verts)
    assert "mpvpe_mm" not in s and s["f_at_15mm"] > 0.95


def test_freihand_file_errors_name_the_file(fh, tmp_path):
    root, gt = fh
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"xyz": []}))
    with pytest.raises(ValueError, match="bad.json.*\\[xyz, verts\\]"):
        evaluate_freihand(root, bad)
    write_freihand_predictions(bad, np.zeros((len(gt) + 1, 21, 3)))
    with pytest.raises(ValueError, match="bad.json.*predictions for"):
        evaluate_freihand(root, bad)


@pytest.fixture(scope="module")
def dhm(tiny_world):
    root = tiny_world / "dhm"
    frames = dhm_test_frames(root)
    joints = [
        read_dhm_keypoints(dhm_keypoints_path(root, 1, f)).right_openpose()[0] for f in frames
    ]
    scans = [read_dhm_scan(dhm_scan_path(root, 1, f)).vertices for f in frames]
    return root, frames, np.stack(joints), scans


def test_dhm_ground_truth_and_offsets(dhm, tmp_path):
    root, frames, joints, scans = dhm
    assert frames == [2]  # the tiny world's one test pose
    p = tmp_path / "pred.json"
    write_dhm_predictions(p, frames, joints, scans)
    s = evaluate_dhm(root, p)
    assert s == {
        "frames": 1,
        "p_err_mm": pytest.approx(0.0, abs=1e-9),
        "m_err_mm": pytest.approx(0.0, abs=1e-9),
    }
    shift = np.array([0.0, 0.004, 0.0])
    # joints 4 mm off; vertices moved by under half the scan's closest vertex spacing, so each
    # scan vertex's nearest predicted vertex is its own copy and M_err is that offset
    spacing = min(cKDTree(v).query(v, k=2)[0][:, 1].min() for v in scans)
    offset = 0.4 * spacing
    moved = [v + np.array([0.0, offset, 0.0]) for v in scans]
    write_dhm_predictions(p, frames, joints + shift, moved)
    s = evaluate_dhm(root, p)
    assert s["p_err_mm"] == pytest.approx(4.0)
    assert s["m_err_mm"] == pytest.approx(offset * 1000.0, rel=1e-6)


def test_dhm_missing_frames_are_named(dhm, tmp_path):
    root, frames, joints, scans = dhm
    p = tmp_path / "pred.json"
    write_dhm_predictions(p, [0], joints, scans)
    with pytest.raises(ValueError, match=r"no prediction for test frames \[2\]"):
        evaluate_dhm(root, p)


def test_command_line(dhm, tmp_path, capsys):
    root, frames, joints, scans = dhm
    p = tmp_path / "pred.json"
    write_dhm_predictions(p, frames, joints, scans)
    main(["dhm", "--root", str(root), "--pred", str(p), "--out", str(tmp_path / "m.json")])
    assert json.loads((tmp_path / "m.json").read_text())["p_err_mm"] == pytest.approx(0.0)
    with pytest.raises(SystemExit) as exc:
        main(["dhm", "--root", str(root), "--pred", str(tmp_path / "none.json")])
    assert exc.value.code == 2
    assert "none.json" in capsys.readouterr().err
