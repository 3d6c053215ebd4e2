"""The skeleton-driven benchmark's data: YT3D-layout annotations as right hands with their
ground truth, keypoints and bone transformations."""

from __future__ import annotations

import json
import shutil
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from phrit.data.yt3d import YT3DSkeletonDataset
from phrit.formats.mano_model import load_mano_model
from phrit.formats.yt3d import read_yt3d, write_yt3d
from phrit.layer.mesh import signed_volume
from phrit.layer.skeleton import bone_lengths
from phrit.mano import registration_keypoints


@pytest.fixture(scope="module")
def model_path(tiny_world):
    return tiny_world / "mano" / "MANO_RIGHT.pkl"


@pytest.fixture(scope="module")
def dataset(tiny_world, model_path):
    return YT3DSkeletonDataset(tiny_world / "yt3d", "test", model_path)


def test_left_hands_come_back_as_right_hands(tiny_world, dataset):
    raw = read_yt3d(tiny_world / "yt3d" / "test.json")
    assert raw.is_left.any() and (~raw.is_left).any()
    model = load_mano_model(tiny_world / "mano" / "MANO_RIGHT.pkl")
    for i in range(len(dataset)):
        s = dataset[i]
        gv, gf = s["gt_vertices"], s["gt_faces"]
        assert signed_volume(gv, gf) > 0  # outward after mirroring + reversing the winding
        right = raw.vertices[i] * (np.array([-1.0, 1, 1]) if raw.is_left[i] else 1.0)
        kp = registration_keypoints(right, None, model.J_regressor, model.tip_vertex_ids)
        np.testing.assert_allclose(s["keypoints"].numpy(), kp, atol=1e-6)
        assert s["is_left"] == bool(raw.is_left[i])


def test_bone_transformations_reproduce_the_annotation(dataset):
    assert dataset.fit_error_m.max() < 1e-4  # the json holds MANO-format fits: near exact
    s = dataset[0]
    np.testing.assert_allclose(
        s["joint_frames"][0, :3, 3].numpy(), s["keypoints"][0].numpy(), atol=1e-4
    )
    rot = s["joint_frames"][:, :3, :3].double()
    assert torch.allclose(
        rot @ rot.transpose(-1, -2), torch.eye(3).double().expand_as(rot), atol=1e-5
    )


def test_ground_truth_is_the_true_mesh_when_the_root_has_it(
    tiny_world, dataset, model_path, tmp_path
):
    s = dataset[0]
    assert s["gt_vertices"].shape[0] > s["lbs_vertices"].shape[0]  # the refined true hand
    root = tmp_path / "yt3d"
    root.mkdir()
    shutil.copy(tiny_world / "yt3d" / "test.json", root / "test.json")
    bare = YT3DSkeletonDataset(root, "test", model_path)
    v, f = bare.ground_truth(0)
    np.testing.assert_allclose(v, bare._verts[0])
    assert f.shape[0] == load_mano_model(model_path).f.shape[0]  # closed template: no caps


def test_truth_keypoints_and_pixel_units(tiny_world, model_path, tmp_path):
    truth = YT3DSkeletonDataset(tiny_world / "yt3d", "test", model_path, keypoints="truth")
    table = json.loads((tiny_world / "yt3d" / "truth" / "test_keypoints.json").read_text())
    first = np.asarray(table[f"{int(truth.annotation_ids[0]):06d}"])
    sign = np.array([-1.0, 1, 1]) if truth.is_left[0] else 1.0
    np.testing.assert_allclose(truth.keypoints[0], first * sign, atol=1e-6)

    data = read_yt3d(tiny_world / "yt3d" / "test.json")
    data.vertices = data.vertices * 2500.0 + 300.0  # a pixel-scale copy
    data.unit = "px"
    root = tmp_path / "px"
    write_yt3d(root / "test.json", data)
    px = YT3DSkeletonDataset(root, "test", model_path)
    model = load_mano_model(model_path)
    tmpl = registration_keypoints(model.v_template, None, model.J_regressor, model.tip_vertex_ids)
    ref = bone_lengths(torch.as_tensor(tmpl)).mean()
    got = bone_lengths(torch.as_tensor(px.keypoints).double()).mean(1)
    torch.testing.assert_close(got, ref.expand_as(got), atol=1e-6, rtol=0)
    np.testing.assert_allclose(px.keypoints[:, 0], 0.0, atol=1e-6)  # wrist at the origin


def test_bad_inputs_are_named(tiny_world, model_path, tmp_path):
    with pytest.raises(FileNotFoundError, match="val.json"):
        YT3DSkeletonDataset(tiny_world / "yt3d", "val", model_path)
    bad = tmp_path / "test.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="test.json"):
        YT3DSkeletonDataset(tmp_path, "test", model_path)
    with pytest.raises(ValueError, match="keypoints must be one of"):
        YT3DSkeletonDataset(tiny_world / "yt3d", "test", model_path, keypoints="openpose")
    with pytest.raises(FileNotFoundError, match="test_keypoints.json"):
        root = tmp_path / "nokp"
        root.mkdir()
        shutil.copy(tiny_world / "yt3d" / "test.json", root / "test.json")
        YT3DSkeletonDataset(root, "test", model_path, keypoints="truth")


def test_yt3d_truth_keypoints_refuse_booleans(tmp_path):
    kp = np.random.default_rng(0).normal(size=(21, 3)) * 0.05
    table = {"000010": kp.tolist(), "000011": kp.tolist()}
    table["000011"][4][1] = True
    (tmp_path / "truth").mkdir()
    (tmp_path / "truth" / "test_keypoints.json").write_text(json.dumps(table))
    view = SimpleNamespace(root=tmp_path, split="test", annotation_ids=np.array([10, 11]))
    with pytest.raises(
        ValueError,
        match=r"test_keypoints\.json: annotation 000011\[4\]\[1\]: expected a number, got true",
    ):
        YT3DSkeletonDataset._truth_keypoints(view, np.ones(2))
    table["000011"][4][1] = 0.01
    (tmp_path / "truth" / "test_keypoints.json").write_text(json.dumps(table))
    out = YT3DSkeletonDataset._truth_keypoints(view, np.array([1.0, -1.0]))
    assert out.shape == (2, 21, 3)
