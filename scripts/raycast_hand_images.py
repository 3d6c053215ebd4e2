"""Ray-cast hand meshes to PNG images with trimesh (embree when installed), for trying
``phrit-image`` on hands that do not come from the world's renderer.

Usage: ``python scripts/raycast_hand_images.py MESH [MESH ...] --out DIR [--size 256]
[--left-if-name-contains left]``. Every mesh (any format trimesh reads: .glb, .ply, .obj; metres
or centimetres, detected from its extent) is centred and seen from three directions by a
pinhole camera (focal 2 × the side, 0.45 m away), Lambert-shaded in one skin tone on a grey
gradient: ``DIR/<stem>_<view>.png``. A mesh whose file name contains ``left`` also gets a
``{"is_left": true}`` sidecar, which ``phrit-image`` reads. The shading, background and framing
are deliberately unlike the world's images (``phrit.imaging``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image

from phrit.util.atomic import atomic_path, write_text

#: (azimuth, elevation) in radians of the three views
VIEWS = ((0.0, 0.0), (0.6, 0.3), (-0.5, -0.2))
SKIN = np.array([0.87, 0.64, 0.52])


def load_centred(path: Path) -> trimesh.Trimesh:
    """The mesh in metres, centred on its bounding box."""
    loaded = trimesh.load(path)
    mesh = loaded.to_geometry() if isinstance(loaded, trimesh.Scene) else loaded
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise SystemExit(f"{path}: not a triangle mesh")
    v = mesh.vertices - mesh.bounds.mean(axis=0)
    scale = 1.0 if np.ptp(v, axis=0).max() < 1.0 else 0.01  # a hand over 1 unit: centimetres
    return trimesh.Trimesh(v * scale, mesh.faces, process=False)


def raycast(mesh: trimesh.Trimesh, size: int, distance: float = 0.45) -> np.ndarray:
    """``(size, size, 3)`` uint8: the mesh seen along +z from ``distance`` metres."""
    f = 2.0 * size
    ys, xs = np.mgrid[0:size, 0:size]
    d = np.stack(
        [(xs - size / 2 + 0.5) / f, -(ys - size / 2 + 0.5) / f, np.ones(xs.shape)], axis=-1
    ).reshape(-1, 3)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    origins = np.tile([0.0, 0.0, -distance], (len(d), 1))
    _, ray, tri = mesh.ray.intersects_location(origins, d, multiple_hits=False)
    background = np.linspace(0.75, 0.45, size)[:, None].repeat(size, axis=1).reshape(-1)
    img = background[:, None] * np.array([0.9, 0.92, 1.0])
    light = np.array([0.3, 0.5, -1.0]) / np.linalg.norm([0.3, 0.5, -1.0])
    lambert = np.abs(mesh.face_normals[tri] @ light) * 0.8 + 0.2
    img[ray] = lambert[:, None] * SKIN
    return (img.reshape(size, size, 3) * 255).round().astype(np.uint8)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("meshes", nargs="+", type=Path)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--left-if-name-contains", default="left")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for path in args.meshes:
        mesh = load_centred(path)
        left = args.left_if_name_contains.lower() in path.stem.lower()
        for k, (azimuth, elevation) in enumerate(VIEWS):
            view = mesh.copy()
            rot = trimesh.transformations.euler_matrix(elevation, azimuth, 0.0)[:3, :3]
            view.vertices = view.vertices @ rot.T
            stem = f"{path.stem}_{k}"
            with atomic_path(args.out / f"{stem}.png") as tmp:  # written whole or not at all
                Image.fromarray(raycast(view, args.size)).save(tmp, format="PNG")
            if left:
                write_text(args.out / f"{stem}.json", json.dumps({"is_left": True}) + "\n")
        print(f"{path}: {len(VIEWS)} images in {args.out}" + (" (left)" if left else ""))


if __name__ == "__main__":
    main()
