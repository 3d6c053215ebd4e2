"""The capacity check's table (``make capacity``): one row per run under ``outputs/capacity``.

Each run folder ``<subset>-<fix>`` holds a training run's ``test_metrics.json`` (its own
training scans, reconstructed from their registrations' keypoints and trained γ) and
``probe.json`` (:mod:`scripts.capacity_probe`: the error of each stage of the model). The
table gives, in mm, V2S scan→recon / recon→scan of the layer's mesh (the test), of the
posed-space SDF's own surface, of the layer without the skinning-weight blend, the implicit
residual at the scan points, the forward/inverse cycle error at the canonical mesh, the scan
floor, and the LBS registration.

Also ``capacity.png`` beside it: validation V2S scan→recon against training steps per run,
with the scan floor.

Usage: ``python scripts/capacity_table.py outputs/capacity [--out outputs/capacity/capacity.md]``
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from phrit.reports.markdown import markdown_table
from phrit.util.atomic import write_text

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


def validation_curve(run: Path) -> list[tuple[int, float]]:
    """``(step, V2S scan→recon mm)`` of a run's validations (its TensorBoard events)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    points = {}
    for events in sorted(run.glob("events.out.tfevents.*")):
        acc = EventAccumulator(str(events), size_guidance={"scalars": 0})
        acc.Reload()
        if "val/v2s_scan_to_recon_mm" in acc.Tags()["scalars"]:
            points.update({e.step + 1: e.value for e in acc.Scalars("val/v2s_scan_to_recon_mm")})
    return sorted(points.items())


def figure(root: Path, out: Path) -> None:
    """V2S scan→recon against training steps (validation, 64³), one line per run, with each
    subset's scan floor (the probe's) as a dashed line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    floors = {}
    for run in sorted(p for p in root.iterdir() if (p / "probe.json").is_file()):
        curve = validation_curve(run)
        if curve:
            ax.plot(*zip(*curve, strict=True), marker="o", label=run.name)
        rows = json.loads((run / "probe.json").read_text())["scans"]
        if all("floor" in r for r in rows):
            floors[run.name.split("-")[0]] = np.mean([r["floor"][S2R] for r in rows])
    for k, (subset, floor) in enumerate(floors.items()):  # labels alternate left / right
        ax.axhline(floor, linestyle="--", color="grey")
        x, ha = (0.01, "left") if k % 2 == 0 else (0.99, "right")
        label = f" scan floor ({subset}) "
        ax.text(x, floor, label, transform=ax.get_yaxis_transform(), va="bottom", ha=ha)
    ax.set_xlabel("training step")
    ax.set_ylabel("V2S scan→recon (mm), validation mesh 64³")
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=8)
    fig.tight_layout()
    from phrit.util.atomic import atomic_path

    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root", type=Path)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    text = table(args.root)
    out = args.out or args.root / "capacity.md"
    write_text(out, text)
    figure(args.root, out.with_suffix(".png"))
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
