"""``python -m phrit.ablation_table <multirun dir>``: the paper's ablation table from a multirun.

Reads every ``<job>/test_metrics.json`` under the folder (written by the hand-model task's test
phase), and writes ``ablation.md`` there: one row per model variant (the run's ``tag``: full,
no_enorm, no_skip, mano_plus), the test scans' V2V / V2S in both directions (mm, as the paper's
ablation table), plus the training scans' V2S for reference, and the LBS model on the same scans.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import yaml

from phrit.atomic import write_text

ORDER = ("full", "no_enorm", "no_skip", "mano_plus")
NAMES = {"full": "PHRIT (full)", "no_enorm": "w/o E_norm", "no_skip": "w/o D.S.C.",
         "mano_plus": "E_mano+"}  # fmt: skip
COLUMNS = (
    ("test", "v2v_recon_to_scan_mm"),
    ("test", "v2s_recon_to_scan_mm"),
    ("test", "v2v_scan_to_recon_mm"),
    ("test", "v2s_scan_to_recon_mm"),
    ("train", "v2s_recon_to_scan_mm"),
    ("train", "v2s_scan_to_recon_mm"),
)


def collect(folder: Path) -> dict[str, dict]:
    """``{tag: summary}`` of the runs under ``folder`` (tag from the run's saved config)."""
    runs = {}
    for path in sorted(folder.glob("**/test_metrics.json")):
        cfg_path = path.parent / "config.yaml"
        tag = path.parent.name
        if cfg_path.is_file():
            tag = yaml.safe_load(cfg_path.read_text()).get("tag", tag)
        if tag in runs:
            raise ValueError(f"{folder}: two runs with tag {tag!r} ({path})")
        runs[tag] = json.loads(path.read_text())["summary"]
    return runs


def table(runs: dict[str, dict]) -> str:
    head = ("| model | test V2V r→s | test V2S r→s | test V2V s→r | test V2S s→r | "
            "train V2S r→s | train V2S s→r |\n|---|---|---|---|---|---|---|\n")  # fmt: skip
    tags = [t for t in ORDER if t in runs] + sorted(set(runs) - set(ORDER))

    def cells(summary, method):
        out = []
        for split, key in COLUMNS:
            value = summary.get(split, {}).get(method, {}).get(key)
            out.append("–" if value is None else f"{value:.3f}")
        return " | ".join(out)

    rows = [f"| {NAMES.get(t, t)} | {cells(runs[t], 'phrit')} |" for t in tags]
    first = runs[tags[0]]
    rows.append(f"| LBS (fitted MANO-format model) | {cells(first, 'lbs')} |")
    return (head + "\n".join(rows) + "\n\nmm; r→s = reconstruction to scan, s→r = scan to "
            "reconstruction; test = unseen subjects and poses (γ fitted, network frozen), "
            "train = the training scans with their own γ.\n")  # fmt: skip


def table_command(argv, description: str, collect_fn, table_fn, out_name: str, source: str):
    """The shared ``python -m phrit.<x>_table <multirun dir>`` command: collect the runs under
    the folder, write ``out_name`` there atomically, print it, return its path."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("folder", type=Path, help="the multirun folder")
    args = parser.parse_args(argv)
    if not args.folder.is_dir():
        raise SystemExit(f"{args.folder}: no such folder")
    runs = collect_fn(args.folder)
    if not runs:
        raise SystemExit(f"{args.folder}: no {source} found (did the runs finish?)")
    out = args.folder / out_name
    write_text(out, table_fn(runs))
    print(out.read_text())
    return out


def main(argv: list[str] | None = None) -> Path:
    return table_command(argv, __doc__.splitlines()[0], collect, table, "ablation.md",
                         "test_metrics.json")  # fmt: skip


if __name__ == "__main__":
    main()
