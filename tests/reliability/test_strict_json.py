"""JSON inputs are read strictly: ``true`` is not 1.0, ``"0.5"`` is not a number."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from phrit.data.yt3d import YT3DSkeletonDataset
from phrit.formats._checks import check_json_leaves, json_array, load_json
from phrit.formats.freihand import read_freihand, write_freihand
from phrit.formats.yt3d import read_yt3d


# --- the helpers --------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("value", "where", "what"),
    [
        ([[0.1, 0.2], [0.3, True]], r"\[1\]\[1\]", "true"),
        ([[0.1, 0.2], [0.3, False]], r"\[1\]\[1\]", "false"),
        ([[0.1, "0.2"], [0.3, 0.4]], r"\[0\]\[1\]", "the string '0.2'"),
        ([0.1, None, 0.3], r"\[1\]", "null"),
        ([[0.1, 0.2], [0.3, {}]], r"\[1\]\[1\]", "an object"),
        ([True, True], r"\[0\]", "true"),  # all booleans: a bool array, not numbers
        (True, "", "true"),
        ("1.5", "", "the string '1.5'"),
    ],
)
def test_non_numbers_are_named(value, where, what):
    with pytest.raises(ValueError, match=rf"^f\.json: x{where}: expected a number, got {what}"):
        json_array(value, "f.json: x")


def test_numbers_pass_and_flags_are_strict():
    np.testing.assert_array_equal(json_array([[1, 2.5], [3, 4]], "w"), [[1.0, 2.5], [3.0, 4.0]])
    np.testing.assert_array_equal(json_array([True, 0, 1], "w", kind="bool"), [True, False, True])
    for bad in (["false"], [0.5], [None]):
        with pytest.raises(ValueError, match=r"w\[0\]: expected a boolean"):
            json_array(bad, "w", kind="bool")
    check_json_leaves([], "w")
    with pytest.raises(ValueError, match="not a regular"):  # structure is as_array's job
        json_array([1, [2]], "w")


def test_very_deep_json_is_a_value_error(tmp_path):
    path = tmp_path / "deep.json"
    path.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(ValueError, match=r"deep\.json: invalid JSON \(nested too deeply\)"):
        load_json(path)


# --- FreiHAND ------------------------------------------------------------------------------
def _freihand(root):
    rng = np.random.default_rng(0)
    n = 3
    K = np.repeat(np.array([[[500.0, 0, 112], [0, 500.0, 112], [0, 0, 1]]]), n, 0)
    write_freihand(
        root,
        "training",
        K=K,
        scale=np.full(n, 0.03),
        xyz=rng.normal(size=(n, 21, 3)) * 0.05 + [0, 0, 0.5],
        mano=rng.normal(size=(n, 61)) * 0.1,
    )
    return root


def _edit(path, fn):
    doc = json.loads(path.read_text())
    fn(doc)
    path.write_text(json.dumps(doc))


@pytest.mark.parametrize(
    ("key", "sample", "edit", "what"),
    [
        ("xyz", 2, lambda d: d[2][20].__setitem__(1, True), "true"),
        ("xyz", 1, lambda d: d[1][0].__setitem__(0, "0.01"), "the string '0.01'"),
        ("K", 1, lambda d: d[1][0].__setitem__(0, "500"), "the string '500'"),
        ("mano", 2, lambda d: d[2][0].__setitem__(5, False), "false"),
        ("scale", 1, lambda d: d.__setitem__(1, True), "true"),
    ],
)
def test_freihand_refuses_booleans_and_numeric_strings(tmp_path, key, sample, edit, what):
    root = _freihand(tmp_path)
    _edit(root / f"training_{key}.json", edit)
    with pytest.raises(
        ValueError,
        match=rf"training_{key}\.json: sample {sample}: value .*: expected a number, got {what}",
    ):
        read_freihand(root, "training")


def test_freihand_clean_files_still_read(tmp_path):
    root = _freihand(tmp_path)
    data = read_freihand(root, "training")
    assert data.xyz.shape == (3, 21, 3)
    for key in ("K", "scale", "xyz", "mano"):  # the files' own numbers, read independently
        raw = np.asarray(json.loads((root / f"training_{key}.json").read_text()), dtype=float)
        np.testing.assert_array_equal(getattr(data, key), raw.reshape(getattr(data, key).shape))


# --- YT3D ----------------------------------------------------------------------------------
def _yt3d_doc() -> dict:
    rng = np.random.default_rng(0)
    return {
        "images": [{"name": "a.png", "width": 640, "height": 480, "id": 1}],
        "annotations": [
            {
                "vertices": (rng.random((5, 3)) * 300).tolist(),
                "is_left": 0,
                "image_id": 1,
                "id": aid,
            }
            for aid in (10, 11)
        ],
    }


@pytest.mark.parametrize(("value", "what"), [(True, "true"), ("12.5", "the string '12.5'")])
def test_yt3d_vertices_refuse_booleans_and_numeric_strings(tmp_path, value, what):
    doc = _yt3d_doc()
    doc["annotations"][1]["vertices"][3][2] = value
    path = tmp_path / "youtube_val.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(
        ValueError,
        match=rf"youtube_val\.json: annotations\[1\] \(id 11\): 'vertices'\[3\]\[2\]: "
        rf"expected a number, got {what}",
    ):
        read_yt3d(path)


@pytest.mark.parametrize("flag", ["false", "true", "0", None, 0.5, 2])
def test_yt3d_is_left_must_be_a_flag(tmp_path, flag):
    doc = _yt3d_doc()
    doc["annotations"][0]["is_left"] = flag
    path = tmp_path / "youtube_val.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=r"annotations\[0\].*'is_left' must be 0/1 or a boolean"):
        read_yt3d(path)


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
