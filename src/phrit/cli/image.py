"""``phrit-image``: hand meshes from a folder of photographs with a trained image head.

    phrit-image photos/ --checkpoint outputs/bench-freihand/phrit_low/checkpoints/last.ckpt \
        --out meshes/ [--left] [--focal 600]

Every file of the folder (sorted; sidecar ``.json`` files excepted) is one hand. Optional
sidecar ``<stem>.json``: ``{"bbox": [x0, y0, x1, y1]}`` or ``{"keypoints_2d": 21 x [u, v]}``
(pixels; the crop frames them, enlarged by the run's ``bbox_scale``), ``"is_left": bool``
(overrides ``--left``), ``"K": 3 x 3`` (else ``--focal``, default the image's longer side x 2,
centred principal point). Without a box the crop is the centred square of ``--crop-fraction``
of the shorter side. Per image ``<name>`` (the file's whole name, so ``x.jpg`` and ``x.png``
get results of their own): ``<name>.ply`` (the head's mesh, the source camera's frame,
metres), ``<name>.json`` (keypoints (21, 3) in the camera, OpenPose order; γ for the PHRIT
heads; is_left, K, the checkpoint) and ``<name>.overlay.png`` (crop | overlay | mesh).
``--out`` must be outside the input folder (neither the folder nor a folder inside it): there
its results would overwrite sidecars and be read as photos by a rerun.

The checkpoint is checked before any image is read: a missing, empty, truncated or unreadable
file, one of another task (a PHRIT layer's ``HandModelTask`` checkpoint) or one whose config
does not build an image head is one line naming the file, exit code 2. A file that cannot be
decoded (not an image, corrupt, or a header over :data:`MAX_PIXELS` pixels: a decompression
bomb), a grey-scale image (the heads see colour), an image under ``--min-size`` pixels on a
side, or a malformed sidecar is reported on one line naming the file and skipped; the rest are
processed; the exit code is 1 when any was skipped.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np
import torch

from phrit.util.atomic import atomic_path, write_bytes, write_json

__all__ = ["MAX_PIXELS", "load_image_task", "load_photo", "main", "reconstruct_folder"]

#: The most pixels a photo may declare (64 MP, 192 MB as RGB): above the photos of common phone
#: (12-50 MP) and full-frame (up to 61 MP) cameras, below PIL's own decompression-bomb limit.
#: A larger header is refused before anything is decoded.
MAX_PIXELS = 64_000_000


def _why(err: BaseException) -> str:
    """``Type: first line of the message`` of ``err``; of torch's ``weights_only`` refusal, the
    unpickler's reason (the rest of it is advice to load with ``weights_only=False``)."""
    text = str(err)
    if "WeightsUnpickler error:" in text:
        text = text.split("WeightsUnpickler error:", 1)[1].split("Check the documentation")[0]
        text = " ".join(text.split())
    text = (text.strip().splitlines() or [""])[0]
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


def load_photo(path: Path, min_size: int) -> np.ndarray:
    """``(h, w, 3)`` uint8 RGB of ``path``; a ValueError naming it when it is not an image,
    cannot be decoded, declares over :data:`MAX_PIXELS` pixels, is grey-scale (mode L / LA / 1
    / I / F, or three identical channels) or is smaller than ``min_size`` on a side."""
    from PIL import Image, UnidentifiedImageError

    try:
        with warnings.catch_warnings():
            # a decoder's own bomb warning (a frame larger than the header says) refuses too
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            limit, Image.MAX_IMAGE_PIXELS = Image.MAX_IMAGE_PIXELS, None
            try:  # the header only; its size is tested against MAX_PIXELS, PIL's limit is higher
                im = Image.open(path)
            finally:
                Image.MAX_IMAGE_PIXELS = limit
            with im:
                w, h = im.size
                if w * h <= MAX_PIXELS:
                    im.load()
                    mode = im.mode
                    rgb = np.asarray(im.convert("RGB"))
    except UnidentifiedImageError as err:
        raise ValueError(f"{path}: not an image ({type(err).__name__})") from None
    except Exception as err:  # noqa: BLE001 - any decoder failure (OSError, SyntaxError, ...)
        raise ValueError(f"{path}: not an image, or a corrupt one ({_why(err)})") from None
    if w * h > MAX_PIXELS:
        raise ValueError(
            f"{path}: {w} x {h} pixels, over the limit of {MAX_PIXELS:,} "
            "(a decompression bomb, or a photo to downscale first); not decoded"
        )
    if mode in ("1", "L", "LA", "I", "I;16", "F") or (
        np.array_equal(rgb[..., 0], rgb[..., 1]) and np.array_equal(rgb[..., 1], rgb[..., 2])
    ):
        raise ValueError(f"{path}: grey-scale image (mode {mode}); the heads need colour")
    h, w = rgb.shape[:2]
    if min(h, w) < min_size:
        raise ValueError(f"{path}: {w} x {h} pixels, under the minimum {min_size} on a side")
    return rgb


def _sidecar(path: Path) -> dict:
    side = path.with_suffix(".json")
    if not side.is_file():
        return {}
    from phrit.formats._checks import json_array, load_json

    obj = load_json(side, "phrit-image sidecar")
    if not isinstance(obj, dict):
        raise ValueError(f"{side}: expected an object with bbox / keypoints_2d / is_left / K")
    out = {}
    if "bbox" in obj:
        b = json_array(obj["bbox"], f"{side}: bbox", (4,))
        if not (b[2] > b[0] and b[3] > b[1]):
            raise ValueError(f"{side}: bbox: expected [x0, y0, x1, y1] with x1 > x0, y1 > y0")
        out["points"] = np.array([[b[0], b[1]], [b[2], b[3]]])
    if "keypoints_2d" in obj:
        out["points"] = json_array(obj["keypoints_2d"], f"{side}: keypoints_2d", (21, 2))
    if "K" in obj:
        out["K"] = json_array(obj["K"], f"{side}: K", (3, 3))
    if "is_left" in obj:
        if not isinstance(obj["is_left"], bool):
            raise ValueError(f"{side}: is_left: expected true or false")
        out["is_left"] = obj["is_left"]
    return out


def _crop(rgb, K, points, size, bbox_scale, crop_fraction):
    from phrit.data.images import IMAGENET_MEAN, IMAGENET_STD, crop_camera, warp

    h, w = rgb.shape[:2]
    if points is None:
        half = 0.5 * crop_fraction * min(h, w)
        c = np.array([(w - 1) / 2, (h - 1) / 2])
        points, bbox_scale = np.array([c - half, c + half]), 1.0
    Kc, R = crop_camera(K, points, size, bbox_scale)
    img = warp(rgb, Kc @ R @ np.linalg.inv(K), size).astype(np.float32) / 255.0
    img = (img - IMAGENET_MEAN) / IMAGENET_STD
    return torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1), np.float32)), Kc, R


def load_image_task(checkpoint: str | Path, device: str = "cpu"):
    """The :class:`~phrit.tasks.image_recon.ImageReconTask` of ``checkpoint`` on ``device``, in
    eval mode. A missing file is a FileNotFoundError; every other way the file is unusable
    (empty, truncated or corrupt, not a dict, another task's checkpoint, a config and weights
    that do not build an image head) and a device that is not available are a ValueError
    naming it."""
    from phrit.tasks.image_recon import ImageReconTask

    checkpoint = Path(checkpoint)
    if not checkpoint.is_file():
        raise FileNotFoundError(f"{checkpoint}: checkpoint not found")
    if checkpoint.stat().st_size == 0:
        raise ValueError(f"{checkpoint}: empty file (0 bytes), not a checkpoint")
    try:
        ckpt = torch.load(checkpoint, map_location="cpu", weights_only=True)
    except Exception as err:  # noqa: BLE001 - any failure to read it (a cut zip: OSError too)
        raise ValueError(
            f"{checkpoint}: not a readable PyTorch checkpoint (truncated, corrupt, or holding "
            f"objects torch.load(weights_only=True) refuses; {_why(err)})"
        ) from None
    if not isinstance(ckpt, dict):
        raise ValueError(
            f"{checkpoint}: not an image head's checkpoint (it holds a {type(ckpt).__name__}, "
            "not a dict)"
        )
    hp = ckpt.get("hyper_parameters")
    if isinstance(hp, dict) and "network" in hp and "head" not in hp:
        raise ValueError(
            f"{checkpoint}: a PHRIT layer checkpoint (HandModelTask), not an image head's "
            "(ImageReconTask, e.g. outputs/bench-freihand/<head>/checkpoints/last.ckpt); "
            "the layer's checkpoint is for phrit-infer / phrit-fit"
        )
    if not (isinstance(hp, dict) and isinstance(hp.get("head"), dict) and "backbone" in hp):
        raise ValueError(
            f"{checkpoint}: not an image head's checkpoint (ImageReconTask): no "
            "'hyper_parameters.head' / 'hyper_parameters.backbone'"
        )
    if not isinstance(ckpt.get("state_dict"), dict):
        raise ValueError(f"{checkpoint}: not an image head's checkpoint (no 'state_dict')")
    del ckpt
    try:
        task = ImageReconTask.load_from_checkpoint(
            checkpoint, map_location="cpu", weights_only=True
        )
    except FileNotFoundError as err:  # a file its config names (the MANO model, the layer)
        raise FileNotFoundError(f"{checkpoint}: {err}") from None
    except ValueError as err:
        raise ValueError(f"{checkpoint}: {' '.join(str(err).split())}") from None
    except (KeyError, TypeError, RuntimeError, AttributeError, ImportError) as err:
        raise ValueError(
            f"{checkpoint}: the checkpoint's config and weights do not build an image head "
            f"({_why(err)})"
        ) from None
    try:
        return task.to(device).eval()
    except (RuntimeError, AssertionError) as err:  # an unknown or unavailable device
        raise ValueError(f"--device {device}: {_why(err)}") from None


def reconstruct_folder(
    folder: str | Path,
    checkpoint: str | Path,
    out: str | Path,
    left: bool = False,
    focal: float | None = None,
    crop_fraction: float = 0.8,
    min_size: int = 32,
    device: str = "cpu",
) -> tuple[list[Path], list[str]]:
    """Reconstruct every image of ``folder`` (module docstring); returns (the meshes written,
    the one-line errors of the files skipped). The folder, ``out`` (outside ``folder``) and the
    checkpoint are checked before any image is read."""
    import trimesh
    import yaml

    from phrit.cli.infer import check_output_folder
    from phrit.reports.image_figure import figure_png

    folder, out, checkpoint = Path(folder), check_output_folder(out), Path(checkpoint)
    if not folder.is_dir():
        raise FileNotFoundError(f"image folder not found: {folder}")
    if out.resolve() == folder.resolve() or folder.resolve() in out.resolve().parents:
        raise ValueError(
            f"{out}: the output folder (--out) must be outside the input folder {folder} (there "
            "its results would overwrite sidecars and be read as photos by a rerun)"
        )
    task = load_image_task(checkpoint, device)
    cfg_path = checkpoint.parent.parent / "config.yaml"
    bbox_scale = 1.3
    if cfg_path.is_file():
        try:
            bbox_scale = float(yaml.safe_load(cfg_path.read_text())["data"]["bbox_scale"])
        except (yaml.YAMLError, KeyError, TypeError, ValueError) as err:
            raise ValueError(f"{cfg_path}: no readable data.bbox_scale ({_why(err)})") from None
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() != ".json")
    if not files:
        raise FileNotFoundError(f"{folder}: no files")
    out.mkdir(parents=True, exist_ok=True)
    written, errors = [], []
    for path in files:
        try:
            rgb = load_photo(path, min_size)
            side = _sidecar(path)
        except ValueError as err:
            errors.append(str(err))
            continue
        h, w = rgb.shape[:2]
        f = float(focal) if focal else 2.0 * max(h, w)
        K = side.get("K", np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]]))
        is_left = bool(side.get("is_left", left))
        image, Kc, R = _crop(rgb, K, side.get("points"), task.crop_size, bbox_scale, crop_fraction)
        with torch.no_grad():
            _, head = task(
                image[None].to(device),
                torch.as_tensor(Kc[None], dtype=torch.float32, device=device),
                torch.tensor([is_left], device=device),
            )
        verts_c = head.vertices[0].double().cpu().numpy()
        kp_c = head.keypoints[0].double().cpu().numpy()
        faces = task.faces(is_left)
        mesh_path = out / f"{path.name}.ply"
        with atomic_path(mesh_path) as tmp:
            trimesh.Trimesh(verts_c @ R, faces, process=False).export(tmp)
        info = {
            "image": str(path),
            "checkpoint": str(checkpoint),
            "head": task.hparams.head.get("label"),
            "is_left": is_left,
            "K": np.asarray(K, float).tolist(),
            "keypoints": (kp_c @ R).tolist(),
        }
        if "gamma" in head.extras:
            info["gamma"] = head.extras["gamma"][0].double().cpu().numpy().tolist()
        write_json(out / f"{path.name}.json", info, indent=2)
        row = {
            "image": image,
            "K": Kc,
            "vertices": verts_c,
            "faces": faces,
            "keypoints": kp_c,
            "title": path.name,
        }
        write_bytes(out / f"{path.name}.overlay.png", figure_png([row]))
        written.append(mesh_path)
    return written, errors


def main(argv: list[str] | None = None) -> None:
    from phrit.cli.errors import reported_errors

    ap = argparse.ArgumentParser(prog="phrit-image", description=__doc__.split("\n")[0])
    ap.add_argument("folder", help="a folder of images (optional <stem>.json sidecars)")
    ap.add_argument("--checkpoint", required=True, help="an image head's last.ckpt")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--left", action="store_true", help="the hands are left hands")
    ap.add_argument("--focal", type=float, default=None, help="pixels (default 2 x the side)")
    ap.add_argument("--crop-fraction", type=float, default=0.8)
    ap.add_argument("--min-size", type=int, default=32, help="smallest image side (pixels)")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--debug", action="store_true", help="full tracebacks")
    args = ap.parse_args(argv)
    with reported_errors("phrit-image", debug=args.debug):
        written, errors = reconstruct_folder(
            args.folder,
            args.checkpoint,
            args.out,
            args.left,
            args.focal,
            args.crop_fraction,
            args.min_size,
            args.device,
        )
        for line in errors:
            print(f"phrit-image: skipped {line}", file=sys.stderr)
        from phrit.layer.model import layer_paths

        print(
            f"phrit-image: {len(written)} mesh(es) in {args.out}, {len(errors)} file(s) "
            f"skipped; {layer_paths()}"
        )
    if errors:
        sys.exit(1)


if __name__ == "__main__":
    main()
