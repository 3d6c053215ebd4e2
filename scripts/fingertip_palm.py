"""Fingertips against the palm: how deep the pose sampler's poses put them inside it.

Usage: ``python scripts/fingertip_palm.py [--poses 1000] [--seed 0] [--max-overlap 0.006]``.
Draws poses as the world does (:func:`phrit.world.poses.sample_local_poses`, full closure
range), each resolved by the collision test at ``--max-overlap`` metres (0: none, the frozen
world), and prints, as Markdown, :func:`phrit.world.collision.fingertip_palm_depths` on them:
the share of poses with a fingertip more than 0 / 3 / 6 mm inside the palm, percentiles of
the deepest, and per digit. What it decides: whether the collision test must stop fingers at
the palm (depths past ``2 x tissue.contact_cap``, 6 mm, which self-contact cannot absorb) or
self-contact can take them.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from phrit.conventions import FINGERS
from phrit.world.collision import DigitCapsules, fingertip_palm_depths
from phrit.world.poses import sample_local_poses
from phrit.world.template import load_webxr_hand


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-overlap", type=float, default=0.006)
    args = ap.parse_args(argv)
    template = load_webxr_hand()
    resolve = DigitCapsules(template).resolver(args.max_overlap) if args.max_overlap else None
    poses = sample_local_poses(args.poses, np.random.default_rng(args.seed), 1.0, resolve)
    start = time.perf_counter()
    depth = fingertip_palm_depths(template, poses) * 1e3  # (n, 5) mm
    seconds = time.perf_counter() - start
    deepest = depth.max(1)
    print(
        f"{args.poses} poses (seed {args.seed}, collision test at {args.max_overlap * 1e3:g} mm;"
        f" {seconds / args.poses * 1e3:.0f} ms per pose)\n"
    )
    print("| | > 0 mm | > 3 mm | > 6 mm | deepest, 50 / 90 / 99 / 100 % (mm) |")
    print("|---|---|---|---|---|")
    rows = [("any fingertip", deepest)] + [(FINGERS[d], depth[:, d]) for d in range(5)]
    for name, x in rows:
        pct = " / ".join(f"{p:.1f}" for p in np.percentile(x, [50, 90, 99, 100]))
        shares = " | ".join(f"{(x > t).mean():.1%}" for t in (0.0, 3.0, 6.0))
        print(f"| {name} | {shares} | {pct} |")


if __name__ == "__main__":
    main()
