"""phrit-fit's textured outputs (phrit.cli.fit --texture)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from phrit.cli.fit import main
from phrit.formats.mano_scans import list_mano_scans, read_scan
from phrit.layer.texture import checkerboard, write_png


def _args(trained_run, scan, out, *extra) -> list[str]:
    ckpt = Path(trained_run["log_dir"]) / "checkpoints" / "last.ckpt"
    return [
        *("--checkpoint", str(ckpt), "--scan", str(scan), "--out", str(out)),
        *("--resolution", "24", "--fit-resolution", "24", "--steps", "3"),
        *("--min-explained", "0.2", "--start-poses", "mean", *extra),
    ]


def test_texture_writes_textured_obj_and_glb_of_a_left_hand(trained_run, tiny_world, tmp_path):
    """A world test scan mirrored into a left hand: the textured meshes are the PHRIT mesh
    (phrit.ply's vertices, split at seams), with UVs and the image, normals outward."""
    from phrit.formats.ply import read_ply

    rec = list_mano_scans(tiny_world / "scans", "test")[0]
    scan = read_scan(rec.scan_path)
    left = tmp_path / "left.ply"
    trimesh.PointCloud(scan.vertices * [-1, 1, 1]).export(left)
    write_png(tmp_path / "tex.png", checkerboard(32, 4))
    out = tmp_path / "fit"
    main(_args(trained_run, left, out, "--left", "--texture", str(tmp_path / "tex.png")))
    plain = read_ply(out / "phrit.ply")
    for name in ("phrit.obj", "phrit.glb"):
        mesh = trimesh.load(out / name, force="mesh", process=False)
        assert isinstance(mesh.visual, trimesh.visual.TextureVisuals)
        assert mesh.visual.uv.shape == (len(mesh.vertices), 2)
        assert mesh.volume > 0  # a left hand, its faces reversed: outward
        assert mesh.volume == pytest.approx(trimesh.Trimesh(plain.vertices, plain.faces).volume)
        d = np.linalg.norm(mesh.vertices[:, None] - plain.vertices[None, :50], axis=-1).min(0)
        assert d.max() < 1e-6  # the same vertices
    assert (out / "phrit.mtl").is_file() and (out / "phrit.png").is_file()


@pytest.mark.parametrize("case", ["missing", "corrupt"])
def test_bad_texture_is_one_line_before_any_fit(trained_run, tiny_world, tmp_path, capsys, case):
    rec = list_mano_scans(tiny_world / "scans", "test")[0]
    tex = tmp_path / "tex.png"
    if case == "corrupt":
        tex.write_bytes(b"garbage")
    with pytest.raises(SystemExit) as exc:
        main(_args(trained_run, rec.scan_path, tmp_path / "o", "--texture", str(tex)))
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    expected = (
        f"phrit-fit: error: texture image not found: {tex}"
        if case == "missing"
        else f"phrit-fit: error: texture {tex}: not a readable image"
    )
    assert len(err) == 1 and err[0].startswith(expected)
    assert not (tmp_path / "o" / "fit.json").exists()


@pytest.mark.parametrize("value", ["claw", "mean,,claw", ","])
def test_bad_start_poses_are_one_line_before_any_fit(
    trained_run, tiny_world, tmp_path, capsys, value
):
    rec = list_mano_scans(tiny_world / "scans", "test")[0]
    with pytest.raises(SystemExit) as exc:
        main([*_args(trained_run, rec.scan_path, tmp_path / "o"), "--start-poses", value])
    assert exc.value.code == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith("phrit-fit: error: --start-poses:") and "mean, flat, curled" in line
    assert not (tmp_path / "o" / "fit.json").exists()


def test_start_poses_parse_in_order():
    from phrit.cli.fit import parse_start_poses

    assert parse_start_poses("flat, curled") == ("flat", "curled")
    assert parse_start_poses("mean") == ("mean",)
