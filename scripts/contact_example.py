"""Hand–object contact with the posed-space SDF: a hand pushed out of three objects.

A hand (a world test hand's true keypoints, by default the one whose fingers are straightest,
or the layer's rest skeleton with ``--hand rest``) is posed into a sphere (3 cm radius, on the
index finger's distal phalanx), a box (4 cm, on the middle finger's middle phalanx) and a
cylinder mesh (1.5 cm radius, across the proximal phalanges), each moved onto its phalanx from
the palm's side until the PHRIT hand's mesh is ``--depth`` inside it
(:func:`phrit.fitting.contact.place_object`). The hand is then pushed out by optimising its
keypoints against the penetration (object points in the hand by ``HandModel.sdf``, hand vertices in
the object) plus a keypoint prior (:func:`phrit.fitting.contact.push_out`); for comparison, the
MANO-format LBS model fitted to the same keypoints is pushed out by optimising its pose and
translation, the SDF of its posed mesh rebuilt every step
(:func:`phrit.fitting.contact.push_out_lbs`). Writes ``<out>/contact.md`` (the table),
``<out>/contact.json`` and ``<out>/contact.png`` (rows: the objects; columns: PHRIT before / after,
LBS before / after; seen side-on, the object's near half cut away, hand vertices inside the object
in red).

    OMP_NUM_THREADS=1 python scripts/contact_example.py --checkpoint CKPT --world data/world \\
        --out outputs/contact
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

SKIN = np.array([0.86, 0.67, 0.55])
OBJECT = np.array([0.55, 0.68, 0.86])
INSIDE = np.array([0.85, 0.12, 0.1])


def straightest(keypoints: dict) -> str:
    """The name of the hand (``{name: (21, 3)}``) whose fingers bend least (the sum of the
    angles between consecutive bones of each finger): objects reach its phalanges from the
    palm's side without meeting the other fingers."""
    from phrit.conventions import FINGER_KEYPOINTS

    def bend(kp: np.ndarray) -> float:
        total = 0.0
        for finger in FINGER_KEYPOINTS:
            chain = kp[np.concatenate([[0], finger])]
            b = np.diff(chain, axis=0)
            b /= np.linalg.norm(b, axis=1, keepdims=True)
            total += np.arccos(np.clip((b[:-1] * b[1:]).sum(1), -1, 1)).sum()
        return total

    return min(sorted(keypoints), key=lambda n: bend(np.asarray(keypoints[n], dtype=float)))


def pad_direction(kp: np.ndarray, start: int, end: int) -> np.ndarray:
    """The palmar unit normal (3,) of the bone ``start -> end`` of a right hand's keypoints
    (21, 3): perpendicular to the bone and to the line across the knuckles (index -> pinky),
    on the palm's side (the palm normal's side for a straight finger)."""
    across = kp[17] - kp[5]
    palm = np.cross(kp[5] - kp[0], kp[17] - kp[0])
    sign = np.sign(np.cross(kp[9] - kp[0], across) @ palm)
    d = sign * np.cross(kp[end] - kp[start], across)
    return d / np.linalg.norm(d)


def scenes(kp: np.ndarray):
    """The three objects (unplaced), their anchors (3,) and directions (3,) for a right hand's
    keypoints (21, 3): each object comes from the palmar side of its phalanx (or phalanges)."""
    from phrit.fitting.contact import Box, Sphere, cylinder

    proximal = np.mean([pad_direction(kp, b, b + 1) for b in (5, 9, 13, 17)], 0)
    return [
        (Sphere(np.zeros(3), 0.03), 0.5 * (kp[7] + kp[8]), pad_direction(kp, 7, 8)),
        (Box(np.zeros(3), np.full(3, 0.02)), 0.5 * (kp[10] + kp[11]), pad_direction(kp, 10, 11)),
        (
            cylinder(np.zeros(3), kp[17] - kp[5], 0.015, 0.12),
            kp[[6, 10, 14, 18]].mean(0),
            proximal / np.linalg.norm(proximal),
        ),
    ]


def camera(vertices: np.ndarray, view: np.ndarray, up: np.ndarray, size: int):
    """A camera looking along ``view`` (3,) at the vertices' box centre, ``up`` up."""
    from phrit.imaging.renderer import Camera

    z = view / np.linalg.norm(view)
    y = -(up - (up @ z) * z)
    y /= np.linalg.norm(y)
    R = np.stack([np.cross(y, z), y, z])
    centre = 0.5 * (vertices.min(0) + vertices.max(0))
    extent = np.abs((vertices - centre) @ R[:2].T).max()
    f = 0.5 * size * 0.5 / (extent * 1.08)
    K = np.array([[f, 0, size / 2 - 0.5], [0, f, size / 2 - 0.5], [0, 0, 1]])
    return Camera(K, size, size, R, -R @ (centre - 0.5 * z))


def panel(renderer, lighting, obj, hand_v, hand_f, view, up, frame_v, size) -> np.ndarray:
    """The hand (red where inside ``obj``) and the far half of the object (cut by the plane
    through its centre facing the camera, so that the contact shows), on white:
    (size, size, 3) uint8."""
    import trimesh

    ov, of = trimesh.remesh.subdivide_to_size(*obj.mesh(), max_edge=0.003)  # a clean cut
    far = (ov[of].mean(1) - obj.centre) @ view >= 0
    inside = (obj.sdf(torch.as_tensor(hand_v)) < 0).numpy()
    colors = np.concatenate(
        [np.where(inside[:, None], INSIDE, SKIN), np.broadcast_to(OBJECT, ov.shape)]
    )
    v = np.concatenate([hand_v, ov])
    f = np.concatenate([hand_f, of[far] + len(hand_v)])
    r = renderer.render(v, f, colors, camera(frame_v, view, up, size), lighting)
    rgb = r.rgb * r.alpha[..., None] + (1 - r.alpha[..., None])
    return np.round(rgb * 255).astype(np.uint8)


def main(argv: list[str] | None = None) -> None:
    from phrit.cli.errors import reported_errors

    ap = argparse.ArgumentParser(prog="contact_example", description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True, help="a PHRIT training checkpoint (.ckpt)")
    ap.add_argument("--world", default="data/world", help="the world (truth/, mano/)")
    ap.add_argument("--out", default="outputs/contact", help="output folder")
    ap.add_argument("--hand", default=None, help="test hand name (default: the first) or 'rest'")
    ap.add_argument("--steps", type=int, default=100, help="Adam steps per push-out")
    ap.add_argument("--points", type=int, default=2000, help="object surface points")
    ap.add_argument("--depth", type=float, default=6.0, help="start penetration, mm")
    ap.add_argument("--resolution", type=int, default=128, help="the layer's mesh resolution")
    ap.add_argument("--size", type=int, default=240, help="pixels per picture panel side")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--debug", action="store_true", help="full tracebacks")
    args = ap.parse_args(argv)
    with reported_errors("contact_example", debug=args.debug):
        run(args)


def run(args) -> None:
    from PIL import Image

    from phrit.fitting.contact import place_object, push_out, push_out_lbs
    from phrit.imaging.renderer import Light, Lighting, make_renderer
    from phrit.layer.model import HandModel
    from phrit.mano import ManoLayer
    from phrit.mano.fit import fit_to_keypoints
    from phrit.util.atomic import atomic_path, write_json, write_text

    world = Path(args.world)
    kp_file, mano_file = world / "truth" / "test_keypoints.json", world / "mano" / "MANO_RIGHT.pkl"
    for f in (kp_file, mano_file):
        if not f.is_file():
            raise FileNotFoundError(f"--world: {f} not found")
    if not args.depth > 0:
        raise ValueError(f"--depth: expected a positive depth in mm, got {args.depth}")
    layer = HandModel.from_checkpoint(args.checkpoint, resolution=args.resolution)
    if args.hand == "rest":
        name, kp = "rest skeleton", layer.rest_keypoints.double()
    else:
        truth = json.loads(kp_file.read_text())
        name = args.hand or straightest(truth)
        if name not in truth:
            raise ValueError(f"--hand: {name!r} is not a test hand of {kp_file} ({sorted(truth)})")
        kp = torch.tensor(truth[name], dtype=torch.float64)
    mano = ManoLayer(mano_file, dtype=torch.float64)
    fit = fit_to_keypoints(mano, kp[None], pose_prior_weight=1.0)  # no twisted fingers

    with torch.no_grad():
        start_vertices = layer(kp[None]).vertices[0].double()
    rows, record, panels = [], [], []
    renderer = make_renderer("auto")
    lighting = Lighting(
        ambient=(0.35,) * 3,
        lights=(Light((0.3, -0.5, -1.0), (0.75,) * 3), Light((-0.6, 0.2, -0.4), (0.2,) * 3)),
    )
    knp = kp.numpy()
    for obj0, anchor, normal in scenes(knp):
        obj = place_object(obj0, start_vertices, anchor, normal, args.depth / 1e3)
        pts = obj.sample_surface(args.points, args.seed)
        res = {
            "PHRIT": push_out(layer, kp, pts, args.steps, obj, seed=args.seed),
            "LBS": push_out_lbs(mano, fit.params(), pts, args.steps, obj, seed=args.seed),
        }
        for model, r in res.items():
            b, a = r.before, r.after
            rows.append(
                f"| {obj.name} | {model} | {b.max_depth_mm:.2f} → {a.max_depth_mm:.2f} | "
                f"{b.mean_depth_mm:.2f} → {a.mean_depth_mm:.2f} | "
                f"{b.hand_depth_mm:.2f} → {a.hand_depth_mm:.2f} | "
                f"{b.volume_cm3:.3f} → {a.volume_cm3:.3f} | {r.displacement_mm:.2f} | "
                f"{1e3 * r.seconds_per_step:.1f} | {r.seconds:.1f} |"
            )
            record.append(
                {
                    "object": obj.name,
                    "model": model,
                    "before": vars(b),
                    "after": vars(a),
                    "displacement_mm": r.displacement_mm,
                    "seconds": r.seconds,
                    "seconds_per_step": r.seconds_per_step,
                    "steps": r.steps,
                }
            )
        ratio = res["LBS"].seconds_per_step / res["PHRIT"].seconds_per_step
        record[-1]["lbs_over_phrit_step_time"] = ratio
        view = np.cross(normal, knp[9] - knp[0])  # side-on to the contact
        view /= np.linalg.norm(view)
        lo, hi = obj.bounds
        hv = res["PHRIT"].vertices_before
        near = hv[((hv > lo - 0.02) & (hv < hi + 0.02)).all(1)]
        frame = np.concatenate([near, obj.mesh()[0]])
        row = []
        for r in (res["PHRIT"], res["LBS"]):
            for v in (r.vertices_before, r.vertices_after):
                row.append(
                    panel(renderer, lighting, obj, v, r.faces, view, normal, frame, args.size)
                )
        panels.append(np.concatenate(row, 1))
        print(f"{obj.name}: " + "; ".join(rows[-2:]).replace("|", " "))
    header = (
        "| object | model | max depth mm | mean depth mm | hand in object mm | volume cm³ "
        "| keypoint move mm | ms / step | s |\n|---|---|---|---|---|---|---|---|---|\n"
    )
    ratios = [r["lbs_over_phrit_step_time"] for r in record if "lbs_over_phrit_step_time" in r]
    text = (
        f"# Hand–object contact: {name}, {args.steps} Adam steps, {args.points} object points\n\n"
        + header
        + "\n".join(rows)
        + "\n\nBefore → after. Depths: of the object's surface points inside the hand (the "
        "model's SDF: PHRIT's `HandModel.sdf`, LBS's mesh by libigl), max and mean over "
        "those inside; hand in object: the deepest hand-mesh vertex in the object; volume: "
        "Monte Carlo inside both, in the intersection of their boxes; keypoint move: mean "
        "displacement of the 21 keypoints. LBS / PHRIT time per step: "
        + ", ".join(f"{x:.2f}" for x in ratios)
        + f". LBS: the world's MANO-format model fitted to the keypoints "
        f"({1e3 * float(fit.mean_error[0]):.2f} mm mean keypoint error).\n"
    )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "contact.md", text)
    write_json(out / "contact.json", {"hand": name, "results": record}, indent=1)
    with atomic_path(out / "contact.png") as tmp:
        Image.fromarray(np.concatenate(panels, 0)).save(tmp, format="PNG", optimize=True)
    print(f"wrote {out / 'contact.md'}, {out / 'contact.json'}, {out / 'contact.png'}")


if __name__ == "__main__":
    main()
