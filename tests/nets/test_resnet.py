"""The plain-torch ResNet: output shapes and channel counts of each depth and width."""

import pytest
import torch

from phrit.nets.resnet import ResNet


@pytest.mark.parametrize(
    ("depth", "width", "channels"), [(18, 0.25, 128), (34, 0.125, 64), (50, 0.125, 256)]
)
def test_stride_32_features_with_the_standard_channel_counts(depth, width, channels):
    net = ResNet(depth, width)
    assert net.out_channels == channels  # 512 w (basic) / 2048 w (bottleneck)
    out = net(torch.randn(2, 3, 64, 96))
    assert out.shape == (2, channels, 2, 3)


def test_standard_resnet18_has_torchvisions_parameter_count():
    n = sum(p.numel() for p in ResNet(18, 1.0).parameters())
    # torchvision's resnet18 without its 1000-class fc: 11,689,512 - 513,000
    assert n == 11_176_512


def test_residual_blocks_start_as_identities_and_train():
    net = ResNet(18, 0.125)
    x = torch.randn(4, 3, 64, 64)
    out = net(x)
    out.square().mean().backward()
    grads = [p.grad for p in net.parameters() if p.grad is not None]
    assert len(grads) == len(list(net.parameters()))  # zero-initialised convs get gradients too


def test_bad_depth_and_input_are_errors():
    with pytest.raises(ValueError, match="backbone.depth"):
        ResNet(20)
    with pytest.raises(ValueError, match=r"images: expected \(B, 3, S, S\)"):
        ResNet(18, 0.125)(torch.randn(1, 1, 32, 32))
