"""Markdown tables: the one writer behind every table the project produces.

``test_metrics.md`` (:mod:`phrit.tasks.hand_model`), the canonical-surface diagnostic
(:mod:`phrit.training.diagnostics`), ``yt3d_table.md`` (:mod:`phrit.tasks.skeleton_recon`),
``ablation.md`` (:mod:`phrit.reports.ablation`) and ``fidelity.md`` (:mod:`phrit.reports.fidelity`)
are all :func:`markdown_table`; the last two are written by :func:`table_command`, the shared
``python -m phrit.<x>_table <multirun dir>`` command. Cells are strings, formatted by the caller
(:func:`cell` for a number that may be missing).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

from phrit.util.atomic import write_text

__all__ = ["MISSING", "cell", "markdown_table", "table_command"]

#: The cell of a value a run does not have.
MISSING = "–"


def cell(value: float | None, fmt: str = "{:.3f}") -> str:
    """``fmt`` of ``value``, or :data:`MISSING` for None."""
    return MISSING if value is None else fmt.format(value)


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> str:
    """A GitHub-Markdown table: the header, the separator, one line per row, each line ending
    in a newline. Every row has the header's number of cells (ValueError naming the row)."""
    lines = ["| " + " | ".join(header) + " |", "|---" * len(header) + "|"]
    for i, row in enumerate(rows):
        if len(row) != len(header):
            raise ValueError(f"row {i}: {len(row)} cells for {len(header)} columns ({row})")
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def table_command(
    argv: list[str] | None,
    description: str,
    collect_fn: Callable[[Path], dict],
    table_fn: Callable[[dict], str],
    out_name: str,
    source: str,
) -> Path:
    """``python -m phrit.<x>_table <multirun dir>``: collect the runs under the folder with
    ``collect_fn``, write ``table_fn``'s Markdown to ``out_name`` there atomically, print it,
    return its path. A missing folder or one without ``source`` files exits with a message."""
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
