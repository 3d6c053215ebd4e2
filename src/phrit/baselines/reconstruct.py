"""Skeleton-driven reconstructors: one callable per method of the YT3D benchmark.

Each is built from a config (``_target_`` + arguments) and called on one sample of
:class:`phrit.data.yt3d.YT3DSkeletonDataset`, returning a mesh ``(V, 3) float64, (F, 3) int64``
in metres (a right hand). Only the skeleton -- keypoints and, for methods that use them, the
ground-truth bone transformations -- reaches a method; the ground-truth mesh never does.

* :class:`PhritReconstructor`: the PHRIT layer (:class:`phrit.layer.model.HandModel`) with the mean
  shape code, i.e. fully skeleton-driven as in the paper; the canonical mesh is extracted once
  (at ``resolution``) and cached beside the checkpoint; a call deforms its vertices.
* :class:`OccupancyReconstructor`: a NASA / HALO network (:mod:`phrit.baselines.occupancy`);
  a call runs coarse-to-fine marching cubes (:func:`phrit.layer.mesh.extract_mesh_mise`) on the
  max-blended occupancy logits over the keypoints' bounding box grown by ``padding`` metres.
  ``resolution`` is the final samples per axis (129 = 128 cells, HALO's 128³ MISE output).
* :class:`LbsOracle`: the MANO-format model fitted to the annotation (driven by the
  ground-truth pose and shape): an upper bound for a template of its resolution.

``describe()`` gives each method's stated resolution for the benchmark's table;
``template_locations(sample)``, where a method has one (PHRIT, the LBS oracle), each output
vertex's place on the template, for the dense-correspondence columns.
"""

from __future__ import annotations

import numpy as np
import torch

from phrit.baselines.occupancy import PartOccupancyNetwork
from phrit.layer.mesh import extract_mesh_mise
from phrit.layer.model import HandModel


class PhritReconstructor:
    """PHRIT from keypoints, mean γ.

    Args:
        checkpoint: a :class:`phrit.tasks.hand_model.HandModelTask` checkpoint.
        resolution: marching-cubes samples per axis of the canonical mesh (extracted once).
    """

    def __init__(self, checkpoint: str, resolution: int = 128) -> None:
        self.resolution = int(resolution)
        self.layer = HandModel.from_checkpoint(checkpoint, resolution=self.resolution).eval()
        self.faces = self.layer.faces().cpu().numpy().astype(np.int64)

    def describe(self) -> str:
        n = self.layer.canonical_vertices.shape[0]
        return f"canonical mesh once at {self.resolution}³ ({n} vertices), then deformed"

    def __call__(self, sample: dict) -> tuple[np.ndarray, np.ndarray]:
        with torch.no_grad():
            out = self.layer(sample["keypoints"][None].float())
        return out.vertices[0].double().cpu().numpy(), self.faces

    def template_locations(self, sample: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Each output vertex's template location: face (V,), barycentric (V, 3), and the
        template's faces (G, 3) the face indexes (``HandModel.correspondence()``)."""
        c = self.layer.correspondence()
        return (
            c.face.cpu().numpy(),
            c.barycentric.cpu().double().numpy(),
            self.layer.network.template_faces.cpu().numpy(),
        )


class OccupancyReconstructor:
    """NASA / HALO from their skeleton inputs by MISE marching cubes.

    Args:
        checkpoint: a :class:`phrit.tasks.occupancy.OccupancyTask` checkpoint.
        resolution: final samples per axis; ``initial_resolution``: the coarse grid's.
        padding: metres added on every side of the keypoints' bounding box.
        chunk: points per network call.
    """

    def __init__(
        self,
        checkpoint: str,
        resolution: int = 129,
        initial_resolution: int = 33,
        padding: float = 0.03,
        chunk: int = 32768,
    ) -> None:
        self.network = PartOccupancyNetwork.from_checkpoint(checkpoint)
        self.resolution, self.initial_resolution = int(resolution), int(initial_resolution)
        self.padding, self.chunk = float(padding), int(chunk)
        self.last_stats: dict = {}

    def describe(self) -> str:
        return (
            f"MISE marching cubes {self.initial_resolution}³ -> {self.resolution}³ samples per hand"
        )

    def warm_up(self, sample: dict) -> None:
        """One network call of a full chunk at the keypoints (first-call costs, untimed), not a
        whole mesh."""
        kp = sample["keypoints"].float()
        with torch.no_grad():
            drive = self.network.drive(kp[None], sample["joint_frames"][None].float())
            points = kp[torch.arange(self.chunk) % kp.shape[0]]
            self.network(points[None], **drive)

    def __call__(self, sample: dict) -> tuple[np.ndarray, np.ndarray]:
        kp = sample["keypoints"].float()
        with torch.no_grad():
            drive = self.network.drive(kp[None], sample["joint_frames"][None].float())

            def field(points: torch.Tensor) -> torch.Tensor:  # inside < 0, as an SDF
                return -self.network.max_blend(self.network(points[None], **drive))[0]

            lo = kp.min(0).values.numpy() - self.padding
            hi = kp.max(0).values.numpy() + self.padding
            self.last_stats = {}
            return extract_mesh_mise(
                field,
                lo,
                hi,
                self.resolution,
                self.initial_resolution,
                chunk=self.chunk,
                stats=self.last_stats,
            )


class LbsOracle:
    """The fitted MANO-format model at the annotation's own pose and shape."""

    def describe(self) -> str:
        return "fitted MANO-format mesh (ground-truth pose and shape)"

    def __call__(self, sample: dict) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(sample["lbs_vertices"], dtype=np.float64), sample["lbs_faces"]

    def template_locations(self, sample: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Its vertices' own template locations (the template's topology)."""
        from phrit.benchmarks.metrics import vertex_locations

        faces = np.asarray(sample["lbs_faces"])
        return (*vertex_locations(faces, len(sample["lbs_vertices"])), faces)
