"""Command-line errors are one line naming the file (issue 11, item 8): ``phrit-infer`` with
broken checkpoints, keypoints files and output folders; inputs and outputs checked before any
compute; chunked batches; no partial files; the Hydra entry points on a missing data path."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from phrit.cli.infer import MANIFEST, read_keypoints
from phrit.cli.infer import main as infer_main
from phrit.cli.infer import run as infer_run
from phrit.layer.model import HandModel
from phrit.layer.skeleton import mirror_keypoints
from tests.helpers import tiny_phrit_checkpoint

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def checkpoint(tiny_world, tmp_path_factory) -> Path:
    """A tiny PHRIT checkpoint in the training task's layout (no training needed)."""
    out = tmp_path_factory.mktemp("ckpt")
    return tiny_phrit_checkpoint(tiny_world, out, ["task.network.refnet.sphere_radius=0.03"])


@pytest.fixture(scope="module")
def hands(checkpoint) -> np.ndarray:
    """(5, 21, 3) right hands near the template."""
    state = torch.load(checkpoint, weights_only=True)["state_dict"]
    kp = state["network.canonical_keypoints"].double().numpy()
    rng = np.random.default_rng(0)
    return kp[None] + 0.002 * rng.standard_normal((5, 21, 3))


@pytest.fixture()
def hands_file(hands, tmp_path) -> Path:
    path = tmp_path / "hands.json"
    path.write_text(json.dumps({"keypoints": hands.tolist()}))
    return path


@pytest.fixture()
def empty_checkpoint(tmp_path) -> Path:
    path = tmp_path / "empty.ckpt"
    path.write_bytes(b"")
    return path


def _fails_with_one_line(capsys, argv, *needles, code=2) -> str:
    with pytest.raises(SystemExit) as exc:
        infer_main(argv)
    err = capsys.readouterr().err
    assert exc.value.code == code, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("phrit-infer: error: "), err
    for needle in needles:
        assert needle in lines[0], err
    return lines[0]


def _argv(ckpt, kp, out, *extra) -> list[str]:
    return [
        "--checkpoint",
        str(ckpt),
        "--keypoints",
        str(kp),
        "--out",
        str(out),
        "--resolution",
        "24",
        *extra,
    ]


# --- broken checkpoints ---------------------------------------------------------------------
def _broken_checkpoints(tmp: Path, good: Path) -> dict[str, Path]:
    raw = good.read_bytes()
    files = {
        "empty": b"",
        "random": np.random.default_rng(0).bytes(4096),
        "truncated": raw[: len(raw) // 2],
        "text": b"hello world\n",
    }
    out = {}
    for name, data in files.items():
        out[name] = tmp / f"{name}.ckpt"
        out[name].write_bytes(data)
    out["a-list"] = tmp / "a-list.ckpt"
    torch.save([1, 2, 3], out["a-list"])
    out["not-phrit"] = tmp / "not-phrit.ckpt"
    torch.save({"state_dict": {}}, out["not-phrit"])
    out["bad-config"] = tmp / "bad-config.ckpt"
    torch.save({"hyper_parameters": {"network": "oops"}, "state_dict": {}}, out["bad-config"])
    return out


BROKEN = ["empty", "random", "truncated", "text", "a-list", "not-phrit", "bad-config"]


@pytest.mark.parametrize("kind", BROKEN)
def test_broken_checkpoint_is_a_value_error_naming_the_file(checkpoint, tmp_path, kind):
    path = _broken_checkpoints(tmp_path, checkpoint)[kind]
    with pytest.raises(ValueError, match=rf"{path.name}: "):
        HandModel.from_checkpoint(path, resolution=24, cache=False)


@pytest.mark.parametrize("kind", BROKEN)
def test_broken_checkpoint_is_one_line_on_the_command_line(
    checkpoint, hands_file, tmp_path, capsys, kind
):
    path = _broken_checkpoints(tmp_path, checkpoint)[kind]
    _fails_with_one_line(capsys, _argv(path, hands_file, tmp_path / "out"), str(path))
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_missing_checkpoint_is_one_line(hands_file, tmp_path, capsys):
    path = tmp_path / "nope.ckpt"
    _fails_with_one_line(capsys, _argv(path, hands_file, tmp_path / "out"), str(path), "not found")


def test_debug_shows_the_traceback(empty_checkpoint, hands_file, tmp_path):
    with pytest.raises(ValueError, match="empty.ckpt"):
        infer_main(_argv(empty_checkpoint, hands_file, tmp_path / "out", "--debug"))


# --- broken keypoints files (checked before the checkpoint is even read) --------------------
def _write(tmp_path: Path, name: str, obj) -> Path:
    path = tmp_path / name
    path.write_text(obj if isinstance(obj, str) else json.dumps(obj))
    return path


def test_is_left_string_in_json_is_an_error(hands, tmp_path):
    path = _write(tmp_path, "k.json", {"keypoints": hands[:2].tolist(), "is_left": "false"})
    with pytest.raises(ValueError, match=r"k\.json.*is_left"):
        read_keypoints(path)


@pytest.mark.parametrize(
    "entry",
    [
        {"is_left": "false"},
        {"is_left": ["false", "true"]},
        {"is_left": 2},
        {"is_left": [True, False, True]},
        {"gamma": np.zeros(256).tolist()},
        {"gamma": np.zeros((2, 64, 2)).tolist()},
        {"gamma": [[0.0] * 128, [float("nan")] * 128]},
    ],
    ids=lambda e: next(iter(e)) + "=" + repr(e[next(iter(e))])[:20],
)
def test_bad_keypoints_file_entries_are_one_line(hands, empty_checkpoint, tmp_path, capsys, entry):
    path = _write(tmp_path, "k.json", {"keypoints": hands[:2].tolist(), **entry})
    field = next(iter(entry))
    _fails_with_one_line(capsys, _argv(empty_checkpoint, path, tmp_path / "out"), "k.json", field)


@pytest.mark.parametrize("leaf", [True, "0.01", None])
def test_non_numbers_among_json_keypoints_are_named(hands, tmp_path, leaf):
    kp = hands[:1].tolist()
    kp[0][3][1] = leaf
    path = _write(tmp_path, "k.json", {"keypoints": kp})
    with pytest.raises(ValueError, match=r"k\.json: keypoints\[0\]\[3\]\[1\]: expected a number"):
        read_keypoints(path)


def test_unknown_entries_are_named(hands, tmp_path):
    path = _write(tmp_path, "k.json", {"keypoints": hands[:1].tolist(), "isLeft": True})
    with pytest.raises(ValueError, match=r"k\.json: unknown entry 'isLeft'"):
        read_keypoints(path)


def test_gamma_is_not_silently_reshaped(hands, tmp_path):
    path = _write(
        tmp_path, "k.json", {"keypoints": hands[:2].tolist(), "gamma": np.zeros(256).tolist()}
    )
    with pytest.raises(
        ValueError, match=r"k\.json: gamma: expected shape \(2, 128\).*got \(256,\)"
    ):
        read_keypoints(path)


@pytest.mark.parametrize(
    "transform, needle",
    [
        (lambda kp: kp * 1000.0, "millimetres"),
        (lambda kp: kp * 100.0, "centimetres"),
        (lambda kp: np.where(np.arange(21)[:, None] == 7, np.nan, kp), "non-finite"),
        (lambda kp: np.repeat(kp[:1], 21, 0), "zero-length"),
    ],
)
def test_bad_hands_are_one_line_before_the_checkpoint_is_read(
    hands, empty_checkpoint, tmp_path, capsys, transform, needle
):
    kp = np.stack([hands[0], transform(hands[1])])
    path = tmp_path / "k.npy"
    np.save(path, kp)
    _fails_with_one_line(capsys, _argv(empty_checkpoint, path, tmp_path / "out"), "k.npy", needle)


def test_unreadable_keypoints_file_is_one_line(empty_checkpoint, tmp_path, capsys):
    path = _write(tmp_path, "k.json", "{not json")
    _fails_with_one_line(capsys, _argv(empty_checkpoint, path, tmp_path / "out"), "k.json")
    missing = tmp_path / "missing.json"
    _fails_with_one_line(capsys, _argv(empty_checkpoint, missing, tmp_path / "out"), "missing.json")


def test_mirrored_hand_is_a_one_line_warning(hands, checkpoint, tmp_path, capsys):
    kp = np.stack([hands[0], mirror_keypoints(torch.as_tensor(hands[1])).numpy()])
    path = tmp_path / "k.npy"
    np.save(path, kp)
    infer_main(_argv(checkpoint, path, tmp_path / "out"))
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("phrit-infer: warning: "), err
    assert "sample 1" in err[0] and "looks like a left hand; pass is_left=True" in err[0]


# --- output checked before compute ----------------------------------------------------------
def test_output_that_is_a_file_is_one_line_before_compute(
    empty_checkpoint, hands_file, tmp_path, capsys
):
    out = tmp_path / "taken"
    out.write_text("x")
    _fails_with_one_line(capsys, _argv(empty_checkpoint, hands_file, out), str(out), "not a folder")
    below = out / "sub"
    _fails_with_one_line(capsys, _argv(empty_checkpoint, hands_file, below), str(out))


@pytest.mark.parametrize("fmt", ["foo", "xyz", "dict", "gltf"])
def test_unsupported_format_is_one_line_before_compute(
    empty_checkpoint, hands_file, tmp_path, capsys, fmt
):
    out = tmp_path / "out"
    _fails_with_one_line(capsys, _argv(empty_checkpoint, hands_file, out, "--format", fmt), fmt)
    assert not out.exists() or not any(out.iterdir())  # no 0-byte hand_0000.xyz


@pytest.mark.parametrize("option", [["--batch-size", "0"], ["--resolution", "1"]])
def test_bad_numeric_options_exit_2(empty_checkpoint, hands_file, tmp_path, capsys, option):
    with pytest.raises(SystemExit) as exc:
        infer_main([*_argv(empty_checkpoint, hands_file, tmp_path / "out"), *option])
    assert exc.value.code == 2
    assert option[0] in capsys.readouterr().err


# --- chunks, atomic writes ------------------------------------------------------------------
def test_hands_are_processed_in_chunks(checkpoint, hands_file, tmp_path, monkeypatch):
    sizes = []
    forward = HandModel.forward

    def spy(self, keypoints, *args, **kwargs):
        sizes.append(int(keypoints.shape[0]))
        return forward(self, keypoints, *args, **kwargs)

    monkeypatch.setattr(HandModel, "forward", spy)
    paths = infer_run(checkpoint, hands_file, tmp_path / "a", resolution=24, batch_size=2)
    assert sizes == [2, 2, 1]
    sizes.clear()
    whole = infer_run(checkpoint, hands_file, tmp_path / "b", resolution=24, batch_size=64)
    assert sizes == [5]
    assert (
        [p.name for p in paths]
        == [p.name for p in whole]
        == [f"hand_{i:04d}.ply" for i in range(5)]
    )
    for p, q in zip(paths, whole, strict=True):
        a, b = (trimesh.load(x, process=False) for x in (p, q))
        assert np.allclose(a.vertices, b.vertices, atol=1e-6)
        assert np.array_equal(a.faces, b.faces)
    names = sorted([MANIFEST, *(p.name for p in paths)])
    assert sorted(os.listdir(tmp_path / "a")) == names  # no temp files left


def test_a_failed_write_leaves_no_partial_file(checkpoint, hands_file, tmp_path):
    """A file-size limit (a full disk) stops the first mesh half-way: no partial mesh stays."""
    out = tmp_path / "out"
    HandModel.from_checkpoint(checkpoint, resolution=24)  # canonical-mesh cache written first
    code = (
        "import resource, signal, sys\n"
        "signal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
        "resource.setrlimit(resource.RLIMIT_FSIZE, (4000, 4000))\n"
        "from phrit.cli.infer import main\n"
        "main(sys.argv[1:])\n"
    )
    argv = _argv(checkpoint, hands_file, out)
    proc = subprocess.run(
        [sys.executable, "-c", code, *argv], capture_output=True, text=True, cwd=REPO, timeout=300
    )
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 1, proc.stderr
    assert len(lines) == 1 and lines[0].startswith("phrit-infer: error: "), proc.stderr
    assert "hand_0000.ply" in lines[0]
    assert not out.exists() or set(os.listdir(out)) <= {MANIFEST}  # the manifest, no mesh


# --- the Hydra entry points -----------------------------------------------------------------
@pytest.mark.parametrize("module", ["phrit.cli.train", "phrit.cli.evaluate"])
def test_hydra_entry_point_names_a_missing_data_path(module, tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            module,
            "data.root=/nonexistent/phrit-data",
            f"hydra.run.dir={tmp_path}",
            "~logger",
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=300,
        env={**os.environ, "HYDRA_FULL_ERROR": "0"},
    )
    name = "phrit-" + module.rsplit(".", 1)[-1]
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    assert lines[-1].startswith(f"{name}: error: "), proc.stderr[-3000:]
    assert "/nonexistent/phrit-data" in lines[-1]
    assert sum(line.startswith(f"{name}: error: ") for line in lines) == 1
