"""Hostile MANO model / registration pickles: shared-object bombs, cycles, depth, huge sizes.

Each must fail fast with a ValueError naming the file (and, where there is one, the field),
never run out of memory, hang or raise a bare RecursionError / MemoryError.
"""

from __future__ import annotations

import pickle
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import scipy.sparse as sp

from phrit.formats.mano_model import load_mano_model, load_pickle
from phrit.formats.mano_scans import read_registration
from tests.helpers import (
    deep_list_pickle,
    model_fields,
    registration_fields,
    shared_tuple_key_pickle,
    time_limit,
)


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
