"""Can the scan-only placement find the fingers? Every start of the LBS placement on stress cases.

The scan-only fit (:func:`phrit.fitting.scan.place_lbs`) anneals the best few rigid placements
of each start pose and keeps the one with the lowest placement error (a trimmed two-way
distance). A case can fail in two ways: no start reaches the right finger assignment (a search
problem: more or other starts are needed), or one does and another scores better (a scoring
problem). For each case of the stress corpus (:mod:`phrit.world.stress`, built in memory), this
prints every annealed start, best first: its placement error, where it started, and each of
its five fingertips' distance to the truth (mm; the MANO tip convention, as
:mod:`phrit.benchmarks.stress_fit` scores them), and writes the rows to ``--out`` (JSON).

    OMP_NUM_THREADS=1 python scripts/stress_starts.py --world data/world --cases 2,6,10,19 \\
        [--start-poses mean,flat,curled] [--extra-start x3=3.0 ...] [--out starts.json]

``--extra-start NAME=FACTOR`` adds a start pose: the model's mean hand pose times ``FACTOR``
(as ``curled`` is twice it), for trying other starts without editing the code.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

MM_PER_M = 1000.0
TIPS = [4, 8, 12, 16, 20]  # OpenPose fingertip keypoints, thumb -> little


def case_rows(world: Path, indices: list[int], config, n_cases: int = 20) -> list[dict]:
    """One row per annealed start of each case ``indices`` of the ``n_cases`` corpus."""
    from phrit.fitting import scan as scan_fit
    from phrit.formats.ply import write_ply
    from phrit.mano import ManoLayer
    from phrit.world.stress import _world_models, case_list, make_case

    cfg, true_model, resolve = _world_models(world)
    layer = ManoLayer(world / "mano" / "MANO_RIGHT.pkl", dtype=torch.float64)
    cases = case_list(n_cases)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in indices:
            case = cases[i]
            arrays = make_case(case, cfg, true_model, resolve)
            pv, pf, pn = arrays["input"]
            path = Path(tmp) / f"{case.name}.ply"
            write_ply(path, pv, pf, normals=pn)
            scan = scan_fit.load_scan(path, is_left=case.side != "right")
            t0 = time.perf_counter()
            found = scan_fit.placement_candidates(layer, scan, config=config)
            seconds = time.perf_counter() - t0
            for rank, (err, start, frame, params, _) in enumerate(found):
                world_params = scan_fit._lbs_to_world(layer, params, frame)
                with torch.no_grad():
                    _, kp = scan_fit._lbs_eval(
                        layer, world_params["pose"], world_params["betas"], world_params["trans"]
                    )
                tips = kp[0].double().numpy()[TIPS]
                off = np.linalg.norm(tips - arrays["truth_tip_surface"], axis=1) * MM_PER_M
                rows.append(
                    {
                        "case": case.name,
                        "rank": rank,
                        "start": start,
                        "placement_error_mm": float(err * MM_PER_M),
                        "tip_error_mm": [float(x) for x in off],
                        "seconds": seconds,
                    }
                )
    return rows


def main(argv=None) -> None:
    from phrit.fitting import scan as scan_fit
    from phrit.util.atomic import write_json

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--world", type=Path, default=Path("data/world"))
    p.add_argument("--cases", default="2,6,10,19", help="corpus case numbers (comma-separated)")
    p.add_argument("--start-poses", default=None, help="comma-separated (default: the config's)")
    p.add_argument("--extra-start", action="append", default=[], metavar="NAME=FACTOR")
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    for item in args.extra_start:
        name, _, factor = item.partition("=")
        if not name or not factor:
            p.error(f"--extra-start: expected NAME=FACTOR, got {item!r}")
        scan_fit.START_POSES[name] = scan_fit.mean_hand_pose_times(float(factor))
    config = scan_fit.ScanFitConfig()
    if args.start_poses:
        config = dataclasses.replace(config, start_poses=tuple(args.start_poses.split(",")))
    rows = case_rows(args.world, [int(c) for c in args.cases.split(",")], config)
    for r in rows:
        if r["rank"] == 0:
            print(f"{r['case']} ({r['seconds']:.0f} s)")
        ok = "all tips < 20 mm" if max(r["tip_error_mm"]) < 20 else ""
        tips = " ".join(f"{x:4.0f}" for x in r["tip_error_mm"])
        print(f"  {r['placement_error_mm']:5.2f} mm  {r['start']:<8} tips {tips}  {ok}")
    print(leave_one_out_summary(rows, config.start_poses))
    if args.out:
        write_json(args.out, {"rows": rows}, indent=2)


def leave_one_out_summary(rows: list[dict], start_poses) -> str:
    """With every start pose and with all but each one: how many cases' best-scoring start
    (lowest placement error) has a fingertip more than 20 mm off (which), how many have
    every tip within 15 mm, and the mean over cases of the best start's worst tip (mm): what
    each start pose adds to the search."""
    cases = sorted({r["case"] for r in rows})

    def line(label: str, without: str | None) -> str:
        worst = {}
        for case in cases:
            kept = [r for r in rows if r["case"] == case and r["start"] != without]
            if kept:
                worst[case] = max(min(kept, key=lambda r: r["rank"])["tip_error_mm"])
        wrong = [c[:2] for c, w in worst.items() if w > 20]
        within = sum(w <= 15 for w in worst.values())
        mean = sum(worst.values()) / max(len(worst), 1)
        return (
            f"  {label:<18} tip > 20 mm: {len(wrong):2d} ({' '.join(wrong)}); "
            f"every tip within 15 mm: {within}; mean worst tip {mean:.1f} mm"
        )

    lines = [f"the best-scoring start of each of {len(cases)} cases:"]
    lines.append(line("every start pose", None))
    lines += [line(f"without {pose}", pose) for pose in start_poses]
    return "\n".join(lines)
