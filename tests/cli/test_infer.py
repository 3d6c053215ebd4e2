"""The `phrit-infer` command and its keypoints reader (phrit.cli.infer)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import trimesh

from phrit.cli.infer import main as infer_main
from phrit.cli.infer import read_keypoints
from phrit.layer.model import HandModel


@pytest.fixture(scope="module")
def checkpoint(trained_run) -> Path:
    return Path(trained_run["log_dir"]) / "checkpoints" / "last.ckpt"


def test_infer_command_writes_meshes(checkpoint, tmp_path, capsys):
    layer = HandModel.from_checkpoint(checkpoint, resolution=24)
    kp = layer.network.canonical_keypoints.numpy()
    path = tmp_path / "hands.json"
    path.write_text(
        json.dumps(
            {"keypoints": [kp.tolist(), (kp * [-1, 1, 1]).tolist()], "is_left": [False, True]}
        )
    )
    infer_main(
        [
            "--checkpoint",
            str(checkpoint),
            "--keypoints",
            str(path),
            "--out",
            str(tmp_path / "out"),
            "--resolution",
            "24",
            "--format",
            "obj",
        ]
    )
    assert "wrote 2 mesh(es)" in capsys.readouterr().out
    right = trimesh.load(tmp_path / "out" / "hand_0000.obj", process=False)
    left = trimesh.load(tmp_path / "out" / "hand_0001.obj", process=False)
    assert right.vertices.shape == (layer.num_vertices, 3)
    assert np.allclose(left.vertices, right.vertices * [-1, 1, 1], atol=1e-5)
    assert right.volume > 0 and left.volume > 0  # both outward


def test_read_keypoints_formats_and_errors(tmp_path):
    kp = np.random.default_rng(0).normal(size=(3, 21, 3))
    np.save(tmp_path / "k.npy", kp)
    assert read_keypoints(tmp_path / "k.npy")["keypoints"].shape == (3, 21, 3)
    np.savez(tmp_path / "k.npz", keypoints=kp[0], is_left=True)
    out = read_keypoints(tmp_path / "k.npz")
    assert out["keypoints"].shape == (1, 21, 3) and out["is_left"].tolist() == [True]
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ValueError, match="bad.json"):
        read_keypoints(tmp_path / "bad.json")
    (tmp_path / "short.json").write_text(json.dumps(kp[0, :20].tolist()))
    with pytest.raises(ValueError, match=r"short.json.*\(20, 3\)"):
        read_keypoints(tmp_path / "short.json")
    with pytest.raises(FileNotFoundError, match="missing.json"):
        read_keypoints(tmp_path / "missing.json")


def _infer_args(checkpoint, keypoints, out, *extra) -> list[str]:
    return [
        "--checkpoint",
        str(checkpoint),
        "--keypoints",
        str(keypoints),
        "--out",
        str(out),
        "--resolution",
        "24",
        *extra,
    ]


def test_infer_texture_writes_textured_meshes(checkpoint, tmp_path, capsys):
    from phrit.layer.texture import checkerboard, write_png

    kp = HandModel.from_checkpoint(checkpoint, resolution=24).rest_keypoints.numpy()
    path = tmp_path / "hands.json"
    path.write_text(
        json.dumps(
            {"keypoints": [kp.tolist(), (kp * [-1, 1, 1]).tolist()], "is_left": [False, True]}
        )
    )
    write_png(tmp_path / "tex.png", checkerboard(32, 4))
    for fmt in ("obj", "glb"):
        out = tmp_path / fmt
        infer_main(
            _infer_args(
                checkpoint, path, out, "--format", fmt, "--texture", str(tmp_path / "tex.png")
            )
        )
        assert "wrote 2 mesh(es)" in capsys.readouterr().out
        for i in range(2):
            mesh = trimesh.load(out / f"hand_{i:04d}.{fmt}", force="mesh", process=False)
            assert isinstance(mesh.visual, trimesh.visual.TextureVisuals)
            assert mesh.visual.uv.shape == (len(mesh.vertices), 2)
            assert mesh.volume > 0  # the left one too: outward
    written = json.loads((tmp_path / "obj" / ".phrit-infer.json").read_text())["written"]
    assert sorted(written) == sorted(
        f"hand_000{i}.{e}" for i in range(2) for e in ("obj", "mtl", "png")
    )
    # a plain rerun removes the textured run's material and image files too
    infer_main(_infer_args(checkpoint, path, tmp_path / "obj", "--format", "obj"))
    assert {p.name for p in (tmp_path / "obj").glob("hand_*")} == {"hand_0000.obj", "hand_0001.obj"}


@pytest.mark.parametrize("case", ["missing", "corrupt", "ply"])
def test_infer_texture_errors_are_one_line(checkpoint, tmp_path, capsys, case):
    """A missing or corrupt image, or a format without UVs: one line, exit 2, no mesh."""
    np.save(
        tmp_path / "k.npy",
        HandModel.from_checkpoint(checkpoint, resolution=24).rest_keypoints.numpy(),
    )
    tex = tmp_path / "tex.png"
    if case == "corrupt":
        tex.write_bytes(b"garbage")
    if case == "ply":
        from phrit.layer.texture import checkerboard, write_png

        write_png(tex, checkerboard(16, 4))
    fmt = "ply" if case == "ply" else "glb"
    with pytest.raises(SystemExit) as exc:
        infer_main(
            _infer_args(
                checkpoint,
                tmp_path / "k.npy",
                tmp_path / "out",
                "--format",
                fmt,
                "--texture",
                str(tex),
            )
        )
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    expected = {
        "missing": "texture image not found: .*tex.png",
        "corrupt": r"texture .*tex\.png: not a readable image",
        "ply": "--texture: textured meshes are written as obj or glb, not ply",
    }[case]
    assert re.search(expected, err), err
    assert not list(tmp_path.glob("out/hand_*"))


def test_infer_texture_from_a_coloured_registered_mesh(checkpoint, tmp_path, capsys):
    """--texture with a mesh in the template's topology: ply meshes with its colours carried
    over (one colour for all: every output vertex gets it), no material files."""
    layer = HandModel.from_checkpoint(checkpoint, resolution=24)
    net = layer.network
    tv, tf = net.template_vertices.numpy(), net.template_faces.numpy()
    colour = np.array([180, 120, 90, 255], np.uint8)
    reg = tmp_path / "registered.obj"
    trimesh.Trimesh(tv, tf, vertex_colors=np.tile(colour, (len(tv), 1)), process=False).export(reg)
    np.save(tmp_path / "k.npy", layer.rest_keypoints.numpy())
    out = tmp_path / "out"
    infer_main(
        _infer_args(checkpoint, tmp_path / "k.npy", out, "--format", "ply", "--texture", str(reg))
    )
    assert "wrote 1 mesh(es)" in capsys.readouterr().out
    mesh = trimesh.load(out / "hand_0000.ply", process=False)
    assert len(mesh.vertices) == layer.num_vertices
    np.testing.assert_array_equal(
        np.asarray(mesh.visual.vertex_colors)[:, :3], np.tile(colour[:3], (len(mesh.vertices), 1))
    )
    assert json.loads((out / ".phrit-infer.json").read_text())["written"] == ["hand_0000.ply"]
