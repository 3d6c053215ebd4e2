"""``python -m phrit.cli.train`` / ``make train EXP=phrit``: train a hand model from the Hydra
config.

Thin, in the lightning-hydra-template style: everything is instantiated from ``conf/train.yaml``
and its groups (``data``, ``task``, ``trainer``, ``logger``, ``callbacks``, ``exp``, ``ablation``);
``trainer.fit`` (resumable with ``ckpt_path=``), then, with ``test=true``, ``trainer.test`` on the
final weights. Returns the value of ``optimized_metric`` for a Hydra sweeper.
Output paths come from ``${hydra:runtime.output_dir}``, never the current directory; the run
holds that folder's lock while it runs (:mod:`phrit.training.run_dir`), and every file is written
atomically (``config.yaml``, ``metrics.json`` and the checkpoints: :mod:`phrit.util.atomic`). A run
that is not a resume (no ``ckpt_path``) into a folder whose checkpoint folder holds checkpoints
is refused before it writes anything (:func:`phrit.training.run_dir.refuse_earlier_checkpoints`), so
``checkpoints/last.ckpt`` is always the folder's newest run's.

``ckpt_path=auto`` makes a run restartable in its folder (``make scaling``'s multirun): a folder
whose ``metrics.json`` says the run finished (with its test metrics when ``test=true``) is kept
and its metrics returned; otherwise the run resumes from the folder's ``checkpoints/last.ckpt``
when there is one, and starts fresh when there is none.
"""

from __future__ import annotations

import contextlib
import json
import logging
import time
import warnings
from pathlib import Path

import hydra
import lightning as L
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from phrit.training.quiet import quiet_lightning
from phrit.training.run_dir import (  # also registers ${unique_dir:} for the configs
    EarlierCheckpoints,
    refuse_earlier_checkpoints,
    run_dir_lock,
)
from phrit.util.atomic import write_json, write_text
from phrit.util.config_dir import config_dir

log = logging.getLogger(__name__)


def _metric_value(v):
    try:
        return float(v)
    except (TypeError, ValueError):
        return None


def build_task(task_cfg: DictConfig, datamodule: L.LightningDataModule | None = None):
    """The task from its config, with plain containers as arguments (not instantiated
    recursively: nested ``_target_`` entries, e.g. the correspondence builder, stay configs
    that the task instantiates itself, and the saved hyper-parameters load with
    ``torch.load(weights_only=True)``).

    Arguments the config leaves ``null`` that the datamodule's ``task_arguments()`` provides
    (e.g. PHRIT's ``num_identities``, the training subjects) are filled in from it; they are
    then saved with the task's hyper-parameters like the rest."""
    kwargs = OmegaConf.to_container(task_cfg, resolve=True)
    cls = hydra.utils.get_class(kwargs.pop("_target_"))
    if datamodule is not None and hasattr(datamodule, "task_arguments"):
        for key, value in datamodule.task_arguments().items():
            if key in kwargs and kwargs[key] is None:
                kwargs[key] = value
    return cls(**kwargs)


AUTO = "auto"


def finished_run(run_dir: str | Path, tested: bool) -> dict | None:
    """The result stored in ``run_dir/metrics.json`` by a finished run (with test metrics when
    ``tested``), or None when the run has not finished there."""
    path = Path(run_dir) / "metrics.json"
    if not path.is_file():
        return None
    try:
        result = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    metrics = result.get("metrics") if isinstance(result, dict) else None
    if not isinstance(metrics, dict) or (tested and not any(k.startswith("test") for k in metrics)):
        return None
    return result


def _resume_from(checkpoint_dirs: list[str]) -> str | None:
    """``ckpt_path=auto``'s checkpoint: the first ``last.ckpt`` of ``checkpoint_dirs``, or None."""
    for folder in checkpoint_dirs:
        last = Path(folder) / "last.ckpt"
        if last.is_file():
            return str(last)
    return None


def train(cfg: DictConfig) -> dict:
    """Fit (and test) per ``cfg``; returns ``{"metrics": {...}, "log_dir": str}``.

    An old config name kept as an alias for one release (``exp=phrit``, now ``exp=phrit``) sets
    ``deprecated`` to its message, shown first as a ``FutureWarning``.
    """
    if cfg.get("deprecated"):
        warnings.warn(str(cfg.deprecated), FutureWarning, stacklevel=2)
    L.seed_everything(cfg.seed, workers=True)
    datamodule = instantiate(cfg.data)
    loggers = [instantiate(c) for c in (cfg.get("logger") or {}).values() if c is not None]
    callbacks = [instantiate(c) for c in (cfg.get("callbacks") or {}).values() if c is not None]
    from phrit.training.callbacks import AtomicCheckpointIO, WallClock

    with (
        quiet_lightning() as quiet
    ):  # Lightning's notices that say nothing here (phrit.training.quiet)
        trainer: L.Trainer = instantiate(
            cfg.trainer,
            logger=loggers or False,
            callbacks=callbacks,
            plugins=[AtomicCheckpointIO()],
        )
        writes = trainer.is_global_zero and trainer.log_dir is not None
        ckpt_path = cfg.get("ckpt_path")
        with run_dir_lock(trainer.log_dir) if writes else contextlib.nullcontext():
            if ckpt_path == AUTO:
                done = finished_run(trainer.log_dir, bool(cfg.get("test"))) if writes else None
                if done is not None:
                    log.info("%s: a finished run; kept (ckpt_path=auto)", trainer.log_dir)
                    return done
                ckpt_path = _resume_from(
                    [c.dirpath for c in trainer.checkpoint_callbacks if getattr(c, "dirpath", None)]
                )
                if ckpt_path is not None:
                    log.info("resuming from %s (ckpt_path=auto)", ckpt_path)
            for callback in trainer.checkpoint_callbacks:
                if getattr(callback, "dirpath", None) is not None:
                    if writes:
                        refuse_earlier_checkpoints(trainer.log_dir, callback.dirpath, ckpt_path)
                    quiet.resuming_in(callback.dirpath, ckpt_path)  # its own checkpoints: expected
            if writes:
                write_text(
                    Path(trainer.log_dir) / "config.yaml", OmegaConf.to_yaml(cfg, resolve=True)
                )
            # built once the run holds its folder (the task reads the template and the data's
            # subjects); nothing before it draws from the global RNG, which the network's
            # initialisation does
            task = build_task(cfg.task, datamodule)
            trainer.fit(task, datamodule=datamodule, ckpt_path=ckpt_path)
            metrics = {k: _metric_value(v) for k, v in trainer.callback_metrics.items()}
            clocks = [c for c in trainer.callbacks if isinstance(c, WallClock)]
            seconds = {"fit": clocks[0].seconds} if clocks and clocks[0].known else {}
            if cfg.get("test"):
                t0 = time.perf_counter()
                trainer.test(task, datamodule=datamodule)
                seconds["test"] = time.perf_counter() - t0
                metrics.update({k: _metric_value(v) for k, v in trainer.callback_metrics.items()})
            result = {"metrics": metrics, "log_dir": trainer.log_dir, "seconds": seconds}
            if writes:
                write_json(Path(trainer.log_dir) / "metrics.json", result, indent=2)
    return result


@hydra.main(version_base="1.3", config_path=config_dir(), config_name="train")
def main(cfg: DictConfig) -> float | None:
    from phrit.cli.errors import hydra_debug, hydra_errors, reported_errors

    # a missing data path, or a run folder holding checkpoints: one line naming it, exit code 2
    with (
        hydra_errors("phrit-train"),
        reported_errors(
            "phrit-train",
            debug=hydra_debug(),
            input_errors=(EarlierCheckpoints,),
            other_os_errors=False,
        ),
    ):
        result = train(cfg)
    name = cfg.get("optimized_metric")
    return result["metrics"].get(name) if name else None


if __name__ == "__main__":
    main()
