"""A clean tiny training (fit, test, a resume in its own folder) raises no warning, and Lightning's
device and tip lines are left out (phrit.training.quiet, phrit.cli.train)."""

from __future__ import annotations

import logging
import shutil
import warnings
from pathlib import Path

import lightning as L

from phrit.cli.train import train
from phrit.training.quiet import quiet_lightning
from tests.helpers import compose_train


def test_a_tiny_training_its_test_and_its_resume_in_its_own_folder_raise_no_warning(
    tiny_world, tmp_path
):
    out = tmp_path / "run"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        train(compose_train(tiny_world, out, ["trainer.max_steps=2", "test=false"]))
        assert (out / "checkpoints" / "last.ckpt").is_file()
        resumed = train(compose_train(tiny_world, out, ["trainer.max_steps=4", "ckpt_path=auto"]))
    assert [f"{w.category.__name__}: {w.message}" for w in caught] == []
    assert any(k.startswith("test/") for k in resumed["metrics"])  # the test phase ran


def test_an_epoch_shorter_than_the_logging_interval_raises_no_warning(tiny_world, tmp_path):
    """The default world's epoch is 5 batches, the CPU trainer logs every 10 steps; Lightning
    logs by global step, so its warning about the epoch says nothing about a phrit run."""
    overrides = ["trainer.max_steps=3", "test=false", "trainer.log_every_n_steps=50"]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        train(compose_train(tiny_world, tmp_path / "run", overrides))
    assert [f"{w.category.__name__}: {w.message}" for w in caught] == []


def test_a_resume_from_another_folder_into_one_holding_checkpoints_still_warns(
    trained_run, tiny_world, tmp_path
):
    """Only a run's own checkpoints are expected in its folder: a checkpoint of another run
    into a folder that holds checkpoints keeps Lightning's warning."""
    earlier = Path(trained_run["log_dir"])
    out = tmp_path / "copy"
    shutil.copytree(earlier / "checkpoints", out / "checkpoints")
    overrides = [
        "trainer.max_steps=6",
        "test=false",
        f"ckpt_path={earlier / 'checkpoints'}/last.ckpt",
    ]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        train(compose_train(tiny_world, out, overrides))
    messages = [str(w.message) for w in caught if w.category is UserWarning]
    own = f"Checkpoint directory {(out / 'checkpoints').resolve()} exists and is not empty."
    assert own in messages
    assert not any("LeafSpec" in str(w.message) for w in caught)


def _lightning_lines() -> tuple[list[str], logging.Handler]:
    lines: list[str] = []
    handler = logging.Handler()
    handler.emit = lambda record: lines.append(record.getMessage())
    return lines, handler


def test_lightning_device_and_tip_lines_are_left_out_in_the_block_only():
    lines, handler = _lightning_lines()
    loggers = [
        logging.getLogger(f"lightning.{p}.utilities.rank_zero") for p in ("pytorch", "fabric")
    ]
    for logger in loggers:
        logger.addHandler(handler)
    try:
        L.Trainer(logger=False, enable_checkpointing=False, enable_progress_bar=False)
        outside = list(lines)
        lines.clear()
        with quiet_lightning():
            L.Trainer(logger=False, enable_checkpointing=False, enable_progress_bar=False)
        inside = list(lines)
    finally:
        for logger in loggers:
            logger.removeHandler(handler)
    assert any(s.startswith("💡 Tip:") for s in outside)
    assert any(s.startswith("TPU available: False") for s in outside)
    assert not any(
        s.startswith(("💡 Tip:", "TPU available: False"))
        or s == "GPU available: False, used: False"
        for s in inside
    ), inside
