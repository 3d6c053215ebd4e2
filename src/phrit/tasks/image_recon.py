"""Hand reconstruction from images (paper §4.3): one thin LightningModule for every head.

``task=image_recon`` with ``data=images`` (``data.dataset=freihand|dhm``), the backbone and
the head as Hydra groups (``backbone=resnet18|resnet34|resnet50`` with ``task.backbone.width``,
``head=mano|phrit_low|phrit_high|lixel_mesh``; ``conf/exp/freihand_<head>.yaml``,
``dhm_<head>.yaml``). The networks are :mod:`phrit.nets.resnet`, :mod:`phrit.nets.lixel` and
:mod:`phrit.nets.image_heads`; the loss terms :mod:`phrit.training.image_objectives`. A head config
names its builder (``builder:``, one of the functions below, called with a
:class:`HeadContext` and the config's ``args``), its loss on the vertices (``vertex_loss``) and
its row label in the tables. The builder's name and arguments are checked against the
allow-list of :mod:`phrit.layer.registry` before anything is built (a checkpoint's saved ``head``
carries data, never code).

The PHRIT layer comes from a trained PHRIT checkpoint, frozen: the PHRIT heads need
``task.phrit_checkpoint=<run>/checkpoints/last.ckpt`` (``make bench-freihand`` /
``bench-dhm`` pass ``PHRIT_CKPT``); without one they stop with an error that says so. The path
is what the task's saved hyper-parameters hold, so ``ImageReconTask.load_from_checkpoint``
rebuilds the same layer (the checkpoint must still exist there, or be given as
``phrit_checkpoint=``).

Logged: ``train/<term>`` and ``train/loss``; ``val/<term>``, ``val/loss``,
``val/mpjpe_rel_mm`` (root-relative keypoints), ``val/pa_mpjpe_mm``, ``val/mpvpe_rel_mm`` /
``val/pa_mpvpe_mm`` (MANO-topology vertices, FreiHAND), ``val/degenerate`` (the fraction of
PHRIT skeletons replaced by the template's); ``test/*`` likewise. Keypoint overlays and
rendered predictions: :class:`phrit.training.callbacks.ImageValidation`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import lightning as L
import numpy as np
import torch

from phrit.benchmarks.metrics import procrustes_align
from phrit.layer.registry import head_builder
from phrit.nets.image_heads import (
    LixelMeshHead,
    ManoHead,
    PhritHead,
    PoseStage,
    template_correspondence,
)
from phrit.nets.resnet import ResNet
from phrit.tasks import adam_with_milestones
from phrit.training.image_objectives import image_loss_terms

__all__ = [
    "HeadContext",
    "ImageReconTask",
    "lixel_mesh_head",
    "mano_head",
    "phrit_head",
]


@dataclass
class HeadContext:
    """What a head builder gets: backbone channels, the MANO-format layer, the resolved
    PHRIT checkpoint (None for heads without the PHRIT layer), the pose stage's config."""

    in_channels: int
    mano_layer: object
    phrit_checkpoint: Path | None
    pose: dict
    phrit_resolution: int = 128


def mano_head(ctx: HeadContext, hidden: int = 256, num_betas: int = 10) -> ManoHead:
    """``head=mano``."""
    return ManoHead(ctx.mano_layer, ctx.in_channels, hidden, num_betas)


def phrit_head(ctx: HeadContext, hidden: int = 256, mesh: str = "template") -> PhritHead:
    """``head=phrit_low`` (``mesh: template``) / ``phrit_high`` (``mesh: canonical``, marching
    cubes at the task's ``phrit_resolution``, with the template correspondence)."""
    from phrit.layer.model import HandModel

    if mesh not in ("template", "canonical"):
        raise ValueError(f"head.args.mesh: expected 'template' or 'canonical', got {mesh!r}")
    if ctx.phrit_checkpoint is None:
        raise ValueError("head=phrit_*: the PHRIT layer needs task.phrit_checkpoint")
    layer = HandModel.from_checkpoint(ctx.phrit_checkpoint, resolution=int(ctx.phrit_resolution))
    net = layer.network
    tv = net.template_vertices.detach().cpu().numpy()
    if mesh == "template":
        tf = net.template_faces.detach().cpu().numpy()
        return PhritHead(HandModel(net, tv, tf, node_resolution=None), ctx.in_channels, hidden)
    cv = layer.canonical_vertices.detach().cpu().numpy()
    cf = layer.canonical_faces.detach().cpu().numpy()
    corr = template_correspondence(tv, cv, cf)
    return PhritHead(layer, ctx.in_channels, hidden, correspondence=corr)


def lixel_mesh_head(ctx: HeadContext, deconv=None) -> LixelMeshHead:
    """``head=lixel_mesh`` (upsampling like the pose stage's unless ``deconv`` is given)."""
    p = ctx.pose
    layers = tuple(deconv or p["deconv"])
    return LixelMeshHead(ctx.mano_layer, ctx.in_channels, layers, p["depth_bins"], p["depth_range"])


class ImageReconTask(L.LightningModule):
    """Backbone + pose stage + head, trained on the image datamodule (module docstring).

    Args:
        backbone: :class:`phrit.nets.resnet.ResNet` keyword arguments (``depth``, ``width``).
        head: ``builder`` (one of :data:`phrit.layer.registry.IMAGE_HEAD_BUILDERS`), ``args`` (its
            keyword arguments), ``vertex_loss`` (l1 | chamfer), ``label``.
        mano_model: the MANO-format model file (topology, ``J_regressor``, the MANO head's
            layer).
        phrit_checkpoint: a PHRIT training checkpoint (the PHRIT heads need one; others
            none).
        phrit_resolution: marching cubes of the PHRIT layer's canonical mesh (``phrit_high``).
        crop_size: the datamodule's crop side S.
        pose: :class:`~phrit.nets.image_heads.PoseStage` keyword arguments.
        weights: loss weights (:mod:`phrit.training.image_objectives`).
        losses: ``unit`` (metres), ``chamfer_points``, ``depth_points``.
        optimizer: ``lr``, ``milestones``, ``gamma`` (:func:`phrit.tasks.adam_with_milestones`).
    """

    def __init__(
        self,
        backbone: dict,
        head: dict,
        mano_model: str,
        phrit_checkpoint: str | None = None,
        phrit_resolution: int = 128,
        crop_size: int = 128,
        pose: dict | None = None,
        weights: dict | None = None,
        losses: dict | None = None,
        optimizer: dict | None = None,
    ) -> None:
        super().__init__()
        from phrit.mano import ManoLayer

        builder, head_args = head_builder(head)
        ckpt = None
        if builder is phrit_head:
            if not phrit_checkpoint:
                raise FileNotFoundError(
                    "task.phrit_checkpoint: a PHRIT head needs a trained PHRIT checkpoint: "
                    "pass task.phrit_checkpoint=<run>/checkpoints/last.ckpt "
                    "(make bench-freihand / bench-dhm: PHRIT_CKPT=<run>/checkpoints/last.ckpt)"
                )
            ckpt = Path(phrit_checkpoint)
            if not ckpt.is_file():
                raise FileNotFoundError(f"task.phrit_checkpoint: not found: {ckpt}")
        self.save_hyperparameters()
        self.hparams["phrit_checkpoint"] = None if ckpt is None else str(ckpt)
        pose = dict(pose or {})
        self.backbone = ResNet(**backbone)
        self.pose = PoseStage(self.backbone.out_channels, **pose)
        self.pose_cfg = {
            "deconv": tuple(pose.get("deconv", (256, 256, 256))),
            "depth_bins": self.pose.lixel.depth_bins,
            "depth_range": self.pose.depth_range,
        }
        mano = ManoLayer(mano_model)
        ctx = HeadContext(
            self.backbone.out_channels, mano, ckpt, self.pose_cfg, int(phrit_resolution)
        )
        self.head = builder(ctx, **head_args)
        self.uses_features = isinstance(self.head, LixelMeshHead)
        self.crop_size = int(crop_size)
        self.weights = dict(weights or {})
        self.losses = {"unit": 0.01, "chamfer_points": 2048, "depth_points": 1024}
        self.losses.update(losses or {})
        self.optimizer_cfg = optimizer or {"lr": 1e-3, "milestones": [0.5, 0.75], "gamma": 0.5}

    # -- the model ---------------------------------------------------------------------------
    def forward(self, image, K, is_left):
        """``image (B, 3, S, S)``, ``K (B, 3, 3)``, ``is_left (B,)`` -> (PoseOutput,
        HeadOutput), crop-camera frame."""
        feats = self.backbone(image)
        pose = self.pose(feats, K, self.crop_size)
        is_left = torch.as_tensor(is_left, dtype=torch.bool, device=image.device)
        if self.uses_features:
            out = self.head(feats, pose, K, self.crop_size, is_left)
        else:
            out = self.head(pose, K, self.crop_size, is_left)
        return pose, out

    def faces(self, is_left: bool = False) -> np.ndarray:
        """(F, 3) faces of :attr:`HeadOutput.vertices`."""
        return self.head.faces(bool(is_left)).detach().cpu().numpy()

    def template_faces(self, is_left: bool = False) -> np.ndarray:
        """(F_T, 3) faces of the MANO-format topology (:attr:`HeadOutput.template_vertices`)."""
        if isinstance(self.head, PhritHead):
            f = self.head.layer.network.template_faces.detach().cpu().numpy()
        else:
            f = self.faces(False)
        return f[:, [0, 2, 1]] if is_left else f

    def _terms(self, batch, pose, out) -> dict:
        return image_loss_terms(
            batch,
            pose,
            out,
            self.crop_size,
            self.pose.depth_range,
            vertex_loss=self.hparams.head.get("vertex_loss", "l1"),
            chamfer_points=int(self.losses["chamfer_points"]),
            num_depth_points=int(self.losses["depth_points"]),
            unit=float(self.losses["unit"]),
        )

    def _loss(self, terms: dict) -> torch.Tensor:
        return sum(float(self.weights.get(k, 1.0)) * v for k, v in terms.items())

    def configure_optimizers(self):
        params = [p for p in self.parameters() if p.requires_grad]
        return adam_with_milestones(
            params, self.optimizer_cfg, self.trainer.estimated_stepping_batches
        )

    def training_step(self, batch, batch_idx):
        pose, out = self(batch["image"], batch["K"], batch["is_left"])
        terms = self._terms(batch, pose, out)
        loss = self._loss(terms)
        bsz = batch["image"].shape[0]
        for k, v in terms.items():
            self.log(f"train/{k}", v, on_step=True, on_epoch=False, batch_size=bsz)
        self.log("train/loss", loss, on_step=True, on_epoch=False, prog_bar=True, batch_size=bsz)
        return loss

    # -- validation / test ---------------------------------------------------------------------
    def _evaluate(self, prefix: str, batch) -> dict:
        with torch.no_grad():
            pose, out = self(batch["image"], batch["K"], batch["is_left"])
            terms = self._terms(batch, pose, out)
        bsz = batch["image"].shape[0]
        log = {f"{prefix}/{k}": v for k, v in terms.items()}
        log[f"{prefix}/loss"] = self._loss(terms)
        log.update({f"{prefix}/{k}": v for k, v in sample_errors(batch, out).items()})
        if "degenerate" in out.extras:
            log[f"{prefix}/degenerate"] = out.extras["degenerate"].float().mean()
        for k, v in log.items():
            self.log(k, v, on_step=False, on_epoch=True, batch_size=bsz)
        return {
            "image": batch["image"],
            "K": batch["K"],
            "is_left": batch["is_left"],
            "gt_keypoints": batch["keypoints"],
            "pred_keypoints": out.keypoints,
            "pred_vertices": out.vertices,
            "faces": self.faces(False),
            "label": self.hparams.head.get("label", "prediction"),
        }

    def validation_step(self, batch, batch_idx):
        return self._evaluate("val", batch)

    def test_step(self, batch, batch_idx):
        self._evaluate("test", batch)


def sample_errors(batch: dict, out) -> dict:
    """Root-relative and Procrustes-aligned keypoint / MANO-topology vertex errors (mm) of a
    batch (plain numbers)."""
    gt = batch["keypoints"].detach().cpu().double().numpy()
    kp = out.keypoints.detach().cpu().double().numpy()
    rel = np.linalg.norm((kp - kp[:, :1]) - (gt - gt[:, :1]), axis=-1).mean()
    res = {
        "mpjpe_rel_mm": float(rel) * 1000,
        "pa_mpjpe_mm": float(np.linalg.norm(procrustes_align(kp, gt) - gt, axis=-1).mean()) * 1000,
    }
    if "vertices" in batch:
        gv = batch["vertices"].detach().cpu().double().numpy()
        tv = out.template_vertices.detach().cpu().double().numpy()
        res["mpvpe_rel_mm"] = (
            float(np.linalg.norm((tv - kp[:, :1]) - (gv - gt[:, :1]), axis=-1).mean()) * 1000
        )
        res["pa_mpvpe_mm"] = (
            float(np.linalg.norm(procrustes_align(tv, gv) - gv, axis=-1).mean()) * 1000
        )
    return res
