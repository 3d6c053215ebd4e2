"""The lixel stage: soft-argmax, heatmap axes, the camera round trip, the root-depth prior."""

import pytest
import torch

from phrit.nets.lixel import (
    LixelHead,
    Upsampler,
    camera_to_lixel,
    lixel_to_camera,
    root_depth,
    soft_argmax_1d,
)


def test_soft_argmax_of_a_delta_is_its_bin():
    logits = torch.full((3, 10), -1e4)
    for row, i in enumerate([0, 4, 9]):
        logits[row, i] = 0.0
    assert soft_argmax_1d(logits).tolist() == pytest.approx([0.0, 4.0, 9.0])


def test_soft_argmax_of_a_symmetric_pair_is_between_them_and_uniform_is_the_centre():
    logits = torch.full((2, 8), -1e4)
    logits[0, 2] = logits[0, 5] = 0.0
    logits[1] = 0.0
    assert soft_argmax_1d(logits).tolist() == pytest.approx([3.5, 3.5])


def test_lixel_head_reads_x_from_columns_and_y_from_rows():
    """A feature bump at column 5, row 2 of an 8x8 map: a head whose x / y convolutions pick
    that channel (large weight) puts the point there."""
    head = LixelHead(in_channels=1, num_points=1, depth_bins=4)
    with torch.no_grad():
        for conv in (head.conv_x, head.conv_y):
            conv.weight.fill_(200.0)
            conv.bias.zero_()
    feat = torch.zeros(1, 1, 8, 8)
    feat[0, 0, 2, 5] = 1.0
    out = head(feat)
    u, v, z = out.position[0, 0].tolist()
    assert u == pytest.approx((5 + 0.5) / 8, abs=1e-3)
    assert v == pytest.approx((2 + 0.5) / 8, abs=1e-3)
    assert -1.0 <= z <= 1.0
    assert out.hx.shape == (1, 1, 8) and out.hz.shape == (1, 1, 4)
    assert torch.allclose(out.hx.sum(-1), torch.ones(1, 1))


def test_upsampler_doubles_per_layer():
    up = Upsampler(16, (8, 8))
    assert up(torch.randn(2, 16, 3, 3)).shape == (2, 8, 12, 12) and up.out_channels == 8


def test_lixel_to_camera_inverts_the_projection():
    torch.manual_seed(0)
    K = torch.tensor([[[300.0, 0, 60], [0, 310, 66], [0, 0, 1]]]).repeat(2, 1, 1)
    pts = torch.randn(2, 21, 3) * 0.03 + torch.tensor([0.01, -0.02, 0.5])
    z_root = pts[:, 0, 2]
    lix = camera_to_lixel(pts, K, 128, z_root, 0.2)
    assert torch.allclose(lix[:, 0, 2], torch.zeros(2))
    back = lixel_to_camera(lix, K, 128, z_root, 0.2)
    assert torch.allclose(back, pts, atol=1e-6)
    # the pixel centre convention: a point on the optical axis sits at pixel c
    on_axis = torch.tensor([[[0.0, 0.0, 0.4]]]).repeat(2, 1, 1)
    uv = camera_to_lixel(on_axis, K, 128, z_root, 0.2)[0, 0, :2] * 128 - 0.5
    assert uv.tolist() == pytest.approx([60.0, 66.0])


def test_root_depth_prior_is_the_depth_where_the_crop_spans_its_metres():
    K = torch.tensor([[[256.0, 0, 63.5], [0, 256, 63.5], [0, 0, 1]]])
    z = root_depth(torch.zeros(1), K, 128, 0.2)
    assert float(z) == pytest.approx(0.4)  # 128 px at f = 256 px span 0.2 m at 0.4 m
    assert float(root_depth(torch.log(torch.tensor([1.5])), K, 128, 0.2)) == pytest.approx(0.6)
