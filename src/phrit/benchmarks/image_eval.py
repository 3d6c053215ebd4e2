"""Evaluators of the two image benchmarks (paper Tab. 3 FreiHAND, Tab. 4 DeepHandMesh), each
scoring a predictions file, so that any method, ours or external, is scored by the same code.

Shape letters: ``N`` samples, ``K = 21`` keypoints, ``V`` predicted vertices, ``S`` scan points.

**FreiHAND** (:func:`evaluate_freihand`). The predictions file is the official one of the
FreiHAND Codalab challenge: ``pred.json`` = ``[xyz, verts]``, N x (21, 3) and N x (V, 3) in
the camera frame, metres, in the order of ``evaluation_xyz.json``. Per sample, as the official
``eval.py``: the keypoints and, separately, the vertices are aligned to the ground truth by a
similarity (:func:`phrit.benchmarks.metrics.procrustes_align`, ``align_w_scale``); reported (mm)
``mpjpe`` / ``pa_mpjpe`` (unaligned / aligned keypoint error), ``mpvpe`` / ``pa_mpvpe`` (idem,
vertices; only when V matches the ground truth's vertex count, i.e. the same topology),
``f_at_5mm`` / ``f_at_15mm`` on the aligned vertices (``*_unaligned`` too), and the official
``auc_pa_xyz`` / ``auc_pa_mesh``: the area under the PCK curve of the aligned errors over 100
thresholds in [0, 50] mm, normalised to 1. Deviations from ``eval.py``, both deliberate:
the Procrustes excludes reflections (scipy's ``orthogonal_procrustes`` in ``eval.py`` allows
them; a mirrored prediction should not score as exact), and a prediction with another vertex
count gets its F-scores after the keypoints' similarity instead of an error. An empty
``verts`` list scores the keypoints only.

**DeepHandMesh** (:func:`evaluate_dhm`). Predictions file: JSON ``{"frames": [f...],
"joints": N x (21, 3), "vertices": N x (V_n, 3)}`` in DHM's world frame, metres, OpenPose
order, one prediction per test frame (a method that sees several views of a frame fuses
them itself). The test frames are those with images under ``images/subject_S/test``; every
one must be predicted (the error names the missing ones). Ground truth: the frame's right-hand
keypoints (``.pts``) and its 3D reconstruction (``3D_scans_decimated``).
``p_err_mm`` = mean joint distance (no alignment), ``m_err_mm`` = mean over frames of the mean
distance from each scan vertex to the closest predicted vertex
(:func:`phrit.benchmarks.metrics.dhm_errors`; ``--mesh-error-to surface`` with ``faces`` in the file
gives the point-to-surface variant).

Command line: ``python -m phrit.benchmarks.image_eval freihand --root data/world/freihand --pred
pred.json [--out metrics.json]`` (``dhm --root data/world/dhm ...``).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np

from phrit.benchmarks.metrics import dhm_errors, f_score_batch, mpjpe, mpvpe, procrustes_align
from phrit.conventions import MM_PER_M, NUM_KEYPOINTS
from phrit.formats._checks import json_array, load_json
from phrit.formats.dhm import (
    dhm_keypoints_path,
    dhm_scan_path,
    read_dhm_keypoints,
    read_dhm_scan,
)
from phrit.formats.freihand import read_freihand
from phrit.util.atomic import write_json

__all__ = [
    "auc_pck",
    "dhm_test_frames",
    "evaluate_dhm",
    "evaluate_freihand",
    "freihand_scores",
    "write_dhm_predictions",
    "write_freihand_predictions",
]

F_THRESHOLDS_MM = (5.0, 15.0)
AUC_MAX_MM = 50.0
AUC_STEPS = 100


def auc_pck(
    errors: np.ndarray, max_error: float = AUC_MAX_MM / MM_PER_M, steps: int = AUC_STEPS
) -> float:
    """Area under the PCK curve of (any shape) errors over ``steps`` thresholds in
    [0, max_error], normalised to 1 (FreiHAND's ``EvalUtil.get_measures``)."""
    th = np.linspace(0.0, max_error, steps)
    pck = (np.asarray(errors).reshape(-1)[None] <= th[:, None]).mean(1)
    return float(np.trapezoid(pck, th) / max_error)


def freihand_scores(xyz_pred, xyz_gt, verts_pred=None, verts_gt=None) -> dict:
    """The FreiHAND scores (module docstring) of (N, 21, 3) keypoints and (N, V, 3) vertices."""
    out = {"samples": int(np.shape(xyz_gt)[0])}
    aligned = procrustes_align(xyz_pred, xyz_gt)
    out["mpjpe_mm"] = mpjpe(xyz_pred, xyz_gt) * MM_PER_M
    out["pa_mpjpe_mm"] = mpjpe(aligned, xyz_gt) * MM_PER_M
    out["auc_pa_xyz"] = auc_pck(np.linalg.norm(aligned - np.asarray(xyz_gt), axis=2))
    if verts_pred is None or verts_gt is None:
        return out
    vp, vg = np.asarray(verts_pred, np.float64), np.asarray(verts_gt, np.float64)
    th = np.asarray(F_THRESHOLDS_MM) / MM_PER_M
    if vp.shape == vg.shape:
        va = procrustes_align(vp, vg)
        out["mpvpe_mm"] = mpvpe(vp, vg) * MM_PER_M
        out["pa_mpvpe_mm"] = mpvpe(va, vg) * MM_PER_M
        out["auc_pa_mesh"] = auc_pck(np.linalg.norm(va - vg, axis=2))
    else:  # another topology: the keypoints' similarity moves the vertices
        _, (s, r, t) = procrustes_align(xyz_pred, xyz_gt, return_transform=True)
        va = s[:, None, None] * np.einsum("bij,bvj->bvi", r, vp) + t[:, None]
    f_al = f_score_batch(va, vg, th).mean(0)
    f_raw = f_score_batch(vp, vg, th).mean(0)
    for x, fa, fr in zip(F_THRESHOLDS_MM, f_al, f_raw, strict=True):
        out[f"f_at_{x:g}mm"] = float(fa)
        out[f"f_at_{x:g}mm_unaligned"] = float(fr)
    return out


def write_freihand_predictions(path: str | os.PathLike, xyz, verts=None) -> Path:
    """Write ``pred.json`` = ``[xyz, verts]`` (N x (21, 3), N x (V, 3); metres), atomically."""
    xyz = np.asarray(xyz, np.float64)
    verts = [] if verts is None else np.asarray(verts, np.float64).tolist()
    return write_json(path, [xyz.tolist(), verts])


def _read_freihand_predictions(path: Path, n: int) -> tuple[np.ndarray, np.ndarray | None]:
    pred = load_json(path, "FreiHAND predictions file")
    if not (isinstance(pred, list) and len(pred) == 2):
        got = f"a list of {len(pred)}" if isinstance(pred, list) else type(pred).__name__
        raise ValueError(f"{path}: expected [xyz, verts] (FreiHAND's pred.json), got {got}")
    xyz = json_array(pred[0], f"{path}: xyz", (None, NUM_KEYPOINTS, 3))
    if len(xyz) != n:
        raise ValueError(f"{path}: {len(xyz)} keypoint predictions for {n} samples")
    if not pred[1]:
        return xyz, None
    verts = json_array(pred[1], f"{path}: verts", (n, None, 3))
    return xyz, verts


def evaluate_freihand(
    root: str | os.PathLike, pred_path: str | os.PathLike, split: str = "evaluation"
) -> dict:
    """Score ``pred_path`` against a FreiHAND-layout split (module docstring)."""
    gt = read_freihand(root, split)
    if gt.xyz is None:
        raise FileNotFoundError(f"{root}: {split}_xyz.json (the ground truth) not found")
    xyz, verts = _read_freihand_predictions(Path(pred_path), len(gt))
    return freihand_scores(xyz, gt.xyz, verts, gt.verts if verts is not None else None)


def dhm_test_frames(root: str | os.PathLike, subject: int = 1, split: str = "test") -> list[int]:
    """The frames with images under ``images/subject_S/<split>``, sorted."""
    folder = Path(root) / "images" / f"subject_{subject}" / split
    frames = {int(p.stem[len("image") :]) for p in folder.glob("*/cam*/image*.jpg")}
    if not frames:
        raise FileNotFoundError(f"DHM {split}: no images under {folder}/*/cam*/")
    return sorted(frames)


def write_dhm_predictions(path: str | os.PathLike, frames, joints, vertices, faces=None) -> Path:
    """Write a DHM predictions file: frames (N,), joints N x (21, 3), vertices N x (V_n, 3)."""
    obj = {
        "frames": [int(f) for f in frames],
        "joints": np.asarray(joints, np.float64).tolist(),
        "vertices": [np.asarray(v, np.float64).tolist() for v in vertices],
    }
    if faces is not None:
        obj["faces"] = np.asarray(faces, np.int64).tolist()
    return write_json(path, obj)


def evaluate_dhm(
    root: str | os.PathLike,
    pred_path: str | os.PathLike,
    subject: int = 1,
    split: str = "test",
    mesh_error_to: str = "vertex",
) -> dict:
    """Score ``pred_path`` against a DHM-layout split (module docstring)."""
    path = Path(pred_path)
    pred = load_json(path, "DHM predictions file")
    if not isinstance(pred, dict) or not {"frames", "joints", "vertices"} <= set(pred):
        raise ValueError(f"{path}: expected an object with frames, joints and vertices")
    frames = json_array(pred["frames"], f"{path}: frames", (None,), kind="int").tolist()
    n = len(frames)
    joints = json_array(pred["joints"], f"{path}: joints", (n, NUM_KEYPOINTS, 3))
    if not isinstance(pred["vertices"], list) or len(pred["vertices"]) != n:
        raise ValueError(f"{path}: vertices: expected {n} entries, one per frame")
    verts = [
        json_array(v, f"{path}: vertices[{i}]", (None, 3)) for i, v in enumerate(pred["vertices"])
    ]
    if len(set(frames)) != n:
        raise ValueError(f"{path}: frames listed twice")
    want = dhm_test_frames(root, subject, split)
    missing = sorted(set(want) - set(frames))
    if missing:
        raise ValueError(
            f"{path}: no prediction for {split} frames {missing[:10]}"
            f"{' ...' if len(missing) > 10 else ''}"
        )
    order = [frames.index(f) for f in want]
    gt_joints, valid, scans = [], [], []
    for f in want:
        kp, ok = read_dhm_keypoints(dhm_keypoints_path(root, subject, f)).right_openpose()
        gt_joints.append(kp)
        valid.append(ok)
        scans.append(read_dhm_scan(dhm_scan_path(root, subject, f)).vertices)
    faces = None
    if mesh_error_to == "surface":
        if "faces" not in pred:
            raise ValueError(f"{path}: mesh_error_to='surface' needs the predictions' faces")
        faces = json_array(pred["faces"], f"{path}: faces", (None, 3), kind="int")
    err = dhm_errors(
        joints[order],
        np.stack(gt_joints),
        [verts[i] for i in order],
        scans,
        joint_valid=np.stack(valid),
        mesh_error_to=mesh_error_to,
        pred_faces=faces,
    )
    return {
        "frames": len(want),
        "p_err_mm": err["p_err"] * MM_PER_M,
        "m_err_mm": err["m_err"] * MM_PER_M,
    }


def main(argv: list[str] | None = None) -> None:
    from phrit.cli.errors import reported_errors

    ap = argparse.ArgumentParser(prog="phrit-image-eval", description=__doc__.split("\n")[0])
    ap.add_argument("benchmark", choices=("freihand", "dhm"))
    ap.add_argument("--root", required=True, help="the dataset folder (FreiHAND or DHM layout)")
    ap.add_argument("--pred", required=True, help="the predictions file")
    ap.add_argument("--split", default=None, help="evaluation (FreiHAND) / test (DHM)")
    ap.add_argument("--subject", type=int, default=1, help="DHM subject")
    ap.add_argument("--mesh-error-to", default="vertex", choices=("vertex", "surface"))
    ap.add_argument("--out", default=None, help="also write the scores to this JSON file")
    ap.add_argument("--debug", action="store_true", help="full tracebacks")
    args = ap.parse_args(argv)
    with reported_errors("phrit-image-eval", debug=args.debug):
        if args.benchmark == "freihand":
            scores = evaluate_freihand(args.root, args.pred, args.split or "evaluation")
        else:
            scores = evaluate_dhm(
                args.root, args.pred, args.subject, args.split or "test", args.mesh_error_to
            )
        print(json.dumps(scores, indent=2))
        if args.out:
            write_json(args.out, scores, indent=2)


if __name__ == "__main__":
    main()
