"""phrit: Parametric Hand Representation with Implicit Template (ICCV 2023).

An open, reproducible implementation: a differentiable hand layer driven by 21 keypoints and a
shape code, the framework that trains it, and the paper's benchmarks, on real data (MANO, YT3D,
FreiHAND, DHM) when a user has it and on the built-in open hand world otherwise.

The layer is one import (it loads without Lightning, the objectives or a MANO pickle)::

    from phrit import HandModel

    layer = HandModel.from_checkpoint("<run>/checkpoints/last.ckpt")

``import phrit`` itself is light: :class:`HandModel`, :class:`HandOutput` and
:class:`PhritNetwork` (:mod:`phrit.layer.model`) are imported on first use.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

__version__ = "0.1.0"
__all__ = ["HandModel", "HandOutput", "PhritNetwork", "__version__"]

_LAYER = ("HandModel", "HandOutput", "PhritNetwork")

if TYPE_CHECKING:
    from phrit.layer.model import HandModel, HandOutput, PhritNetwork


def __getattr__(name: str):
    if name in _LAYER:
        from phrit.layer import model

        return getattr(model, name)
    raise AttributeError(f"module 'phrit' has no attribute {name!r}")
