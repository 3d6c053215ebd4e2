"""The image benchmarks' entry point (Hydra, ``conf/image_bench.yaml``): its errors are one line
naming what is wrong. (The scoring itself: tests/tasks/test_image_recon.py.)"""

from __future__ import annotations

import subprocess
import sys

import pytest


def _run(*overrides: str, cwd) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "phrit.benchmarks.images", *overrides],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.mark.parametrize(
    "dataset, message",
    [
        ("freihand", "phrit-image-bench: error: {bench}: no trained head"),
        (
            "ho3d",
            "phrit-image-bench: error: dataset: expected one of ['dhm', 'freihand'], got 'ho3d'",
        ),
    ],
)
def test_a_bench_folder_without_runs_or_an_unknown_dataset_is_one_line(tmp_path, dataset, message):
    bench = tmp_path / "bench"
    bench.mkdir()
    done = _run(
        f"dataset={dataset}", f"bench_dir={bench}", f"out={tmp_path / 'eval'}", cwd=tmp_path
    )
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(message.format(bench=bench)), done.stderr


def test_the_dataset_must_be_named(tmp_path):
    done = _run(f"out={tmp_path / 'eval'}", cwd=tmp_path)
    assert done.returncode != 0 and "dataset" in done.stderr
