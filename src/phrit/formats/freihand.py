"""FreiHAND (Zimmermann et al., ICCV 2019): annotation JSON files and image paths.

Shape letters: ``N`` annotated samples, ``K = 21`` keypoints, ``V`` MANO vertices (778).

The layout of ``FreiHAND_pub_v2`` (``utils/fh_utils.py`` of ``lmb-freiburg/freihand``)::

    root/{split}_K.json       N x (3, 3) camera intrinsics (pixels)
    root/{split}_xyz.json     N x (21, 3) keypoints, camera frame, metres (OpenPose order)
    root/{split}_verts.json   N x (778, 3) MANO vertices, camera frame, metres
    root/{split}_mano.json    N x [[61 values]]: pose 48 | shape 10 | trans 3
    root/{split}_scale.json   N floats: the metric length of the reference bone
    root/{split}/rgb/%08d.jpg images;  root/training/mask/%08d.jpg masks
    root/{split}_is_left.json N booleans (ours, optional: the open hand world's left hands)

with ``split`` = ``training`` or ``evaluation``. Training samples exist in 4 *versions*
(``gs`` green screen, ``hom``, ``sample``, ``auto``; 4 N images): the image of sample ``i`` in
version ``k`` is ``%08d.jpg % (i + N * k)`` (``sample_version.map_id``); the evaluation split
has one version (``gs``).

Choices:

* The MANO vector is kept as stored, (N, 61): ``pose (48)`` is MANO's axis-angle pose
  (global rotation + 15 joints, relative to the mean pose as in FreiHAND's
  ``flat_hand_mean=False`` model), ``shape (10)`` the betas, and the last 3 the global
  translation (metres) in the v2 release, which is where ``verts`` come from. (The first
  release's ``split_theta`` read them as ``uv_root (2)`` + ``scale (1)``.) The properties
  :attr:`FreiHANDSet.pose` / ``shape`` / ``trans`` slice them.
* Required files: ``K`` and ``scale`` always, ``xyz`` and ``mano`` for ``training``. The rest
  is optional and None when absent (the evaluation annotations before their release). An
  optional file that exists is read and checked like a required one.
* Handedness: real FreiHAND has right hands only and no such file; the open hand world renders
  a share of its samples as left hands (xyz, verts mirrored x -> -x in the camera frame, the
  mano pose in the left convention of :class:`phrit.mano.ManoLayer`) and says which in the
  extra file ``{split}_is_left.json``. :attr:`FreiHANDSet.is_left` is all False without it.
* Every file must hold the same N; ``K`` must have last row (0, 0, 1) and positive focal
  lengths, ``scale`` must be positive, all values finite. Errors name the file and sample.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from phrit.conventions import NUM_KEYPOINTS
from phrit.formats._checks import (
    as_array,
    as_vector,
    atomic_open,
    check_json_leaves,
    fmt_shape,
    load_json,
    write_json,
)

__all__ = [
    "SPLITS",
    "VERSIONS",
    "FreiHANDSet",
    "freihand_image_path",
    "read_freihand",
    "write_freihand",
    "write_jpeg",
]

SPLITS = ("training", "evaluation")
VERSIONS = ("gs", "hom", "sample", "auto")
MANO_DIM = 61


def _check_split(split: str) -> str:
    if split not in SPLITS:
        raise ValueError(f"split: expected one of {SPLITS}, got {split!r}")
    return split


def freihand_image_path(
    root: str | os.PathLike, split: str, index: int, num_samples: int, version: str = "gs"
) -> Path:
    """Path of sample ``index``'s image (``num_samples`` = N annotated samples)."""
    _check_split(split)
    if version not in VERSIONS:
        raise ValueError(f"version: expected one of {VERSIONS}, got {version!r}")
    if split == "evaluation" and version != "gs":
        raise ValueError("version: the evaluation split has only the 'gs' version")
    if not 0 <= index < num_samples:
        raise ValueError(f"index: {index} outside [0, {num_samples})")
    return Path(root) / split / "rgb" / f"{index + num_samples * VERSIONS.index(version):08d}.jpg"


@dataclass
class FreiHANDSet:
    """A FreiHAND split (metres, camera frame).

    Attributes:
        root: the dataset folder.
        split: ``'training'`` or ``'evaluation'``.
        K: (N, 3, 3) intrinsics.
        scale: (N,) reference bone lengths.
        xyz: (N, 21, 3) keypoints, or None.
        verts: (N, V, 3) MANO vertices, or None.
        mano: (N, 61) MANO parameters, or None.
        is_left: (N,) bool, the left hands (``{split}_is_left.json``; all False without it).
    """

    root: Path
    split: str
    K: np.ndarray
    scale: np.ndarray
    xyz: np.ndarray | None = None
    verts: np.ndarray | None = None
    mano: np.ndarray | None = None
    is_left: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.is_left is None:
            self.is_left = np.zeros(len(self), dtype=bool)

    def __len__(self) -> int:
        return int(self.K.shape[0])

    @property
    def pose(self) -> np.ndarray | None:
        """(N, 48) MANO axis-angle pose (global + 15 joints), or None."""
        return None if self.mano is None else self.mano[:, :48]

    @property
    def shape(self) -> np.ndarray | None:
        """(N, 10) MANO betas, or None."""
        return None if self.mano is None else self.mano[:, 48:58]

    @property
    def trans(self) -> np.ndarray | None:
        """(N, 3) global translation, or None."""
        return None if self.mano is None else self.mano[:, 58:61]

    def image_path(self, i: int, version: str = "gs") -> Path:
        """Path of sample ``i``'s image in ``version`` (see module doc)."""
        return freihand_image_path(self.root, self.split, i, len(self), version)

    def mask_path(self, i: int) -> Path:
        """Path of training sample ``i``'s mask."""
        if self.split != "training":
            raise ValueError("mask_path: only the training split has masks")
        if not 0 <= i < len(self):
            raise ValueError(f"index: {i} outside [0, {len(self)})")
        return self.root / "training" / "mask" / f"{i:08d}.jpg"


def _ndim(x: object) -> int:
    try:
        return int(np.ndim(x))
    except (ValueError, TypeError):  # ragged
        return -1


def _per_sample(path: Path, items: object, shape: tuple) -> np.ndarray:
    """A JSON list of per-sample arrays -> (N, *shape) float64; errors name the sample.

    A None in ``shape`` takes the size of sample 0 (all samples must agree).
    """
    if not isinstance(items, list):
        raise ValueError(f"{path}: expected a list with one entry per sample")
    if not items:
        return np.zeros((0, *(0 if s is None else s for s in shape)))
    try:  # true / "1.5" would become numbers in np.asarray: name the sample holding one
        check_json_leaves(items, str(path))
    except ValueError:
        for i, item in enumerate(items):
            check_json_leaves(item, f"{path}: sample {i}: value ")
        raise
    first = np.shape(items[0]) if _ndim(items[0]) == len(shape) else None
    want = tuple(
        (first[d] if first is not None else -1) if s is None else s for d, s in enumerate(shape)
    )
    try:
        arr = np.asarray(items, dtype=np.float64)
    except (ValueError, TypeError):
        arr = None
    if arr is None or arr.shape[1:] != want:
        for i, item in enumerate(items):
            try:
                a = np.asarray(item, dtype=np.float64)
            except (ValueError, TypeError):
                raise ValueError(f"{path}: sample {i}: not a regular numeric array") from None
            if a.shape != want:
                expect = fmt_shape(shape) if i == 0 else str(want)
                raise ValueError(f"{path}: sample {i}: expected shape {expect}, got {a.shape}")
        raise ValueError(f"{path}: entries are not a regular array")  # pragma: no cover
    bad = ~np.isfinite(arr.reshape(len(arr), -1)).all(1)
    if bad.any():
        raise ValueError(f"{path}: sample {int(np.flatnonzero(bad)[0])}: contains NaN or inf")
    return arr


def _check_K(path: Path | str, K: np.ndarray) -> None:
    last = np.abs(K[:, 2] - np.array([0.0, 0.0, 1.0])).max(1) > 1e-6
    focal = (K[:, 0, 0] <= 0) | (K[:, 1, 1] <= 0)
    bad = last | focal
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        what = "last row must be (0, 0, 1)" if last[i] else "focal lengths must be positive"
        raise ValueError(f"{path}: sample {i}: K {what}")


def read_freihand(
    root: str | os.PathLike, split: str = "training", check_images: bool = False
) -> FreiHANDSet:
    """Read a FreiHAND split's annotations fully and check them (module docstring).

    Args:
        root: the dataset folder (holding ``training_K.json`` ...).
        split: ``'training'`` or ``'evaluation'``.
        check_images: also require every sample's ``gs`` image to exist.

    Raises:
        FileNotFoundError: a required file (or, with ``check_images``, an image) is missing.
        ValueError: invalid JSON, wrong shapes, unequal sample counts, bad K / scale.
    """
    _check_split(split)
    root = Path(root)
    required = {"K", "scale"} | ({"xyz", "mano"} if split == "training" else set())
    shapes = {
        "K": (3, 3),
        "xyz": (NUM_KEYPOINTS, 3),
        "verts": (None, 3),
        "mano": (MANO_DIM,),
        "scale": (),
    }
    out: dict[str, np.ndarray | None] = {}
    for key, shape in shapes.items():
        path = root / f"{split}_{key}.json"
        if not path.is_file():
            if key in required:
                raise FileNotFoundError(f"FreiHAND {split} {key} file not found: {path}")
            out[key] = None
            continue
        items = load_json(path, f"FreiHAND {key} file")
        nested = isinstance(items, list) and bool(items) and _ndim(items[0]) == len(shape) + 1
        if key in ("mano", "scale") and nested:  # [[61 values]] / [[s]] per sample
            arr = _per_sample(path, items, (1, *shape))[:, 0]
        else:
            arr = _per_sample(path, items, shape)
        out[key] = arr
    n = len(out["K"])
    for key, arr in out.items():
        if arr is not None and len(arr) != n:
            raise ValueError(
                f"{root / f'{split}_{key}.json'}: {len(arr)} samples, but {split}_K.json has {n}"
            )
    is_left = _read_is_left(root / f"{split}_is_left.json", n)
    _check_K(root / f"{split}_K.json", out["K"])
    if (out["scale"] <= 0).any():
        i = int(np.flatnonzero(out["scale"] <= 0)[0])
        raise ValueError(f"{root / f'{split}_scale.json'}: sample {i}: scale must be positive")
    data = FreiHANDSet(
        root, split, out["K"], out["scale"], out["xyz"], out["verts"], out["mano"], is_left
    )
    if check_images:
        for i in range(n):
            img = data.image_path(i)
            if not img.is_file():
                raise FileNotFoundError(f"FreiHAND {split} image of sample {i} not found: {img}")
    return data


def _read_is_left(path: Path, n: int) -> np.ndarray | None:
    """The optional handedness file: a JSON list of N booleans (None when absent)."""
    if not path.is_file():
        return None
    items = load_json(path, "FreiHAND is_left file")
    if not isinstance(items, list):
        raise ValueError(f"{path}: expected a list of booleans, one per sample")
    for i, item in enumerate(items):
        if not isinstance(item, bool):
            raise ValueError(f"{path}: sample {i}: expected true or false, got {item!r}")
    if len(items) != n:
        raise ValueError(f"{path}: {len(items)} samples, but the split's K file has {n}")
    return np.array(items, dtype=bool).reshape(n)


def write_jpeg(path: str | os.PathLike, image: np.ndarray, quality: int = 95) -> Path:
    """Write an (H, W, 3) uint8 RGB image as JPEG, atomically."""
    from PIL import Image

    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(
            f"write_jpeg({path}): expected an (H, W, 3) uint8 image, got {img.shape} {img.dtype}"
        )
    with atomic_open(path, "wb") as fh:
        Image.fromarray(img, "RGB").save(fh, format="JPEG", quality=quality)
    return Path(path)


def write_freihand(
    root: str | os.PathLike,
    split: str,
    K: np.ndarray,
    scale: np.ndarray,
    xyz: np.ndarray | None = None,
    verts: np.ndarray | None = None,
    mano: np.ndarray | None = None,
    images: list[np.ndarray] | np.ndarray | None = None,
    is_left: np.ndarray | None = None,
) -> FreiHANDSet:
    """Write a split in the FreiHAND layout (JSON files, optional ``gs`` images), atomically.

    Args:
        root: the dataset folder.
        split: ``'training'`` (needs ``xyz`` and ``mano``) or ``'evaluation'``.
        K: (N, 3, 3); scale: (N,); xyz: (N, 21, 3); verts: (N, V, 3); mano: (N, 61).
        images: N (H, W, 3) uint8 images, written as ``{split}/rgb/%08d.jpg`` (version gs).
        is_left: (N,) bool, written as ``{split}_is_left.json`` (module docstring); None: no
            file (right hands, as real FreiHAND).

    Returns:
        the written split, as :func:`read_freihand` reads it back.
    """
    _check_split(split)
    root = Path(root)
    where = f"write_freihand({root}, {split})"
    K = as_array(K, f"{where}: K", (None, 3, 3))
    n = K.shape[0]
    _check_K(where, K)
    scale = as_vector(scale, f"{where}: scale", n)
    if (scale <= 0).any():
        raise ValueError(f"{where}: scale must be positive")
    if split == "training" and (xyz is None or mano is None):
        raise ValueError(f"{where}: the training split needs xyz and mano")
    arrays = {"K": K, "scale": scale}
    if xyz is not None:
        arrays["xyz"] = as_array(xyz, f"{where}: xyz", (n, NUM_KEYPOINTS, 3))
    if verts is not None:
        arrays["verts"] = as_array(verts, f"{where}: verts", (n, None, 3))
    if mano is not None:
        arrays["mano"] = as_array(mano, f"{where}: mano", (n, MANO_DIM))
    if is_left is not None:
        is_left = np.asarray(is_left)
        if is_left.shape != (n,) or is_left.dtype != np.bool_:
            raise ValueError(
                f"{where}: is_left must be ({n},) bool, got {is_left.shape} {is_left.dtype}"
            )
    if images is not None and len(images) != n:
        raise ValueError(f"{where}: {len(images)} images for {n} samples")
    for key, arr in arrays.items():
        value = arr[:, None, :] if key == "mano" else arr  # the real [[61 values]] nesting
        write_json(root / f"{split}_{key}.json", value.tolist())
    if is_left is not None:
        write_json(root / f"{split}_is_left.json", [bool(x) for x in is_left])
    if images is not None:
        for i, img in enumerate(images):
            write_jpeg(freihand_image_path(root, split, i, n), img)
    return FreiHANDSet(
        root,
        split,
        K,
        scale,
        arrays.get("xyz"),
        arrays.get("verts"),
        arrays.get("mano"),
        None if is_left is None else is_left.copy(),
    )
