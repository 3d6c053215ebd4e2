"""Training loaders that resume exactly, mid-epoch included.

A training loader's randomness is the order of the scans and the points drawn for each sample.
Both are functions of a counter here, not of a stream: epoch ``e`` visits the scans in the
order ``randperm(n)`` under ``seed + e`` (:class:`torch.utils.data.DistributedSampler`'s rule,
so DDP ranks split it as usual), and the sampler hands the dataset *keys*
``(index, seed, epoch)`` instead of bare indices, from which the sample draws its points
(:func:`phrit.data.scans.sample_rng`). Nothing depends on which process, worker or prefetch
queue produced a sample, or on torch's global RNG.

:class:`ResumableLoader` is a :class:`torch.utils.data.DataLoader` with Lightning's
``state_dict`` / ``load_state_dict`` interface: the checkpoint keeps the seed, the epoch and the
batches already handed out in it, and a resumed run skips those batches of that epoch's order,
so the rest of the epoch is the batches the interrupted run would have trained on. The seed is
drawn once from torch's RNG (which ``seed_everything`` seeds) when the loader is first built.
"""

from __future__ import annotations

import torch
from torch.utils.data import DataLoader, DistributedSampler

__all__ = ["ResumableLoader", "ResumableSampler", "loader_generator", "sample_key"]


def sample_key(key) -> tuple[int, tuple[int, ...]]:
    """A dataset index, or a :class:`ResumableSampler` key ``(index, seed, epoch)`` ->
    ``(index, draw)`` where ``draw`` (``()`` for a bare index) names the sample's draw."""
    if isinstance(key, tuple | list):
        return int(key[0]), tuple(int(k) for k in key[1:])
    return int(key), ()


def loader_generator(seed: int = 0) -> torch.Generator:
    """A DataLoader's own generator: creating its iterator (which draws the workers' base seed)
    then leaves torch's global RNG untouched, so validating or resuming does not shift it."""
    return torch.Generator().manual_seed(int(seed))


class ResumableSampler(DistributedSampler):
    """Shuffled keys ``(index, seed, epoch)``: each epoch's order from ``seed + epoch``.

    One process by default (``num_replicas=1``); with DDP each rank gets its share, as
    :class:`~torch.utils.data.DistributedSampler` (Lightning then keeps this sampler).
    :meth:`skip_on_resume` drops the first items of one epoch, once.
    """

    def __init__(self, dataset, seed: int, num_replicas: int = 1, rank: int = 0) -> None:
        super().__init__(
            dataset,
            num_replicas=num_replicas,
            rank=rank,
            shuffle=True,
            seed=int(seed),
            drop_last=False,
        )
        self._skip: tuple[int, int] | None = None

    def skip_on_resume(self, epoch: int, items: int) -> None:
        """The next pass over ``epoch`` starts after its first ``items`` keys (of this rank)."""
        self._skip = (int(epoch), int(items))

    def __iter__(self):
        indices = list(super().__iter__())
        start = 0
        if self._skip is not None:
            epoch, items = self._skip
            self._skip = None
            if epoch == self.epoch:
                start = min(items, len(indices))
        return iter([(i, self.seed, self.epoch) for i in indices[start:]])


class ResumableLoader(DataLoader):
    """The training DataLoader: shuffled by a :class:`ResumableSampler` (pass it as
    ``sampler``), with its position in ``state_dict()`` for Lightning's checkpoints."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        if not isinstance(self.sampler, ResumableSampler):
            raise TypeError(
                f"ResumableLoader: expected a ResumableSampler, got {type(self.sampler).__name__}"
            )
        self._batches = 0

    def __iter__(self):
        self._batches = 0
        return self._counted(super().__iter__())

    def _counted(self, iterator):
        for batch in iterator:
            self._batches += 1
            yield batch

    def state_dict(self) -> dict:
        """Seed, epoch and the batches handed out in it (by the main process: the workers'
        prefetched batches are not counted)."""
        return {
            "seed": int(self.sampler.seed),
            "epoch": int(self.sampler.epoch),
            "batches": int(self._batches),
        }

    def load_state_dict(self, state: dict) -> None:
        epoch, items = int(state["epoch"]), int(state["batches"]) * self.batch_size
        if items >= len(self.sampler):  # the epoch was over: the run goes on with the next one
            epoch, items = epoch + 1, 0
        self.sampler.seed = int(state["seed"])
        # set now, not only when Lightning sets the epoch: with workers, the iterator that
        # Lightning creates before that already takes its first indices from the sampler
        self.sampler.set_epoch(epoch)
        self.sampler.skip_on_resume(epoch, items)
