"""The point-cloud benchmark keeps only rows that the current run would make (issue 32, item 3).

Each row records what made it (the PHRIT checkpoint's content hash, the world's inputs,
``bench_dir``, the sizes); a row made by anything else is refitted on resume. ``resume=false``
starts from no rows, even after a killed run, and a second run into an ``out`` that a live run
is writing to stops with one line. Tiny sizes, two methods, the session's trained checkpoint;
the two fits (minutes each on a loaded CPU) are stand-ins that count their calls, since what is
tested is which rows are fitted, not how.
"""

from __future__ import annotations

import hashlib
import json
import logging
import multiprocessing as mp
import os
import shutil
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from phrit.training.run_dir import claim_run_dir
from tests.helpers import compose_config

TINY = [
    "pointcloud.scans=1",
    "pointcloud.steps=3",
    "pointcloud.resolution=24",
    "pointcloud.fit_resolution=16",
    "methods=[lbs,phrit_registration]",
    "figure_scans=0",
]


def _overrides(world: Path, checkpoint: Path, out: Path, bench_dir: Path) -> list[str]:
    return [
        f"paths.world={world}",
        f"checkpoint={checkpoint}",
        f"bench_dir={bench_dir}",
        f"out={out}",
        *TINY,
    ]


def _bench(tmp_path: Path, overrides: list[str]) -> list[dict]:
    from phrit.benchmarks.pointcloud import bench

    bench(compose_config("pointcloud", overrides, tmp_path))
    return _rows(Path(overrides[3].removeprefix("out=")))


def _rows(out: Path) -> list[dict]:
    text = (out / "pointcloud_rows.jsonl").read_text()
    return [json.loads(line) for line in text.splitlines() if line.strip()]


@pytest.fixture
def fits(monkeypatch) -> dict:
    """``fit_lbs`` / ``fit_phrit`` of the benchmark replaced by stand-ins (the MANO template
    at the scan's centroid; the scan's own mesh) that count their calls."""
    import phrit.benchmarks.pointcloud as pb

    calls = {"lbs": 0, "phrit": 0}

    def fit_lbs(layer, scan, config=None):
        calls["lbs"] += 1
        v = layer.v_template.numpy() - layer.v_template.numpy().mean(0) + scan.points.mean(0)
        return SimpleNamespace(
            pose=np.zeros(48),
            betas=np.zeros(layer.num_betas),
            trans=np.zeros(3),
            vertices=v,
            keypoints=np.zeros((21, 3)),
        )

    def fit_phrit(layer, scan, keypoints, config=None, output_layer=None):
        calls["phrit"] += 1
        return SimpleNamespace(vertices=scan.points, faces=scan.faces)

    monkeypatch.setattr(pb, "fit_lbs", fit_lbs)
    monkeypatch.setattr(pb, "fit_phrit", fit_phrit)
    return calls


@pytest.fixture
def checkpoint(trained_run, tmp_path) -> Path:
    """A copy of the session's trained PHRIT checkpoint (free to overwrite)."""
    path = tmp_path / "phrit" / "last.ckpt"
    path.parent.mkdir()
    shutil.copyfile(Path(trained_run["log_dir"]) / "checkpoints" / "last.ckpt", path)
    return path


def _perturb(path: Path) -> None:
    """Overwrite ``path`` with other weights: the largest weight matrix scaled by 1.5."""
    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    sd = ckpt["state_dict"]
    name = max(
        (k for k, v in sd.items() if k.endswith("weight") and v.ndim == 2),
        key=lambda k: sd[k].numel(),
    )
    sd[name] = sd[name] * 1.5
    torch.save(ckpt, path)


def test_new_weights_at_the_same_checkpoint_path_are_refitted(
    tiny_world, checkpoint, fits, tmp_path, caplog, monkeypatch
):
    import phrit.benchmarks.pointcloud as pb

    drawn = []
    monkeypatch.setattr(pb, "write_figure", lambda path, figure: drawn.append(figure))
    out, bench_dir = tmp_path / "pc", tmp_path / "no-runs"
    bench_dir.mkdir()
    overrides = [*_overrides(tiny_world, checkpoint, out, bench_dir), "figure_scans=1"]
    before = {r["method"]: r for r in _bench(tmp_path, overrides)}
    # the figure's scan-only PHRIT cell says why it is empty: not asked for (not "failed")
    ((_name, _scan, lbs_mesh, phrit_mesh),) = drawn[0]
    assert phrit_mesh == "not run"
    assert isinstance(lbs_mesh, tuple) and lbs_mesh[0].shape[1] == 3
    old_sha = hashlib.sha256(checkpoint.read_bytes()).hexdigest()
    assert before["phrit_registration"]["provenance"]["checkpoint_sha256"] == old_sha
    assert before["lbs"]["provenance"]["bench_dir"] == str(bench_dir.resolve())
    _perturb(checkpoint)
    new_sha = hashlib.sha256(checkpoint.read_bytes()).hexdigest()
    assert fits == {"lbs": 1, "phrit": 1}
    with caplog.at_level(logging.INFO, logger="phrit.benchmarks.pointcloud"):
        after = _bench(tmp_path, overrides)
    assert fits == {"lbs": 2, "phrit": 2}  # both rows refitted
    assert sorted(r["method"] for r in after) == ["lbs", "phrit_registration"]
    assert {r["provenance"]["checkpoint_sha256"] for r in after} == {new_sha}
    why = [r.getMessage() for r in caplog.records if "refitted" in r.getMessage()]
    assert len(why) == 1 and "2 kept row(s)" in why[0] and "checkpoint_sha256" in why[0], why
    assert _bench(tmp_path, overrides) == after and fits == {"lbs": 2, "phrit": 2}  # kept


def test_a_killed_fresh_run_leaves_no_old_rows_to_adopt(
    tiny_world, checkpoint, fits, tmp_path, monkeypatch
):
    import phrit.benchmarks.pointcloud as pb

    out, bench_dir = tmp_path / "pc", tmp_path / "no-runs"
    bench_dir.mkdir()
    overrides = _overrides(tiny_world, checkpoint, out, bench_dir)
    fitted = _bench(tmp_path, overrides)
    # rows that only an earlier run could have written (a marker value in every row)
    marked = [{**r, "v2s_recon_to_scan_mm": 999.0} for r in fitted]
    (out / "pointcloud_rows.jsonl").write_text("".join(json.dumps(r) + "\n" for r in marked))

    class Killed(BaseException):
        pass

    def killed(*args, **kwargs):
        raise Killed

    with monkeypatch.context() as m:
        m.setattr(pb, "fit_lbs", killed)
        with pytest.raises(Killed):
            _bench(tmp_path, [*overrides, "resume=false"])
    assert _rows(out) == []
    again = _bench(tmp_path, overrides)  # resume=true: nothing of the earlier run is left
    assert sorted(r["method"] for r in again) == ["lbs", "phrit_registration"]
    assert all(r["v2s_recon_to_scan_mm"] < 999.0 for r in again), again
    assert fits == {"lbs": 2, "phrit": 2}


def _hold(path: str, ready, done) -> None:
    claim_run_dir(path)
    ready.set()
    done.wait(120)


def test_a_second_run_into_a_held_out_folder_stops_with_one_line(tiny_world, checkpoint, tmp_path):
    out, bench_dir = tmp_path / "pc", tmp_path / "no-runs"
    bench_dir.mkdir()
    out.mkdir()
    rows = out / "pointcloud_rows.jsonl"
    rows.write_text('{"method": "lbs", "scan": "holder"}\n')  # the live run's rows so far
    ctx = mp.get_context("fork")
    ready, done = ctx.Event(), ctx.Event()
    holder = ctx.Process(target=_hold, args=(str(out), ready, done))
    holder.start()
    try:
        assert ready.wait(30)
        overrides = _overrides(tiny_world, checkpoint, out, bench_dir)
        proc = subprocess.run(
            [sys.executable, "-m", "phrit.benchmarks.pointcloud", *overrides, "resume=false"],
            capture_output=True,
            text=True,
            timeout=300,
            env={**os.environ, "HYDRA_FULL_ERROR": "0"},
        )
    finally:
        done.set()
        holder.join(30)
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert str(out.resolve()) in lines[0] and f"pid {holder.pid}" in lines[0], lines
    assert rows.read_text() == '{"method": "lbs", "scan": "holder"}\n'  # the holder's rows
