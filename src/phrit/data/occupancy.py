"""Occupancy training data for the NASA / HALO baselines, from the same scans PHRIT trains on.

Built on :class:`phrit.data.scans.ScanDataset` (the same scans, registrations and keypoints).
Each scan gets, once at set-up, a pool of ``pool_size`` labelled points: a
``near_fraction`` of them on the surface plus N(0, ``near_std``) noise, half of that with the
wider ``far_std``, the rest uniform in the scan's bounding box padded by ``box_padding``
(relative) -- Occupancy Networks' / NASA's mix. Labels are the inside test
(:func:`phrit.geometry.contains`, generalised winding number) against the registration mesh
(``label_mesh: registration``, the default: scans with holes -- the world's scanner, real
scans -- have no inside, and HALO trains on MANO meshes), or against the scan mesh itself
(``label_mesh: scan``, for closed, watertight scans only). Each point also carries its part
(argmax skinning weight of the nearest registration vertex, as for PHRIT).

One sample per scan (shape letters: N points, K = 21 keypoints)::

    points        (N, 3)      float32  drawn from the pool (fresh each time in training;
                                       fixed for evaluation views)
    occupancy     (N,)        float32  1 inside, 0 outside
    point_parts   (N,)        int64    0..15
    keypoints     (K, 3)      float32  the registration's keypoints (OpenPose order)
    joint_frames  (16, 4, 4)  float32  the registration's bone transformations
                                       (:meth:`phrit.mano.ManoLayer.joint_frames`)
    index         ()          int64

Registrations without pose parameters (mesh-only) are fitted once with
:func:`phrit.mano.fit_to_vertices` to get their bone transformations.
"""

from __future__ import annotations

import copy

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Subset

from phrit.data.sampling import sample_key
from phrit.data.scans import ScanDataset, make_loader, sample_rng
from phrit.formats.mano_scans import read_registration
from phrit.geometry.winding import contains
from phrit.mano import ManoLayer, fit_to_vertices

LABEL_MESHES = ("scan", "registration")


def registration_joint_frames(layer: ManoLayer, registrations: list) -> np.ndarray:
    """(S, 16, 4, 4) bone transformations of MANO-layout registrations.

    From their full pose, betas and trans; fitted to their vertices when any is mesh-only or
    stored in the PCA pose form."""
    if all(r.is_parametric and r.ncomps == 0 for r in registrations):
        pose = np.stack([r.pose for r in registrations])
        betas = np.stack([r.betas for r in registrations])
        trans = np.stack([r.trans for r in registrations])
    else:
        fit = fit_to_vertices(layer, np.stack([r.v for r in registrations]))
        pose, betas, trans = fit.pose, fit.betas, fit.trans
    frames = layer.joint_frames(
        torch.as_tensor(pose), torch.as_tensor(betas), torch.as_tensor(trans)
    )
    return frames.detach().cpu().numpy()


class OccupancyDataset(Dataset):
    """Labelled occupancy samples of the scans of a :class:`ScanDataset` (module docstring)."""

    def __init__(
        self,
        scans: ScanDataset,
        num_points: int = 2048,
        pool_size: int = 32768,
        near_fraction: float = 0.75,
        near_std: float = 0.005,
        far_std: float = 0.02,
        box_padding: float = 0.1,
        label_mesh: str = "registration",
        seed: int = 0,
        deterministic: bool = False,
    ) -> None:
        if label_mesh not in LABEL_MESHES:
            raise ValueError(f"label_mesh must be one of {LABEL_MESHES}, got {label_mesh!r}")
        if not 1 <= num_points <= pool_size:
            raise ValueError(f"need 1 <= num_points <= pool_size, got {num_points}, {pool_size}")
        if not 0.0 <= near_fraction <= 1.0:
            raise ValueError(f"near_fraction must be in [0, 1], got {near_fraction}")
        self.scans, self.num_points, self.seed = scans, num_points, seed
        self.deterministic = deterministic
        layer = ManoLayer(scans.model, dtype=torch.float64)
        regs = [read_registration(r.registration_path) for r in scans.records]
        self.joint_frames = registration_joint_frames(layer, regs).astype(np.float32)
        faces = np.asarray(scans.model.f)
        self.pool_points, self.pool_labels, self.pool_parts = [], [], []
        for i, scan in enumerate(scans.scans):
            rng = np.random.default_rng([seed, i, 17])
            if label_mesh == "scan":
                if scan.faces is None:
                    raise ValueError(
                        f"{scans.records[i].scan_path}: a point-cloud scan cannot label "
                        "occupancy; use label_mesh=registration"
                    )
                mesh_v, mesh_f = scan.vertices, scan.faces
            else:
                mesh_v, mesh_f = scans.registrations[i].astype(np.float64), faces
            n_near = int(round(near_fraction * pool_size))
            surf, _ = scans._surface(i, n_near, rng)
            std = np.where(np.arange(n_near) % 2 == 0, near_std, far_std)[:, None]
            near = surf + rng.normal(size=surf.shape) * std
            lo, hi = scans._boxes[i]
            pad = box_padding * (hi - lo)
            box = rng.uniform(lo - pad, hi + pad, size=(pool_size - n_near, 3))
            pts = np.concatenate([near, box])
            try:
                inside = contains(mesh_v, mesh_f, pts)
            except ValueError as err:
                raise ValueError(
                    f"{scans.records[i].scan_path}: cannot label occupancy: {err}"
                ) from err
            _, nearest = scans._trees[i].query(pts)
            self.pool_points.append(pts.astype(np.float32))
            self.pool_labels.append(inside.astype(np.float32))
            self.pool_parts.append(scans._part_of_vertex[nearest].astype(np.int64))

    def __len__(self) -> int:
        return len(self.scans)

    def evaluation_view(self, seed: int) -> OccupancyDataset:
        """The same pools (shared) with a fixed draw of points per scan under ``seed``."""
        view = copy.copy(self)
        view.deterministic, view.seed = True, seed
        return view

    def __getitem__(self, key) -> dict[str, torch.Tensor]:
        """``key``: an index, or a training sampler's ``(index, seed, epoch)``."""
        index, draw = sample_key(key)
        rng = sample_rng(self.seed, index, self.deterministic, draw)
        pick = rng.choice(len(self.pool_points[index]), size=self.num_points, replace=False)
        return {
            "points": torch.from_numpy(self.pool_points[index][pick]),
            "occupancy": torch.from_numpy(self.pool_labels[index][pick]),
            "point_parts": torch.from_numpy(self.pool_parts[index][pick]),
            "keypoints": torch.from_numpy(self.scans.keypoints[index]),
            "joint_frames": torch.from_numpy(self.joint_frames[index]),
            "index": torch.tensor(index, dtype=torch.int64),
        }


class OccupancyDataModule(L.LightningDataModule):
    """Train on the ``train`` scans' occupancy; validate on ``num_val`` of them (fixed points).

    Args:
        root, model_path: as :class:`phrit.data.scans.ScanDataModule`.
        occupancy: keyword arguments of :class:`OccupancyDataset`.
    """

    def __init__(
        self,
        root: str,
        model_path: str,
        batch_size: int = 8,
        num_workers: int = 0,
        num_val: int = 4,
        seed: int = 0,
        **occupancy,
    ) -> None:
        super().__init__()
        self.root, self.model_path = root, model_path
        self.batch_size, self.num_workers, self.num_val, self.seed = (
            batch_size,
            num_workers,
            num_val,
            seed,
        )
        self.occupancy = occupancy
        self.train_set = self.val_set = None

    def setup(self, stage: str | None = None) -> None:
        if self.train_set is None:
            scans = ScanDataset(
                self.root,
                "train",
                self.model_path,
                num_surface=1,
                num_off_surface=0,
                seed=self.seed,
            )
            self.train_set = OccupancyDataset(scans, seed=self.seed, **self.occupancy)
            view = self.train_set.evaluation_view(seed=self.seed + 1)
            step = max(1, len(view) // max(self.num_val, 1))
            self.val_set = Subset(view, list(range(0, len(view), step))[: self.num_val])

    def _loader(self, ds, shuffle: bool) -> DataLoader:
        return make_loader(
            self,
            ds,
            shuffle,
            batch_size=self.batch_size,
            num_workers=self.num_workers,
            persistent_workers=self.num_workers > 0,
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader(self.train_set, shuffle=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader(self.val_set, shuffle=False)
