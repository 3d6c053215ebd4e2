"""Killed and resumed training: the same final metrics and weights as one uninterrupted run.

The tiny config has 3 training scans in batches of 2 (2 batches an epoch) and validates every
epoch, so a 5-step run validates after steps 2 and 4; a checkpoint is written after every step.
"""

from __future__ import annotations

from pathlib import Path

import lightning as L
import numpy as np
import pytest
import torch

from phrit.callbacks import get_rng_states, set_rng_states
from phrit.data.sampling import ResumableLoader, ResumableSampler, sample_key
from phrit.train import build_task, train
from tests.helpers import compose_train

STEPS = 5
RESUME = [
    f"trainer.max_steps={STEPS}",
    "trainer.check_val_every_n_epoch=1",
    "callbacks.model_checkpoint.every_n_train_steps=1",
    "callbacks.model_checkpoint.save_top_k=-1",
    "callbacks.validation_meshes.num_hands=0",
    "test=false",
]


class Killed(Exception):
    """Stands for the process being killed."""


class KillAtStep(L.Callback):
    """Dies at the start of the step after ``step`` (its checkpoint already written)."""

    def __init__(self, step: int) -> None:
        self.step = step

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        if trainer.global_step >= self.step:
            raise Killed(f"killed after step {self.step}")


def _weights(ckpt: Path) -> dict:
    return torch.load(ckpt, weights_only=True)["state_dict"]


def _assert_same_run(resumed: dict, reference: dict, resumed_dir: Path, reference_dir: Path):
    a, b = reference["metrics"], resumed["metrics"]
    assert a.keys() == b.keys()
    assert {k for k in a if k.startswith("val/v2s")}, "no validation metric to compare"
    differ = {k: (a[k], b[k]) for k in a if a[k] != b[k]}
    assert not differ, f"{len(differ)} of {len(a)} metrics differ: {differ}"
    wa = _weights(reference_dir / "checkpoints" / "last.ckpt")
    wb = _weights(resumed_dir / "checkpoints" / "last.ckpt")
    assert wa.keys() == wb.keys()
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    state = torch.load(resumed_dir / "checkpoints" / "last.ckpt", weights_only=True)
    assert state["global_step"] == STEPS


@pytest.fixture(scope="module")
def uninterrupted(tiny_world, tmp_path_factory):
    out = tmp_path_factory.mktemp("uninterrupted")
    return out, train(compose_train(tiny_world, out, RESUME))


def test_killed_after_a_validation_and_resumed_mid_epoch_matches(
    uninterrupted, tiny_world, tmp_path
):
    ref_dir, reference = uninterrupted
    killed = tmp_path / "killed"
    kill = [f"+callbacks.kill._target_={__name__}.KillAtStep", "+callbacks.kill.step=3"]
    with pytest.raises(Killed):
        train(compose_train(tiny_world, killed, RESUME + kill))
    ckpt = killed / "checkpoints" / "last.ckpt"
    state = torch.load(ckpt, weights_only=True)
    # written after the validation of step 2, in the middle of the second epoch
    loops = state["loops"]["fit_loop"]
    assert state["global_step"] == 3
    assert loops["epoch_loop.val_loop.batch_progress"]["current"]["completed"] == 1
    (loader,) = loops["state_dict"]["combined_loader"]
    assert (loader["epoch"], loader["batches"]) == (1, 1)
    assert "RNGState" in state["callbacks"]
    assert not [k for k in state["state_dict"] if not k.startswith("network.")]
    resumed = tmp_path / "resumed"
    result = train(compose_train(tiny_world, resumed, RESUME + [f"ckpt_path={ckpt}"]))
    _assert_same_run(result, reference, resumed, ref_dir)


def test_resumed_from_the_end_of_an_epoch_before_its_validation_matches(
    uninterrupted, tiny_world, tmp_path
):
    # step 2 ends the first epoch; its checkpoint is written before that epoch's validation,
    # which the resumed run skips (validation leaves the RNG as it found it)
    ref_dir, reference = uninterrupted
    ckpt = ref_dir / "checkpoints" / "step000002.ckpt"
    result = train(compose_train(tiny_world, tmp_path, RESUME + [f"ckpt_path={ckpt}"]))
    _assert_same_run(result, reference, tmp_path, ref_dir)


def test_validation_and_test_layers_are_not_in_the_state_dict(tiny_world, tmp_path):
    task = build_task(compose_train(tiny_world, tmp_path, ["task.num_identities=2"]).task)
    task._val_layer = torch.nn.Linear(2, 2)
    task._test_layer = torch.nn.Linear(2, 2)
    assert not any(k.startswith(("_val_layer", "_test_layer")) for k in task.state_dict())
    assert {n.split(".")[0] for n, _ in task.named_modules()} == {"", "network"}
    # a checkpoint written before the fix still loads: the stray keys are dropped
    ckpt = {"state_dict": {"network.x": torch.zeros(1), "_val_layer.canonical_vertices": 0,
                           "_test_layer.network.x": 0}}  # fmt: skip
    task.on_load_checkpoint(ckpt)
    assert list(ckpt["state_dict"]) == ["network.x"]


def test_rng_states_round_trip_through_a_weights_only_checkpoint(tmp_path):
    import random

    torch.manual_seed(3)
    np.random.seed(3)  # noqa: NPY002 (the global state is what is saved)
    random.seed(3)
    torch.save({"rng": get_rng_states()}, tmp_path / "rng.pt")
    want = (torch.rand(4), np.random.rand(4), random.random())  # noqa: NPY002
    set_rng_states(torch.load(tmp_path / "rng.pt", weights_only=True)["rng"])
    got = (torch.rand(4), np.random.rand(4), random.random())  # noqa: NPY002
    assert torch.equal(want[0], got[0]) and np.array_equal(want[1], got[1])
    assert want[2] == got[2]


class _Keys(torch.utils.data.Dataset):
    """Returns the keys it is asked for."""

    def __len__(self) -> int:
        return 7

    def __getitem__(self, key):
        return key


def test_loader_resumes_mid_epoch_with_the_same_keys():
    data = _Keys()
    first = ResumableLoader(data, sampler=ResumableSampler(data, seed=11), batch_size=2,
                            collate_fn=list)  # fmt: skip
    first.sampler.set_epoch(3)
    batches = list(first)
    it = iter(first)
    next(it), next(it)
    state = first.state_dict()
    assert state == {"seed": 11, "epoch": 3, "batches": 2}
    again = ResumableLoader(data, sampler=ResumableSampler(data, seed=0), batch_size=2,
                            collate_fn=list)  # fmt: skip
    again.load_state_dict(state)
    # no set_epoch before iterating: with workers, Lightning's first iterator after a resume
    # takes its indices before it sets the epoch
    assert list(again) == batches[2:]
    assert list(again) == batches  # the skip applies to one pass only
    assert all(k[1:] == (11, 3) for b in batches for k in b)
    assert sorted(sample_key(k)[0] for b in batches for k in b) == list(range(7))
    # another epoch is another order (and another draw for each sample)
    again.sampler.set_epoch(4)
    assert list(again) != batches
    # a checkpoint at the end of an epoch resumes at the start of the next one
    done = ResumableLoader(data, sampler=ResumableSampler(data, seed=0), batch_size=2,
                           collate_fn=list)  # fmt: skip
    done.load_state_dict({"seed": 11, "epoch": 3, "batches": 4})
    first.sampler.set_epoch(4)
    assert list(done) == list(first)


@pytest.mark.slow
def test_resume_with_loader_workers_matches(tiny_world, tmp_path):
    workers = [*RESUME, "data.num_workers=2"]
    reference = train(compose_train(tiny_world, tmp_path / "full", workers))
    ckpt = tmp_path / "full" / "checkpoints" / "step000003.ckpt"
    resume = [*workers, f"ckpt_path={ckpt}"]
    result = train(compose_train(tiny_world, tmp_path / "resumed", resume))
    _assert_same_run(result, reference, tmp_path / "resumed", tmp_path / "full")
