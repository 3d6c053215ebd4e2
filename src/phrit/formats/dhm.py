"""DeepHandMesh (DHM, Moon et al. ECCV 2020): hand model, keypoints, cameras, scans.

Shape letters: ``V`` template vertices, ``F`` faces, ``T`` texture coordinates, ``J`` skeleton
joints (22 in DHM's model), ``C`` cameras, ``D`` distortion coefficients, ``N`` points.

Layout (the DeepHandMesh release: ``hand_model.zip``, ``keypoints.zip``, ``KRT_512.zip``;
``data/dataset.py`` and ``common/utils/{mesh,preprocessing}.py`` of the official code)::

    root/hand_model/hand.obj               template mesh, centimetres, 'f v/vt v/vt v/vt'
    root/hand_model/skeleton.txt           'joint_name joint_id parent_id' per joint
    root/hand_model/skinning_weight.txt    'vertex_id name w name w ...' per vertex
    root/hand_model/local_pose.txt         'joint_name m00 .. m33' (4x4 row-major), mm
    root/hand_model/global_pose.txt        same, the joints' bind poses in the world, mm
    root/hand_model/global_pose_inv.txt    their inverses, mm
    root/annotations/KRT_512               cameras: name / 3 rows K / distortion / 3 rows [R|t]
    root/annotations/keypoints/subject_S/keypoints%04d.pts   'idx x y z score num_views', mm
    root/annotations/3D_scans_decimated/subject_S/%06d.ply   scans, world frame, mm
    root/images/subject_S/{train,test}/SEQ/camCAM/image%04d.jpg
    root/depthmaps/subject_S/{train,test}/SEQ/camCAM/depth%04d.png   (ours, see below)

**Units.** DHM's own loader reads ``hand.obj`` in cm and multiplies by 10 (mm); the pose
matrices, keypoints and camera translations are mm (the code compares them to the mm mesh
directly). Every reader here returns metres: obj x 0.01, pose / keypoint / camera
translations / scans x 0.001; the writers convert back.

Conventions and choices:

* ``.pts`` joint indices 0..20 are the right hand in the order of :data:`DHM_PTS_JOINT_NAMES`
  (per finger tip ``_null``, ``3``, ``2``, ``1``; then the wrist), 21..41 the left hand
  (``b_l_`` names). Joints absent from a file are invalid. :data:`DHM_PTS_TO_OPENPOSE` maps
  them to the 21 OpenPose keypoints: finger joint ``1`` is the MCP (for the thumb the CMC),
  ``2`` the PIP (thumb MCP), ``3`` the DIP (thumb IP), ``_null`` the tip. DHM's skeleton has
  a 22nd joint ``b_r_thumb0`` with no keypoint.
* ``KRT`` extrinsics map world to camera: ``x_cam = R x_world + t`` (DHM's ``campos`` is
  ``-R^T t``); ``K`` is in pixels of the 512-pixel images of ``KRT_512``.
* Depth maps are not part of the public release (DHM renders its depth supervision from the
  scans during training); the open hand world writes them beside the images as 16-bit
  grey PNGs in units of 0.1 mm (:data:`DEPTH_UNITS_PER_M`), 0 = no surface
  (:func:`read_dhm_depth` / :func:`write_dhm_depth`).
* Checks: skeleton ids cover 0..J-1 once, one root, no cycles; skinning rows cover every
  vertex, non-negative, summing to 1 (``sum_tol``); every joint has exactly one pose, last row
  (0, 0, 0, 1); ``global_pose @ global_pose_inv = I`` and (``check_kinematics``)
  ``global[j] = global[parent(j)] @ local[j]``; K's last row (0, 0, 1); R orthonormal.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from phrit.conventions import MM_PER_M
from phrit.formats._checks import as_array, atomic_open, require_dir, require_file
from phrit.formats.ply import PlyMesh, read_ply, write_ply

__all__ = [
    "CM_PER_M",
    "DEPTH_UNITS_PER_M",
    "DHM_PTS_JOINT_NAMES",
    "DHM_PTS_TO_OPENPOSE",
    "DHMCameras",
    "DHMHandModel",
    "DHMKeypoints",
    "DHMSkeleton",
    "dhm_depth_path",
    "dhm_image_path",
    "dhm_keypoints_path",
    "dhm_krt_path",
    "dhm_scan_path",
    "list_dhm_keypoint_frames",
    "read_dhm_depth",
    "read_dhm_hand_model",
    "read_dhm_keypoints",
    "read_dhm_obj",
    "read_dhm_poses",
    "read_dhm_scan",
    "read_dhm_skeleton",
    "read_dhm_skinning_weights",
    "read_krt",
    "write_dhm_depth",
    "write_dhm_hand_model",
    "write_dhm_keypoints",
    "write_dhm_obj",
    "write_dhm_poses",
    "write_dhm_scan",
    "write_dhm_skeleton",
    "write_dhm_skinning_weights",
    "write_krt",
]

CM_PER_M = 100.0
#: Depth-map units per metre (0.1 mm; a 16-bit map reaches 6.55 m).
DEPTH_UNITS_PER_M = 10_000.0
_FINGERS = ("thumb", "index", "middle", "ring", "pinky")
#: Names of the right-hand joints 0..20 of a ``.pts`` file (21..41: the same with ``b_l_``).
DHM_PTS_JOINT_NAMES = tuple(f"b_r_{f}{s}" for f in _FINGERS for s in ("_null", "3", "2", "1")) + (
    "b_r_wrist",
)
NUM_PTS_JOINTS = 2 * len(DHM_PTS_JOINT_NAMES)  # 42
#: ``openpose21 = pts_right[DHM_PTS_TO_OPENPOSE]``: wrist, then per finger 1, 2, 3, _null.
DHM_PTS_TO_OPENPOSE = np.array([20] + [4 * f + k for f in range(5) for k in (3, 2, 1, 0)])
_POSE_FILES = ("local_pose", "global_pose", "global_pose_inv")


# --- layout -------------------------------------------------------------------------------
def dhm_krt_path(root: str | os.PathLike) -> Path:
    return Path(root) / "annotations" / "KRT_512"


def dhm_keypoints_path(root: str | os.PathLike, subject: int, frame: int) -> Path:
    folder = Path(root) / "annotations" / "keypoints" / f"subject_{subject}"
    return folder / f"keypoints{frame:04d}.pts"


def dhm_scan_path(root: str | os.PathLike, subject: int, frame: int) -> Path:
    folder = Path(root) / "annotations" / "3D_scans_decimated" / f"subject_{subject}"
    return folder / f"{frame:06d}.ply"


def dhm_image_path(
    root: str | os.PathLike, subject: int, split: str, sequence: str, camera: str, frame: int
) -> Path:
    if split not in ("train", "test"):
        raise ValueError(f"split: expected 'train' or 'test', got {split!r}")
    return (
        Path(root)
        / "images"
        / f"subject_{subject}"
        / split
        / sequence
        / f"cam{camera}"
        / f"image{frame:04d}.jpg"
    )


def dhm_depth_path(
    root: str | os.PathLike, subject: int, split: str, sequence: str, camera: str, frame: int
) -> Path:
    """The depth map beside :func:`dhm_image_path`'s image (``depthmaps/`` for ``images/``)."""
    img = dhm_image_path(root, subject, split, sequence, camera, frame)
    rel = img.relative_to(Path(root) / "images")
    return Path(root) / "depthmaps" / rel.parent / f"depth{frame:04d}.png"


def write_dhm_depth(path: str | os.PathLike, depth: np.ndarray) -> Path:
    """Write an (H, W) depth map in metres (0 = no surface) as a 16-bit PNG, atomically."""
    from PIL import Image

    where = f"write_dhm_depth({path})"
    d = as_array(depth, f"{where}: depth", (None, None))
    if (d < 0).any():
        raise ValueError(f"{where}: negative depth")
    units = np.round(d * DEPTH_UNITS_PER_M)
    if units.max(initial=0) > np.iinfo(np.uint16).max:
        raise ValueError(f"{where}: depth beyond {np.iinfo(np.uint16).max / DEPTH_UNITS_PER_M} m")
    with atomic_open(path, "wb") as fh:
        Image.fromarray(units.astype(np.uint16)).save(fh, format="PNG")
    return Path(path)


def read_dhm_depth(path: str | os.PathLike) -> np.ndarray:
    """Read a depth map written by :func:`write_dhm_depth`: (H, W) float64 metres, 0 = none."""
    from PIL import Image, UnidentifiedImageError

    p = require_file(path, "DHM depth map")
    try:
        with Image.open(p) as im:
            mode = im.mode
            arr = np.asarray(im)
    except (UnidentifiedImageError, OSError) as err:
        raise ValueError(f"{p}: not a readable image ({err})") from None
    if arr.ndim != 2 or mode not in ("I;16", "I;16B", "I"):
        raise ValueError(f"{p}: expected a 16-bit single-channel PNG, got mode {mode!r}")
    return arr.astype(np.float64) / DEPTH_UNITS_PER_M


def list_dhm_keypoint_frames(root: str | os.PathLike, subject: int) -> list[int]:
    """Sorted frame numbers that have a keypoint file for ``subject``."""
    folder = require_dir(
        Path(root) / "annotations" / "keypoints" / f"subject_{subject}", "DHM keypoint folder"
    )
    pat = re.compile(r"^keypoints(\d+)\.pts$")
    return sorted(int(m[1]) for e in folder.iterdir() if (m := pat.match(e.name)) and e.is_file())


# --- text helpers -------------------------------------------------------------------------
def _lines(path: Path) -> list[tuple[int, list[str]]]:
    """(line number, tokens) of the non-empty, non-comment lines of a text file."""
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as err:
        raise ValueError(f"{path}: not UTF-8 text ({err})") from None
    out = []
    for i, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if s and not s.startswith("#"):
            out.append((i, s.split()))
    return out


def _num(tok: str, path: Path, lineno: int, kind: type = float) -> float:
    """``tok`` as a finite float, or (``kind=int``) an integer ("3" or "3.0", not "3.5")."""
    try:
        value = float(tok)
    except ValueError:
        value = float("nan")
    if not np.isfinite(value):
        raise ValueError(f"{path}: line {lineno}: {tok!r} is not a finite number")
    if kind is int:
        if value != int(value):
            raise ValueError(f"{path}: line {lineno}: {tok!r} is not an integer")
        return int(value)
    return value


def _fmt(x: float) -> str:
    return repr(float(x))


# --- skeleton -----------------------------------------------------------------------------
@dataclass
class DHMSkeleton:
    """Joint names (J,) and parents (J,) int64 (-1 for the root), indexed by joint id."""

    names: tuple[str, ...]
    parents: np.ndarray

    def __post_init__(self) -> None:
        self.validate("DHMSkeleton")

    def validate(self, where: str) -> None:
        self.names = tuple(str(n) for n in self.names)
        j = len(self.names)
        self.parents = as_array(self.parents, f"{where}: parents", (j,), kind="int")
        if len(set(self.names)) != j:
            dup = sorted({n for n in self.names if self.names.count(n) > 1})
            raise ValueError(f"{where}: duplicate joint names {dup}")
        if any(not n or any(c.isspace() for c in n) for n in self.names):
            raise ValueError(f"{where}: joint names must be non-empty without spaces")
        roots = np.flatnonzero(self.parents < 0)
        if len(roots) != 1 or (self.parents < -1).any():
            raise ValueError(f"{where}: expected exactly one root (parent -1), got {len(roots)}")
        if (self.parents >= j).any():
            raise ValueError(f"{where}: parent ids must be < {j}")
        for k in range(j):  # walking up from every joint must reach the root (no cycles)
            node, steps = k, 0
            while self.parents[node] >= 0:
                node, steps = int(self.parents[node]), steps + 1
                if steps > j:
                    raise ValueError(f"{where}: the joint hierarchy has a cycle at {self.names[k]}")

    @property
    def root(self) -> int:
        return int(np.flatnonzero(self.parents < 0)[0])

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise ValueError(f"unknown DHM joint {name!r}") from None

    def __len__(self) -> int:
        return len(self.names)


def read_dhm_skeleton(path: str | os.PathLike) -> DHMSkeleton:
    """Read ``skeleton.txt`` ('name id parent_id' lines)."""
    p = require_file(path, "DHM skeleton file")
    rows = {}
    for lineno, toks in _lines(p):
        if len(toks) != 3:
            raise ValueError(f"{p}: line {lineno}: expected 'name id parent_id', got {toks}")
        jid, parent = _num(toks[1], p, lineno, int), _num(toks[2], p, lineno, int)
        if jid in rows:
            raise ValueError(f"{p}: line {lineno}: duplicate joint id {jid}")
        rows[jid] = (toks[0], parent)
    if not rows:
        raise ValueError(f"{p}: no joints")
    if sorted(rows) != list(range(len(rows))):
        raise ValueError(f"{p}: joint ids must be 0..{len(rows) - 1}, got {sorted(rows)}")
    skel = DHMSkeleton.__new__(DHMSkeleton)
    skel.names = tuple(rows[k][0] for k in range(len(rows)))
    skel.parents = np.array([rows[k][1] for k in range(len(rows))], dtype=np.int64)
    skel.validate(str(p))
    return skel


def write_dhm_skeleton(path: str | os.PathLike, skeleton: DHMSkeleton) -> Path:
    skeleton.validate(f"write_dhm_skeleton({path})")
    with atomic_open(path, "w") as fh:
        fh.write("# joint_name joint_id parent_id\n")
        for k, (name, par) in enumerate(zip(skeleton.names, skeleton.parents, strict=True)):
            fh.write(f"{name} {k} {int(par)}\n")
    return Path(path)


# --- template mesh (OBJ, cm) ----------------------------------------------------------------
def _obj_index(tok: str, n: int, p: Path, lineno: int, what: str) -> int:
    i = _num(tok, p, lineno, int)
    i = i - 1 if i > 0 else n + i  # OBJ: 1-based, negatives relative to the end
    if not 0 <= i < n:
        raise ValueError(f"{p}: line {lineno}: {what} index {tok} out of range (have {n})")
    return i


def read_dhm_obj(
    path: str | os.PathLike, unit_per_m: float = CM_PER_M
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Read an OBJ mesh; returns ``vertices (V, 3)`` metres (file / ``unit_per_m``), ``faces
    (F, 3)`` int64 (polygons fan-triangulated), ``uvs (T, 2) | None``, ``face_uvs (F, 3) |
    None`` (None unless every face corner has a texture index)."""
    p = require_file(path, "DHM template mesh")
    verts, uvs, faces, face_uvs, all_uv = [], [], [], [], True
    for lineno, toks in _lines(p):
        key = toks[0]
        if key == "v":
            if len(toks) < 4:
                raise ValueError(f"{p}: line {lineno}: a vertex needs 3 coordinates")
            verts.append([_num(t, p, lineno) for t in toks[1:4]])
        elif key == "vt":
            if len(toks) < 3:
                raise ValueError(f"{p}: line {lineno}: a texture coordinate needs u v")
            uvs.append([_num(t, p, lineno) for t in toks[1:3]])
        elif key == "f":
            if len(toks) < 4:
                raise ValueError(f"{p}: line {lineno}: a face needs at least 3 corners")
            vi, ti = [], []
            for corner in toks[1:]:
                parts = corner.split("/")
                vi.append(_obj_index(parts[0], len(verts), p, lineno, "vertex"))
                if len(parts) > 1 and parts[1]:
                    ti.append(_obj_index(parts[1], len(uvs), p, lineno, "texture"))
            if len(ti) != len(vi):
                all_uv = False
            for k in range(1, len(vi) - 1):
                faces.append([vi[0], vi[k], vi[k + 1]])
                if len(ti) == len(vi):
                    face_uvs.append([ti[0], ti[k], ti[k + 1]])
        # 'vn', 'o', 'g', 's', 'usemtl', 'mtllib', ...: not needed
    if not verts:
        raise ValueError(f"{p}: no vertices")
    v = np.array(verts, dtype=np.float64) / unit_per_m
    f = np.array(faces, dtype=np.int64).reshape(-1, 3)
    t = np.array(uvs, dtype=np.float64).reshape(-1, 2) if uvs else None
    ft = np.array(face_uvs, dtype=np.int64).reshape(-1, 3) if (uvs and all_uv and faces) else None
    return v, f, t, ft


def write_dhm_obj(
    path: str | os.PathLike,
    vertices: np.ndarray,
    faces: np.ndarray,
    uvs: np.ndarray | None = None,
    face_uvs: np.ndarray | None = None,
    unit_per_m: float = CM_PER_M,
) -> Path:
    """Write an OBJ (vertices given in metres, written x ``unit_per_m``; 'f v/vt' if uvs)."""
    where = f"write_dhm_obj({path})"
    v = as_array(vertices, f"{where}: vertices", (None, 3)) * unit_per_m
    f = as_array(faces, f"{where}: faces", (None, 3), kind="int")
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError(f"{where}: face index out of range")
    if (uvs is None) != (face_uvs is None):
        raise ValueError(f"{where}: give both uvs and face_uvs, or neither")
    lines = [f"v {_fmt(a)} {_fmt(b)} {_fmt(c)}" for a, b, c in v]
    if uvs is not None:
        t = as_array(uvs, f"{where}: uvs", (None, 2))
        ft = as_array(face_uvs, f"{where}: face_uvs", (len(f), 3), kind="int")
        if ft.size and (ft.min() < 0 or ft.max() >= len(t)):
            raise ValueError(f"{where}: face_uvs index out of range")
        lines += [f"vt {_fmt(a)} {_fmt(b)}" for a, b in t]
        for fv, fu in zip(f, ft, strict=True):
            lines.append("f " + " ".join(f"{a + 1}/{b + 1}" for a, b in zip(fv, fu, strict=True)))
    else:
        lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f]
    with atomic_open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    return Path(path)


# --- skinning weights ---------------------------------------------------------------------
def read_dhm_skinning_weights(
    path: str | os.PathLike, skeleton: DHMSkeleton, num_vertices: int, sum_tol: float = 1e-3
) -> np.ndarray:
    """Read ``skinning_weight.txt`` into a dense (V, J) array (joints by skeleton id)."""
    p = require_file(path, "DHM skinning weight file")
    w = np.zeros((num_vertices, len(skeleton)))
    seen = np.zeros(num_vertices, dtype=bool)
    lookup = {n: k for k, n in enumerate(skeleton.names)}
    for lineno, toks in _lines(p):
        if len(toks) < 3 or len(toks) % 2 == 0:
            raise ValueError(f"{p}: line {lineno}: expected 'vertex_id name weight ...'")
        vid = _num(toks[0], p, lineno, int)
        if not 0 <= vid < num_vertices:
            raise ValueError(f"{p}: line {lineno}: vertex id {vid} outside [0, {num_vertices})")
        if seen[vid]:
            raise ValueError(f"{p}: line {lineno}: vertex {vid} listed twice")
        seen[vid] = True
        for name, val in zip(toks[1::2], toks[2::2], strict=True):
            if name not in lookup:
                raise ValueError(f"{p}: line {lineno}: unknown joint {name!r}")
            weight = _num(val, p, lineno)
            if weight < 0:
                raise ValueError(f"{p}: line {lineno}: negative weight {weight}")
            w[vid, lookup[name]] += weight
    if not seen.all():
        raise ValueError(
            f"{p}: {int((~seen).sum())} of {num_vertices} vertices have no weights "
            f"(first: {int(np.flatnonzero(~seen)[0])})"
        )
    err = np.abs(w.sum(1) - 1.0)
    if err.max() > sum_tol:
        k = int(err.argmax())
        raise ValueError(f"{p}: weights of vertex {k} sum to {w[k].sum():.6f}, not 1")
    return w


def write_dhm_skinning_weights(
    path: str | os.PathLike, weights: np.ndarray, skeleton: DHMSkeleton
) -> Path:
    """Write (V, J) weights: per vertex its non-zero (joint name, weight) pairs."""
    w = as_array(weights, f"write_dhm_skinning_weights({path}): weights", (None, len(skeleton)))
    lines = ["# vertex_id joint_name weight joint_name weight ..."]
    for vid, row in enumerate(w):
        nz = np.flatnonzero(row)
        pairs = [f"{skeleton.names[k]} {_fmt(row[k])}" for k in nz]
        lines.append(" ".join([str(vid), *pairs]) + " ")  # DHM lines end with a space
    with atomic_open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    return Path(path)


# --- pose matrices ------------------------------------------------------------------------
def read_dhm_poses(path: str | os.PathLike, skeleton: DHMSkeleton) -> np.ndarray:
    """Read a ``*_pose.txt`` file into (J, 4, 4) matrices (by skeleton id), translation in m."""
    p = require_file(path, "DHM pose file")
    out = np.zeros((len(skeleton), 4, 4))
    seen = np.zeros(len(skeleton), dtype=bool)
    lookup = {n: k for k, n in enumerate(skeleton.names)}
    for lineno, toks in _lines(p):
        if len(toks) != 17:
            raise ValueError(f"{p}: line {lineno}: expected 'joint_name' and 16 numbers")
        if toks[0] not in lookup:
            raise ValueError(f"{p}: line {lineno}: unknown joint {toks[0]!r}")
        k = lookup[toks[0]]
        if seen[k]:
            raise ValueError(f"{p}: line {lineno}: joint {toks[0]!r} listed twice")
        seen[k] = True
        m = np.array([_num(t, p, lineno) for t in toks[1:]]).reshape(4, 4)
        if np.abs(m[3] - [0, 0, 0, 1]).max() > 1e-6:
            raise ValueError(f"{p}: line {lineno}: last row must be (0, 0, 0, 1)")
        out[k] = m
    if not seen.all():
        missing = [skeleton.names[k] for k in np.flatnonzero(~seen)]
        raise ValueError(f"{p}: no pose for joint(s) {missing}")
    out[:, :3, 3] /= MM_PER_M
    return out


def write_dhm_poses(path: str | os.PathLike, poses: np.ndarray, skeleton: DHMSkeleton) -> Path:
    """Write (J, 4, 4) matrices (translation in metres, written in mm)."""
    m = as_array(poses, f"write_dhm_poses({path}): poses", (len(skeleton), 4, 4)).copy()
    m[:, :3, 3] *= MM_PER_M
    lines = [
        name + " " + " ".join(_fmt(x) for x in mat.ravel()) + " "
        for name, mat in zip(skeleton.names, m, strict=True)
    ]
    with atomic_open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    return Path(path)


# --- the hand model -----------------------------------------------------------------------
@dataclass
class DHMHandModel:
    """DHM's template hand (metres).

    Attributes:
        vertices: (V, 3); faces: (F, 3); uvs: (T, 2) | None; face_uvs: (F, 3) | None.
        skeleton: the joints and hierarchy.
        skinning_weights: (V, J).
        local_pose, global_pose, global_pose_inv: (J, 4, 4) (translations in metres).
    """

    vertices: np.ndarray
    faces: np.ndarray
    skeleton: DHMSkeleton
    skinning_weights: np.ndarray
    local_pose: np.ndarray
    global_pose: np.ndarray
    global_pose_inv: np.ndarray
    uvs: np.ndarray | None = None
    face_uvs: np.ndarray | None = None

    @property
    def joints(self) -> np.ndarray:
        """(J, 3) joint positions of the template (translations of ``global_pose``)."""
        return self.global_pose[:, :3, 3].copy()

    def validate(self, where: str, check_kinematics: bool = True, tol: float = 1e-3) -> None:
        """Check shapes and the pose consistency (module doc); errors start with ``where``."""
        self.vertices = as_array(self.vertices, f"{where}: vertices", (None, 3))
        self.faces = as_array(self.faces, f"{where}: faces", (None, 3), kind="int")
        j, v = len(self.skeleton), len(self.vertices)
        as_array(self.skinning_weights, f"{where}: skinning_weights", (v, j))
        for name in _POSE_FILES:
            as_array(getattr(self, name), f"{where}: {name}", (j, 4, 4))
        if self.faces.size and (self.faces.min() < 0 or self.faces.max() >= v):
            raise ValueError(f"{where}: face index out of range")
        prod = self.global_pose @ self.global_pose_inv
        err = np.abs(prod - np.eye(4)).max(axis=(1, 2))
        if err.max() > tol:
            k = int(err.argmax())
            raise ValueError(
                f"{where}: global_pose @ global_pose_inv != I for joint "
                f"{self.skeleton.names[k]} (max error {err[k]:.3g})"
            )
        if check_kinematics:
            par = self.skeleton.parents
            kids = np.flatnonzero(par >= 0)
            fk = self.global_pose[par[kids]] @ self.local_pose[kids]
            err = np.abs(fk - self.global_pose[kids]).max(axis=(1, 2))
            if err.size and err.max() > tol:
                k = int(kids[err.argmax()])
                raise ValueError(
                    f"{where}: global_pose of {self.skeleton.names[k]} is not its parent's "
                    f"global_pose @ its local_pose (max error {err.max():.3g})"
                )


def read_dhm_hand_model(
    folder: str | os.PathLike, check_kinematics: bool = True, sum_tol: float = 1e-3
) -> DHMHandModel:
    """Read ``hand_model/`` (obj, skeleton, skinning weights, the three pose files), checked."""
    d = require_dir(folder, "DHM hand_model folder")
    skeleton = read_dhm_skeleton(d / "skeleton.txt")
    vertices, faces, uvs, face_uvs = read_dhm_obj(d / "hand.obj")
    weights = read_dhm_skinning_weights(d / "skinning_weight.txt", skeleton, len(vertices), sum_tol)
    poses = {name: read_dhm_poses(d / f"{name}.txt", skeleton) for name in _POSE_FILES}
    model = DHMHandModel(vertices, faces, skeleton, weights, **poses, uvs=uvs, face_uvs=face_uvs)
    model.validate(str(d), check_kinematics)
    return model


def write_dhm_hand_model(folder: str | os.PathLike, model: DHMHandModel) -> Path:
    """Write ``model`` as a ``hand_model/`` folder (the six files)."""
    d = Path(folder)
    model.validate(f"write_dhm_hand_model({d})", check_kinematics=False)
    write_dhm_skeleton(d / "skeleton.txt", model.skeleton)
    write_dhm_obj(d / "hand.obj", model.vertices, model.faces, model.uvs, model.face_uvs)
    write_dhm_skinning_weights(d / "skinning_weight.txt", model.skinning_weights, model.skeleton)
    for name in _POSE_FILES:
        write_dhm_poses(d / f"{name}.txt", getattr(model, name), model.skeleton)
    return d


# --- keypoints ----------------------------------------------------------------------------
@dataclass
class DHMKeypoints:
    """One frame's 3D keypoints (metres, world frame), by ``.pts`` joint index (42).

    Attributes:
        coords: (42, 3); rows of invalid joints are zero.
        valid: (42,) bool -- the joint has a line in the file.
        score: (42,) the file's summed detection score.
        num_views: (42,) int64 number of views used.
    """

    coords: np.ndarray
    valid: np.ndarray
    score: np.ndarray
    num_views: np.ndarray

    def right_openpose(self) -> tuple[np.ndarray, np.ndarray]:
        """(21, 3) right-hand keypoints in OpenPose order and their (21,) validity."""
        return self.coords[DHM_PTS_TO_OPENPOSE].copy(), self.valid[DHM_PTS_TO_OPENPOSE].copy()

    def to_skeleton(
        self, skeleton: DHMSkeleton, hand: str = "right"
    ) -> tuple[np.ndarray, np.ndarray]:
        """(J, 3) coordinates and (J,) validity in skeleton-id order (matched by name)."""
        if hand not in ("right", "left"):
            raise ValueError(f"hand: expected 'right' or 'left', got {hand!r}")
        off = 0 if hand == "right" else len(DHM_PTS_JOINT_NAMES)
        coords, valid = np.zeros((len(skeleton), 3)), np.zeros(len(skeleton), dtype=bool)
        for i, name in enumerate(DHM_PTS_JOINT_NAMES):
            name = name if hand == "right" else name.replace("b_r_", "b_l_", 1)
            if name in skeleton.names:
                k = skeleton.index(name)
                coords[k], valid[k] = self.coords[off + i], self.valid[off + i]
        return coords, valid


def read_dhm_keypoints(path: str | os.PathLike) -> DHMKeypoints:
    """Read a ``.pts`` file ('joint_idx x y z score_sum num_view' lines, mm) -- metres out."""
    p = require_file(path, "DHM keypoint file")
    coords, valid = np.zeros((NUM_PTS_JOINTS, 3)), np.zeros(NUM_PTS_JOINTS, dtype=bool)
    score, views = np.zeros(NUM_PTS_JOINTS), np.zeros(NUM_PTS_JOINTS, dtype=np.int64)
    for lineno, toks in _lines(p):
        if len(toks) != 6:
            raise ValueError(f"{p}: line {lineno}: expected 'joint_idx x y z score num_view'")
        idx = _num(toks[0], p, lineno, int)
        if not 0 <= idx < NUM_PTS_JOINTS:
            raise ValueError(f"{p}: line {lineno}: joint index {idx} outside [0, {NUM_PTS_JOINTS})")
        if valid[idx]:
            raise ValueError(f"{p}: line {lineno}: joint {idx} listed twice")
        vals = [_num(t, p, lineno) for t in toks[1:]]
        if vals[4] < 0 or vals[4] != int(vals[4]):
            raise ValueError(f"{p}: line {lineno}: num_view must be a non-negative integer")
        coords[idx], valid[idx] = np.array(vals[:3]) / MM_PER_M, True
        score[idx], views[idx] = vals[3], int(vals[4])
    return DHMKeypoints(coords, valid, score, views)


def write_dhm_keypoints(
    path: str | os.PathLike,
    coords: np.ndarray,
    valid: np.ndarray | None = None,
    score: np.ndarray | None = None,
    num_views: np.ndarray | None = None,
) -> Path:
    """Write a ``.pts`` file from (42, 3) or right-hand (21, 3) coordinates in metres."""
    where = f"write_dhm_keypoints({path})"
    c = as_array(coords, f"{where}: coords", (None, 3))
    n = len(c)
    if n not in (len(DHM_PTS_JOINT_NAMES), NUM_PTS_JOINTS):
        raise ValueError(f"{where}: coords must have 21 or 42 rows, got {n}")
    valid = np.ones(n, bool) if valid is None else as_array(valid, f"{where}: valid", (n,), "bool")
    score = np.ones(n) if score is None else as_array(score, f"{where}: score", (n,))
    views = (
        np.ones(n, np.int64)
        if num_views is None
        else as_array(num_views, f"{where}: num_views", (n,), "int")
    )
    if (views < 0).any():
        raise ValueError(f"{where}: num_views must be >= 0")
    mm = c * MM_PER_M
    lines = [
        f"{k} {_fmt(mm[k, 0])} {_fmt(mm[k, 1])} {_fmt(mm[k, 2])} {_fmt(score[k])} {int(views[k])}"
        for k in np.flatnonzero(valid)
    ]
    with atomic_open(path, "w") as fh:
        fh.write("\n".join(lines) + ("\n" if lines else ""))
    return Path(path)


# --- cameras ------------------------------------------------------------------------------
@dataclass
class DHMCameras:
    """Cameras of a KRT file (world -> camera ``x_c = R x + t``, t in metres).

    Attributes:
        names: C camera names (e.g. ``'400002'``).
        K: (C, 3, 3) intrinsics (pixels); dist: (C, D) distortion; R: (C, 3, 3); t: (C, 3).
    """

    names: list[str]
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray

    def __len__(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise ValueError(f"unknown camera {name!r}") from None

    @property
    def centers(self) -> np.ndarray:
        """(C, 3) camera centres in the world (DHM's ``campos = -R^T t``)."""
        return -np.einsum("cji,cj->ci", self.R, self.t)

    def project(self, points: np.ndarray, camera: int | str) -> tuple[np.ndarray, np.ndarray]:
        """(N, 2) pixel coordinates and (N,) depths (m) of (N, 3) world points (no distortion)."""
        c = self.index(camera) if isinstance(camera, str) else int(camera)
        x = as_array(points, "project: points", (None, 3)) @ self.R[c].T + self.t[c]
        z = x[:, 2]
        if (np.abs(z) < 1e-12).any():
            raise ValueError("project: a point lies in the camera plane (depth 0)")
        uv = x[:, :2] / z[:, None] * self.K[c, [0, 1], [0, 1]] + self.K[c, :2, 2]
        return uv, z


def read_krt(path: str | os.PathLike) -> DHMCameras:
    """Read a KRT file (name / 3 K rows / distortion row / 3 [R|t] rows / blank), checked."""
    p = require_file(path, "DHM KRT camera file")
    try:
        raw = p.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError as err:
        raise ValueError(f"{p}: not UTF-8 text ({err})") from None
    names, Ks, dists, Rs, ts = [], [], [], [], []
    i = 0

    def row(k: int, n: int | None) -> list[float]:
        if k >= len(raw):
            raise ValueError(f"{p}: truncated: camera {names[-1]!r} ends at line {len(raw)}")
        vals = [_num(tok, p, k + 1) for tok in raw[k].split()]
        if n is not None and len(vals) != n:
            raise ValueError(f"{p}: line {k + 1}: expected {n} numbers, got {len(vals)}")
        return vals

    while i < len(raw):
        if not raw[i].strip():
            i += 1
            continue
        name = raw[i].strip()
        if name in names:
            raise ValueError(f"{p}: line {i + 1}: duplicate camera {name!r}")
        names.append(name)
        K = np.array([row(i + 1 + r, 3) for r in range(3)])
        dist = row(i + 4, None)
        ext = np.array([row(i + 5 + r, 4) for r in range(3)])
        if np.abs(K[2] - [0, 0, 1]).max() > 1e-6 or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ValueError(f"{p}: camera {name!r}: K needs last row (0, 0, 1), focal > 0")
        R = ext[:, :3]
        if np.abs(R @ R.T - np.eye(3)).max() > 1e-3 or np.linalg.det(R) < 0:
            raise ValueError(f"{p}: camera {name!r}: extrinsic rotation is not a rotation")
        if dists and len(dist) != len(dists[0]):
            raise ValueError(
                f"{p}: camera {name!r}: {len(dist)} distortion values, the first camera has "
                f"{len(dists[0])}"
            )
        Ks.append(K)
        dists.append(dist)
        Rs.append(R)
        ts.append(ext[:, 3] / MM_PER_M)
        i += 8
    if not names:
        raise ValueError(f"{p}: no cameras")
    return DHMCameras(
        names, np.array(Ks), np.array(dists).reshape(len(names), -1), np.array(Rs), np.array(ts)
    )


def write_krt(path: str | os.PathLike, cameras: DHMCameras) -> Path:
    """Write cameras in the KRT layout (t in metres, written in mm)."""
    c = len(cameras.names)
    where = f"write_krt({path})"
    K = as_array(cameras.K, f"{where}: K", (c, 3, 3))
    dist = as_array(cameras.dist, f"{where}: dist", (c, None))
    R = as_array(cameras.R, f"{where}: R", (c, 3, 3))
    t = as_array(cameras.t, f"{where}: t", (c, 3)) * MM_PER_M
    lines = []
    for k, name in enumerate(cameras.names):
        if not name.strip() or name != name.strip():
            raise ValueError(f"{where}: bad camera name {name!r}")
        lines.append(name)
        lines += [" ".join(_fmt(x) for x in K[k, r]) for r in range(3)]
        lines.append(" ".join(_fmt(x) for x in dist[k]))
        lines += [" ".join(_fmt(x) for x in [*R[k, r], t[k, r]]) for r in range(3)]
        lines.append("")
    with atomic_open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    return Path(path)


# --- scans --------------------------------------------------------------------------------
def read_dhm_scan(path: str | os.PathLike) -> PlyMesh:
    """Read a DHM scan PLY (world frame, mm) as metres."""
    mesh = read_ply(path)
    mesh.vertices = mesh.vertices / MM_PER_M
    return mesh


def write_dhm_scan(
    path: str | os.PathLike,
    vertices: np.ndarray,
    faces: np.ndarray | None = None,
    normals: np.ndarray | None = None,
) -> Path:
    """Write a scan given in metres as a DHM PLY (mm)."""
    v = as_array(vertices, f"write_dhm_scan({path}): vertices", (None, 3))
    return write_ply(path, v * MM_PER_M, faces=faces, normals=normals, double=True)
