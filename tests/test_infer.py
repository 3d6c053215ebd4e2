"""The `phrit-infer` command and its keypoints reader (phrit.infer)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from phrit.infer import main as infer_main
from phrit.infer import read_keypoints
from phrit.model import HandModel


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
