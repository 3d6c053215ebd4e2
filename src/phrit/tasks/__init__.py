"""LightningModules (thin): PHRIT training, the occupancy baselines, the benchmarks."""

from __future__ import annotations

import torch


def adam_with_milestones(parameters, optimizer: dict, total_steps: int) -> dict:
    """Adam at ``optimizer["lr"]``, the rate multiplied by ``optimizer["gamma"]`` at each of
    ``optimizer["milestones"]`` (fractions of ``total_steps``), stepped per optimiser step --
    the paper's schedule (5e-4 halved at 25 % and 50 %). Lightning's ``configure_optimizers``
    return value."""
    optim = torch.optim.Adam(parameters, lr=optimizer["lr"])
    total = max(int(total_steps), 1)
    milestones = sorted({max(1, int(round(m * total))) for m in optimizer["milestones"]})
    sched = torch.optim.lr_scheduler.MultiStepLR(optim, milestones, gamma=optimizer["gamma"])
    return {"optimizer": optim, "lr_scheduler": {"scheduler": sched, "interval": "step"}}
