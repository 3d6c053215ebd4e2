"""YouTube 3D Hands (YT3D, Kulon et al. CVPR 2020) annotation JSON: reader and writer.

Shape letters: ``N`` annotations (hands), ``M`` images, ``V`` mesh vertices (778, MANO order).

The real files (``youtube_{train,val,test}.json``, layout of ``load_db.py`` in
``snap-research/arielai_youtube_3d_hands``) hold::

    {"images":      [{"name": "youtube/VIDEO_ID/video/frames/FRAME_ID.png",
                      "width": int, "height": int, "id": int}, ...],
     "annotations": [{"vertices": [[x, y, z] * V], "is_left": 0 | 1,
                      "image_id": int, "id": int}, ...]}

An image can hold several hands. Vertices follow MANO's vertex order (faces from MANO).

**Units: not metres.** YT3D's meshes are MANO fits to 2D OpenPose keypoints under a weak
perspective camera: ``x, y`` are *pixel* coordinates in the image (x right, y down; the
authors' ``viz_sample`` plots ``vertices[:, :2]`` over the image) and ``z`` is depth in the
same pixel scale, up to an unknown offset; the paper's errors are reported in px. The reader
returns the file's values unchanged (:attr:`YT3DSet.unit` is ``"px"``); a task that needs
metric hands must fix a scale itself (e.g. by a reference bone length) -- the y-down axis also
mirrors handedness with respect to a right-handed frame. HALO's YT3D experiments instead use
MANO parameters from the authors that the public JSON does not contain.

Extension: an optional top-level ``"unit"`` key (``"px"`` or ``"m"``), which real files lack
(they read as ``"px"``). The writer writes it only when the unit is not ``"px"``, so the open
hand world can store metric meshes in this layout and have them read back as metres.

Checks: the two lists exist; every image has a string ``name``, positive integer ``width`` /
``height`` and a unique integer ``id``; every annotation has ``vertices`` of one common
shape (V, 3), finite, a 0/1 ``is_left``, a unique integer ``id`` and an ``image_id`` that
exists. Errors name the file and the entry (``annotations[12] (id 345)``) and the field.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from phrit.formats._checks import as_array, check_json_leaves, load_json, write_json

__all__ = ["UNITS", "YT3DSet", "read_yt3d", "write_yt3d"]

#: Units a YT3D-layout file may declare (extension key ``"unit"``; real files: pixels).
UNITS = ("px", "m")


@dataclass
class YT3DSet:
    """A YT3D split.

    Attributes:
        vertices: (N, V, 3) float64 in the file's unit (:attr:`unit`, pixels for real YT3D).
        is_left: (N,) bool.
        image_ids: (N,) int64 -- each annotation's ``image_id``.
        annotation_ids: (N,) int64.
        image_table_ids: (M,) int64 ids of the ``images`` entries.
        image_names: M names (paths relative to the dataset root).
        image_widths: (M,) int64.
        image_heights: (M,) int64.
        unit: the vertices' unit, ``"px"`` for YT3D files.
    """

    vertices: np.ndarray
    is_left: np.ndarray
    image_ids: np.ndarray
    annotation_ids: np.ndarray
    image_table_ids: np.ndarray
    image_names: list[str]
    image_widths: np.ndarray
    image_heights: np.ndarray
    unit: str = "px"

    def __post_init__(self) -> None:
        self.validate("YT3DSet")

    def validate(self, where: str) -> None:
        """Coerce dtypes and check shapes / cross references; errors start with ``where``."""
        if self.unit not in UNITS:
            raise ValueError(f"{where}: unit must be one of {UNITS}, got {self.unit!r}")
        self.vertices = as_array(self.vertices, f"{where}: vertices", (None, None, 3))
        n = self.vertices.shape[0]
        self.is_left = as_array(self.is_left, f"{where}: is_left", (n,), kind="bool")
        self.image_ids = as_array(self.image_ids, f"{where}: image_ids", (n,), kind="int")
        self.annotation_ids = as_array(
            self.annotation_ids, f"{where}: annotation_ids", (n,), kind="int"
        )
        self.image_table_ids = as_array(
            self.image_table_ids, f"{where}: image_table_ids", (None,), kind="int"
        )
        m = self.image_table_ids.shape[0]
        self.image_names = [str(s) for s in self.image_names]
        if len(self.image_names) != m:
            raise ValueError(f"{where}: {len(self.image_names)} image names for {m} images")
        self.image_widths = as_array(self.image_widths, f"{where}: image_widths", (m,), kind="int")
        self.image_heights = as_array(
            self.image_heights, f"{where}: image_heights", (m,), kind="int"
        )
        if m and (self.image_widths.min() <= 0 or self.image_heights.min() <= 0):
            raise ValueError(f"{where}: image widths / heights must be positive")
        pairs = (("image_table_ids", self.image_table_ids), ("annotation_ids", self.annotation_ids))
        for name, ids in pairs:
            uniq, counts = np.unique(ids, return_counts=True)
            if (counts > 1).any():
                raise ValueError(f"{where}: duplicate {name} {uniq[counts > 1][:5].tolist()}")
        known = np.isin(self.image_ids, self.image_table_ids)
        if not known.all():
            i = int(np.flatnonzero(~known)[0])
            raise ValueError(
                f"{where}: annotation {i} refers to image_id {int(self.image_ids[i])}, "
                "which is not in the images table"
            )

    def __len__(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def num_vertices(self) -> int:
        return int(self.vertices.shape[1])

    @property
    def image_index(self) -> np.ndarray:
        """(N,) int64 row of each annotation's image in the image table."""
        order = np.argsort(self.image_table_ids)
        return order[np.searchsorted(self.image_table_ids[order], self.image_ids)]

    def image_name(self, i: int) -> str:
        """Image path (relative to the dataset root) of annotation ``i``."""
        return self.image_names[int(self.image_index[i])]

    def image_size(self, i: int) -> tuple[int, int]:
        """(width, height) of annotation ``i``'s image."""
        k = int(self.image_index[i])
        return int(self.image_widths[k]), int(self.image_heights[k])


def _field(entry: dict, key: str, where: str) -> Any:
    if key not in entry:
        raise ValueError(f"{where}: missing key {key!r}")
    return entry[key]


def _int(value: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | float) or int(value) != value:
        raise ValueError(f"{where}: expected an integer, got {value!r}")
    return int(value)


def read_yt3d(path: str | os.PathLike) -> YT3DSet:
    """Read a YT3D annotation JSON fully and check it (module docstring).

    Raises:
        FileNotFoundError: no such file.
        ValueError: invalid JSON, missing key, wrong shape or type, dangling ``image_id``,
            duplicate id; the message names the file and the entry.
    """
    p = Path(path)
    doc = load_json(p, "YT3D annotation file")
    if not isinstance(doc, dict):
        raise ValueError(f"{p}: expected a JSON object with 'images' and 'annotations'")
    images = _field(doc, "images", str(p))
    anns = _field(doc, "annotations", str(p))
    for key, value in (("images", images), ("annotations", anns)):
        if not isinstance(value, list):
            raise ValueError(f"{p}: '{key}' must be a list, got {type(value).__name__}")

    names, widths, heights, table_ids = [], [], [], []
    for i, im in enumerate(images):
        where = f"{p}: images[{i}]"
        if not isinstance(im, dict):
            raise ValueError(f"{where}: expected an object")
        name = _field(im, "name", where)
        if not isinstance(name, str):
            raise ValueError(f"{where}: 'name' must be a string")
        names.append(name)
        widths.append(_int(_field(im, "width", where), f"{where}: 'width'"))
        heights.append(_int(_field(im, "height", where), f"{where}: 'height'"))
        table_ids.append(_int(_field(im, "id", where), f"{where}: 'id'"))
        if widths[-1] <= 0 or heights[-1] <= 0:
            raise ValueError(f"{where}: width / height must be positive")
    seen: dict[int, int] = {}
    for i, k in enumerate(table_ids):
        if k in seen:
            raise ValueError(f"{p}: images[{i}]: duplicate id {k} (also images[{seen[k]}])")
        seen[k] = i

    image_ids, ann_ids, is_left, verts = [], [], [], []
    ann_seen: dict[int, int] = {}
    for i, ann in enumerate(anns):
        where = f"{p}: annotations[{i}]"
        if not isinstance(ann, dict):
            raise ValueError(f"{where}: expected an object")
        aid = _int(_field(ann, "id", where), f"{where}: 'id'")
        where = f"{where} (id {aid})"
        if aid in ann_seen:
            raise ValueError(f"{where}: duplicate id (also annotations[{ann_seen[aid]}])")
        ann_seen[aid] = i
        ann_ids.append(aid)
        iid = _int(_field(ann, "image_id", where), f"{where}: 'image_id'")
        if iid not in seen:
            raise ValueError(f"{where}: image_id {iid} is not in 'images'")
        image_ids.append(iid)
        left = _field(ann, "is_left", where)
        if isinstance(left, str) or left not in (0, 1):
            raise ValueError(f"{where}: 'is_left' must be 0/1 or a boolean, got {left!r}")
        is_left.append(bool(left))
        verts.append(_field(ann, "vertices", where))

    if verts:
        try:  # true / "1.5" would become numbers in np.asarray: name the annotation
            check_json_leaves(verts, f"{p}: 'vertices'")
        except ValueError:
            for i, v in enumerate(verts):
                check_json_leaves(v, f"{p}: annotations[{i}] (id {ann_ids[i]}): 'vertices'")
            raise
        try:
            arr = np.asarray(verts, dtype=np.float64)
        except (ValueError, TypeError):
            arr = None
        if arr is None or arr.ndim != 3 or arr.shape[2] != 3:
            ref = as_array(verts[0], f"{p}: annotations[0]: 'vertices'", (None, 3))
            for i, v in enumerate(verts):
                where = f"{p}: annotations[{i}] (id {ann_ids[i]}): 'vertices'"
                as_array(v, where, ref.shape)
            raise ValueError(f"{p}: 'vertices' are not a regular (N, V, 3) array")
        if not np.isfinite(arr).all():
            i = int(np.flatnonzero(~np.isfinite(arr).all(axis=(1, 2)))[0])
            raise ValueError(f"{p}: annotations[{i}] (id {ann_ids[i]}): 'vertices' has NaN/inf")
    else:
        arr = np.zeros((0, 0, 3))
    data = YT3DSet.__new__(YT3DSet)
    data.vertices, data.is_left = arr, np.array(is_left, dtype=bool)
    data.image_ids, data.annotation_ids = np.array(image_ids, np.int64), np.array(ann_ids, np.int64)
    data.image_table_ids = np.array(table_ids, np.int64)
    data.image_names = names
    data.image_widths, data.image_heights = np.array(widths, np.int64), np.array(heights, np.int64)
    data.unit = doc.get("unit", "px")
    data.validate(str(p))
    return data


def write_yt3d(path: str | os.PathLike, data: YT3DSet) -> Path:
    """Write ``data`` in the YT3D JSON layout (``is_left`` as 0/1; ``unit`` key unless px)."""
    if not isinstance(data, YT3DSet):
        raise ValueError(f"write_yt3d: expected a YT3DSet, got {type(data).__name__}")
    data.validate(f"write_yt3d({path})")
    doc: dict = {
        "images": [
            {"name": n, "width": int(w), "height": int(h), "id": int(k)}
            for n, w, h, k in zip(
                data.image_names,
                data.image_widths,
                data.image_heights,
                data.image_table_ids,
                strict=True,
            )
        ],
        "annotations": [
            {"vertices": v, "is_left": int(left), "image_id": int(iid), "id": int(aid)}
            for v, left, iid, aid in zip(
                data.vertices.tolist(),
                data.is_left,
                data.image_ids,
                data.annotation_ids,
                strict=True,
            )
        ],
    }
    if data.unit != "px":
        doc["unit"] = data.unit
    return write_json(path, doc)
