"""Lightning callbacks of the training configs (``conf/callbacks/default.yaml``).

:class:`RNGState` makes a resumed run continue the interrupted one's random stream: the
checkpoint holds torch's (CPU and CUDA), NumPy's and Python's global RNG states as they were
when it was written, and they are restored when training restarts. Validation is run with the
RNG state put back afterwards, so a validation -- including one a resumed run skips because the
checkpoint was written just before it -- never shifts the training stream. With the training
loader's own state (:class:`phrit.data.sampling.ResumableLoader`), a killed and resumed run
trains on the same batches with the same draws as an uninterrupted one.

:class:`AtomicCheckpointIO` (the trainer's checkpoint writer in :func:`phrit.train.train`)
writes each checkpoint to a temporary file beside it and renames it into place
(:mod:`phrit.atomic`): a process killed while writing ``last.ckpt`` leaves the previous one.
Lightning's own writer goes through the system temporary folder, and a rename from there is a
copy -- not atomic -- when that folder is on another file system.
"""

from __future__ import annotations

import random

import lightning as L
import numpy as np
import torch
from lightning.pytorch.plugins.io import TorchCheckpointIO

from phrit.atomic import atomic_open

__all__ = ["AtomicCheckpointIO", "RNGState", "get_rng_states", "set_rng_states"]


def get_rng_states() -> dict:
    """Global RNG states as tensors and plain Python values (``torch.load(weights_only=True)``
    reads them back)."""
    kind, keys, pos, has_gauss, gauss = np.random.get_state()  # noqa: NPY002 (the global one)
    version, state, gauss_next = random.getstate()
    out = {
        "torch": torch.get_rng_state(),
        "numpy": {"kind": str(kind), "keys": torch.from_numpy(keys.astype(np.int64)),
                  "pos": int(pos), "has_gauss": int(has_gauss), "gauss": float(gauss)},
        "python": {"version": int(version), "state": list(state), "gauss_next": gauss_next},
    }  # fmt: skip
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        out["cuda"] = torch.cuda.get_rng_state_all()
    return out


def set_rng_states(states: dict) -> None:
    """Restore what :func:`get_rng_states` returned."""
    torch.set_rng_state(states["torch"].cpu())
    n = states["numpy"]
    keys = n["keys"].cpu().numpy().astype(np.uint32)
    np.random.set_state((n["kind"], keys, n["pos"], n["has_gauss"], n["gauss"]))  # noqa: NPY002
    p = states["python"]
    random.setstate((p["version"], tuple(p["state"]), p["gauss_next"]))
    if "cuda" in states and torch.cuda.is_available():
        cuda = [s.cpu() for s in states["cuda"]]
        if len(cuda) == torch.cuda.device_count():
            torch.cuda.set_rng_state_all(cuda)


class RNGState(L.Callback):
    """Global RNG states in the checkpoint, restored on resume; validation RNG-neutral."""

    def __init__(self) -> None:
        self._to_restore: dict | None = None
        self._before_validation: dict | None = None

    def state_dict(self) -> dict:
        return {"rng": get_rng_states()}

    def load_state_dict(self, state_dict: dict) -> None:
        # applied at train start: after set-up (which builds and initialises the networks),
        # the sanity check and the training loader, exactly where the interrupted run went on
        self._to_restore = state_dict.get("rng")

    def on_train_start(self, trainer, pl_module) -> None:
        if self._to_restore is not None:
            set_rng_states(self._to_restore)
            self._to_restore = None

    def on_validation_start(self, trainer, pl_module) -> None:
        self._before_validation = get_rng_states()

    def on_validation_end(self, trainer, pl_module) -> None:
        if self._before_validation is not None:
            set_rng_states(self._before_validation)
            self._before_validation = None


class AtomicCheckpointIO(TorchCheckpointIO):
    """:class:`~lightning.pytorch.plugins.io.TorchCheckpointIO` with atomic local writes."""

    def save_checkpoint(self, checkpoint: dict, path, storage_options=None) -> None:
        if storage_options is not None or "://" in str(path):  # remote: Lightning's writer
            return super().save_checkpoint(checkpoint, path, storage_options)
        with atomic_open(path, "wb") as fh:
            torch.save(checkpoint, fh)
