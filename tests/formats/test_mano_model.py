"""MANO model pickles: chumpy-holding pickles read without chumpy, round trips, refusals."""

from __future__ import annotations

import io
import pickle
import struct
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import scipy.sparse as sp

from phrit.conventions import MANO_PARENTS, MANO_RIGHT_TIP_VERTEX_IDS
from phrit.formats.mano_model import (
    ManoModelData,
    RefusedGlobalError,
    load_mano_model,
    load_pickle,
    save_mano_model,
)
from phrit.formats.mano_scans import read_registration
from tests.helpers import (
    deep_list_pickle,
    fake_chumpy,
    model_fields,
    registration_fields,
    shared_tuple_key_pickle,
    time_limit,
)

ROOT_PARENT = 4294967295  # what the real MANO_RIGHT.pkl stores as the root's parent


class _Py2Pickler(pickle._Pickler):
    """Pickles ``bytes`` as Python 2 ``str`` (BINSTRING), as MANO's Python-2 files hold them."""

    dispatch = pickle._Pickler.dispatch.copy()

    def save_bytes(self, obj):
        self.write(b"T" + struct.pack("<I", len(obj)) + obj)
        self.memoize(obj)

    dispatch[bytes] = save_bytes


def _dumps(obj, style: str) -> bytes:
    if style == "py2":  # protocol 2, py2 strings, numpy 1.x module path as in the real files
        buf = io.BytesIO()
        _Py2Pickler(buf, protocol=2).dump(obj)
        return buf.getvalue().replace(b"cnumpy._core.multiarray\n", b"cnumpy.core.multiarray\n")
    return pickle.dumps(obj, protocol=int(style[-1]))


def _model_arrays(nv: int = 12, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    weights = rng.random((nv, 16))
    weights /= weights.sum(1, keepdims=True)
    reg = sp.random(16, nv, density=0.3, random_state=seed, format="csc")
    return {
        "v_template": rng.normal(size=(nv, 3)) * 0.05,
        "f": rng.integers(0, nv, size=(2 * nv, 3)).astype(np.uint32),
        "weights": weights,
        "J_regressor": reg,
        "kintree_table": np.stack([np.r_[ROOT_PARENT, MANO_PARENTS[1:]], np.arange(16)]),
        "shapedirs": rng.normal(size=(nv, 3, 10)) * 1e-3,
        "posedirs": rng.normal(size=(nv, 3, 135)) * 1e-3,
        "hands_components": rng.normal(size=(45, 45)),
        "hands_mean": rng.normal(size=45) * 0.1,
        "hands_coeffs": rng.normal(size=(7, 45)),
        "J": rng.normal(size=(16, 3)) * 0.05,
        "bs_style": "lbs",
        "bs_type": "lrotmin",
    }


@pytest.mark.parametrize("style", ["py2", "protocol2", "protocol0"])
def test_reads_pickle_holding_chumpy_objects_without_chumpy(tmp_path, monkeypatch, style):
    arrays = _model_arrays()
    with monkeypatch.context() as m:
        Ch, Select = fake_chumpy(m)
        raw = dict(arrays)
        raw["shapedirs"] = Ch(arrays["shapedirs"])
        flat = Ch(arrays["hands_components"].ravel()[::-1].copy())
        raw["hands_components"] = Select(flat, np.arange(45 * 45)[::-1], (45, 45))
        path = tmp_path / "MANO_RIGHT.pkl"
        path.write_bytes(_dumps(raw, style))
    blob = path.read_bytes()
    assert b"chumpy.ch\nCh\n" in blob and b"chumpy.reordering\nSelect\n" in blob
    assert (b"numpy.core.multiarray\n" in blob) == (style == "py2")
    assert "chumpy" not in sys.modules  # the reader must not need it
    data = load_mano_model(path)
    assert "chumpy" not in sys.modules
    np.testing.assert_array_equal(data.shapedirs, arrays["shapedirs"])
    np.testing.assert_array_equal(data.hands_components, arrays["hands_components"])
    np.testing.assert_array_equal(data.v_template, arrays["v_template"])
    np.testing.assert_array_equal(data.f, arrays["f"].astype(np.int64))
    assert isinstance(data.J_regressor, sp.csc_matrix)
    np.testing.assert_array_equal(data.J_regressor.toarray(), arrays["J_regressor"].toarray())
    np.testing.assert_array_equal(data.kintree_table[0, 0], ROOT_PARENT)
    np.testing.assert_array_equal(data.parents, MANO_PARENTS)
    assert (data.bs_style, data.bs_type) == ("lbs", "lrotmin")
    assert data.tip_vertex_ids is None  # not the 778-vertex MANO mesh, no extension key


def test_save_load_round_trip_exact_and_plain_pickle_loadable(tmp_path):
    arrays = _model_arrays(seed=1)
    arrays["tip_vertex_ids"] = np.array([1, 3, 5, 7, 9])
    data = ManoModelData(**arrays)
    path = save_mano_model(tmp_path / "sub" / "model.pkl", data)
    back = load_mano_model(path)
    for key in (
        "v_template",
        "weights",
        "shapedirs",
        "posedirs",
        "hands_components",
        "J",
        "hands_mean",
        "hands_coeffs",
        "kintree_table",
        "f",
        "tip_vertex_ids",
    ):
        np.testing.assert_array_equal(getattr(back, key), getattr(data, key), err_msg=key)
    assert (back.J_regressor != data.J_regressor).nnz == 0
    with open(path, "rb") as fh:
        plain = pickle.load(fh, encoding="latin1")
    assert isinstance(plain["J_regressor"], sp.csc_matrix)
    assert isinstance(plain["shapedirs"], np.ndarray)
    np.testing.assert_array_equal(plain["tip_vertex_ids"], [1, 3, 5, 7, 9])
    assert not list(tmp_path.glob("sub/.*tmp"))  # the temporary file is gone


def test_tip_vertex_default_for_the_real_mano_vertex_count(tmp_path):
    data = ManoModelData(**_model_arrays(nv=778))
    assert data.tip_vertex_ids is None
    back = load_mano_model(save_mano_model(tmp_path / "m.pkl", data))
    np.testing.assert_array_equal(back.tip_vertex_ids, MANO_RIGHT_TIP_VERTEX_IDS)


def test_os_system_pickle_is_refused_and_not_run(tmp_path):
    marker = tmp_path / "pwned"
    evil = tmp_path / "evil.pkl"
    evil.write_bytes(f"cos\nsystem\n(S'touch {marker}'\ntR.".encode())
    with pytest.raises(RefusedGlobalError, match=r"evil\.pkl: refusing to load global os\.system"):
        load_mano_model(evil)
    assert not marker.exists()
    with pytest.raises(pickle.UnpicklingError):  # also an UnpicklingError ...
        load_pickle(evil)
    with pytest.raises(ValueError, match="os.system"):  # ... and a ValueError
        load_pickle(evil)
    assert not marker.exists()


@pytest.mark.parametrize(("protocol", "name"), [(2, "__builtin__.eval"), (4, "builtins.eval")])
def test_builtins_eval_inside_a_model_dict_is_refused(tmp_path, protocol, name):
    class Evil:
        def __reduce__(self):
            return (eval, ("__import__('os').getpid()",))

    raw = _model_arrays()
    raw["bs_style"] = Evil()
    path = tmp_path / "MANO_EVIL.pkl"
    path.write_bytes(pickle.dumps(raw, protocol=protocol))
    with pytest.raises(RefusedGlobalError, match=r"MANO_EVIL\.pkl.*" + name.replace(".", r"\.")):
        load_mano_model(path)


def test_unknown_chumpy_class_is_refused(tmp_path):
    path = tmp_path / "ops.pkl"
    path.write_bytes(b"cchumpy.ch_ops\nadd\n)\x81.")
    with pytest.raises(RefusedGlobalError, match=r"ops\.pkl.*chumpy\.ch_ops\.add"):
        load_pickle(path)


def test_missing_key_wrong_shape_truncated_missing_file(tmp_path):
    raw = _model_arrays()
    del raw["posedirs"]
    (tmp_path / "nokey.pkl").write_bytes(pickle.dumps(raw, protocol=2))
    with pytest.raises(ValueError, match=r"nokey\.pkl: missing MANO model key\(s\) \['posedirs'\]"):
        load_mano_model(tmp_path / "nokey.pkl")

    raw = _model_arrays()
    raw["weights"] = raw["weights"][:, :15]
    (tmp_path / "shape.pkl").write_bytes(pickle.dumps(raw, protocol=2))
    with pytest.raises(ValueError, match=r"shape\.pkl: weights: expected shape \(12, 16\)"):
        load_mano_model(tmp_path / "shape.pkl")

    raw = _model_arrays()
    raw["kintree_table"] = np.stack([np.r_[ROOT_PARENT, np.zeros(15, int)], np.arange(16)])
    (tmp_path / "tree.pkl").write_bytes(pickle.dumps(raw, protocol=2))
    with pytest.raises(ValueError, match=r"tree\.pkl: kintree_table parents"):
        load_mano_model(tmp_path / "tree.pkl")

    good = pickle.dumps(_model_arrays(), protocol=2)
    (tmp_path / "cut.pkl").write_bytes(good[: len(good) // 2])
    with pytest.raises(ValueError, match=r"cut\.pkl: not a readable pickle"):
        load_mano_model(tmp_path / "cut.pkl")

    with pytest.raises(FileNotFoundError, match="MANO_LEFT.pkl"):
        load_mano_model(tmp_path / "MANO_LEFT.pkl")


def test_weights_must_sum_to_one():
    arrays = _model_arrays()
    arrays["weights"] = arrays["weights"] * 1.5
    with pytest.raises(ValueError, match="weights rows must sum to 1; vertex"):
        ManoModelData(**arrays)


# --- MANO-format models that load but are wrong: refused with the file and the field named. ------
def _write(tmp_path, raw, name="m.pkl"):
    path = tmp_path / name
    path.write_bytes(pickle.dumps(raw, protocol=2))
    return path


def test_valid_fields_load(tmp_path):
    raw = model_fields()
    data = load_mano_model(_write(tmp_path, raw))
    assert data.J_regressor.shape == (16, 12)
    np.testing.assert_array_equal(data.J_regressor.toarray(), raw["J_regressor"].toarray())
    for key in ("v_template", "f", "weights", "shapedirs", "posedirs", "hands_mean", "J"):
        np.testing.assert_array_equal(getattr(data, key), raw[key], err_msg=key)


@pytest.mark.parametrize("sparse", [True, False])
def test_all_zero_j_regressor_is_refused(tmp_path, sparse):
    raw = model_fields()
    raw["J_regressor"] = sp.csc_matrix((16, 12)) if sparse else np.zeros((16, 12))
    with pytest.raises(ValueError, match=r"zero\.pkl: J_regressor rows \[0, 1, .*15\] are all"):
        load_mano_model(_write(tmp_path, raw, "zero.pkl"))


def test_one_zero_j_regressor_row_is_refused(tmp_path):
    raw = model_fields()
    reg = raw["J_regressor"].toarray()
    reg[7] = 0.0
    raw["J_regressor"] = sp.csc_matrix(reg)
    with pytest.raises(ValueError, match=r"row7\.pkl: J_regressor rows \[7\] are all zero"):
        load_mano_model(_write(tmp_path, raw, "row7.pkl"))
    # Explicitly stored zeros do not count as entries.
    raw["J_regressor"] = sp.csc_matrix((np.zeros(3), ([7, 7, 7], [0, 1, 2])), shape=(16, 12))
    raw["J_regressor"] = raw["J_regressor"] + sp.csc_matrix(reg)
    with pytest.raises(ValueError, match=r"J_regressor rows \[7\] are all zero"):
        load_mano_model(_write(tmp_path, raw, "row7b.pkl"))


def test_negative_skinning_weights_are_refused(tmp_path):
    raw = model_fields()
    w = raw["weights"]
    w[3, 5] = -0.05
    w[3] /= w[3].sum()  # the row still sums to 1
    assert abs(w[3].sum() - 1) < 1e-12
    with pytest.raises(ValueError, match=r"neg\.pkl: weights must be >= 0; vertex 3, joint 5"):
        load_mano_model(_write(tmp_path, raw, "neg.pkl"))


def test_weights_not_summing_to_one_are_refused(tmp_path):
    raw = model_fields()
    raw["weights"] = raw["weights"] * 0.5
    with pytest.raises(ValueError, match=r"half\.pkl: weights rows must sum to 1"):
        load_mano_model(_write(tmp_path, raw, "half.pkl"))


@pytest.mark.parametrize("field", ["weights", "v_template", "posedirs", "shapedirs", "J_regressor"])
def test_nan_anywhere_is_refused(tmp_path, field):
    raw = model_fields()
    if field == "J_regressor":
        reg = raw["J_regressor"].copy()
        reg.data[0] = np.nan
        raw["J_regressor"] = reg
    else:
        raw[field].flat[0] = np.nan
    with pytest.raises(ValueError, match=rf"nan\.pkl: {field}.*NaN"):
        load_mano_model(_write(tmp_path, raw, "nan.pkl"))


def test_the_dataclass_checks_the_same(tmp_path):
    raw = model_fields()
    raw["J_regressor"] = sp.csc_matrix((16, 12))
    with pytest.raises(ValueError, match="ManoModelData: J_regressor rows"):
        ManoModelData(**raw)


# --- Hostile MANO model / registration pickles: shared-object bombs, cycles, depth, huge sizes. ---
# Each must fail fast with a ValueError naming the file (and, where there is one, the field),
# never run out of memory, hang or raise a bare RecursionError / MemoryError.
def _shared_list(levels: int = 60) -> list:
    a: list = []
    for _ in range(levels):
        a = [a, a]
    return a


@pytest.mark.parametrize("reader", ["model", "registration", "pickle"])
def test_shared_list_bomb_fails_fast(tmp_path, reader):
    if reader == "model":
        raw, read = model_fields(), load_mano_model
        raw["v_template"] = _shared_list()
    elif reader == "registration":
        raw, read = registration_fields(), read_registration
        raw["v"] = _shared_list()
    else:
        raw, read = _shared_list(), load_pickle
    path = tmp_path / "bomb.pkl"
    path.write_bytes(pickle.dumps(raw, protocol=2))
    assert len(pickle.dumps(_shared_list(), protocol=2)) < 1000  # the bomb itself is tiny
    with time_limit(20), pytest.raises(ValueError, match=r"bomb\.pkl: .*expands to more than"):
        read(path)


def test_shared_but_small_structures_still_load(tmp_path):
    """Sharing itself is fine: a list referenced twice resolves once and keeps its sharing."""
    inner = [1.0, 2.0, 3.0]
    path = tmp_path / "shared.pkl"
    path.write_bytes(pickle.dumps({"a": [inner, inner], "b": (inner,)}, protocol=2))
    out = load_pickle(path)
    assert out["a"] == [[1.0, 2.0, 3.0]] * 2 and out["b"] == ([1.0, 2.0, 3.0],)


def test_tuple_bomb_as_a_dict_key_fails_fast(tmp_path):
    path = tmp_path / "tkey.pkl"
    path.write_bytes(shared_tuple_key_pickle(60))
    assert path.stat().st_size < 1000
    # Hashing such a key runs in C (no signal gets through): run it in a child with a timeout.
    code = textwrap.dedent(f"""
        from phrit.formats.mano_model import load_pickle
        try:
            load_pickle({str(path)!r})
        except ValueError as err:
            print("ValueError:", err)
    """)
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert "ValueError:" in res.stdout and "tkey.pkl" in res.stdout, res.stdout


@pytest.mark.parametrize("kind", ["list", "dict", "list-tuple"])
def test_cyclic_pickle_is_a_clear_error(tmp_path, kind):
    if kind == "list":
        obj: object = []
        obj.append(obj)
    elif kind == "dict":
        obj = {}
        obj["self"] = obj
    else:
        obj = []
        obj.append((obj,))
    raw = model_fields()
    raw["v_template"] = obj
    path = tmp_path / "cycle.pkl"
    path.write_bytes(pickle.dumps(raw, protocol=2))
    with pytest.raises(ValueError, match=r"cycle\.pkl: v_template.*refers to itself"):
        load_mano_model(path)


@pytest.mark.parametrize("depth", [150, 100_000])
def test_very_deep_pickle_is_a_clear_error(tmp_path, depth):
    path = tmp_path / "deep.pkl"
    path.write_bytes(deep_list_pickle(depth))
    with pytest.raises(ValueError, match=r"deep\.pkl: .*nested deeper than \d+ levels"):
        load_pickle(path)
    reg = tmp_path / "deepreg.pkl"
    raw = registration_fields()
    raw["v"] = "PLACEHOLDER"
    blob = pickle.dumps(raw, protocol=2)
    head, tail = blob.split(b"X\x0b\x00\x00\x00PLACEHOLDER", 1)  # BINUNICODE 'PLACEHOLDER'
    reg.write_bytes(head + deep_list_pickle(depth)[2:-1] + tail)
    with pytest.raises(ValueError, match=r"deepreg\.pkl: v: .*nested deeper than \d+ levels"):
        read_registration(reg)


def test_moderately_nested_pickle_still_loads(tmp_path):
    path = tmp_path / "ok.pkl"
    path.write_bytes(deep_list_pickle(40))
    out = load_pickle(path)
    for _ in range(39):
        (out,) = out
    assert out == []


def _huge_sparse(fmt: str, shape: tuple[int, int]) -> sp.spmatrix:
    m = (sp.csr_matrix if fmt == "csr" else sp.csc_matrix)(np.eye(16, 12))
    m._shape = shape  # what a hostile file declares; the arrays stay tiny
    return m


@pytest.mark.parametrize("fmt", ["csr", "csc"])
def test_huge_declared_sparse_matrix_is_refused_before_allocating(tmp_path, fmt):
    raw = model_fields()
    raw["J_regressor"] = _huge_sparse(fmt, (16, 10**10))
    path = tmp_path / "huge.pkl"
    path.write_bytes(pickle.dumps(raw, protocol=2))
    with time_limit(20), pytest.raises(ValueError, match=r"huge\.pkl: J_regressor: .*10000000000"):
        load_mano_model(path)


def test_sparse_matrix_of_the_wrong_size_for_the_model(tmp_path):
    raw = model_fields()
    raw["J_regressor"] = _huge_sparse("csr", (16, 10**6))  # plausible size, not the model's
    path = tmp_path / "wrong.pkl"
    path.write_bytes(pickle.dumps(raw, protocol=2))
    with pytest.raises(ValueError, match=r"wrong\.pkl: J_regressor"):
        load_mano_model(path)


@pytest.mark.parametrize("how", ["reconstruct", "ndarray"])
def test_huge_declared_array_is_refused_before_allocating(tmp_path, how):
    shape = b"\x8a\x05\x00\xe4\x0bT\x02\x85"  # (10**10,): 10 GB of int8 / 80 GB of float64
    if how == "reconstruct":  # numpy's own path: _reconstruct(ndarray, shape, dtype)
        blob = b"\x80\x02cnumpy.core.multiarray\n_reconstruct\ncnumpy\nndarray\n" + shape
        blob += b"U\x01b\x87R."
    else:  # ndarray(shape) called directly
        blob = b"\x80\x02cnumpy\nndarray\n" + shape + b"\x85R."  # ndarray((10**10,))
    path = tmp_path / "arr.pkl"
    path.write_bytes(blob)
    with pytest.raises(ValueError, match=r"arr\.pkl: .*array of shape \(10000000000,\)"):
        load_pickle(path)


def test_plain_numpy_pickles_still_load(tmp_path):
    arr = np.arange(12.0).reshape(3, 4)
    for proto in (0, 2, 4):
        path = tmp_path / f"a{proto}.pkl"
        path.write_bytes(pickle.dumps({"a": arr, "t": (1, (2, 3))}, protocol=proto))
        out = load_pickle(path)
        np.testing.assert_array_equal(out["a"], arr)
        assert out["t"] == (1, (2, 3))
