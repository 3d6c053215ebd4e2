"""The image heads' loss terms: known answers."""

import pytest
import torch

from phrit.training.image_objectives import chamfer, depth_points, masked_l1, nearest_distance


def test_masked_l1_averages_valid_points_only():
    pred = torch.zeros(1, 3, 3)
    target = torch.tensor([[[1.0, 0, 0], [0, 2, 2], [5, 5, 5]]])
    assert float(masked_l1(pred, target)) == pytest.approx((1 + 4 + 15) / 3)
    valid = torch.tensor([[True, True, False]])
    assert float(masked_l1(pred, target, valid)) == pytest.approx(2.5)


def test_chamfer_and_nearest_distance():
    a = torch.tensor([[[0.0, 0, 0], [1, 0, 0]]])
    assert float(chamfer(a, a)) == 0.0
    b = torch.tensor([[[0.0, 0, 1], [1, 0, 1], [5, 0, 1]]])
    # a -> b: 1, 1; b -> a: 1, 1, sqrt(16 + 1)
    assert float(chamfer(a, b)) == pytest.approx(0.5 * (1.0 + (2 + 17**0.5) / 3))
    valid = torch.tensor([[True, True, False]])
    assert float(nearest_distance(b, a, valid)) == pytest.approx(1.0)


def test_depth_points_back_project_the_hand_pixels():
    K = torch.tensor([[[100.0, 0, 3.5], [0, 100, 3.5], [0, 0, 1]]]).repeat(2, 1, 1)
    depth = torch.zeros(2, 1, 8, 8)
    depth[0, 0, 2, 6] = 0.5  # row 2, column 6
    pts, ok = depth_points(depth, None, K, 5)
    assert ok[0].all() and not ok[1].any()  # the second image has no hand pixel
    expected = torch.tensor([(6 - 3.5) * 0.5 / 100, (2 - 3.5) * 0.5 / 100, 0.5])
    assert torch.allclose(pts[0], expected.expand(5, 3))
    mask = torch.zeros(2, 1, 8, 8)
    _, ok = depth_points(depth, mask, K, 3)
    assert not ok.any()  # masked out
