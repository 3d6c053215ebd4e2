"""Shared helpers of the benchmark scripts (run from the repository root, `make bench`).

Each script prints its lines and, with ``--markdown PATH``, writes the same figures as one
Markdown section; ``scripts/bench_report.py`` joins the sections into ``outputs/bench/report.md``.
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path

import torch


def synchronize(device: str | torch.device | None) -> None:
    """Wait for the CUDA queue when ``device`` is a CUDA device (no-op, no CUDA call, else)."""
    if device is not None and torch.device(device).type == "cuda":
        torch.cuda.synchronize(device)


def median_time(fn, repeats: int, device: str | torch.device | None = None) -> float:
    """Median wall time (seconds) of ``fn()`` over ``repeats`` calls, after one warm-up call;
    on CUDA the queue is drained before and after every timed call."""
    fn()
    times = []
    for _ in range(repeats):
        synchronize(device)
        t0 = time.perf_counter()
        fn()
        synchronize(device)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def markdown_table(header: list[str], rows: list[list]) -> str:
    """A GitHub Markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def write_section(path: str | None, title: str, body: str) -> None:
    """Write one report section (``## title`` + body) atomically; nothing when ``path`` is None."""
    if path is None:
        return
    from phrit.util.atomic import write_text

    Path(path).parent.mkdir(parents=True, exist_ok=True)
    write_text(path, f"## {title}\n\n{body.rstrip()}\n")
