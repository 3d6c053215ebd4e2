"""Measure phrit-fit's shape test (phrit.fitting.scan.check_hand_shape) on hands and on shapes that
are not hands, and print each group's range of the three statistics beside the limits.

    python scripts/fit_shape_test.py [WORLD ...] [--synthetic N] [--sides K]

* every train and test scan of each ``WORLD`` (a built world folder, e.g. ``data/world``);
* ``--synthetic N``: world-like scans made here by the world's own hand model and scanner, 3
  identities × (flat, fingers together, spread, half-closed, three fists, N random natural
  poses) × 5 scanners (5 cameras, 2, 1 (one side only), the whole surface, 5 cameras with 1 mm
  noise);
* primitives at hand sizes with 0.3 mm and 1 mm noise, 1,000 / 4,000 / 20,000 surface samples
  each: spheres, hemispheres, discs, rectangles, lines, rods, boxes, cylinders, ellipsoids, a torus;
* ``--sides K``: the side check (phrit.fitting.scan.compare_sides) on the first K scans of the
  first world, each as built and mirrored.
"""

from __future__ import annotations

import argparse
import warnings
from collections import defaultdict
from pathlib import Path

import numpy as np

from phrit.fitting.scan import HAND_SHAPE_LIMITS, _isolated, hand_shape, prepare_scan

KEYS = ("line", "flat", "concave")


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _box_surface(rng: np.random.Generator, size, n: int) -> np.ndarray:
    size = np.asarray(size, dtype=np.float64)
    area = np.array([size[1] * size[2], size[0] * size[2], size[0] * size[1]])
    face = rng.choice(3, n, p=area / area.sum())
    p = (rng.random((n, 3)) - 0.5) * size
    p[np.arange(n), face] = np.where(rng.random(n) < 0.5, -0.5, 0.5) * size[face]
    return p


def primitives(rng: np.random.Generator, n: int, noise: float = 3e-4) -> dict[str, np.ndarray]:
    """Group name -> (n, 3) surface samples (metres) of a hand-sized shape that is not a hand."""
    u = rng.random((n, 3))
    disc = np.sqrt(u[:, 0]), u[:, 1] * 2 * np.pi
    ring = u[:, 0] * 2 * np.pi
    out = {
        "sphere r 4-9 cm": [_unit(rng.normal(size=(n, 3))) * r for r in (0.04, 0.06, 0.09)],
        "hemisphere r 4-9 cm": [np.abs(_unit(rng.normal(size=(n, 3)))) * r for r in (0.04, 0.09)],
        "disc r 6-9 cm (0-3 mm thick)": [
            np.c_[disc[0] * r * np.cos(disc[1]), disc[0] * r * np.sin(disc[1]), t * (u[:, 2] - 0.5)]
            for r in (0.06, 0.09)
            for t in (0.0, 0.003)
        ],
        "rectangle 18x9 cm": [(u - 0.5) * [0.18, 0.09, 0.0]],
        "line / rod 18 cm": [
            (u[:, :1] - 0.5) * [[0.18, 0.0, 0.0]] + rng.normal(0, 1e-3, (n, 3)),
            (u[:, :1] - 0.5) * [[0.18, 0.0, 0.0]]
            + 0.005 * np.c_[np.zeros(n), _unit(rng.normal(size=(n, 2)))],
        ],
        "box (cube 10-20 cm, 18x9x3-15x10x7 cm)": [
            _box_surface(rng, s, n)
            for s in (
                [0.1] * 3,
                [0.2] * 3,
                [0.18, 0.09, 0.03],
                [0.18, 0.09, 0.05],
                [0.15, 0.1, 0.07],
            )
        ],
        "cylinder 12-20 cm, r 1.5-5 cm": [
            np.c_[(u[:, 1] - 0.5) * length, r * np.cos(ring), r * np.sin(ring)]
            for length, r in ((0.18, 0.04), (0.18, 0.025), (0.12, 0.05), (0.2, 0.015))
        ],
        "ellipsoid 18x9x3-12x10x8 cm": [
            _unit(rng.normal(size=(n, 3))) * np.array(ax) / 2
            for ax in ((0.18, 0.09, 0.03), (0.18, 0.1, 0.06), (0.12, 0.1, 0.08), (0.16, 0.08, 0.08))
        ],
        "torus R 5 cm r 2 cm": [
            np.c_[
                (0.05 + 0.02 * np.cos(u[:, 1] * 2 * np.pi)) * np.cos(ring),
                (0.05 + 0.02 * np.cos(u[:, 1] * 2 * np.pi)) * np.sin(ring),
                0.02 * np.sin(u[:, 1] * 2 * np.pi),
            ]
        ],
    }
    return {k: [p + rng.normal(0, noise, p.shape) for p in v] for k, v in out.items()}


def _fixed_pose(closure: float, thumb: float, spread: float = 0.0) -> np.ndarray:
    """(16, 2) a world pose with every finger at ``closure`` and the thumb at ``thumb`` of its
    flexion range (1: a fist), DIP at 2/3 of PIP, fingers fanned by ``spread``."""
    from phrit.conventions import NUM_PARTS, PART_FINGER, PART_LEVEL
    from phrit.world.poses import DEG, FINGER_FLEX, SPREAD_DEG, THUMB_FLEX

    out = np.zeros((NUM_PARTS, 2))
    for part in range(1, NUM_PARTS):
        finger, level = PART_FINGER[part], PART_LEVEL[part]
        lo, hi = (THUMB_FLEX if finger == 0 else FINGER_FLEX)[level]
        c = thumb if finger == 0 else closure
        if finger != 0 and level == 2:
            out[part, 0] = 0.67 * out[part - 1, 0]
        else:
            out[part, 0] = (lo + (hi - lo) * c) * DEG
        if finger != 0 and level == 0:
            out[part, 1] = SPREAD_DEG[finger - 1] * spread * DEG
    return out


def synthetic_scans(n_random: int, seed: int = 0):
    """Yield (group, points (N, 3)) of world-like scans (module docstring)."""
    from phrit.world.collision import DigitCapsules
    from phrit.world.poses import sample_local_poses
    from phrit.world.scanner import ScannerConfig, scan_surface
    from phrit.world.template import load_webxr_hand
    from phrit.world.true_hand import IdentityRanges, SoftTissue, TrueHandModel, sample_identities

    rng = np.random.default_rng(seed)
    tissue = SoftTissue(contact_cap=0.003, nail_height=0.0, nail_fold_depth=0.0, wrinkle_depth=0.0)
    model = TrueHandModel(load_webxr_hand(), refine_iterations=1, tissue=tissue)
    resolve = DigitCapsules(model.template, model.tissue).resolver(0.006)
    poses = {
        "flat": _fixed_pose(0, 0),
        "fingers together": _fixed_pose(0, 0, -1.0),
        "spread": _fixed_pose(0, 0, 2.0),
        "half-closed": _fixed_pose(0.5, 0.5),
        "fist": _fixed_pose(1.0, 1.0),
        "fist, thumb out": _fixed_pose(1.0, 0.0),
        "fist 0.9": _fixed_pose(0.9, 0.8),
    }
    for i, lp in enumerate(sample_local_poses(n_random, rng, resolve=resolve)):
        poses[f"random {i}"] = lp
    names = list(poses)
    local = resolve(np.stack([poses[k] for k in names]))
    scanners = {
        "5 cameras": ScannerConfig(),
        "2 cameras": ScannerConfig(cameras=2),
        "1 camera (one side)": ScannerConfig(cameras=1),
        "whole surface": ScannerConfig(cameras=0),
        "5 cameras, 1 mm noise": ScannerConfig(noise_std=1e-3),
    }
    for ident in sample_identities(3, rng, IdentityRanges()):
        v_rest, k_rest = model.shape(ident)
        for name, lp in zip(names, local, strict=True):
            v, kp, _ = model.pose(v_rest, k_rest, lp, np.zeros(3), np.zeros(3), ident.compliance)
            for sname, sc in scanners.items():
                pose = "random" if name.startswith("random") else name
                points = scan_surface(v, model.faces, kp, rng, sc).points
                yield f"synthetic: {pose}", points
                yield f"synthetic: {sname}", points


def world_scans(world: Path):
    """Yield (scan name, points, normals, faces) of every train and test scan of ``world``."""
    from phrit.formats.mano_scans import list_mano_scans, read_scan

    for split in ("train", "test"):
        for rec in list_mano_scans(world / "scans", split):
            s = read_scan(rec.scan_path)
            yield f"{world.name}/{split}/{rec.scan_path.stem}", s.vertices, s.normals, s.faces


def _stats(points: np.ndarray) -> dict[str, float]:
    points = np.asarray(points, dtype=np.float64)
    shape = hand_shape(points[~_isolated(points)])  # the outliers set aside, as phrit-fit does
    return {k: getattr(shape, k) for k in KEYS}


def _row(group: str, rows: list[dict]) -> str:
    cells = [f"{min(r[k] for r in rows):.3f}-{max(r[k] for r in rows):.3f}" for k in KEYS]
    return f"| {group} | {len(rows)} | " + " | ".join(cells) + " |"


def side_check(world: Path, count: int) -> None:
    """The side check on ``count`` scans of ``world``, as built (right) and mirrored."""
    import torch

    from phrit.fitting.scan import ScanFitWarning, compare_sides
    from phrit.mano import ManoLayer

    layer = ManoLayer(world / "mano" / "MANO_RIGHT.pkl", dtype=torch.float64)
    flip = np.array([-1.0, 1.0, 1.0])
    for name, p, n, f in list(world_scans(world))[:count]:
        for mirrored in (False, True):
            if mirrored:
                p, n = p * flip, None if n is None else n * flip
                f = None if f is None else f[:, [0, 2, 1]]
            scan = prepare_scan(p, n, f, name=name)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", ScanFitWarning)
                side = compare_sides(layer, scan)
            print(
                f"{name} {'mirrored' if mirrored else 'as built'}: Chamfer as a right hand "
                f"{side['given_mm']:.2f} mm, as a left hand {side['other_mm']:.2f} mm"
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("worlds", nargs="*", type=Path)
    parser.add_argument("--synthetic", type=int, default=0, metavar="N")
    parser.add_argument("--sides", type=int, default=0, metavar="K")
    args = parser.parse_args()
    groups: dict[str, list[dict]] = defaultdict(list)
    for world in args.worlds:
        for _, p, _, _ in world_scans(world):
            groups[f"hands: {world} ({'all scans'})"].append(_stats(p))
    if args.synthetic:
        for group, p in synthetic_scans(args.synthetic):
            groups[f"hands, {group}"].append(_stats(p))
    for noise in (3e-4, 1e-3):
        for n in (1000, 4000, 20000):
            for group, clouds in primitives(np.random.default_rng(n), n, noise).items():
                groups[f"not a hand: {group}, {noise * 1000:g} mm noise"] += [
                    _stats(p) for p in clouds
                ]
    print("| group | clouds | " + " | ".join(KEYS) + " |")
    print("|---|---|" + "---|" * len(KEYS))
    limits = "| limit (refused below) | | " + " | ".join(f"{HAND_SHAPE_LIMITS[k]}" for k in KEYS)
    print(limits + " |")
    for group, rows in groups.items():
        print(_row(group, rows))
    hands = [r for g, rows in groups.items() if g.startswith("hands") for r in rows]
    if hands:
        print(_row("all hands", hands))
    if args.sides and args.worlds:
        side_check(args.worlds[0], args.sides)


if __name__ == "__main__":
    main()
