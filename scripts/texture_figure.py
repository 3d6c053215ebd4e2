"""One texture on 8 hands of different poses, identities and sides, rendered with the
project's renderer (phrit.imaging): the world's 8 test hands (4 unseen subjects x 2 poses),
each with its true skeleton and a different trained shape code γ; the second pose of each
subject mirrored into a left hand. Colours are the texture sampled at each output vertex's UV
(HandModel.texture_layout); the top row is seen from the back of the hand, the bottom from
the palm.

    OMP_NUM_THREADS=1 python scripts/texture_figure.py --checkpoint CKPT --world data/world \\
        --texture data/textures/skin.png --out docs/figures/texture.png
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch


def camera_for(vertices: np.ndarray, kp: np.ndarray, is_left: bool, palm: bool, size: int):
    """A camera 0.5 m from the hand's centre on its back (or palm) side, the fingers up."""
    from phrit.imaging.renderer import Camera

    back = np.cross(kp[5] - kp[0], kp[17] - kp[0])
    back *= (1 if is_left else -1) * (-1 if palm else 1) / np.linalg.norm(back)
    up = kp[9] - kp[0]
    z = -back
    y = -(up - (up @ z) * z)
    y /= np.linalg.norm(y)
    R = np.stack([np.cross(y, z), y, z])
    centre = 0.5 * (vertices.min(0) + vertices.max(0))
    extent = np.abs((vertices - centre) @ R[:2].T).max()
    f = 0.5 * size * 0.5 / (extent * 1.08)
    K = np.array([[f, 0, size / 2 - 0.5], [0, f, size / 2 - 0.5], [0, 0, 1]])
    return Camera(K, size, size, R, -R @ (centre - 0.5 * z))


def main(argv: list[str] | None = None) -> None:
    from PIL import Image

    from phrit.imaging.renderer import Light, Lighting, make_renderer
    from phrit.layer.model import HandModel
    from phrit.layer.skeleton import mirror_keypoints
    from phrit.layer.texture import load_texture, sample_texture

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--world", default="data/world")
    parser.add_argument("--texture", default="data/textures/skin.png")
    parser.add_argument("--out", default="docs/figures/texture.png")
    parser.add_argument("--resolution", type=int, default=128)
    parser.add_argument("--size", type=int, default=256, help="pixels per panel side")
    parser.add_argument("--mean-code", action="store_true", help="every hand with the mean γ")
    args = parser.parse_args(argv)

    image = load_texture(args.texture)
    layer = HandModel.from_checkpoint(args.checkpoint, resolution=args.resolution)
    layout = layer.texture_layout()
    _, first = np.unique(layout.vertex, return_index=True)  # one split copy per vertex
    colors = sample_texture(image, layout.uv[first])
    truth = json.loads((Path(args.world) / "truth" / "test_keypoints.json").read_text())
    names = sorted(truth)[:8]
    kp = torch.tensor(np.array([truth[n] for n in names]), dtype=torch.float32)
    left = torch.tensor([i % 2 == 1 for i in range(len(names))])
    kp[left] = mirror_keypoints(kp[left])
    codes = layer.network.shape_codes.embedding.weight.detach()
    gamma = None if args.mean_code else codes[torch.arange(len(names)) % len(codes)]
    with torch.no_grad():
        out = layer(kp, gamma, is_left=left)
    renderer = make_renderer("auto")
    lighting = Lighting(
        ambient=(0.35, 0.35, 0.35),
        lights=(Light((0.3, -0.5, -1.0), (0.75, 0.75, 0.75)), Light((-0.6, 0.2, -0.4), (0.2,) * 3)),
    )
    panels = []
    for i in range(len(names)):
        v, f = out.vertices[i].numpy().astype(np.float64), out.faces[i].numpy()
        cam = camera_for(v, kp[i].numpy(), bool(left[i]), palm=i >= 4, size=args.size)
        r = renderer.render(v, f, colors, cam, lighting)
        panel = r.rgb * r.alpha[..., None] + (1 - r.alpha[..., None])  # on white
        panels.append(np.round(panel * 255).astype(np.uint8))
    grid = np.concatenate([np.concatenate(panels[:4], 1), np.concatenate(panels[4:], 1)], 0)
    from phrit.util.atomic import atomic_path

    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(args.out) as tmp:
        Image.fromarray(grid).save(tmp, format="PNG", optimize=True)
    print(f"wrote {args.out} ({Path(args.out).stat().st_size // 1024} KB): {', '.join(names)}")


if __name__ == "__main__":
    main()
