"""A world (or any MANO-layout folder with a manifest) with a file missing is an error, not a
smaller data set: the manifest lists every scan and registration the build wrote."""

from __future__ import annotations

import json
import shutil
import warnings

import numpy as np
import pytest

from phrit.formats.mano_scans import (
    MANIFEST_NAME,
    REGISTRATION_DIRS,
    SCAN_DIRS,
    list_mano_scans,
    registration_path,
    scan_path,
    write_manifest,
    write_registration,
    write_scan,
)
from tests.helpers import registration_fields


def _sample(root, split, subject, pose, with_reg=True, with_scan=True):
    rng = np.random.default_rng(subject * 100 + pose)
    if with_scan:
        pts = rng.normal(size=(20, 3)) * 0.05
        nrm = rng.normal(size=(20, 3))
        write_scan(scan_path(root, split, subject, pose), pts, nrm)
    if with_reg:
        write_registration(registration_path(root, split, subject, pose), registration_fields())


def _layout(root):
    for subject, pose in ((1, 1), (1, 2), (2, 1)):
        _sample(root, "train", subject, pose)
    _sample(root, "test", 3, 1)
    return root


def test_manifest_lists_what_was_written(tmp_path):
    root = _layout(tmp_path)
    path = write_manifest(root)
    assert path == root / MANIFEST_NAME
    doc = json.loads(path.read_text())
    assert doc["splits"]["train"][0] == {
        "scan": f"{SCAN_DIRS['train']}/01_01r.ply",
        "registration": f"{REGISTRATION_DIRS['train']}/01_01r.pkl",
    }
    assert [r.name for r in list_mano_scans(root, "train")] == ["01_01r", "01_02r", "02_01r"]
    assert [r.name for r in list_mano_scans(root, "test")] == ["03_01r"]


def test_deleted_scan_is_named(tmp_path):
    root = _layout(tmp_path)
    write_manifest(root)
    scan_path(root, "train", 1, 2).unlink()
    with pytest.raises(ValueError, match=r"manifest\.json lists scan .*01_02r\.ply.*missing"):
        list_mano_scans(root, "train")
    with pytest.raises(FileNotFoundError):  # also a FileNotFoundError
        list_mano_scans(root, "train")


def test_deleted_registration_is_named(tmp_path):
    root = _layout(tmp_path)
    write_manifest(root)
    registration_path(root, "test", 3, 1).unlink()
    with pytest.raises(ValueError, match=r"lists registration .*03_01r\.pkl.*missing"):
        list_mano_scans(root, "test")


def test_scan_not_in_the_manifest_is_named(tmp_path):
    root = _layout(tmp_path)
    write_manifest(root)
    _sample(root, "train", 9, 9)
    with pytest.raises(ValueError, match=r"09_09r\.ply is not in .*manifest\.json"):
        list_mano_scans(root, "train")


def test_orphan_registration_without_a_manifest_warns(tmp_path):
    root = _layout(tmp_path)
    scan_path(root, "train", 2, 1).unlink()
    with pytest.warns(UserWarning, match=r"02_01r\.pkl has no scan"):
        recs = list_mano_scans(root, "train")
    assert [r.name for r in recs] == ["01_01r", "01_02r"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        list_mano_scans(root, "test")  # nothing orphaned there


@pytest.mark.parametrize(
    "doc",
    [
        "not json",
        json.dumps([1, 2]),
        json.dumps({"format": "something else", "splits": {}}),
        json.dumps({"format": "phrit-mano-scans", "version": 1, "splits": {"train": "x"}}),
        json.dumps(
            {
                "format": "phrit-mano-scans",
                "version": 1,
                "splits": {"train": [{"scan": "../../etc/passwd", "registration": "a"}]},
            }
        ),
    ],
)
def test_malformed_manifest_is_named(tmp_path, doc):
    root = _layout(tmp_path)
    (root / MANIFEST_NAME).write_text(doc)
    with pytest.raises(ValueError, match=r"manifest\.json"):
        list_mano_scans(root, "train")


def test_world_with_a_scan_deleted_does_not_train_on_the_rest(tiny_world, tmp_path):
    scans = tmp_path / "scans"
    shutil.copytree(tiny_world / "scans", scans)
    assert (scans / MANIFEST_NAME).is_file()
    names = [r.name for r in list_mano_scans(scans, "train")]
    victim = scans / SCAN_DIRS["train"] / f"{names[-1]}.ply"
    victim.unlink()
    with pytest.raises(ValueError, match=rf"lists scan .*{names[-1]}\.ply.*missing"):
        list_mano_scans(scans, "train")
