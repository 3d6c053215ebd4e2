"""The MANO-format (LBS) model's misfit on the world's scans, and why: the ``audit`` block
of ``world.json`` (:func:`audit_world`, recorded by every build) and ``AUDIT.md``
(:func:`report`, with the ablation rows of :mod:`phrit.world.audit` where there are some).

Per split (``test``: unseen subjects in unseen poses, the calibration split; ``train``: up to
``audit.train_samples`` scans, evenly spaced), per scan, then mean and std over the scans:

* **vs scan** -- the registration (the model fitted to the scan) against the scan, as the
  paper's point-cloud table measures MANO (:func:`phrit.benchmarks.metrics.pointcloud_metrics`'s
  four numbers: V2V and V2S, recon->scan and scan->recon, mm);
* **vs truth** -- the same four against the closed true surface;
* **truth vs scan** -- the true surface itself in the registration's place: the *scan floor*,
  what a perfect reconstruction of the hand scores against this scan (the four numbers). Its
  recon->scan counts the true surface over the scan's occlusion holes and past its wrist cut,
  its scan->recon the scanner's noise; no method can go below it on these scans;
* **decomposition** (each its own number; they do not add):
  ``resolution_floor`` the truth against itself sampled at the model's vertices
  (the correspondence operator, on the model's faces; V2S both ways);
  ``shape_residual`` the subjects' rest shapes at the model's vertices minus their
  least-squares projection on the shape space (mean vertex distance);
  ``pose_residual`` the subject's own rest shape (at the model's vertices) posed by the model's
  LBS and correctives with the true pose about the true joints, against the true posed hand at
  the model's vertices (mean vertex distance), and the same without correctives;
  ``oracle`` the model fitted to the true hand with known correspondence from the true
  parameters (the best LBS fit: V2S to the truth both ways);
  ``registration_error`` the registration's mean vertex distance from that oracle fit;
* **regions** -- V2S scan->recon (scan points by the true vertex they came from) and
  truth->recon per region of the true hand: ``palm``, ``proximal`` / ``middle`` / ``distal``
  finger segments, ``blend`` (largest skinning weight < 0.7) and ``crease`` (within the static
  flexion and palm creases' grooves); earlier names in that list lose to later ones.

**Targets** (the paper's MANO row on MANO's test scans; the only calibration targets):
V2S scan->recon 1.57 +/- 0.3 mm, recon->scan 2.9 +/- 0.5 mm, V2V scan->recon 3.9 +/- 0.5 mm.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree

from phrit.conventions import MM_PER_M, PART_LEVEL
from phrit.geometry.closest import closest_points_on_mesh
from phrit.mano import ManoLayer
from phrit.world import model_learning
from phrit.world.generate import HandSample, World, register

TARGETS = {  # test split, vs scan: (target, tolerance), mm
    "v2s_scan_to_recon_mm": (1.57, 0.3),
    "v2s_recon_to_scan_mm": (2.9, 0.5),
    "v2v_scan_to_recon_mm": (3.9, 0.5),
}
REGIONS = ("palm", "proximal", "middle", "distal", "blend", "crease")


def region_labels(world: World) -> np.ndarray:
    """(Vf,) index into :data:`REGIONS` of every true-hand vertex (module docstring)."""
    tm = world.true_model
    part = tm.weights.argmax(1)
    labels = np.where(part == 0, 0, 1 + np.maximum(PART_LEVEL[part], 0))
    labels[tm.weights.max(1) < 0.7] = REGIONS.index("blend")
    crease = tm.crease_mask(tm.rest_vertices, tm.template.keypoints) > 0.5
    labels[crease] = REGIONS.index("crease")
    return labels


def _four(recon_v, recon_f, target_v, target_f, tree=None):
    """Per-point distances (m): V2S target->recon, V2S recon->target, V2V both ways."""
    t2r = closest_points_on_mesh(target_v, recon_v, recon_f)[0]
    r2t = closest_points_on_mesh(recon_v, target_v, target_f)[0]
    v2v_t2r = cKDTree(recon_v).query(target_v)[0]
    v2v_r2t = (tree or cKDTree(target_v)).query(recon_v)[0]
    return t2r, r2t, v2v_t2r, v2v_r2t


def _summary(per_sample: list[dict]) -> dict:
    """Mean and std over samples of each key."""
    out = {}
    for key in per_sample[0]:
        vals = np.array([d[key] for d in per_sample])
        out[key] = float(vals.mean())
        out[f"{key}_std"] = float(vals.std())
    return out


def _rest_of(world: World, s: HandSample) -> tuple[np.ndarray, np.ndarray]:
    n_train = len(world.train_rest)
    return (
        world.train_rest[s.subject] if s.subject < n_train else world.test_rest[s.subject - n_train]
    )


def pose_residual(world: World, s: HandSample, correctives: bool = True) -> float:
    """Mean vertex distance (m): the subject's own rest shape at the model's vertices, posed by
    the model's LBS (+ correctives) about the true joints, vs the true posed hand there."""
    C, m = world.model_template.correspondence, world.model
    v_rest, k_rest = _rest_of(world, s)
    v_shaped = C @ v_rest
    if correctives:
        v_shaped = v_shaped + m.posedirs @ model_learning.pose_feature(s.mano_pose[None])[0]
    A = world.true_model.part_transforms(k_rest, s.mano_pose, s.transl)
    T = np.einsum("vk,kij->vij", m.weights, A)
    posed = np.einsum("vij,vj->vi", T[:, :3, :3], v_shaped) + T[:, :3, 3]
    return float(np.linalg.norm(posed - C @ s.vertices, axis=1).mean())


def audit_split(world: World, samples: list[HandSample], labels: np.ndarray) -> dict:
    """The audit of one split (module docstring); samples carry scans and registrations."""
    if not samples:
        return {}
    mt, faces_t, faces_m = world.model_template, world.true_model.faces, world.model.f
    C = mt.correspondence
    layer = ManoLayer(world.model, flat_hand_mean=True, dtype=torch.float64)
    oracle = [
        HandSample(s.subject, s.pose_id, s.vertices, s.keypoints, s.mano_pose, s.transl)
        for s in samples
    ]
    betas0 = model_learning.project_betas(
        np.stack([C @ _rest_of(world, s)[0] for s in samples]),
        world.model.v_template,
        world.model.shapedirs,
    )
    register(layer, oracle, betas0, mt, 30)
    vs_scan, vs_truth, floor, decomp = [], [], [], []
    region_sums = {r: {"scan": [0.0, 0], "truth": [0.0, 0]} for r in REGIONS}
    for s, o in zip(samples, oracle, strict=True):
        rv = s.registration["v"]
        sc = s.scan
        d = _four(rv, faces_m, sc.points, sc.faces)
        vs_scan.append(_mm(d))
        t = _four(rv, faces_m, s.vertices, faces_t)
        vs_truth.append(_mm(t))
        floor.append(_mm(_four(s.vertices, faces_t, sc.points, sc.faces)))
        for key, dist, lab in (("scan", d[0], labels[sc.source]), ("truth", t[0], labels)):
            for r, name in enumerate(REGIONS):
                sel = lab == r
                region_sums[name][key][0] += float(dist[sel].sum())
                region_sums[name][key][1] += int(sel.sum())
        coarse = C @ s.vertices
        o_t2r, o_r2t = (
            closest_points_on_mesh(s.vertices, o.registration["v"], faces_m)[0],
            closest_points_on_mesh(o.registration["v"], s.vertices, faces_t)[0],
        )
        v_rest = C @ _rest_of(world, s)[0]
        decomp.append(
            {
                "resolution_floor_truth_to_model_mm": closest_points_on_mesh(
                    s.vertices, coarse, faces_m
                )[0].mean()
                * MM_PER_M,
                "resolution_floor_model_to_truth_mm": closest_points_on_mesh(
                    coarse, s.vertices, faces_t
                )[0].mean()
                * MM_PER_M,
                "shape_residual_mm": float(
                    np.linalg.norm(v_rest - _projected(world, v_rest), axis=1).mean()
                )
                * MM_PER_M,
                "pose_residual_mm": pose_residual(world, s) * MM_PER_M,
                "pose_residual_without_correctives_mm": pose_residual(world, s, False) * MM_PER_M,
                "oracle_truth_to_recon_v2s_mm": float(o_t2r.mean()) * MM_PER_M,
                "oracle_recon_to_truth_v2s_mm": float(o_r2t.mean()) * MM_PER_M,
                "registration_error_mm": float(
                    np.linalg.norm(rv - o.registration["v"], axis=1).mean()
                )
                * MM_PER_M,
            }
        )
    regions = {
        name: {
            f"{k}_to_recon_v2s_mm": (v[0] / v[1] * MM_PER_M if v[1] else None)
            for k, v in sums.items()
        }
        for name, sums in region_sums.items()
    }
    return {
        "samples": len(samples),
        "vs_scan": _summary(vs_scan),
        "vs_truth": _summary(vs_truth),
        "truth_vs_scan": _summary(floor),
        "decomposition": _summary(decomp),
        "regions": regions,
    }


def _projected(world: World, v: np.ndarray) -> np.ndarray:
    m = world.model
    b = model_learning.project_betas(v[None], m.v_template, m.shapedirs)[0]
    return m.v_template + m.shapedirs @ b


def _mm(d) -> dict:
    t2r, r2t, vt2r, vr2t = (float(x.mean()) * MM_PER_M for x in d)
    return {
        "v2s_scan_to_recon_mm": t2r,
        "v2s_recon_to_scan_mm": r2t,
        "v2v_scan_to_recon_mm": vt2r,
        "v2v_recon_to_scan_mm": vr2t,
    }


def audit_world(world: World, train_samples: int | None = 12, splits=("test", "train")) -> dict:
    """The audit block of ``world.json`` (module docstring)."""
    labels = region_labels(world)
    out = {}
    for split in splits:
        samples = world.test if split == "test" else world.train
        if split == "train" and train_samples is not None and len(samples) > train_samples:
            samples = [
                samples[i]
                for i in np.linspace(0, len(samples) - 1, train_samples).round().astype(int)
            ]
        out[split] = audit_split(world, samples, labels)
    test = out.get("test", {}).get("vs_scan")
    if test:
        out["targets"] = {
            k: {"target": t, "tolerance": tol, "got": test[k], "within": abs(test[k] - t) <= tol}
            for k, (t, tol) in TARGETS.items()
        }
    return out


def _ablation_table(first: str, rows: dict, kinds: tuple, adds: str = "adds") -> list[str]:
    """The Markdown rows of the ablation's rows of the given kinds."""
    lines = [
        f"| {first} | overrides | V2S s→r | V2S r→s | V2V s→r | {adds} V2S s→r | "
        f"{adds} V2S r→s | {adds} V2V s→r |",
        "|---" * 8 + "|",
    ]
    for name, row in rows.items():
        if row["kind"] not in kinds:
            continue
        g, a = row["vs_scan"], row["adds"]
        if row["kind"] == "candidate":
            name = f"{name} (candidate: switched on)"
        lines.append(
            f"| {name} | `{' '.join(row['overrides'])}` | "
            + " | ".join(f"{g[k]:.2f}" for k in TARGETS)
            + " | "
            + " | ".join(f"{a[k]:+.2f}" for k in TARGETS)
            + " |"
        )
    return lines


def report(name: str, audit: dict, ablation_rows: dict | None) -> str:
    """AUDIT.md: the audit's tables (Markdown)."""
    lines = [
        f"# Audit of the open hand world `{name}`",
        "",
        "Generated by `make audit-world` (phrit.world.audit); definitions in the docstrings of "
        "phrit.world.misfit and phrit.world.audit.",
        "Distances in mm, mean (std) over scans. `scan`/`truth` = the target of the "
        "registration; `recon` = the MANO-format model fitted to the scan.",
        "",
    ]
    keys = [
        "v2s_scan_to_recon_mm",
        "v2s_recon_to_scan_mm",
        "v2v_scan_to_recon_mm",
        "v2v_recon_to_scan_mm",
    ]
    if "targets" in audit:
        lines += [
            "## Targets (test scans vs the paper's MANO row)",
            "",
            "| metric | target | world | within |",
            "|---|---|---|---|",
        ]
        for k, t in audit["targets"].items():
            lines.append(
                f"| {k} | {t['target']:.2f} ± {t['tolerance']:.1f} | {t['got']:.2f} | "
                f"{'yes' if t['within'] else 'no'} |"
            )
        lines.append("")
    lines += [
        "## LBS misfit",
        "",
        "| split | against | " + " | ".join(keys) + " |",
        "|---" * (len(keys) + 2) + "|",
    ]
    for split in ("train", "test"):
        if split not in audit:
            continue
        for against in ("vs_scan", "vs_truth"):
            a = audit[split][against]
            cells = " | ".join(f"{a[k]:.2f} ({a[k + '_std']:.2f})" for k in keys)
            lines.append(f"| {split} ({audit[split]['samples']}) | {against[3:]} | {cells} |")
        if "truth_vs_scan" in audit[split]:  # worlds built before the floor was audited
            a = audit[split]["truth_vs_scan"]
            cells = " | ".join(f"{a[k]:.2f} ({a[k + '_std']:.2f})" for k in keys)
            lines.append(f"| {split} ({audit[split]['samples']}) | floor | {cells} |")
    lines += [
        "",
        "(`vs truth`: the same four with the closed true surface in the scan's place. `floor`: "
        "the true surface itself in the recon's place, against its scan: what a perfect "
        "reconstruction scores on these scans (holes and the wrist cut in recon→scan, the "
        "scanner's noise in scan→recon).)",
        "",
        "## Decomposition",
        "",
        "| quantity | train | test |",
        "|---|---|---|",
    ]
    for k in audit["test"]["decomposition"]:
        if k.endswith("_std"):
            continue
        cells = [
            f"{audit[s]['decomposition'][k]:.2f}" if s in audit else "-" for s in ("train", "test")
        ]
        lines.append(f"| {k} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "## Per region (test)",
        "",
        "| region | scan→recon V2S | truth→recon V2S |",
        "|---|---|---|",
    ]
    for r, v in audit["test"]["regions"].items():
        cells = [("-" if x is None else f"{x:.2f}") for x in v.values()]
        lines.append(f"| {r} | " + " | ".join(cells) + " |")
    if ablation_rows:
        lines += [
            "",
            "## What each element adds (test, vs scan; default minus element off)",
            "",
            "Each world regenerated with the element off and `audit.ablation_overrides` "
            "(the `default` row: the same size with every element on). Candidate rows: an "
            "element the frozen world leaves out, switched on; it adds on minus the default.",
            "",
            *_ablation_table("element off", ablation_rows, ("default", "element", "candidate")),
        ]
        if any(row["kind"] == "sensitivity" for row in ablation_rows.values()):
            lines += [
                "",
                "## Sensitivity to the settings no statistic fixes (test, vs scan)",
                "",
                "Not a calibration: the frozen world keeps its settings. Each row is the "
                "default world at the ablation's size with one unmeasured setting varied; "
                "`moves` = varied minus the default row above.",
                "",
                *_ablation_table("setting varied", ablation_rows, ("sensitivity",), "moves"),
            ]
    return "\n".join(lines) + "\n"
