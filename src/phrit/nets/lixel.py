"""The I2L-MeshNet-style lixel stage (Moon & Lee 2020): 1D heatmaps per axis + soft-argmax.

Shape letters: ``B`` images, ``C`` feature channels, ``H = W`` heatmap side (bins of the x / y
axes), ``D`` depth bins, ``P`` points (21 keypoints for the pose stage, the mesh's vertices for
the lixel mesh head), ``S`` crop side (pixels).

* :class:`Upsampler`: the backbone's stride-32 features up to stride ``32 / 2^n`` by ``n``
  4x4 stride-2 transposed convolutions (I2L's PoseNet / MeshNet deconvolutions).
* :class:`LixelHead`: per point, an x heatmap from the features averaged over rows, a y heatmap
  averaged over columns (a 1x1 1D convolution each: bin ``w`` sees column ``w`` only, I2L's
  inductive bias), and a depth heatmap of ``D`` bins from the globally pooled features; each is
  a softmax, and the position is its expectation (:func:`soft_argmax_1d`). Returned in *lixel
  coordinates*: ``u, v`` in [0, 1] (fractions of the crop side, pixel centres at
  ``(i + 0.5) / W``) and ``z`` in [-1, 1] (root-relative depth over ``depth_range``; the
  caller scales it).
* :func:`lixel_to_camera`: lixel coordinates -> the crop camera's frame, metres, given the crop's
  intrinsics and the root's depth: ``Z = Z_root + z depth_range``,
  ``X = (u S - 0.5 - c_x) Z / f_x`` (pixel centres at integers, as ``K_crop``).
* :func:`root_depth`: RootNet's (Moon et al. 2019) depth prior ``k = f A / S`` (``A`` the
  nominal metric side of the crop) times ``exp(δ)``, ``δ`` a network output.

Choices (I2L leaves them open or they differ here): the x / y heatmaps span the crop exactly
(I2L: the same); the depth heatmap spans ``±depth_range`` around the root (I2L: a fixed
metric range too). Heatmaps are returned with the positions for visualisation.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

__all__ = [
    "LixelHead",
    "LixelOutput",
    "Upsampler",
    "camera_to_lixel",
    "lixel_to_camera",
    "root_depth",
    "soft_argmax_1d",
]


def soft_argmax_1d(logits: Tensor) -> Tensor:
    """Expected bin index of ``softmax(logits)`` along the last axis: ``(..., N) -> (...)``,
    in [0, N - 1] (a delta at bin ``i`` gives ``i``)."""
    prob = logits.softmax(-1)
    bins = torch.arange(logits.shape[-1], dtype=prob.dtype, device=prob.device)
    return (prob * bins).sum(-1)


class Upsampler(nn.Sequential):
    """``(B, C_in, h, w) -> (B, channels, h 2^n, w 2^n)`` for ``n = len(layers)`` transposed
    convolutions (4x4, stride 2) with BatchNorm and ReLU; ``layers`` their channel counts."""

    def __init__(self, in_channels: int, layers: tuple[int, ...] = (256, 256, 256)) -> None:
        mods, cin = [], in_channels
        for c in layers:
            mods += [
                nn.ConvTranspose2d(cin, c, 4, 2, 1, bias=False),
                nn.BatchNorm2d(c),
                nn.ReLU(inplace=True),
            ]
            cin = c
        super().__init__(*mods)
        self.out_channels = cin


@dataclass
class LixelOutput:
    """``position (B, P, 3)`` lixel coordinates (u, v in [0, 1], z in [-1, 1]); the heatmaps
    ``hx (B, P, W)``, ``hy (B, P, H)``, ``hz (B, P, D)`` (probabilities)."""

    position: Tensor
    hx: Tensor
    hy: Tensor
    hz: Tensor


class LixelHead(nn.Module):
    """``features (B, C, H, W) -> LixelOutput`` for ``num_points`` points (module docstring).

    Args:
        in_channels: C. num_points: P. depth_bins: D.
    """

    def __init__(self, in_channels: int, num_points: int, depth_bins: int = 64) -> None:
        super().__init__()
        self.num_points, self.depth_bins = int(num_points), int(depth_bins)
        self.conv_x = nn.Conv1d(in_channels, num_points, 1)
        self.conv_y = nn.Conv1d(in_channels, num_points, 1)
        self.fc_z = nn.Linear(in_channels, num_points * depth_bins)

    def forward(self, features: Tensor) -> LixelOutput:
        lx = self.conv_x(features.mean(2))  # (B, P, W)
        ly = self.conv_y(features.mean(3))  # (B, P, H)
        lz = self.fc_z(features.mean((2, 3))).view(-1, self.num_points, self.depth_bins)
        u = (soft_argmax_1d(lx) + 0.5) / lx.shape[-1]
        v = (soft_argmax_1d(ly) + 0.5) / ly.shape[-1]
        z = soft_argmax_1d(lz) / (self.depth_bins - 1) * 2.0 - 1.0
        position = torch.stack([u, v, z], -1)
        return LixelOutput(position, lx.softmax(-1), ly.softmax(-1), lz.softmax(-1))


def lixel_to_camera(
    lixel: Tensor, K: Tensor, size: int, z_root: Tensor, depth_range: float
) -> Tensor:
    """Lixel coordinates ``(B, P, 3)`` -> points ``(B, P, 3)`` in the crop camera, metres.

    ``K (B, 3, 3)`` the crop's intrinsics, ``size`` its side S, ``z_root (B,)`` the root's
    depth (metres), ``depth_range`` the metres of z = 1 (module docstring)."""
    u = lixel[..., 0] * size - 0.5
    v = lixel[..., 1] * size - 0.5
    depth = z_root[:, None] + lixel[..., 2] * depth_range
    x = (u - K[:, None, 0, 2]) * depth / K[:, None, 0, 0]
    y = (v - K[:, None, 1, 2]) * depth / K[:, None, 1, 1]
    return torch.stack([x, y, depth], -1)


def camera_to_lixel(points: Tensor, K: Tensor, size: int, z_root: Tensor, depth_range: float):
    """The inverse of :func:`lixel_to_camera`: ``(B, P, 3)`` camera points -> lixel."""
    p = points @ K.transpose(1, 2)
    u = (p[..., 0] / p[..., 2] + 0.5) / size
    v = (p[..., 1] / p[..., 2] + 0.5) / size
    z = (points[..., 2] - z_root[:, None]) / depth_range
    return torch.stack([u, v, z], -1)


def root_depth(delta: Tensor, K: Tensor, size: int, crop_metres: float) -> Tensor:
    """``(B,)`` root depth ``k exp(delta)``, ``k = sqrt(f_x f_y) crop_metres / size``: the depth
    at which ``crop_metres`` fill the crop (RootNet's k-value for the fixed crop area)."""
    f = (K[:, 0, 0] * K[:, 1, 1]).sqrt()
    return f * crop_metres / size * delta.exp()
