"""The image benchmarks (paper §4.3, Tab. 3 FreiHAND and Tab. 4 DHM): ``make bench-freihand`` /
``make bench-dhm`` train each head (``conf/exp/<dataset>_<head>.yaml``, one run folder each
under the bench folder, its ``metrics.json`` marking it done), then this module scores them:

    python -m phrit.benchmarks.images dataset=freihand          # conf/image_bench.yaml
    python -m phrit.benchmarks.images dataset=dhm 'heads=[mano,phrit_low]'

For every ``<bench-dir>/<head>/checkpoints/last.ckpt`` (heads in the table's order, missing
ones skipped with a note) the task is loaded (``ImageReconTask.load_from_checkpoint``), the
test split is cropped as in training (the run's ``config.yaml``: crop side, bbox scale; the
crop is framed by the annotated 2D keypoints, as with a ground-truth box) and predicted, the
predictions are mapped back to the source camera (``x = Rᵀ x_crop``) and written in the
evaluator's format, and the official-style evaluator of :mod:`phrit.benchmarks.image_eval` scores
them:

* **FreiHAND**: ``<out>/<head>/pred.json`` (keypoints + the MANO-topology vertices: for
  ``phrit_high`` the dense mesh read at each template vertex's closest canonical point,
  :func:`phrit.nets.image_heads.template_correspondence`, so that PA-MPVPE and the F-scores
  compare vertex sets of the same size and layout) -> PA-MPJPE, PA-MPVPE, F@5, F@15.
* **DHM**: single-view, as the paper: one predictions file per camera
  (``<out>/<head>/pred_cam<name>.json``, DHM's world frame ``X = Rᵀ (x_cam - t)``, the
  head's own mesh: dense for ``phrit_high``), each scored by
  :func:`phrit.benchmarks.image_eval.evaluate_dhm` (every test frame seen by that camera; a
  camera missing some frames is skipped), and
  P_err / M_err averaged over the cameras. By default (``dhm_root=true``) every prediction is
  first translated so that its wrist is the true wrist: a single view does not fix the hand's
  distance (the crop normalises its size), and the paper's millimetre-level DHM errors are
  those of root-relative predictions; ``dhm_root=predicted`` scores the absolute ones.

Writes ``<out>/<dataset>_table.md`` (the paper's rows labelled "reported" above the measured
ones), ``<out>/<dataset>_metrics.json`` (every score of every head),
``<out>/<dataset>_samples.jsonl`` (one JSON per test sample and head) and
``<out>/<dataset>_figure.png`` (image | overlay | mesh of a few test samples, one column pair
per head).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
import yaml

from phrit.conventions import MM_PER_M
from phrit.util.atomic import write_bytes, write_json, write_text

__all__ = ["FREIHAND_REPORTED", "DHM_REPORTED", "HEADS", "main", "score_dataset"]

HEADS = {
    "freihand": ("lixel_mesh", "mano", "phrit_low", "phrit_high"),
    "dhm": ("mano", "phrit_low", "phrit_high"),
}

#: paper Tab. 3: PA-MPJPE, PA-MPVPE (mm), F@5, F@15
FREIHAND_REPORTED = [
    ("I2L-MeshNet", 7.4, 7.6, 0.681, 0.973),
    ("MANO*", 10.8, 12.4, 0.485, 0.947),
    ("NIMBLE*", None, 9.4, 0.547, 0.955),
    ("Ours-low*", 7.5, 7.8, 0.660, 0.974),
    ("Ours-high*", 7.7, 8.0, 0.654, 0.974),
]
#: paper Tab. 4: P_err, M_err (mm)
DHM_REPORTED = [("MANO", 8.51, 3.75), ("DHM", 3.45, 1.98), ("Ours", 3.14, 1.50)]


def _run_config(run: Path) -> dict:
    path = run / "config.yaml"
    if not path.is_file():
        raise FileNotFoundError(f"{run}: no config.yaml (not a phrit.cli.train run folder)")
    return yaml.safe_load(path.read_text())


def _test_set(dataset: str, root: Path, data_cfg: dict):
    from phrit.data.images import DHMImages, FreiHANDImages

    common = {"size": int(data_cfg["crop_size"]), "bbox_scale": float(data_cfg["bbox_scale"])}
    if dataset == "freihand":
        return FreiHANDImages(root, "evaluation", **common)
    return DHMImages(root, int(data_cfg.get("subject", 1)), "test", **common)


def predict(task, data, batch_size: int = 16, device: str = "cpu") -> dict:
    """Every item of ``data`` through ``task``: source-camera ``keypoints (N, 21, 3)``,
    ``template_vertices (N, T, 3)``, ``vertices`` (list of (V, 3)), the crops' ``image``,
    ``K``, crop-frame keypoints / vertices for the figures, and the items' ``index``."""
    from torch.utils.data import DataLoader

    task = task.to(device).eval()
    out = {
        k: []
        for k in (
            "keypoints",
            "template_vertices",
            "vertices",
            "crop_keypoints",
            "crop_vertices",
            "image",
            "K",
            "gt_crop_keypoints",
            "index",
            "R",
        )
    }
    with torch.no_grad():
        for batch in DataLoader(data, batch_size=batch_size, shuffle=False):
            img, K = batch["image"].to(device), batch["K"].to(device)
            _, head = task(img, K, batch["is_left"].to(device))
            R = batch["R"].double().numpy()
            kp = head.keypoints.double().cpu().numpy()
            tv = head.template_vertices.double().cpu().numpy()
            vv = head.vertices.double().cpu().numpy()
            # x_crop = R x_source (no flip at test time): x_source = Rᵀ x_crop (rows: x R)
            out["keypoints"].append(np.einsum("bij,bni->bnj", R, kp))
            out["template_vertices"].append(np.einsum("bij,bni->bnj", R, tv))
            out["vertices"] += list(np.einsum("bij,bni->bnj", R, vv))
            out["crop_keypoints"].append(kp)
            out["crop_vertices"] += list(vv)
            out["image"].append(batch["image"].numpy())
            out["K"].append(batch["K"].double().numpy())
            out["gt_crop_keypoints"].append(batch["keypoints"].double().numpy())
            out["index"].append(batch["index"].numpy())
            out["R"].append(R)
    for k in (
        "keypoints",
        "template_vertices",
        "crop_keypoints",
        "image",
        "K",
        "gt_crop_keypoints",
        "index",
        "R",
    ):
        out[k] = np.concatenate(out[k])
    return out


def _freihand_scores(root: Path, out_dir: Path, pred: dict, label: str) -> tuple[dict, list]:
    from phrit.benchmarks.image_eval import (
        evaluate_freihand,
        freihand_scores,
        write_freihand_predictions,
    )
    from phrit.formats.freihand import read_freihand

    path = write_freihand_predictions(
        out_dir / "pred.json", pred["keypoints"], pred["template_vertices"]
    )
    scores = evaluate_freihand(root, path)
    gt = read_freihand(root, "evaluation")
    rows = []
    for i in range(len(gt)):
        s = freihand_scores(
            pred["keypoints"][i : i + 1],
            gt.xyz[i : i + 1],
            pred["template_vertices"][i : i + 1],
            gt.verts[i : i + 1],
        )
        rows.append({"head": label, "sample": i, **{k: v for k, v in s.items() if k != "samples"}})
    return scores, rows


def _at_true_root(pred: dict) -> dict:
    """``pred`` translated so that each prediction's wrist is the true one (source camera)."""
    gt = np.einsum("bij,bni->bnj", pred["R"], pred["gt_crop_keypoints"])
    shift = gt[:, :1] - pred["keypoints"][:, :1]  # (N, 1, 3)
    out = dict(pred)
    out["keypoints"] = pred["keypoints"] + shift
    out["template_vertices"] = pred["template_vertices"] + shift
    out["vertices"] = [v + d for v, d in zip(pred["vertices"], shift, strict=True)]
    return out


def _dhm_scores(root: Path, out_dir: Path, pred: dict, data, label: str) -> tuple[dict, list]:
    from phrit.benchmarks.image_eval import dhm_test_frames, evaluate_dhm, write_dhm_predictions
    from phrit.benchmarks.metrics import dhm_errors
    from phrit.formats.dhm import (
        dhm_keypoints_path,
        dhm_scan_path,
        read_dhm_keypoints,
        read_dhm_scan,
    )

    cams, subject = data.cameras, data.subject
    frames_all = dhm_test_frames(root, subject)
    by_cam: dict[str, list[int]] = {}
    for n, idx in enumerate(pred["index"]):
        by_cam.setdefault(data.items[int(idx)][1], []).append(n)
    per_cam, rows, skipped = {}, [], []
    for cam, ns in sorted(by_cam.items()):
        c = cams.names.index(cam)
        R, t = cams.R[c], cams.t[c]
        frames = [data.items[int(pred["index"][n])][2] for n in ns]
        if sorted(frames) != frames_all:
            skipped.append(cam)
            continue
        joints = np.stack([(pred["keypoints"][n] - t) @ R for n in ns])
        verts = [(pred["vertices"][n] - t) @ R for n in ns]
        path = write_dhm_predictions(out_dir / f"pred_cam{cam}.json", frames, joints, verts)
        per_cam[cam] = evaluate_dhm(root, path, subject)
        for f, j, v in zip(frames, joints, verts, strict=True):
            kp, ok = read_dhm_keypoints(dhm_keypoints_path(root, subject, f)).right_openpose()
            scan = read_dhm_scan(dhm_scan_path(root, subject, f)).vertices
            e = dhm_errors(j[None], kp[None], [v], [scan], joint_valid=ok[None])
            rows.append(
                {
                    "head": label,
                    "frame": int(f),
                    "camera": cam,
                    "p_err_mm": e["p_err"] * MM_PER_M,
                    "m_err_mm": e["m_err"] * MM_PER_M,
                }
            )
    if not per_cam:
        raise ValueError(f"{root}: no camera sees every DHM test frame (cameras {sorted(by_cam)})")
    scores = {
        "p_err_mm": float(np.mean([s["p_err_mm"] for s in per_cam.values()])),
        "m_err_mm": float(np.mean([s["m_err_mm"] for s in per_cam.values()])),
        "frames": len(frames_all),
        "cameras": sorted(per_cam),
        "cameras_skipped": skipped,
        "per_camera": per_cam,
    }
    return scores, rows


def _fmt(x, digits: int) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def table(dataset: str, measured: dict, note: str) -> str:
    """The paper-style Markdown table: reported rows, then the measured ones."""
    if dataset == "freihand":
        lines = [
            "| Method | PA-MPJPE (mm) ↓ | PA-MPVPE (mm) ↓ | F@5 mm ↑ | F@15 mm ↑ |",
            "|---|---|---|---|---|",
        ]
        for name, a, b, c, d in FREIHAND_REPORTED:
            lines.append(f"| {name} (reported) | {_fmt(a, 1)} | {_fmt(b, 1)} | {c:.3f} | {d:.3f} |")
        for label, s in measured.items():
            lines.append(
                f"| {label} | {_fmt(s.get('pa_mpjpe_mm'), 2)} | {_fmt(s.get('pa_mpvpe_mm'), 2)} "
                f"| {_fmt(s.get('f_at_5mm'), 3)} | {_fmt(s.get('f_at_15mm'), 3)} |"
            )
    else:
        lines = ["| Method | P_err (mm) ↓ | M_err (mm) ↓ |", "|---|---|---|"]
        for name, a, b in DHM_REPORTED:
            lines.append(f"| {name} (reported) | {a:.2f} | {b:.2f} |")
        for label, s in measured.items():
            lines.append(f"| {label} | {s['p_err_mm']:.2f} | {s['m_err_mm']:.2f} |")
    title = "FreiHAND (paper Tab. 3)" if dataset == "freihand" else "DHM (paper Tab. 4)"
    return f"# Hand reconstruction from images: {title}\n\n" + "\n".join(lines) + f"\n\n{note}\n"


def _figure(preds: dict, faces: dict, samples: int) -> bytes:
    from phrit.reports.image_figure import comparison_png

    first = next(iter(preds.values()))
    n = min(samples, len(first["index"]))
    rows = []
    for i in range(n):
        cols = [
            {
                "label": label,
                "vertices": p["crop_vertices"][i],
                "faces": faces[label],
                "keypoints": p["crop_keypoints"][i],
            }
            for label, p in preds.items()
        ]
        rows.append(
            {
                "image": first["image"][i],
                "K": first["K"][i],
                "gt_keypoints": first["gt_crop_keypoints"][i],
                "heads": cols,
            }
        )
    return comparison_png(rows)


def score_dataset(
    dataset: str,
    bench_dir: str | Path,
    root: str | Path,
    out: str | Path,
    heads: tuple[str, ...] | None = None,
    figure_samples: int = 3,
    batch_size: int = 16,
    device: str = "cpu",
    dhm_root: str = "true",
) -> dict:
    """Score every trained head under ``bench_dir`` (module docstring); returns the metrics."""
    if dhm_root not in ("true", "predicted"):
        raise ValueError(f"dhm_root: expected 'true' or 'predicted', got {dhm_root!r}")
    from phrit.tasks.image_recon import ImageReconTask

    if dataset not in HEADS:
        raise ValueError(f"dataset: expected one of {sorted(HEADS)}, got {dataset!r}")
    bench_dir, root, out = Path(bench_dir), Path(root), Path(out)
    measured, samples, preds, faces, runs, missing = {}, [], {}, {}, {}, []
    for name in heads or HEADS[dataset]:
        run = bench_dir / name
        ckpt = run / "checkpoints" / "last.ckpt"
        if not ckpt.is_file():
            missing.append(name)
            continue
        cfg = _run_config(run)
        task = ImageReconTask.load_from_checkpoint(ckpt, map_location=device, weights_only=True)
        label = f"{task.hparams.head.get('label', name)} ({name})"
        data = _test_set(dataset, root, cfg["data"])
        pred = predict(task, data, batch_size, device)
        head_out = out / name
        head_out.mkdir(parents=True, exist_ok=True)
        if dataset == "freihand":
            scores, rows = _freihand_scores(root, head_out, pred, label)
        elif dhm_root == "true":
            scores, rows = _dhm_scores(root, head_out, _at_true_root(pred), data, label)
        else:
            scores, rows = _dhm_scores(root, head_out, pred, data, label)
        steps = int(cfg["trainer"]["max_steps"])
        runs[label] = {
            "run": str(run),
            "steps": steps,
            "backbone": cfg["task"]["backbone"],
            "crop_size": cfg["data"]["crop_size"],
        }
        measured[label], preds[label], faces[label] = scores, pred, task.faces(False)
        samples += rows
    if not measured:
        raise FileNotFoundError(f"{bench_dir}: no trained head (<head>/checkpoints/last.ckpt)")
    first = next(iter(runs.values()))
    n = next(iter(measured.values())).get("samples", next(iter(measured.values())).get("frames"))
    note = (
        f"Measured rows: this world's {dataset} test split ({n} "
        f"{'samples' if dataset == 'freihand' else 'frames, single-view, averaged over cameras'}"
        f"), ResNet-{first['backbone']['depth']} width {first['backbone']['width']}, "
        f"{first['crop_size']}² crops, {first['steps']} training steps per head "
        "(the runs are in metrics.json). The reported rows are the paper's, on the real data."
    )
    if dataset == "dhm":
        note += (
            " Predictions placed at the true wrist (P_err / M_err root-relative, as a single-view"
            " method with a ground-truth root depth)."
            if dhm_root == "true"
            else " Predictions at their own predicted root (absolute single-view depth)."
        )
    if missing:
        note += f" Not trained (skipped): {', '.join(missing)}."
    write_text(out / f"{dataset}_table.md", table(dataset, measured, note))
    write_json(out / f"{dataset}_metrics.json", {"heads": measured, "runs": runs}, indent=2)
    write_text(out / f"{dataset}_samples.jsonl", "".join(json.dumps(r) + "\n" for r in samples))
    write_bytes(out / f"{dataset}_figure.png", _figure(preds, faces, figure_samples))
    return measured


def _hydra_main():
    import hydra

    from phrit.util.config_dir import config_dir

    @hydra.main(version_base="1.3", config_path=config_dir(), config_name="image_bench")
    def main(cfg) -> None:
        from phrit.cli.errors import hydra_debug, reported_errors

        # a missing run folder or dataset, or a bad option: one line naming it, exit code 2
        with reported_errors(
            "phrit-image-bench",
            hydra_debug(),
            (FileNotFoundError, ValueError),
            other_os_errors=False,
            hint=" (HYDRA_FULL_ERROR=1 for the traceback)",
        ):
            heads = None if cfg.heads is None else tuple(str(h) for h in cfg.heads)
            score_dataset(
                str(cfg.dataset),
                cfg.bench_dir,
                cfg.root,
                cfg.out,
                heads,
                int(cfg.figure_samples),
                int(cfg.batch_size),
                str(cfg.device),
                str(cfg.dhm_root).lower(),  # dhm_root=true on a command line is a YAML bool
            )
            print((Path(cfg.out) / f"{cfg.dataset}_table.md").read_text())

    return main


def main() -> None:
    """``python -m phrit.benchmarks.images dataset=freihand|dhm [overrides]`` (Hydra,
    ``conf/image_bench.yaml``)."""
    _hydra_main()()


if __name__ == "__main__":
    main()
