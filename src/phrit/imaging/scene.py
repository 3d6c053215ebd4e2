"""One photograph of a hand: the true hand (skin albedo) and a forearm, lit and rendered, put
over a background, occluded, post-processed.

Shape letters: ``Vf`` true-hand vertices, ``H x W`` image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phrit.imaging.appearance import forearm_mesh, sample_lighting
from phrit.imaging.backgrounds import Backgrounds, add_occluders, camera_effects, composite
from phrit.imaging.renderer import Camera, Lighting, Renderer

__all__ = ["HandImage", "ImageStyle", "render_hand_image"]


@dataclass(frozen=True)
class ImageStyle:
    """How one image is made: background kind, occluder probability, strength of the camera
    effects in [0, 1], forearm on/off, the JPEG quality range."""

    background: str = "photo"
    occluder_prob: float = 0.0
    effects: float = 0.5
    forearm: bool = True
    jpeg_quality: tuple[int, int] = (60, 95)


@dataclass
class HandImage:
    """rgb (H, W, 3) uint8; mask (H, W) bool, the visible hand; silhouette (H, W) bool, the hand
    before occluders; depth (H, W) float32 metres on the silhouette, else 0; jpeg_quality."""

    rgb: np.ndarray
    mask: np.ndarray
    silhouette: np.ndarray
    depth: np.ndarray
    jpeg_quality: int


def render_hand_image(
    renderer: Renderer,
    backgrounds: Backgrounds,
    vertices: np.ndarray,
    faces: np.ndarray,
    colors: np.ndarray,
    keypoints: np.ndarray,
    camera: Camera,
    style: ImageStyle,
    rng: np.random.Generator,
    lighting: Lighting | None = None,
    background: np.ndarray | None = None,
) -> HandImage:
    """Render one image of a posed hand.

    Args:
        vertices: (Vf, 3) world frame; faces: (F, 3); colors: (Vf, 3) sRGB albedo;
        keypoints: (21, 3) world frame (for the forearm's direction); lighting: camera frame
            (drawn from ``rng`` when None); background: (H, W, 3) sRGB (drawn from
            ``backgrounds`` in ``style.background`` when None).
    """
    lighting = sample_lighting(rng) if lighting is None else lighting
    v, f, c = vertices, faces, colors
    subject = np.ones(len(v), dtype=bool)
    axis = camera.R @ (keypoints[0] - keypoints[9])
    # an arm coming at the lens would show its open end: such views get none
    if style.forearm and axis[2] / np.linalg.norm(axis) > -0.35:
        av, af, dist = forearm_mesh(vertices, keypoints, length=0.45)
        skin = np.median(colors, axis=0)
        arm = np.broadcast_to(skin, av.shape).copy()
        if rng.random() < 0.5:  # a sleeve from a few centimetres up the arm
            cloth = rng.uniform(0.05, 0.9, 3) * rng.uniform(0.4, 1.0)
            start = rng.uniform(0.03, 0.09)
            arm[dist > start] = cloth
        v = np.concatenate([v, av])
        f = np.concatenate([f, af + len(vertices)])
        c = np.concatenate([c, arm])
        subject = np.concatenate([subject, np.zeros(len(av), dtype=bool)])
    out = renderer.render(v, f, c, camera, lighting, subject=subject)
    bg = background
    if bg is None:
        bg = backgrounds.sample(rng, style.background, camera.height, camera.width)
    img = composite(out.rgb, out.alpha, bg)
    mask = out.mask
    n_occ = int(rng.integers(1, 3)) if rng.random() < style.occluder_prob else 0
    img, visible = add_occluders(img, mask, rng, n_occ)
    img = camera_effects(img, rng, style.effects)
    q = int(rng.integers(style.jpeg_quality[0], style.jpeg_quality[1] + 1))
    depth = np.where(mask, out.depth, 0.0).astype(np.float32)
    return HandImage((img * 255 + 0.5).astype(np.uint8), visible, mask, depth, q)
