"""What a checkpoint or a task config may name: the project's allow-lists.

A checkpoint's hyper-parameters are data read from a file, so they never name a function to
import. The two places where a task's config names one -- the E_mano correspondence builder of
:class:`phrit.tasks.hand_model.HandModelTask` (``correspondence._target_``) and the head
builder of :class:`phrit.tasks.image_recon.ImageReconTask` (``head.builder``) -- take the name
from a fixed table here: exactly the dotted paths the project's ``conf/`` uses. A name outside
the table, an argument the builder does not take, or a Hydra key (``_recursive_``, ``_args_``,
...) is a one-line ``ValueError`` naming the key and the allowed names, raised before anything
is imported or called. Nothing here imports the builders' modules until a name has passed.

Checkpoints written before the package regroup name the builders by their old dotted paths
(``phrit.objectives.<builder>``); :data:`RENAMED_BUILDERS` maps each to its current path, so
such a checkpoint keeps loading (accepted for one release; the old names are not listed as
allowed).
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable, Mapping, Sequence
from functools import partial

__all__ = [
    "CORRESPONDENCE_BUILDERS",
    "IMAGE_HEAD_BUILDERS",
    "RENAMED_BUILDERS",
    "check_correspondence",
    "check_head",
    "correspondence_builder",
    "head_builder",
]

#: ``correspondence._target_`` -> what it builds (E_mano; ``ablation=mano_plus``: E_mano+).
CORRESPONDENCE_BUILDERS = {
    "phrit.training.objectives.vertex_correspondences": "E_mano: the template's vertices",
    "phrit.training.objectives.barycentric_correspondences": "E_mano+: barycentric points",
}

#: Old dotted path (before the package regroup) -> current path, for checkpoints that name a
#: builder by its old module (kept for one release).
RENAMED_BUILDERS = {
    "phrit.objectives.vertex_correspondences": "phrit.training.objectives.vertex_correspondences",
    "phrit.objectives.barycentric_correspondences": (
        "phrit.training.objectives.barycentric_correspondences"
    ),
}

#: ``head.builder`` -> the ``head=`` config that names it.
IMAGE_HEAD_BUILDERS = {
    "phrit.tasks.image_recon.mano_head": "head=mano",
    "phrit.tasks.image_recon.phrit_head": "head=phrit_low / phrit_high",
    "phrit.tasks.image_recon.lixel_mesh_head": "head=lixel_mesh",
}

#: Positional arguments a correspondence builder is called with (the template).
_CORRESPONDENCE_INPUTS = ("vertices", "faces", "weights")

#: Scalars a builder argument may be (a nested config is never built).
_PLAIN = (bool, int, float, str, type(None))


def _check_name(name, key: str, allowed: Mapping[str, str]) -> str:
    """``name`` if it is in ``allowed`` (an old name of :data:`RENAMED_BUILDERS`: its current
    one), else a one-line ``ValueError``."""
    if isinstance(name, str) and RENAMED_BUILDERS.get(name) in allowed:
        return RENAMED_BUILDERS[name]
    if not isinstance(name, str) or name not in allowed:
        names = ", ".join(allowed)
        raise ValueError(f"{key}: {name!r} is not an allowed builder (allowed: {names})")
    return name


def _resolve(name: str) -> Callable:
    """The function at an allow-listed dotted path."""
    module, attr = name.rsplit(".", 1)
    return getattr(importlib.import_module(module), attr)


def _plain(value) -> bool:
    if isinstance(value, Sequence) and not isinstance(value, str):
        return all(_plain(v) for v in value)
    return isinstance(value, _PLAIN)


def _check_arguments(fn: Callable, args: Mapping, key: str, skip: tuple[str, ...]) -> dict:
    """``args`` as keyword arguments of ``fn``: names it takes (but not those in ``skip``),
    plain values (scalars and lists of them)."""
    params = inspect.signature(fn).parameters
    accepted = [
        n
        for n, p in params.items()
        if n not in skip and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
    ]
    unknown = sorted(str(k) for k in args if k not in accepted)
    if unknown:
        raise ValueError(
            f"{key}: {unknown} are not arguments of {fn.__module__}.{fn.__name__} "
            f"(it takes {accepted})"
        )
    for name, value in args.items():
        if not _plain(value):
            raise ValueError(
                f"{key}.{name}: expected a number, a string or a list of them, "
                f"got {type(value).__name__}"
            )
    return dict(args)


def check_correspondence(config, key: str = "correspondence") -> str:
    """The allow-listed builder ``config`` names (``_target_``), checked without importing it:
    ``config`` is a mapping whose ``_target_`` is in :data:`CORRESPONDENCE_BUILDERS` and whose
    ``_partial_``, if given, is true."""
    if not isinstance(config, Mapping):
        raise ValueError(f"{key}: expected a mapping with '_target_', got {type(config).__name__}")
    name = _check_name(config.get("_target_"), f"{key}._target_", CORRESPONDENCE_BUILDERS)
    if config.get("_partial_", True) is not True:
        raise ValueError(f"{key}._partial_: must be true (the builder is called with the template)")
    return name


def correspondence_builder(config, key: str = "correspondence") -> Callable:
    """``builder(vertices, faces, weights) -> Correspondences`` of an allow-listed
    ``config`` (:func:`check_correspondence`), its other keys the builder's keyword
    arguments."""
    fn = _resolve(check_correspondence(config, key))
    args = {k: v for k, v in config.items() if k not in ("_target_", "_partial_")}
    return partial(fn, **_check_arguments(fn, args, key, _CORRESPONDENCE_INPUTS))


def check_head(head, key: str = "head") -> str:
    """The allow-listed builder a head config names (``builder``), checked without importing
    it; ``args``, if given, is a mapping."""
    if not isinstance(head, Mapping):
        raise ValueError(f"{key}: expected a mapping with 'builder', got {type(head).__name__}")
    name = _check_name(head.get("builder"), f"{key}.builder", IMAGE_HEAD_BUILDERS)
    args = head.get("args")
    if args is not None and not isinstance(args, Mapping):
        raise ValueError(f"{key}.args: expected a mapping, got {type(args).__name__}")
    return name


def head_builder(head, key: str = "head") -> tuple[Callable, dict]:
    """``(builder, kwargs)`` of an allow-listed head config (:func:`check_head`): the builder
    is called as ``builder(ctx, **kwargs)``."""
    fn = _resolve(check_head(head, key))
    args = _check_arguments(fn, head.get("args") or {}, f"{key}.args", ("ctx",))
    return fn, args
