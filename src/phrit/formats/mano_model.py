"""MANO model pickles (``MANO_RIGHT.pkl`` layout): a safe reader, a writer, a checked dataclass.

Shape letters: ``V`` vertices, ``F`` faces, ``J = 16`` MANO joints, ``S`` shape coefficients,
``N`` rows of ``hands_coeffs``.

The real file (MANO v1.2, ``mano_v1_2/models/MANO_RIGHT.pkl``) is a Python-2 pickle of a dict:
``v_template``, ``f`` (uint32), ``weights``, ``posedirs``, ``J``, ``kintree_table``,
``hands_components``, ``hands_mean``, ``hands_coeffs`` (numpy arrays), ``J_regressor``
(``scipy.sparse.csc_matrix``), ``shapedirs`` (a ``chumpy.ch.Ch``), ``bs_style`` ``'lbs'`` and
``bs_type`` ``'lrotmin'``; other MANO pickles also hold ``chumpy.reordering.Select`` objects.
It is read here *without* chumpy or arbitrary imports, by :class:`RestrictedUnpickler`:

* ``chumpy.ch.Ch`` / ``chumpy.reordering.Select`` / ``Reshape`` / ``transpose`` map to
  stand-ins that keep their pickled ``__dict__`` (chumpy pickles ``Ch.__getstate__`` = its
  ``__dict__``: ``x`` holds the array of a plain ``Ch``; ``a``, ``idxs``, ``preferred_shape``
  those of a ``Select``), and are turned into numpy arrays after loading;
* ``scipy.sparse`` ``csc_matrix`` / ``csr_matrix`` (old ``scipy.sparse.csc`` and new
  ``scipy.sparse._csc`` paths) map to a stand-in that keeps ``data/indices/indptr/_shape`` and
  is rebuilt as a checked ``scipy.sparse.csc_matrix``;
* only numpy's array reconstruction (``_reconstruct`` restricted to ``ndarray``, ``ndarray``,
  ``dtype``, ``scalar``, and protocol 5's ``_frombuffer`` of an in-band buffer),
  ``set``/``frozenset``/``bytes``, protocol-2 byte strings (``_codecs.encode`` restricted to
  latin-1) and ``copy_reg._reconstructor`` restricted to the stand-ins are allowed. Any
  other global -- ``os.system``, ``builtins.eval``, ... -- is refused with
  :class:`RefusedGlobalError` (an ``UnpicklingError`` and a ``ValueError``) naming the global
  and the file, before anything is called.
* BUILD (``__setstate__``) is allowed only on what the load itself made: a numpy array, a
  stand-in, or a dtype not yet used by an array (byte order only: no fields, sub-arrays or
  item-size changes). BUILD on anything else -- a global such as ``numpy.ndarray``, whose
  defaults it would otherwise change for every later load -- is refused. ``numpy.dtype`` always
  makes a new dtype, so no BUILD reaches numpy's shared ones.
* hostile *sizes* are refused too, each a ``ValueError`` naming the file (and the field):
  an array or sparse matrix declaring more than ``MAX_ARRAY_BYTES`` / ``MAX_SPARSE_DIM``
  (checked before anything is allocated), a tuple of more than ``MAX_KEY_OBJECTS`` objects
  used as a dict key or set element (hashing it would visit them all), and -- while the
  stand-ins are resolved, once per object (memoised), so shared objects stay shared -- a
  cycle, nesting deeper than ``MAX_PICKLE_DEPTH``, or a structure that expands (counting each
  reference to a shared object) to more than ``MAX_PICKLE_OBJECTS`` objects (a 444-byte list
  shared 60 levels deep would be 2**60).
* arrays must carry their data, and their memory is bounded by the file's size, before
  numpy allocates anything: ``numpy.ndarray(shape, dtype)`` and ``_reconstruct`` (which hold
  no data; numpy's own pickles declare ``(0,)`` there and fill the array by BUILD) may only
  declare empty arrays, a BUILD state or protocol-5 buffer must hold the bytes its shape
  declares (numpy checks the state, the reader the buffer), and the bytes all arrays of a
  pickle declare may not exceed the file's size (data shared by several arrays counts for
  each). A refusal names the field (the dict keys above the array, where the unpickler's
  stacks still hold them), the array's shape, dtype and bytes and the file's size.
* the file must end at the pickle's STOP opcode: data after it is an error giving its offset.

Conventions and choices:

* Arrays come back as float64 (``f``, ``kintree_table``, ``tip_vertex_ids`` as int64);
  ``kintree_table`` keeps its stored values (the real root parent is 4294967295);
  :attr:`ManoModelData.parents` gives ``-1`` for the root. Its parents must be MANO's
  (``conventions.MANO_PARENTS``): the project assumes MANO's joint order for MANO files.
* ``f`` (and a ``Select``'s ``idxs``) may be stored as floats only if every value is exactly
  integral; other values are an error naming the field, never truncated.
* ``tip_vertex_ids (5,)`` (thumb, index, middle, ring, pinky) is an *extension* key that real
  files lack: when absent and V == 778 (the real MANO mesh) it is
  ``conventions.MANO_RIGHT_TIP_VERTEX_IDS``; when absent otherwise it is None (a caller
  that needs keypoints must supply it).
* ``weights`` must be >= 0 (within 1e-6) with rows summing to 1 (within 1e-3); ``f`` and
  ``tip_vertex_ids`` must index existing vertices; everything must be finite.
  ``J_regressor`` may be sparse or dense on disk; it comes back as ``csc_matrix``; its shape
  must be ``(16, V)`` and no row may be all zero (that joint would sit at the origin).
* :func:`save_mano_model` writes a protocol-2 pickle of plain numpy arrays, the csc matrix
  and strings (no chumpy), atomically; it loads with this reader and with a plain
  ``pickle.load(f, encoding='latin1')``.
"""

from __future__ import annotations

import io
import math
import os
import pickle
import reprlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp

from phrit.conventions import MANO_PARENTS, MANO_RIGHT_TIP_VERTEX_IDS, NUM_MANO_JOINTS
from phrit.formats._checks import as_array, as_vector, atomic_open, require_file

__all__ = [
    "ManoModelData",
    "RefusedGlobalError",
    "RestrictedUnpickler",
    "load_mano_model",
    "load_pickle",
    "save_mano_model",
]

MANO_NUM_VERTICES = 778
_NUM_POSE_FEATURE = 9 * (NUM_MANO_JOINTS - 1)  # 135
_NUM_HAND_POSE = 3 * (NUM_MANO_JOINTS - 1)  # 45


#: Limits of what a pickle may declare (a MANO pickle is far inside all of them): nesting
#: depth, objects after expanding shared references (a list shared 60 levels deep is 2**60),
#: objects in a tuple used as a dict key or set element (hashing visits them all, in C), bytes
#: of one array, and the size of each dimension of a sparse matrix.
MAX_PICKLE_DEPTH = 100
MAX_PICKLE_OBJECTS = 10_000_000
MAX_KEY_OBJECTS = 256
MAX_ARRAY_BYTES = 2**31
MAX_SPARSE_DIM = 10_000_000


class RefusedGlobalError(pickle.UnpicklingError, ValueError):
    """A pickle referenced a global that the restricted reader does not allow."""


class PickleLimitError(pickle.UnpicklingError, ValueError):
    """A pickle declares more than the restricted reader allows (see the ``MAX_*`` limits)."""


# --- stand-ins ----------------------------------------------------------------------------
class _StandIn:
    """Keeps the pickled state of a chumpy / scipy object; resolved to numpy after loading."""

    kind = ""
    qualname = ""

    def __setstate__(self, state: Any) -> None:
        if isinstance(state, tuple) and len(state) == 2:  # (dict, slot state)
            state = {**(state[0] or {}), **(state[1] or {})}
        if not isinstance(state, dict):
            raise pickle.UnpicklingError(f"{self.qualname}: pickled state is not a dict")
        self.__dict__["_state"] = state


def _standin(kind: str, qualname: str) -> type:
    return type(f"_StandIn_{kind}", (_StandIn,), {"kind": kind, "qualname": qualname})


_CHUMPY = {
    ("chumpy.ch", "Ch"): "ch",
    ("chumpy.reordering", "Select"): "select",
    ("chumpy.reordering", "Reshape"): "reshape",
    ("chumpy.reordering", "transpose"): "transpose",
}
_SPARSE_MODULES = ("scipy.sparse.csc", "scipy.sparse._csc", "scipy.sparse.csr", "scipy.sparse._csr")
_SPARSE_NAMES = {"csc_matrix": "csc", "csr_matrix": "csr"}


def _numpy_reconstruct_fn():
    core = getattr(np, "_core", None)
    mod = core.multiarray if core is not None else np.core.multiarray  # numpy < 2
    return mod._reconstruct, mod.scalar


_NP_RECONSTRUCT, _NP_SCALAR = _numpy_reconstruct_fn()


def _numpy_frombuffer_fn():
    core = getattr(np, "_core", None)
    return (core.numeric if core is not None else np.core.numeric)._frombuffer


def _dims(shape: Any) -> tuple[int, ...]:
    """A pickled array shape as a tuple of sizes >= 0 (an int is one size)."""
    dims = (shape,) if isinstance(shape, int | np.integer) else shape
    if not isinstance(dims, tuple | list) or not all(
        isinstance(d, int | np.integer) and not isinstance(d, bool) and d >= 0 for d in dims
    ):
        raise pickle.UnpicklingError(f"numpy array with a malformed shape {shape!r} refused")
    return tuple(int(d) for d in dims)


def _latin1_encode(text: Any, encoding: str = "utf-8") -> bytes:
    if not isinstance(text, str) or encoding.replace("-", "").lower() != "latin1":
        raise pickle.UnpicklingError("only _codecs.encode(str, 'latin1') is allowed")
    return text.encode("latin-1")


def _empty_bytes(*args: Any) -> bytes:
    """``bytes()``: how protocol 2 pickles an empty byte string (nothing else allowed)."""
    if args:
        raise pickle.UnpicklingError("bytes(...) with arguments refused")
    return b""


def _reconstructor(cls: Any, base: Any, state: Any) -> Any:
    """copy_reg._reconstructor, for the stand-ins only (protocol 0/1 pickles of objects)."""
    if not (isinstance(cls, type) and issubclass(cls, _StandIn)) or base is not object:
        raise pickle.UnpicklingError(f"copy_reg._reconstructor({cls!r}, {base!r}) refused")
    if state is not None:
        raise pickle.UnpicklingError("copy_reg._reconstructor with a state refused")
    return object.__new__(cls)


#: Globals that hold no state of a load; the numpy constructors are the unpickler's methods
#: (:meth:`RestrictedUnpickler.find_class`), which count the bytes each array declares.
_ALLOWED = {
    ("_codecs", "encode"): _latin1_encode,
    ("copy_reg", "_reconstructor"): _reconstructor,
    ("copyreg", "_reconstructor"): _reconstructor,
}
for _mod in ("__builtin__", "builtins"):
    _ALLOWED[(_mod, "bytes")] = _empty_bytes
    _ALLOWED[(_mod, "object")] = object
_NUMPY = {
    ("numpy", "ndarray"): "_ndarray",
    ("numpy", "dtype"): "_dtype",
    ("numpy.core.multiarray", "_reconstruct"): "_reconstruct",
    ("numpy._core.multiarray", "_reconstruct"): "_reconstruct",
    ("numpy.core.multiarray", "scalar"): "_scalar",
    ("numpy._core.multiarray", "scalar"): "_scalar",
    ("numpy.core.numeric", "_frombuffer"): "_frombuffer",
    ("numpy._core.numeric", "_frombuffer"): "_frombuffer",
}
_NP_FROMBUFFER = _numpy_frombuffer_fn()


def _stream_size(file: Any) -> int:
    pos = file.tell()
    try:
        return file.seek(0, os.SEEK_END)
    finally:
        file.seek(pos)


class RestrictedUnpickler(pickle._Unpickler):
    """An unpickler that resolves only the globals a MANO pickle needs (module docstring).

    It is Python's own (pure-Python) unpickler, so that it can check what the C one cannot:
    a tuple used as a dict key or set element must hold at most ``MAX_KEY_OBJECTS`` objects
    (counting shared ones each time), because hashing it visits them all; the arrays must
    carry their data and declare at most ``size`` bytes in all; BUILD sets the state of the
    objects this load made (arrays, stand-ins, dtypes not yet used) and nothing else.

    Args:
        file: a binary, seekable file object.
        path: the file's name, for error messages.
        size: the bytes the pickle's arrays may declare in all (default: the file's size).
    """

    dispatch = dict(pickle._Unpickler.dispatch)

    def __init__(
        self, file: Any, path: str | os.PathLike = "<pickle>", size: int | None = None
    ) -> None:
        super().__init__(file, encoding="latin1")
        self._path = str(path)
        self._file_size = _stream_size(file) if size is None else int(size)
        self._declared = 0  # bytes of the arrays declared so far
        self._fresh_dtypes: dict[int, np.dtype] = {}  # made by this load, not used yet
        self._globals: dict[int, tuple[Any, str]] = {}  # id -> (a resolved global, its name)
        self._standins: dict[tuple[str, str], type] = {}
        self._tuple_sizes: dict[int, tuple[tuple, int]] = {}  # id -> (tuple, objects in it)
        self._numpy = {key: getattr(self, name) for key, name in _NUMPY.items()}

    def find_class(self, module: str, name: str) -> Any:
        obj = self._find_class(module, name)
        self._globals[id(obj)] = (obj, f"{module}.{name}")
        return obj

    def _find_class(self, module: str, name: str) -> Any:
        key = (module, name)
        if key in self._numpy:
            return self._numpy[key]
        if key in _ALLOWED:
            return _ALLOWED[key]
        if module in ("__builtin__", "builtins") and name in ("set", "frozenset"):
            return self._set if name == "set" else self._frozenset
        kind = _CHUMPY.get(key)
        if kind is None and module in _SPARSE_MODULES and name in _SPARSE_NAMES:
            kind = _SPARSE_NAMES[name]
        if kind is not None:
            if key not in self._standins:
                self._standins[key] = _standin(kind, f"{module}.{name}")
            return self._standins[key]
        raise RefusedGlobalError(
            f"{self._path}: refusing to load global {module}.{name} "
            "(not one of the numpy / scipy.sparse / chumpy classes a MANO pickle needs)"
        )

    # --- arrays: their bytes, counted before anything is allocated -----------------------
    def _field(self, skip: int = 0) -> str:
        """The dict keys above the object being built, e.g. ``'shapedirs.x'`` (best effort:
        the keys whose values are still on the unpickler's stacks), or ``''``."""
        frames = [*self.metastack, self.stack[: len(self.stack) - skip]]
        keys: list[Any] = []
        for i, frame in enumerate(frames):
            found = {}
            if i and frames[i - 1] and isinstance(frames[i - 1][-1], dict):
                # A SETITEMS batch after the dict's MARK: key, value, key, value, ...
                for j in range(0, len(frame) - 1, 2):
                    if isinstance(frame[j], str | bytes):
                        found = {j: frame[j]}
            for j in range(1, len(frame) - 1):  # SETITEM: dict, key, value
                if isinstance(frame[j - 1], dict) and isinstance(frame[j], str | bytes):
                    found[j] = frame[j]
            keys += [found[j] for j in sorted(found)]
        where = ""
        for key in keys:
            where = _label(where, key)
        return where

    def _limit(self, msg: str, skip: int = 0) -> PickleLimitError:
        where = self._field(skip)
        return PickleLimitError(f"{where}: {msg}" if where else msg)

    def _use_dtype(self, dtype: Any) -> np.dtype:
        """``dtype`` (a dtype, a type code, or the type ``float``) as a dtype; a dtype made
        by this load is then in use, and BUILD may no longer change it."""
        if isinstance(dtype, np.dtype):
            self._fresh_dtypes.pop(id(dtype), None)
            return dtype
        if dtype is float or isinstance(dtype, str | bytes):
            return np.dtype(dtype)
        raise pickle.UnpicklingError(f"numpy dtype {reprlib.repr(dtype)} refused")

    def _declare(self, what: str, shape: Any, dtype: Any, has_data: bool, skip: int = 0) -> int:
        """Count the bytes of an array of ``shape`` and ``dtype`` that ``what`` declares.

        Refused (:class:`PickleLimitError`, before numpy allocates anything): more than
        ``MAX_ARRAY_BYTES``; any bytes at all without data in the file (``has_data`` False:
        ``numpy.ndarray(shape, dtype)``, ``_reconstruct``; numpy's own pickles declare
        ``(0,)`` there and fill the array by BUILD); and a total over the load of more than
        the file's size (data the pickle shares between arrays counts for each of them).
        """
        dims, dt = _dims(shape), self._use_dtype(dtype)
        nbytes = dt.itemsize * math.prod(dims)
        array = f"array of shape {dims}, {dt}"
        if nbytes > MAX_ARRAY_BYTES:
            raise self._limit(
                f"declares an {array} ({nbytes:,} bytes; at most {MAX_ARRAY_BYTES:,} allowed)",
                skip,
            )
        if nbytes and not has_data:
            raise self._limit(
                f"{what} declares an {array} ({nbytes:,} bytes) without its data: a pickle's "
                f"arrays must carry their data (the file has {self._file_size:,} bytes)",
                skip,
            )
        self._declared += nbytes
        if self._declared > self._file_size:
            raise self._limit(
                f"an {array} ({nbytes:,} bytes) brings the pickle's arrays to "
                f"{self._declared:,} bytes, more than the file's {self._file_size:,} bytes can "
                "hold (data shared by several arrays counts for each)",
                skip,
            )
        return nbytes

    def _ndarray(self, shape: Any, dtype: Any = float) -> np.ndarray:
        """``numpy.ndarray(shape, dtype)`` called by a pickle: an empty array (no data)."""
        self._declare("numpy.ndarray(shape, dtype)", shape, dtype, has_data=False)
        return np.ndarray(shape, self._use_dtype(dtype))

    def _reconstruct(self, subtype: Any, shape: Any, dtype: Any) -> np.ndarray:
        if subtype is not np.ndarray and subtype is not self._numpy[("numpy", "ndarray")]:
            raise pickle.UnpicklingError(
                f"numpy _reconstruct of {subtype!r} refused (ndarray only)"
            )
        self._declare("numpy _reconstruct", shape, dtype, has_data=False)
        return _NP_RECONSTRUCT(np.ndarray, shape, self._use_dtype(dtype))

    def _frombuffer(
        self, buf: Any, dtype: Any, shape: Any, order: Any, axis_order: Any = None
    ) -> np.ndarray:
        """numpy's protocol-5 array: ``buf`` must hold exactly the array's bytes."""
        if not isinstance(buf, bytes | bytearray) or not isinstance(dtype, np.dtype):
            raise pickle.UnpicklingError("numpy _frombuffer needs a byte buffer and a dtype")
        if dtype.hasobject or order not in ("C", "F", "K"):
            raise pickle.UnpicklingError(f"numpy _frombuffer of {dtype} / order {order!r} refused")
        nbytes = self._declare("a protocol-5 buffer", shape, dtype, has_data=True)
        if len(buf) != nbytes:
            raise pickle.UnpicklingError(
                f"a protocol-5 buffer of {len(buf):,} bytes for an array of shape "
                f"{_dims(shape)}, {dtype} ({nbytes:,} bytes)"
            )
        if axis_order is not None and sorted(axis_order) != list(range(len(_dims(shape)))):
            raise pickle.UnpicklingError(f"numpy _frombuffer axis order {axis_order!r} refused")
        return _NP_FROMBUFFER(buf, dtype, shape, order, axis_order)

    def _dtype(self, obj: Any, align: Any = False, copy: Any = True) -> np.dtype:
        """``numpy.dtype(obj, align, copy)``: always a new dtype, so BUILD changes only it."""
        if not isinstance(obj, str | bytes | np.dtype):
            raise pickle.UnpicklingError(f"numpy.dtype({reprlib.repr(obj)}) refused")
        out = np.dtype(self._use_dtype(obj), bool(align), True)
        self._fresh_dtypes[id(out)] = out
        return out

    def _scalar(self, dtype: Any, *args: Any) -> Any:
        if not isinstance(dtype, np.dtype) or dtype.hasobject:
            raise pickle.UnpicklingError("numpy scalar of an object dtype refused")
        self._declare("a numpy scalar", (), dtype, has_data=True)
        return _NP_SCALAR(dtype, *args)

    def load_build(self) -> None:
        """BUILD: only on what this load made -- an array (its state declares its bytes), a
        stand-in, or a dtype not used yet (simple state only) -- never on a global."""
        stack = self.stack
        if len(stack) < 2:
            raise pickle.UnpicklingError("BUILD on an empty stack")
        state, inst = stack[-1], stack[-2]
        if type(inst) is np.ndarray:
            if not isinstance(state, tuple) or len(state) not in (4, 5):
                raise pickle.UnpicklingError("BUILD of a numpy array with a malformed state")
            shape, dtype = state[-4], state[-3]
            if not isinstance(dtype, np.dtype):
                raise pickle.UnpicklingError("BUILD of a numpy array without a dtype")
            self._declare("an array's state", shape, dtype, has_data=True, skip=1)
        elif isinstance(inst, np.dtype) and self._fresh_dtypes.get(id(inst)) is inst:
            simple = isinstance(state, tuple) and len(state) in (8, 9) and state[0] in (3, 4)
            if (
                not simple
                or state[2:5] != (None, None, None)
                or state[5] not in (-1, inst.itemsize)
            ):
                raise pickle.UnpicklingError(
                    f"BUILD of numpy dtype {inst} with state {reprlib.repr(state)} refused "
                    "(byte order only: no fields, sub-arrays or item size changes)"
                )
        elif not isinstance(inst, _StandIn):
            if isinstance(inst, np.dtype):
                what = "a numpy dtype already in use"
            elif id(inst) in self._globals:
                what = f"the global {self._globals[id(inst)][1]}"
            else:
                what = f"a {type(inst).__name__}"
            raise pickle.UnpicklingError(
                f"BUILD on {what} refused (a pickle may set the state of the arrays and "
                "objects it made, nothing else)"
            )
        pickle._Unpickler.load_build(self)

    dispatch[pickle.BUILD[0]] = load_build

    # --- tuples and what gets hashed ---------------------------------------------------
    def _size(self, obj: Any) -> int:
        return self._tuple_sizes[id(obj)][1] if type(obj) is tuple else 1

    def _note_tuple(self) -> None:
        t = self.stack[-1]
        if type(t) is tuple and id(t) not in self._tuple_sizes:
            self._tuple_sizes[id(t)] = (t, 1 + sum(self._size(e) for e in t))

    def _check_keys(self, keys: Any) -> None:
        for k in keys:
            if type(k) is tuple and self._size(k) > MAX_KEY_OBJECTS:
                raise PickleLimitError(
                    f"a dict key or set element is a tuple of {self._size(k):,} objects (counting "
                    f"shared ones each time; at most {MAX_KEY_OBJECTS} allowed)"
                )

    def _set(self, items: Any = ()) -> set:
        items = list(items)
        self._check_keys(items)
        return set(items)

    def _frozenset(self, items: Any = ()) -> frozenset:
        items = list(items)
        self._check_keys(items)
        return frozenset(items)

    def _tuple_op(load: Any) -> Any:  # noqa: N805 - a decorator of the dispatch table
        def op(self: RestrictedUnpickler) -> None:
            load(self)
            self._note_tuple()

        return op

    def _keys_op(load: Any, which: str) -> Any:  # noqa: N805
        def op(self: RestrictedUnpickler) -> None:
            stack = self.stack
            if which == "setitem":
                self._check_keys(stack[-2:-1])
            elif which == "pairs":  # the items above the mark: key, value, key, value, ...
                self._check_keys(stack[::2])
            else:
                self._check_keys(stack)
            load(self)

        return op

    for _code, _load in (
        (pickle.EMPTY_TUPLE, pickle._Unpickler.load_empty_tuple),
        (pickle.TUPLE, pickle._Unpickler.load_tuple),
        (pickle.TUPLE1, pickle._Unpickler.load_tuple1),
        (pickle.TUPLE2, pickle._Unpickler.load_tuple2),
        (pickle.TUPLE3, pickle._Unpickler.load_tuple3),
    ):
        dispatch[_code[0]] = _tuple_op(_load)
    for _code, _load, _which in (
        (pickle.SETITEM, pickle._Unpickler.load_setitem, "setitem"),
        (pickle.SETITEMS, pickle._Unpickler.load_setitems, "pairs"),
        (pickle.DICT, pickle._Unpickler.load_dict, "pairs"),
        (pickle.ADDITEMS, pickle._Unpickler.load_additems, "all"),
        (pickle.FROZENSET, pickle._Unpickler.load_frozenset, "all"),
    ):
        dispatch[_code[0]] = _keys_op(_load, _which)
    del _code, _load, _which, _tuple_op, _keys_op


def _label(where: str, key: Any) -> str:
    if isinstance(key, bytes):
        key = key.decode("latin-1")
    if isinstance(key, str):
        return f"{where}.{key}" if where else key
    return f"{where}[{reprlib.repr(key)}]"


class _Resolver:
    """Replaces stand-ins (in dicts / lists / tuples, recursively) by numpy / scipy objects.

    Every object is resolved once (memoised by ``id``), so shared references cost nothing and
    stay shared; a reference to an object that is being resolved (a cycle), nesting deeper
    than ``MAX_PICKLE_DEPTH`` and a structure that expands (counting shared objects each time
    they are referenced, as numpy or a copy would) to more than ``MAX_PICKLE_OBJECTS`` objects
    are ``ValueError`` s naming the file and the field (the chain of dict keys).
    """

    def __init__(self, path: str) -> None:
        self.path = path
        self.memo: dict[int, tuple[Any, int]] = {}  # id -> (resolved object, expanded size)
        self.active: set[int] = set()

    def error(self, where: str, msg: str) -> ValueError:
        return ValueError(f"{self.path}: {where}: {msg}" if where else f"{self.path}: {msg}")

    def __call__(self, obj: Any, where: str = "", depth: int = 0) -> tuple[Any, int]:
        if not isinstance(obj, dict | list | tuple | _StandIn):
            return obj, 1
        key = id(obj)
        if key in self.memo:
            return self.memo[key]
        if key in self.active:
            raise self.error(where, f"refers to itself (a cyclic {_kind_name(obj)})")
        if depth >= MAX_PICKLE_DEPTH:
            raise self.error(where, f"nested deeper than {MAX_PICKLE_DEPTH} levels")
        self.active.add(key)
        try:
            out, size = self._build(obj, where, depth + 1)
        finally:
            self.active.discard(key)
        if size > MAX_PICKLE_OBJECTS:
            raise self.error(
                where,
                f"expands to more than {MAX_PICKLE_OBJECTS:,} objects (counting each reference "
                f"to a shared object; {size:,})",
            )
        self.memo[key] = (out, size)
        return out, size

    def _build(self, obj: Any, where: str, depth: int) -> tuple[Any, int]:
        size = 1
        if isinstance(obj, dict):
            out = {}
            for k, v in obj.items():
                out[k], n = self(v, _label(where, k), depth)
                size += n + 1
            return out, size
        if isinstance(obj, list | tuple):
            items = []
            for v in obj:
                item, n = self(v, where, depth)
                items.append(item)
                size += n
            return (items if isinstance(obj, list) else tuple(items)), size
        return self._standin(obj, where, depth)

    def _standin(self, obj: _StandIn, where: str, depth: int) -> tuple[Any, int]:
        state = obj.__dict__.get("_state", {})
        size = 1

        def get(key: str, default: Any = KeyError) -> Any:
            nonlocal size
            if key not in state:
                if default is KeyError:
                    raise self.error(where, f"pickled {obj.qualname} has no {key!r} in its state")
                return default
            value, n = self(state[key], _label(where, key), depth)
            size += n
            return value

        try:
            if obj.kind == "ch":
                out = np.array(get("x"), dtype=np.float64)
            elif obj.kind == "select":
                a = np.asarray(get("a"))
                idxs = as_array(get("idxs"), f"{where}: idxs" if where else "idxs", kind="int")
                out = a.ravel()[idxs.ravel()]
                if "preferred_shape" in state:
                    out = out.reshape(get("preferred_shape"))
            elif obj.kind == "reshape":
                out = np.asarray(get("a")).reshape(get("newshape"))
            elif obj.kind == "transpose":
                out = np.ascontiguousarray(np.transpose(np.asarray(get("a")), get("axes", None)))
            else:  # csc / csr
                out = self._sparse(obj, where, get("_shape", None) or get("shape", None), get)
        except (IndexError, TypeError) as err:
            raise self.error(where, f"cannot rebuild pickled {obj.qualname}: {err}") from None
        except ValueError as err:
            if str(err).startswith(self.path):
                raise
            raise self.error(where, f"cannot rebuild pickled {obj.qualname}: {err}") from None
        return out, size

    def _sparse(self, obj: _StandIn, where: str, shape: Any, get: Any) -> sp.csc_matrix:
        """A checked csc matrix; its declared shape is checked before anything is allocated."""
        if shape is None:
            raise self.error(where, f"pickled {obj.qualname} has no shape")
        dims = tuple(shape) if isinstance(shape, tuple | list) else None
        if (
            dims is None
            or len(dims) != 2
            or not all(isinstance(d, int | np.integer) and not isinstance(d, bool) for d in dims)
            or min(dims) < 0
        ):
            raise self.error(where, f"sparse matrix shape {shape!r} is not two sizes >= 0")
        dims = tuple(int(d) for d in dims)
        if max(dims) > MAX_SPARSE_DIM:
            raise self.error(
                where,
                f"sparse matrix shape {dims} is too large (at most {MAX_SPARSE_DIM:,} per side)",
            )
        data, indices, indptr = (np.asarray(get(k)) for k in ("data", "indices", "indptr"))
        major = dims[1] if obj.kind == "csc" else dims[0]
        if indptr.shape != (major + 1,) or data.ndim != 1 or indices.shape != data.shape:
            raise self.error(
                where,
                f"sparse matrix of shape {dims} has indptr {indptr.shape}, indices "
                f"{indices.shape} and data {data.shape} (want indptr ({major + 1},), indices "
                "and data of one length)",
            )
        cls = sp.csc_matrix if obj.kind == "csc" else sp.csr_matrix
        mat = cls((data, indices, indptr), shape=dims)
        mat.check_format(full_check=True)
        return mat.tocsc()


def _kind_name(obj: Any) -> str:
    return obj.qualname if isinstance(obj, _StandIn) else type(obj).__name__


def load_pickle(path: str | os.PathLike, what: str = "pickle") -> Any:
    """Load a (Python 2 or 3) pickle with :class:`RestrictedUnpickler`; stand-ins resolved.

    The file is read whole first (its size bounds what its arrays may declare); it must end at
    the pickle's STOP opcode.

    Raises:
        FileNotFoundError: no such file.
        RefusedGlobalError: the pickle names a global that is not allowed (nothing is run).
        PickleLimitError: it declares more than the ``MAX_*`` limits or the file's size allow
            (nothing allocated).
        ValueError: the file is not a readable pickle (truncated, corrupt, data after its
            end, a refused BUILD), is cyclic, nested too deep or expands too far (see
            :class:`_Resolver`); the message names the file.
    """
    p = require_file(path, what)
    raw = p.read_bytes()
    buf = io.BytesIO(raw)
    unpickler = RestrictedUnpickler(buf, p, size=len(raw))
    try:
        obj = unpickler.load()
    except RefusedGlobalError:
        raise
    except PickleLimitError as err:
        raise PickleLimitError(f"{p}: {err}") from None
    except Exception as err:  # corrupt data can make numpy / pickle raise anything
        raise ValueError(f"{p}: not a readable pickle ({type(err).__name__}: {err})") from None
    end = buf.tell()
    frame = unpickler._unframer.current_frame  # protocol 4+: the rest of the last frame
    if frame is not None:
        end -= len(frame.getbuffer()) - frame.tell()
    if end != len(raw):
        raise ValueError(
            f"{p}: {len(raw) - end:,} bytes after the pickle's end (its STOP opcode at offset "
            f"{end - 1}): not a single pickle"
        )
    return _Resolver(str(p))(obj)[0]


# --- the model ----------------------------------------------------------------------------
@dataclass
class ManoModelData:
    """A MANO-format model (right hand), checked on construction.

    Attributes:
        v_template: (V, 3) float64, metres.
        f: (F, 3) int64 triangles.
        weights: (V, 16) skinning weights (rows sum to 1).
        J_regressor: (16, V) ``scipy.sparse.csc_matrix``.
        kintree_table: (2, 16) int64; row 0 the parents (root value as stored), row 1 the ids.
        shapedirs: (V, 3, S).
        posedirs: (V, 3, 135).
        hands_components: (45, 45) pose PCA basis (rows = components).
        hands_mean: (45,) mean hand pose.
        J: (16, 3) rest joints.
        bs_style: ``'lbs'``.
        bs_type: ``'lrotmin'``.
        hands_coeffs: (N, 45) training pose coefficients, or None.
        tip_vertex_ids: (5,) int64 thumb..pinky tip vertices, or None (see module doc).
    """

    v_template: np.ndarray
    f: np.ndarray
    weights: np.ndarray
    J_regressor: sp.csc_matrix
    kintree_table: np.ndarray
    shapedirs: np.ndarray
    posedirs: np.ndarray
    hands_components: np.ndarray
    hands_mean: np.ndarray
    J: np.ndarray
    bs_style: str = "lbs"
    bs_type: str = "lrotmin"
    hands_coeffs: np.ndarray | None = None
    tip_vertex_ids: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.validate("ManoModelData")

    @property
    def num_vertices(self) -> int:
        return int(self.v_template.shape[0])

    @property
    def num_betas(self) -> int:
        return int(self.shapedirs.shape[2])

    @property
    def parents(self) -> np.ndarray:
        """(16,) int64 parent of each joint, -1 for the root."""
        out = self.kintree_table[0].copy()
        out[0] = -1
        return out

    def validate(self, where: str) -> None:
        """Coerce dtypes and check shapes and consistency; errors start with ``where``."""
        j = NUM_MANO_JOINTS
        self.v_template = as_array(self.v_template, f"{where}: v_template", (None, 3))
        nv = self.v_template.shape[0]
        self.f = as_array(self.f, f"{where}: f", (None, 3), kind="int")
        if self.f.size and (self.f.min() < 0 or self.f.max() >= nv):
            raise ValueError(f"{where}: f has vertex indices outside [0, {nv})")
        self.weights = as_array(self.weights, f"{where}: weights", (nv, j))
        if self.weights.size and self.weights.min() < -1e-6:
            vert, joint = np.unravel_index(int(self.weights.argmin()), self.weights.shape)
            raise ValueError(
                f"{where}: weights must be >= 0; vertex {vert}, joint {joint} has "
                f"{self.weights[vert, joint]:.6g}"
            )
        if self.weights.size and np.abs(self.weights.sum(1) - 1.0).max() > 1e-3:
            worst = int(np.abs(self.weights.sum(1) - 1.0).argmax())
            raise ValueError(
                f"{where}: weights rows must sum to 1; vertex {worst} sums to "
                f"{self.weights[worst].sum():.6f}"
            )
        reg = self.J_regressor
        if not sp.issparse(reg):
            reg = sp.csc_matrix(as_array(reg, f"{where}: J_regressor", (j, nv)))
        if tuple(reg.shape) != (j, nv):  # checked before any conversion allocates
            raise ValueError(f"{where}: J_regressor: expected shape ({j}, {nv}), got {reg.shape}")
        reg = sp.csc_matrix(reg, dtype=np.float64)
        if not np.isfinite(reg.data).all():
            raise ValueError(f"{where}: J_regressor contains NaN or inf")
        empty = np.flatnonzero(np.asarray(abs(reg).sum(axis=1)).ravel() == 0)
        if empty.size:
            raise ValueError(
                f"{where}: J_regressor rows {empty.tolist()} are all zero (those joints would "
                "sit at the origin whatever the mesh)"
            )
        self.J_regressor = reg
        self.kintree_table = as_array(
            self.kintree_table, f"{where}: kintree_table", (2, j), kind="int"
        )
        if not np.array_equal(self.parents[1:], MANO_PARENTS[1:]):
            raise ValueError(
                f"{where}: kintree_table parents {self.parents.tolist()} are not MANO's "
                f"{MANO_PARENTS.tolist()}"
            )
        if not np.array_equal(self.kintree_table[1], np.arange(j)):
            raise ValueError(f"{where}: kintree_table row 1 must be the joint ids 0..15")
        self.shapedirs = as_array(self.shapedirs, f"{where}: shapedirs", (nv, 3, None))
        self.posedirs = as_array(self.posedirs, f"{where}: posedirs", (nv, 3, _NUM_POSE_FEATURE))
        self.hands_components = as_array(
            self.hands_components, f"{where}: hands_components", (None, _NUM_HAND_POSE)
        )
        self.hands_mean = as_vector(self.hands_mean, f"{where}: hands_mean", _NUM_HAND_POSE)
        self.J = as_array(self.J, f"{where}: J", (j, 3))
        for key in ("bs_style", "bs_type"):
            value = getattr(self, key)
            if isinstance(value, bytes):
                value = value.decode("latin-1")
            if not isinstance(value, str):
                raise ValueError(f"{where}: {key} must be a string, got {type(value).__name__}")
            setattr(self, key, value)
        if self.hands_coeffs is not None:
            self.hands_coeffs = as_array(
                self.hands_coeffs, f"{where}: hands_coeffs", (None, self.hands_components.shape[0])
            )
        if self.tip_vertex_ids is not None:
            tips = as_vector(self.tip_vertex_ids, f"{where}: tip_vertex_ids", 5, kind="int")
            if tips.min() < 0 or tips.max() >= nv:
                raise ValueError(f"{where}: tip_vertex_ids outside [0, {nv})")
            self.tip_vertex_ids = tips

    def to_dict(self) -> dict[str, Any]:
        """The MANO pickle dict (plain numpy, csc J_regressor; optional keys only if set)."""
        out: dict[str, Any] = {
            "v_template": self.v_template,
            "f": self.f,
            "weights": self.weights,
            "J_regressor": self.J_regressor,
            "kintree_table": self.kintree_table,
            "shapedirs": self.shapedirs,
            "posedirs": self.posedirs,
            "hands_components": self.hands_components,
            "hands_mean": self.hands_mean,
            "J": self.J,
            "bs_style": self.bs_style,
            "bs_type": self.bs_type,
        }
        if self.hands_coeffs is not None:
            out["hands_coeffs"] = self.hands_coeffs
        if self.tip_vertex_ids is not None:
            out["tip_vertex_ids"] = self.tip_vertex_ids
        return out


_REQUIRED = (
    "v_template",
    "f",
    "weights",
    "J_regressor",
    "kintree_table",
    "shapedirs",
    "posedirs",
    "hands_components",
    "hands_mean",
    "J",
    "bs_style",
    "bs_type",
)


def load_mano_model(path: str | os.PathLike) -> ManoModelData:
    """Read a MANO-format model pickle (the real ``MANO_RIGHT.pkl`` or one we wrote).

    Raises:
        FileNotFoundError: no such file.
        RefusedGlobalError: the pickle names a disallowed global (nothing is executed).
        ValueError: not a dict, a missing key, or a field of the wrong shape / type; the
            message names the file and the key.
    """
    p = Path(path)
    raw = load_pickle(p, "MANO model file")
    if not isinstance(raw, dict):
        raise ValueError(f"{p}: expected a dict of MANO model fields, got {type(raw).__name__}")
    missing = [k for k in _REQUIRED if k not in raw]
    if missing:
        raise ValueError(f"{p}: missing MANO model key(s) {missing}")
    fields = {k: raw[k] for k in _REQUIRED}
    fields["hands_coeffs"] = raw.get("hands_coeffs")
    tips = raw.get("tip_vertex_ids")
    v_template = np.asarray(raw["v_template"])
    if tips is None and v_template.ndim == 2 and v_template.shape[0] == MANO_NUM_VERTICES:
        tips = MANO_RIGHT_TIP_VERTEX_IDS.copy()
    fields["tip_vertex_ids"] = tips
    data = ManoModelData.__new__(ManoModelData)
    for k, v in fields.items():
        setattr(data, k, v)
    data.validate(str(p))
    return data


def save_mano_model(path: str | os.PathLike, data: ManoModelData) -> Path:
    """Write ``data`` as a protocol-2 MANO pickle (plain numpy + csc matrix), atomically."""
    if not isinstance(data, ManoModelData):
        raise ValueError(f"save_mano_model: expected ManoModelData, got {type(data).__name__}")
    data.validate(f"save_mano_model({path})")
    with atomic_open(path, "wb") as fh:
        pickle.dump(data.to_dict(), fh, protocol=2)
    return Path(path)
