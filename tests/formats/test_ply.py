"""PLY reader / writer: round trips, hand-built files of every encoding, corrupt input."""

from __future__ import annotations

import struct

import numpy as np
import pytest
import trimesh

from phrit.formats.ply import read_ply, write_ply

F32_EPS = 1e-6  # relative precision of float32 coordinates (values here are O(1))


@pytest.fixture
def cloud():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(50, 3))
    n = rng.normal(size=(50, 3))
    return v, n / np.linalg.norm(n, axis=1, keepdims=True)


@pytest.mark.parametrize("binary", [True, False])
def test_mesh_round_trip(tmp_path, cloud, binary):
    v, n = cloud
    f = np.array([[0, 1, 2], [2, 3, 4], [49, 0, 7]])
    red = np.arange(50, dtype=np.uint8)
    path = write_ply(tmp_path / "m.ply", v, f, n, binary=binary, vertex_properties={"red": red})
    m = read_ply(path)
    assert m.vertices.dtype == np.float64 and m.faces.dtype == np.int64
    np.testing.assert_allclose(m.vertices, v, atol=F32_EPS * 4)
    np.testing.assert_allclose(m.normals, n, atol=F32_EPS)
    np.testing.assert_array_equal(m.faces, f)
    np.testing.assert_array_equal(m.vertex_properties["red"], red)
    assert m.vertex_properties["red"].dtype == np.uint8


@pytest.mark.parametrize("binary", [True, False])
def test_double_precision_round_trip_is_exact(tmp_path, cloud, binary):
    v, n = cloud
    m = read_ply(write_ply(tmp_path / "d.ply", v, normals=n, binary=binary, double=True))
    np.testing.assert_array_equal(m.vertices, v)
    np.testing.assert_array_equal(m.normals, n)


def test_point_cloud_keeps_normals_and_has_no_faces(tmp_path, cloud):
    v, n = cloud
    m = read_ply(write_ply(tmp_path / "pc.ply", v, normals=n))
    assert m.faces is None
    assert m.normals.shape == (50, 3)
    np.testing.assert_allclose(np.linalg.norm(m.normals, axis=1), 1.0, atol=1e-6)


def test_ascii_polygons_are_fan_triangulated(tmp_path):
    text = (
        "ply\nformat ascii 1.0\ncomment made by hand\n"
        "element vertex 5\nproperty float x\nproperty float y\nproperty float z\n"
        "element face 2\nproperty list uchar int vertex_indices\nend_header\n"
        "0 0 0\n1 0 0\n1 1 0\n0 1 0\n0.5 2 0\n"
        "4 0 1 2 3\n5 0 1 2 4 3\n"
    )
    (tmp_path / "poly.ply").write_text(text)
    m = read_ply(tmp_path / "poly.ply")
    assert m.comments == ["made by hand"]
    np.testing.assert_array_equal(m.faces, [[0, 1, 2], [0, 2, 3], [0, 1, 2], [0, 2, 4], [0, 4, 3]])
    np.testing.assert_array_equal(m.vertices[4], [0.5, 2.0, 0.0])


def _big_endian_quad_file() -> bytes:
    header = (
        b"ply\nformat binary_big_endian 1.0\nelement vertex 4\n"
        b"property double x\nproperty double y\nproperty double z\nproperty uchar red\n"
        b"element face 1\nproperty list uchar uint vertex_index\n"
        b"element edge 1\nproperty int vertex1\nproperty int vertex2\nend_header\n"
    )
    verts = [(0.0, 0.0, 0.0, 10), (1.0, 0.0, 0.0, 20), (1.0, 1.0, 0.0, 30), (0.0, 1.0, 0.5, 40)]
    body = b"".join(struct.pack(">dddB", *row) for row in verts)
    body += struct.pack(">B4I", 4, 0, 1, 2, 3)
    body += struct.pack(">ii", 0, 2)
    return header + body


def test_big_endian_binary_with_other_elements(tmp_path):
    (tmp_path / "be.ply").write_bytes(_big_endian_quad_file())
    m = read_ply(tmp_path / "be.ply")
    np.testing.assert_array_equal(m.vertices[3], [0.0, 1.0, 0.5])
    np.testing.assert_array_equal(m.vertex_properties["red"], [10, 20, 30, 40])
    np.testing.assert_array_equal(m.faces, [[0, 1, 2], [0, 2, 3]])
    assert m.normals is None


def test_binary_mixed_polygon_sizes(tmp_path):
    header = (
        b"ply\nformat binary_little_endian 1.0\nelement vertex 5\n"
        b"property float x\nproperty float y\nproperty float z\n"
        b"element face 2\nproperty list uchar int vertex_indices\nend_header\n"
    )
    body = np.arange(15, dtype="<f4").tobytes()
    body += struct.pack("<B3i", 3, 0, 1, 2) + struct.pack("<B4i", 4, 1, 2, 3, 4)
    (tmp_path / "mix.ply").write_bytes(header + body)
    m = read_ply(tmp_path / "mix.ply")
    np.testing.assert_array_equal(m.faces, [[0, 1, 2], [1, 2, 3], [1, 3, 4]])
    np.testing.assert_array_equal(m.vertices[4], [12, 13, 14])


def test_interoperates_with_trimesh(tmp_path):
    box = trimesh.creation.box(extents=(0.1, 0.2, 0.3))
    for enc in ("binary", "ascii"):
        path = tmp_path / f"box_{enc}.ply"
        box.export(path, encoding=enc)
        m = read_ply(path)
        np.testing.assert_allclose(m.vertices, box.vertices, atol=1e-7)
        np.testing.assert_array_equal(m.faces, box.faces)
    ours = write_ply(tmp_path / "ours.ply", box.vertices, box.faces)
    back = trimesh.load(ours, process=False)
    np.testing.assert_array_equal(back.faces, box.faces)
    assert back.is_watertight


def test_truncated_binary_names_file_and_counts(tmp_path, cloud):
    v, n = cloud
    path = write_ply(tmp_path / "cut.ply", v[:4], normals=n[:4])
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) - 10])  # 4 rows of 24 bytes; drop part of the last one
    with pytest.raises(
        ValueError, match=r"cut\.ply: truncated: element 'vertex' expects 4 rows, found 3"
    ):
        read_ply(path)


def test_truncated_faces(tmp_path, cloud):
    v, _ = cloud
    path = write_ply(tmp_path / "tf.ply", v, np.array([[0, 1, 2], [1, 2, 3], [2, 3, 4]]))
    raw = path.read_bytes()
    path.write_bytes(raw[:-5])
    with pytest.raises(
        ValueError, match=r"tf\.ply: truncated: element 'face' expects 3 rows, found 2"
    ):
        read_ply(path)


def test_truncated_ascii(tmp_path):
    text = (
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
        "property float z\nend_header\n0 0 0\n1 1 1\n"
    )
    (tmp_path / "ta.ply").write_text(text)
    with pytest.raises(
        ValueError, match=r"ta\.ply: truncated: element 'vertex' expects 3 rows, found 2"
    ):
        read_ply(tmp_path / "ta.ply")


def test_missing_file():
    with pytest.raises(FileNotFoundError, match="nowhere.ply"):
        read_ply("/nonexistent/nowhere.ply")


def test_bad_face_index_and_header(tmp_path):
    text = (
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
        "property float z\nelement face 1\nproperty list uchar int vertex_indices\n"
        "end_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n"
    )
    (tmp_path / "bad.ply").write_text(text)
    with pytest.raises(ValueError, match=r"bad\.ply: face vertex index 7 out of range for 3"):
        read_ply(tmp_path / "bad.ply")
    (tmp_path / "hdr.ply").write_text("ply\nformat binary_middle_endian 1.0\nend_header\n")
    with pytest.raises(ValueError, match=r"hdr\.ply: header line 2.*unknown format"):
        read_ply(tmp_path / "hdr.ply")
    (tmp_path / "noxyz.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n"
    )
    with pytest.raises(ValueError, match=r"noxyz\.ply: vertex element has no property y/z"):
        read_ply(tmp_path / "noxyz.ply")


def test_writer_rejects_bad_input(tmp_path):
    with pytest.raises(ValueError, match=r"vertices: expected shape \(\*, 3\)"):
        write_ply(tmp_path / "x.ply", np.zeros((4, 2)))
    with pytest.raises(ValueError, match="face index out of range"):
        write_ply(tmp_path / "x.ply", np.zeros((3, 3)), np.array([[0, 1, 3]]))
    assert not (tmp_path / "x.ply").exists()


def test_ascii_value_out_of_range_for_its_type(tmp_path):
    text = (
        "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
        "property float z\nproperty uchar red\nend_header\n0 0 0 255\n1 1 1 300\n"
    )
    (tmp_path / "range.ply").write_text(text)
    with pytest.raises(
        ValueError, match=r"range\.ply: element 'vertex': value 300 is not a valid uint8"
    ):
        read_ply(tmp_path / "range.ply")


# --- Broken and hostile PLY files: the header end, comments, data beyond the declared counts. ----
HEAD = "ply\nformat {fmt} 1.0\n{comments}element vertex {nv}\nproperty float x\nproperty float y\n"
HEAD += "property float z\nelement face {nf}\nproperty list uchar int vertex_indices\nend_header\n"

VERTS = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
FACES = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 1]])


def _binary(nf_declared: int, comments: str = "", extra: bytes = b"") -> bytes:
    head = HEAD.format(fmt="binary_little_endian", comments=comments, nv=4, nf=nf_declared)
    body = VERTS.astype("<f4").tobytes()
    for f in FACES:
        body += struct.pack("<B3i", 3, *f)
    return head.encode() + body + extra


def _ascii(nf_declared: int, extra: str = "") -> str:
    head = HEAD.format(fmt="ascii", comments="", nv=4, nf=nf_declared)
    body = "".join(" ".join(f"{x:g}" for x in v) + "\n" for v in VERTS)
    body += "".join("3 " + " ".join(map(str, f)) + "\n" for f in FACES)
    return head + body + extra


@pytest.mark.parametrize(
    "comment", ["end_header", "see end_header below", "xend_headerx", "end_header of a scanner"]
)
def test_comment_mentioning_end_header_in_a_binary_file(tmp_path, comment):
    path = tmp_path / "c.ply"
    path.write_bytes(_binary(3, comments=f"comment {comment}\n"))
    m = read_ply(path)
    np.testing.assert_array_equal(m.vertices, VERTS)  # not garbage read from the header
    np.testing.assert_array_equal(m.faces, FACES)
    assert m.comments == [comment]


def test_obj_info_mentioning_end_header(tmp_path):
    path = tmp_path / "o.ply"
    path.write_bytes(_binary(3, comments="obj_info end_header\n"))
    np.testing.assert_array_equal(read_ply(path).vertices, VERTS)


def test_crlf_header_still_reads(tmp_path):
    path = tmp_path / "crlf.ply"
    raw = _binary(3)
    head, body = raw.split(b"end_header\n", 1)
    path.write_bytes(head.replace(b"\n", b"\r\n") + b"end_header\r\n" + body)
    np.testing.assert_array_equal(read_ply(path).faces, FACES)


def test_header_without_an_end_header_line(tmp_path):
    path = tmp_path / "noend.ply"
    path.write_bytes(b"ply\nformat ascii 1.0\ncomment end_header\nelement vertex 0\n")
    with pytest.raises(ValueError, match=r"noend\.ply: PLY header has no 'end_header' line"):
        read_ply(path)


@pytest.mark.parametrize("binary", [True, False])
def test_writer_refuses_comments_that_would_break_the_header(tmp_path, binary):
    for bad in ("a\nb", "a\rb", "end_header", "x end_header y"):
        with pytest.raises(ValueError, match="write_ply: comment"):
            write_ply(tmp_path / "w.ply", VERTS, FACES, binary=binary, comments=[bad])
        assert not (tmp_path / "w.ply").exists()
    with pytest.raises(ValueError, match="write_ply: comment .* ASCII"):
        write_ply(tmp_path / "w.ply", VERTS, FACES, binary=binary, comments=["Größe"])
    # A plain comment still round-trips.
    m = read_ply(write_ply(tmp_path / "w.ply", VERTS, FACES, binary=binary, comments=["ok"]))
    assert m.comments == ["ok"]


def test_binary_with_more_faces_than_declared(tmp_path):
    path = tmp_path / "under.ply"
    path.write_bytes(_binary(2))
    with pytest.raises(ValueError, match=r"under\.ply: 13 bytes after the last element 'face'"):
        read_ply(path)


def test_binary_with_trailing_garbage(tmp_path):
    path = tmp_path / "tail.ply"
    path.write_bytes(_binary(3, extra=b"\x00"))
    with pytest.raises(ValueError, match=r"tail\.ply: 1 bytes after the last element 'face'"):
        read_ply(path)


def test_ascii_with_more_faces_than_declared(tmp_path):
    path = tmp_path / "under.ply"
    path.write_text(_ascii(2))
    with pytest.raises(ValueError, match=r"under\.ply: 4 values after the last element 'face'"):
        read_ply(path)


def test_ascii_with_more_vertices_than_declared_and_no_faces(tmp_path):
    path = tmp_path / "pts.ply"
    text = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
    text += "property float z\nend_header\n0 0 0\n1 1 1\n2 2 2\n"
    path.write_text(text)
    with pytest.raises(ValueError, match=r"pts\.ply: 3 values after the last element 'vertex'"):
        read_ply(path)


def test_ascii_trailing_blank_lines_are_fine(tmp_path):
    path = tmp_path / "blank.ply"
    path.write_text(_ascii(3, extra="\n\n  \n"))
    np.testing.assert_array_equal(read_ply(path).faces, FACES)


@pytest.mark.parametrize("binary", [True, False])
def test_own_files_read_back_exactly(tmp_path, binary):
    m = read_ply(write_ply(tmp_path / "rt.ply", VERTS, FACES, binary=binary))
    np.testing.assert_array_equal(m.faces, FACES)
