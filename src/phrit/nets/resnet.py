"""A ResNet backbone in plain torch (He et al. 2016), of configurable depth and width.

torchvision does not import with this CPU torch and no pretrained weights can be downloaded,
so the image heads train this backbone from scratch. The layout is torchvision's ResNet
(7x7 stride-2 stem, 3x3 stride-2 max-pool, four stages at strides 4, 8, 16, 32; basic blocks
for depth 18 / 34, bottlenecks with expansion 4 for depth 50; stride on the 3x3 convolution,
"ResNet v1.5"), with every channel count multiplied by ``width`` (1.0 = the standard network,
0.25 = a quarter-width one that trains on a CPU).

Shape letters: ``B`` images, ``S`` input side (pixels), ``C`` :attr:`ResNet.out_channels`.
"""

from __future__ import annotations

from torch import Tensor, nn

__all__ = ["DEPTHS", "ResNet"]

#: blocks per stage, and whether the blocks are bottlenecks
DEPTHS = {18: ((2, 2, 2, 2), False), 34: ((3, 4, 6, 3), False), 50: ((3, 4, 6, 3), True)}


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with an identity (or 1x1 projection) shortcut."""

    expansion = 1

    def __init__(self, cin: int, planes: int, stride: int) -> None:
        super().__init__()
        cout = planes * self.expansion
        self.body = nn.Sequential(
            nn.Conv2d(cin, planes, 3, stride, 1, bias=False),
            nn.BatchNorm2d(planes),
            nn.ReLU(inplace=True),
            nn.Conv2d(planes, cout, 3, 1, 1, bias=False),
            nn.BatchNorm2d(cout),
        )
        self.shortcut = _shortcut(cin, cout, stride)
        nn.init.zeros_(self.body[-1].weight)  # each residual block starts as the identity

    def forward(self, x: Tensor) -> Tensor:
        return (self.body(x) + self.shortcut(x)).relu()


class Bottleneck(nn.Module):
    """1x1 - 3x3 (strided) - 1x1 convolutions, expansion 4."""

    expansion = 4

    def __init__(self, cin: int, planes: int, stride: int) -> None:
        super().__init__()
        cout = planes * self.expansion
        self.body = nn.Sequential(
            nn.Conv2d(cin, planes, 1, bias=False),
            nn.BatchNorm2d(planes),
            nn.ReLU(inplace=True),
            nn.Conv2d(planes, planes, 3, stride, 1, bias=False),
            nn.BatchNorm2d(planes),
            nn.ReLU(inplace=True),
            nn.Conv2d(planes, cout, 1, bias=False),
            nn.BatchNorm2d(cout),
        )
        self.shortcut = _shortcut(cin, cout, stride)
        nn.init.zeros_(self.body[-1].weight)

    def forward(self, x: Tensor) -> Tensor:
        return (self.body(x) + self.shortcut(x)).relu()


def _shortcut(cin: int, cout: int, stride: int) -> nn.Module:
    if stride == 1 and cin == cout:
        return nn.Identity()
    return nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))


class ResNet(nn.Module):
    """``images (B, 3, S, S) -> features (B, C, S/32, S/32)`` (``S`` a multiple of 32 gives
    exact sizes; others are floored stage by stage).

    Args:
        depth: 18, 34 or 50.
        width: channel multiplier (the stem has ``round(64 width)`` channels, stage ``k``
            ``round(64 width 2^k)`` planes); at least 4 planes everywhere.
    """

    def __init__(self, depth: int = 18, width: float = 1.0) -> None:
        super().__init__()
        if depth not in DEPTHS:
            raise ValueError(f"backbone.depth: expected one of {sorted(DEPTHS)}, got {depth}")
        if not width > 0:
            raise ValueError(f"backbone.width: expected > 0, got {width}")
        blocks, bottleneck = DEPTHS[depth]
        block = Bottleneck if bottleneck else BasicBlock
        base = max(4, round(64 * width))
        self.stem = nn.Sequential(
            nn.Conv2d(3, base, 7, 2, 3, bias=False),
            nn.BatchNorm2d(base),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(3, 2, 1),
        )
        stages, cin = [], base
        for k, n in enumerate(blocks):
            planes = max(4, round(64 * width * 2**k))
            layers = []
            for i in range(n):
                layers.append(block(cin, planes, 2 if (i == 0 and k > 0) else 1))
                cin = planes * block.expansion
            stages.append(nn.Sequential(*layers))
        self.stages = nn.Sequential(*stages)
        self.out_channels = cin
        for m in self.modules():
            if isinstance(m, nn.Conv2d) and m.weight.abs().sum() > 0:
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def forward(self, images: Tensor) -> Tensor:
        if images.ndim != 4 or images.shape[1] != 3:
            raise ValueError(f"images: expected (B, 3, S, S), got {tuple(images.shape)}")
        return self.stages(self.stem(images))
