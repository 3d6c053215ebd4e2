"""``frozen(module)``: a module's parameters without gradients for the length of a block."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from torch import nn


@contextmanager
def frozen(module: nn.Module) -> Iterator[nn.Module]:
    """Inside, none of ``module``'s parameters takes gradients; each one's ``requires_grad``
    is restored after, also when the block raises. For optimising a network's inputs
    (keypoints, a shape code, points), where the weights' gradients would be computed for
    nothing."""
    params = list(module.parameters())
    flags = [p.requires_grad for p in params]
    for p in params:
        p.requires_grad_(False)
    try:
        yield module
    finally:
        for p, flag in zip(params, flags, strict=True):
            p.requires_grad_(flag)
