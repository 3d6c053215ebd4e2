"""A reused ``phrit-infer`` output folder (issue 32, item 11): the meshes of an earlier run
that this run does not rewrite are removed, only those, and the summary line says so."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from phrit.cli.infer import MANIFEST
from phrit.cli.infer import main as infer_main
from phrit.layer.model import HandModel


@pytest.fixture(scope="module")
def checkpoint(trained_run) -> Path:
    return Path(trained_run["log_dir"]) / "checkpoints" / "last.ckpt"


@pytest.fixture(scope="module")
def hands(checkpoint, tmp_path_factory):
    """``hands(n)``: a keypoints file of ``n`` canonical right hands."""
    kp = HandModel.from_checkpoint(checkpoint, resolution=24).network.canonical_keypoints
    folder = tmp_path_factory.mktemp("hands")

    def make(n: int) -> Path:
        path = folder / f"{n}.json"
        path.write_text(json.dumps({"keypoints": np.repeat(kp.numpy()[None], n, 0).tolist()}))
        return path

    return make


def _infer(checkpoint, keypoints, out, capsys, fmt="ply") -> str:
    args = ["--checkpoint", str(checkpoint), "--keypoints", str(keypoints), "--out", str(out)]
    infer_main([*args, "--resolution", "24", "--format", fmt])
    line, sep, path = capsys.readouterr().out.strip().rpartition("; layer path: ")
    assert sep and path, f"no layer path in the summary line {line!r}"
    return line


def test_a_rerun_with_fewer_hands_leaves_only_its_meshes(checkpoint, hands, tmp_path, capsys):
    out = tmp_path / "out"
    assert _infer(checkpoint, hands(3), out, capsys) == f"wrote 3 mesh(es) to {out}"
    line = _infer(checkpoint, hands(1), out, capsys)
    assert line == f"wrote 1 mesh(es) to {out}; removed 2 of an earlier phrit-infer run"
    assert sorted(p.name for p in out.iterdir()) == [MANIFEST, "hand_0000.ply"]
    assert json.loads((out / MANIFEST).read_text()) == {"written": ["hand_0000.ply"]}


def test_other_files_in_the_folder_are_kept(checkpoint, hands, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    mine = {"notes.txt": "the user's", "hand_0007.ply": "not phrit-infer's", "x.obj": "mine"}
    for name, text in mine.items():
        (out / name).write_text(text)
    _infer(checkpoint, hands(2), out, capsys, fmt="obj")
    line = _infer(checkpoint, hands(1), out, capsys)  # another format: the .obj meshes go
    assert line == f"wrote 1 mesh(es) to {out}; removed 2 of an earlier phrit-infer run"
    assert sorted(p.name for p in out.iterdir()) == sorted([*mine, MANIFEST, "hand_0000.ply"])
    assert all((out / name).read_text() == text for name, text in mine.items())


def test_a_manifest_naming_other_files_removes_none_of_them(checkpoint, hands, tmp_path, capsys):
    out = tmp_path / "out"
    for name in ("outside.ply", "hand_0009.ply"):
        (tmp_path / name).write_text("outside")
    out.mkdir()
    (out / "notes.txt").write_text("the user's")
    written = ["../outside.ply", "notes.txt", str(tmp_path / "hand_0009.ply"), "hand_0003.ply"]
    (out / MANIFEST).write_text(json.dumps({"written": written}))
    (out / "hand_0003.ply").write_text("an earlier mesh")
    line = _infer(checkpoint, hands(1), out, capsys)
    assert line == f"wrote 1 mesh(es) to {out}; removed 1 of an earlier phrit-infer run"
    assert (tmp_path / "outside.ply").read_text() == (tmp_path / "hand_0009.ply").read_text()
    assert sorted(p.name for p in out.iterdir()) == [MANIFEST, "hand_0000.ply", "notes.txt"]


def test_an_unreadable_manifest_is_one_line_naming_it(checkpoint, hands, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / MANIFEST).write_text("{not json")
    with pytest.raises(SystemExit) as exit_:
        _infer(checkpoint, hands(1), out, capsys)
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"phrit-infer: error: {out / MANIFEST}: "), err
    assert sorted(p.name for p in out.iterdir()) == [MANIFEST]  # nothing written
