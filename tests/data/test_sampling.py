"""The resumable sampler and loader: per-sample keys, mid-epoch resume (phrit.data.sampling)."""

from __future__ import annotations

import torch

from phrit.data.sampling import ResumableLoader, ResumableSampler, sample_key


class _Keys(torch.utils.data.Dataset):
    """Returns the keys it is asked for."""

    def __len__(self) -> int:
        return 7

    def __getitem__(self, key):
        return key


def test_loader_resumes_mid_epoch_with_the_same_keys():
    data = _Keys()
    first = ResumableLoader(
        data, sampler=ResumableSampler(data, seed=11), batch_size=2, collate_fn=list
    )
    first.sampler.set_epoch(3)
    batches = list(first)
    it = iter(first)
    next(it), next(it)
    state = first.state_dict()
    assert state == {"seed": 11, "epoch": 3, "batches": 2}
    again = ResumableLoader(
        data, sampler=ResumableSampler(data, seed=0), batch_size=2, collate_fn=list
    )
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
    done = ResumableLoader(
        data, sampler=ResumableSampler(data, seed=0), batch_size=2, collate_fn=list
    )
    done.load_state_dict({"seed": 11, "epoch": 3, "batches": 4})
    first.sampler.set_epoch(4)
    assert list(done) == list(first)
