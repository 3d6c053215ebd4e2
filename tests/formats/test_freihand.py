"""FreiHAND JSON layout: round trips, image-path mapping, optional files, corrupt input."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from phrit.formats.freihand import VERSIONS, read_freihand, write_freihand

N, NV = 3, 6


def _arrays(seed=0):
    rng = np.random.default_rng(seed)
    K = np.tile(np.array([[480.0, 0, 112], [0, 480, 112], [0, 0, 1]]), (N, 1, 1))
    K[:, 0, 0] += rng.random(N)
    return {
        "K": K,
        "scale": 0.03 + rng.random(N) * 0.01,
        "xyz": rng.normal(size=(N, 21, 3)) * 0.05 + [0, 0, 0.6],
        "verts": rng.normal(size=(N, NV, 3)) * 0.05 + [0, 0, 0.6],
        "mano": rng.normal(size=(N, 61)),
    }


def test_training_round_trip_and_real_nesting(tmp_path):
    a = _arrays()
    write_freihand(tmp_path, "training", **a)
    raw = json.loads((tmp_path / "training_mano.json").read_text())
    assert np.shape(raw) == (N, 1, 61)  # [[61 values]] per sample, as in the release
    data = read_freihand(tmp_path, "training")
    assert len(data) == N
    for key in a:
        np.testing.assert_array_equal(getattr(data, key), a[key], err_msg=key)
    np.testing.assert_array_equal(data.pose, a["mano"][:, :48])
    np.testing.assert_array_equal(data.shape, a["mano"][:, 48:58])
    np.testing.assert_array_equal(data.trans, a["mano"][:, 58:])


def test_reads_hand_written_release_files(tmp_path):
    a = _arrays(1)
    for key in ("K", "xyz", "scale"):
        (tmp_path / f"training_{key}.json").write_text(json.dumps(a[key].tolist()))
    (tmp_path / "training_mano.json").write_text(json.dumps(a["mano"][:, None].tolist()))
    data = read_freihand(tmp_path, "training")
    assert data.verts is None  # verts are optional
    np.testing.assert_array_equal(data.mano, a["mano"])


def test_image_path_versions(tmp_path):
    a = _arrays()
    data = write_freihand(tmp_path, "training", **a)
    assert data.image_path(1).name == "00000001.jpg"
    assert [data.image_path(2, v).name for v in VERSIONS] == [
        f"{2 + N * k:08d}.jpg" for k in range(4)
    ]
    assert data.image_path(0).parent == tmp_path / "training" / "rgb"
    assert data.mask_path(2) == tmp_path / "training" / "mask" / "00000002.jpg"
    with pytest.raises(ValueError, match=r"index: 3 outside \[0, 3\)"):
        data.image_path(3)


def test_evaluation_split_without_annotations_and_images(tmp_path):
    a = _arrays()
    imgs = np.zeros((N, 8, 8, 3), np.uint8) + np.arange(N, dtype=np.uint8)[:, None, None, None] * 80
    data = write_freihand(tmp_path, "evaluation", K=a["K"], scale=a["scale"], images=imgs)
    back = read_freihand(tmp_path, "evaluation", check_images=True)
    assert back.xyz is None and back.verts is None and back.mano is None and back.pose is None
    np.testing.assert_array_equal(back.K, a["K"])
    img = np.asarray(Image.open(data.image_path(2)))
    assert img.shape == (8, 8, 3) and abs(int(img.mean()) - 160) <= 2
    with pytest.raises(ValueError, match="only the 'gs' version"):
        back.image_path(0, "hom")
    data.image_path(1).unlink()
    with pytest.raises(FileNotFoundError, match=r"image of sample 1 not found.*00000001\.jpg"):
        read_freihand(tmp_path, "evaluation", check_images=True)


def test_missing_required_file(tmp_path):
    a = _arrays()
    write_freihand(tmp_path, "training", **a)
    (tmp_path / "training_K.json").unlink()
    with pytest.raises(FileNotFoundError, match=r"training_K\.json"):
        read_freihand(tmp_path, "training")


_CORRUPT = [
    (
        "xyz",
        lambda x: x[1].pop(),
        r"training_xyz\.json: sample 1: expected shape \(21, 3\), got \(20, 3\)",
    ),
    (
        "verts",
        lambda x: x[2].pop(),
        r"training_verts\.json: sample 2: expected shape \(6, 3\), got \(5, 3\)",
    ),
    ("mano", lambda x: x[0][0].pop(), r"training_mano\.json: sample 0: expected shape \(1, 61\)"),
    ("scale", lambda x: x.pop(), r"training_scale\.json: 2 samples, but training_K\.json has 3"),
    (
        "K",
        lambda x: x[1][2].__setitem__(2, 2.0),
        r"training_K\.json: sample 1: K last row must be \(0, 0, 1\)",
    ),
    (
        "scale",
        lambda x: x.__setitem__(0, -1.0),
        r"training_scale\.json: sample 0: scale must be positive",
    ),
    ("xyz", lambda x: x[0][0].__setitem__(0, None), r"training_xyz\.json: sample 0"),
]


@pytest.mark.parametrize(("key", "mutate", "pattern"), _CORRUPT)
def test_corrupt_files_are_named(tmp_path, key, mutate, pattern):
    write_freihand(tmp_path, "training", **_arrays())
    path = tmp_path / f"training_{key}.json"
    items = json.loads(path.read_text())
    mutate(items)
    path.write_text(json.dumps(items))
    with pytest.raises(ValueError, match=pattern):
        read_freihand(tmp_path, "training")


def test_writer_checks(tmp_path):
    a = _arrays()
    with pytest.raises(ValueError, match="the training split needs xyz and mano"):
        write_freihand(tmp_path, "training", K=a["K"], scale=a["scale"])
    with pytest.raises(ValueError, match=r"xyz: expected shape \(3, 21, 3\)"):
        write_freihand(tmp_path, "training", **{**a, "xyz": a["xyz"][:, :20]})
    with pytest.raises(ValueError, match="split: expected one of"):
        read_freihand(tmp_path, "validation")


# --- numbers are read strictly (no true for 1, no "0.5" for 0.5) --------------------------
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


def test_handedness_file_round_trip_and_absent_means_right(tmp_path):
    a = _arrays()
    write_freihand(tmp_path / "right", "training", **a)
    assert not (tmp_path / "right" / "training_is_left.json").exists()  # as real FreiHAND
    np.testing.assert_array_equal(read_freihand(tmp_path / "right").is_left, [False] * N)
    left = np.array([False, True, True])
    written = write_freihand(tmp_path / "mixed", "training", **a, is_left=left)
    np.testing.assert_array_equal(written.is_left, left)
    raw = json.loads((tmp_path / "mixed" / "training_is_left.json").read_text())
    assert raw == [False, True, True]
    data = read_freihand(tmp_path / "mixed")
    np.testing.assert_array_equal(data.is_left, left)
    for key in a:  # the standard files are the same with or without it
        a_file = (tmp_path / "mixed" / f"training_{key}.json").read_bytes()
        assert a_file == (tmp_path / "right" / f"training_{key}.json").read_bytes(), key


@pytest.mark.parametrize(
    "content, pattern",
    [
        ([False, 1, True], "sample 1: expected true or false, got 1"),
        ([False, True], "2 samples, but the split's K file has 3"),
        ({"is_left": [True]}, "expected a list of booleans"),
    ],
)
def test_corrupt_handedness_file_is_named(tmp_path, content, pattern):
    write_freihand(tmp_path, "training", **_arrays())
    (tmp_path / "training_is_left.json").write_text(json.dumps(content))
    with pytest.raises(ValueError, match=f"training_is_left.json: {pattern}"):
        read_freihand(tmp_path, "training")


def test_writer_rejects_bad_handedness(tmp_path):
    with pytest.raises(ValueError, match=r"is_left must be \(3,\) bool"):
        write_freihand(tmp_path, "training", **_arrays(), is_left=np.array([0, 1, 0]))
