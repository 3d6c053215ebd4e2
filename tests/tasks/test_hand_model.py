"""The PHRIT task built from config: Lightning's load_from_checkpoint on a trained checkpoint
restores the task, and HandModel.from_checkpoint builds the same network from the checkpoint
alone."""

from __future__ import annotations

import json
from pathlib import Path

import lightning as L
import pytest
import torch
from hydra.utils import instantiate

from phrit.cli.train import build_task
from phrit.layer.model import HandModel
from phrit.tasks.hand_model import HandModelTask
from tests.helpers import compose_train


@pytest.fixture(scope="module")
def last_ckpt(trained_run) -> Path:
    return Path(trained_run["log_dir"]) / "checkpoints" / "last.ckpt"


def test_load_from_checkpoint_restores_the_trained_task(
    last_ckpt, trained_run, tiny_world, tmp_path
):
    task = HandModelTask.load_from_checkpoint(last_ckpt, map_location="cpu", weights_only=True)
    saved = torch.load(last_ckpt, weights_only=True)["state_dict"]
    state = task.state_dict()
    assert state.keys() == saved.keys()
    assert all(torch.equal(state[k], saved[k]) for k in saved)
    assert task.hparams["num_identities"] == 2
    # the loaded task scores the training scans as the run's own test did (same weights, own γ)
    cfg = compose_train(tiny_world, tmp_path, ["data.test_splits=[train]"])
    trainer = L.Trainer(
        accelerator="cpu",
        logger=False,
        enable_progress_bar=False,
        default_root_dir=str(tmp_path),
        inference_mode=False,
    )
    trainer.test(task, datamodule=instantiate(cfg.data))
    run = json.loads((Path(trained_run["log_dir"]) / "test_metrics.json").read_text())
    got, want = task.test_summary["train"], run["summary"]["train"]
    assert got["num_scans"] == want["num_scans"]
    for method in ("phrit", "lbs"):
        assert got[method] == pytest.approx(want[method], rel=1e-9), method


def test_hand_model_from_checkpoint_is_the_tasks_network(last_ckpt):
    task = HandModelTask.load_from_checkpoint(last_ckpt, map_location="cpu", weights_only=True)
    layer = HandModel.from_checkpoint(last_ckpt, resolution=24, cache=False)
    want = task.network.state_dict()
    got = layer.network.state_dict()
    assert got.keys() == want.keys() and all(torch.equal(got[k], want[k]) for k in want)


def test_a_moved_template_is_named_and_can_be_given(last_ckpt, tiny_world, tmp_path):
    ckpt = torch.load(last_ckpt, weights_only=True)
    ckpt["hyper_parameters"]["template"] = str(tmp_path / "gone" / "MANO_RIGHT.pkl")
    moved = tmp_path / "moved.ckpt"
    torch.save(ckpt, moved)
    with pytest.raises(FileNotFoundError, match=r"gone/MANO_RIGHT.pkl: no such MANO-format"):
        HandModelTask.load_from_checkpoint(moved, weights_only=True)
    task = HandModelTask.load_from_checkpoint(
        moved, weights_only=True, template=str(tiny_world / "mano" / "MANO_RIGHT.pkl")
    )
    # the layer needs no template file: the checkpoint's buffers are the template
    layer = HandModel.from_checkpoint(moved, resolution=24, cache=False)
    for net in (task.network, layer.network):
        got = net.state_dict()
        assert all(torch.equal(v, ckpt["state_dict"][f"network.{k}"]) for k, v in got.items())


def test_a_checkpoint_from_before_loads_with_what_it_lacks(last_ckpt, tiny_world, tmp_path):
    ckpt = torch.load(last_ckpt, weights_only=True)
    for key in ("template", "num_identities", "normal_term"):
        del ckpt["hyper_parameters"][key]
    old = tmp_path / "old.ckpt"
    torch.save(ckpt, old)
    want = ckpt["state_dict"]["network.shape_codes.embedding.weight"]
    # the layer reads the shape-code rows and the template from the weights
    layer = HandModel.from_checkpoint(old, resolution=24, cache=False)
    assert torch.equal(layer.network.shape_codes.embedding.weight, want)
    # the task loads with both given (normal_term has a default)
    task = HandModelTask.load_from_checkpoint(
        old,
        weights_only=True,
        template=str(tiny_world / "mano" / "MANO_RIGHT.pkl"),
        num_identities=2,
    )
    assert torch.equal(task.network.shape_codes.embedding.weight, want)


def test_bad_task_arguments_are_named(tiny_world, tmp_path):
    cfg = compose_train(tiny_world, tmp_path).task
    from phrit.cli.train import build_task

    with pytest.raises(ValueError, match="num_identities: expected a positive int"):
        build_task(cfg)  # null and no datamodule to fill it in
    cfg.template = str(tmp_path / "nope.pkl")
    cfg.num_identities = 2
    with pytest.raises(FileNotFoundError, match="nope.pkl: no such MANO-format model file"):
        build_task(cfg)
    cfg.template = str(tiny_world / "mano" / "MANO_RIGHT.pkl")
    cfg.cycle = "blended"
    with pytest.raises(
        ValueError, match=r"cycle: expected one of \['part', 'blend'\], got 'blended'"
    ):
        build_task(cfg)


def test_task_hparams_are_plain_containers(tiny_world, tmp_path):
    cfg = compose_train(tiny_world, tmp_path)
    task = build_task(cfg.task, instantiate(cfg.data))
    assert isinstance(task.hparams["correspondence"], dict)
    assert isinstance(task.hparams["network"]["refnet"]["skip_in"], list)
    # the datamodule fills in what the config leaves null: the tiny world's 2 training subjects
    assert task.hparams["num_identities"] == 2
    assert task.network.shape_codes.embedding.weight.shape[0] == 2


def test_validation_and_test_layers_are_not_in_the_state_dict(tiny_world, tmp_path):
    task = build_task(compose_train(tiny_world, tmp_path, ["task.num_identities=2"]).task)
    task._val_layer = torch.nn.Linear(2, 2)
    task._test_layer = torch.nn.Linear(2, 2)
    assert not any(k.startswith(("_val_layer", "_test_layer")) for k in task.state_dict())
    assert {n.split(".")[0] for n, _ in task.named_modules()} == {"", "network"}
    # a checkpoint written before the fix still loads: the stray keys are dropped
    ckpt = {
        "state_dict": {
            "network.x": torch.zeros(1),
            "_val_layer.canonical_vertices": 0,
            "_test_layer.network.x": 0,
        }
    }
    task.on_load_checkpoint(ckpt)
    assert list(ckpt["state_dict"]) == ["network.x"]


@pytest.mark.parametrize("max_parts", [1, 4])
def test_the_test_layer_blends_as_many_parts_as_the_config_says(last_ckpt, max_parts):
    """``task.evaluation.max_parts``: the test-time layers deform each vertex by at most that
    many parts (1: its largest-weight part only, every vertex once)."""
    task = HandModelTask.load_from_checkpoint(last_ckpt, map_location="cpu", weights_only=True)
    task.hparams.evaluation["max_parts"] = max_parts
    task.hparams.evaluation["resolution"] = 24
    task.hparams.evaluation["keypoint_fit"] = {"steps": 1, "fit_resolution": 24}
    task.on_test_epoch_start()
    for layer in (task._test_layer, task._fit_layer):
        live = layer.slot_weight > 0
        per_vertex = torch.bincount(layer.slot_vertex[live], minlength=layer.num_vertices)
        assert int(per_vertex.min()) == 1
        if max_parts == 1:
            assert int(per_vertex.max()) == 1
        else:
            assert int(per_vertex.max()) > 1
