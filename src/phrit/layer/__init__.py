"""The differentiable hand layer: :class:`HandModel` (keypoints + shape code -> hand), its
network :class:`PhritNetwork` and the skeleton, part, mesh and texture code it is built from,
with the allow-lists a checkpoint is checked against (:mod:`phrit.layer.registry`). No
Lightning and no training code.

``import phrit.layer`` is light (``import phrit.layer.skeleton`` does not load the network):
:class:`HandModel`, :class:`HandOutput` and :class:`PhritNetwork` (:mod:`phrit.layer.model`)
are imported on first use.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

__all__ = ["HandModel", "HandOutput", "PhritNetwork"]

if TYPE_CHECKING:
    from phrit.layer.model import HandModel, HandOutput, PhritNetwork


def __getattr__(name: str):
    if name in __all__:
        from phrit.layer import model

        return getattr(model, name)
    raise AttributeError(f"module 'phrit.layer' has no attribute {name!r}")
