"""Run folders that two runs never share, and that hold one run's checkpoints.

* ``${unique_dir:<path>}`` (an OmegaConf resolver, used by the default ``hydra.run.dir`` /
  ``hydra.sweep.dir`` of ``conf/train.yaml``, ``conf/evaluate.yaml`` and
  ``conf/make_world.yaml``) creates the folder and returns its name: ``<path>`` itself, or
  ``<path>_2``, ``<path>_3``, ... when that is taken. ``os.mkdir`` is atomic, so of two runs
  started in the same second (same time stamp) exactly one gets each name.
* A run holds an exclusive lock (``fcntl.flock``) on ``<run folder>/.run.lock`` while it runs.
  :class:`ClaimRunDir`, a Hydra callback, takes it when Hydra claims the folder: at
  ``on_run_start`` for ``hydra.run.dir``, before Hydra writes anything (``.hydra/``, the log)
  into it; at ``on_multirun_start`` for ``hydra.sweep.dir``, before any job folder; and at
  ``on_job_start`` for each job's own folder (Hydra has written the job's ``.hydra/`` by then:
  it calls no callback in between). :func:`phrit.cli.train.train` takes it too. A second run given
  the folder of a live run (``hydra.run.dir=...``, ``hydra.sweep.dir=...``) stops with one line
  naming the folder and the holder's pid, and leaves the folder as it was. The kernel drops the
  lock when its process ends, however it ends, so a folder of a finished or killed run can be
  reused.
* A run folder's ``checkpoints/last.ckpt`` is always its newest run's: a training that is not a
  resume (no ``ckpt_path``) into a folder that holds checkpoints is refused
  (:func:`refuse_earlier_checkpoints`: "resume with ckpt_path=... or pass a new folder"), by
  :class:`ClaimRunDir` (``checkpoints=``, before Hydra writes) and by :func:`phrit.cli.train.train`;
  ``make bench-yt3d`` and the image benchmarks resume a killed run from its ``last.ckpt``. The
  checkpoint callbacks never add a version to a name (``enable_version_counter: false``), so a
  run resumed in a copied folder overwrites ``last.ckpt`` instead of writing ``last-v1.ckpt``.

Processes started by a DDP launcher for ranks other than 0 (``LOCAL_RANK``/``NODE_RANK`` set
and non-zero) share rank 0's folder and take no lock.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import sys
from collections.abc import Iterator
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

try:  # a Hydra callback when Hydra is there (it always is for the entry points)
    from hydra.experimental.callback import Callback as _HydraCallback
except ImportError:  # pragma: no cover
    _HydraCallback = object

__all__ = [
    "ClaimRunDir",
    "EarlierCheckpoints",
    "RunDirInUse",
    "claim_run_dir",
    "refuse_earlier_checkpoints",
    "release_run_dir",
    "run_dir_lock",
    "unique_dir",
]

LOCK_NAME = ".run.lock"
_HELD: dict[str, int] = {}  # real path of a claimed folder -> its lock file's descriptor


class RunDirInUse(RuntimeError):
    """Another live process holds the run folder."""


class EarlierCheckpoints(FileExistsError):
    """A training that is not a resume was given a run folder that holds checkpoints."""


def unique_dir(path: str) -> str:
    """Create ``path`` -- or, when it exists, the first free ``path_2``, ``path_3``, ... --
    and return its absolute name."""
    base = os.path.abspath(str(path))
    os.makedirs(os.path.dirname(base), exist_ok=True)
    n = 1
    while True:
        candidate = base if n == 1 else f"{base}_{n}"
        try:
            os.mkdir(candidate)
            return candidate
        except FileExistsError:
            n += 1


def _other_rank() -> bool:
    return any(os.environ.get(k, "0") not in ("", "0") for k in ("LOCAL_RANK", "NODE_RANK"))


def claim_run_dir(path: str | os.PathLike) -> bool:
    """Lock the run folder ``path`` (created if missing) for this process.

    Returns True when this call took the lock, False when this process already held it.
    Raises :class:`RunDirInUse` when another live process holds it.
    """
    key = os.path.realpath(path)
    if key in _HELD:
        return False
    os.makedirs(key, exist_ok=True)
    fd = os.open(os.path.join(key, LOCK_NAME), os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.pread(fd, 64, 0).decode(errors="replace").strip()
        os.close(fd)
        who = f" (pid {holder})" if holder.isdigit() else ""
        raise RunDirInUse(
            f"{key}: another run{who} is writing to this folder; give this run another "
            "hydra.run.dir (or leave it out for a fresh one)"
        ) from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    _HELD[key] = fd
    return True


def release_run_dir(path: str | os.PathLike) -> None:
    """Drop this process's lock on ``path`` (nothing if it holds none)."""
    fd = _HELD.pop(os.path.realpath(path), None)
    if fd is not None:
        os.close(fd)  # closing the descriptor releases the flock


@contextlib.contextmanager
def run_dir_lock(path: str | os.PathLike) -> Iterator[Path]:
    """Hold the run folder's lock for the block (kept if this process held it before)."""
    took = claim_run_dir(path)
    try:
        yield Path(path)
    finally:
        if took:
            release_run_dir(path)


def refuse_earlier_checkpoints(
    run_dir: str | os.PathLike, checkpoint_dir: str | os.PathLike, ckpt_path: str | None
) -> None:
    """Raise :class:`EarlierCheckpoints` when ``checkpoint_dir`` holds ``*.ckpt`` files and the
    run is not a resume (``ckpt_path`` None): its ``last.ckpt`` would stay the earlier run's.
    The message names the run folder and the checkpoint to resume from."""
    if ckpt_path is not None:
        return
    folder = Path(os.path.realpath(checkpoint_dir))
    found = (
        sorted(folder.glob("*.ckpt"), key=lambda p: p.stat().st_mtime) if folder.is_dir() else []
    )
    if not found:
        return
    last = folder / "last.ckpt"
    resume = last if last.is_file() else found[-1]
    raise EarlierCheckpoints(
        f"{os.path.realpath(run_dir)} holds checkpoints of an earlier run: resume with "
        f"ckpt_path={resume} or pass a new folder"
    )


class ClaimRunDir(_HydraCallback):
    """Hydra callback (``hydra.callbacks``): lock the run folder when Hydra claims it (module
    docstring); a folder held by another live run, or one that cannot be created, is a one-line
    error ``<prog>: error: ...`` (exit code 2).

    Args:
        prog: the command's name in the error line (default: the script's file name).
        checkpoints: the run folder's checkpoint subfolder (``conf/train.yaml``); a run without
            ``ckpt_path`` into a folder whose subfolder holds checkpoints is refused.
    """

    def __init__(self, prog: str | None = None, checkpoints: str | None = None) -> None:
        self.prog = prog or os.path.basename(sys.argv[0]) or "phrit"
        self.checkpoints = checkpoints
        self._jobs: list[str] = []  # job folders this callback claimed (released at job end)

    def _fail(self, message: object) -> None:
        print(f"{self.prog}: error: {' '.join(str(message).split())}", file=sys.stderr)
        raise SystemExit(2) from None

    def _claim(self, config: DictConfig, path: str, trains_here: bool = True) -> bool:
        """Lock ``path``; with ``trains_here``, refuse earlier checkpoints in it; True when this
        call took the lock."""
        try:
            took = claim_run_dir(path)
            if trains_here and self.checkpoints is not None:
                ckpt_path = OmegaConf.select(config, "ckpt_path", default=None)
                refuse_earlier_checkpoints(path, os.path.join(path, self.checkpoints), ckpt_path)
        except (RunDirInUse, EarlierCheckpoints) as err:
            self._fail(err)
        except OSError as err:
            self._fail(f"{path}: cannot create the run folder ({err.strerror or err})")
        return took

    @staticmethod
    def _resolved(config: DictConfig, key: str) -> str:
        """``key`` resolved as Hydra resolves it a moment later (``${hydra:...}`` included;
        the resolvers' cache keeps the value, so Hydra gets the same folder)."""
        from hydra.core.hydra_config import HydraConfig

        HydraConfig.instance().set_config(config)
        return str(OmegaConf.select(config, key))

    def on_run_start(self, config: DictConfig, **kwargs) -> None:
        if not _other_rank():
            self._claim(config, self._resolved(config, "hydra.run.dir"))

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        if not _other_rank():
            self._claim(config, self._resolved(config, "hydra.sweep.dir"), trains_here=False)

    def on_job_start(self, config: DictConfig, **kwargs) -> None:
        path = str(config.hydra.runtime.output_dir)
        if not _other_rank() and self._claim(config, path):  # a multirun's job folder
            self._jobs.append(path)

    def on_job_end(self, config: DictConfig, **kwargs) -> None:
        path = str(config.hydra.runtime.output_dir)
        if path in self._jobs:
            self._jobs.remove(path)
            release_run_dir(path)


if not OmegaConf.has_resolver("unique_dir"):
    OmegaConf.register_new_resolver("unique_dir", unique_dir, use_cache=True)
