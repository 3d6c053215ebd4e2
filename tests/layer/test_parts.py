"""The part-grouped layout (phrit.layer.parts)."""

from __future__ import annotations

import pytest
import torch

from phrit.layer.parts import gather_grouped, group_by_part, part_area_weights


def test_group_by_part_known_layout():
    parts = torch.tensor([[0, 2, 2, 1, 2, 0], [1, 1, 1, 1, 1, 1]])
    index, mask = group_by_part(parts, num_parts=3, cap=2)
    assert index.shape == mask.shape == (2, 3, 2)
    assert mask.sum(-1).tolist() == [[2, 1, 2], [0, 2, 0]]
    for b in range(2):
        for p in range(3):
            picked = index[b, p][mask[b, p]]
            assert (parts[b, picked] == p).all()
            assert len(set(picked.tolist())) == len(picked)
    values = torch.arange(12.0).reshape(2, 6, 1)
    grouped = gather_grouped(values, index)
    assert grouped.shape == (2, 3, 2, 1)
    assert torch.equal(grouped[0, 1, 0, 0], values[0, 3, 0])  # part 1's only point


def test_part_area_weights_restore_each_parts_share():
    # 90 palm points capped at 10, 10 finger points all kept: the weighted mean of a value that
    # is 1 on the palm and 0 elsewhere must be the palm's true share, 0.9 (uniform: 0.5)
    parts = torch.cat([torch.zeros(90, dtype=torch.long), torch.ones(10, dtype=torch.long)])[None]
    index, mask = group_by_part(parts, num_parts=3, cap=10)
    weight = part_area_weights(parts, mask)
    assert weight.shape == mask.shape and (weight[~mask] == 0).all()
    assert weight[0, 0][mask[0, 0]].tolist() == [9.0] * 10
    assert weight[0, 1][mask[0, 1]].tolist() == [1.0] * 10
    on_palm = (gather_grouped(parts[..., None].float(), index)[..., 0] == 0).float()
    from phrit.training.losses import masked_mean

    assert masked_mean(on_palm, weight).item() == pytest.approx(0.9)
    assert masked_mean(on_palm, mask).item() == pytest.approx(0.5)


def test_group_by_part_rejects_bad_labels():
    with pytest.raises(ValueError, match="labels"):
        group_by_part(torch.tensor([[0, 5]]), num_parts=3, cap=2)
