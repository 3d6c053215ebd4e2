"""MANO-format models that load but are wrong: refused with the file and the field named."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import scipy.sparse as sp

from phrit.formats.mano_model import ManoModelData, load_mano_model
from tests.helpers import model_fields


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
