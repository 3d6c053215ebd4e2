"""``phrit-image`` on hostile inputs: decompression bombs among good photos, two images with one
stem, ``--out`` inside the input folder, and checkpoints that are empty, truncated, of another
task or naming an unknown head builder. Each is one line naming the file, never a traceback."""

import json
import shutil
import struct
import zlib
from pathlib import Path

import pytest
import torch
from PIL import Image

from phrit.cli.image import main
from tests.helpers import (
    tiny_phrit_checkpoint,
    untrained_image_checkpoint,
)


@pytest.fixture(scope="module")
def image_checkpoint(tiny_world, tmp_path_factory):
    return untrained_image_checkpoint(tiny_world, tmp_path_factory.mktemp("image_inputs"))


def _photo(world: Path) -> Path:
    return sorted((world / "freihand" / "evaluation" / "rgb").glob("*.jpg"))[0]


def _bomb_png(path: Path, width: int, height: int) -> Path:
    """A PNG of a few dozen bytes whose header declares ``width`` x ``height`` RGB pixels."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (
            struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
        )

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    body = chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"")) + chunk(b"IEND", b"")
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + body)
    return path


def _run(argv, capsys) -> tuple[int, str, str]:
    """``main(argv)``'s exit code (0 when it returns), stdout and stderr."""
    try:
        main([str(a) for a in argv])
        rc = 0
    except SystemExit as exc:
        rc = exc.code
    captured = capsys.readouterr()
    return rc, captured.out, captured.err


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def test_bombs_are_skipped_and_the_rest_processed(tiny_world, image_checkpoint, tmp_path, capsys):
    photos = tmp_path / "photos"
    photos.mkdir()
    shutil.copy(_photo(tiny_world), photos / "a.jpg")
    bomb = _bomb_png(photos / "bomb.png", 30000, 30000)  # PIL itself refuses this one
    assert bomb.stat().st_size < 100
    _bomb_png(photos / "big.png", 8100, 8100)  # 65.6 MP: under PIL's limit, over phrit-image's
    shutil.copy(_photo(tiny_world), photos / "c.jpg")
    out = tmp_path / "out"
    rc, stdout, err = _run([photos, "--checkpoint", image_checkpoint, "--out", out], capsys)
    assert rc == 1, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 2, err
    assert "bomb.png" in lines[1] and "30000 x 30000 pixels" in lines[1]
    assert "big.png" in lines[0] and "8100 x 8100 pixels" in lines[0]
    assert all("over the limit" in line for line in lines)
    assert sorted(p.name for p in out.glob("*.ply")) == ["a.jpg.ply", "c.jpg.ply"]
    assert "2 mesh(es)" in stdout and "2 file(s) skipped" in stdout


def test_same_stem_two_suffixes_two_results(tiny_world, image_checkpoint, tmp_path, capsys):
    photos = tmp_path / "photos"
    photos.mkdir()
    shutil.copy(_photo(tiny_world), photos / "x.jpg")
    with Image.open(_photo(tiny_world)) as im:
        im.transpose(Image.Transpose.FLIP_LEFT_RIGHT).save(photos / "x.png")
    out = tmp_path / "out"
    rc, stdout, err = _run([photos, "--checkpoint", image_checkpoint, "--out", out], capsys)
    assert rc == 0, err
    assert sorted(p.name for p in out.iterdir()) == [
        "x.jpg.json",
        "x.jpg.overlay.png",
        "x.jpg.ply",
        "x.png.json",
        "x.png.overlay.png",
        "x.png.ply",
    ]
    for name in ("x.jpg", "x.png"):
        assert json.loads((out / f"{name}.json").read_text())["image"] == str(photos / name)
    assert "2 mesh(es)" in stdout


@pytest.mark.parametrize("inside", [".", "meshes", "meshes/deeper"])
def test_out_inside_the_input_folder_is_refused(
    tiny_world, image_checkpoint, tmp_path, capsys, inside
):
    photos = tmp_path / "photos"
    photos.mkdir()
    shutil.copy(_photo(tiny_world), photos / "a.jpg")
    (photos / "a.json").write_text(json.dumps({"is_left": False}))
    (photos / "a_hand.json").write_text(json.dumps({"note": "the user's own file"}))
    before = _snapshot(photos)
    out = photos / inside
    rc, stdout, err = _run([photos, "--checkpoint", image_checkpoint, "--out", out], capsys)
    assert rc == 2
    assert err.count("\n") == 1 and "Traceback" not in err
    assert "--out" in err and "must be outside the input folder" in err and str(photos) in err
    assert _snapshot(photos) == before
    assert sorted(p.name for p in photos.iterdir()) == ["a.jpg", "a.json", "a_hand.json"]


def _wrong_builder(src: Path, dst: Path) -> Path:
    ckpt = torch.load(src, map_location="cpu", weights_only=True)
    ckpt["hyper_parameters"]["head"]["builder"] = "phrit.tasks.image_recon.no_such_head"
    torch.save(ckpt, dst)
    return dst


@pytest.mark.parametrize(
    "kind, why",
    [
        ("empty", "empty file (0 bytes)"),
        ("truncated", "not a readable PyTorch checkpoint"),
        ("first_5000_bytes", "not a readable PyTorch checkpoint"),
        ("phrit_layer", "a PHRIT layer checkpoint (HandModelTask)"),
        ("not_a_dict", "holds a list"),
        ("a_photo", "UnpicklingError: Unsupported operand 255"),
        ("unknown_builder", "no_such_head"),
    ],
)
def test_bad_checkpoint_is_one_line_before_any_work(
    tiny_world, image_checkpoint, tmp_path, capsys, kind, why
):
    photos = tmp_path / "photos"
    photos.mkdir()
    shutil.copy(_photo(tiny_world), photos / "a.jpg")
    ckpt = tmp_path / f"{kind}.ckpt"
    if kind == "empty":
        ckpt.write_bytes(b"")
    elif kind == "truncated":
        data = Path(image_checkpoint).read_bytes()
        ckpt.write_bytes(data[: len(data) // 2])
    elif kind == "first_5000_bytes":
        ckpt.write_bytes(Path(image_checkpoint).read_bytes()[:5000])
    elif kind == "phrit_layer":
        (tmp_path / "layer").mkdir()
        ckpt = tiny_phrit_checkpoint(tiny_world, tmp_path / "layer")
    elif kind == "a_photo":
        shutil.copy(_photo(tiny_world), ckpt)
    elif kind == "not_a_dict":
        torch.save([1, 2, 3], ckpt)
    else:
        _wrong_builder(Path(image_checkpoint), ckpt)
    out = tmp_path / "out"
    rc, stdout, err = _run([photos, "--checkpoint", ckpt, "--out", out], capsys)
    assert rc == 2, err
    assert "Traceback" not in err and err.count("\n") == 1, err
    assert err.startswith(f"phrit-image: error: {ckpt}") and why in err, err
    assert not out.exists()
