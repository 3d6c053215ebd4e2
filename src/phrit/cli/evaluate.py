"""``python -m phrit.cli.evaluate exp=yt3d``: run a benchmark task (``trainer.test``) from config.

Thin, like :mod:`phrit.cli.train`: the datamodule and the task come from ``conf/evaluate.yaml`` and
its groups (``data``, ``task``, ``trainer``, ``logger``, ``exp``); nothing is trained. The
methods' checkpoints are paths in the task config (``bench_dir`` by default, as
``make bench-yt3d`` lays them out). Outputs go to ``${hydra:runtime.output_dir}``.
"""

from __future__ import annotations

import hydra
import lightning as L
from hydra.utils import instantiate
from omegaconf import DictConfig

from phrit.cli.train import build_task
from phrit.training.quiet import quiet_lightning
from phrit.util.config_dir import config_dir


def evaluate(cfg: DictConfig) -> dict:
    """Test per ``cfg``; returns ``{"metrics": {...}, "output_dir": str}``."""
    L.seed_everything(cfg.seed, workers=True)
    datamodule = instantiate(cfg.data)
    task = build_task(cfg.task, datamodule)
    loggers = [instantiate(c) for c in (cfg.get("logger") or {}).values() if c is not None]
    with quiet_lightning():  # Lightning's notices that say nothing here (phrit.training.quiet)
        trainer: L.Trainer = instantiate(cfg.trainer, logger=loggers or False, callbacks=[])
        trainer.test(task, datamodule=datamodule)
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items()}
    return {"metrics": metrics, "output_dir": task.hparams.output_dir}


@hydra.main(version_base="1.3", config_path=config_dir(), config_name="evaluate")
def main(cfg: DictConfig) -> None:
    from phrit.cli.errors import hydra_errors

    with hydra_errors("phrit-evaluate"):  # a missing data path / checkpoint: one line, exit 2
        evaluate(cfg)


if __name__ == "__main__":
    main()
