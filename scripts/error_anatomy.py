"""What the point-cloud figure's error blotches are (docs/scaling.md, "The blotches").

The point-cloud benchmark's figure colours every vertex of a fit by its distance to the scan
(0-3 mm). A vertex can be far from the scan for three different reasons, and only one of them
is an error of the model. For each of the world's first ``--scans`` test scans this script fits
PHRIT on both of the benchmark's tracks (``phrit``: keypoints from the registration, then
keypoints + γ fitted; ``phrit_scan``: from the LBS fit's keypoints, the figure's) and, for
comparison, the MANO-format LBS model (scan-only fit), and
sorts every vertex more than ``--far-mm`` from the scan into one class:

* ``past cut``: beyond the scan's wrist cut (:func:`phrit.benchmarks.pointcloud.wrist_cut`):
  the forearm stub of a closed model, which no scan could explain;
* ``scan hole``: within ``--far-mm`` of the true surface, at a place of the true surface that
  the scan did not capture (the closest true-surface point is more than ``--hole-mm`` from the
  scan: occlusion between fingers, the palm of a curled hand). The reconstruction is right; the
  scan is missing;
* ``model``: more than ``--far-mm`` from the true surface as well: the reconstruction is wrong
  there;
* ``scan noise``: neither (the scan covers the true surface there, the vertex is near the
  truth, yet far from the scan: rare).

The test subjects' own soft-tissue field (:meth:`phrit.world.true_hand.TrueHandModel.fat_field`:
a smooth random offset along the normals, 10 mm correlation length, RMS 1 mm palmar, drawn per
subject) is not in any training subject, so no shape code can know it. To see how much of the
error it is, the true surface is rebuilt without it (the subject's rest shape with and without
the field gives each true vertex its offset along the normal; the posed true vertex is moved
back by it along the posed normal) and every distance is measured against that surface too
(``no field`` columns).

The ``model`` vertices are then broken down by where they sit on the hand: by part (the
largest skinning weight of the vertex, at its canonical position) and by whether they lie in a
blend region (largest weight below ``--blend-below``), and the share of them within
``--joint-mm`` of a keypoint.

Writes ``error_anatomy.md`` / ``.json`` and ``error_anatomy.png`` (per scan: the scan-only PHRIT
fit coloured by the distance to the scan, as the benchmark's figure; by the distance to the
truth; by class).

    OMP_NUM_THREADS=1 python scripts/error_anatomy.py --world data/world \\
        --checkpoint outputs/scaling/runs/scaling_s24_8k/checkpoints/last.ckpt \\
        --out outputs/scaling/error_anatomy [--scans 8]
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import numpy as np
import torch

CLASSES = ("past cut", "scan hole", "model", "scan noise")
#: the class colours of the figure (RGB 0-1): grey, blue, red, yellow; other vertices white
CLASS_COLOURS = np.array(
    [[0.55, 0.55, 0.55], [0.25, 0.45, 0.95], [0.9, 0.15, 0.1], [0.95, 0.8, 0.1]]
)
NEAR_COLOUR = np.array([0.93, 0.93, 0.93])


def classify(
    vertices: np.ndarray,
    d_scan: np.ndarray,
    d_truth: np.ndarray,
    true_point_to_scan: np.ndarray,
    cut: tuple[np.ndarray, float],
    far_m: float,
    hole_m: float,
) -> np.ndarray:
    """The class of every vertex (index into :data:`CLASSES`, or -1 for a vertex within
    ``far_m`` of the scan), from ``vertices (V, 3)``, each vertex's distance to the scan
    ``d_scan (V,)`` and to the true surface ``d_truth (V,)``, the distance from the vertex's
    closest true-surface point to the scan ``true_point_to_scan (V,)``, and the scan's wrist
    ``cut`` (axis, offset), all metres."""
    axis, offset = cut
    out = np.full(len(vertices), -1)
    far = d_scan > far_m
    past = vertices @ axis < offset
    out[far] = 3
    out[far & (d_truth > far_m)] = 2
    out[far & (d_truth <= far_m) & (true_point_to_scan > hole_m)] = 1
    out[far & past] = 0
    return out


def fat_offsets(world: Path) -> tuple[dict[str, np.ndarray], int]:
    """Per test subject (scan-name prefix, e.g. ``"07"``) the signed soft-tissue offset of
    every true-hand vertex along its rest normal ``(Vf,)`` metres, and Vf."""
    import dataclasses
    import json

    from phrit.world.generate import test_identities, world_hand_models

    cfg = json.loads((world / "world.json").read_text())["config"]
    true_model = world_hand_models(cfg)[1]
    first = int(cfg["scans"]["train_subjects"]) + 1
    out = {}
    for s, ident in enumerate(test_identities(cfg)):
        with_field = true_model.shape(ident)[0]
        without = true_model.shape(dataclasses.replace(ident, fat_rms=0.0))[0]
        normals = true_model.vertex_normals(without)
        out[f"{first + s:02d}"] = np.einsum("vc,vc->v", with_field - without, normals)
    return out, len(true_model.rest_vertices)


def without_field(truth_vertices, truth_faces, offsets) -> np.ndarray:
    """The posed true vertices ``(Vf, 3)`` moved back by their soft-tissue ``offsets (Vf,)``
    along the posed normals."""
    import trimesh

    n = trimesh.Trimesh(truth_vertices, truth_faces, process=False).vertex_normals
    return truth_vertices - offsets[:, None] * n


def signed_error_correlation(v, truth_vertices, truth_faces, offsets, nearest=None) -> float:
    """The correlation over the vertices ``v (V, 3)`` between their signed distance to the true
    surface (positive outside) and the soft-tissue offset ``offsets (Vf,)`` at their closest
    true point (its face's mean): -1 when the error is the field missed, 0 when it is unrelated.
    ``nearest``: ``closest_points_on_mesh(v, truth_vertices, truth_faces)`` when already made."""
    import trimesh

    from phrit.benchmarks.metrics import closest_points_on_mesh

    d, closest, face = nearest or closest_points_on_mesh(v, truth_vertices, truth_faces)
    normals = trimesh.Trimesh(truth_vertices, truth_faces, process=False).face_normals[face]
    signed = d * np.sign(np.einsum("vc,vc->v", v - closest, normals))
    return float(np.corrcoef(signed, offsets[truth_faces[face]].mean(1))[0, 1])


def _mesh_distances(v, scan, truth):
    """``v (V, 3)``'s distance to the scan, its closest points on the true surface
    (:func:`closest_points_on_mesh`'s triple) and their distance to the scan."""
    from phrit.benchmarks.metrics import closest_points_on_mesh

    d_scan = closest_points_on_mesh(v, scan.points, scan.faces)[0]
    nearest = closest_points_on_mesh(v, *truth)
    true_to_scan = closest_points_on_mesh(nearest[1], scan.points, scan.faces)[0]
    return d_scan, nearest, true_to_scan


def analyse(args) -> tuple[list[dict], list]:
    from phrit.benchmarks.metrics import closest_points_on_mesh
    from phrit.benchmarks.pointcloud import wrist_cut
    from phrit.conventions import MM_PER_M, PART_NAMES
    from phrit.fitting.scan import (
        ScanFitConfig,
        ScanFitWarning,
        fit_lbs,
        fit_phrit,
        load_scan,
        registration_keypoints,
    )
    from phrit.formats.mano_scans import list_mano_scans, read_registration
    from phrit.formats.ply import read_ply
    from phrit.layer.model import HandModel
    from phrit.mano import ManoLayer

    config = ScanFitConfig(steps=args.steps)
    lbs = ManoLayer(args.world / "mano" / "MANO_RIGHT.pkl", dtype=torch.float64)
    fit_layer = HandModel.from_checkpoint(args.checkpoint, config.fit_resolution)
    out_layer = HandModel.from_checkpoint(args.checkpoint, args.resolution)
    with torch.no_grad():
        w = out_layer.network.canonical_weights(out_layer.correspondence().canonical.float())
    weights = {"phrit": w.numpy(), "lbs": lbs.weights.detach().cpu().numpy()}
    weights["phrit_scan"] = weights["phrit"]
    far, hole = args.far_mm / MM_PER_M, args.hole_mm / MM_PER_M
    offsets, num_true = fat_offsets(args.world)
    rows, figure = [], []
    for rec in list_mano_scans(args.world / "scans", "test")[: args.scans]:
        scan = load_scan(rec.scan_path)
        reg = read_registration(rec.registration_path)
        t = read_ply(args.world / "truth" / "test" / f"{rec.name}.ply")
        truth = (t.vertices, t.faces)
        field_free = None
        if len(t.vertices) == num_true and rec.name[:2] in offsets:
            field_free = (without_field(t.vertices, t.faces, offsets[rec.name[:2]]), t.faces)
        kp_reg = registration_keypoints(lbs, reg.v, reg.J_transformed)
        cut = wrist_cut(scan.points, kp_reg)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ScanFitWarning)
            lbs_fit = fit_lbs(lbs, scan, config=config)
            fits = {
                "phrit": fit_phrit(fit_layer, scan, kp_reg, config=config, output_layer=out_layer),
                "phrit_scan": fit_phrit(
                    fit_layer, scan, lbs_fit.keypoints, config=config, output_layer=out_layer
                ),
                "lbs": lbs_fit,
            }
        for method, fit in fits.items():
            v = np.asarray(fit.vertices, dtype=np.float64)
            kp = np.asarray(fit.keypoints, dtype=np.float64)
            d_scan, nearest, true_to_scan = _mesh_distances(v, scan, truth)
            d_truth = nearest[0]
            cls = classify(v, d_scan, d_truth, true_to_scan, cut, far, hole)
            row = {
                "scan": rec.name,
                "method": method,
                "vertices": len(v),
                "far_share": float((cls >= 0).mean()),
                **{f"share_{c}": float((cls == i).mean()) for i, c in enumerate(CLASSES)},
                "r2s_mm": float(d_scan.mean() * MM_PER_M),
                "r2true_mm": float(d_truth.mean() * MM_PER_M),
            }
            if field_free is not None:
                d_free = closest_points_on_mesh(v, *field_free)[0]
                row["corr_field"] = signed_error_correlation(
                    v, *truth, offsets[rec.name[:2]], nearest
                )
                row["r2true_no_field_mm"] = float(d_free.mean() * MM_PER_M)
                row["share_model_no_field"] = float(((cls == 2) & (d_free > far)).mean())
                row["field_rms_mm"] = float(np.sqrt(np.mean(offsets[rec.name[:2]] ** 2)) * MM_PER_M)
            model = cls == 2
            near_joint = np.linalg.norm(v[:, None] - kp[None], axis=-1).min(1) < (
                args.joint_mm / MM_PER_M
            )
            row["model_near_joint"] = float(near_joint[model].mean()) if model.any() else 0.0
            part, maxw = weights[method].argmax(1), weights[method].max(1)
            if model.any():
                row["model_in_blend"] = float((maxw[model] < args.blend_below).mean())
                counts = np.bincount(part[model], minlength=len(PART_NAMES))
                row["model_by_part"] = {
                    PART_NAMES[i]: float(c / model.sum()) for i, c in enumerate(counts) if c
                }
                row["model_mean_true_mm"] = float(d_truth[model].mean() * MM_PER_M)
            rows.append(row)
            if method == "phrit_scan":  # the point-cloud figure's track
                faces = np.asarray(fit.faces)
                figure.append(
                    (rec.name, v, faces, d_scan * MM_PER_M, d_truth * MM_PER_M, cls, scan)
                )
    return rows, figure


def table(rows: list[dict], args) -> str:
    from phrit.reports.markdown import markdown_table

    lines = [
        "# What the error blotches are",
        "",
        f"Vertices more than {args.far_mm:g} mm from the scan, by class (share of all vertices);"
        f" scan hole: the closest true-surface point is more than {args.hole_mm:g} mm from the"
        f" scan. PHRIT: registration-given track (`phrit`) and scan-only track (`phrit_scan`),"
        f" {args.steps} fit steps, {args.resolution}³; LBS: the scan-only fit."
        f" `python scripts/error_anatomy.py --checkpoint {args.checkpoint} --scans {args.scans}`",
        "",
    ]
    body = []
    for method in ("phrit", "phrit_scan", "lbs"):
        mine = [r for r in rows if r["method"] == method]
        for r in mine + ([{"scan": "mean", **_mean(mine)}] if len(mine) > 1 else []):
            body.append(
                [
                    method,
                    r["scan"],
                    f"{100 * r['far_share']:.1f}",
                    *(f"{100 * r[f'share_{c}']:.1f}" for c in CLASSES),
                    f"{r['r2true_mm']:.3f} / {r.get('r2true_no_field_mm', float('nan')):.3f}",
                    f"{100 * r.get('share_model_no_field', float('nan')):.1f}",
                    f"{r.get('corr_field', float('nan')):.2f}",
                    f"{100 * r.get('model_in_blend', 0):.0f}",
                    f"{100 * r['model_near_joint']:.0f}",
                    _top_parts(r.get("model_by_part", {})),
                ]
            )
    header = [
        "method",
        "scan",
        f"> {args.far_mm:g} mm from scan %",
        *(f"{c} %" for c in CLASSES),
        "r→true / r→true without the field (mm)",
        "model, and far from the field-free truth too %",
        "corr(signed error, field)",
        "model: in blend %",
        f"model: < {args.joint_mm:g} mm of a keypoint %",
        "model: top parts",
    ]
    lines.append(markdown_table(header, body))
    return "\n".join(lines) + "\n"


def _mean(rows: list[dict]) -> dict:
    keys = [
        "far_share",
        *(f"share_{c}" for c in CLASSES),
        "model_in_blend",
        "model_near_joint",
        "r2true_mm",
        "r2true_no_field_mm",
        "share_model_no_field",
        "corr_field",
    ]
    out = {k: float(np.nanmean([r.get(k, np.nan) for r in rows])) for k in keys}
    total: dict[str, float] = {}
    for r in rows:
        n = r["share_model"] * r["vertices"]
        for part, share in r.get("model_by_part", {}).items():
            total[part] = total.get(part, 0.0) + share * n
    s = sum(total.values()) or 1.0
    out["model_by_part"] = {k: v / s for k, v in total.items()}
    return out


def _top_parts(shares: dict[str, float], n: int = 3) -> str:
    top = sorted(shares.items(), key=lambda kv: -kv[1])[:n]
    return ", ".join(f"{k} {100 * v:.0f}" for k, v in top) or "–"


def write_figure(path: Path, figure: list) -> None:
    from phrit.imaging.render import contact_sheet

    panels = []
    for name, v, f, d_scan, d_truth, cls, scan in figure:
        view = np.linalg.svd(scan.points - scan.points.mean(0), full_matrices=False)[2][2]
        colours = np.where(cls[:, None] >= 0, CLASS_COLOURS[np.maximum(cls, 0)], NEAR_COLOUR)
        panels.append(
            [
                {"vertices": v, "faces": f, "view_dir": view, "vertex_values": d_scan,
                 "vmax": 3.0, "title": f"{name}: to scan (0-3 mm)"},
                {"vertices": v, "faces": f, "view_dir": view, "vertex_values": d_truth,
                 "vmax": 3.0, "title": "to true surface (0-3 mm)"},
                {"vertices": v, "faces": f, "view_dir": view, "vertex_colors": colours,
                 "title": "grey cut, blue hole, red model"},
            ]
        )  # fmt: skip
    contact_sheet(panels, path)


def main(argv=None) -> None:
    from phrit.util.atomic import write_json, write_text

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--world", type=Path, default=Path("data/world"))
    p.add_argument("--checkpoint", type=Path, required=True)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--scans", type=int, default=8)
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--resolution", type=int, default=128)
    p.add_argument("--far-mm", type=float, default=2.0)
    p.add_argument("--hole-mm", type=float, default=1.0)
    p.add_argument("--joint-mm", type=float, default=12.0)
    p.add_argument("--blend-below", type=float, default=0.8)
    args = p.parse_args(argv)
    rows, figure = analyse(args)
    args.out.mkdir(parents=True, exist_ok=True)
    write_json(args.out / "error_anatomy.json", {"rows": rows}, indent=2)
    text = table(rows, args)
    write_text(args.out / "error_anatomy.md", text)
    write_figure(args.out / "error_anatomy.png", figure)
    print(text)


if __name__ == "__main__":
    main()
