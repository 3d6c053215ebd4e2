"""One image datamodule for every image head: FreiHAND- or DeepHandMesh-layout photographs,
cropped around the hand, with the crop's camera.

Shape letters: ``S`` crop side (pixels), ``K = 21`` keypoints, ``V`` MANO vertices (778 on
real FreiHAND, the world's model's count on the world).

``dataset=freihand`` reads a FreiHAND layout (:mod:`phrit.formats.freihand`: the world's
``data/world/freihand`` by default, ``FreiHAND_pub_v2`` with ``data.root=``): ``train`` = the
training samples but the last ``val_samples``, in every version of ``versions`` whose images
exist; ``val`` = those last samples (``gs``); ``test`` = the evaluation split (its 3D
annotations when present). ``dataset=dhm`` reads a DeepHandMesh layout
(:mod:`phrit.formats.dhm`, ``subject``): every (frame, camera) image of ``images/subject_S/
train`` is a training sample but those of the last ``val_sequences`` sequences (validation),
``test`` is ``images/subject_S/test``; keypoints come from the frame's ``.pts`` file moved into
the camera by its KRT extrinsics.

**The crop is a virtual camera**, so the targets stay exact under every augmentation: the
camera is rotated about its optical axis by the augmentation angle, ``R = R_z(angle)``, and
a new pinhole ``K_crop`` (focal f, centre c) is chosen so that the 2D keypoints' bounding box,
enlarged by ``bbox_scale`` and by the scale augmentation, fills the ``S x S`` crop, its centre
shifted by the shift augmentation. The image is warped by the homography
``K_crop R K^-1`` (bilinear; depth and masks nearest), 3D targets map as ``x_crop = R x``
(depth is unchanged: R keeps z). A horizontal flip mirrors the crop and the targets
(``x -> -x`` in the crop's camera; ``u -> S - 1 - u``) and toggles ``is_left``: a flipped
right hand is a left one and a flipped left hand a right one (a mesh's faces are reversed for
a left hand). The source's handedness is FreiHAND's ``{split}_is_left.json`` where it exists
(the open hand world renders a share of left hands; real FreiHAND and DHM are right hands).
Colour augmentation: brightness, contrast and saturation factors in ``1 +- color``. Images
are normalised with ImageNet's mean and std.

Each item::

    image         (3, S, S) float32   normalised crop
    K             (3, 3)    float32   the crop's intrinsics (pixel centres at integers)
    R             (3, 3)    float32   rotation from the source camera to the crop's camera
    keypoints     (K, 3)    float32   crop camera frame, metres (mirrored when flipped)
    keypoints_2d  (K, 2)    float32   K_crop-projected keypoints, pixels of the crop
    keypoint_valid (K,)     bool      annotated keypoints (DHM files may lack some; the others
                                      hold the valid ones' mean)
    vertices      (V, 3)    float32   FreiHAND only, when annotated: MANO vertices, same frame
    mask          (1, S, S) float32   the hand mask, when the dataset has one (1 = hand)
    depth         (1, S, S) float32   DHM only: depth in metres, 0 = none
    is_left       bool                the crop shows a left hand (a left source hand, or a
                                      flipped right one)
    index         int                 the item's index in its split

Without annotations (a FreiHAND evaluation split before release) the crop is centred on the
image, ``crop_fraction`` of its side, and the 3D keys are absent.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from phrit.formats.dhm import (
    dhm_depth_path,
    dhm_keypoints_path,
    dhm_krt_path,
    read_dhm_depth,
    read_dhm_keypoints,
    read_krt,
)
from phrit.formats.freihand import VERSIONS, read_freihand

__all__ = [
    "DATASETS",
    "Augmentation",
    "DHMImages",
    "FreiHANDImages",
    "ImageDataModule",
    "crop_camera",
    "warp",
]

DATASETS = ("freihand", "dhm")
IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)


@dataclass(frozen=True)
class Augmentation:
    """Train-time augmentation ranges (all off by default): ``scale`` (lo, hi) of the crop's
    content, ``rotation`` degrees (uniform +-), ``shift`` of the crop side (uniform +-),
    ``color`` jitter amplitude, ``flip`` probability."""

    scale: tuple[float, float] = (1.0, 1.0)
    rotation: float = 0.0
    shift: float = 0.0
    color: float = 0.0
    flip: float = 0.0


def _rot_z(degrees: float) -> np.ndarray:
    a = np.deg2rad(degrees)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def crop_camera(
    K: np.ndarray,
    points_2d: np.ndarray,
    size: int,
    bbox_scale: float,
    rotation: float = 0.0,
    scale: float = 1.0,
    shift: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(K_crop (3, 3), R (3, 3)) of the virtual crop camera (module docstring).

    ``points_2d`` (N, 2) pixels of the source image to frame (the 2D keypoints); ``rotation``
    degrees about the optical axis; ``scale`` > 1 zooms in; ``shift`` (2,) fraction of the
    crop.
    """
    R = _rot_z(rotation)
    rays = np.linalg.solve(K, np.concatenate([points_2d, np.ones((len(points_2d), 1))], 1).T).T
    q = rays @ R.T
    q = q[:, :2] / q[:, 2:]
    lo, hi = q.min(0), q.max(0)
    extent = max(float((hi - lo).max()), 1e-6) * bbox_scale
    f = size * scale / extent
    shift = np.zeros(2) if shift is None else np.asarray(shift)
    c = (size - 1) / 2 + shift * size - f * (lo + hi) / 2
    return np.array([[f, 0.0, c[0]], [0.0, f, c[1]], [0.0, 0.0, 1.0]]), R


def warp(image: np.ndarray, H: np.ndarray, size: int, nearest: bool = False) -> np.ndarray:
    """Warp (h, w[, c]) ``image`` by the homography ``H`` (source -> crop pixels, centres at
    integers) into an ``size`` x ``size`` crop; outside the source: 0."""
    from PIL import Image

    T = np.array([[1.0, 0.0, 0.5], [0.0, 1.0, 0.5], [0.0, 0.0, 1.0]])  # PIL: centres at +0.5
    inv = T @ np.linalg.inv(H) @ np.linalg.inv(T)
    inv = inv / inv[2, 2]
    coeffs = tuple(inv.ravel()[:8])
    method = Image.NEAREST if nearest else Image.BILINEAR
    if image.dtype == np.uint8:
        out = Image.fromarray(image).transform((size, size), Image.PERSPECTIVE, coeffs, method)
        return np.asarray(out)
    chans = image[..., None] if image.ndim == 2 else image
    planes = [
        np.asarray(
            Image.fromarray(chans[..., k].astype(np.float32), "F").transform(
                (size, size), Image.PERSPECTIVE, coeffs, method
            )
        )
        for k in range(chans.shape[2])
    ]
    out = np.stack(planes, -1)
    return out[..., 0] if image.ndim == 2 else out


def _load_rgb(path: Path) -> np.ndarray:
    from PIL import Image

    if not path.is_file():
        raise FileNotFoundError(f"image not found: {path}")
    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"))


def _load_mask(path: Path) -> np.ndarray:
    from PIL import Image

    with Image.open(path) as im:
        return np.asarray(im.convert("L")) > 127


class _CropDataset(Dataset):
    """Shared crop / augmentation / normalisation of the two layouts."""

    def __init__(self, size: int, bbox_scale: float, augment: Augmentation | None, seed: int):
        if int(size) < 8:
            raise ValueError(f"crop_size: expected >= 8 pixels, got {size}")
        self.size = int(size)
        self.bbox_scale = float(bbox_scale)
        self.augment = augment
        self.seed = int(seed)
        self.epoch = 0

    def _draw(self, index: int) -> dict:
        a = self.augment
        if a is None:
            return {
                "rotation": 0.0,
                "scale": 1.0,
                "shift": np.zeros(2),
                "flip": False,
                "color": np.ones(3),
            }
        rng = np.random.default_rng([self.seed, self.epoch, index])
        return {
            "rotation": float(rng.uniform(-a.rotation, a.rotation)),
            "scale": float(rng.uniform(*a.scale)),
            "shift": rng.uniform(-a.shift, a.shift, 2),
            "flip": bool(rng.random() < a.flip),
            "color": 1.0 + rng.uniform(-a.color, a.color, 3),
        }

    def _crop(
        self,
        index: int,
        rgb: np.ndarray,
        K: np.ndarray,
        xyz: np.ndarray | None,
        extra_3d: dict,
        planes: dict,
        valid: np.ndarray | None = None,
        is_left: bool = False,
    ) -> dict:
        """The item of the module docstring from a source image, its K, keypoints (K, 3) in the
        source camera (or None) and their validity (K,) (None = all), further 3D arrays,
        per-pixel planes (name -> (h, w)) and the source hand's side."""
        aug = self._draw(index)
        S = self.size
        if xyz is not None:
            valid = np.ones(len(xyz), bool) if valid is None else valid
            uv = xyz[valid] @ K.T
            uv = uv[:, :2] / uv[:, 2:]
        else:  # no annotation: the centre of the image
            h, w = rgb.shape[:2]
            side = 0.5 * min(h, w)
            uv = np.array([[w / 2 - side, h / 2 - side], [w / 2 + side, h / 2 + side]]) - 0.5
        Kc, R = crop_camera(K, uv, S, self.bbox_scale, aug["rotation"], aug["scale"], aug["shift"])
        H = Kc @ R @ np.linalg.inv(K)
        img = warp(rgb, H, S).astype(np.float32) / 255.0
        out_planes = {k: warp(v.astype(np.float32), H, S, nearest=True) for k, v in planes.items()}
        flip = aug["flip"]
        F = np.diag([-1.0, 1.0, 1.0]) if flip else np.eye(3)
        if flip:
            img = img[:, ::-1]
            out_planes = {k: v[:, ::-1] for k, v in out_planes.items()}
            Kc = Kc.copy()
            Kc[0, 2] = (S - 1) - Kc[0, 2]
        grey = img.mean(axis=2, keepdims=True)
        b, c, s = aug["color"]
        img = np.clip(((grey + s * (img - grey)) - 0.5) * c + 0.5, 0, 1) * b
        img = ((np.clip(img, 0, 1) - IMAGENET_MEAN) / IMAGENET_STD).astype(np.float32)
        item = {
            "image": torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1))),
            "K": torch.from_numpy(Kc.astype(np.float32)),
            "R": torch.from_numpy(R.astype(np.float32)),
            "is_left": bool(is_left) != flip,
            "index": index,
        }
        if xyz is not None:
            kc = xyz @ R.T @ F
            p = kc @ Kc.T
            item["keypoints"] = torch.from_numpy(kc.astype(np.float32))
            item["keypoints_2d"] = torch.from_numpy((p[:, :2] / p[:, 2:]).astype(np.float32))
            item["keypoint_valid"] = torch.from_numpy(valid.copy())
        for k, v in extra_3d.items():
            item[k] = torch.from_numpy((v @ R.T @ F).astype(np.float32))
        for k, v in out_planes.items():
            item[k] = torch.from_numpy(np.ascontiguousarray(v, dtype=np.float32)[None])
        return item


class FreiHANDImages(_CropDataset):
    """Crops of a FreiHAND-layout split (module docstring).

    Args:
        root: the dataset folder; split: ``training`` / ``evaluation``; samples: the sample
        indices to use; versions: image versions (training only; those whose first image is
        missing are skipped, an error if none is left).
    """

    def __init__(
        self,
        root: str | Path,
        split: str,
        samples: np.ndarray | None = None,
        versions: tuple[str, ...] = ("gs",),
        size: int = 128,
        bbox_scale: float = 1.3,
        augment: Augmentation | None = None,
        seed: int = 0,
    ) -> None:
        super().__init__(size, bbox_scale, augment, seed)
        self.data = read_freihand(root, split)
        n = len(self.data)
        self.samples = np.arange(n) if samples is None else np.asarray(samples, dtype=np.int64)
        if split == "evaluation":
            versions = ("gs",)
        for v in versions:
            if v not in VERSIONS:
                raise ValueError(f"versions: {v!r} is not one of {VERSIONS}")
        self.versions = [
            v
            for v in versions
            if len(self.samples) and self.data.image_path(int(self.samples[0]), v).is_file()
        ]
        if len(self.samples) and not self.versions:
            raise FileNotFoundError(
                f"FreiHAND {split}: no images of versions {list(versions)} under {root}/{split}"
                f"/rgb (first missing: {self.data.image_path(int(self.samples[0]), versions[0])})"
            )
        self.has_masks = split == "training" and (
            not len(self.samples) or self.data.mask_path(int(self.samples[0])).is_file()
        )

    def __len__(self) -> int:
        return len(self.samples) * len(self.versions)

    def __getitem__(self, index: int) -> dict:
        if not 0 <= index < len(self):
            raise IndexError(index)
        i = int(self.samples[index % len(self.samples)])
        version = self.versions[index // len(self.samples)]
        d = self.data
        rgb = _load_rgb(d.image_path(i, version))
        xyz = None if d.xyz is None else d.xyz[i]
        extra = {} if d.verts is None else {"vertices": d.verts[i]}
        planes = {"mask": _load_mask(d.mask_path(i))} if self.has_masks else {}
        return self._crop(index, rgb, d.K[i], xyz, extra, planes, is_left=bool(d.is_left[i]))


class DHMImages(_CropDataset):
    """Crops of a DeepHandMesh-layout split (module docstring).

    Args:
        root: the dataset folder; subject: its subject id; split: ``train`` / ``test``;
        sequences: the sequence names to use (None = all of the split).
    """

    def __init__(
        self,
        root: str | Path,
        subject: int = 1,
        split: str = "train",
        sequences: list[str] | None = None,
        size: int = 128,
        bbox_scale: float = 1.3,
        augment: Augmentation | None = None,
        seed: int = 0,
    ) -> None:
        super().__init__(size, bbox_scale, augment, seed)
        self.root, self.subject, self.split = Path(root), int(subject), split
        self.cameras = read_krt(dhm_krt_path(self.root))
        folder = self.root / "images" / f"subject_{self.subject}" / split
        if not folder.is_dir():
            raise FileNotFoundError(f"DHM {split} images not found: {folder}")
        items = []
        for path in sorted(folder.glob("*/cam*/image*.jpg")):
            seq, cam = path.parts[-3], path.parent.name[3:]
            if sequences is not None and seq not in sequences:
                continue
            items.append((seq, cam, int(path.stem[len("image") :]), path))
        if not items:
            raise FileNotFoundError(f"DHM {split}: no images under {folder}/*/cam*/")
        self.items = items
        self.sequences = sorted({it[0] for it in items})

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, index: int) -> dict:
        seq, cam, frame, path = self.items[index]
        c = self.cameras.index(cam)
        kp = read_dhm_keypoints(dhm_keypoints_path(self.root, self.subject, frame))
        xyz_world, valid = kp.right_openpose()
        if valid.sum() < 2:
            raise ValueError(
                f"{dhm_keypoints_path(self.root, self.subject, frame)}: fewer than 2 right-hand "
                "keypoints, nothing to crop around"
            )
        xyz = xyz_world @ self.cameras.R[c].T + self.cameras.t[c]
        xyz[~valid] = xyz[valid].mean(0)  # placeholders (keypoint_valid says which)
        depth_path = dhm_depth_path(self.root, self.subject, self.split, seq, cam, frame)
        planes = {}
        if depth_path.is_file():
            depth = read_dhm_depth(depth_path)
            planes = {"depth": depth, "mask": depth > 0}
        item = self._crop(index, _load_rgb(path), self.cameras.K[c], xyz, {}, planes, valid)
        item["frame"] = frame
        return item


class ImageDataModule(L.LightningDataModule):
    """``data=images`` (``conf/data/images.yaml``): train / val / test loaders of
    :class:`FreiHANDImages` or :class:`DHMImages` (module docstring)."""

    def __init__(
        self,
        dataset: str,
        root: str,
        crop_size: int = 128,
        bbox_scale: float = 1.3,
        batch_size: int = 16,
        num_workers: int = 0,
        seed: int = 0,
        versions: tuple[str, ...] = VERSIONS,
        val_samples: int = 16,
        subject: int = 1,
        val_sequences: int = 1,
        augment: dict | None = None,
    ) -> None:
        super().__init__()
        if dataset not in DATASETS:
            raise ValueError(f"data.dataset: expected one of {DATASETS}, got {dataset!r}")
        self.dataset, self.root = dataset, Path(root)
        if not self.root.is_dir():
            built = (self.root.parent / "world.json").is_file()  # an open hand world's folder
            hint = " (the open hand world's image sets are not built: make data-images)"
            raise FileNotFoundError(
                f"data.root: {dataset} folder not found: {self.root}{hint if built else ''}"
            )
        self.common = {"size": int(crop_size), "bbox_scale": float(bbox_scale), "seed": seed}
        self.augment = Augmentation(
            **{k: tuple(v) if k == "scale" else v for k, v in (augment or {}).items()}
        )
        self.batch_size, self.num_workers = int(batch_size), int(num_workers)
        self.versions, self.val_samples = tuple(versions), int(val_samples)
        self.subject, self.val_sequences = int(subject), int(val_sequences)
        self.sets: dict[str, Dataset] = {}

    def setup(self, stage: str | None = None) -> None:
        if self.sets:
            return
        if self.dataset == "freihand":
            n = len(read_freihand(self.root, "training"))
            n_val = min(self.val_samples, max(n - 1, 0))
            self.sets["train"] = FreiHANDImages(
                self.root,
                "training",
                np.arange(n - n_val),
                self.versions,
                augment=self.augment,
                **self.common,
            )
            self.sets["val"] = FreiHANDImages(
                self.root, "training", np.arange(n - n_val, n), ("gs",), **self.common
            )
            self.sets["test"] = FreiHANDImages(self.root, "evaluation", **self.common)
        else:
            full = DHMImages(self.root, self.subject, "train", **self.common)
            k = min(self.val_sequences, len(full.sequences) - 1)
            train_seq = full.sequences[: len(full.sequences) - k]
            val_seq = full.sequences[len(full.sequences) - k :]
            self.sets["train"] = DHMImages(
                self.root, self.subject, "train", train_seq, augment=self.augment, **self.common
            )
            if val_seq:
                self.sets["val"] = DHMImages(
                    self.root, self.subject, "train", val_seq, **self.common
                )
            self.sets["test"] = DHMImages(self.root, self.subject, "test", **self.common)

    def _loader(self, name: str, shuffle: bool) -> DataLoader:
        return DataLoader(
            self.sets[name],
            batch_size=self.batch_size,
            shuffle=shuffle,
            num_workers=self.num_workers,
        )

    def train_dataloader(self) -> DataLoader:
        trainer = getattr(self, "trainer", None)
        self.sets["train"].epoch = trainer.current_epoch if trainer is not None else 0
        return self._loader("train", True)

    def val_dataloader(self) -> DataLoader:
        if "val" not in self.sets:
            raise ValueError(f"{self.root}: one training sequence only, none left for validation")
        return self._loader("val", False)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", False)
