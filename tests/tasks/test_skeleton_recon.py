"""The YT3D-style benchmark end to end on the tiny world: NASA / HALO / HALO (keypoints)
trained by `phrit.cli.train exp=...`, PHRIT from the session's tiny training, all scored by
`phrit.cli.evaluate exp=yt3d` with the same metric code."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from phrit.baselines.occupancy import PartOccupancyNetwork
from phrit.benchmarks.metrics import skeleton_recon_metrics
from phrit.cli.evaluate import evaluate
from phrit.data.yt3d import YT3DSkeletonDataset
from phrit.tasks.skeleton_recon import summarise, table_markdown
from tests.helpers import compose_config

METHODS = ("nasa", "halo", "halo_kp", "lbs", "phrit")


def _eval_overrides(world: Path, bench: Path, out: Path, extra=()) -> list[str]:
    return [
        "exp=yt3d",
        f"bench_dir={bench}",
        f"data.root={world / 'yt3d'}",
        f"data.model_path={world / 'mano' / 'MANO_RIGHT.pkl'}",
        "task.metrics.n_points=3000",
        "task.metrics.n_samples=3000",
        "task.figure.hands=2",
        *[f"task.methods.{m}.resolution=17" for m in ("nasa", "halo", "halo_kp")],
        *[f"task.methods.{m}.initial_resolution=9" for m in ("nasa", "halo", "halo_kp")],
        "task.methods.phrit.resolution=24",
        f"hydra.run.dir={out}",
        *extra,
    ]


@pytest.fixture(scope="module")
def benchmark(tiny_world, bench_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("eval")
    cfg = compose_config("evaluate", _eval_overrides(tiny_world, bench_dir, out), out)
    return {"result": evaluate(cfg), "out": out}


def test_occupancy_baselines_train_log_and_reload(bench_dir):
    for exp, frames, code in (
        ("nasa", "ground_truth", False),
        ("halo", "ground_truth", True),
        ("halo_kp", "keypoints", True),
    ):
        run = bench_dir / exp
        assert (run / "metrics.json").is_file()
        net = PartOccupancyNetwork.from_checkpoint(run / "checkpoints" / "last.ckpt")
        assert (net.frames, net.shape_code) == (frames, code)
        ea = EventAccumulator(str(run))
        ea.Reload()
        tags = set(ea.Tags()["scalars"])
        assert {"train/occupancy", "train/part", "train/loss", "val/iou_points"} <= tags
        assert all(np.isfinite(e.value) for e in ea.Scalars("train/loss"))
        ckpt = torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)
        assert ckpt["global_step"] == 80


def test_every_method_is_scored_with_times_and_a_figure(benchmark):
    out = benchmark["out"]
    doc = json.loads((out / "yt3d_metrics.json").read_text())
    assert [e["method"] for e in doc["summary"]] == list(METHODS)
    hands = {r["annotation_id"] for r in doc["rows"]}
    assert len(doc["rows"]) == len(METHODS) * len(hands) == len(METHODS) * 4
    for r in doc["rows"]:
        if r["failed"]:  # an 80-step occupancy net may have no surface in the box yet, or one
            # cut open by the box (on the calibrated world's hands)
            assert r["method"] in ("nasa", "halo", "halo_kp")
            assert "level set" in r["failed"] or "not closed" in r["failed"], r["failed"]
            assert np.isnan(r["iou"])
        else:
            assert 0.0 <= r["iou"] <= 1.0 and r["chamfer_l1_mm"] > 0, r["method"]
            assert 0.0 <= r["normal_consistency"] <= 1.0
        assert r["seconds"] > 0
    # failures are allowed per hand, not for a whole method family: an 80-step NASA / HALO
    # still meshes some hands, and those are scored
    occupancy = [r for r in doc["rows"] if r["method"] in ("nasa", "halo", "halo_kp")]
    meshed = [r for r in occupancy if not r["failed"]]
    assert meshed, "no occupancy baseline meshed a single hand: nothing of theirs was scored"
    assert all(0.0 < r["iou"] <= 1.0 for r in meshed)
    for e in doc["summary"]:
        if e["method"] in ("lbs", "phrit"):  # PHRIT's canonical mesh is watertight by design
            assert e["failed"] == 0 and 0.0 <= e["iou"] <= 1.0
    phrit = next(e for e in doc["summary"] if e["method"] == "phrit")
    assert phrit["ratio_to_phrit"] == pytest.approx(1.0)
    table = (out / "yt3d_table.md").read_text()
    assert "| HALO (keypoints) | keypoints |" in table and "MISE marching cubes 9³ -> 17³" in table
    assert (out / "yt3d_figure.png").stat().st_size > 10_000
    metrics = benchmark["result"]["metrics"]
    assert {f"test/{m}/iou" for m in METHODS} <= set(metrics)


def test_the_oracle_row_is_the_metric_of_the_fitted_mesh(tiny_world, benchmark):
    """Recompute one row independently: the LBS oracle's mesh against the ground truth with
    the task's random stream gives exactly the reported numbers."""
    ds = YT3DSkeletonDataset(tiny_world / "yt3d", "test", tiny_world / "mano" / "MANO_RIGHT.pkl")
    doc = json.loads((benchmark["out"] / "yt3d_metrics.json").read_text())
    row = next(r for r in doc["rows"] if r["method"] == "lbs" and r["annotation_id"] == 1)
    s = ds[1]
    want = skeleton_recon_metrics(
        (s["lbs_vertices"], s["lbs_faces"]),
        (s["gt_vertices"], s["gt_faces"]),
        n_points=3000,
        n_samples=3000,
        rng=np.random.default_rng([0, 1]),
    )
    for k, v in want.items():
        assert row[k] == pytest.approx(v, rel=1e-12), k
    # dense correspondence: the oracle's vertices sit at their own template places, so its
    # error is their distance from the true hand's template vertices
    assert s["gt_template"].shape == s["lbs_vertices"].shape
    d = np.linalg.norm(s["lbs_vertices"] - s["gt_template"], axis=1) * 1000
    assert row["corr_mean_mm"] == pytest.approx(d.mean())
    assert row["corr_p95_mm"] == pytest.approx(np.percentile(d, 95))
    phrit = next(r for r in doc["rows"] if r["method"] == "phrit" and r["annotation_id"] == 1)
    assert 0 < phrit["corr_mean_mm"] <= phrit["corr_p95_mm"]
    assert all("corr_mean_mm" not in r for r in doc["rows"] if r["method"] in ("nasa", "halo"))
    # the LBS fit of a MANO-format annotation is close to the true hand
    assert row["iou"] > 0.8 and row["chamfer_l1_mm"] < 4.0  # tiny world: a coarse model


def test_summary_means_and_ratios():
    rows = [
        {
            "method": m,
            "label": m.upper(),
            "inputs": "kp",
            "mesh": "grid",
            "iou": iou,
            "chamfer_l1_mm": cd,
            "normal_consistency": 0.9,
            "seconds": sec,
            "vertices": 10,
        }
        for m, iou, cd, sec in (
            ("halo", 0.8, 2.0, 4.0),
            ("halo", 0.6, 4.0, 6.0),
            ("phrit", 0.9, 1.0, 0.1),
            ("phrit", 0.7, 3.0, 0.3),
        )
    ]
    failed = {
        **rows[0],
        "iou": float("nan"),
        "chamfer_l1_mm": float("nan"),
        "seconds": 2.0,
        "failed": "empty level set",
    }
    summary = summarise(rows, ["phrit", "halo"])
    assert [e["method"] for e in summary] == ["phrit", "halo"]
    halo = summary[1]
    assert halo["iou"] == pytest.approx(0.7) and halo["chamfer_l1_mm"] == pytest.approx(3.0)
    assert halo["ratio_to_phrit"] == pytest.approx(5.0 / 0.2)
    assert "| HALO | kp | 0.700 | 3.000 | 0.900 | – | 5.000 | 25.0 | 2/2 |" in table_markdown(
        summary, "t"
    )
    assert summarise(rows[:2], ["halo"])[0]["ratio_to_phrit"] is None
    # a failed hand: metrics over the meshed hands, time over all, counted in "meshed"
    halo = summarise([*rows, failed], ["phrit", "halo"])[1]
    assert halo["iou"] == pytest.approx(0.7) and halo["failed"] == 1
    assert halo["seconds"] == pytest.approx(4.0)
    assert "| 2/3 |" in table_markdown([halo], "t")


def test_methods_can_be_switched_off_and_bad_figure_columns_are_named(
    tiny_world, bench_dir, tmp_path
):
    from phrit.cli.train import build_task

    nulls = [f"task.methods.{m}=null" for m in METHODS]
    cfg = compose_config(
        "evaluate", _eval_overrides(tiny_world, bench_dir, tmp_path, nulls), tmp_path
    )
    with pytest.raises(ValueError, match="methods: nothing to evaluate"):
        build_task(cfg.task)
    cfg = compose_config(
        "evaluate",
        _eval_overrides(tiny_world, bench_dir, tmp_path, ["task.methods.halo_kp=null"]),
        tmp_path,
    )
    with pytest.raises(ValueError, match=r"figure.columns: \['halo_kp'\]"):
        build_task(cfg.task)
