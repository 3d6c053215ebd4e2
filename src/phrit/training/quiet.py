"""Lightning's notices that say nothing about a phrit run, left out while the run's trainer runs.

:func:`quiet_lightning` (:mod:`phrit.cli.train` and :mod:`phrit.cli.evaluate` build and run their
trainer in it) leaves out, and only these:

* the ``FutureWarning`` "`isinstance(treespec, LeafSpec)` is deprecated" that Lightning's own
  ``lightning/pytorch/utilities/_pytree.py`` raises under torch >= 2.10 whenever a trainer
  combines its data loaders (Lightning's code, not phrit's);
* the warning "The number of training batches (N) is smaller than the logging interval
  Trainer(log_every_n_steps=M)": Lightning logs by global step, across epochs, so a run whose
  epoch (a pass over the scans: 5 batches of the default world) is shorter than its logging
  interval is still logged every M steps;
* Lightning's info lines "GPU available: False, used: False" and "TPU available: False, ..."
  (a run without the accelerator: nothing to say; a used GPU is still reported) and its
  "💡 Tip: ..." advertisements;
* with :meth:`QuietLightning.resuming_in`, "Checkpoint directory <folder> exists and is not
  empty" for a run that resumes from a checkpoint in that very folder (a run resumed in its own
  folder finds its own checkpoints there). A resume from elsewhere into a folder that holds
  checkpoints still gets the warning.

Everything is scoped to the block (``warnings.catch_warnings``, logging filters removed at its
end): nothing changes for code outside it, and every other warning is shown as before.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import warnings
from collections.abc import Iterator
from pathlib import Path

__all__ = ["LEAFSPEC_MESSAGE", "SHORT_EPOCH_MESSAGE", "QuietLightning", "quiet_lightning"]

#: The start of Lightning's ``_pytree.py`` FutureWarning (a regular expression, as
#: ``warnings.filterwarnings`` takes it).
LEAFSPEC_MESSAGE = r"`isinstance\(treespec, LeafSpec\)` is deprecated"

#: The start of Lightning's warning on epochs shorter than the logging interval.
SHORT_EPOCH_MESSAGE = r"The number of training batches \(\d+\) is smaller than the logging interval"
#: Lightning's info lines left out (regular expressions matched at the start of the message).
_NOTICES = re.compile(r"💡 Tip: |GPU available: False, used: False$|TPU available: False, ")

#: The loggers Lightning's ``rank_zero_info`` writes to.
_LOGGERS = ("lightning.pytorch.utilities.rank_zero", "lightning.fabric.utilities.rank_zero")


class _DropNotices(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return _NOTICES.match(record.getMessage()) is None


class QuietLightning:
    """The handle :func:`quiet_lightning` yields."""

    def resuming_in(self, checkpoint_dir: str | os.PathLike, ckpt_path: str | None) -> None:
        """Leave out "Checkpoint directory ... exists and is not empty" for ``checkpoint_dir``
        (a checkpoint callback's ``dirpath``) when ``ckpt_path`` is a checkpoint in it; nothing
        otherwise."""
        if ckpt_path is None:
            return
        folder = os.path.realpath(checkpoint_dir)
        if os.path.realpath(Path(ckpt_path).parent) != folder:
            return
        warnings.filterwarnings(
            "ignore",
            message=re.escape(f"Checkpoint directory {folder} exists and is not empty.") + "$",
            category=UserWarning,
        )


@contextlib.contextmanager
def quiet_lightning() -> Iterator[QuietLightning]:
    """The block without Lightning's notices of the module docstring."""
    drop = _DropNotices()
    loggers = [logging.getLogger(name) for name in _LOGGERS]
    with warnings.catch_warnings():
        warnings.filterwarnings(
            "ignore",
            message=LEAFSPEC_MESSAGE,
            category=FutureWarning,
            module=r"lightning\.pytorch\.utilities\._pytree",
        )
        warnings.filterwarnings("ignore", message=SHORT_EPOCH_MESSAGE)
        for logger in loggers:
            logger.addFilter(drop)
        try:
            yield QuietLightning()
        finally:
            for logger in loggers:
                logger.removeFilter(drop)
