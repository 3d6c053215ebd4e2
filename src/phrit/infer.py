"""``phrit-infer`` / ``python -m phrit.infer``: keypoints file in, hand meshes out.

::

    phrit-infer --checkpoint outputs/train/mano/full/<time>/checkpoints/last.ckpt \\
        --keypoints hands.json --out meshes/ [--resolution 128] [--format ply] [--left]

Keypoints files (metres, OpenPose order, ``(21, 3)`` or ``(B, 21, 3)``):

* ``.json``: a nested list, or an object with ``"keypoints"`` and optionally ``"is_left"``
  (a bool or one per hand) and ``"gamma"`` (``(B, 128)`` shape codes; default the mean code);
* ``.npy``: the array; ``.npz``: arrays ``keypoints`` and optionally ``is_left``, ``gamma``.

Writes ``<out>/hand_<i>.<format>`` (any format trimesh writes: ply, obj, stl, off, glb).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from phrit.model import HandModel


def read_keypoints(path: str | Path) -> dict[str, np.ndarray | None]:
    """``{"keypoints": (B, 21, 3), "is_left": (B,) bool | None, "gamma": (B, S) | None}``."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"keypoints file not found: {path}")
    suffix = path.suffix.lower()
    try:
        if suffix == ".json":
            data = json.loads(path.read_text())
            data = data if isinstance(data, dict) else {"keypoints": data}
        elif suffix == ".npy":
            data = {"keypoints": np.load(path, allow_pickle=False)}
        elif suffix == ".npz":
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        else:
            raise ValueError(f"{path}: unsupported keypoints file type {suffix!r} "
                             f"(use .json, .npy or .npz)")  # fmt: skip
    except (json.JSONDecodeError, OSError, EOFError) as err:
        raise ValueError(f"{path}: cannot read keypoints ({err})") from None
    if "keypoints" not in data:
        raise ValueError(f"{path}: no 'keypoints' entry")
    try:
        kp = np.asarray(data["keypoints"], dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{path}: 'keypoints' is not a numeric array") from None
    shape = kp.shape
    kp = kp[None] if kp.ndim == 2 else kp
    if kp.ndim != 3 or kp.shape[1:] != (21, 3):
        raise ValueError(f"{path}: keypoints must have shape (21, 3) or (B, 21, 3), got "
                         f"{shape}")  # fmt: skip
    is_left = data.get("is_left")
    if is_left is not None:
        is_left = np.broadcast_to(np.asarray(is_left, dtype=bool), (kp.shape[0],)).copy()
    gamma = data.get("gamma")
    if gamma is not None:
        gamma = np.asarray(gamma, dtype=np.float64).reshape(kp.shape[0], -1)
    return {"keypoints": kp, "is_left": is_left, "gamma": gamma}


def run(checkpoint, keypoints, out, resolution: int = 128, fmt: str = "ply",
        left: bool = False) -> list[Path]:  # fmt: skip
    """Reconstruct every hand of ``keypoints`` (a file) and write one mesh per hand."""
    data = read_keypoints(keypoints)
    layer = HandModel.from_checkpoint(checkpoint, resolution=resolution)
    kp = torch.as_tensor(data["keypoints"], dtype=torch.float32)
    is_left = data["is_left"] if data["is_left"] is not None else np.full(len(kp), left)
    gamma = None if data["gamma"] is None else torch.as_tensor(data["gamma"], dtype=torch.float32)
    with torch.no_grad():
        verts = layer(kp, gamma, is_left=torch.as_tensor(is_left)).vertices
    out = Path(out)
    return [
        layer.export(out / f"hand_{i:04d}.{fmt}", verts[i], is_left=bool(is_left[i]))
        for i in range(len(kp))
    ]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="PHRIT: keypoints in, hand meshes out.")
    parser.add_argument("--checkpoint", required=True, help="a PHRIT training checkpoint")
    parser.add_argument("--keypoints", required=True, help=".json / .npy / .npz keypoints")
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--resolution", type=int, default=128, help="marching-cubes grid")
    parser.add_argument("--format", default="ply", help="mesh file type (ply, obj, ...)")
    parser.add_argument("--left", action="store_true", help="treat hands as left hands")
    args = parser.parse_args(argv)
    paths = run(args.checkpoint, args.keypoints, args.out, args.resolution, args.format,
                args.left)  # fmt: skip
    print(f"wrote {len(paths)} mesh(es) to {args.out}")


if __name__ == "__main__":
    main()
