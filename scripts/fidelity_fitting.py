"""Test-time γ fitting variants on a trained checkpoint (README, "PHRIT's fidelity").

Usage: ``python scripts/fidelity_fitting.py --checkpoint outputs/train/<run>/checkpoints/last.ckpt
[--variants default,regu_train,...] [--train-scans 16] [--test] [--out FILE]``.

The network is frozen; only :func:`phrit.fitting.shape_code.fit_shape_codes`'s settings vary.
Selection protocol: each variant fits γ from the mean code to *training* scans (their subjects'
trained codes are ignored), as if they were unseen; the row "own γ" reconstructs the same scans with
their trained codes, the floor that fitting can reach. Only with ``--test`` are the test scans
(unseen subjects) fitted too, in separate columns; choose settings on the training columns.
Canonical mesh at the checkpoint's evaluation resolution (cached beside the checkpoint).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch
import yaml

from phrit.benchmarks.metrics import pointcloud_metrics
from phrit.data.scans import ScanDataModule
from phrit.fitting.shape_code import fit_shape_codes
from phrit.layer.model import HandModel
from phrit.reports.markdown import markdown_table
from phrit.util.atomic import write_text

DEFAULT = dict(steps=200, lr=1e-2, regu_weight=1e-3, cap=128)
VARIANTS = {
    "default": ("the task's setting: 200 steps, lr 1e-2, w_r 1e-3, cap 128", {}),
    "mean_code": ("no fitting: the mean trained code", dict(steps=0)),
    "regu_1e-5": (
        "w_r 1e-5 (training's ratio of E_regu to E_SDF: 1e-4 : 1 per 0.1 m)",
        dict(regu_weight=1e-5),
    ),
    "regu_1e-2": ("w_r 1e-2", dict(regu_weight=1e-2)),
    "trim": ("w_r 1e-3, the 10 % largest |f| of each scan left out", dict(trim=0.1)),
}
KEYS = ("v2s_recon_to_scan_mm", "v2s_scan_to_recon_mm")


def _batches(ds, indices, size=8):
    from phrit.data.scans import collate_samples

    for i in range(0, len(indices), size):
        yield collate_samples([ds[j] for j in indices[i : i + size]])


def score(layer, ds, indices, settings: dict | None) -> dict:
    """Mean V2S (mm) over ``ds[indices]``: γ fitted with ``settings``, or the trained γ."""
    rows = []
    faces = layer.faces().cpu().numpy()
    for batch in _batches(ds, indices):
        if settings is None:
            gamma = layer.network.shape_codes(batch["identity"]).detach()
        else:
            gamma, _ = fit_shape_codes(
                layer.network,
                batch["keypoints"],
                batch["surface_points"],
                batch["surface_parts"],
                **{**DEFAULT, **settings},
            )
        with torch.no_grad():
            verts = layer(batch["keypoints"], gamma).vertices.cpu().numpy()
        for b in range(verts.shape[0]):
            m = pointcloud_metrics(
                verts[b], faces, batch["scan_vertices"][b], batch["scan_faces"][b]
            )
            rows.append([m[k] for k in KEYS])
    return dict(zip(KEYS, np.mean(rows, 0), strict=True))


def main(argv=None) -> str:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--train-scans", type=int, default=16)
    ap.add_argument("--test", action="store_true", help="also fit the test scans (report only)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    ckpt = Path(args.checkpoint)
    cfg = yaml.safe_load((ckpt.parent.parent / "config.yaml").read_text())
    data = {k: v for k, v in cfg["data"].items() if k != "_target_"}
    data["test_splits"] = ["train", "test"]
    dm = ScanDataModule(**data)
    dm.setup("test")
    res = cfg["task"]["evaluation"]["resolution"]
    layer = HandModel.from_checkpoint(ckpt, resolution=res)
    train_ds, test_ds = dm.test_sets["train"], dm.test_sets["test"]
    step = max(1, len(train_ds) // args.train_scans)
    train_idx = list(range(0, len(train_ds), step))[: args.train_scans]
    test_idx = list(range(len(test_ds)))
    head = ["variant", "settings", "train V2S r→s", "train V2S s→r"]
    if args.test:
        head += ["test V2S r→s", "test V2S s→r"]
    rows = []
    runs = [("own γ", "the trained codes (no fitting)", None)]
    runs += [(v, *VARIANTS[v]) for v in args.variants.split(",")]
    for name, text, settings in runs:
        t0 = time.perf_counter()
        tr = score(layer, train_ds, train_idx, settings)
        row = [name, text, f"{tr[KEYS[0]]:.3f}", f"{tr[KEYS[1]]:.3f}"]
        if args.test:
            te = score(layer, test_ds, test_idx, settings)
            row += [f"{te[KEYS[0]]:.3f}", f"{te[KEYS[1]]:.3f}"]
        rows.append(row)
        print(" | ".join(row), f"({time.perf_counter() - t0:.0f} s)", flush=True)
    text = markdown_table(head, rows) + (
        f"\n{len(train_idx)} training scans (γ fitted from the mean code as if unseen, except "
        f"'own γ'), {len(test_idx) if args.test else 0} test scans; mm; checkpoint {ckpt}.\n"
    )
    if args.out:
        write_text(Path(args.out), text)
    print(text)
    return text


if __name__ == "__main__":
    main()
