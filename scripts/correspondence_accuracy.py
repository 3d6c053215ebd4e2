"""Dense-correspondence accuracy on the open world's test scans, where the truth is known
(issue 35, deliverable 3; a measurement, not a test), and on its YT3D test frames.

All true hands share the template's topology, so a template location (face + barycentric
coordinates on the MANO-format template) has one true place on every true hand: the true hand
sampled at the template's vertices by the world's correspondence (``mt.correspondence``,
:mod:`phrit.world.model_template`, rebuilt here from ``world.json``'s config and checked
against the MANO-format model's faces) and interpolated there. For each test scan:

* PHRIT: the layer posed with the scan's true keypoints (mean shape code); each output vertex
  at its template location (``HandModel.correspondence()``);
* LBS: the world's registration of the scan (the MANO-format model fitted to it); each vertex
  at its own template location (:func:`phrit.benchmarks.metrics.vertex_locations`).

The YT3D test frames the same way: PHRIT at the frame's true keypoints (left hands mirrored,
``is_left``), LBS the frame's annotation (the MANO-format model fitted to the true hand).

:func:`phrit.benchmarks.metrics.correspondence_error` gives each hand's mean and 95th percentile
(mm); the table reports their means over the scans.

    OMP_NUM_THREADS=1 python scripts/correspondence_accuracy.py --checkpoint CKPT \\
        --world data/world [--resolution 128] [--out outputs/bench/correspondence.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch


def main(argv: list[str] | None = None) -> None:
    from phrit.benchmarks.metrics import correspondence_error, vertex_locations
    from phrit.formats.mano_scans import list_mano_scans, read_registration
    from phrit.formats.ply import read_ply
    from phrit.formats.yt3d import read_yt3d
    from phrit.layer.model import HandModel
    from phrit.world.generate import world_model_template

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--world", default="data/world")
    parser.add_argument("--resolution", type=int, default=128)
    parser.add_argument("--out", help="write the per-scan rows and the means as json")
    args = parser.parse_args(argv)
    world = Path(args.world)
    mt = world_model_template(world)
    if mt is None:
        raise SystemExit(f"{world}: not an open hand world (no world.json): no truth to measure")
    layer = HandModel.from_checkpoint(args.checkpoint, resolution=args.resolution)
    net_faces = layer.network.template_faces.cpu().numpy()
    if not np.array_equal(net_faces, mt.faces):
        raise ValueError(f"{args.checkpoint}: its template is not {world}'s model template")
    c = layer.correspondence()
    face, bary = c.face.cpu().numpy(), c.barycentric.cpu().double().numpy()
    lbs_face, lbs_bary = vertex_locations(mt.faces, len(mt.vertices))

    def measure(set_name, name, true_vertices, kp, is_left, lbs_vertices) -> dict:
        true_template = np.asarray(mt.correspondence @ true_vertices)
        with torch.no_grad():
            v = layer(torch.tensor(kp, dtype=torch.float32), is_left=is_left).vertices
        row = {"set": set_name, "hand": name}
        for model, verts, f, b in (
            ("phrit", v.double().numpy(), face, bary),
            ("lbs", np.asarray(lbs_vertices), lbs_face, lbs_bary),
        ):
            got = correspondence_error(verts, f, b, mt.faces, true_template)
            row.update({f"{model}_{k}": val for k, val in got.items()})
        print(
            f"{set_name} {name}: PHRIT {row['phrit_corr_mean_mm']:.2f} / "
            f"{row['phrit_corr_p95_mm']:.2f} mm, LBS {row['lbs_corr_mean_mm']:.2f} / "
            f"{row['lbs_corr_p95_mm']:.2f} mm"
        )
        return row

    rows = []
    truth_kp = json.loads((world / "truth" / "test_keypoints.json").read_text())
    for rec in list_mano_scans(world / "scans", "test"):
        true = read_ply(world / "truth" / "test" / f"{rec.name}.ply").vertices
        reg = read_registration(rec.registration_path)
        rows.append(measure("scans", rec.name, true, truth_kp[rec.name], False, reg.v))
    yt = read_yt3d(world / "yt3d" / "test.json")
    yt_kp = json.loads((world / "yt3d" / "truth" / "test_keypoints.json").read_text())
    for i, aid in enumerate(yt.annotation_ids):
        name = f"{int(aid):06d}"
        true = read_ply(world / "yt3d" / "truth" / "test" / f"{name}.ply").vertices
        rows.append(measure("yt3d", name, true, yt_kp[name], bool(yt.is_left[i]), yt.vertices[i]))
    keys = [k for k in rows[0] if k.endswith("_mm")]
    means = {
        s: {k: float(np.mean([r[k] for r in rows if r["set"] == s])) for k in keys}
        for s in ("scans", "yt3d")
    }
    print("\n| set | model | correspondence mean (mm) | 95th percentile (mm) |")
    print("|---|---|---|---|")
    for s in means:
        for model, label in (("phrit", "PHRIT (true keypoints)"), ("lbs", "LBS")):
            m = means[s]
            print(
                f"| {s} | {label} | {m[f'{model}_corr_mean_mm']:.2f} | "
                f"{m[f'{model}_corr_p95_mm']:.2f} |"
            )
    if args.out:
        from phrit.util.atomic import write_json

        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        write_json(args.out, {"rows": rows, "means": means}, indent=2)


if __name__ == "__main__":
    main()
