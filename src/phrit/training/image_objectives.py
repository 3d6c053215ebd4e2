"""Loss terms of the image heads (:mod:`phrit.tasks.image_recon`), pure torch.

Shape letters: ``B`` images, ``K = 21`` keypoints, ``V`` predicted vertices, ``G`` ground-truth
vertices, ``M`` depth points, ``S`` crop side. Distances are in ``unit`` metres (1 cm by
default), every term a mean over valid entries. Each mesh term is *root-relative*: the
prediction minus its own wrist, the ground truth minus the true wrist, so a root-depth error
is charged once (``root``), not again by every vertex.

Terms (:func:`image_loss_terms`):

* ``lixel``: L1 between the pose stage's lixel coordinates and the ground truth's
  (:func:`phrit.nets.lixel.camera_to_lixel` at the true wrist depth), I2L's PoseNet loss.
* ``root``: |predicted - true wrist depth|.
* ``keypoints``: L1 of the head's root-relative keypoints.
* ``vertices``: FreiHAND (ground-truth vertices in the batch): per-vertex L1 of the
  MANO-topology vertices (``vertex_loss="l1"``) or the symmetric Chamfer distance between up to
  ``chamfer_points`` predicted vertices and the ground truth (``"chamfer"``, ``phrit_high``);
  DHM (a depth map): the mean distance from ``depth_points`` back-projected depth pixels of the
  hand to the nearest predicted vertex (the visible surface only; DHM's own supervision is
  depth too).
* ``gamma`` / ``betas``: mean squares of the shape-code offset and of MANO's betas.
"""

from __future__ import annotations

import torch
from torch import Tensor

from phrit.nets.lixel import camera_to_lixel

__all__ = ["chamfer", "depth_points", "image_loss_terms", "masked_l1", "nearest_distance"]


def masked_l1(pred: Tensor, target: Tensor, valid: Tensor | None = None) -> Tensor:
    """Mean over valid points of the L1 norm over the last axis: ``(B, N, c)``, ``(B, N)``."""
    err = (pred - target).abs().sum(-1)
    if valid is None:
        return err.mean()
    w = valid.to(err.dtype)
    return (err * w).sum() / w.sum().clamp_min(1.0)


def nearest_distance(src: Tensor, dst: Tensor, src_valid: Tensor | None = None) -> Tensor:
    """Mean over (valid) ``src (B, N, 3)`` points of the distance to the nearest ``dst (B, M,
    3)`` point."""
    d = torch.cdist(src, dst).min(-1).values  # (B, N)
    if src_valid is None:
        return d.mean()
    w = src_valid.to(d.dtype)
    return (d * w).sum() / w.sum().clamp_min(1.0)


def chamfer(a: Tensor, b: Tensor) -> Tensor:
    """Symmetric Chamfer distance (mean of the two mean nearest distances), ``(B, N, 3)``,
    ``(B, M, 3)``."""
    d = torch.cdist(a, b)
    return 0.5 * (d.min(-1).values.mean() + d.min(-2).values.mean())


def depth_points(
    depth: Tensor, mask: Tensor | None, K: Tensor, count: int, generator=None
) -> tuple[Tensor, Tensor]:
    """Up to ``count`` random hand pixels of ``depth (B, 1, S, S)`` (metres, 0 = none; also
    ``mask (B, 1, S, S)`` > 0.5 when given) back-projected by ``K (B, 3, 3)`` (pixel centres
    at integers): ``points (B, count, 3)``, ``valid (B, count)`` (False where an image has
    fewer hand pixels; drawn with replacement otherwise)."""
    bsz, _, h, w = depth.shape
    ok = depth[:, 0] > 0
    if mask is not None:
        ok = ok & (mask[:, 0] > 0.5)
    flat = ok.reshape(bsz, -1).to(depth.dtype)
    has = flat.sum(1) > 0
    probs = torch.where(has[:, None], flat, torch.ones_like(flat))
    idx = torch.multinomial(probs, count, replacement=True, generator=generator)  # (B, count)
    v, u = (idx // w).to(depth.dtype), (idx % w).to(depth.dtype)
    z = depth.reshape(bsz, -1).gather(1, idx)
    x = (u - K[:, None, 0, 2]) * z / K[:, None, 0, 0]
    y = (v - K[:, None, 1, 2]) * z / K[:, None, 1, 1]
    valid = has[:, None] & (z > 0)
    return torch.stack([x, y, z], -1), valid


def image_loss_terms(
    batch: dict,
    pose,
    head,
    size: int,
    depth_range: float,
    vertex_loss: str = "l1",
    chamfer_points: int = 2048,
    num_depth_points: int = 1024,
    unit: float = 0.01,
    generator=None,
) -> dict[str, Tensor]:
    """The terms of the module docstring; ``pose`` a :class:`~phrit.nets.image_heads.PoseOutput`,
    ``head`` a :class:`~phrit.nets.image_heads.HeadOutput` of ``batch``."""
    if vertex_loss not in ("l1", "chamfer"):
        raise ValueError(f"head.vertex_loss: expected 'l1' or 'chamfer', got {vertex_loss!r}")
    K, gt = batch["K"], batch["keypoints"]
    valid = batch.get("keypoint_valid")
    z_true = gt[:, 0, 2]
    target = camera_to_lixel(gt, K, size, z_true, depth_range)
    terms = {
        "lixel": masked_l1(pose.lixel.position, target, valid),
        "root": (pose.z_root - z_true).abs().mean() / unit,
    }
    pred_root = head.keypoints[:, :1]
    rel_kp = (head.keypoints - pred_root) / unit
    terms["keypoints"] = masked_l1(rel_kp, (gt - gt[:, :1]) / unit, valid)
    if "vertices" in batch:
        gv = (batch["vertices"] - gt[:, :1]) / unit
        if vertex_loss == "l1":
            terms["vertices"] = masked_l1((head.template_vertices - pred_root) / unit, gv)
        else:
            pv = head.vertices
            if pv.shape[1] > chamfer_points:
                pick = torch.randperm(pv.shape[1], generator=generator)[:chamfer_points]
                pv = pv[:, pick.to(pv.device)]
            terms["vertices"] = chamfer((pv - pred_root) / unit, gv)
    elif "depth" in batch:
        pts, ok = depth_points(
            batch["depth"], batch.get("mask"), K, num_depth_points, generator=generator
        )
        terms["vertices"] = nearest_distance(
            (pts - gt[:, :1]) / unit, (head.vertices - pred_root) / unit, ok
        )
    if "gamma_offset" in head.extras:
        terms["gamma"] = head.extras["gamma_offset"].square().mean()
    if "betas" in head.extras:
        terms["betas"] = head.extras["betas"].square().mean()
    return terms
