"""Points bucketed by hand part: the part-grouped layout ``(B, P, Q)`` that the training
objective, the shape-code fit and the scan fit evaluate the DeformNets on.

Shape letters: ``B`` scans, ``N`` points per scan, ``P`` parts, ``Q`` points per part after
grouping (``cap``), ``D`` channels.

**Part grouping** (:func:`group_by_part`): each scan's surface points go to their part's row
of a ``(B, P, cap)`` layout; a part with more than ``cap`` points keeps a random ``cap`` of
them (so the palm, ~1/3 of the surface, does not set the padding of all 16 parts); padding
is masked out of every term.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["gather_grouped", "group_by_part", "part_area_weights"]


def group_by_part(
    parts: Tensor, num_parts: int, cap: int, generator: torch.Generator | None = None
) -> tuple[Tensor, Tensor]:
    """Indices of each part's points, ``parts (B, N)`` long -> ``(index, mask)`` ``(B, P, cap)``.

    ``index[b, p, q]`` is a point of scan ``b`` labelled ``p`` where ``mask`` is True (a random
    subset when the part has more than ``cap``); padded slots hold 0 and mask False.
    """
    if parts.ndim != 2:
        raise ValueError(f"parts: expected shape (B, N), got {tuple(parts.shape)}")
    if ((parts < 0) | (parts >= num_parts)).any():
        raise ValueError(f"parts: labels must lie in 0..{num_parts - 1}")
    bsz, n = parts.shape
    dev = parts.device
    noise = (
        torch.rand(bsz, n, generator=generator, device=dev)
        if generator is not None
        else (torch.rand(bsz, n, device=dev))
    )
    order = torch.argsort(parts.to(torch.float64) * 2.0 + noise.to(torch.float64), dim=1)
    sorted_parts = torch.gather(parts, 1, order)
    counts = torch.zeros(bsz, num_parts, dtype=torch.long, device=dev)
    counts.scatter_add_(1, parts, torch.ones_like(parts))
    starts = torch.cumsum(counts, 1) - counts
    rank = torch.arange(n, device=dev)[None] - torch.gather(starts, 1, sorted_parts)
    keep = rank < cap
    b_ids = torch.arange(bsz, device=dev)[:, None].expand(bsz, n)
    index = torch.zeros(bsz, num_parts, cap, dtype=torch.long, device=dev)
    mask = torch.zeros(bsz, num_parts, cap, dtype=torch.bool, device=dev)
    index[b_ids[keep], sorted_parts[keep], rank[keep]] = order[keep]
    mask[b_ids[keep], sorted_parts[keep], rank[keep]] = True
    return index, mask


def part_area_weights(parts: Tensor, mask: Tensor) -> Tensor:
    """Per-slot weights ``(B, P, cap)`` that give each part its true share of the surface.

    ``parts (B, N)`` are the labels of area-uniform samples, ``mask (B, P, cap)`` the slots
    :func:`group_by_part` kept. A kept point of part ``p`` weighs ``count_p / kept_p``, so a
    weighted mean over the slots equals (in expectation) the mean over all ``N`` points: the
    palm, ~37 % of a hand's area but capped at ``cap`` points, is not under-weighted ~6×.
    Padded slots weigh 0.
    """
    bsz, num_parts, _ = mask.shape
    counts = torch.zeros(bsz, num_parts, dtype=torch.float32, device=parts.device)
    counts.scatter_add_(1, parts, torch.ones_like(parts, dtype=torch.float32))
    kept = mask.sum(-1).to(torch.float32)
    per_point = counts / kept.clamp_min(1.0)
    return per_point[..., None] * mask.to(torch.float32)


def gather_grouped(values: Tensor, index: Tensor) -> Tensor:
    """``values (B, N, D)`` gathered by ``index (B, P, Q)`` -> ``(B, P, Q, D)``."""
    bsz, p, q = index.shape
    flat = torch.gather(values, 1, index.reshape(bsz, p * q, 1).expand(-1, -1, values.shape[-1]))
    return flat.reshape(bsz, p, q, values.shape[-1])
