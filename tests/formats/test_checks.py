"""phrit.formats._checks: JSON is read strictly (``true`` is not 1.0, ``"0.5"`` is no number)."""

from __future__ import annotations

import numpy as np
import pytest

from phrit.formats._checks import check_json_leaves, json_array, load_json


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
