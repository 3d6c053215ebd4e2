"""Part-based occupancy baselines: NASA (Deng et al. ECCV 2020) and HALO (Karunratanakul et al.
3DV 2021), one network with two switches (paper §4, the YT3D table's rows).

Shape letters: ``B`` hands, ``N`` query points, ``P = 16`` parts (MANO joint order, design §3),
``K = 21`` keypoints, ``J = 20`` bones, ``D`` pose-code width per part, ``E`` shape-code width
per part.

The model is NASA's *deformable* D-model: part ``i`` has its own small MLP ``O_i`` evaluated on
the query expressed in part ``i``'s frame ``F_i`` (points into the rest pose of that bone), and
conditioned on a per-part learnt linear projection ``Π_i`` of the root joint expressed in every
part frame::

    o_i(x) = O_i( F_i⁻¹ x ,  Π_i [F_1⁻¹ t_0, …, F_16⁻¹ t_0]  ⊕  Λ_i l )        (logits)
    O(x)   = max_i o_i(x)                                     (inference, NASA's max blend)
    O~(x)  = (1/β) log Σ_i exp(β o_i(x))                      (training, a smooth max)

* **Frames** (``frames``): ``"ground_truth"`` — the bone transformations of the fitted
  MANO-format model (:meth:`phrit.mano.ManoLayer.joint_frames`, the joint-centred rigid motion
  of each bone), as NASA and the paper's "HALO" row use; ``"keypoints"`` — HALO's
  keypoint-derived canonicalisation: the local coordinate systems ``LCS_i`` of
  :func:`phrit.layer.skeleton.skeleton_features` (the same frames PHRIT uses), with the wrist
  keypoint as ``t_0``: the "HALO (Keypoints)" row.
* **Shape code** (``shape_code``): NASA has none (it was built for one subject; on many
  subjects this is what it lacks). HALO conditions on the skeleton's bone lengths ``l`` (20,
  from the keypoints) through a per-part projection ``Λ_i`` — its bone-length code.
* Inputs are scaled to O(1): points by ``point_scale`` (0.05 m), root offsets and bone lengths
  by ``length_scale`` (0.1 m). Soft-plus activations (β = ``softplus_beta``), NASA/HALO sizes
  on a GPU (4 layers, 40–128 wide per part), smaller by default on CPU (config).
* **Loss** (:func:`occupancy_loss`): binary cross-entropy of the smooth max against the label,
  plus NASA's part-wise term: BCE of each point's own part (the argmax skinning weight of the
  nearest registration vertex) against the same label, weight ``part_weight``.

All left hands are mirrored to right hands before they reach the network (HALO's convention).
Where we simplified: HALO's keypoint canonicalisation also normalises bone lengths before the
occupancy network and trains its own keypoint-to-transform module; here the LCS frames and the
length code play those roles. The mesh is marching cubes on ``-O`` (see
:func:`phrit.layer.mesh.extract_mesh_mise`).
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from phrit.conventions import NUM_BONES, NUM_PARTS
from phrit.layer.skeleton import bone_lengths, invert_frames, skeleton_features, transform_points
from phrit.nets.deformnets import PartMLP

__all__ = ["FRAME_SOURCES", "PartOccupancyNetwork", "occupancy_loss"]

#: Where a network takes its part frames from (its ``frames`` argument).
FRAME_SOURCES = ("ground_truth", "keypoints")


class PartOccupancyNetwork(nn.Module):
    """NASA / HALO occupancy network (module docstring).

    Args:
        frames: ``"ground_truth"`` or ``"keypoints"`` (:data:`FRAME_SOURCES`).
        shape_code: condition on the bone lengths (HALO) or not (NASA).
        pose_code_dim: ``D``, the per-part projection of the root offsets (NASA: 4).
        shape_code_dim: ``E``, the per-part projection of the bone lengths.
        hidden: hidden width of every part MLP.
        layers: linear layers per part MLP.
        point_scale, length_scale: metres per network unit (module docstring).
        smooth_max_beta: β of the training blend.
        level0_frames: frame rule of :func:`phrit.layer.skeleton.skeleton_features` (keypoint
        frames).
    """

    def __init__(
        self,
        frames: str = "keypoints",
        shape_code: bool = True,
        pose_code_dim: int = 4,
        shape_code_dim: int = 4,
        hidden: int = 64,
        layers: int = 4,
        point_scale: float = 0.05,
        length_scale: float = 0.1,
        smooth_max_beta: float = 10.0,
        softplus_beta: float = 100.0,
        level0_frames: str = "propagate",
    ) -> None:
        super().__init__()
        if frames not in FRAME_SOURCES:
            raise ValueError(f"frames must be one of {FRAME_SOURCES}, got {frames!r}")
        for name, val in (
            ("point_scale", point_scale),
            ("length_scale", length_scale),
            ("smooth_max_beta", smooth_max_beta),
        ):
            if not val > 0:
                raise ValueError(f"{name} must be > 0, got {val}")
        self.frames, self.shape_code, self.level0_frames = frames, bool(shape_code), level0_frames
        self.point_scale, self.length_scale = float(point_scale), float(length_scale)
        self.smooth_max_beta = float(smooth_max_beta)
        bound = 1.0 / (3 * NUM_PARTS) ** 0.5
        self.pose_projection = nn.Parameter(
            torch.empty(NUM_PARTS, 3 * NUM_PARTS, pose_code_dim).uniform_(-bound, bound)
        )
        cond = pose_code_dim
        if self.shape_code:
            b = 1.0 / NUM_BONES**0.5
            self.shape_projection = nn.Parameter(
                torch.empty(NUM_PARTS, NUM_BONES, shape_code_dim).uniform_(-b, b)
            )
            cond += shape_code_dim
        self.mlp = PartMLP(
            NUM_PARTS,
            in_dim=3,
            out_dim=1,
            hidden=hidden,
            layers=layers,
            cond_dim=cond,
            softplus_beta=softplus_beta,
            zero_last=False,
        )

    def drive(self, keypoints: Tensor, joint_frames: Tensor | None = None) -> dict[str, Tensor]:
        """The per-hand inputs of :meth:`forward` from the skeleton.

        Args:
            keypoints: (B, 21, 3) right-hand keypoints, metres (OpenPose order).
            joint_frames: (B, 16, 4, 4) ground-truth bone transformations; required when
                ``frames == "ground_truth"``, ignored otherwise.
        Returns:
            ``{"frames": (B, 16, 4, 4), "root": (B, 3), "lengths": (B, 20)}``.
        """
        if self.frames == "ground_truth":
            if joint_frames is None:
                raise ValueError(
                    "joint_frames: this network uses the ground-truth bone transformations "
                    "(frames='ground_truth'); none were given"
                )
            if joint_frames.shape[-3:] != (NUM_PARTS, 4, 4) or joint_frames.ndim != 4:
                raise ValueError(
                    f"joint_frames: expected shape (B, {NUM_PARTS}, 4, 4), got "
                    f"{tuple(joint_frames.shape)}"
                )
            frames = joint_frames.to(keypoints.dtype)
            root = frames[:, 0, :3, 3]
            lengths = bone_lengths(keypoints)
        else:
            feats = skeleton_features(keypoints, level0_frames=self.level0_frames)
            frames, root, lengths = feats.part_frames, keypoints[:, 0], feats.bone_lengths
        return {"frames": frames, "root": root, "lengths": lengths}

    def forward(self, points: Tensor, frames: Tensor, root: Tensor, lengths: Tensor) -> Tensor:
        """Per-part occupancy logits ``o_i``: points (B, N, 3) -> (B, 16, N).

        ``frames`` (B, 16, 4, 4) part-local -> posed, ``root`` (B, 3), ``lengths`` (B, 20) as
        returned by :meth:`drive`.
        """
        if points.ndim != 3 or points.shape[-1] != 3:
            raise ValueError(f"points: expected shape (B, N, 3), got {tuple(points.shape)}")
        inv = invert_frames(frames)  # (B, P, 4, 4)
        local = transform_points(inv, points[:, None]) / self.point_scale  # (B, P, N, 3)
        root_local = transform_points(inv, root[:, None, None])[:, :, 0]  # (B, P, 3)
        pose = root_local.reshape(root.shape[0], -1) / self.length_scale  # (B, 48)
        cond = torch.einsum("bc,pcd->bpd", pose, self.pose_projection)
        if self.shape_code:
            shape = torch.einsum("bj,pjd->bpd", lengths / self.length_scale, self.shape_projection)
            cond = torch.cat([cond, shape], dim=-1)
        return self.mlp(local, cond)[..., 0]

    def smooth_max(self, part_logits: Tensor) -> Tensor:
        """Training blend (B, 16, N) -> (B, N): ``logsumexp(β o) / β``."""
        beta = self.smooth_max_beta
        return torch.logsumexp(beta * part_logits, dim=1) / beta

    @staticmethod
    def max_blend(part_logits: Tensor) -> Tensor:
        """Inference blend (B, 16, N) -> (B, N): NASA's max over parts."""
        return part_logits.max(dim=1).values

    @classmethod
    def from_checkpoint(cls, path: str | Path, map_location: str = "cpu") -> PartOccupancyNetwork:
        """The network of an :class:`phrit.tasks.occupancy.OccupancyTask` checkpoint, built from
        its ``network`` hyper-parameters and state dict alone (no Lightning; nothing the
        checkpoint names is called); a file that is not one is a one-line ``ValueError``
        naming it."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"occupancy checkpoint {path}: no such file")
        try:
            ckpt = torch.load(path, map_location="cpu", weights_only=True)
        except OSError:
            raise
        except Exception as err:  # any failure to deserialise: an unreadable file
            line = (str(err).strip().splitlines() or [""])[0][:160]
            raise ValueError(
                f"{path}: not a readable PyTorch checkpoint ({type(err).__name__}: {line})"
            ) from None
        hparams = ckpt.get("hyper_parameters") if isinstance(ckpt, dict) else None
        state = ckpt.get("state_dict") if isinstance(ckpt, dict) else None
        if not isinstance(hparams, dict) or not isinstance(state, dict):
            raise ValueError(
                f"{path}: not an occupancy-task checkpoint (no 'hyper_parameters' and 'state_dict')"
            )
        if "_instantiator" in hparams:
            raise ValueError(
                f"{path}: 'hyper_parameters._instantiator' names code to run; an occupancy "
                "checkpoint carries data only"
            )
        config = hparams.get("network")
        if not isinstance(config, dict) or "template" in hparams:
            raise ValueError(
                f"{path}: not an occupancy-task checkpoint (a NASA / HALO training's has "
                "'hyper_parameters.network' and no 'template'; a PHRIT checkpoint loads with "
                "phrit.layer.model.HandModel.from_checkpoint)"
            )
        prefix = "network."
        weights = {k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)}
        try:
            network = cls(**config)
            network.load_state_dict(weights)
        except (KeyError, TypeError, ValueError, RuntimeError) as err:
            line = " ".join(str(err).split())[:200]
            raise ValueError(f"{path}: not an occupancy-task checkpoint ({line})") from None
        return network.to(map_location).eval()


def occupancy_loss(
    network: PartOccupancyNetwork,
    part_logits: Tensor,
    labels: Tensor,
    point_parts: Tensor,
    part_weight: float = 0.5,
) -> dict[str, Tensor]:
    """Binary cross-entropy terms of a batch.

    Args:
        part_logits: (B, 16, N) from :meth:`PartOccupancyNetwork.forward`.
        labels: (B, N) 1 inside, 0 outside.
        point_parts: (B, N) long, each point's part.
        part_weight: weight of the part-wise term.
    Returns:
        ``{"occupancy", "part", "loss"}`` scalars.
    """
    blended = network.smooth_max(part_logits)
    occ = F.binary_cross_entropy_with_logits(blended, labels)
    own = part_logits.gather(1, point_parts[:, None]).squeeze(1)  # (B, N)
    part = F.binary_cross_entropy_with_logits(own, labels)
    return {"occupancy": occ, "part": part, "loss": occ + part_weight * part}
