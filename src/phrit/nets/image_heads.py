"""The image pipeline's pose stage and its four mesh heads (paper §4.3, I2L-MeshNet pipeline).

Pure ``nn.Module`` classes, no Lightning; the task (:mod:`phrit.tasks.image_recon`) builds
them from config. Everything is in the *crop camera's frame*, metres (the crop is a virtual
pinhole camera, :mod:`phrit.data.images`).

Shape letters: ``B`` images, ``C`` backbone channels, ``H = W`` heatmap side, ``V`` mesh
vertices (778 on the MANO-format topology, the canonical mesh's count for ``phrit_high``),
``T`` the MANO-format template's vertices, ``K = 21`` keypoints (OpenPose order), ``S``
crop side.

* :class:`PoseStage` (I2L's PoseNet): the backbone's features upsampled, 21 lixel keypoints
  (:mod:`phrit.nets.lixel`) and the root (wrist) depth from RootNet's prior; the keypoints
  in the camera, :class:`PoseOutput`.
* Heads, each ``head(features, pose, K, size, is_left) -> HeadOutput``:

  - :class:`ManoHead` (``head=mano``): a two-layer MLP of [pooled features, root-relative
    pose-stage keypoints] -> 16 6D rotations (Zhou et al. 2019; Gram-Schmidt to matrices, then
    axis-angle for the layer) + betas -> the MANO-format LBS layer (:class:`phrit.mano.ManoLayer`,
    ``pose=`` the full pose); the mesh is moved so that its wrist is the pose stage's.
  - :class:`PhritHead` (``head=phrit_low`` / ``phrit_high``): the same MLP inputs; one
    two-layer MLP predicts the skeleton *as offsets from the template skeleton* (placed at the
    pose stage's wrist, mirrored for left hands; last layer zero-initialised, so the first
    predictions are the template's skeleton, never degenerate), a second one the shape code
    γ as an offset from the mean trained code; both into the frozen PHRIT layer
    (:class:`phrit.layer.model.HandModel`). ``phrit_low`` evaluates the layer at the MANO-format
    template's vertices (the paper's "replace our template with the MANO template"): the same
    topology as the ground truth. ``phrit_high`` at the layer's own high-resolution canonical
    mesh; its :attr:`HeadOutput.template_vertices` are the posed mesh read at each template
    vertex's closest canonical point (:func:`template_correspondence`), which is what FreiHAND
    is scored on.
  - :class:`LixelMeshHead` (``head=lixel_mesh``, I2L's MeshNet, the reference row): its own
    upsampling of the backbone's features, concatenated with the pose stage's 2D keypoint
    heatmaps (outer products of the x and y heatmaps), into one lixel heatmap triple per
    vertex of the MANO-format topology; keypoints = ``J_regressor`` joints + tip vertices of
    the predicted mesh (I2L's joints-from-mesh).

* :func:`replace_degenerate`: skeletons the skeleton code cannot handle (a bone under 2 mm,
  collinear palmar bones, a folded finger; NaN) are replaced, per sample, by the template
  skeleton before the PHRIT layer, so a bad prediction early in training costs a sample's
  mesh loss, never the run.

Choices: I2L's MeshNet is a second ResNet; here it shares the backbone (one ResNet per head,
not two: the CPU budget), and its normal / edge-length losses are left out (the task's
losses: per-vertex L1, keypoint L1, lixel L1). The MANO and PHRIT heads see the same inputs
through MLPs of the same width, so the two layers are compared under one backbone, data and
schedule.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor, nn

from phrit.conventions import MANO21_TO_OPENPOSE, NUM_KEYPOINTS
from phrit.geometry.transforms import matrix_to_axis_angle
from phrit.layer.skeleton import mirror_keypoints, validate_keypoints
from phrit.nets.lixel import LixelHead, LixelOutput, Upsampler, lixel_to_camera, root_depth

__all__ = [
    "HeadOutput",
    "LixelMeshHead",
    "ManoHead",
    "PhritHead",
    "PoseOutput",
    "PoseStage",
    "replace_degenerate",
    "rot6d_to_matrix",
    "template_correspondence",
]

#: the guard's minimal bone length (metres) and angular tolerance (sines)
MIN_BONE_M = 0.002
MIN_ANGLE = 1e-2


@dataclass
class PoseOutput:
    """``keypoints (B, 21, 3)`` camera frame; ``lixel`` their :class:`LixelOutput`;
    ``z_root (B,)`` the reference (wrist) depth; ``pooled (B, C)`` the backbone's pooled
    features; ``upsampled (B, C', H, W)``."""

    keypoints: Tensor
    lixel: LixelOutput
    z_root: Tensor
    pooled: Tensor
    upsampled: Tensor


@dataclass
class HeadOutput:
    """``vertices (B, V, 3)`` and ``keypoints (B, 21, 3)`` in the camera frame;
    ``template_vertices (B, T, 3)``: the mesh on the MANO-format topology (the vertices
    themselves except for ``phrit_high``); ``extras`` head-specific tensors (``gamma``,
    ``betas``, ``skeleton_raw``, ``degenerate`` ...)."""

    vertices: Tensor
    keypoints: Tensor
    template_vertices: Tensor
    extras: dict = field(default_factory=dict)


def _mlp(cin: int, hidden: int, cout: int, zero_last: bool = True) -> nn.Sequential:
    net = nn.Sequential(nn.Linear(cin, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, cout))
    if zero_last:
        nn.init.zeros_(net[-1].weight)
        nn.init.zeros_(net[-1].bias)
    return net


class PoseStage(nn.Module):
    """``features (B, C, h, w), K (B, 3, 3), size -> PoseOutput`` (module docstring).

    Args:
        in_channels: C. deconv: channel counts of the upsampling layers. depth_bins: D.
        depth_range: metres of the lixel z = ±1 around the root. crop_metres: RootNet's nominal
            metric side of the crop.
    """

    def __init__(
        self,
        in_channels: int,
        deconv: tuple[int, ...] = (256, 256, 256),
        depth_bins: int = 64,
        depth_range: float = 0.2,
        crop_metres: float = 0.15,
    ) -> None:
        super().__init__()
        self.up = Upsampler(in_channels, tuple(deconv))
        self.lixel = LixelHead(self.up.out_channels, NUM_KEYPOINTS, depth_bins)
        self.root = nn.Linear(in_channels, 1)
        nn.init.zeros_(self.root.weight)
        nn.init.zeros_(self.root.bias)
        self.depth_range, self.crop_metres = float(depth_range), float(crop_metres)

    def forward(self, features: Tensor, K: Tensor, size: int) -> PoseOutput:
        up = self.up(features)
        lix = self.lixel(up)
        pooled = features.mean((2, 3))
        z_root = root_depth(self.root(pooled)[:, 0], K, size, self.crop_metres)
        kp = lixel_to_camera(lix.position, K, size, z_root, self.depth_range)
        return PoseOutput(kp, lix, z_root, pooled, up)


def rot6d_to_matrix(x: Tensor) -> Tensor:
    """``(..., 6) -> (..., 3, 3)``: the first two columns by Gram-Schmidt (Zhou et al. 2019)."""
    a, b = x[..., :3], x[..., 3:]
    c0 = nn.functional.normalize(a, dim=-1)
    c1 = nn.functional.normalize(b - (c0 * b).sum(-1, keepdim=True) * c0, dim=-1)
    c2 = torch.linalg.cross(c0, c1, dim=-1)
    return torch.stack([c0, c1, c2], -1)


def _head_inputs(pose: PoseOutput) -> Tensor:
    """(B, C + 63): pooled features and the pose stage's root-relative keypoints (decimetres)."""
    rel = (pose.keypoints - pose.keypoints[:, :1]) * 10.0
    return torch.cat([pose.pooled, rel.flatten(1)], 1)


def _place(rel: Tensor, root: Tensor) -> Tensor:
    """``rel (B, N, 3)`` root-relative points at ``root (B, 3)``."""
    return rel + root[:, None]


class ManoHead(nn.Module):
    """``head=mano``: 6D rotations + betas into the MANO-format LBS layer (module docstring).

    Args:
        layer: a :class:`phrit.mano.ManoLayer`. in_channels: C. hidden: the MLP width.
        num_betas: shape coefficients predicted (<= the model's).
    """

    def __init__(self, layer, in_channels: int, hidden: int = 256, num_betas: int = 10) -> None:
        super().__init__()
        self.layer = layer
        for p in self.layer.parameters():
            p.requires_grad_(False)
        self.num_betas = min(int(num_betas), layer.num_betas)
        self.mlp = _mlp(in_channels + 3 * NUM_KEYPOINTS, hidden, 16 * 6 + self.num_betas)
        self.register_buffer("identity6d", torch.tensor([1.0, 0, 0, 0, 1, 0]).repeat(16))

    def faces(self, is_left: bool = False) -> Tensor:
        return self.layer.faces(is_left)

    def forward(self, pose: PoseOutput, K: Tensor, size: int, is_left: Tensor) -> HeadOutput:
        out = self.mlp(_head_inputs(pose))
        bsz = out.shape[0]
        rot = rot6d_to_matrix((out[:, :96] + self.identity6d).view(bsz, 16, 6))
        full_pose = matrix_to_axis_angle(rot).reshape(bsz, 48)
        betas = out[:, 96:]
        mano = self.layer(pose=full_pose, betas=betas, is_left=is_left)
        shift = pose.keypoints[:, 0] - mano.keypoints[:, 0]
        verts = mano.vertices + shift[:, None]
        kps = mano.keypoints + shift[:, None]
        return HeadOutput(verts, kps, verts, {"betas": betas, "full_pose": full_pose})


def template_correspondence(template_vertices, mesh_vertices, mesh_faces):
    """Each template vertex's closest point on a mesh as (face ids (T,), barycentric (T, 3)).

    ``template_vertices (T, 3)``, ``mesh_vertices (V, 3)`` / ``mesh_faces (F, 3)`` in the same
    (canonical) space. The point is ``Σ_k λ_k v[f_k]``, so any posing of the mesh carries it."""
    import trimesh

    from phrit.geometry.closest import closest_points_on_mesh

    mv, mf = np.asarray(mesh_vertices, np.float64), np.asarray(mesh_faces, np.int64)
    _, points, tri = closest_points_on_mesh(np.asarray(template_vertices, np.float64), mv, mf)
    bary = trimesh.triangles.points_to_barycentric(mv[mf[tri]], points)
    bary = np.clip(bary, 0.0, None)
    bary /= bary.sum(1, keepdims=True)
    return np.asarray(tri, np.int64), bary


def replace_degenerate(
    keypoints: Tensor, fallback: Tensor, level0_frames: str = "propagate"
) -> tuple[Tensor, Tensor]:
    """``keypoints (B, 21, 3)`` with the samples the skeleton code cannot handle (module
    docstring) replaced by ``fallback (B, 21, 3)``; returns ``(keypoints, bad (B,) bool)``."""

    def ok(kp: Tensor) -> bool:
        try:
            validate_keypoints(kp, eps=MIN_BONE_M, angle_eps=MIN_ANGLE, level0_frames=level0_frames)
        except ValueError:
            return False
        return True

    bsz = keypoints.shape[0]
    if ok(keypoints):
        return keypoints, torch.zeros(bsz, dtype=torch.bool, device=keypoints.device)
    bad = torch.tensor([not ok(keypoints[b : b + 1]) for b in range(bsz)], device=keypoints.device)
    safe = torch.where(bad[:, None, None], fallback, torch.nan_to_num(keypoints))
    return safe, bad


class PhritHead(nn.Module):
    """``head=phrit_low`` / ``phrit_high``: skeleton offsets + γ into the frozen PHRIT layer.

    Args:
        hand_model: a :class:`phrit.layer.model.HandModel` (frozen here): at the MANO-format
            template's vertices (low) or at its canonical mesh (high).
        correspondence: for the high mode, (face ids (T,), barycentric (T, 3)) of
            :func:`template_correspondence`, mapping the dense mesh to the template's vertices.
        in_channels: C. hidden: the MLPs' width.
    """

    def __init__(self, hand_model, in_channels: int, hidden: int = 256, correspondence=None):
        super().__init__()
        self.layer = hand_model
        for p in self.layer.parameters():
            p.requires_grad_(False)
        net = hand_model.network
        self.level0_frames = net.level0_frames
        kp = net.canonical_keypoints
        self.register_buffer("template_skeleton", kp - kp[:1])  # (21, 3) root-relative
        width = net.shape_codes.embedding.weight.shape[1]
        cin = in_channels + 3 * NUM_KEYPOINTS
        self.skeleton_mlp = _mlp(cin, hidden, 3 * NUM_KEYPOINTS)
        self.gamma_mlp = _mlp(cin, hidden, width)
        self.register_buffer("mean_code", net.mean_code().detach().clone())
        self.has_correspondence = correspondence is not None
        if correspondence is not None:
            tri, bary = correspondence
            faces = hand_model.canonical_faces[torch.as_tensor(tri)]
            self.register_buffer("corr_vertices", faces.clone())  # (T, 3) vertex ids
            self.register_buffer("corr_weights", torch.as_tensor(bary, dtype=torch.float32))

    def faces(self, is_left: bool = False) -> Tensor:
        return self.layer.faces(is_left)

    def train(self, mode: bool = True):
        super().train(mode)
        self.layer.eval()  # frozen
        return self

    def template_skeletons(self, root: Tensor, is_left: Tensor) -> Tensor:
        """(B, 21, 3): the template skeleton at ``root (B, 3)``, mirrored for left hands."""
        rel = self.template_skeleton.expand(root.shape[0], -1, -1)
        rel = torch.where(is_left[:, None, None], mirror_keypoints(rel), rel)
        return _place(rel, root)

    def forward(self, pose: PoseOutput, K: Tensor, size: int, is_left: Tensor) -> HeadOutput:
        x = _head_inputs(pose)
        bsz = x.shape[0]
        base = self.template_skeletons(pose.keypoints[:, 0], is_left)
        skeleton = base + self.skeleton_mlp(x).view(bsz, NUM_KEYPOINTS, 3) * 0.1  # dm -> m
        gamma = self.mean_code + self.gamma_mlp(x)
        safe, bad = replace_degenerate(skeleton, base.detach(), self.level0_frames)
        out = self.layer(safe, gamma, is_left=is_left, sanity_checks=False)
        verts = out.vertices
        tv = verts
        if self.has_correspondence:
            tv = (verts[:, self.corr_vertices] * self.corr_weights[None, :, :, None]).sum(2)
        extras = {"gamma": gamma, "gamma_offset": gamma - self.mean_code, "degenerate": bad}
        return HeadOutput(verts, skeleton, tv, extras)


class LixelMeshHead(nn.Module):
    """``head=lixel_mesh``: I2L's MeshNet on the MANO-format topology (module docstring).

    Args:
        layer: the :class:`phrit.mano.ManoLayer` whose topology, ``J_regressor`` and tip
            vertices are used (its weights are not). in_channels: C. deconv: upsampling
            channels (as many layers as the pose stage's). depth_bins: D. depth_range: metres
            of z = ±1.
    """

    def __init__(
        self,
        layer,
        in_channels: int,
        deconv: tuple[int, ...] = (256, 256, 256),
        depth_bins: int = 64,
        depth_range: float = 0.2,
    ) -> None:
        super().__init__()
        self.register_buffer("faces_right", layer.faces_right.clone())
        self.register_buffer("j_regressor", layer.J_regressor.float().clone())
        self.register_buffer("tip_vertex_ids", layer.tip_vertex_ids.clone())
        self.register_buffer("keypoint_order", torch.as_tensor(MANO21_TO_OPENPOSE))
        self.up = Upsampler(in_channels, tuple(deconv))
        c = self.up.out_channels
        self.mix = nn.Sequential(
            nn.Conv2d(c + NUM_KEYPOINTS, c, 3, 1, 1, bias=False),
            nn.BatchNorm2d(c),
            nn.ReLU(inplace=True),
        )
        self.lixel = LixelHead(c, layer.num_vertices, depth_bins)
        self.depth_range = float(depth_range)

    def faces(self, is_left: bool = False) -> Tensor:
        return self.faces_right[:, [0, 2, 1]] if is_left else self.faces_right

    def forward(
        self, features: Tensor, pose: PoseOutput, K: Tensor, size: int, is_left: Tensor
    ) -> HeadOutput:
        up = self.up(features)
        hm = pose.lixel.hy[..., :, None] * pose.lixel.hx[..., None, :]  # (B, 21, H, W)
        if hm.shape[-2:] != up.shape[-2:]:
            hm = nn.functional.interpolate(hm, size=up.shape[-2:], mode="bilinear")
        lix = self.lixel(self.mix(torch.cat([up, hm * hm.shape[-1] * hm.shape[-2]], 1)))
        verts = lixel_to_camera(lix.position, K, size, pose.z_root, self.depth_range)
        joints = torch.einsum("jv,bvc->bjc", self.j_regressor.to(verts.dtype), verts)
        kps = torch.cat([joints, verts[:, self.tip_vertex_ids]], 1)[:, self.keypoint_order]
        return HeadOutput(verts, kps, verts, {"lixel": lix})
