"""Join the benchmark scripts' Markdown sections into one report (``make bench``).

Usage: ``python scripts/bench_report.py --out outputs/bench/report.md SECTION.md ...``. The
header names the machine (CPU model, logical cores, torch threads, load average at the time of
writing), the torch and Python versions and the date; then every section in the given order.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
from pathlib import Path

import torch

from phrit.util.atomic import write_text


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``; ``platform.processor()`` elsewhere)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def header() -> str:
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "n/a"
    cuda = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "none"
    now = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    return (
        "# Benchmark report (`make bench`)\n\n"
        f"- machine: {cpu_model()}, {os.cpu_count()} logical cores; torch threads "
        f"{torch.get_num_threads()} (the scripts' own setting is in each section); load average "
        f"(1, 5, 15 min) when written: {load}\n"
        f"- torch {torch.__version__}, Python {platform.python_version()}, "
        f"{platform.system()} {platform.release()}; CUDA device: {cuda}\n"
        f"- written {now}; timings are wall-clock medians; ratios are measured in one run\n"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="outputs/bench/report.md")
    parser.add_argument("sections", nargs="+")
    args = parser.parse_args()
    missing = [s for s in args.sections if not Path(s).is_file()]
    if missing:
        raise SystemExit(f"bench_report: missing section file(s) {missing} (did a script fail?)")
    body = "\n".join(Path(s).read_text().rstrip() + "\n" for s in args.sections)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_text(out, header() + "\n" + body)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
