"""``python -m phrit.reports.fidelity <multirun dir>``: the fidelity experiments' table.

Reads every ``<job>/metrics.json`` under the folder (written by :func:`phrit.cli.train.train`: the
final callback metrics, i.e. the last validation's) and writes ``fidelity.md`` there: one row per
experiment (the run's ``tag``, ``conf/fidelity/*.yaml``, in the sweep's order) with the
validation scans' V2S in both directions and the canonical surface against the template (signed
offset, + = inside; volume ratio), and the test scans' V2S where the run was tested.
"""

from __future__ import annotations

import json
from pathlib import Path

from phrit.reports.ablation import run_config, sweep_order
from phrit.reports.markdown import cell, markdown_table, table_command

COLUMNS = (
    ("val V2S r→s (mm)", "val/v2s_recon_to_scan_mm", "{:.3f}"),
    ("val V2S s→r (mm)", "val/v2s_scan_to_recon_mm", "{:.3f}"),
    ("canonical offset (mm)", "val/canonical/signed_offset_mm", "{:+.3f}"),
    ("canonical mean abs offset (mm)", "val/canonical/mean_abs_offset_mm", "{:.3f}"),
    ("volume ratio", "val/canonical/volume_ratio", "{:.3f}"),
    ("test V2S r→s (mm)", "test/test/phrit/v2s_recon_to_scan_mm", "{:.3f}"),
    ("test V2S s→r (mm)", "test/test/phrit/v2s_scan_to_recon_mm", "{:.3f}"),
)


def describe(cfg: dict) -> str:
    """The settings the experiments vary, read from a run's saved config."""
    task = cfg.get("task", {})
    smp, warm, w = task.get("sampling", {}), task.get("warmup") or {}, task.get("weights", {})
    lr_end = warm.get("final_lr_fraction", 1.0)
    return (
        f"α {smp.get('alpha', '?'):g}/m; warm start {warm.get('steps', 0)} steps, lr "
        f"{'decayed to ' + format(lr_end, 'g') if lr_end != 1.0 else 'constant'}, E_SDF unit "
        f"{warm.get('length_unit', 1.0):g} m; parts {smp.get('part_weighting', 'uniform')}; "
        f"w_S {w.get('sdf', '?'):g}, w_n {w.get('normal', '?'):g}, w_m {w.get('mano', '?'):g}, "
        f"w_t {w.get('template', 0.0):g}"
    )


def collect(folder: Path) -> dict[str, dict]:
    """``{tag: {"metrics": ..., "settings": str}}`` of the finished runs under ``folder``."""
    runs = {}
    for path in sorted(folder.glob("**/metrics.json"), key=lambda p: sweep_order(p.parent)):
        cfg = run_config(path.parent)
        tag = cfg.get("tag", path.parent.name)
        if tag in runs:
            raise ValueError(f"{folder}: two runs with tag {tag!r} ({path})")
        runs[tag] = {"metrics": json.loads(path.read_text())["metrics"], "settings": describe(cfg)}
    return runs


def table(runs: dict[str, dict]) -> str:
    """``fidelity.md`` from :func:`collect`'s runs (rows in their order)."""
    rows = [
        [tag, run["settings"], *(cell(run["metrics"].get(key), fmt) for _, key, fmt in COLUMNS)]
        for tag, run in runs.items()
    ]
    return markdown_table(["run", "settings", *(c[0] for c in COLUMNS)], rows) + (
        "\nval = the validation scans (training subjects) reconstructed from their own "
        "keypoints and γ at the last validation; canonical offset = mean RefNet SDF on the "
        "template surface (+ = the canonical surface lies inside the template); volume ratio "
        "= canonical volume / template volume (phrit.training.diagnostics).\n"
    )


def main(argv: list[str] | None = None) -> Path:
    return table_command(
        argv, __doc__.splitlines()[0], collect, table, "fidelity.md", "metrics.json"
    )


if __name__ == "__main__":
    main()
