"""Hostile MANO pickles and PLY files: refused with a one-line ValueError naming the file.

The pickles are written opcode by opcode (``pickle`` would never produce them): arrays declared
through ``numpy.ndarray(shape, dtype)`` with no data, a BUILD that rewrites a function of the
reader, data after STOP; plus what the reader must still accept (a protocol-5 pickle).
"""

from __future__ import annotations

import pickle
import struct
import tracemalloc

import numpy as np
import pytest

from phrit.formats import mano_model
from phrit.formats.mano_model import load_mano_model, load_pickle
from phrit.formats.ply import read_ply
from tests.helpers import fake_chumpy, model_fields


# --- opcodes ---------------------------------------------------------------------------------
def _str(text: str) -> bytes:
    """BINUNICODE ``text``."""
    raw = text.encode()
    return b"X" + struct.pack("<I", len(raw)) + raw


def _int(value: int) -> bytes:
    """BININT, or LONG1 for a value outside int32."""
    if -(2**31) <= value < 2**31:
        return b"J" + struct.pack("<i", value)
    raw = pickle.encode_long(value)
    return b"\x8a" + bytes([len(raw)]) + raw


def _ndarray_call(shape: tuple[int, ...], dtype: str) -> bytes:
    """Push ``numpy.ndarray(shape, dtype)``: an array declared without any data."""
    dims = b"(" + b"".join(_int(d) for d in shape) + b"t"
    return b"cnumpy\nndarray\n" + dims + _str(dtype) + b"\x86R"


def _dict_of(items: dict[str, bytes]) -> bytes:
    """A protocol-2 pickle of ``{key: <the value pushed by the opcodes>}``."""
    body = b"".join(_str(k) + v for k, v in items.items())
    return b"\x80\x02}(" + body + b"u."


def _model_with(field: str, opcodes: bytes) -> bytes:
    """A valid (tiny) MANO model pickle whose ``field`` is pushed by ``opcodes`` instead."""
    raw = model_fields()
    raw[field] = "PLACEHOLDER"
    head, tail = pickle.dumps(raw, protocol=2).split(_str("PLACEHOLDER"), 1)
    return head + opcodes + tail


@pytest.fixture
def traced_peak():
    """Run a block under tracemalloc (numpy reports its buffers to it); returns the peak."""

    def run(fn, *args):
        tracemalloc.start()
        try:
            fn(*args)
        finally:
            peak = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
            run.peak = peak

    return run


# --- item 5: arrays without data ---------------------------------------------------------------
def test_arrays_declared_without_data_are_refused_before_allocating(tmp_path, traced_peak):
    # Four 256 MiB arrays in a file of a few hundred bytes: each is under MAX_ARRAY_BYTES.
    blob = _dict_of({f"a{i}": _ndarray_call((2**25,), "f8") for i in range(4)})
    path = tmp_path / "bomb.pkl"
    path.write_bytes(blob)
    size = path.stat().st_size
    assert size < 1000 and 4 * 2**28 > 1000 * size
    with pytest.raises(ValueError) as err:
        traced_peak(load_pickle, path)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(f"{path}: a0: ")
    assert "shape (33554432,)" in msg and "float64" in msg
    assert "268,435,456 bytes" in msg and f"{size:,} bytes" in msg
    assert traced_peak.peak < 2**24  # nothing of the declared size was allocated


def test_int8_faces_without_data_do_not_load_as_a_model(tmp_path, traced_peak):
    # Unfixed, this loaded as a valid model with 2**20 all-zero faces.
    path = tmp_path / "zero_faces.pkl"
    path.write_bytes(_model_with("f", _ndarray_call((2**20, 3), "i1")))
    with pytest.raises(ValueError, match=r"zero_faces\.pkl: f: .*shape \(1048576, 3\).*int8"):
        traced_peak(load_mano_model, path)
    assert traced_peak.peak < 2**24


def test_arrays_sharing_one_buffer_count_each_time(tmp_path):
    """A 4 KiB buffer referenced by 1000 arrays: 4 MB of arrays from a ~66 KB file."""
    one = pickle.dumps(np.zeros(512), protocol=2)[2:-1]  # the opcodes of one array, memo 0..
    # Re-BUILD fresh empty arrays from the first array's state (memo 20: BINPUT of the state).
    state_put = one.rindex(b"q\x14")
    assert one[state_put + 2 : state_put + 3] == b"b"
    again = b"cnumpy.core.multiarray\n_reconstruct\ncnumpy\nndarray\nK\x00\x85U\x01b\x87Rh\x14b"
    blob = b"\x80\x02](" + one + again * 1000 + b"e."
    path = tmp_path / "shared.pkl"
    path.write_bytes(blob)
    assert path.stat().st_size < 100_000
    with pytest.raises(ValueError, match=r"shared\.pkl: .*shape \(512,\).*more than the file"):
        load_pickle(path)
    # One array referenced three times is one array: it loads (and stays shared).
    path.write_bytes(pickle.dumps([np.zeros(512)] * 3, protocol=2))
    out = load_pickle(path)
    assert len(out) == 3 and out[0] is out[2] and np.array_equal(out[0], np.zeros(512))


# --- item 11: what must still load, and what must not ------------------------------------------
def test_a_protocol_5_model_pickle_loads(tmp_path):
    raw = model_fields()
    path = tmp_path / "p5.pkl"
    path.write_bytes(pickle.dumps(raw, protocol=5))
    data = load_mano_model(path)
    for key in ("v_template", "f", "weights", "shapedirs", "posedirs", "J", "hands_mean"):
        np.testing.assert_array_equal(getattr(data, key), raw[key], err_msg=key)
    np.testing.assert_array_equal(data.J_regressor.toarray(), raw["J_regressor"].toarray())


def test_protocol_5_buffer_of_the_wrong_size_is_refused(tmp_path):
    blob = pickle.dumps(np.arange(4.0), protocol=5)
    assert b"\x96\x20\x00\x00\x00\x00\x00\x00\x00" in blob  # BYTEARRAY8 of 32 bytes
    blob = blob.replace(b"\x96\x20", b"\x96\x18", 1).replace(b"\x00" * 8, b"", 1)
    path = tmp_path / "p5short.pkl"
    path.write_bytes(blob)
    with pytest.raises(ValueError, match=r"p5short\.pkl: .*protocol-5 buffer of 24 bytes .*32"):
        load_pickle(path)


def _probe_float_default(tmp_path) -> np.dtype:
    """The dtype a later, harmless file gets from ``numpy.ndarray((0,))`` (float64)."""
    probe = tmp_path / "probe.pkl"
    probe.write_bytes(b"\x80\x02cnumpy\nndarray\nK\x00\x85\x85R.")
    return load_pickle(probe).dtype


@pytest.mark.parametrize(
    "target",
    [b"cnumpy\nndarray\n", b"cnumpy.core.multiarray\n_reconstruct\n", b"c__builtin__\nobject\n"],
)
def test_build_cannot_change_the_reader_for_later_files(tmp_path, target):
    # BUILD(obj, (None, {"__defaults__": (dtype('int8'),)})): setattr on the reader's function.
    slots = b"}" + _str("__defaults__") + b"cnumpy\ndtype\n" + _str("i1") + b"\x85R\x85s"
    blob = b"\x80\x02" + target + b"N" + slots + b"\x86b."
    path = tmp_path / "build.pkl"
    path.write_bytes(blob)
    saved = {k: getattr(v, "__defaults__", None) for k, v in mano_model._ALLOWED.items()}
    try:
        with pytest.raises(ValueError, match=r"build\.pkl: .*BUILD"):
            load_pickle(path)
        assert _probe_float_default(tmp_path) == np.float64
    finally:  # an unfixed reader was changed for the rest of the session: undo it
        for k, v in mano_model._ALLOWED.items():
            if hasattr(v, "__defaults__"):
                v.__defaults__ = saved[k]


def test_build_of_a_dtype_after_it_was_used_is_refused(tmp_path):
    """A dtype's state (e.g. its item size) may not change under an array that uses it."""
    dt = b"cnumpy\ndtype\n" + _str("V8") + b"\x89\x88\x87Rq\x01"  # dtype('V8', False, True)
    arr = b"cnumpy\nndarray\nK\x00\x85h\x01\x86R"  # ndarray((0,), that dtype)
    state = b"(K\x03" + _str("|") + b"NNNJ\x00\x00\x00\x40K\x01K\x00tb"  # elsize 2**30
    path = tmp_path / "dtype.pkl"
    path.write_bytes(b"\x80\x02" + dt + b"0" + arr + b"h\x01" + state + b"\x86.")
    with pytest.raises(ValueError, match=r"dtype\.pkl: .*BUILD"):
        load_pickle(path)


def test_data_after_stop_is_refused(tmp_path):
    good = pickle.dumps(model_fields(), protocol=2)
    path = tmp_path / "trailing.pkl"
    path.write_bytes(good + b"\x80\x02cos\nsystem\n.")
    with pytest.raises(ValueError, match=rf"trailing\.pkl: .*after .*offset {len(good) - 1}"):
        load_mano_model(path)
    framed = pickle.dumps(model_fields(), protocol=4)
    path.write_bytes(framed + b"junk")
    with pytest.raises(ValueError, match=rf"trailing\.pkl: 4 bytes after .*{len(framed) - 1}"):
        load_mano_model(path)


def test_float_indices_of_a_chumpy_select_are_refused(tmp_path, monkeypatch):
    raw = model_fields()
    with monkeypatch.context() as m:
        ch, select = fake_chumpy(m)
        flat = ch(raw["hands_components"].ravel())
        raw["hands_components"] = select(flat, np.arange(45 * 45) + 0.5, (45, 45))
        path = tmp_path / "select.pkl"
        path.write_bytes(pickle.dumps(raw, protocol=2))
    with pytest.raises(ValueError, match=r"select\.pkl: hands_components.*non-integ"):
        load_mano_model(path)


# --- PLY ---------------------------------------------------------------------------------------
PLY_HEAD = (
    b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n"
    b"property float y\nproperty float z\nelement face 1\n"
    b"property list uint int vertex_indices\nend_header\n"
)


def test_ply_list_count_beyond_the_file_names_the_file(tmp_path):
    verts = np.eye(3, dtype="<f4").tobytes()
    path = tmp_path / "count.ply"
    path.write_bytes(PLY_HEAD + verts + struct.pack("<I", 0xFFFFFFF0) + b"\x00" * 12)
    with pytest.raises(ValueError) as err:
        read_ply(path)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(f"{path}: ")
    assert "'face'" in msg and "4294967280" in msg


@pytest.mark.parametrize("text", [b"element vertex 99999999999999999999\n", b"element blob 5\n"])
def test_ply_element_counts_are_bounded_by_the_file(tmp_path, text):
    head = PLY_HEAD.replace(b"element vertex 3\n", text + b"element vertex 3\n")
    if text.startswith(b"element vertex"):
        head = PLY_HEAD.replace(b"element vertex 3\n", text)
    path = tmp_path / "elements.ply"
    path.write_bytes(head + np.eye(3, dtype="<f4").tobytes() + struct.pack("<I3i", 3, 0, 1, 2))
    with pytest.raises(ValueError, match=r"elements\.ply: element '(vertex|blob)' declares"):
        read_ply(path)


@pytest.mark.parametrize("binary", [True, False])
def test_ply_float_face_indices(tmp_path, binary):
    """Float vertex indices: exactly integral values are read, others refused (not truncated)."""
    head = PLY_HEAD.replace(b"list uint int", b"list uchar float")
    if not binary:
        head = head.replace(b"binary_little_endian", b"ascii")
    for corners, ok in (((0.0, 1.0, 2.0), True), ((0.0, 1.0, 1.5), False)):
        if binary:
            body = np.eye(3, dtype="<f4").tobytes() + struct.pack("<B3f", 3, *corners)
        else:
            body = b"1 0 0\n0 1 0\n0 0 1\n3 " + " ".join(map(str, corners)).encode() + b"\n"
        path = tmp_path / "floatface.ply"
        path.write_bytes(head + body)
        if ok:
            np.testing.assert_array_equal(read_ply(path).faces, [[0, 1, 2]])
        else:
            with pytest.raises(ValueError, match=r"floatface\.ply: face 0 .*1\.5.*not an integer"):
                read_ply(path)
