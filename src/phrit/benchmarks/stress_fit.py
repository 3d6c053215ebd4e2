"""``make stress-fit`` / ``python -m phrit.benchmarks.stress_fit``: ``phrit-fit`` on hands from
outside the world's sampler (issue 34), scored against their truth.

The corpus is :mod:`phrit.world.stress`'s (out-of-range identities, rest poses, spread fingers,
fists and pinches, every orientation, remeshed closed meshes and partial scans, forearms,
left copies in both corner orders, m / cm / mm). Each case goes through ``phrit-fit`` as a
user runs it (``python -m phrit.cli.fit``, scan-only: no keypoints, ``--left`` for a left
copy, units detected), in a process of its own, into ``<out>/fits/<case>/``; then
:func:`score_case` reads the fit's files back and measures, for the MANO-format LBS fit and
for PHRIT, in the fitting frame (right-handed metres):

* ``tip_mm``: each fitted fingertip's distance to the true one (thumb -> pinky). Both models'
  tips follow the MANO convention (the LBS fit's tip vertices; PHRIT is trained on
  registration keypoints, :mod:`phrit.data.scans`), so the truth is the true surface's tip
  points, the same rule on the true mesh (:mod:`phrit.world.stress`), not the world's tip
  keypoints (WebXR's tip joints, 6-13 mm short of the surface, inside the finger);
  ``misassigned``: any of them farther than :data:`MISASSIGNED_MM` (20 mm: a finger laid in
  another's place, or folded onto one); the issue's target is every tip within
  :data:`TIP_TARGET_MM` (15 mm);
* ``v2s_*``: V2S both ways against the input (``phrit-fit``'s own ``fit.json``) and against the
  true surface (the hand without its forearm): fit vertices -> truth surface (``r2t``), truth
  vertices -> fit surface (``t2r``), mm;
* ``volume_ratio``: the fit's volume / the truth's (the LBS mesh's open wrist closed by a fan;
  both end near the wrist, the truth with its own cap);
* ``explained``: the share of the input within 5 mm of the fit; ``seconds``: the fit's wall
  time (the whole ``phrit-fit`` process: loading, side check, both fits, meshing, writing).

A case whose ``phrit-fit`` exits non-zero is a row with its error message and counts as
misassigned. ``<out>/stress_fit.md`` (per-case table and the summary: share misassigned, share
of cases where PHRIT's truth V2S is <= the LBS fit's both ways, volume within +/-10 %, seconds),
``stress_fit.json`` (every number) and ``stress_fit.png`` (the contact sheet: input, LBS fit,
PHRIT fit, the fits coloured by the distance to the truth, every hand turned back to the
rest orientation) are rewritten from the rows at the end. ``fit_args`` passes more flags to
``phrit-fit`` (e.g. ``'fit_args=[--steps,30]'``; none: its default protocol). Fits resume: a
case whose ``run.json`` records the same checkpoint (by content) and ``fit_args`` is scored
again from its files, not refitted; ``resume=false`` refits every case.
"""

from __future__ import annotations

import json
import logging
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from phrit.conventions import FINGER_KEYPOINTS, FINGERS, MM_PER_M
from phrit.geometry.closest import closest_points_on_mesh
from phrit.util.atomic import write_json, write_text
from phrit.util.digest import sha256_file

log = logging.getLogger(__name__)

#: A fingertip farther than this (mm) from the true one: a misassigned finger.
MISASSIGNED_MM = 20.0
#: The issue's target: every fingertip within this (mm) of the truth.
TIP_TARGET_MM = 15.0
#: The volume target: the fit's volume within this fraction of the truth's.
VOLUME_TOLERANCE = 0.10
METHODS = ("lbs", "phrit")


def closed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Volume (m³) of an outward-wound mesh whose boundary loops (an open wrist) are capped by
    fans to their centroids (:func:`phrit.layer.mesh.close_holes`); a closed mesh's own."""
    from phrit.layer.mesh import close_holes, signed_volume

    return signed_volume(*close_holes(vertices, faces))


def _v2s(a_vertices: np.ndarray, b_vertices: np.ndarray, b_faces: np.ndarray) -> float:
    return float(closest_points_on_mesh(a_vertices, b_vertices, b_faces)[0].mean() * MM_PER_M)


def score_case(case: dict, fit_dir: Path, truth: dict, layer) -> dict:
    """One case's row (module docstring) from ``phrit-fit``'s files in ``fit_dir``; ``truth``
    the case's ``truth.npz``; ``layer`` the MANO-format :class:`~phrit.mano.ManoLayer` (for
    the LBS fit's keypoints)."""
    from phrit.fitting.scan import registration_keypoints
    from phrit.formats.ply import read_ply

    report = json.loads((fit_dir / "fit.json").read_text())
    scale = {"m": 1.0, "cm": 0.01, "mm": 0.001}[report["units"]]
    flip = np.array([-1.0, 1.0, 1.0]) if report["is_left"] else np.ones(3)
    tv, tf = truth["truth_vertices"], truth["truth_faces"]
    t_volume = closed_volume(tv, tf)
    tips = FINGER_KEYPOINTS[:, -1]
    row = {"case": case["name"], "units_found": report["units"], "closed": report["closed"]}
    for method in METHODS:
        mesh = read_ply(fit_dir / f"{method}.ply")
        v = np.asarray(mesh.vertices, dtype=np.float64) * scale * flip
        f = np.asarray(mesh.faces, dtype=np.int64)
        if report["is_left"]:
            f = f[:, [0, 2, 1]]
        if method == "phrit":
            kp = np.asarray(json.loads((fit_dir / "keypoints.json").read_text())["keypoints"])
            kp = kp * flip
        else:
            kp = registration_keypoints(layer, v)
        tip = np.linalg.norm(kp[tips] - truth["truth_tip_surface"], axis=1) * MM_PER_M
        q = report[method]
        row[method] = {
            "tip_mm": {name: float(d) for name, d in zip(FINGERS, tip, strict=True)},
            "tip_max_mm": float(tip.max()),
            "misassigned": bool(tip.max() > MISASSIGNED_MM),
            "v2s_scan_to_fit_mm": float(q["v2s_scan_to_fit_mm"]),
            "v2s_fit_to_scan_mm": float(q["v2s_fit_to_scan_mm"]),
            "v2s_r2t_mm": _v2s(v, tv, tf),
            "v2s_t2r_mm": _v2s(tv, v, f),
            "volume_ratio": closed_volume(v, f) / t_volume,
            "explained": float(q["explained"]),
            "fit_seconds": float(q["seconds"]),
        }
    return row


def run_fit(
    checkpoint: Path, scan: Path, out: Path, left: bool, model: Path, extra: tuple[str, ...] = ()
) -> dict:
    """``phrit-fit`` on one case in a process of its own (``extra``: more of its flags):
    {rc, seconds, stderr lines}."""
    cmd = [
        sys.executable,
        "-m",
        "phrit.cli.fit",
        "--checkpoint",
        str(checkpoint),
        "--scan",
        str(scan),
        "--out",
        str(out),
        "--mano-model",
        str(model),
        "--min-explained",
        "0",
    ]  # score every fit, however poor
    if left:
        cmd.append("--left")
    cmd += list(extra)
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True)
    return {
        "rc": done.returncode,
        "seconds": time.perf_counter() - t0,
        "messages": [line for line in done.stderr.splitlines() if line.startswith("phrit-fit:")],
    }


def _summary(rows: list[dict]) -> dict:
    ok = [r for r in rows if "lbs" in r]
    out = {"cases": len(rows), "failed": len(rows) - len(ok)}
    for m in METHODS:
        tips = [r[m]["tip_max_mm"] for r in ok]
        out[m] = {
            "misassigned": (sum(r[m]["misassigned"] for r in ok) + out["failed"])
            / max(1, len(rows)),
            "all_tips_within_target": sum(t <= TIP_TARGET_MM for t in tips) / max(1, len(rows)),
            "volume_within": float(
                np.mean([abs(r[m]["volume_ratio"] - 1) <= VOLUME_TOLERANCE for r in ok])
            )
            if ok
            else float("nan"),
        }
        for key in ("v2s_r2t_mm", "v2s_t2r_mm", "volume_ratio", "explained", "tip_max_mm"):
            out[m][key] = float(np.mean([r[m][key] for r in ok])) if ok else float("nan")
    better = [
        r["phrit"]["v2s_r2t_mm"] <= r["lbs"]["v2s_r2t_mm"]
        and r["phrit"]["v2s_t2r_mm"] <= r["lbs"]["v2s_t2r_mm"]
        for r in ok
    ]
    out["phrit_le_lbs_both_ways"] = float(np.mean(better)) if ok else float("nan")
    out["seconds_mean"] = float(np.mean([r["seconds"] for r in rows]))
    out["seconds_max"] = float(np.max([r["seconds"] for r in rows]))
    return out


def _tips(q: dict) -> str:
    """A fit's largest fingertip error, bold where a finger is misassigned."""
    return f"**{q['tip_max_mm']:.1f}**" if q["misassigned"] else f"{q['tip_max_mm']:.1f}"


def table(rows: list[dict], summary: dict) -> str:
    """The markdown of ``stress_fit.md``."""
    lines = [
        "| case | side, units | LBS tips max (mm) | PHRIT tips max (mm) | LBS r→true / true→r (mm)"
        " | PHRIT r→true / true→r (mm) | volume LBS / PHRIT | explained LBS / PHRIT | s |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        side = f"{r['side']}, {r['units']}"
        if "lbs" not in r:
            lines.append(
                f"| {r['case']} | {side} | failed: {r['error']} | | | | | | {r['seconds']:.0f} |"
            )
            continue
        a, b = r["lbs"], r["phrit"]
        lines.append(
            f"| {r['case']} | {side} | {_tips(a)} | {_tips(b)} | {a['v2s_r2t_mm']:.2f} / "
            f"{a['v2s_t2r_mm']:.2f} | {b['v2s_r2t_mm']:.2f} / {b['v2s_t2r_mm']:.2f} | "
            f"{a['volume_ratio']:.2f} / {b['volume_ratio']:.2f} | {100 * a['explained']:.0f} / "
            f"{100 * b['explained']:.0f} % | {r['seconds']:.0f} |"
        )
    s = summary
    lines += [
        "",
        f"{s['cases']} cases ({s['failed']} failed). Bold: a fingertip more than "
        f"{MISASSIGNED_MM:g} mm from the true one (misassigned).",
        "",
        "| | LBS fit | PHRIT |",
        "|---|---|---|",
        f"| cases with a misassigned finger (> {MISASSIGNED_MM:g} mm) | "
        f"{100 * s['lbs']['misassigned']:.0f} % | {100 * s['phrit']['misassigned']:.0f} % |",
        f"| cases with every tip within {TIP_TARGET_MM:g} mm | "
        f"{100 * s['lbs']['all_tips_within_target']:.0f} % | "
        f"{100 * s['phrit']['all_tips_within_target']:.0f} % |",
        f"| mean V2S r→true / true→r (mm) | {s['lbs']['v2s_r2t_mm']:.2f} / "
        f"{s['lbs']['v2s_t2r_mm']:.2f} | {s['phrit']['v2s_r2t_mm']:.2f} / "
        f"{s['phrit']['v2s_t2r_mm']:.2f} |",
        f"| mean volume ratio; within ±{100 * VOLUME_TOLERANCE:g} % | "
        f"{s['lbs']['volume_ratio']:.3f}; {100 * s['lbs']['volume_within']:.0f} % | "
        f"{s['phrit']['volume_ratio']:.3f}; {100 * s['phrit']['volume_within']:.0f} % |",
        f"| mean explained (5 mm) | {100 * s['lbs']['explained']:.1f} % | "
        f"{100 * s['phrit']['explained']:.1f} % |",
        "",
        f"PHRIT's truth V2S ≤ the LBS fit's both ways in {100 * s['phrit_le_lbs_both_ways']:.0f} % "
        f"of the cases. phrit-fit wall time per case: mean {s['seconds_mean']:.0f} s, max "
        f"{s['seconds_max']:.0f} s.",
    ]
    return "\n".join(lines) + "\n"


def contact_sheet(rows: list[dict], corpus: Path, fits: Path, path: Path, per_row: int = 10):
    """Input, LBS fit and PHRIT fit of every case (fits coloured by the distance to the true
    surface, 0-10 mm), each turned back to the rest orientation about its wrist."""
    from phrit.formats.ply import read_ply
    from phrit.imaging.render import contact_sheet as draw

    panels: list[list[dict]] = []
    for start in range(0, len(rows), per_row):
        inputs, lbs, phrit = [], [], []
        for r in rows[start : start + per_row]:
            truth = np.load(corpus / r["case"] / "truth.npz")
            R = Rotation.from_rotvec(r["rotation"]).as_matrix()
            wrist = truth["truth_keypoints"][0]

            def back(v, file_frame=True, r=r, R=R, wrist=wrist):
                """To the rest orientation about the wrist, from the file's side (a fit, the
                input) or from the fitting frame (the truth)."""
                left = file_frame and r["side"] != "right"
                return (v * (np.array([-1.0, 1.0, 1.0]) if left else 1.0) - wrist) @ R + wrist

            short = (
                f"{r['case'][:2]} {r['pose']} {r['surface']}{' L' if r['side'] != 'right' else ''}"
            )
            truth_v = back(truth["truth_vertices"], file_frame=False)
            scale = 1.0 / {"m": 1.0, "cm": 100.0, "mm": 1000.0}[r["units"]]
            scan = read_ply(corpus / r["case"] / "input.ply")
            sv = np.asarray(scan.vertices, dtype=np.float64) * scale
            if scan.faces is not None and len(scan.faces):
                f = np.asarray(scan.faces)
                inputs.append(
                    dict(
                        vertices=back(sv),
                        faces=f[:, [0, 2, 1]] if r["side"] == "left_mirrored" else f,
                        color=(0.6, 0.7, 0.85),
                        title=short,
                    )
                )
            else:  # a partial scan (a point cloud): drawn as its truth
                inputs.append(
                    dict(
                        vertices=truth_v,
                        faces=truth["truth_faces"],
                        color=(0.6, 0.7, 0.85),
                        title=f"{short} (truth)",
                    )
                )
            for method, column in (("lbs", lbs), ("phrit", phrit)):
                if method not in r:
                    column.append({"title": f"{method}: failed"})
                    continue
                mesh = read_ply(fits / r["case"] / f"{method}.ply")
                v = back(np.asarray(mesh.vertices, dtype=np.float64) * scale)
                f = np.asarray(mesh.faces)
                if r["side"] != "right":
                    f = f[:, [0, 2, 1]]
                d = closest_points_on_mesh(v, truth_v, truth["truth_faces"])
                column.append(
                    dict(
                        vertices=v,
                        faces=f,
                        vertex_values=d[0] * MM_PER_M,
                        vmax=10.0,
                        title=f"{'LBS' if method == 'lbs' else 'PHRIT'}: tips ≤ "
                        f"{r[method]['tip_max_mm']:.0f} mm",
                    )
                )
        panels += [inputs, lbs, phrit]
    draw(panels, path, panel_size=1.8)


def bench(cfg) -> dict:
    """Build the corpus, fit each case, score, write the table, JSON and contact sheet."""
    from phrit.mano import ManoLayer
    from phrit.world.stress import build_corpus

    out = Path(cfg.out)
    corpus, fits = out / "corpus", out / "fits"
    checkpoint = Path(cfg.checkpoint)
    if not checkpoint.is_file():
        raise FileNotFoundError(f"{checkpoint}: checkpoint not found (checkpoint=...)")
    world = Path(cfg.world_dir)
    model = world / "mano" / "MANO_RIGHT.pkl"
    if not model.is_file():
        raise FileNotFoundError(f"{model}: no MANO-format model (make data)")
    digest = sha256_file(checkpoint)
    extra = tuple(str(a) for a in (cfg.get("fit_args") or ()))
    cases = build_corpus(world, corpus, n=int(cfg.cases), seed=int(cfg.seed))
    import torch

    layer = ManoLayer(model, dtype=torch.float64)
    rows = []
    for i, case in enumerate(cases):
        from dataclasses import asdict

        c = asdict(case)
        folder = fits / case.name
        run_path = folder / "run.json"
        done = json.loads(run_path.read_text()) if cfg.resume and run_path.is_file() else None
        made_by = (digest, list(extra))
        if done is None or (done.get("checkpoint_sha256"), done.get("fit_args", [])) != made_by:
            if folder.exists():
                import shutil

                shutil.rmtree(folder)
            done = run_fit(
                checkpoint,
                corpus / case.name / "input.ply",
                folder,
                case.side != "right",
                model,
                extra,
            )
            done["checkpoint_sha256"], done["fit_args"] = digest, list(extra)
            folder.mkdir(parents=True, exist_ok=True)
            write_json(run_path, done, indent=2)
        row = {
            "case": case.name,
            **{
                k: c[k]
                for k in ("identity", "pose", "surface", "side", "units", "forearm_m", "rotation")
            },
            "seconds": done["seconds"],
            "messages": done["messages"],
        }
        if done["rc"] == 0:
            truth = dict(np.load(corpus / case.name / "truth.npz"))
            row.update(score_case(c, folder, truth, layer))
        else:
            row["error"] = " ".join(done["messages"])[-300:] or f"exit code {done['rc']}"
        write_json(folder / "score.json", row, indent=2)
        rows.append(row)
        log.info(
            "%d/%d %s: %s",
            i + 1,
            len(cases),
            case.name,
            "failed"
            if "lbs" not in row
            else f"tips max LBS {row['lbs']['tip_max_mm']:.1f} / PHRIT "
            f"{row['phrit']['tip_max_mm']:.1f} mm, {row['seconds']:.0f} s",
        )
    summary = _summary(rows)
    md = table(rows, summary)
    write_text(out / "stress_fit.md", md)
    write_json(
        out / "stress_fit.json",
        {"summary": summary, "rows": rows, "checkpoint": str(checkpoint)},
        indent=2,
    )
    if cfg.contact_sheet:
        contact_sheet(rows, corpus, fits, out / "stress_fit.png")
    return {"table": md, "summary": summary, "rows": rows}


def _hydra_main():
    import hydra

    from phrit.util.config_dir import config_dir

    @hydra.main(version_base="1.3", config_path=config_dir(), config_name="stress_fit")
    def main(cfg) -> None:
        from phrit.cli.errors import hydra_errors

        logging.getLogger("phrit.benchmarks.stress_fit").setLevel(logging.INFO)
        with hydra_errors("phrit-bench-stress-fit"):
            print(bench(cfg)["table"])

    return main


def main() -> None:
    """``python -m phrit.benchmarks.stress_fit [overrides]`` (Hydra, ``conf/stress_fit.yaml``)."""
    _hydra_main()()


if __name__ == "__main__":
    main()
