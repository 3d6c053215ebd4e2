"""Run folders (issue 32, items 2, 9 and 10): a run folder's ``last.ckpt`` is always the newest
run's, the folder's lock is taken when Hydra claims it (before it writes anything, without a
warning), and an unusable ``world.out_dir`` is one line naming it."""

from __future__ import annotations

import errno
import multiprocessing as mp
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from phrit.training.run_dir import claim_run_dir
from tests.helpers import compose_train, compose_world

REPO = Path(__file__).resolve().parents[2]
CLEAN_OVERRIDES = ["exp=phrit", "data.root=/nonexistent-phrit-data", "test=false"]


def _entry(module: str, args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    """``python -m <module> <args>`` run from ``cwd`` (so ``${hydra:runtime.cwd}`` is it)."""
    env = {**os.environ, "HYDRA_FULL_ERROR": "0"}
    env["PYTHONPATH"] = os.pathsep.join([str(REPO / "src"), str(REPO)])
    return subprocess.run(
        [sys.executable, "-m", module, *args],
        capture_output=True,
        text=True,
        timeout=180,
        env=env,
        cwd=cwd,
    )


def _one_line(proc: subprocess.CompletedProcess) -> str:
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    return lines[0]


def _hold(path: str, ready, done) -> None:
    claim_run_dir(path)
    ready.set()
    done.wait(120)


@pytest.fixture
def live_run(tmp_path):
    """``hold(path)``: a live child process holds the run folder ``path``'s lock; returns its
    pid."""
    ctx = mp.get_context("fork")
    children = []

    def hold(path: Path) -> int:
        ready, done = ctx.Event(), ctx.Event()
        child = ctx.Process(target=_hold, args=(str(path), ready, done))
        child.start()
        children.append((child, done))
        assert ready.wait(30)
        return child.pid

    yield hold
    for child, done in children:
        done.set()
        child.join(30)


# --- item 2: last.ckpt is the newest run's ---------------------------------------------------
def _killed_run_folder(path: Path) -> Path:
    """A folder as a killed run leaves it: checkpoints, no metrics.json."""
    (path / "checkpoints").mkdir(parents=True)
    (path / "checkpoints" / "last.ckpt").write_bytes(b"killed at step 3")
    (path / "checkpoints" / "step000002.ckpt").write_bytes(b"killed at step 2")
    return path


def test_a_fresh_run_into_a_folder_holding_checkpoints_is_refused(tmp_path):
    from phrit.cli.train import train

    run = _killed_run_folder(tmp_path / "run")
    last = run / "checkpoints" / "last.ckpt"
    message = (
        f"{run.resolve()} holds checkpoints of an earlier run: resume with "
        f"ckpt_path={last.resolve()} or pass a new folder"
    )
    with pytest.raises(FileExistsError) as err:
        train(compose_train(tmp_path / "no-world", run))
    assert str(err.value) == message
    assert last.read_bytes() == b"killed at step 3"
    assert sorted(p.name for p in run.iterdir()) == [".run.lock", "checkpoints"]


def test_the_cli_refuses_a_fresh_run_into_a_killed_runs_folder_before_writing(tmp_path):
    run = _killed_run_folder(tmp_path / "run")
    proc = _entry("phrit.cli.train", [*CLEAN_OVERRIDES, f"hydra.run.dir={run}"], tmp_path)
    assert proc.returncode == 2, proc.stderr
    line = _one_line(proc)
    assert line.startswith("phrit-train: error: "), line
    assert f"ckpt_path={run.resolve()}/checkpoints/last.ckpt or pass a new folder" in line, line
    assert sorted(p.name for p in run.iterdir()) == [".run.lock", "checkpoints"]  # no .hydra


def test_a_run_resumed_in_a_copied_folder_writes_last_ckpt(trained_run, tiny_world, tmp_path):
    from phrit.cli.train import train

    copy = tmp_path / "copy"
    shutil.copytree(trained_run["log_dir"], copy, ignore=shutil.ignore_patterns(".run.lock"))
    last = copy / "checkpoints" / "last.ckpt"
    assert torch.load(last, weights_only=True)["global_step"] == 4
    resume = [f"ckpt_path={last}", "trainer.max_steps=6", "test=false"]
    assert Path(train(compose_train(tiny_world, copy, resume))["log_dir"]) == copy
    names = sorted(p.name for p in (copy / "checkpoints").iterdir())
    assert not [n for n in names if n.startswith("last-")], names
    assert torch.load(last, weights_only=True)["global_step"] == 6


def _make_dry_run(target: Path, yt3d_dir: Path) -> str:
    proc = subprocess.run(
        ["make", "-n", "-C", str(REPO), f"YT3D_DIR={yt3d_dir}", str(target)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    commands = proc.stdout.replace("\\\n", " ").splitlines()  # continued lines joined
    (line,) = [x for x in commands if "-m phrit.cli.train" in x]
    return line


@pytest.mark.parametrize("method", ["phrit", "nasa"])
def test_the_benchmark_targets_resume_a_killed_run_and_start_an_empty_one(tmp_path, method):
    bench = tmp_path / "bench"
    fresh = _make_dry_run(bench / method / "metrics.json", bench)
    assert "ckpt_path=" not in fresh and f"hydra.run.dir={bench}/{method}" in fresh
    _killed_run_folder(bench / method)
    resumed = _make_dry_run(bench / method / "metrics.json", bench)
    assert f"ckpt_path={bench}/{method}/checkpoints/last.ckpt" in resumed, resumed


# --- item 9: the lock is taken when Hydra claims the folder ----------------------------------
def test_a_clean_run_claims_one_folder_without_a_warning(tmp_path):
    proc = _entry("phrit.cli.train", CLEAN_OVERRIDES, tmp_path)
    assert proc.returncode == 2, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]  # the missing data, and no UserWarning before
    assert last.startswith("phrit-train: error: ") and "nonexistent-phrit-data" in last
    assert "Warning" not in proc.stderr, proc.stderr
    (run,) = (tmp_path / "outputs" / "train" / "phrit" / "full").iterdir()  # no _2
    assert (run / ".hydra" / "config.yaml").is_file() and (run / ".run.lock").is_file()


@pytest.mark.parametrize(
    ("module", "prog", "run_dir", "args"),
    [
        ("phrit.cli.train", "phrit-train", "${paths.outputs}/x", CLEAN_OVERRIDES),
        (
            "phrit.world.build",
            "phrit-world",
            "${hydra:runtime.cwd}/outputs/x",
            ["world.out_dir={file}/world"],
        ),
    ],
)
def test_a_second_run_into_a_live_runs_folder_leaves_its_files(
    tmp_path, live_run, module, prog, run_dir, args
):
    (tmp_path / "a-file").write_text("not a folder")
    run = tmp_path / "outputs" / "x"
    (run / ".hydra").mkdir(parents=True)
    (run / ".hydra" / "config.yaml").write_text("the first run's config\n")
    pid = live_run(run)
    args = [a.format(file=tmp_path / "a-file") for a in args]
    proc = _entry(module, [*args, f"hydra.run.dir={run_dir}"], tmp_path)
    assert proc.returncode == 2, proc.stderr
    line = _one_line(proc)
    assert line.startswith(f"{prog}: error: {run}: another run (pid {pid})"), line
    assert sorted(p.name for p in run.iterdir()) == [".hydra", ".run.lock"]
    assert sorted(p.name for p in (run / ".hydra").iterdir()) == ["config.yaml"]
    assert (run / ".hydra" / "config.yaml").read_text() == "the first run's config\n"


def test_a_multirun_into_a_live_runs_sweep_folder_writes_no_job_folder(tmp_path, live_run):
    sweep = tmp_path / "sweep"
    pid = live_run(sweep)
    proc = _entry("phrit.cli.train", ["-m", *CLEAN_OVERRIDES, f"hydra.sweep.dir={sweep}"], tmp_path)
    assert proc.returncode == 2, proc.stderr
    line = _one_line(proc)
    assert line.startswith(f"phrit-train: error: {sweep}: another run (pid {pid})"), line
    assert sorted(p.name for p in sweep.iterdir()) == [".run.lock"]


def test_a_multirun_job_holds_its_own_folder(tmp_path, live_run):
    sweep = tmp_path / "sweep"
    job = sweep / "0_full"
    (job / ".hydra").mkdir(parents=True)
    pid = live_run(job)
    proc = _entry("phrit.cli.train", ["-m", *CLEAN_OVERRIDES, f"hydra.sweep.dir={sweep}"], tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert f"{job}" in proc.stderr and f"pid {pid}" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr and "nonexistent-phrit-data" not in proc.stderr


# --- item 10: an unusable world.out_dir ------------------------------------------------------
def test_a_world_out_dir_under_a_file_is_one_line_naming_it(tmp_path):
    (tmp_path / "a-file").write_text("not a folder")
    out = tmp_path / "a-file" / "sub" / "world"
    proc = _entry("phrit.world.build", [f"world.out_dir={out}"], tmp_path)
    assert proc.returncode == 2, proc.stderr
    line = _one_line(proc)  # and no UserWarning of the run folder's claim
    assert line == (
        f"phrit-world: error: world.out_dir={out}: {tmp_path / 'a-file'} is a file, not a folder"
    ), line


def test_a_world_out_dir_that_is_a_file_is_refused_and_kept(tmp_path):
    from phrit.world.build import OutDirError, build

    out = tmp_path / "world"
    out.write_text("the user's file")
    with pytest.raises(OutDirError, match=f"world.out_dir={out}: a file, not a folder"):
        build(compose_world(out))
    assert out.read_text() == "the user's file"


def test_a_world_out_dir_on_a_read_only_file_system_is_one_error_naming_it(tmp_path, monkeypatch):
    from phrit.world.build import OutDirError, build

    real_open = os.open

    def read_only(path, flags, *args, **kwargs):
        if str(path).startswith(str(tmp_path)) and flags & (os.O_CREAT | os.O_WRONLY | os.O_RDWR):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))
        return real_open(path, flags, *args, **kwargs)

    monkeypatch.setattr(os, "open", read_only)
    out = tmp_path / "world"
    with pytest.raises(OutDirError) as err:
        build(compose_world(out))
    assert str(err.value) == (
        f"world.out_dir={out}: cannot write to {tmp_path} (Read-only file system)"
    )
