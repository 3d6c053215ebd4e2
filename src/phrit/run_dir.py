"""Run folders that two runs never share.

* ``${unique_dir:<path>}`` (an OmegaConf resolver, used by the default ``hydra.run.dir`` /
  ``hydra.sweep.dir`` of ``conf/train.yaml``, ``conf/evaluate.yaml`` and
  ``conf/make_world.yaml``) creates the folder and returns its name: ``<path>`` itself, or
  ``<path>_2``, ``<path>_3``, ... when that is taken. ``os.mkdir`` is atomic, so of two runs
  started in the same second (same time stamp) exactly one gets each name.
* A run holds an exclusive lock (``fcntl.flock``) on ``<run folder>/.run.lock`` while it runs
  (:class:`ClaimRunDir`, a Hydra callback, takes it before Hydra writes anything into the
  folder; :func:`phrit.train.train` takes it too). A second run given the same folder explicitly
  (``hydra.run.dir=...``) while the first is alive stops with one line naming the folder. The
  kernel drops the lock when its process ends, however it ends, so a folder of a finished or
  killed run can be reused (``make bench-yt3d`` re-runs into the folder of a run that has no
  ``metrics.json``).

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

from omegaconf import OmegaConf

try:  # a Hydra callback when Hydra is there (it always is for the entry points)
    from hydra.experimental.callback import Callback as _HydraCallback
except ImportError:  # pragma: no cover
    _HydraCallback = object

__all__ = [
    "ClaimRunDir",
    "RunDirInUse",
    "claim_run_dir",
    "release_run_dir",
    "run_dir_lock",
    "unique_dir",
]

LOCK_NAME = ".run.lock"
_HELD: dict[str, int] = {}  # real path of a claimed folder -> its lock file's descriptor


class RunDirInUse(RuntimeError):
    """Another live process holds the run folder."""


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


class ClaimRunDir(_HydraCallback):
    """Hydra callback (``hydra.callbacks``): lock ``hydra.run.dir`` before the run writes to it;
    a folder held by another live run is a one-line error (exit code 2)."""

    def on_run_start(self, config, **kwargs) -> None:
        if _other_rank():
            return
        path = str(OmegaConf.select(config, "hydra.run.dir"))
        try:
            claim_run_dir(path)
        except RunDirInUse as err:
            name = os.path.basename(sys.argv[0]) or "phrit"
            print(f"{name}: error: {err}", file=sys.stderr)
            raise SystemExit(2) from None


if not OmegaConf.has_resolver("unique_dir"):
    OmegaConf.register_new_resolver("unique_dir", unique_dir, use_cache=True)
