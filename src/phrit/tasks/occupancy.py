"""Training the NASA / HALO occupancy baselines on the scans (a thin LightningModule).

The network and the loss are :mod:`phrit.baselines.occupancy`; the data
:class:`phrit.data.occupancy.OccupancyDataModule`. Logged: ``train/{occupancy,part,loss}``,
``val/{occupancy,part,loss}`` and ``val/iou_points`` (IoU of the max-blended prediction
against the labels over the validation scans' fixed points), and the learning rate. A
checkpoint loads with Lightning's ``OccupancyTask.load_from_checkpoint`` (the network is built
from the hyper-parameters alone, none of which names code);
:meth:`PartOccupancyNetwork.from_checkpoint` builds the network from the same
hyper-parameters and state dict without Lightning, and the skeleton-driven benchmark
(:mod:`phrit.tasks.skeleton_recon`) turns it into meshes.
"""

from __future__ import annotations

import lightning as L
import torch

from phrit.baselines.occupancy import PartOccupancyNetwork, occupancy_loss
from phrit.tasks import adam_with_milestones


class OccupancyTask(L.LightningModule):
    """Args:
    network: keyword arguments of :class:`PartOccupancyNetwork` (frames, shape code, sizes).
    loss: ``part_weight`` of the part-wise term.
    optimizer: ``lr``, ``milestones`` (fractions of the total steps), ``gamma``.
    """

    def __init__(self, network: dict, loss: dict, optimizer: dict) -> None:
        super().__init__()
        self.save_hyperparameters()
        self.network = PartOccupancyNetwork(**network)
        self._val_counts = torch.zeros(2)

    def configure_optimizers(self):
        return adam_with_milestones(
            self.network.parameters(),
            self.hparams.optimizer,
            self.trainer.estimated_stepping_batches,
        )

    def _step(self, batch) -> tuple[dict, torch.Tensor]:
        drive = self.network.drive(batch["keypoints"], batch["joint_frames"])
        logits = self.network(batch["points"], **drive)
        terms = occupancy_loss(
            self.network,
            logits,
            batch["occupancy"],
            batch["point_parts"],
            part_weight=self.hparams.loss["part_weight"],
        )
        return terms, logits

    def training_step(self, batch, batch_idx):
        terms, _ = self._step(batch)
        bsz = batch["points"].shape[0]
        for k, v in terms.items():
            self.log(f"train/{k}", v, on_step=True, prog_bar=k == "loss", batch_size=bsz)
        return terms["loss"]

    def on_validation_epoch_start(self) -> None:
        self._val_counts = torch.zeros(2)

    def validation_step(self, batch, batch_idx):
        terms, logits = self._step(batch)
        bsz = batch["points"].shape[0]
        for k, v in terms.items():
            self.log(f"val/{k}", v, on_epoch=True, batch_size=bsz)
        pred = PartOccupancyNetwork.max_blend(logits) > 0
        gt = batch["occupancy"] > 0.5
        self._val_counts += torch.tensor([(pred & gt).sum().item(), (pred | gt).sum().item()])

    def on_validation_epoch_end(self) -> None:
        inter, union = self._val_counts.tolist()
        self.log("val/iou_points", inter / max(union, 1.0))
