"""PLY meshes and point clouds: a numpy reader and writer (ascii, binary little / big endian).

Shape letters: ``V`` vertices, ``F`` triangles (after triangulation), ``P`` corners of a polygon.

Why our own parser: trimesh drops the normals of a point cloud, and the scans are point
clouds with normals (the open hand world) or triangle meshes (the real MANO scans).

Conventions and choices:

* Vertices come back as ``float64`` whatever the file's type; ``x, y, z`` are required.
  ``nx, ny, nz`` (all three) become ``normals``; every other per-vertex property is kept in
  ``vertex_properties`` under its name, in the file's dtype (e.g. ``red`` as uint8).
* Faces are read from the ``face`` element's ``vertex_indices`` (or ``vertex_index``) list;
  a polygon with P > 3 corners is triangulated as a fan ``(c0, c_k, c_k+1)``, k = 1..P-2, so
  the winding is kept; a face with fewer than 3 corners is an error. Faces are ``int64``;
  a list of ``float`` / ``double`` indices is read only if every value is exactly integral
  (``2.0``), otherwise it is an error naming the face (never truncated).
  Other elements (``edge``, ``material``, ...) are parsed past and dropped.
* The header ends at the first line that *is* ``end_header`` (a comment may mention the word).
* A file with fewer rows than its header announces raises ``ValueError`` naming the file, the
  element and how many rows were expected vs found; so does one with more data than announced
  (bytes, or ascii values, after the last element: an undercounted element or trailing data),
  naming the last element. Face indices out of range and non-finite vertices are errors too.
  Every count is bounded by the file before anything is allocated: an element may not declare
  more rows than the bytes after the header (or rows without properties), a binary list more
  items than the file's bytes, an ascii list more than the values left; each is a
  ``ValueError`` naming the file and the element.
  Units are whatever the file holds (the project writes metres).
* The writer writes ``float`` (float32) coordinates by default (``double=True`` for float64),
  faces as ``list uchar int vertex_indices``, binary little endian by default, atomically.
  Comments must be single ASCII lines without the word ``end_header``.
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from phrit.formats._checks import as_array, atomic_open, require_file

__all__ = ["PlyMesh", "read_ply", "write_ply"]

# PLY scalar type names -> numpy dtypes (both spellings of the spec).
_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip
_NUMPY_TO_PLY = {
    "i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort",
    "i4": "int", "u4": "uint", "f4": "float", "f8": "double",
}  # fmt: skip
_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}


@dataclass
class PlyMesh:
    """A PLY file's geometry.

    Attributes:
        vertices: (V, 3) float64.
        faces: (F, 3) int64 triangles, or None when the file has no ``face`` element.
        normals: (V, 3) float64 (``nx, ny, nz``), or None.
        vertex_properties: other per-vertex properties, name -> (V,) array (file dtype).
        comments: the header's ``comment`` lines (without the keyword).
    """

    vertices: np.ndarray
    faces: np.ndarray | None = None
    normals: np.ndarray | None = None
    vertex_properties: dict[str, np.ndarray] = field(default_factory=dict)
    comments: list[str] = field(default_factory=list)


@dataclass
class _Prop:
    name: str
    dtype: str  # numpy type code (item type for lists)
    count_dtype: str | None = None  # set for list properties

    @property
    def is_list(self) -> bool:
        return self.count_dtype is not None


@dataclass
class _Element:
    name: str
    count: int
    props: list[_Prop] = field(default_factory=list)


# --- header -------------------------------------------------------------------------------
def _header_lines(raw: bytes) -> tuple[list[str], int | None]:
    """The header's lines before the ``end_header`` line, and the offset of the body.

    The header ends at the first line that is exactly ``end_header`` (surrounding blanks
    allowed), not at the first occurrence of the word: a comment may mention it. Lines end in
    ``\\n``, ``\\r\\n`` or ``\\r``; the body starts after the ``end_header`` line's end. The offset
    is None when there is no such line.
    """
    lines: list[str] = []
    pos, n = 0, len(raw)
    while pos < n:
        nl = raw.find(b"\n", pos)
        stop = n if nl < 0 else nl
        chunk, start = raw[pos:stop], pos
        if chunk.endswith(b"\r"):  # \r\n
            chunk = chunk[:-1]
        for part in chunk.split(b"\r"):  # old Mac line ends
            if part.strip() == b"end_header":
                after = start + len(part)  # the line's terminator (or the end of the file)
                after += 2 if raw[after : after + 2] == b"\r\n" else min(1, n - after)
                return lines, after
            lines.append(part.decode("latin-1"))
            start += len(part) + 1
        pos = stop + 1
    return lines, None


def _parse_header(path: Path, raw: bytes) -> tuple[str, list[_Element], list[str], int]:
    """Return (format, elements, comments, offset of the body)."""
    if not raw.startswith(b"ply"):
        raise ValueError(f"{path}: not a PLY file (does not start with 'ply')")
    lines, body_start = _header_lines(raw)
    if body_start is None:
        raise ValueError(f"{path}: PLY header has no 'end_header' line")
    fmt: str | None = None
    elements: list[_Element] = []
    comments: list[str] = []
    for lineno, line in enumerate(lines[1:], start=2):
        line = line.strip()
        if not line:
            continue
        words = line.split()
        key = words[0]
        where = f"{path}: header line {lineno} ({line!r})"
        if key == "format":
            if len(words) != 3 or words[1] not in _FORMATS:
                raise ValueError(f"{where}: unknown format, expected one of {list(_FORMATS)}")
            fmt = words[1]
        elif key == "comment":
            comments.append(line[len("comment") :].strip())
        elif key == "obj_info":
            continue
        elif key == "element":
            if len(words) != 3 or not words[2].isdigit():
                raise ValueError(f"{where}: expected 'element <name> <count>'")
            elements.append(_Element(words[1], int(words[2])))
        elif key == "property":
            if not elements:
                raise ValueError(f"{where}: property before any element")
            if len(words) == 5 and words[1] == "list":
                if words[2] not in _PLY_TYPES or words[3] not in _PLY_TYPES:
                    raise ValueError(f"{where}: unknown list property type")
                if _PLY_TYPES[words[2]][0] == "f":
                    raise ValueError(f"{where}: a list count must be an integer type")
                prop = _Prop(words[4], _PLY_TYPES[words[3]], _PLY_TYPES[words[2]])
            elif len(words) == 3 and words[1] in _PLY_TYPES:
                prop = _Prop(words[2], _PLY_TYPES[words[1]])
            else:
                raise ValueError(f"{where}: malformed or unknown-type property")
            elements[-1].props.append(prop)
        else:
            raise ValueError(f"{where}: unknown header keyword {key!r}")
    if fmt is None:
        raise ValueError(f"{path}: PLY header has no 'format' line")
    for elem in elements:  # a row takes a byte (binary) or a value and a blank (ascii)
        if elem.count and not elem.props:
            raise ValueError(
                f"{path}: element '{elem.name}' declares {elem.count} rows but no properties"
            )
        if elem.count > len(raw) - body_start:
            raise ValueError(
                f"{path}: element '{elem.name}' declares {elem.count} rows, more than the "
                f"{len(raw) - body_start} bytes after the header can hold"
            )
    return fmt, elements, comments, body_start


def _truncated(path: Path, elem: _Element, found: int) -> ValueError:
    return ValueError(
        f"{path}: truncated: element '{elem.name}' expects {elem.count} rows, found {found}"
    )


# --- binary body --------------------------------------------------------------------------
def _binary_list_count(
    path: Path, raw: bytes, cursor: int, elem: _Element, prop: _Prop, row: int, bo: str
) -> int:
    """The length of the list at ``cursor``: more items than the file could hold are an error,
    more than the bytes left a truncated file."""
    cdt = np.dtype(bo + prop.count_dtype)
    if cursor + cdt.itemsize > len(raw):
        raise _truncated(path, elem, row)
    c = int(np.frombuffer(raw, dtype=cdt, count=1, offset=cursor)[0])
    if c < 0:
        raise ValueError(f"{path}: element '{elem.name}' row {row}: negative list length {c}")
    nbytes = c * np.dtype(prop.dtype).itemsize
    if nbytes > len(raw):
        raise ValueError(
            f"{path}: element '{elem.name}' row {row}: list '{prop.name}' declares {c} items "
            f"({nbytes} bytes), more than the file's {len(raw)} bytes"
        )
    if cursor + cdt.itemsize + nbytes > len(raw):
        raise _truncated(path, elem, row)
    return c


def _scalar_dtype(props: list[_Prop], bo: str) -> np.dtype:
    return np.dtype([(f"p{i}", bo + p.dtype) for i, p in enumerate(props)])


def _read_binary_element(
    path: Path, raw: bytes, pos: int, elem: _Element, bo: str
) -> tuple[dict[str, object], int]:
    """Parse one element; returns ({prop name: (N,) array or list of (P,) arrays}, new pos)."""
    n = elem.count
    if not any(p.is_list for p in elem.props):
        dt = _scalar_dtype(elem.props, bo)
        avail = (len(raw) - pos) // dt.itemsize if dt.itemsize else n
        if avail < n:
            raise _truncated(path, elem, avail)
        rows = np.frombuffer(raw, dtype=dt, count=n, offset=pos)
        out = {p.name: rows[f"p{i}"].astype(p.dtype) for i, p in enumerate(elem.props)}
        return out, pos + n * dt.itemsize
    if n == 0:
        return {p.name: [] for p in elem.props}, pos
    # Fast path: every row has the list lengths of the first row (e.g. all triangles).
    fields, cursor, counts = [], pos, []
    for i, p in enumerate(elem.props):
        if p.is_list:
            c = _binary_list_count(path, raw, cursor, elem, p, 0, bo)
            cdt = np.dtype(bo + p.count_dtype)
            counts.append(c)
            fields += [(f"c{i}", cdt), (f"p{i}", np.dtype(bo + p.dtype), (c,))]
            cursor += cdt.itemsize + c * np.dtype(p.dtype).itemsize
        else:
            fields.append((f"p{i}", np.dtype(bo + p.dtype)))
            cursor += np.dtype(p.dtype).itemsize
    dt = np.dtype(fields)
    if len(raw) - pos >= n * dt.itemsize:
        rows = np.frombuffer(raw, dtype=dt, count=n, offset=pos)
        list_props = [(i, p) for i, p in enumerate(elem.props) if p.is_list]
        if all((rows[f"c{i}"] == c).all() for (i, _), c in zip(list_props, counts, strict=True)):
            out = {}
            for i, p in enumerate(elem.props):
                out[p.name] = rows[f"p{i}"].astype(p.dtype)
            return out, pos + n * dt.itemsize
    # Slow path: variable-length rows, parsed one by one.
    out_lists: dict[str, list] = {p.name: [] for p in elem.props}
    cursor = pos
    for row in range(n):
        for p in elem.props:
            if p.is_list:
                c = _binary_list_count(path, raw, cursor, elem, p, row, bo)
                cursor += np.dtype(p.count_dtype).itemsize
                idt = np.dtype(bo + p.dtype)
                vals = np.frombuffer(raw, dtype=idt, count=c, offset=cursor).astype(p.dtype)
                cursor += c * idt.itemsize
                out_lists[p.name].append(vals)
            else:
                sdt = np.dtype(bo + p.dtype)
                if cursor + sdt.itemsize > len(raw):
                    raise _truncated(path, elem, row)
                out_lists[p.name].append(np.frombuffer(raw, dtype=sdt, count=1, offset=cursor)[0])
                cursor += sdt.itemsize
    out: dict[str, object] = {}
    for p in elem.props:
        out[p.name] = out_lists[p.name] if p.is_list else np.array(out_lists[p.name], p.dtype)
    return out, cursor


# --- ascii body ---------------------------------------------------------------------------
def _cast(path: Path, elem: _Element, vals: np.ndarray, dtype: str) -> np.ndarray:
    """float64 values -> ``dtype``, refusing values the type cannot hold (e.g. 300 as uchar)."""
    dt = np.dtype(dtype)
    if dt.kind in "iu":
        info = np.iinfo(dt)
        ok = np.isfinite(vals) & (vals == np.round(vals)) & (vals >= info.min) & (vals <= info.max)
    else:
        ok = ~np.isfinite(vals) | (np.abs(vals) <= np.finfo(dt).max)
    if not ok.all():
        bad = float(vals.ravel()[int(np.flatnonzero(~ok.ravel())[0])])
        raise ValueError(f"{path}: element '{elem.name}': value {bad:g} is not a valid {dt.name}")
    return vals.astype(dt, copy=False)


def _convert_tokens(path: Path, elem: _Element, tokens: list, dtype: str) -> np.ndarray:
    try:
        vals = np.array(tokens, dtype=np.bytes_).astype(np.float64)
    except ValueError:
        raise ValueError(f"{path}: element '{elem.name}': malformed number in the data") from None
    return _cast(path, elem, vals, dtype)


def _read_ascii_element(
    path: Path, tokens: list, pos: int, elem: _Element
) -> tuple[dict[str, object], int]:
    n = elem.count
    if not any(p.is_list for p in elem.props):
        w = len(elem.props)
        avail = (len(tokens) - pos) // w if w else n
        if avail < n:
            raise _truncated(path, elem, avail)
        vals = _convert_tokens(path, elem, tokens[pos : pos + n * w], "f8").reshape(n, w)
        out = {p.name: _cast(path, elem, vals[:, i], p.dtype) for i, p in enumerate(elem.props)}
        return out, pos + n * w
    if n == 0:
        return {p.name: [] for p in elem.props}, pos
    # Fast path: constant list lengths (those of the first row).
    counts, cursor, layout = [], pos, []
    for p in elem.props:
        if p.is_list:
            if cursor >= len(tokens):
                raise _truncated(path, elem, 0)
            c = int(_convert_tokens(path, elem, [tokens[cursor]], "i8")[0])
            if c < 0:
                raise ValueError(f"{path}: element '{elem.name}' row 0: negative list length {c}")
            if c > len(tokens) - cursor - 1:
                raise ValueError(
                    f"{path}: element '{elem.name}' row 0: list '{p.name}' declares {c} items, "
                    f"more than the {len(tokens) - cursor - 1} values left in the file"
                )
            counts.append(c)
            layout.append((p, cursor - pos, c))
            cursor += 1 + c
        else:
            layout.append((p, cursor - pos, None))
            cursor += 1
    w = cursor - pos
    if len(tokens) - pos >= n * w:
        vals = _convert_tokens(path, elem, tokens[pos : pos + n * w], "f8").reshape(n, w)
        if all(c is None or (vals[:, off] == c).all() for _, off, c in layout):
            out = {}
            for p, off, c in layout:
                if c is None:
                    out[p.name] = _cast(path, elem, vals[:, off], p.dtype)
                else:
                    out[p.name] = _cast(path, elem, vals[:, off + 1 : off + 1 + c], p.dtype)
            return out, pos + n * w
    # Slow path: row by row.
    out_lists: dict[str, list] = {p.name: [] for p in elem.props}
    cursor = pos
    for row in range(n):
        for p in elem.props:
            if cursor >= len(tokens):
                raise _truncated(path, elem, row)
            if p.is_list:
                c = int(_convert_tokens(path, elem, [tokens[cursor]], "i8")[0])
                if c < 0 or cursor + 1 + c > len(tokens):
                    raise _truncated(path, elem, row)
                out_lists[p.name].append(
                    _convert_tokens(path, elem, tokens[cursor + 1 : cursor + 1 + c], p.dtype)
                )
                cursor += 1 + c
            else:
                out_lists[p.name].append(_convert_tokens(path, elem, [tokens[cursor]], p.dtype)[0])
                cursor += 1
    out: dict[str, object] = {}
    for p in elem.props:
        out[p.name] = out_lists[p.name] if p.is_list else np.array(out_lists[p.name], p.dtype)
    return out, cursor


# --- faces --------------------------------------------------------------------------------
def _indices(path: Path, corners: np.ndarray, first_face: int) -> np.ndarray:
    """Vertex indices as int64: floats must be exactly integral (never truncated).

    ``corners`` is ``(F0, P)`` (faces ``first_face`` ...) or one face's ``(P,)``."""
    if corners.dtype.kind == "f":
        bad = ~np.isfinite(corners) | (corners != np.round(corners))
        if bad.any():
            rows = bad.reshape(len(corners), -1).any(1) if corners.ndim == 2 else bad[:1]
            face = first_face + int(np.flatnonzero(rows)[0])
            value = float(corners[bad][0])
            raise ValueError(f"{path}: face {face} has vertex index {value:g}, not an integer")
    return corners.astype(np.int64)


def _triangulate(path: Path, polys: object, n_vertices: int) -> np.ndarray:
    """(F0, P) array or list of (P_i,) arrays -> (F, 3) int64 fan triangles, checked."""
    if isinstance(polys, np.ndarray):
        arr = _indices(path, polys, 0)
        if arr.shape[0] and arr.shape[1] < 3:
            raise ValueError(f"{path}: face 0 has {arr.shape[1]} corners, need at least 3")
        p = arr.shape[1] if arr.shape[0] else 3
        ks = np.arange(1, p - 1)
        tris = np.stack(
            [np.repeat(arr[:, :1], p - 2, 1), arr[:, ks], arr[:, ks + 1]], axis=-1
        ).reshape(-1, 3)
    else:
        parts = []
        for i, poly in enumerate(polys):  # variable-size polygons: one at a time
            poly = _indices(path, np.asarray(poly), i)
            if poly.size < 3:
                raise ValueError(f"{path}: face {i} has {poly.size} corners, need at least 3")
            ks = np.arange(1, poly.size - 1)
            parts.append(np.stack([np.full(ks.size, poly[0]), poly[ks], poly[ks + 1]], -1))
        tris = np.concatenate(parts) if parts else np.zeros((0, 3), np.int64)
    if tris.size and (tris.min() < 0 or tris.max() >= n_vertices):
        bad = int(tris.max()) if tris.max() >= n_vertices else int(tris.min())
        raise ValueError(f"{path}: face vertex index {bad} out of range for {n_vertices} vertices")
    return tris


def read_ply(path: str | os.PathLike) -> PlyMesh:
    """Read a PLY file (ascii or binary, triangles or polygons or no faces) -- see module doc.

    Raises:
        FileNotFoundError: ``path`` does not exist.
        ValueError: malformed header, truncated data, data beyond the declared counts,
            missing ``x/y/z``, bad face indices, NaN/inf vertices; the message names the file.
    """
    p = require_file(path, "PLY file")
    raw = p.read_bytes()
    fmt, elements, comments, body = _parse_header(p, raw)
    names = [e.name for e in elements]
    if "vertex" not in names:
        raise ValueError(f"{p}: PLY header has no 'vertex' element")
    data: dict[str, dict[str, object]] = {}
    last = elements[-1]
    beyond = f"after the last element '{last.name}' (the header declares {last.count} rows)"
    if fmt == "ascii":
        tokens = raw[body:].split()
        pos = 0
        for elem in elements:
            data[elem.name], pos = _read_ascii_element(p, tokens, pos, elem)
        if pos != len(tokens):
            raise ValueError(
                f"{p}: {len(tokens) - pos} values {beyond}: the header undercounts "
                "an element or the file has trailing data"
            )
    else:
        bo = _FORMATS[fmt]
        pos = body
        for elem in elements:
            data[elem.name], pos = _read_binary_element(p, raw, pos, elem, bo)
        if pos != len(raw):
            raise ValueError(
                f"{p}: {len(raw) - pos} bytes {beyond}: the header undercounts "
                "an element or the file has trailing data"
            )

    vert = data["vertex"]
    vprops = next(e for e in elements if e.name == "vertex").props
    missing = [c for c in "xyz" if c not in vert]
    if missing:
        raise ValueError(f"{p}: vertex element has no property {'/'.join(missing)}")
    if any(pr.is_list for pr in vprops):
        bad = [pr.name for pr in vprops if pr.is_list]
        raise ValueError(f"{p}: vertex element has list properties {bad}; not supported")
    vertices = as_array(np.stack([vert[c] for c in "xyz"], -1), f"{p}: vertices")
    normals = None
    if all(c in vert for c in ("nx", "ny", "nz")):
        normals = as_array(np.stack([vert[c] for c in ("nx", "ny", "nz")], -1), f"{p}: normals")
    used = {"x", "y", "z"} | ({"nx", "ny", "nz"} if normals is not None else set())
    extra = {k: np.asarray(v) for k, v in vert.items() if k not in used}

    faces = None
    if "face" in data:
        fprops = next(e for e in elements if e.name == "face").props
        lists = [pr for pr in fprops if pr.is_list]
        key = next(
            (pr.name for pr in lists if pr.name in ("vertex_indices", "vertex_index")),
            lists[0].name if lists else None,
        )
        if key is None:
            raise ValueError(f"{p}: face element has no vertex_indices list property")
        faces = _triangulate(p, data["face"][key], vertices.shape[0])
    return PlyMesh(vertices, faces, normals, extra, comments)


def write_ply(
    path: str | os.PathLike,
    vertices: np.ndarray,
    faces: np.ndarray | None = None,
    normals: np.ndarray | None = None,
    binary: bool = True,
    vertex_properties: dict[str, np.ndarray] | None = None,
    comments: tuple[str, ...] | list[str] = (),
    double: bool = False,
) -> Path:
    """Write a PLY point cloud (``faces=None``) or triangle mesh, atomically.

    Args:
        path: the file to write (parent folders are created).
        vertices: (V, 3) coordinates (metres in this project).
        faces: (F, 3) vertex indices, or None.
        normals: (V, 3), written as ``nx ny nz``, or None.
        binary: binary little endian (default) or ascii.
        vertex_properties: extra per-vertex scalar properties, name -> (V,) array of a PLY
            type (int8..uint32, float32, float64).
        comments: header comment lines (single ASCII lines, without ``end_header``).
        double: write coordinates and normals as float64 instead of float32.
    """
    v = as_array(vertices, "write_ply: vertices", (None, 3))
    nv = v.shape[0]
    fdt = "f8" if double else "f4"
    cols: list[tuple[str, np.ndarray]] = [(c, v[:, i].astype(fdt)) for i, c in enumerate("xyz")]
    if normals is not None:
        n = as_array(normals, "write_ply: normals", (nv, 3))
        cols += [(c, n[:, i].astype(fdt)) for i, c in enumerate(("nx", "ny", "nz"))]
    for name, arr in (vertex_properties or {}).items():
        a = np.asarray(arr)
        if a.shape != (nv,):
            raise ValueError(
                f"write_ply: vertex property {name!r} has shape {a.shape}, want ({nv},)"
            )
        code = a.dtype.str[1:] if a.dtype.kind in "iuf" else ""
        if code not in _NUMPY_TO_PLY:
            raise ValueError(f"write_ply: vertex property {name!r} has unsupported dtype {a.dtype}")
        if name in {c for c, _ in cols} or not name.isidentifier():
            raise ValueError(f"write_ply: bad or duplicate vertex property name {name!r}")
        cols.append((name, a))
    f = None
    if faces is not None:
        f = as_array(faces, "write_ply: faces", (None, 3), kind="int")
        if f.size and (f.min() < 0 or f.max() >= nv):
            raise ValueError(f"write_ply: face index out of range for {nv} vertices")
    for c in comments:
        if not isinstance(c, str) or "\n" in c or "\r" in c:
            raise ValueError(f"write_ply: comment {c!r} must be a single line of text")
        if "end_header" in c:  # readers that look for the word, not the line, would misread
            raise ValueError(f"write_ply: comment {c!r} must not contain 'end_header'")
        if not c.isascii():
            raise ValueError(f"write_ply: comment {c!r} must be ASCII (a PLY header is ASCII)")

    header = ["ply", "format " + ("binary_little_endian" if binary else "ascii") + " 1.0"]
    header += [f"comment {c}" for c in comments]
    header.append(f"element vertex {nv}")
    header += [f"property {_NUMPY_TO_PLY[a.dtype.str[1:]]} {name}" for name, a in cols]
    if f is not None:
        header += [f"element face {f.shape[0]}", "property list uchar int vertex_indices"]
    header.append("end_header")
    head = ("\n".join(header) + "\n").encode("ascii")

    with atomic_open(path, "wb") as fh:
        fh.write(head)
        if binary:
            vdt = np.dtype([(name, "<" + a.dtype.str[1:]) for name, a in cols])
            rows = np.empty(nv, dtype=vdt)
            for name, a in cols:
                rows[name] = a
            fh.write(rows.tobytes())
            if f is not None:
                frows = np.empty(f.shape[0], dtype=[("n", "u1"), ("i", "<i4", (3,))])
                frows["n"] = 3
                frows["i"] = f
                fh.write(frows.tobytes())
        else:
            table = np.stack([a.astype(np.float64) for _, a in cols], axis=1)
            fmts = [
                "%d" if a.dtype.kind in "iu" else ("%.9g" if a.dtype.itemsize == 4 else "%.17g")
                for _, a in cols
            ]
            buf = io.BytesIO()
            np.savetxt(buf, table, fmt=fmts, delimiter=" ")
            if f is not None:
                np.savetxt(buf, np.concatenate([np.full((len(f), 1), 3), f], 1), fmt="%d")
            fh.write(buf.getvalue())
    return Path(path)
