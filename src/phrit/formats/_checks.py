"""Shared helpers of the format readers and writers: checked arrays, files and atomic writes.

Every reader error names the file (and, where there is one, the field or sample) and what is
wrong: :class:`FileNotFoundError` for a missing path, :class:`ValueError` for anything else.
Numbers read from JSON are checked leaf by leaf first (:func:`check_json_leaves`,
:func:`json_array`): ``np.asarray`` would turn ``true`` into 1.0 and ``"0.5"`` into 0.5.
Writers write atomically (a temporary file in the target folder, then :func:`os.replace`), so
a reader never sees half a file.
"""

from __future__ import annotations

import itertools
import json
import os
import reprlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from phrit.util.atomic import atomic_open  # the project's atomic writer (re-exported here)

__all__ = [
    "as_array",
    "as_vector",
    "atomic_open",
    "check_json_leaves",
    "check_shape",
    "fmt_shape",
    "json_array",
    "load_json",
    "require_dir",
    "require_file",
    "write_json",
]

#: A shape pattern: ints are fixed sizes, None matches any size.
ShapePattern = Sequence[int | None]


def fmt_shape(shape: ShapePattern) -> str:
    """``(None, 3)`` -> ``'(*, 3)'``."""
    inner = ", ".join("*" if s is None else str(s) for s in shape)
    return f"({inner},)" if len(shape) == 1 else f"({inner})"


def require_file(path: str | os.PathLike, what: str = "file") -> Path:
    """``Path(path)``, or :class:`FileNotFoundError` naming ``what`` and the path."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{what} not found: {p}")
    return p


def require_dir(path: str | os.PathLike, what: str = "folder") -> Path:
    """``Path(path)``, or :class:`FileNotFoundError` naming ``what`` and the path."""
    p = Path(path)
    if not p.is_dir():
        raise FileNotFoundError(f"{what} not found: {p}")
    return p


def check_shape(arr: np.ndarray, shape: ShapePattern, where: str) -> np.ndarray:
    """Raise ``ValueError('{where}: expected shape ..., got ...')`` unless ``arr`` fits."""
    ok = arr.ndim == len(shape) and all(
        s is None or a == s for a, s in zip(arr.shape, shape, strict=True)
    )
    if not ok:
        raise ValueError(f"{where}: expected shape {fmt_shape(shape)}, got {arr.shape}")
    return arr


def as_array(
    value: Any,
    where: str,
    shape: ShapePattern | None = None,
    kind: str = "float",
) -> np.ndarray:
    """``value`` as a checked numpy array.

    Args:
        value: anything ``np.asarray`` takes (nested lists, arrays, scalars).
        where: what to name in errors, e.g. ``"training_K.json: sample 3"``.
        shape: the expected shape (None = any size on that axis), or None for any shape.
        kind: ``"float"`` (float64, finite), ``"int"`` (int64; integral values only) or
            ``"bool"`` (0/1 or booleans).
    """
    try:
        arr = np.asarray(value)
    except (ValueError, TypeError) as err:  # ragged nested lists
        raise ValueError(f"{where}: not a regular array ({err})") from None
    if arr.dtype == object:
        raise ValueError(f"{where}: not a regular numeric array (ragged or mixed types)")
    if shape is not None:
        check_shape(arr, shape, where)
    if kind == "float":
        if not (np.issubdtype(arr.dtype, np.number) or arr.dtype == np.bool_):
            raise ValueError(f"{where}: expected numbers, got dtype {arr.dtype}")
        arr = arr.astype(np.float64)
        if not np.isfinite(arr).all():
            raise ValueError(f"{where}: contains NaN or inf")
    elif kind == "int":
        if np.issubdtype(arr.dtype, np.integer):
            arr = arr.astype(np.int64)
        elif np.issubdtype(arr.dtype, np.floating):
            if not np.isfinite(arr).all() or not np.array_equal(arr, np.round(arr)):
                raise ValueError(f"{where}: expected integers, got non-integral values")
            arr = arr.astype(np.int64)
        else:
            raise ValueError(f"{where}: expected integers, got dtype {arr.dtype}")
    elif kind == "bool":
        if arr.dtype == np.bool_:
            pass
        elif np.issubdtype(arr.dtype, np.number) and np.isin(arr, (0, 1)).all():
            arr = arr.astype(bool)
        else:
            raise ValueError(f"{where}: expected booleans (0/1), got {arr.dtype} values")
    else:  # pragma: no cover - programming error
        raise ValueError(f"as_array: unknown kind {kind!r}")
    return arr


def as_vector(value: Any, where: str, length: int | None = None, kind: str = "float") -> np.ndarray:
    """Like :func:`as_array`, flattened to 1-D (a (1, n) or (n, 1) array is accepted)."""
    arr = as_array(value, where, None, kind).reshape(-1)
    if length is not None and arr.shape != (length,):
        raise ValueError(f"{where}: expected {length} values, got {arr.size}")
    return arr


def load_json(path: str | os.PathLike, what: str = "JSON file") -> Any:
    """Parse a JSON file; FileNotFoundError if absent, ValueError naming the file if invalid."""
    p = require_file(path, what)
    try:
        with p.open("r", encoding="utf-8") as fh:
            return json.load(fh)
    except json.JSONDecodeError as err:
        raise ValueError(f"{p}: invalid JSON ({err})") from None
    except UnicodeDecodeError as err:
        raise ValueError(f"{p}: not UTF-8 text ({err})") from None
    except RecursionError:
        raise ValueError(f"{p}: invalid JSON (nested too deeply)") from None


#: The Python types a JSON leaf may have for each ``kind`` of :func:`json_array`.
_JSON_LEAF_TYPES = {"float": {int, float}, "int": {int, float}, "bool": {bool, int}}


def _describe_json(value: Any) -> str:
    if isinstance(value, bool):
        return f"{json.dumps(value)} (a boolean)"
    if value is None:
        return "null"
    if isinstance(value, str):
        return f"the string {reprlib.repr(value)}"
    if isinstance(value, dict):
        return "an object"
    return reprlib.repr(value)


def check_json_leaves(value: Any, where: str, kind: str = "float") -> None:
    """Refuse what ``np.asarray`` would silently coerce in a value parsed from JSON.

    Every leaf of the nested lists must be a JSON number (``kind`` ``"float"`` / ``"int"``)
    or a JSON boolean / integer (``kind`` ``"bool"``): ``true`` is not 1.0 and ``"1.5"`` or
    ``"false"`` are not numbers or flags. The error names ``where``, the leaf's index path and
    what it is. Regular arrays are checked in one C-speed pass; structure (ragged lists) is
    left to :func:`as_array`.
    """
    allowed = _JSON_LEAF_TYPES[kind]
    depth, first = 0, value
    while type(first) is list and first:
        first, depth = first[0], depth + 1
    leaves: Any = iter((value,))
    for _ in range(depth):
        leaves = itertools.chain.from_iterable(leaves)
    try:
        if set(map(type, leaves)) <= allowed:
            return
    except TypeError:  # ragged: a leaf where a list was expected
        pass
    stack: list[tuple[str, Any]] = [("", value)]  # the slow way, to name the first bad leaf
    while stack:
        path, v = stack.pop()
        if type(v) is list:
            stack.extend((f"{path}[{i}]", x) for i, x in reversed(list(enumerate(v))))
        elif type(v) not in allowed:
            want = "a boolean (or 0/1)" if kind == "bool" else "a number"
            raise ValueError(f"{where}{path}: expected {want}, got {_describe_json(v)}")


def json_array(
    value: Any, where: str, shape: ShapePattern | None = None, kind: str = "float"
) -> np.ndarray:
    """:func:`as_array` of a value parsed from JSON, its leaves checked by
    :func:`check_json_leaves` (``true`` is not 1.0, ``"1.5"`` is not a number)."""
    check_json_leaves(value, where, kind)
    return as_array(value, where, shape, kind)


def write_json(path: str | os.PathLike, obj: Any) -> Path:
    """Write ``obj`` as compact JSON, atomically (floats round-trip exactly: ``repr``)."""
    with atomic_open(path, "w") as fh:
        json.dump(obj, fh, separators=(",", ":"), allow_nan=False)
    return Path(path)
