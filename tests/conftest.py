"""Shared fixtures: a tiny open hand world built once per test session from the real config
(the plain functions they use are in tests/helpers.py)."""

from __future__ import annotations

import logging
import warnings
from pathlib import Path
from types import SimpleNamespace

import pytest

from tests.helpers import compose_config, compose_train, compose_world, tiny_occupancy_overrides


@pytest.fixture(scope="session")
def tiny_world_build(tmp_path_factory) -> SimpleNamespace:
    """Build the tiny world once, as ``make data`` then ``make data-images`` do: ``root`` (its
    folder), ``core`` and ``stats`` (``build``'s stats after each step), ``warnings`` (every
    warning the build raised) and ``lines`` (what it logged through ``phrit``'s loggers).
    """
    from phrit.world.build import build

    out = tmp_path_factory.mktemp("world") / "world"
    lines: list[str] = []
    handler = logging.Handler(logging.INFO)
    handler.emit = lambda record: lines.append(record.getMessage())
    logger = logging.getLogger("phrit")
    level = logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            core = build(compose_world(out))
            stats = build(compose_world(out), image_sets=True)
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)
    return SimpleNamespace(root=out, core=core, stats=stats, warnings=caught, lines=lines)


@pytest.fixture(scope="session")
def tiny_world(tiny_world_build) -> Path:
    """The tiny world's root folder (built once)."""
    return tiny_world_build.root


@pytest.fixture(scope="session")
def trained_run(tiny_world, tmp_path_factory) -> dict:
    """One tiny training + test run; returns ``train()``'s result (``log_dir``, ``metrics``)."""
    from phrit.cli.train import train

    out = tmp_path_factory.mktemp("train")
    return train(compose_train(tiny_world, out))


@pytest.fixture(scope="session")
def bench_dir(tiny_world, trained_run, tmp_path_factory) -> Path:
    """``make bench-yt3d``'s layout, tiny: <dir>/{phrit,nasa,halo,halo_kp} trained runs."""
    from phrit.cli.train import train

    root = tmp_path_factory.mktemp("bench")
    (root / "phrit").symlink_to(Path(trained_run["log_dir"]).resolve(), target_is_directory=True)
    for exp in ("nasa", "halo", "halo_kp"):
        out = root / exp
        train(compose_config("train", tiny_occupancy_overrides(tiny_world, out, exp), out))
    return root
