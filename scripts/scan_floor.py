"""The scan floor: each true hand of a world scored against its own scan, as a reconstruction.

Usage: ``python scripts/scan_floor.py [--world data/world]``. For every scan of both splits
that has a true surface under ``<world>/truth/<split>/`` (the open hand world's; real data has
none), :func:`phrit.benchmarks.metrics.pointcloud_metrics` of the true surface (in the
reconstruction's place) against the scan, and per split the mean (std) over scans, printed as
Markdown. This is what a *perfect* reconstruction of the hand scores on those scans: recon→scan
counts the true surface over the scanner's occlusion holes and past the wrist cut, scan→recon the
scanner's noise. ``make audit-world`` reports the same quantity for its audited scans (``floor``
rows).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from phrit.benchmarks.metrics import pointcloud_metrics
from phrit.formats.mano_scans import list_mano_scans
from phrit.formats.ply import read_ply

KEYS = (
    "v2v_recon_to_scan_mm",
    "v2s_recon_to_scan_mm",
    "v2v_scan_to_recon_mm",
    "v2s_scan_to_recon_mm",
)


def scan_floor(world: Path) -> dict[str, dict]:
    """``{split: {"scans": n, metric: (mean, std)}}`` over the scans with a true surface."""
    out = {}
    for split in ("train", "test"):
        rows = []
        for rec in list_mano_scans(world / "scans", split):
            truth_path = world / "truth" / split / rec.scan_path.name
            if not truth_path.is_file():
                continue
            scan, truth = read_ply(rec.scan_path), read_ply(truth_path)
            rows.append(pointcloud_metrics(truth.vertices, truth.faces, scan.vertices, scan.faces))
        if rows:
            out[split] = {"scans": len(rows)} | {
                k: (float(np.mean([r[k] for r in rows])), float(np.std([r[k] for r in rows])))
                for k in KEYS
            }
    if not out:
        raise SystemExit(f"{world}: no scan with a true surface under {world / 'truth'}")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--world", type=Path, default=Path("data/world"))
    args = parser.parse_args()
    floor = scan_floor(args.world)
    print("| split | scans | V2V recon→scan | V2S recon→scan | V2V scan→recon | V2S scan→recon |")
    print("|---|---|---|---|---|---|")
    for split, row in floor.items():
        cells = " | ".join(f"{row[k][0]:.3f} ({row[k][1]:.3f})" for k in KEYS)
        print(f"| {split} | {row['scans']} | {cells} |")


if __name__ == "__main__":
    main()
