"""Two runs never share an output folder (same-second starts, explicit ``hydra.run.dir``)."""

from __future__ import annotations

import multiprocessing as mp
import os
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.hydra_config import HydraConfig
from omegaconf import OmegaConf

from phrit.training.run_dir import RunDirInUse, claim_run_dir, release_run_dir, unique_dir
from tests.helpers import CONF_DIR, compose_train

FROZEN = "2024-01-02_03-04-05"


@pytest.fixture
def frozen_clock(monkeypatch):
    """Hydra's ``${now:...}`` at one fixed second (two runs started in the same second)."""
    from datetime import datetime

    import hydra.core.utils

    class Frozen(datetime):
        @classmethod
        def now(cls, tz=None):
            return datetime(2024, 1, 2, 3, 4, 5)

    monkeypatch.setattr(hydra.core.utils, "datetime", Frozen)


def _resolved_run_dir(config_name: str, cwd: Path, key: str = "hydra.run.dir") -> str:
    """``key`` of a fresh composition of ``config_name``, as one run's Hydra resolves it."""
    with initialize_config_dir(version_base="1.3", config_dir=CONF_DIR):
        cfg = compose(
            config_name=config_name,
            overrides=["exp=phrit"] * (config_name == "train"),
            return_hydra_config=True,
        )
    cfg.hydra.runtime.cwd = str(cwd)
    HydraConfig.instance().set_config(cfg)
    return str(OmegaConf.select(cfg, key))


@pytest.mark.parametrize(
    ("config_name", "key"),
    [
        ("train", "hydra.run.dir"),
        ("train", "hydra.sweep.dir"),
        ("evaluate", "hydra.run.dir"),
        ("make_world", "hydra.run.dir"),
    ],
)
def test_runs_started_in_the_same_second_get_their_own_folders(
    frozen_clock, tmp_path, config_name, key
):
    first = _resolved_run_dir(config_name, tmp_path, key)
    second = _resolved_run_dir(config_name, tmp_path, key)
    assert first != second
    assert Path(first).is_dir() and Path(second).is_dir()
    assert FROZEN in first and second == first + "_2"  # the time stamp stays readable


def _unique(base: str) -> str:
    return unique_dir(base)


def test_concurrent_processes_never_get_the_same_folder(tmp_path):
    base = str(tmp_path / "run")
    with ProcessPoolExecutor(4, mp_context=mp.get_context("fork")) as pool:
        dirs = list(pool.map(_unique, [base] * 16))
    assert len(set(dirs)) == 16
    assert all(Path(d).is_dir() for d in dirs)


def _hold(path: str, ready, done) -> None:
    claim_run_dir(path)
    ready.set()
    done.wait(60)


@pytest.fixture
def held_by_another_process(tmp_path):
    """A run folder whose lock a live child process holds."""
    path = tmp_path / "run"
    ctx = mp.get_context("fork")
    ready, done = ctx.Event(), ctx.Event()
    child = ctx.Process(target=_hold, args=(str(path), ready, done))
    child.start()
    assert ready.wait(30)
    yield path, child.pid
    done.set()
    child.join(30)


def test_a_folder_held_by_a_live_run_is_refused_and_freed_when_it_ends(held_by_another_process):
    path, pid = held_by_another_process
    with pytest.raises(RunDirInUse, match=f"pid {pid}"):
        claim_run_dir(path)


def test_a_finished_runs_folder_can_be_reused(tmp_path):
    path = tmp_path / "run"
    assert claim_run_dir(path)
    assert not claim_run_dir(path)  # this process holds it already
    release_run_dir(path)
    ctx = mp.get_context("fork")
    ready, done = ctx.Event(), ctx.Event()
    done.set()
    child = ctx.Process(target=_hold, args=(str(path), ready, done))
    child.start()
    child.join(30)
    assert child.exitcode == 0 and ready.is_set()  # the child got it; its exit released it
    assert claim_run_dir(path)
    release_run_dir(path)


def test_train_refuses_a_folder_another_run_is_writing_to(held_by_another_process, tmp_path):
    from phrit.cli.train import train

    path, _ = held_by_another_process
    with pytest.raises(RunDirInUse):
        train(compose_train(tmp_path / "no-world", path))
    assert not (path / "config.yaml").exists()


def test_cli_refuses_an_explicit_run_dir_in_use_before_writing_to_it(held_by_another_process):
    path, pid = held_by_another_process
    env = {**os.environ, "HYDRA_FULL_ERROR": "0"}
    proc = subprocess.run(
        [sys.executable, "-m", "phrit.cli.train", f"hydra.run.dir={path}", "test=false"],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and f"{path}" in lines[0] and f"pid {pid}" in lines[0], proc.stderr
    assert sorted(p.name for p in path.iterdir()) == [".run.lock"]  # no .hydra, no train.log
