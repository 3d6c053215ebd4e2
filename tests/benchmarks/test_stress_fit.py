"""The stress benchmark of phrit-fit (phrit.benchmarks.stress_fit): its measures and its run."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from phrit.benchmarks import stress_fit


def _cube():
    box = trimesh.creation.box(extents=(1.0, 2.0, 3.0))
    return np.asarray(box.vertices), np.asarray(box.faces)


def test_closed_volume_of_closed_open_and_inside_out_boxes():
    v, f = _cube()
    assert stress_fit.closed_volume(v, f) == pytest.approx(6.0)
    # one face of the box gone (two triangles): an open "wrist", closed by a fan
    top = np.flatnonzero(np.isclose(v[f][:, :, 2], 1.5).all(1))
    assert len(top) == 2
    assert stress_fit.closed_volume(v, np.delete(f, top, axis=0)) == pytest.approx(6.0)
    assert stress_fit.closed_volume(v, f[:, [0, 2, 1]]) == pytest.approx(-6.0)


def _row(name, lbs_tip, phrit_tip, lbs_v2s, phrit_v2s, volume=1.0):
    def method(tip, v2s):
        return {
            "tip_max_mm": tip,
            "misassigned": tip > stress_fit.MISASSIGNED_MM,
            "v2s_r2t_mm": v2s,
            "v2s_t2r_mm": v2s,
            "volume_ratio": volume,
            "explained": 0.9,
            "v2s_scan_to_fit_mm": v2s,
            "v2s_fit_to_scan_mm": v2s,
        }

    return {
        "case": name,
        "side": "right",
        "units": "m",
        "seconds": 30.0,
        "lbs": method(lbs_tip, lbs_v2s),
        "phrit": method(phrit_tip, phrit_v2s),
    }


def test_summary_counts_misassigned_failed_and_phrit_against_lbs():
    rows = [
        _row("a", 5.0, 6.0, 2.0, 1.0),
        _row("b", 30.0, 12.0, 2.0, 3.0, volume=1.2),
        {"case": "c", "side": "right", "units": "m", "seconds": 50.0, "error": "boom"},
        _row("d", 16.0, 25.0, 1.0, 1.0),
    ]
    s = stress_fit._summary(rows)
    assert s["cases"] == 4 and s["failed"] == 1
    assert s["lbs"]["misassigned"] == pytest.approx(2 / 4)  # b, and the failed case
    assert s["phrit"]["misassigned"] == pytest.approx(2 / 4)  # d, and the failed case
    assert s["lbs"]["all_tips_within_target"] == pytest.approx(1 / 4)  # a (16 > 15)
    assert s["phrit"]["all_tips_within_target"] == pytest.approx(2 / 4)  # a, b
    assert s["phrit_le_lbs_both_ways"] == pytest.approx(2 / 3)  # a and d (equal), not b
    assert s["phrit"]["volume_within"] == pytest.approx(2 / 3)
    assert s["seconds_max"] == 50.0
    md = stress_fit.table(rows, s)
    assert "| c | right, m | failed: boom" in md and "**30.0**" in md


def test_one_case_through_phrit_fit_scored_and_resumed(trained_run, tiny_world, tmp_path):
    """One corpus case made from the tiny world, through phrit-fit in its own process,
    scored against its truth; a second run scores it again without refitting."""
    from omegaconf import OmegaConf

    ckpt = Path(trained_run["log_dir"]) / "checkpoints" / "last.ckpt"
    cfg = OmegaConf.create(
        {
            "checkpoint": str(ckpt),
            "world_dir": str(tiny_world),
            "out": str(tmp_path),
            "cases": 1,
            "seed": 0,
            "resume": True,
            "contact_sheet": True,
            "fit_args": [
                *("--steps", "3", "--resolution", "24", "--fit-resolution", "24"),
                *("--start-poses", "mean"),  # the search of the scan-fit tests' FAST
            ],
        }
    )
    result = stress_fit.bench(cfg)
    (row,) = result["rows"]
    assert "error" not in row, row
    for method in stress_fit.METHODS:
        q = row[method]
        assert set(q["tip_mm"]) == {"thumb", "index", "middle", "ring", "pinky"}
        assert all(np.isfinite(list(q["tip_mm"].values())))
        assert q["v2s_r2t_mm"] > 0 and q["v2s_t2r_mm"] > 0 and q["volume_ratio"] > 0
    for name in ("stress_fit.md", "stress_fit.json", "stress_fit.png"):
        assert (tmp_path / name).is_file()
    run = tmp_path / "fits" / row["case"] / "run.json"
    before = run.stat().st_mtime_ns
    again = stress_fit.bench(cfg)
    assert run.stat().st_mtime_ns == before  # not refitted
    assert again["rows"][0]["lbs"] == row["lbs"]
    assert json.loads((tmp_path / "stress_fit.json").read_text())["summary"]["cases"] == 1
    assert json.loads(run.read_text())["fit_args"] == list(cfg.fit_args)


def test_stress_starts_summary_counts_each_start_poses_share():
    """scripts/stress_starts.py's leave-one-out lines on two made-up cases: case X's best start
    (a) has a tip 30 mm off, its second (b) none; case Y's best (b) is within 10 mm."""
    import importlib.util

    path = Path(__file__).resolve().parents[2] / "scripts" / "stress_starts.py"
    spec = importlib.util.spec_from_file_location("stress_starts", path)
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)

    def row(case, rank, start, tips):
        return {"case": case, "rank": rank, "start": start, "tip_error_mm": tips}

    rows = [
        row("00_x", 0, "a", [5, 5, 5, 5, 30]),
        row("00_x", 1, "b", [5] * 5),
        row("01_y", 0, "b", [10] * 5),
        row("01_y", 1, "a", [12] * 5),
    ]
    every, without_a, without_b = script.leave_one_out_summary(rows, ["a", "b"]).splitlines()[1:]
    assert "tip > 20 mm:  1 (00);" in every and "within 15 mm: 1;" in every
    assert "worst tip 20.0 mm" in every
    assert "tip > 20 mm:  0 ();" in without_a and "within 15 mm: 2;" in without_a
    assert "worst tip 7.5 mm" in without_a
    assert "tip > 20 mm:  1 (00);" in without_b and "worst tip 21.0 mm" in without_b
