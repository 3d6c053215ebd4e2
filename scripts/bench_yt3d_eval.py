"""Time the skeleton-driven benchmark's evaluation of the occupancy baselines, before / after.

Runs ``phrit.cli.evaluate exp=yt3d`` for NASA / HALO / HALO (keypoints) only (PHRIT and the LBS
oracle off, no figure) on the same checkpoints twice in one invocation: once with the code of
``--reference`` (a git revision, exported with ``git archive`` into a temporary folder and put
first on ``PYTHONPATH``) and once with this checkout's ``src``; each in a fresh subprocess with
the same thread count. Prints the test phase's wall time of each (the YT3D dataset's set-up, the
same code and time in both, is timed apart), each method's mean seconds per hand, the ratio
reference / current, and whether every (method, annotation) metric is equal in both runs.

Usage (repository root)::

    python scripts/bench_yt3d_eval.py --reference 3834aa8 --bench-dir outputs/bench-yt3d \\
        --limit 3 [--world data/world] [--markdown outputs/bench/yt3d_eval.md]

``--limit`` evaluates the first N test hands (the full benchmark has 12).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
METHODS = ("nasa", "halo", "halo_kp")
METRICS = ("iou", "chamfer_l1_mm", "normal_consistency")

# Run inside each subprocess (the phrit on PYTHONPATH is the one timed): argv = out_dir, then
# Hydra overrides; prints one json line of timings.
_RUN_ONE = r"""
import json, sys, time
from pathlib import Path
import lightning as L
from hydra import compose, initialize_config_dir
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import open_dict
try:
    from phrit.util.config_dir import config_dir
    from phrit.cli.train import build_task
except ImportError:  # a --reference revision from before the package regroup (flat modules)
    from phrit.config_dir import config_dir
    from phrit.train import build_task

out, overrides = sys.argv[1], sys.argv[2:]
with initialize_config_dir(version_base="1.3", config_dir=config_dir()):
    cfg = compose(config_name="evaluate", overrides=overrides, return_hydra_config=True)
cfg.hydra.runtime.output_dir = out
HydraConfig.instance().set_config(cfg)
with open_dict(cfg):
    del cfg.hydra
L.seed_everything(cfg.seed, workers=True)
t0 = time.perf_counter()
dm = instantiate(cfg.data)
dm.setup("test")
t1 = time.perf_counter()
task = build_task(cfg.task, dm)
trainer = instantiate(cfg.trainer, logger=False, callbacks=[], enable_progress_bar=False)
trainer.test(task, datamodule=dm, verbose=False)
t2 = time.perf_counter()
import phrit
print("TIMING " + json.dumps({"setup_s": t1 - t0, "test_s": t2 - t1, "phrit": phrit.__file__}))
"""


def export_revision(rev: str, dest: Path) -> Path:
    """``src/`` and ``conf/`` of git revision ``rev`` unpacked under ``dest``; returns that
    ``src``."""
    archive = subprocess.run(
        ["git", "-C", str(REPO), "archive", rev, "src", "conf"], check=True, capture_output=True
    ).stdout
    dest.mkdir(parents=True, exist_ok=True)
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    return dest / "src"


def run_evaluation(src: Path, out: Path, args) -> dict:
    """One evaluation with the phrit of ``src``; its timings and ``yt3d_metrics.json``."""
    world = Path(args.world).resolve()
    overrides = [
        "exp=yt3d",
        f"bench_dir={Path(args.bench_dir).resolve()}",
        f"data.root={world / 'yt3d'}",
        f"data.model_path={world / 'mano' / 'MANO_RIGHT.pkl'}",
        f"data.limit={args.limit}",
        "task.methods.phrit=null",
        "task.methods.lbs=null",
        "task.figure.hands=0",
        "task.figure.columns=[]",
        *args.override,
    ]
    env = {**os.environ, "PYTHONPATH": str(src)}
    proc = subprocess.run(
        [sys.executable, "-c", _RUN_ONE, str(out), *overrides],
        env=env,
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    if proc.returncode != 0:
        raise SystemExit(f"evaluation with {src} failed:\n{proc.stderr[-4000:]}")
    line = next(x for x in proc.stdout.splitlines() if x.startswith("TIMING "))
    timing = json.loads(line[len("TIMING ") :])
    if not timing["phrit"].startswith(str(src)):
        raise SystemExit(f"the run meant for {src} imported phrit from {timing['phrit']}")
    timing["metrics"] = json.loads((out / "yt3d_metrics.json").read_text())
    return timing


def compare_rows(ref: list[dict], cur: list[dict]) -> tuple[bool, float]:
    """Whether every metric of every (method, annotation) row is equal; the largest
    difference."""
    key = lambda r: (r["method"], r["annotation_id"])  # noqa: E731
    a, b = {key(r): r for r in ref}, {key(r): r for r in cur}
    if a.keys() != b.keys():
        return False, float("inf")
    worst, equal = 0.0, True
    for k in a:
        for m in METRICS:
            x, y = a[k][m], b[k][m]
            if x != y and not (x != x and y != y):  # NaN (a failed hand) equals NaN
                equal = False
                worst = max(worst, abs(x - y))
    return equal, worst


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reference", required=True, help="git revision of the 'before' code")
    parser.add_argument("--bench-dir", default="outputs/bench-yt3d")
    parser.add_argument("--world", default="data/world")
    parser.add_argument("--limit", type=int, default=3, help="test hands evaluated")
    parser.add_argument("--override", action="append", default=[], help="extra Hydra override")
    parser.add_argument("--markdown", default=None)
    args = parser.parse_args()
    for m in METHODS:
        ckpt = Path(args.bench_dir) / m / "checkpoints" / "last.ckpt"
        if not ckpt.is_file():
            raise SystemExit(f"bench_yt3d_eval: {ckpt} does not exist (make bench-yt3d first)")
    with tempfile.TemporaryDirectory(prefix="bench_yt3d_eval_") as tmp:
        tmp = Path(tmp)
        ref_src = export_revision(args.reference, tmp / "reference")
        runs = {}
        # this checkout first: a machine that gets busier later only flatters the reference
        for tag, src in (("current", REPO / "src"), ("reference", ref_src)):
            (tmp / f"out-{tag}").mkdir()
            runs[tag] = run_evaluation(src, tmp / f"out-{tag}", args)
            r = runs[tag]
            print(f"{tag}: test phase {r['test_s']:.1f} s, set-up {r['setup_s']:.1f} s")
    ref, cur = runs["reference"], runs["current"]
    equal, worst = compare_rows(ref["metrics"]["rows"], cur["metrics"]["rows"])
    per = {
        tag: {e["method"]: e["seconds"] for e in runs[tag]["metrics"]["summary"]} for tag in runs
    }
    ratio = ref["test_s"] / cur["test_s"]
    threads = os.environ.get("OMP_NUM_THREADS", "unset")
    lines = [
        f"YT3D evaluation of {', '.join(METHODS)} on {args.limit} test hands "
        f"({Path(args.bench_dir)}), reference {args.reference} vs this checkout, "
        f"torch threads from the environment (OMP_NUM_THREADS={threads})",
        f"test phase (meshing + metrics + warm-up): {ref['test_s']:.1f} s -> "
        f"{cur['test_s']:.1f} s, ratio {ratio:.2f}",
        "meshing, s per hand: "
        + ", ".join(f"{m} {per['reference'][m]:.2f} -> {per['current'][m]:.2f}" for m in METHODS),
        f"metrics of every (method, hand) row equal: {equal}"
        + ("" if equal else f" (largest difference {worst:.3g})"),
    ]
    print("\n".join(lines))
    if args.markdown:
        from phrit.util.atomic import write_text

        md = "## YT3D evaluation of the occupancy baselines (before / after)\n\n" + "".join(
            f"- {x}\n" for x in lines
        )
        write_text(Path(args.markdown), md)


if __name__ == "__main__":
    main()
