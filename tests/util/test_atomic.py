"""Files appear whole or not at all; a broken cache is rebuilt with a warning.

A write that fails part-way (a full disk, ``ulimit -f``) is simulated by a writer that writes
the first bytes and then raises ``OSError(EFBIG)``.
"""

from __future__ import annotations

import errno
import json
import os
import re
import shutil
import stat
import warnings
from pathlib import Path

import numpy as np
import pytest

from phrit.util import atomic


def _fail_after_some_bytes(file, *args, **kwargs):
    """Stands for ``np.savez`` hitting the file-size limit: a few bytes, then EFBIG."""
    fh = open(file, "wb") if isinstance(file, str | os.PathLike) else file  # noqa: SIM115
    fh.write(b"PK\x03\x04 the first bytes of a zip")
    fh.flush()
    raise OSError(errno.EFBIG, "File too large")


def _listing(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


# -- phrit.util.atomic
# ------------------------------------------------------------------------------
def test_atomic_writers_replace_whole_files_with_normal_permissions(tmp_path):
    target = tmp_path / "sub" / "report.json"
    atomic.write_json(target, {"a": 1})
    assert json.loads(target.read_text()) == {"a": 1}
    atomic.write_text(target, "second")
    assert target.read_text() == "second"
    atomic.write_bytes(tmp_path / "x.bin", b"\x00\x01")
    atomic.savez(tmp_path / "arrays.npz", a=np.arange(3))
    assert np.load(tmp_path / "arrays.npz")["a"].tolist() == [0, 1, 2]
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(target.stat().st_mode) == 0o666 & ~umask  # not mkstemp's 0600
    assert _listing(tmp_path) == ["arrays.npz", "sub", "x.bin"]
    assert _listing(tmp_path / "sub") == ["report.json"]


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "report.md"
    target.write_text("old")
    with pytest.raises(OSError), atomic.atomic_open(target, "w") as fh:
        fh.write("new, half")
        raise OSError(errno.ENOSPC, "No space left on device")
    assert target.read_text() == "old"
    with pytest.raises(OSError), atomic.atomic_path(tmp_path / "mesh.npz") as tmp:
        _fail_after_some_bytes(tmp)
    assert _listing(tmp_path) == ["report.md"]


def test_atomic_path_keeps_the_suffix_for_writers_that_read_it(tmp_path):
    import trimesh

    with atomic.atomic_path(tmp_path / "tri.ply") as tmp:
        assert tmp.suffix == ".ply" and tmp.parent == tmp_path
        trimesh.creation.box().export(tmp)
    assert trimesh.load(tmp_path / "tri.ply").vertices.shape == (8, 3)


# -- the canonical-mesh cache of HandModel.from_checkpoint ---------------------------------------
@pytest.fixture
def checkpoint(trained_run, tmp_path) -> Path:
    """A copy of the tiny run's last.ckpt in a folder of its own."""
    dst = tmp_path / "run" / "last.ckpt"
    dst.parent.mkdir()
    shutil.copy(Path(trained_run["log_dir"]) / "checkpoints" / "last.ckpt", dst)
    return dst


def _cache(ckpt: Path) -> Path:
    return ckpt.with_name(f"{ckpt.stem}.canonical-r24.npz")


def test_a_cache_write_that_fails_leaves_no_partial_cache(checkpoint, monkeypatch):
    from phrit.layer.model import HandModel

    with monkeypatch.context() as m:
        m.setattr(np, "savez", _fail_after_some_bytes)
        first = HandModel.from_checkpoint(checkpoint, resolution=24)
    assert _listing(checkpoint.parent) == ["last.ckpt"]  # no cache, no temporary file
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no broken cache to warn about
        again = HandModel.from_checkpoint(checkpoint, resolution=24)
    assert _listing(checkpoint.parent) == sorted(["last.ckpt", _cache(checkpoint).name])
    assert np.array_equal(first.canonical_vertices.numpy(), again.canonical_vertices.numpy())


@pytest.mark.parametrize("damage", ["truncated", "garbage", "empty", "other_digest"])
def test_a_broken_cache_is_rebuilt_with_a_warning_naming_it(checkpoint, damage):
    from phrit.layer.model import HandModel

    good = HandModel.from_checkpoint(checkpoint, resolution=24)
    cache = _cache(checkpoint)
    data = cache.read_bytes()
    if damage == "truncated":
        cache.write_bytes(data[: len(data) // 2])
    elif damage == "garbage":
        cache.write_bytes(b"\x00not a zip" * 100)
    elif damage == "empty":
        cache.write_bytes(b"")
    else:
        with np.load(cache) as z:
            np.savez(cache, vertices=z["vertices"] * 2, faces=z["faces"], digest=np.array("0" * 16))
    with pytest.warns(UserWarning, match=str(cache)):
        rebuilt = HandModel.from_checkpoint(checkpoint, resolution=24)
    assert np.array_equal(rebuilt.canonical_vertices.numpy(), good.canonical_vertices.numpy())
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # rebuilt: the next load uses it without a word
        HandModel.from_checkpoint(checkpoint, resolution=24)


# -- every writer of the project ---------------------------------------------------------------
SOURCES = sorted((Path(__file__).resolve().parents[2] / "src" / "phrit").rglob("*.py")) + sorted(
    (Path(__file__).resolve().parents[2] / "scripts").glob("*.py")
)
#: Calls that write a file in place (a path argument, not a file object from atomic_open).
IN_PLACE = re.compile(
    r"\.write_text\(|\.write_bytes\(|OmegaConf\.save\(|np\.savez(_compressed)?\((?!fh\b)"
    r"|torch\.save\((?!checkpoint, fh\b)|\bopen\([^)]*['\"][wax]b?['\"]|\.savefig\((?!buf\b|tmp\b)"
    r"|\.export\((?!tmp\b|file_type=)"
)
#: (file, line) pairs that are not in-place writes.
ALLOWED = {
    ("render.py", "fig.savefig(path, dpi=dpi)"),  # the caller's file object
    # the compiler's temporary output gets its checksum trailer, then is renamed into place
    ("fused.py", 'with open(tmp, "ab") as f:'),
    # HandModel.export, which writes atomically (phrit.util.atomic.atomic_path / write_bytes)
    ("fit.py", "out_layer.export(out / name, v_file, is_left=scan.is_left, texture=texture)"),
    ("infer.py", "path = layer.export(out / names[i], verts[i - start], bool(is_left[i]), image)"),
}


def test_no_writer_writes_in_place():
    found = []
    for src in SOURCES:
        if src.name == "atomic.py":
            continue
        for n, line in enumerate(src.read_text().splitlines(), 1):
            code = line.split("#", 1)[0]
            if IN_PLACE.search(code) and (src.name, code.strip()) not in ALLOWED:
                found.append(f"{src.relative_to(SOURCES[0].parents[2])}:{n}: {line.strip()}")
    assert not found, "writes in place (use phrit.util.atomic):\n" + "\n".join(found)


def test_a_training_run_leaves_no_temporary_files(trained_run):
    log_dir = Path(trained_run["log_dir"])
    names = [p.name for p in log_dir.rglob("*")]
    assert {"config.yaml", "metrics.json", "test_metrics.json", "last.ckpt"} <= set(names)
    assert not [n for n in names if ".tmp" in n]


def test_format_writers_are_atomic_with_normal_permissions(tmp_path):
    from phrit.formats.ply import read_ply, write_ply

    v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    path = write_ply(tmp_path / "tri.ply", v, np.array([[0, 1, 2]])) or tmp_path / "tri.ply"
    assert read_ply(path).vertices.shape == (3, 3)
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask  # was mkstemp's 0600
    assert _listing(tmp_path) == ["tri.ply"]
