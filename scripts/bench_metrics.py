"""Time the mesh metrics (phrit.benchmarks.metrics, phrit.geometry) at the Occupancy Networks
default counts.

Usage::

    .venv/bin/python scripts/bench_metrics.py [--n 100000] [--v2s-points 20000] [--markdown PATH]

Meshes: the WebXR template hand (data/webxr-generic-hand/right.glb, seams welded) Loop-subdivided
twice (~18.5k vertices, ~37k faces, the size of a "true hand"), a copy of it posed differently
(fingers bent by a smooth non-rigid warp), and an icosphere of 20,480 faces scaled to hand size.
Prints wall-clock seconds for contains / IoU / Chamfer-L1 + NC / V2S and, as a check, the
maximum error of the fast winding number against the exact sum on a subset of the IoU points.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import trimesh
from benchtools import markdown_table, write_section

from phrit import geometry
from phrit.benchmarks import metrics

ROOT = Path(__file__).resolve().parents[1]
HAND_GLB = ROOT / "data" / "webxr-generic-hand" / "right.glb"


def hand_mesh() -> tuple[np.ndarray, np.ndarray]:
    """The template hand, welded and Loop-subdivided twice (metres)."""
    mesh = trimesh.load(HAND_GLB, force="mesh")
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    v, f = trimesh.remesh.subdivide_loop(mesh.vertices, mesh.faces, iterations=2)
    return np.asarray(v), np.asarray(f)


def warped(v: np.ndarray) -> np.ndarray:
    """A smooth, non-rigid bend about x (a few mm of motion, growing along the fingers)."""
    y = v[:, 1] - v[:, 1].min()
    angle = 0.6 * (y / y.max()) ** 2
    out = v.copy()
    out[:, 1] = v[:, 1] * np.cos(angle) - v[:, 2] * np.sin(angle)
    out[:, 2] = v[:, 1] * np.sin(angle) + v[:, 2] * np.cos(angle)
    return out


ROWS: list[list] = []  # (mesh, measurement, seconds, value) of every timing, for --markdown


def timed(label: str, fn, mesh: str = ""):
    t0 = time.perf_counter()
    value = fn()
    dt = time.perf_counter() - t0
    print(f"  {label:<44s} {dt:7.2f} s   -> {value}")
    ROWS.append([mesh, label, f"{dt:.2f}", str(value).replace("|", "/")])
    return value


def bench(name: str, va, fa, vb, fb, n: int, n_v2s: int) -> None:
    print(f"{name}: {len(va)} vertices, {len(fa)} faces")
    rng = np.random.default_rng(0)
    lo, hi = va.min(axis=0), va.max(axis=0)
    pad = 0.05 * (hi - lo).max()
    q = rng.uniform(lo - pad, hi + pad, size=(n, 3))
    inside = timed(f"contains, {n} points", lambda: int(geometry.contains(va, fa, q).sum()), name)
    del inside
    sub = q[:300]
    err = np.abs(
        geometry.winding_number(va, fa, sub) - geometry.winding_number(va, fa, sub, exact=True)
    ).max()
    print(f"  {'fast vs exact winding number, max |error|':<44s} {err:10.2e}")
    ROWS.append([name, "fast vs exact winding number, max /error/ (300 points)", "", f"{err:.2e}"])
    timed(f"iou, n_points={n}", lambda: round(metrics.iou((va, fa), (vb, fb), n, rng=1), 4), name)
    timed(
        f"surface_distance_metrics, n_samples={n}",
        lambda: {
            k: round(x, 6)
            for k, x in metrics.surface_distance_metrics((va, fa), (vb, fb), n, rng=1).items()
            if k in ("chamfer_l1", "normal_consistency")
        },
        name,
    )
    src, _ = geometry.sample_surface(vb, fb, n_v2s, rng)
    timed(f"v2s, {n_v2s} surface points of the other mesh", lambda: metrics.v2s(src, va, fa), name)
    far = rng.uniform(lo - pad, hi + pad, size=(n_v2s, 3))
    timed(f"v2s, {n_v2s} points uniform in the box", lambda: metrics.v2s(far, va, fa), name)
    timed(f"v2v, {n} vs {n} points", lambda: metrics.v2v(q, q[::-1] + 1e-3), name)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=100_000, help="IoU points / surface samples")
    parser.add_argument("--v2s-points", type=int, default=20_000, help="V2S source points")
    parser.add_argument("--markdown", default=None, help="write the timings as a report section")
    args = parser.parse_args()
    v, f = hand_mesh()
    bench("hand (template, Loop x2)", v, f, warped(v), f, args.n, args.v2s_points)
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=0.05)
    vs, fs = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    bench("icosphere(5), r = 5 cm", vs, fs, vs * 0.95, fs, args.n, args.v2s_points)
    write_section(
        args.markdown,
        "Mesh metrics",
        "Wall time of one call each (`phrit.benchmarks.metrics`).\n\n"
        + markdown_table(["mesh", "measurement", "seconds", "value"], ROWS),
    )


if __name__ == "__main__":
    main()
