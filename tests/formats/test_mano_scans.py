"""MANO scans + registrations layout: listing, registration round trips, corrupt input."""

from __future__ import annotations

import pickle
import sys
import types

import numpy as np
import pytest

from phrit.formats.mano_scans import (
    REGISTRATION_DIRS,
    SCAN_DIRS,
    Registration,
    list_mano_scans,
    read_registration,
    read_scan,
    registration_path,
    scan_path,
    write_registration,
    write_scan,
)
from phrit.formats.ply import write_ply


def _reg(seed: int, nv: int = 30) -> Registration:
    rng = np.random.default_rng(seed)
    return Registration(
        v=rng.normal(size=(nv, 3)) * 0.05,
        pose=rng.normal(size=48) * 0.2,
        betas=rng.normal(size=10),
        trans=rng.normal(size=3) * 0.1,
        J_transformed=rng.normal(size=(16, 3)) * 0.05,
        ncomps=0,
        model_name="MANO_RIGHT.pkl",
    )


def _sample(root, split, subject, pose, seed, with_reg=True):
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(40, 3)) * 0.05
    nrm = rng.normal(size=(40, 3))
    write_scan(
        scan_path(root, split, subject, pose), pts, nrm / np.linalg.norm(nrm, axis=1)[:, None]
    )
    if with_reg:
        write_registration(registration_path(root, split, subject, pose), _reg(seed))


def test_layout_folder_names_mirror_the_archives(tmp_path):
    assert scan_path(tmp_path, "train", 1, 2) == tmp_path / "handsOnly_SCANS" / "01_02r.ply"
    assert registration_path(tmp_path, "train", 31, 7).relative_to(tmp_path).as_posix() == (
        "handsOnly_REGISTRATIONS_r_lm___POSES/31_07r.pkl"
    )
    assert SCAN_DIRS["test"] == "handsOnly_testDataset_SCANS"
    assert REGISTRATION_DIRS["test"] == "handsOnly_testDataset_REGISTRATIONS"


def test_list_sorted_and_round_trip(tmp_path):
    for seed, (subject, pose) in enumerate([(3, 1), (1, 12), (1, 2), (10, 1)]):
        _sample(tmp_path, "train", subject, pose, seed)
    _sample(tmp_path, "test", 40, 5, 9)
    (tmp_path / SCAN_DIRS["train"] / "README.txt").write_text("not a scan")
    recs = list_mano_scans(tmp_path, "train")
    assert [(r.subject, r.pose, r.side) for r in recs] == [
        (1, 2, "r"),
        (1, 12, "r"),
        (3, 1, "r"),
        (10, 1, "r"),
    ]
    assert recs[0].name == "01_02r"
    assert recs[0].registration_path == registration_path(tmp_path, "train", 1, 2)
    reg = read_registration(recs[0].registration_path)
    ref = _reg(2)
    for key in ("v", "pose", "betas", "trans", "J_transformed"):
        np.testing.assert_array_equal(reg[key], ref[key])
    assert reg.ncomps == 0 and reg.model_name == "MANO_RIGHT.pkl"
    assert set(reg) == {"v", "pose", "betas", "trans", "J_transformed", "ncomps", "model_name"}
    scan = read_scan(recs[0].scan_path)
    assert scan.faces is None and scan.normals.shape == (40, 3)
    test = list_mano_scans(tmp_path, "test")
    assert [(r.subject, r.pose) for r in test] == [(40, 5)]


def test_registration_pickle_is_plain_and_holds_the_real_keys(tmp_path):
    path = write_registration(tmp_path / "01_01r.pkl", _reg(0))
    with open(path, "rb") as fh:
        raw = pickle.load(fh, encoding="latin1")
    assert set(raw) == {"ncomps", "pose", "betas", "trans", "model_name", "v", "J_transformed"}
    assert raw["pose"].shape == (48,) and raw["J_transformed"].shape == (16, 3)


def test_registration_with_chumpy_arrays(tmp_path, monkeypatch):
    ref = _reg(4)
    with monkeypatch.context() as m:
        mod = types.ModuleType("chumpy.ch")

        class Ch:  # pickles like chumpy.ch.Ch: its __dict__, array in 'x'
            def __init__(self, x):
                self.x, self._dirty_vars, self._itr = np.asarray(x), set(), None

        Ch.__module__, Ch.__qualname__ = "chumpy.ch", "Ch"
        mod.Ch = Ch
        m.setitem(sys.modules, "chumpy", types.ModuleType("chumpy"))
        m.setitem(sys.modules, "chumpy.ch", mod)
        raw = {k: ref[k] for k in ref}
        raw["v"], raw["J_transformed"] = Ch(ref.v), Ch(ref.J_transformed)
        (tmp_path / "ch.pkl").write_bytes(pickle.dumps(raw, protocol=2))
    reg = read_registration(tmp_path / "ch.pkl")
    np.testing.assert_array_equal(reg.v, ref.v)
    np.testing.assert_array_equal(reg.J_transformed, ref.J_transformed)


def test_mesh_registration_of_the_test_set(tmp_path):
    _sample(tmp_path, "test", 50, 3, 1, with_reg=False)
    mesh_reg = tmp_path / REGISTRATION_DIRS["test"] / "50_03r.ply"
    verts = np.arange(12.0).reshape(4, 3) / 100
    write_ply(mesh_reg, verts, np.array([[0, 1, 2], [0, 2, 3]]), double=True)
    (rec,) = list_mano_scans(tmp_path, "test")
    assert rec.registration_path == mesh_reg
    reg = read_registration(rec.registration_path)
    assert not reg.is_parametric and reg.pose is None
    np.testing.assert_array_equal(reg.v, verts)
    assert set(reg) == {"v"}


def test_write_registration_from_a_fit_style_dict(tmp_path):
    ref = _reg(5)
    fit = {k: ref[k] for k in ("pose", "betas", "trans", "v", "J_transformed")}
    reg = read_registration(write_registration(tmp_path / "fit.pkl", fit))
    assert reg.ncomps == 0 and reg.model_name == "MANO_RIGHT.pkl"
    np.testing.assert_array_equal(reg.pose, ref.pose)


def test_scan_without_registration_is_named(tmp_path):
    _sample(tmp_path, "train", 1, 1, 0)
    _sample(tmp_path, "train", 2, 7, 1, with_reg=False)
    with pytest.raises(FileNotFoundError, match=r"02_07r\.ply has no registration"):
        list_mano_scans(tmp_path, "train")


def test_corrupt_registrations(tmp_path):
    raw = {k: v for k, v in _reg(0).items() if k != "betas"}
    (tmp_path / "nobetas.pkl").write_bytes(pickle.dumps(raw, protocol=2))
    with pytest.raises(
        ValueError, match=r"nobetas\.pkl: missing registration key\(s\) \['betas'\]"
    ):
        read_registration(tmp_path / "nobetas.pkl")
    raw = dict(_reg(0).items())
    raw["pose"] = raw["pose"][:45]
    (tmp_path / "pose.pkl").write_bytes(pickle.dumps(raw, protocol=2))
    with pytest.raises(ValueError, match=r"pose\.pkl: pose: expected 48 values, got 45"):
        read_registration(tmp_path / "pose.pkl")
    raw = dict(_reg(0).items())
    raw["J_transformed"] = raw["J_transformed"][:15]
    (tmp_path / "joints.pkl").write_bytes(pickle.dumps(raw, protocol=2))
    with pytest.raises(ValueError, match=r"joints\.pkl: J_transformed: expected shape \(16, 3\)"):
        read_registration(tmp_path / "joints.pkl")
    with pytest.raises(FileNotFoundError, match=r"99_99r\.pkl"):
        read_registration(tmp_path / "99_99r.pkl")


def test_pca_pose_form_and_bad_arguments(tmp_path):
    reg = _reg(0)
    pca = Registration(
        v=reg.v,
        pose=reg.pose[:15],
        betas=reg.betas,
        trans=reg.trans,
        J_transformed=reg.J_transformed,
        ncomps=12,
    )
    back = read_registration(write_registration(tmp_path / "pca.pkl", pca))
    assert back.ncomps == 12 and back.pose.shape == (15,)
    with pytest.raises(ValueError, match="split: expected one of"):
        list_mano_scans(tmp_path, "val")
    with pytest.raises(FileNotFoundError, match="handsOnly_SCANS"):
        list_mano_scans(tmp_path / "empty", "train")
