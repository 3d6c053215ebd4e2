"""YT3D JSON: real-layout files, round trips, and every corrupt-input check."""

from __future__ import annotations

import json

import numpy as np
import pytest

from phrit.formats.yt3d import YT3DSet, read_yt3d, write_yt3d

V = 5


def _doc() -> dict:
    rng = np.random.default_rng(0)
    return {
        "images": [
            {"name": "youtube/abc/video/frames/10.png", "width": 640, "height": 360, "id": 7},
            {"name": "youtube/abc/video/frames/11.png", "width": 640, "height": 480, "id": 3},
        ],
        "annotations": [
            {
                "vertices": (rng.random((V, 3)) * 300).tolist(),
                "is_left": left,
                "image_id": im,
                "id": aid,
            }
            for left, im, aid in ((0, 7, 100), (1, 7, 101), (0, 3, 5))
        ],
    }


def _write(tmp_path, doc, name="youtube_val.json"):
    path = tmp_path / name
    path.write_text(json.dumps(doc))
    return path


def test_reads_the_real_layout(tmp_path):
    doc = _doc()
    data = read_yt3d(_write(tmp_path, doc))
    assert len(data) == 3 and data.num_vertices == V and data.unit == "px"
    np.testing.assert_array_equal(data.vertices[1], doc["annotations"][1]["vertices"])
    np.testing.assert_array_equal(data.is_left, [False, True, False])
    np.testing.assert_array_equal(data.annotation_ids, [100, 101, 5])
    assert data.image_name(2) == "youtube/abc/video/frames/11.png"
    assert data.image_size(0) == (640, 360) and data.image_size(2) == (640, 480)
    np.testing.assert_array_equal(data.image_index, [0, 0, 1])  # two hands in image 7


def test_write_read_round_trip_exact(tmp_path):
    data = read_yt3d(_write(tmp_path, _doc()))
    back = read_yt3d(write_yt3d(tmp_path / "out" / "youtube_test.json", data))
    for key in (
        "vertices",
        "is_left",
        "image_ids",
        "annotation_ids",
        "image_table_ids",
        "image_widths",
        "image_heights",
    ):
        np.testing.assert_array_equal(getattr(back, key), getattr(data, key), err_msg=key)
    assert back.image_names == data.image_names
    raw = json.loads((tmp_path / "out" / "youtube_test.json").read_text())
    assert raw["annotations"][1]["is_left"] == 1  # 0/1 as in the real files
    assert set(raw["images"][0]) == {"name", "width", "height", "id"}
    assert set(raw) == {"images", "annotations"}  # no extension key for pixel data


def test_metric_unit_extension_round_trips(tmp_path):
    data = read_yt3d(_write(tmp_path, _doc()))
    data.unit = "m"
    data.vertices = data.vertices / 1000
    path = write_yt3d(tmp_path / "metric.json", data)
    assert json.loads(path.read_text())["unit"] == "m"
    back = read_yt3d(path)
    assert back.unit == "m"
    np.testing.assert_array_equal(back.vertices, data.vertices)
    doc = _doc()
    doc["unit"] = "furlong"
    with pytest.raises(ValueError, match=r"youtube_val\.json: unit must be one of"):
        read_yt3d(_write(tmp_path, doc))


def test_constructed_set_is_checked():
    with pytest.raises(ValueError, match="refers to image_id 9"):
        YT3DSet(np.zeros((1, V, 3)), [False], [9], [0], [1], ["a.png"], [10], [10])


@pytest.mark.parametrize(
    ("mutate", "pattern"),
    [
        (
            lambda d: d["annotations"][1].pop("is_left"),
            r"youtube_val\.json: annotations\[1\] \(id 101\): missing key 'is_left'",
        ),
        (
            lambda d: d["annotations"][2]["vertices"].pop(),
            r"annotations\[2\] \(id 5\): 'vertices': expected shape \(5, 3\), got \(4, 3\)",
        ),
        (
            lambda d: d["annotations"][0].update(image_id=42),
            r"annotations\[0\] \(id 100\): image_id 42 is not in 'images'",
        ),
        (
            lambda d: d["annotations"][2].update(id=100),
            r"annotations\[2\] \(id 100\): duplicate id \(also annotations\[0\]\)",
        ),
        (lambda d: d["images"][1].update(id=7), r"images\[1\]: duplicate id 7"),
        (lambda d: d["images"][0].pop("height"), r"images\[0\]: missing key 'height'"),
        (
            lambda d: d["images"][0].update(width=-3),
            r"images\[0\]: width / height must be positive",
        ),
        (
            lambda d: d["annotations"][1].update(is_left=2),
            r"annotations\[1\].*'is_left' must be 0/1",
        ),
        (lambda d: d.pop("images"), r"youtube_val\.json: missing key 'images'"),
    ],
)
def test_corrupt_files_are_named(tmp_path, mutate, pattern):
    doc = _doc()
    mutate(doc)
    with pytest.raises(ValueError, match=pattern):
        read_yt3d(_write(tmp_path, doc))


def test_non_finite_vertices_invalid_json_and_missing_file(tmp_path):
    doc = _doc()
    text = json.dumps(doc).replace(str(doc["annotations"][1]["vertices"][0][0]), "NaN", 1)
    (tmp_path / "nan.json").write_text(text)
    with pytest.raises(
        ValueError, match=r"nan\.json: annotations\[1\] \(id 101\): 'vertices' has NaN"
    ):
        read_yt3d(tmp_path / "nan.json")
    (tmp_path / "broken.json").write_text('{"images": [')
    with pytest.raises(ValueError, match=r"broken\.json: invalid JSON"):
        read_yt3d(tmp_path / "broken.json")
    with pytest.raises(FileNotFoundError, match="youtube_train.json"):
        read_yt3d(tmp_path / "youtube_train.json")


# --- numbers and flags are read strictly (no true for 1, no "0.5" for 0.5) -----------------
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
