"""Broken and hostile PLY files: the header end, comments, data beyond the declared counts."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from phrit.formats.ply import read_ply, write_ply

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
