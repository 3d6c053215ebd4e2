"""Benchmark the renderer and the photograph composition on a true hand (18,514 vertices).

Usage: ``python scripts/bench_render.py [--sizes 128 224] [--repeats 10]``. Prints one line per
(backend, size): the median time of one render, and of one whole image (skin, forearm,
lights, background, occluders, camera effects; no file write) with the GL backend.
"""

from __future__ import annotations

import argparse

import numpy as np
from benchtools import median_time

from phrit.imaging.appearance import sample_skin_tone, skin_colors, skin_maps
from phrit.imaging.backgrounds import Backgrounds
from phrit.imaging.renderer import Camera, GLRenderer, Lighting, RayRenderer, egl_available
from phrit.imaging.scene import ImageStyle, render_hand_image
from phrit.world.template import load_webxr_hand
from phrit.world.true_hand import TrueHandModel


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[128, 224])
    ap.add_argument("--repeats", type=int, default=10)
    args = ap.parse_args()
    tm = TrueHandModel(load_webxr_hand(), refine_iterations=2)
    v = tm.rest_vertices - tm.rest_vertices.mean(0) + [0, 0, 0.6]
    kp = tm.template.keypoints - tm.rest_vertices.mean(0) + [0, 0, 0.6]
    rng = np.random.default_rng(0)
    maps = skin_maps(tm)
    colors = skin_colors(maps, sample_skin_tone(rng), rng)
    backends = [("ray x1", RayRenderer(1))]
    if egl_available():
        backends = [("gl msaa4", GLRenderer(4)), ("gl x1", GLRenderer(1)), *backends]
    else:
        print("no EGL context here: ray casting only")
    bgs = Backgrounds()
    for size in args.sizes:
        f = 0.8 * size * 0.6 / 0.2
        cam = Camera(
            np.array([[f, 0, (size - 1) / 2], [0, f, (size - 1) / 2], [0, 0, 1]]), size, size
        )
        for name, r in backends:
            t = median_time(
                lambda r=r, cam=cam: r.render(v, tm.faces, colors, cam, Lighting()), args.repeats
            )
            print(f"render {name:9s} {size:4d} px, {len(tm.faces)} faces: {t * 1e3:7.1f} ms")
        r = backends[0][1]
        state = {"i": 0}

        def image(r=r, cam=cam, state=state):
            state["i"] += 1
            g = np.random.default_rng(state["i"])
            style = ImageStyle(("green_screen", "plain", "photo", "clutter")[state["i"] % 4], 0.3)
            render_hand_image(r, bgs, v, tm.faces, colors, kp, cam, style, g)

        t = median_time(image, args.repeats)
        print(f"image  {backends[0][0]:9s} {size:4d} px (whole photograph):   {t * 1e3:7.1f} ms")


if __name__ == "__main__":
    main()
