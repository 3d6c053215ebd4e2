"""``phrit-image``: a folder of images -> meshes, keypoints, overlays; bad files are named and
skipped, the rest processed."""

import json
import shutil

import numpy as np
import pytest
import trimesh
from PIL import Image

from phrit.cli.image import main, reconstruct_folder
from tests.helpers import (
    untrained_image_checkpoint,
)


@pytest.fixture(scope="module")
def mano_checkpoint(tiny_world, tmp_path_factory):
    return untrained_image_checkpoint(tiny_world, tmp_path_factory.mktemp("image_cli"))


def test_folder_with_bad_files(tiny_world, mano_checkpoint, tmp_path, capsys):
    photos = tmp_path / "photos"
    photos.mkdir()
    src = sorted((tiny_world / "freihand" / "evaluation" / "rgb").glob("*.jpg"))[0]
    shutil.copy(src, photos / "hand.jpg")
    shutil.copy(src, photos / "left.jpg")
    (photos / "left.json").write_text(json.dumps({"is_left": True, "bbox": [4, 4, 60, 60]}))
    shutil.copy(src, photos / "badside.jpg")
    (photos / "badside.json").write_text(json.dumps({"bbox": [10, 10, 5, 50]}))
    Image.fromarray(np.full((64, 64), 100, np.uint8)).save(photos / "grey.png")
    Image.fromarray(np.full((64, 64, 3), 100, np.uint8)).save(photos / "grey_rgb.png")
    rng = np.random.default_rng(0)
    Image.fromarray(rng.integers(0, 255, (20, 40, 3), dtype=np.uint8)).save(photos / "tiny.png")
    (photos / "notes.txt").write_text("not an image")
    out = tmp_path / "out"
    written, errors = reconstruct_folder(photos, mano_checkpoint, out)
    assert sorted(p.name for p in written) == ["hand.jpg.ply", "left.jpg.ply"]
    messages = "\n".join(errors)
    for name, why in [
        ("badside.json", "bbox"),
        ("grey.png", "grey-scale"),
        ("grey_rgb.png", "grey-scale"),
        ("tiny.png", "40 x 20 pixels"),
        ("notes.txt", "not an image"),
    ]:
        assert any(name in e and why in e for e in errors), messages
    mesh = trimesh.load(out / "hand.jpg.ply", process=False)
    info = json.loads((out / "hand.jpg.json").read_text())
    assert np.asarray(info["keypoints"]).shape == (21, 3) and info["is_left"] is False
    assert len(mesh.vertices) == 778 and (out / "hand.jpg.overlay.png").stat().st_size > 1000
    assert json.loads((out / "left.jpg.json").read_text())["is_left"] is True
    # the command: the same, exit code 1 because files were skipped, each named on stderr
    with pytest.raises(SystemExit) as exc:
        main([str(photos), "--checkpoint", str(mano_checkpoint), "--out", str(tmp_path / "o2")])
    assert exc.value.code == 1
    err = capsys.readouterr().err
    assert "skipped" in err and "notes.txt" in err and "tiny.png" in err


def test_missing_folder_is_a_one_line_error(mano_checkpoint, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main([str(tmp_path / "nope"), "--checkpoint", str(mano_checkpoint), "--out", "x"])
    assert exc.value.code == 2
    assert "image folder not found" in capsys.readouterr().err
