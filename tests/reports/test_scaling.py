"""The scaling study's collector (phrit.reports.scaling) on run folders with known numbers."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from phrit.reports import scaling as st

KEYS = (st.R2T, st.T2R, st.R2S, st.S2R)


def _run(study: Path, tag: str, world: Path, steps: int, error: float, refnet=(128, 6)) -> None:
    run = study / "runs" / tag
    run.mkdir(parents=True)
    cfg = {
        "tag": tag,
        "data": {"root": str(world / "scans"), "batch_size": 8},
        "trainer": {"max_steps": steps},
        "task": {
            "network": {
                "refnet": {"hidden": refnet[0], "layers": refnet[1]},
                "deformnet": {"hidden": 64},
            }
        },
    }
    (run / "config.yaml").write_text(yaml.safe_dump(cfg))
    (run / "metrics.json").write_text(
        json.dumps({"metrics": {}, "seconds": {"fit": 600.0, "test": 120.0}})
    )
    block = {k: error for k in KEYS}
    summary = {
        "test": {"num_scans": 1, "phrit": block, "phrit_fit": block, "lbs": block},
        "train": {"num_scans": 2, "phrit": block, "lbs": block},
    }
    (run / "test_metrics.json").write_text(json.dumps({"summary": summary}))


def test_a_world_with_more_poses_is_a_line_of_its_own(tiny_world, tmp_path):
    """Runs that differ in the world's poses per subject are not one curve: the trend is fitted
    over the runs of one (subjects, poses) world only, and the table names both."""
    study = tmp_path / "study"
    posed = tmp_path / "world-poses"
    shutil.copytree(tiny_world, posed)
    info = json.loads((posed / "world.json").read_text())
    info["config"]["scans"]["extra_train_poses"] = 3
    (posed / "world.json").write_text(json.dumps(info))
    for tag, n in {"a": 2000, "b": 8000}.items():  # error = 3 - 0.5 log10(samples)
        _run(study, tag, tiny_world, n, 3.0 - 0.5 * math.log10(n * 8))
    _run(study, "c", posed, 32000, 0.1)  # far off the line: joining it would bend the trend
    runs = st.collect(study)
    poses = {r["tag"]: r["poses"] for r in runs}
    assert poses["c"] == poses["a"] + 3
    t = st.trend(runs, "test", "phrit_fit", st.R2T)
    assert t["points"] == 2 and t["per_decade"] == pytest.approx(-0.5)
    subjects = runs[0]["subjects"]
    assert f"| {subjects} × {poses['a']} | 2 |" in st.table(study, runs)


def test_table_ratio_trend_digest_and_figure(tiny_world, tmp_path):
    study = tmp_path / "study"
    other = tmp_path / "world-more"
    shutil.copytree(tiny_world, other)  # a second world with the same test set
    # error = 3 - 0.5 log10(samples): the trend recovers the slope and its value at the paper's
    steps = {"a": 2000, "b": 8000}
    for tag, n in steps.items():
        _run(study, tag, tiny_world if tag == "a" else other, n, 3.0 - 0.5 * math.log10(n * 8))
    _run(study, "wide", other, 8000, 1.0, refnet=(256, 8))
    ref = {"method": "lbs", **{k: 2.0 for k in KEYS}}
    (study / "references").mkdir()
    (study / "references" / "pointcloud_metrics.json").write_text(json.dumps({"summary": [ref]}))

    runs = st.collect(study)
    assert [r["tag"] for r in runs] == ["a", "b", "wide"]  # by compute, then network width
    assert runs[0]["samples"] == 16000 and runs[0]["subjects"] == 2  # the tiny world's
    t = st.trend(runs, "test", "phrit_fit", st.R2T)
    assert t["points"] == 2 and t["per_decade"] == pytest.approx(-0.5)
    assert t["at_paper"] == pytest.approx(3.0 - 0.5 * math.log10(st.PAPER_SAMPLES))
    body = st.table(study, runs)
    e_b = 3.0 - 0.5 * math.log10(64000)
    assert f"{e_b / 2.0:.2f} / {e_b / 2.0:.2f}" in body  # ÷ LBS fit
    assert "10.0 / 2.0" in body  # wall minutes
    assert "identical" in body and "DIFFERENT" not in body
    floor = st.scan_floor(tiny_world)
    assert 0.0 < floor[st.S2R] < floor[st.R2S]  # the scan has holes: the truth covers more
    assert f"{floor[st.S2R]:.3f}" in body
    png = st.figure(study, runs)
    assert png[:8] == b"\x89PNG\r\n\x1a\n"

    reg = next((other / "scans" / "handsOnly_testDataset_REGISTRATIONS").glob("*"))
    reg.write_bytes(reg.read_bytes() + b"\0")  # one byte more in one test registration
    assert st.digest_of_test_scans(other) != st.digest_of_test_scans(tiny_world)
    body = st.table(study, runs)
    assert "Test registrations of the 2 worlds (SHA-256 over names and bytes): DIFFERENT" in body
    assert "Test scans and truths of the 2 worlds (SHA-256 over names and bytes): identical" in body


def test_main_writes_the_table_and_names_a_missing_study(tiny_world, tmp_path, capsys):
    assert st.main([str(tmp_path / "nothing")]) == 2
    assert "nothing/runs: no such folder" in capsys.readouterr().err
    _run(tmp_path, "a", tiny_world, 100, 1.5)
    assert st.main([str(tmp_path)]) == 0
    text = (tmp_path / "scaling.md").read_text()
    assert "| a |" in text and "python -m phrit.reports.scaling" in text
    assert (tmp_path / "scaling.png").stat().st_size > 1000
    data = json.loads((tmp_path / "scaling.json").read_text())
    assert np.isclose(data["runs"][0]["summary"]["test"]["phrit_fit"][st.T2R], 1.5)
    assert "Not finished" not in text
    # a run still training (checkpoints, no test metrics) and one killed before its first
    # checkpoint are named, with the step a resume starts from; the table keeps the finished
    (tmp_path / "runs" / "b" / "checkpoints").mkdir(parents=True)
    for name in ("step000500.ckpt", "step001000.ckpt", "last.ckpt"):
        (tmp_path / "runs" / "b" / "checkpoints" / name).write_bytes(b"")
    (tmp_path / "runs" / "c").mkdir()
    assert st.unfinished(tmp_path) == [("b", 1000), ("c", None)]
    assert st.main([str(tmp_path)]) == 0
    text = (tmp_path / "scaling.md").read_text()
    assert "| a |" in text and "| b |" not in text
    named = "`b` (checkpoint at step 1,000), `c` (no checkpoint)."
    assert f"Not finished (`make scaling` resumes them): {named}" in text


def test_fit_sweep_table_orders_the_settings(tmp_path):
    assert st.fit_sweep_table(tmp_path) == ""
    for steps, res, err in ((300, 64, 1.2), (100, 96, 1.4), (100, 64, 1.5)):
        out = tmp_path / "fit_sweep" / f"steps{steps}-res{res}"
        out.mkdir(parents=True)
        entry = {"method": "phrit_registration", "scans": 4, "seconds": 12.0}
        entry |= {k: err for k in KEYS}
        sizes = {"steps": steps, "fit_resolution": res}
        (out / "pointcloud_metrics.json").write_text(
            json.dumps({"sizes": sizes, "summary": [entry, {"method": "lbs", "scans": 4}]})
        )
    lines = [ln for ln in st.fit_sweep_table(tmp_path).splitlines() if ln[2:3].isdigit()]
    assert [ln.split(" | ")[:2] for ln in lines] == [
        ["| 100", "64³"],
        ["| 100", "96³"],
        ["| 300", "64³"],
    ]
    assert "1.500" in lines[0] and "1.200" in lines[2]
