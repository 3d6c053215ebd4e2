"""The capacity check's table (``make capacity``): one row per run under ``outputs/capacity``.

Each run folder ``<subset>-<fix>`` holds a training run's ``test_metrics.json`` (its own
training scans, reconstructed from their registrations' keypoints and trained γ) and
``probe.json`` (:mod:`scripts.capacity_probe`: the error of each stage of the model). The
table gives, in mm, V2S scan→recon / recon→scan of the layer's mesh (the test), of the
posed-space SDF's own surface, of the layer without the skinning-weight blend, the implicit
residual at the scan points, the forward/inverse cycle error at the canonical mesh, the scan
floor, and the LBS registration.

Usage: ``python scripts/capacity_table.py outputs/capacity [--out outputs/capacity/capacity.md]``
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from phrit.atomic import write_text
from phrit.reporting import markdown_table

S2R, R2S = "v2s_scan_to_recon_mm", "v2s_recon_to_scan_mm"


def _pair(rows: list[dict], key: str) -> str:
    have = [r[key] for r in rows if key in r]
    if not have:
        return "–"
    return f"{np.mean([h[S2R] for h in have]):.3f} / {np.mean([h[R2S] for h in have]):.3f}"


def _mean(rows: list[dict], key: str) -> str:
    have = [r[key] for r in rows if key in r]
    return f"{np.mean(have):.3f}" if have else "–"


def table(root: Path) -> str:
    body = []
    for run in sorted(p for p in root.iterdir() if (p / "probe.json").is_file()):
        probe = json.loads((run / "probe.json").read_text())
        rows = probe["scans"]
        test = {}
        metrics = run / "test_metrics.json"
        if metrics.is_file():
            test = json.loads(metrics.read_text())["summary"].get("train", {})
        lbs = test.get("lbs")
        body.append(
            [
                run.name,
                str(len(rows)),
                _pair(rows, "layer"),
                _pair(rows, "layer_argmax"),
                _pair(rows, "posed_sdf"),
                _mean(rows, "implicit_mm"),
                _mean(rows, "cycle_mm"),
                _pair(rows, "floor"),
                f"{lbs[S2R]:.3f} / {lbs[R2S]:.3f}" if lbs else "–",
            ]
        )
    head = [
        "run",
        "scans",
        "layer",
        "layer, no blend",
        "posed SDF surface",
        "implicit |f|",
        "cycle",
        "scan floor",
        "LBS registration",
    ]
    return (
        markdown_table(head, body)
        + "\nmm; pairs are V2S scan→recon / recon→scan against the scan, on the run's own "
        "training scans (registration keypoints, trained γ). *layer*: the inference layer "
        "(forward DeformNets blended by skinning weights, exact path) at the probe's "
        "resolution; *no blend*: each vertex deformed by its largest-weight part only; "
        "*posed SDF surface*: marching cubes of f(C_p g_p⁻¹(D_p⁻¹ x)) in posed space, part p "
        "of the nearest registration vertex (no forward DeformNet); *implicit |f|*: that SDF's "
        "mean |value| at scan points; *cycle*: mean |g_p⁻¹(g_p(u)) − u| at the canonical "
        "mesh's vertices, largest-weight part; *scan floor*: the true surface against the "
        "scan.\n"
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root", type=Path)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    text = table(args.root)
    write_text(args.out or args.root / "capacity.md", text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
