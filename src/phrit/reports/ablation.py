"""``python -m phrit.reports.ablation <multirun dir>``: the paper's ablation table from a multirun.

Reads every ``<job>/test_metrics.json`` under the folder (written by the hand-model task's test
phase), and writes ``ablation.md`` there: one row per model variant, named by the run's
``label`` (``conf/ablation/*.yaml``; the ``tag`` for a run without one), in the sweep's order
(the job number Hydra puts before the tag in the folder name), with the test scans' V2V / V2S
in both directions (mm, as the paper's ablation table), plus the training scans' V2S for
reference, the test scans' V2S with PHRIT's keypoints fitted too (``phrit_fit``, where the run's
test phase did that fit), and the LBS model on the same scans.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import yaml

from phrit.reports.markdown import cell, markdown_table, table_command

COLUMNS = (
    ("test", "v2v_recon_to_scan_mm"),
    ("test", "v2s_recon_to_scan_mm"),
    ("test", "v2v_scan_to_recon_mm"),
    ("test", "v2s_scan_to_recon_mm"),
    ("train", "v2s_recon_to_scan_mm"),
    ("train", "v2s_scan_to_recon_mm"),
)
#: (split, metric) columns of the keypoint + γ fit (``phrit_fit``) after :data:`COLUMNS`
FIT_COLUMNS = (("test", "v2s_recon_to_scan_mm"), ("test", "v2s_scan_to_recon_mm"))


def sweep_order(run_dir: Path) -> tuple:
    """Sort key of a multirun job folder: Hydra's job number (``<num>_<tag>``), then the name."""
    match = re.match(r"(\d+)_", run_dir.name)
    return (0, int(match.group(1)), run_dir.name) if match else (1, 0, run_dir.name)


def run_config(run_dir: Path) -> dict:
    """The run's saved ``config.yaml`` (resolved), or ``{}`` without one."""
    path = run_dir / "config.yaml"
    return (yaml.safe_load(path.read_text()) or {}) if path.is_file() else {}


def collect(folder: Path) -> dict[str, dict]:
    """``{tag: {"label": str, "summary": ...}}`` of the runs under ``folder``, in sweep order."""
    runs = {}
    paths = sorted(folder.glob("**/test_metrics.json"), key=lambda p: sweep_order(p.parent))
    for path in paths:
        cfg = run_config(path.parent)
        tag = cfg.get("tag", path.parent.name)
        if tag in runs:
            raise ValueError(f"{folder}: two runs with tag {tag!r} ({path})")
        runs[tag] = {
            "label": str(cfg.get("label", tag)),
            "summary": json.loads(path.read_text())["summary"],
        }
    return runs


def table(runs: dict[str, dict]) -> str:
    """``ablation.md`` from :func:`collect`'s runs (rows in their order, the LBS row last)."""

    def cells(summary, method, columns=COLUMNS):
        return [cell(summary.get(split, {}).get(method, {}).get(key)) for split, key in columns]

    rows = [
        [
            run["label"],
            *cells(run["summary"], "phrit"),
            *cells(run["summary"], "phrit_fit", FIT_COLUMNS),
        ]
        for run in runs.values()
    ]
    first = next(iter(runs.values()))["summary"]
    rows.append(
        ["LBS (fitted MANO-format model)", *cells(first, "lbs"), *cells({}, "", FIT_COLUMNS)]
    )
    head = [
        "model",
        "test V2V r→s",
        "test V2S r→s",
        "test V2V s→r",
        "test V2S s→r",
        "train V2S r→s",
        "train V2S s→r",
        "test V2S r→s, kp + γ fitted",
        "test V2S s→r, kp + γ fitted",
    ]
    return (
        markdown_table(head, rows) + "\nmm; r→s = reconstruction to scan, s→r = scan to "
        "reconstruction; test = unseen subjects and poses (γ fitted, network frozen), "
        "train = the training scans with their own γ; kp + γ fitted = the test scans with "
        "PHRIT's keypoints fitted too, from the registration's (the LBS row is itself a fit to "
        "the scan).\n"
    )


def main(argv: list[str] | None = None) -> Path:
    return table_command(
        argv, __doc__.splitlines()[0], collect, table, "ablation.md", "test_metrics.json"
    )


if __name__ == "__main__":
    main()
