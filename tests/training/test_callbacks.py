"""Lightning callbacks and the RNG state they save (phrit.training.callbacks)."""

from __future__ import annotations

import numpy as np
import torch

from phrit.training.callbacks import get_rng_states, set_rng_states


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


def test_wall_clock_is_unknown_after_a_resume_from_a_checkpoint_without_one():
    from types import SimpleNamespace

    from phrit.training.callbacks import WallClock

    fresh = WallClock()
    fresh.on_fit_start(SimpleNamespace(ckpt_path=None), None)
    assert fresh.known
    resumed = WallClock()
    resumed.on_fit_start(SimpleNamespace(ckpt_path="old.ckpt"), None)
    assert not resumed.known  # the checkpoint had no WallClock state to restore
    restored = WallClock()
    restored.load_state_dict({"seconds": 12.5})
    restored.on_fit_start(SimpleNamespace(ckpt_path="new.ckpt"), None)
    assert restored.known and restored.elapsed() == 12.5
