"""HandModel.sdf on the world's test hands: accuracy against the true hands and against the
layer's own mesh, and its speed against libigl on that mesh (a measurement, not a test).

For each test hand (``<world>/truth/test/*.ply``), the layer is posed with the keypoints of the
test scan's registration (``--keypoints registration``, the default: the MANO convention PHRIT
is trained on, tips on the surface) or the true hand's own (``--keypoints true``,
``truth/test_keypoints.json``: the WebXR tip joints, 6-13 mm inside the fingertips), with the
mean shape code, and queried at points near the true surface
(surface samples moved along the normal by N(0, 2 mm) and N(0, 10 mm)), uniform in the hand's
box grown by 3 cm, and between the fingers (on segments joining the same bones of neighbouring
fingers). Reference distances: libigl's exact signed distance (winding-number sign) to the true
hand, and to the layer's own output mesh (the implementation's accuracy; the layer's surface
differs from the truth by ~1-3 mm at this training scale). Shells by the reference's |d|:
< 2 mm, 2-10 mm, 10-30 mm; mean absolute error (mm) and sign accuracy.

    OMP_NUM_THREADS=1 python scripts/bench_sdf.py --checkpoint CKPT --world data/world \\
        --out outputs/bench/sdf.md
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

SHELLS = ((0.0, 0.002), (0.002, 0.010), (0.010, 0.030))
#: neighbouring fingers' bones (OpenPose keypoint pairs), for the between-finger points
FINGER_BONES = [[(5, 6), (6, 7)], [(9, 10), (10, 11)], [(13, 14), (14, 15)], [(17, 18), (18, 19)]]


def sample_points(truth, kp: np.ndarray, rng: np.random.Generator, n: int) -> dict:
    import trimesh

    surf, face = trimesh.sample.sample_surface(truth, 2 * n, seed=int(rng.integers(1 << 30)))
    normal = truth.face_normals[face]
    sigma = np.repeat([0.002, 0.010], n)[:, None]
    near = surf + normal * rng.normal(size=(2 * n, 1)) * sigma
    lo, hi = truth.bounds
    box = rng.uniform(lo - 0.03, hi + 0.03, size=(n, 3))
    between = []
    for a, b in zip(FINGER_BONES[:-1], FINGER_BONES[1:], strict=True):
        for (i0, i1), (j0, j1) in zip(a, b, strict=True):
            t = rng.uniform(size=(n // 24, 1))
            s = rng.uniform(0.2, 0.8, size=(n // 24, 1))
            p = kp[i0] + t * (kp[i1] - kp[i0])
            q = kp[j0] + t * (kp[j1] - kp[j0])
            between.append(p + s * (q - p))
    return {"near/box": np.concatenate([near, box]), "between fingers": np.concatenate(between)}


def signed_distance(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    import igl

    return igl.signed_distance(
        np.ascontiguousarray(points, dtype=np.float64),
        np.ascontiguousarray(vertices, dtype=np.float64),
        np.ascontiguousarray(faces, dtype=np.int64),
        igl.SIGNED_DISTANCE_TYPE_FAST_WINDING_NUMBER,
    )[0]


def shell_stats(pred: np.ndarray, ref: np.ndarray) -> list[str]:
    a = np.abs(ref)
    row = []
    for lo, hi in SHELLS:
        m = (a >= lo) & (a < hi)
        row.append(f"{1e3 * np.abs(pred[m] - ref[m]).mean():.3f}" if m.any() else "-")
    m = (a >= SHELLS[1][0]) & (a < SHELLS[-1][1])
    row.append(f"{100 * (np.sign(pred[m]) == np.sign(ref[m])).mean():.2f}")
    far = ref >= SHELLS[-1][1]
    row.append(f"{100 * (pred[far] < 0).mean():.3f}" if far.any() else "-")
    return row


def registration_keypoints_of(world: Path) -> dict[str, np.ndarray]:
    """(21, 3) OpenPose keypoints of every test scan's registration (scan name -> metres)."""
    from phrit.fitting.scan import registration_keypoints
    from phrit.formats.mano_scans import list_mano_scans, read_registration
    from phrit.mano import ManoLayer

    mano = ManoLayer(world / "mano" / "MANO_RIGHT.pkl", dtype=torch.float64)
    out = {}
    for rec in list_mano_scans(world / "scans", "test"):
        reg = read_registration(rec.registration_path)
        out[rec.scan_path.stem] = registration_keypoints(mano, reg.v, reg.J_transformed)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True, help="a PHRIT training checkpoint (.ckpt)")
    ap.add_argument("--world", default="data/world", help="the world (truth/test/*.ply)")
    ap.add_argument("--resolution", type=int, default=128)
    ap.add_argument("--points", type=int, default=6000, help="near-surface points per sigma")
    ap.add_argument("--timing-points", type=int, default=100_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--keypoints",
        choices=("registration", "true"),
        default="registration",
        help="pose the layer with the test scan's registration keypoints (MANO convention) or "
        "the true hand's (WebXR tip joints)",
    )
    ap.add_argument("--out", default=None, help="write the Markdown table here")
    args = ap.parse_args(argv)
    truth_dir = Path(args.world) / "truth" / "test"
    kp_file = Path(args.world) / "truth" / "test_keypoints.json"
    try:
        if not truth_dir.is_dir() or not kp_file.is_file():
            raise FileNotFoundError(
                f"--world: no truth/test/ and truth/test_keypoints.json in {args.world}"
            )
        import trimesh
        from benchtools import markdown_table, median_time, write_section

        from phrit.layer.model import HandModel

        layer = HandModel.from_checkpoint(args.checkpoint, resolution=args.resolution)
        keypoints = (
            registration_keypoints_of(Path(args.world))
            if args.keypoints == "registration"
            else json.loads(kp_file.read_text())
        )
    except (FileNotFoundError, ValueError) as err:
        print(f"bench_sdf: {err}", file=sys.stderr)
        return 2
    rng = np.random.default_rng(args.seed)
    acc = {}  # (reference, subset) -> (pred, ref) lists
    timing = None
    for ply in sorted(truth_dir.glob("*.ply")):
        truth = trimesh.load(ply, process=False)
        kp = np.asarray(keypoints[ply.stem], dtype=np.float64)
        kpt = torch.as_tensor(kp, dtype=torch.float32)[None]
        with torch.no_grad():
            out = layer(kpt)
        own_v, own_f = out.vertices[0].double().numpy(), out.faces.numpy()
        for subset, pts in sample_points(truth, kp, rng, args.points).items():
            with torch.no_grad():
                pred = layer.sdf(torch.as_tensor(pts, dtype=torch.float32)[None], kpt)[0]
            pred = pred.double().numpy()
            for ref_name, (v, f) in (
                ("true hand", (truth.vertices, truth.faces)),
                ("layer's mesh", (own_v, own_f)),
            ):
                ref = signed_distance(pts, v, f)
                p, r = acc.setdefault((ref_name, subset), ([], []))
                p.append(pred)
                r.append(ref)
        if timing is None:
            lo, hi = truth.bounds
            pts = rng.uniform(lo - 0.03, hi + 0.03, size=(args.timing_points, 3))
            x = torch.as_tensor(pts, dtype=torch.float32)[None]
            with torch.no_grad():
                t_sdf = median_time(lambda x=x, k=kpt: layer.sdf(x, k), args.repeats)
            t_igl = median_time(
                lambda p=pts, v=own_v, f=own_f: signed_distance(p, v, f), args.repeats
            )
            timing = (ply.stem, t_sdf, t_igl, len(own_v))
    header = [
        "reference",
        "points",
        "|d|<2 mm MAE",
        "2-10 mm MAE",
        "10-30 mm MAE",
        "sign 2-30 mm %",
        "> 30 mm out, called inside %",
    ]
    rows = []
    for (ref_name, subset), (p, r) in acc.items():
        rows.append([ref_name, subset, *shell_stats(np.concatenate(p), np.concatenate(r))])
    name, t_sdf, t_igl, nv = timing
    body = markdown_table(header, rows) + (
        f"\nErrors in mm against libigl's exact signed distance; "
        f"{len(list(truth_dir.glob('*.ply')))} test hands, {args.keypoints} keypoints, "
        "mean shape code; "
        f"layer at {args.resolution}³.\n\n"
        f"Time for {args.timing_points:,} points of one hand ({name}), "
        f"{torch.get_num_threads()} thread(s): HandModel.sdf {t_sdf:.3f} s; "
        f"igl.signed_distance on the layer's own mesh ({nv:,} vertices) {t_igl:.3f} s.\n"
    )
    print(body)
    write_section(args.out, "Posed-space signed distance (HandModel.sdf)", body)
    return 0


if __name__ == "__main__":
    sys.exit(main())
