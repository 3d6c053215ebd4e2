"""``python -m phrit.fidelity_table <multirun dir>``: the fidelity experiments' table.

Reads every ``<job>/metrics.json`` under the folder (written by :func:`phrit.train.train`: the
final callback metrics, i.e. the last validation's) and writes ``fidelity.md`` there: one row per
experiment (the run's ``tag``, ``conf/fidelity/*.yaml``) with the validation scans' V2S in both
directions and the canonical surface against the template (signed offset, + = inside; volume
ratio), and the test scans' V2S where the run was tested.
"""

from __future__ import annotations

import json
from pathlib import Path

import yaml

from phrit.ablation_table import table_command

ORDER = ("fidelity_before", "fidelity_default", "fidelity_alpha_100", "fidelity_uniform_parts",
         "fidelity_sdf_paper", "fidelity_mano_x10")  # fmt: skip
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
        f"w_S {w.get('sdf', '?'):g}, w_m {w.get('mano', '?'):g}"
    )


def collect(folder: Path) -> dict[str, dict]:
    """``{tag: {"metrics": ..., "settings": str}}`` of the finished runs under ``folder``."""
    runs = {}
    for path in sorted(folder.glob("**/metrics.json")):
        cfg_path = path.parent / "config.yaml"
        cfg = yaml.safe_load(cfg_path.read_text()) if cfg_path.is_file() else {}
        tag = cfg.get("tag", path.parent.name)
        if tag in runs:
            raise ValueError(f"{folder}: two runs with tag {tag!r} ({path})")
        runs[tag] = {"metrics": json.loads(path.read_text())["metrics"], "settings": describe(cfg)}
    return runs


def table(runs: dict[str, dict]) -> str:
    tags = [t for t in ORDER if t in runs] + sorted(set(runs) - set(ORDER))
    head = "| run | settings | " + " | ".join(c[0] for c in COLUMNS) + " |\n"
    head += "|---" * (len(COLUMNS) + 2) + "|\n"
    rows = []
    for t in tags:
        cells = []
        for _, key, fmt in COLUMNS:
            value = runs[t]["metrics"].get(key)
            cells.append("–" if value is None else fmt.format(value))
        rows.append(f"| {t} | {runs[t]['settings']} | " + " | ".join(cells) + " |")
    return (
        head
        + "\n".join(rows)
        + (
            "\n\nval = the validation scans (training subjects) reconstructed from their own "
            "keypoints and γ at the last validation; canonical offset = mean RefNet SDF on the "
            "template surface (+ = the canonical surface lies inside the template); volume ratio "
            "= canonical volume / template volume (phrit.diagnostics).\n"
        )
    )


def main(argv: list[str] | None = None) -> Path:
    return table_command(argv, __doc__.splitlines()[0], collect, table, "fidelity.md",
                         "metrics.json")  # fmt: skip


if __name__ == "__main__":
    main()
