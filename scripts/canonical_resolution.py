"""What marching-cubes resolution the canonical surface needs, and what it costs.

Usage: ``python scripts/canonical_resolution.py --checkpoint PATH [--resolutions 128 256]``.
For each resolution R, extracts the canonical mesh of a trained checkpoint (no cache) and
prints the extraction time, the vertex count, and the discretisation error: mean and 95th
percentile |f| of RefNet at 200k area-uniform samples of the extracted mesh (the distance
between the triangles and the implicit surface they approximate, mm), next to the canonical
surface's own mean |offset| from the template (:mod:`phrit.training.diagnostics`) for scale.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from phrit.geometry import sample_surface
from phrit.layer.model import HandModel
from phrit.training.diagnostics import CanonicalSurfaceProbe


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--resolutions", type=int, nargs="+", default=[128, 256])
    args = parser.parse_args()
    for res in args.resolutions:
        start = time.perf_counter()
        layer = HandModel.from_checkpoint(args.checkpoint, resolution=res, cache=False)
        seconds = time.perf_counter() - start
        v = layer.canonical_vertices.numpy()
        f = layer.canonical_faces.numpy()
        pts, _ = sample_surface(v, f, 200_000, rng=0)
        with torch.no_grad():
            sdf = layer.network.refnet(torch.as_tensor(pts, dtype=torch.float32)).numpy()
        err = np.abs(sdf) * 1e3
        if res == args.resolutions[0]:
            diag = CanonicalSurfaceProbe.for_network(layer.network).measure(layer.network.refnet)
            print(
                f"canonical surface vs template: mean |offset| {diag.mean_abs_offset_mm:.3f} "
                f"mm, signed {diag.signed_offset_mm:+.3f} mm"
            )
        print(
            f"{res}^3: {seconds:6.1f} s, {len(v):7d} vertices, |f| on the mesh mean "
            f"{err.mean():.4f} mm, p95 {np.percentile(err, 95):.4f} mm",
            flush=True,
        )


if __name__ == "__main__":
    main()
