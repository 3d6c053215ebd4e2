"""Atomic file writes: every file the project writes appears whole or not at all.

Each writer writes a temporary file beside its target (same folder, so the same file system),
flushes it to disk and renames it over the target with :func:`os.replace`, which is atomic on
POSIX. A killed process, a full disk or an exceeded file-size limit (``ulimit -f``) leaves the
previous file (or none) and no partial one; the temporary file is removed on an exception (a
``SIGKILL`` can leave a hidden ``.<name>.<random>.tmp<suffix>`` beside the target, never a
truncated target).

:func:`atomic_path` is the general form (a temporary path that a library writes itself, e.g.
``np.savez``, ``fig.savefig``, ``trimesh.export``; it keeps the target's suffix, which such
writers read the format from); :func:`atomic_open`, :func:`write_text`, :func:`write_bytes`,
:func:`write_json` and :func:`savez` cover the common cases.
:class:`phrit.training.callbacks.AtomicCheckpointIO` writes Lightning checkpoints the same way.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

__all__ = [
    "atomic_open",
    "atomic_path",
    "savez",
    "write_bytes",
    "write_json",
    "write_text",
]


def _temporary_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp{path.suffix}")


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(folder: Path) -> None:
    with contextlib.suppress(OSError):  # not every file system lets a folder be opened
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path beside ``path`` (with its suffix) for a writer to create; when the
    block ends without an exception it is renamed onto ``path``. The parent folder is created.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temporary_name(target)
    try:
        yield tmp
        if not tmp.is_file():
            raise FileNotFoundError(f"{target}: the writer created no file at {tmp}")
        _fsync(tmp)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    _fsync_dir(target.parent)


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "wb") -> Iterator[IO]:
    """``open(path, mode)`` (``"w"``: UTF-8 text with ``\\n`` line ends, or ``"wb"``) that
    replaces ``path`` only when the block ends without an exception."""
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open: mode must be 'w' or 'wb', got {mode!r}")
    kwargs = {"encoding": "utf-8", "newline": "\n"} if mode == "w" else {}
    with atomic_path(path) as tmp, open(tmp, "x" + mode[1:], **kwargs) as fh:
        yield fh


def write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """``Path.write_bytes``, atomically."""
    with atomic_open(path, "wb") as fh:
        fh.write(data)
    return Path(path)


def write_text(path: str | os.PathLike, text: str) -> Path:
    """``Path.write_text`` (UTF-8), atomically."""
    with atomic_open(path, "w") as fh:
        fh.write(text)
    return Path(path)


def write_json(path: str | os.PathLike, obj: Any, **kwargs) -> Path:
    """``json.dump(obj, ..., **kwargs)``, atomically."""
    return write_text(path, json.dumps(obj, **kwargs))


def savez(path: str | os.PathLike, **arrays) -> Path:
    """``np.savez(path, **arrays)``, atomically (``path`` should end in ``.npz``)."""
    import numpy as np

    with atomic_open(path, "wb") as fh:
        np.savez(fh, **arrays)
    return Path(path)
