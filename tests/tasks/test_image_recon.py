"""The image task on the tiny world: training through phrit.cli.train (each head, both datasets),
a few-step fit that lowers the loss, the checkpoint round trip, the benchmark's scoring."""

import json

import numpy as np
import pytest
import torch
from hydra.utils import instantiate

from phrit.cli.train import build_task, train
from phrit.tasks.image_recon import ImageReconTask
from tests.helpers import compose_config, tiny_image_overrides, tiny_phrit_checkpoint


@pytest.fixture(scope="module")
def phrit_ckpt(tiny_world, tmp_path_factory):
    return tiny_phrit_checkpoint(tiny_world, tmp_path_factory.mktemp("image_task"))


def _cfg(tiny_world, out, exp, ckpt, extra=()):
    return compose_config("train", [*tiny_image_overrides(tiny_world, out, exp, ckpt), *extra], out)


def test_a_few_steps_on_one_batch_lower_the_loss(tiny_world, phrit_ckpt, tmp_path):
    cfg = _cfg(tiny_world, tmp_path, "freihand_phrit_low", phrit_ckpt)
    dm = instantiate(cfg.data)
    dm.setup()
    batch = next(iter(dm.train_dataloader()))
    torch.manual_seed(0)
    task = build_task(cfg.task)
    task.train()
    opt = torch.optim.Adam([p for p in task.parameters() if p.requires_grad], lr=3e-3)
    losses = []
    for _ in range(25):
        pose, out = task(batch["image"], batch["K"], batch["is_left"])
        loss = task._loss(task._terms(batch, pose, out))
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss))
    assert losses[-1] < 0.6 * losses[0], losses


@pytest.mark.parametrize(
    "exp",
    [
        pytest.param("freihand_mano", marks=pytest.mark.slow),
        "freihand_phrit_high",
        pytest.param("freihand_lixel_mesh", marks=pytest.mark.slow),
        "dhm_phrit_low",
    ],
)
def test_train_writes_metrics_tensorboard_images_and_a_loadable_checkpoint(
    tiny_world, phrit_ckpt, tmp_path, exp
):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    result = train(_cfg(tiny_world, tmp_path, exp, phrit_ckpt))
    m = json.loads((tmp_path / "metrics.json").read_text())["metrics"]
    assert np.isfinite(m["test/loss"]) and "test/vertices" in m and "test/pa_mpjpe_mm" in m
    ea = EventAccumulator(result["log_dir"], size_guidance={"images": 0, "scalars": 0})
    ea.Reload()
    assert "val/predictions" in ea.Tags()["images"]
    assert {"train/loss", "train/lixel", "val/loss"} <= set(ea.Tags()["scalars"])
    assert list((tmp_path / "renders").glob("val_predictions_step*.png"))
    task = ImageReconTask.load_from_checkpoint(
        tmp_path / "checkpoints" / "last.ckpt", weights_only=True
    )
    phrit = exp.split("_", 1)[1].startswith("phrit")
    assert task.hparams.phrit_checkpoint == (str(phrit_ckpt) if phrit else None)


def test_a_phrit_head_without_a_checkpoint_says_how_to_pass_one(tiny_world, phrit_ckpt, tmp_path):
    """No silent default: a PHRIT run under ``paths.outputs`` is not picked up; the error is
    one line naming the override (and the Makefile's variable). Heads without the PHRIT
    layer need none."""
    run = tmp_path / "outputs" / "train" / "run" / "checkpoints" / "last.ckpt"
    run.parent.mkdir(parents=True)
    run.write_bytes(phrit_ckpt.read_bytes())
    extra = ["task.phrit_checkpoint=null", f"paths.outputs={tmp_path / 'outputs'}"]
    cfg = _cfg(tiny_world, tmp_path / "low", "freihand_phrit_low", phrit_ckpt, extra)
    with pytest.raises(FileNotFoundError) as err:
        build_task(cfg.task)
    message = str(err.value)
    assert "\n" not in message
    assert "task.phrit_checkpoint=<run>/checkpoints/last.ckpt" in message
    assert "PHRIT_CKPT=" in message
    cfg = _cfg(tiny_world, tmp_path / "lixel", "freihand_lixel_mesh", phrit_ckpt, extra)
    assert build_task(cfg.task).hparams.phrit_checkpoint is None


def test_bench_scores_the_trained_heads(tiny_world, phrit_ckpt, tmp_path):
    from phrit.benchmarks.images import score_dataset

    train(_cfg(tiny_world, tmp_path / "phrit_low", "freihand_phrit_low", phrit_ckpt))
    out = tmp_path / "eval"
    measured = score_dataset("freihand", tmp_path, tiny_world / "freihand", out)
    assert set(measured) == {"Ours-low (phrit_low)"}
    # the evaluator's score is the mean of the per-sample rows of the same predictions
    rows = [json.loads(line) for line in (out / "freihand_samples.jsonl").read_text().splitlines()]
    for label, s in measured.items():
        mine = [r["pa_mpjpe_mm"] for r in rows if r["head"] == label]
        assert s["pa_mpjpe_mm"] == pytest.approx(np.mean(mine))
    table = (out / "freihand_table.md").read_text()
    assert "I2L-MeshNet (reported) | 7.4" in table
    assert "Not trained (skipped): lixel_mesh, mano, phrit_high" in table
    assert (out / "freihand_figure.png").stat().st_size > 1000
    assert (out / "phrit_low" / "pred.json").is_file()


def test_dhm_bench_scores_single_views_at_the_true_wrist(tiny_world, phrit_ckpt, tmp_path):
    from phrit.benchmarks.images import score_dataset

    train(_cfg(tiny_world, tmp_path / "mano", "dhm_mano", phrit_ckpt))
    out = tmp_path / "eval"
    s = score_dataset("dhm", tmp_path, tiny_world / "dhm", out, heads=("mano",))["MANO* (mano)"]
    assert s["cameras"] and len(list((out / "mano").glob("pred_cam*.json"))) == len(s["cameras"])
    rows = [json.loads(line) for line in (out / "dhm_samples.jsonl").read_text().splitlines()]
    assert s["p_err_mm"] == pytest.approx(np.mean([r["p_err_mm"] for r in rows]))
    absolute = score_dataset(
        "dhm", tmp_path, tiny_world / "dhm", tmp_path / "abs", ("mano",), dhm_root="predicted"
    )["MANO* (mano)"]
    # the untrained root depth is centimetres off: the true-wrist placement removes that part
    assert absolute["p_err_mm"] > s["p_err_mm"]
