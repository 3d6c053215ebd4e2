"""The user-facing layer from a checkpoint, the `phrit-infer` command, the ablation table."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
import yaml

from phrit.ablation_table import main as ablation_main
from phrit.infer import main as infer_main
from phrit.infer import read_keypoints
from phrit.mesh import cluster_decimate
from phrit.model import HandModel
from tests.helpers import CONF_DIR

CONF = Path(CONF_DIR)


@pytest.fixture(scope="module")
def checkpoint(trained_run) -> Path:
    return Path(trained_run["log_dir"]) / "checkpoints" / "last.ckpt"


def test_from_checkpoint_caches_the_canonical_mesh(checkpoint):
    layer = HandModel.from_checkpoint(checkpoint, resolution=24)
    cache = checkpoint.with_name("last.canonical-r24.npz")
    assert cache.is_file()
    again = HandModel.from_checkpoint(checkpoint, resolution=24)
    assert torch.equal(layer.canonical_vertices, again.canonical_vertices)
    kp = layer.network.canonical_keypoints[None]
    assert torch.allclose(layer(kp).vertices, again(kp).vertices)


def test_from_checkpoint_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.ckpt"):
        HandModel.from_checkpoint(tmp_path / "nope.ckpt")
    bogus = tmp_path / "bogus.ckpt"
    torch.save({"state_dict": {}}, bogus)
    with pytest.raises(ValueError, match="bogus.ckpt"):
        HandModel.from_checkpoint(bogus)


def test_infer_command_writes_meshes(checkpoint, tmp_path, capsys):
    layer = HandModel.from_checkpoint(checkpoint, resolution=24)
    kp = layer.network.canonical_keypoints.numpy()
    path = tmp_path / "hands.json"
    path.write_text(json.dumps({"keypoints": [kp.tolist(), (kp * [-1, 1, 1]).tolist()],
                                "is_left": [False, True]}))  # fmt: skip
    infer_main(["--checkpoint", str(checkpoint), "--keypoints", str(path), "--out",
                str(tmp_path / "out"), "--resolution", "24", "--format", "obj"])  # fmt: skip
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


def test_ablation_table_from_run_folders(tmp_path):
    def summary(v):
        block = {k: v for k in ("v2v_recon_to_scan_mm", "v2s_recon_to_scan_mm",
                                "v2v_scan_to_recon_mm", "v2s_scan_to_recon_mm")}  # fmt: skip
        return {s: {"num_scans": 2, "phrit": block, "lbs": {k: 9.0 for k in block}}
                for s in ("train", "test")}  # fmt: skip

    # the runs' saved configs carry the label of their conf/ablation/*.yaml; rows follow the
    # sweep's job numbers (10 after 2), not the folder names' order
    for i, (tag, v) in ((10, ("full", 1.0)), (2, ("no_skip", 2.0))):
        run = tmp_path / f"{i}_{tag}"
        run.mkdir()
        label = yaml.safe_load((CONF / "ablation" / f"{tag}.yaml").read_text())["label"]
        (run / "config.yaml").write_text(yaml.safe_dump({"tag": tag, "label": label}))
        (run / "test_metrics.json").write_text(json.dumps({"summary": summary(v)}))
    ablation_main([str(tmp_path)])
    lines = (tmp_path / "ablation.md").read_text().splitlines()
    assert lines[2].startswith("| w/o D.S.C. | 2.000 |")
    assert lines[3].startswith("| PHRIT (full) | 1.000 | 1.000 | 1.000 | 1.000 |")
    assert lines[4].startswith("| LBS (fitted MANO-format model) | 9.000 |")


def test_cluster_decimate_bounds_faces_and_keeps_the_shape():
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=0.1)  # 20480 faces
    v, f = cluster_decimate(sphere.vertices, sphere.faces, max_faces=3000)
    assert 0 < len(f) <= 3000
    r = np.linalg.norm(v, axis=1)
    assert np.abs(r - 0.1).max() < 0.01
    same_v, same_f = cluster_decimate(sphere.vertices, sphere.faces, max_faces=10**6)
    assert len(same_f) == len(sphere.faces)
