"""The scan datamodule shared by the tasks (MANO scans + registrations, real or the world's).

One sample per scan (shape letters: N surface points, M off-surface points, V registration
vertices, K = 21 keypoints)::

    surface_points   (N, 3)  float32  points on the scan surface, metres
    surface_normals  (N, 3)  float32  their unit normals
    surface_parts    (N,)    int64    part 0..15 of the nearest registration vertex: its
                                      largest skinning weight (``part_assignment="argmax"``,
                                      docs/design.md §3) or one part drawn by its weights
                                      (``"weights"``, see below)
    off_points       (M, 3)  float32  a ``near_surface_fraction`` of them near the surface
                                      (surface + N(0, near_surface_std)), the rest uniform in
                                      the scan's bounding box padded by ``box_padding`` (relative)
    registration     (V, 3)  float32  registration vertices (MANO-format topology)
    keypoints        (K, 3)  float32  OpenPose order: the registration's posed joints
                                      (``J_transformed``, or ``J_regressor @ v`` for mesh-only
                                      registrations) + its tip vertices
    identity         ()      int64    index of the scan's subject in ``dataset.subjects``
    index            ()      int64    index of the scan in the dataset

Evaluation samples (``deterministic=True``: validation and test) also carry the ground truth
the tasks score against, so that no task reads the datamodule's datasets::

    scan_vertices    (S, 3)  the scan's vertices as read (float64), unequal S across scans
    scan_faces       (G, 3)  its triangles, or None for a point-cloud scan
    scan_normals     (S, 3)  its vertex normals as read, or None where the file has none
    split            str     the dataset's split (``train`` / ``test``)
    scan_name        str     the scan file's name
    truth_vertices   (T, 3)  with ``truth_root``: the closed true surface the scan was taken of
    truth_faces      (H, 3)  (the open world's ``truth/<split>/<scan>.ply``; real scans have none)

:func:`collate_samples` (every loader's ``collate_fn``) batches those three arrays as lists and
the rest as usual.

Scans with faces (real MANO scans, the world's) are sampled area-uniformly with barycentric
vertex normals when the file has them (face normals otherwise); point-cloud scans (no faces)
are subsampled and must carry normals. Training samples draw fresh points each epoch, from
the key the training loader's :class:`phrit.data.sampling.ResumableSampler` hands out (the
loader's seed, drawn from torch's RNG which Lightning seeds, and the epoch: runs repeat, workers
differ, and a resumed run draws what the interrupted one would have); evaluation samples
(``deterministic=True``) are the same on every pass.

Part assignment: ``"argmax"`` (SPEC §3, the default) gives each surface point the part of
the nearest registration vertex's largest skinning weight, so part ``i``'s DeformNets only see
points of its own region. The inference layer blends every part with weight on a vertex, so
in a blend region it also evaluates the neighbouring parts' DeformNets, where they were never
trained. ``"weights"`` draws each point's part from the nearest registration vertex's weights
(a fresh draw per sample, from the sample's generator): over training every part's maps see
its whole weight support, with density proportional to the weight the layer blends with.

Training on a subset of the training scans (a capacity check, a data-scaling point) needs no
edited manifest: ``ScanDataModule(train_scans={"subjects": [1], "poses": [1, 2], "names":
[...]})`` (Hydra: ``data.train_scans.subjects=[1]``, ``+data.train_scans.names=[01_01r]``)
keeps the training scans that match every key given (:func:`select_scans`); the shape-code
table then has one row per selected subject, and validation and the ``train`` test split use
the selected scans only. The test split is never filtered.
"""

from __future__ import annotations

import copy
from pathlib import Path

import lightning as L
import numpy as np
import torch
from scipy.spatial import cKDTree
from torch.utils.data import DataLoader, Dataset, Subset, default_collate

from phrit.conventions import NUM_PARTS
from phrit.data.sampling import ResumableLoader, ResumableSampler, loader_generator, sample_key
from phrit.formats.mano_model import load_mano_model
from phrit.formats.mano_scans import list_mano_scans, read_registration, read_scan
from phrit.formats.ply import read_ply
from phrit.geometry.sampling import SurfaceSampler
from phrit.mano.layer import registration_keypoints


def sample_rng(
    seed: int, index: int, deterministic: bool, draw: tuple[int, ...] = ()
) -> np.random.Generator:
    """The generator of one sample: fixed by (seed, index) for evaluation; for training also by
    ``draw``, the sampler key's (loader seed, epoch) (:func:`phrit.data.sampling.sample_key`),
    or, for a bare index (no sampler), by a draw from torch's RNG."""
    if deterministic:
        return np.random.default_rng([seed, index])
    if not draw:
        draw = (int(torch.randint(0, 2**31 - 1, ()).item()),)
    return np.random.default_rng([seed, index, *draw])


#: Sample entries whose size differs from scan to scan: :func:`collate_samples` keeps them as
#: lists (one array, or None, per sample).
RAGGED_KEYS = ("scan_vertices", "scan_faces", "scan_normals", "truth_vertices", "truth_faces")


def world_truth_root(root: str | Path) -> Path | None:
    """``truth_root="auto"``: the true surfaces' folder of the open world whose scans are under
    ``root`` (``<world>/scans`` beside ``<world>/world.json`` and ``<world>/truth``), or None
    (real scans: no truth)."""
    world = Path(root).parent
    truth = world / "truth"
    return truth if (world / "world.json").is_file() and truth.is_dir() else None


def collate_samples(samples: list[dict]) -> dict:
    """:func:`torch.utils.data.default_collate`, with :data:`RAGGED_KEYS` as plain lists."""
    ragged = {k: [s[k] for s in samples] for k in RAGGED_KEYS if k in samples[0]}
    batch = default_collate([{k: v for k, v in s.items() if k not in ragged} for s in samples])
    batch.update(ragged)
    return batch


def new_loader_seed() -> int:
    """A training loader's seed, drawn once from torch's RNG (which Lightning seeds)."""
    return int(torch.randint(0, 2**31 - 1, ()).item())


def make_loader(datamodule: L.LightningDataModule, ds, shuffle: bool, **kwargs) -> DataLoader:
    """A datamodule's loader: shuffled ones resumable (:class:`ResumableLoader`, seeded once
    per datamodule and split over DDP ranks), every one with its own generator so that
    building its iterator leaves torch's global RNG alone."""
    if not shuffle:
        return DataLoader(ds, shuffle=False, generator=loader_generator(), **kwargs)
    if getattr(datamodule, "_loader_seed", None) is None:
        datamodule._loader_seed = new_loader_seed()
    trainer = datamodule.trainer
    replicas, rank = (trainer.world_size, trainer.global_rank) if trainer is not None else (1, 0)
    sampler = ResumableSampler(ds, datamodule._loader_seed, num_replicas=replicas, rank=rank)
    return ResumableLoader(ds, sampler=sampler, generator=loader_generator(), **kwargs)


#: How surface points get their part (module docstring).
PART_ASSIGNMENTS = ("argmax", "weights")

#: The keys of a training-scan selection (:func:`select_scans`).
SELECTION_KEYS = ("subjects", "poses", "names")


def select_scans(records: list, selection: dict | None, source: str = "train_scans") -> list:
    """The records that match every key of ``selection``: ``subjects`` (subject ids, ints),
    ``poses`` (pose ids, ints), ``names`` (scan file stems, e.g. ``"01_01r"``); a key that is
    absent or None selects everything. None or an empty selection keeps every record.

    Raises:
        ValueError: an unknown key; a subject, pose or name that no record has (named, with
            ``source``); a selection that keeps nothing.
    """
    if not selection:
        return list(records)
    unknown = sorted(set(selection) - set(SELECTION_KEYS))
    if unknown:
        raise ValueError(
            f"{source}: unknown key(s) {unknown}; expected some of {list(SELECTION_KEYS)}"
        )
    have = {
        "subjects": {r.subject for r in records},
        "poses": {r.pose for r in records},
        "names": {r.name for r in records},
    }
    wanted = {}
    for key in SELECTION_KEYS:
        values = selection.get(key)
        if values is None:
            continue
        if isinstance(values, str | int):
            raise ValueError(f"{source}.{key}: expected a list, got {values!r}")
        values = [str(v) if key == "names" else v for v in values]
        if key != "names":
            bad = [v for v in values if isinstance(v, bool) or not isinstance(v, int)]
            if bad:
                raise ValueError(f"{source}.{key}: expected integer ids, got {bad}")
        missing = sorted(set(values) - have[key], key=str)
        if missing:
            raise ValueError(
                f"{source}.{key}: {missing} not among the scans (available: "
                f"{sorted(have[key], key=str)})"
            )
        wanted[key] = set(values)
    kept = [
        r
        for r in records
        if r.subject in wanted.get("subjects", have["subjects"])
        and r.pose in wanted.get("poses", have["poses"])
        and r.name in wanted.get("names", have["names"])
    ]
    if not kept:
        raise ValueError(f"{source}: {dict(selection)} keeps no scan")
    return kept


class ScanDataset(Dataset):
    """MANO-layout scans under ``root`` (see module docstring for the sample layout);
    ``selection`` keeps a subset of them (:func:`select_scans`)."""

    def __init__(
        self,
        root: str | Path,
        split: str,
        model_path: str | Path,
        num_surface: int = 2048,
        num_off_surface: int = 1024,
        near_surface_fraction: float = 0.5,
        near_surface_std: float = 0.005,
        box_padding: float = 0.1,
        deterministic: bool = False,
        seed: int = 0,
        selection: dict | None = None,
        part_assignment: str = "argmax",
        truth_root: str | Path | None = None,
    ) -> None:
        if num_surface < 1 or num_off_surface < 0:
            raise ValueError(
                f"num_surface must be >= 1 and num_off_surface >= 0, got "
                f"{num_surface}, {num_off_surface}"
            )
        if not 0.0 <= near_surface_fraction <= 1.0:
            raise ValueError(
                f"near_surface_fraction must be in [0, 1], got {near_surface_fraction}"
            )
        if part_assignment not in PART_ASSIGNMENTS:
            raise ValueError(
                f"part_assignment: expected one of {list(PART_ASSIGNMENTS)}, "
                f"got {part_assignment!r}"
            )
        self.part_assignment = part_assignment
        self.truth_root = None if truth_root is None else Path(truth_root)
        self._truths: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # read on first use
        self.root, self.split = Path(root), split
        self.records = list_mano_scans(self.root, split)
        if not self.records:
            raise ValueError(f"no {split} scans found under {self.root}")
        self.records = select_scans(self.records, selection)
        self.model = load_mano_model(model_path)
        if self.model.tip_vertex_ids is None:
            raise ValueError(
                f"{model_path}: the model has no tip vertex ids (needed for keypoints)"
            )
        self.num_surface, self.num_off_surface = num_surface, num_off_surface
        self.near_surface_fraction, self.near_surface_std = near_surface_fraction, near_surface_std
        self.box_padding, self.deterministic, self.seed = box_padding, deterministic, seed
        self.subjects = sorted({r.subject for r in self.records})
        subject_index = {s: i for i, s in enumerate(self.subjects)}
        self.identities = np.array([subject_index[r.subject] for r in self.records])
        weights = np.asarray(self.model.weights, dtype=np.float64)
        part_of_vertex = weights.argmax(1)
        cdf = np.cumsum(np.clip(weights, 0.0, None), axis=1)
        self._weight_cdf = cdf / cdf[:, -1:]  # (V, 16) per-vertex cumulative part weights

        self.scans, self.registrations, self.keypoints, self._trees = [], [], [], []
        self._samplers: list[SurfaceSampler | None] = []  # meshed scans, prepared once
        self._boxes: list[tuple[np.ndarray, np.ndarray]] = []  # scan bounding boxes (lo, hi)
        for rec in self.records:
            scan = read_scan(rec.scan_path)
            if scan.faces is None and scan.normals is None:
                raise ValueError(f"{rec.scan_path}: a point-cloud scan needs normals (nx, ny, nz)")
            reg = read_registration(rec.registration_path)
            if reg.v.shape != self.model.v_template.shape:
                raise ValueError(
                    f"{rec.registration_path}: registration has {reg.v.shape[0]} vertices, the "
                    f"model {model_path} has {self.model.v_template.shape[0]}"
                )
            self.scans.append(scan)
            self._boxes.append((scan.vertices.min(0), scan.vertices.max(0)))
            self._samplers.append(
                None
                if scan.faces is None
                else SurfaceSampler(
                    scan.vertices, scan.faces, vertex_normals=scan.normals, name=str(rec.scan_path)
                )
            )
            self.registrations.append(reg.v.astype(np.float32))
            self.keypoints.append(
                registration_keypoints(
                    reg.v, reg.J_transformed, self.model.J_regressor, self.model.tip_vertex_ids
                ).astype(np.float32)
            )
            self._trees.append(cKDTree(reg.v))
        self._part_of_vertex = part_of_vertex

    def __len__(self) -> int:
        return len(self.records)

    def evaluation_view(self, seed: int, truth_root: str | Path | None = None) -> ScanDataset:
        """The same scans (shared, not re-read) with deterministic sampling under ``seed``, and
        their true surfaces from ``truth_root`` (None: none)."""
        view = copy.copy(self)
        view.deterministic, view.seed = True, seed
        view.truth_root = None if truth_root is None else Path(truth_root)
        view._truths = {}
        return view

    def truth(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """The true surface (vertices (T, 3), faces (H, 3)) of scan ``index`` under
        ``truth_root``; a missing or unreadable file is an error naming it."""
        if index not in self._truths:
            path = self.truth_root / self.split / f"{self.records[index].scan_path.stem}.ply"
            if not path.is_file():
                raise FileNotFoundError(
                    f"{path}: no true surface for scan {self.records[index].scan_path}"
                )
            mesh = read_ply(path)
            if mesh.faces is None:
                raise ValueError(f"{path}: a true surface needs faces")
            self._truths[index] = (mesh.vertices, mesh.faces)
        return self._truths[index]

    def _rng(self, index: int, draw: tuple[int, ...] = ()) -> np.random.Generator:
        return sample_rng(self.seed, index, self.deterministic, draw)

    def _surface(self, index: int, n: int, rng: np.random.Generator):
        """Points (n, 3) and normals (n, 3) on scan ``index``: area-uniform on a meshed scan,
        a subset of a point cloud's points."""
        scan, sampler = self.scans[index], self._samplers[index]
        if sampler is None:
            idx = rng.choice(len(scan.vertices), size=n, replace=len(scan.vertices) < n)
            return scan.vertices[idx], scan.normals[idx]
        return sampler.sample(n, rng)

    def __getitem__(self, key) -> dict[str, torch.Tensor]:
        """``key``: an index, or a training sampler's ``(index, seed, epoch)``."""
        index, draw = sample_key(key)
        rng = self._rng(index, draw)
        scan = self.scans[index]
        points, normals = self._surface(index, self.num_surface, rng)
        _, nearest = self._trees[index].query(points)
        if self.part_assignment == "weights":
            draw = rng.random(len(nearest))[:, None]
            parts = np.minimum((self._weight_cdf[nearest] < draw).sum(1), NUM_PARTS - 1)
        else:
            parts = self._part_of_vertex[nearest]

        n_near = int(round(self.near_surface_fraction * self.num_off_surface))
        near_src, _ = self._surface(index, n_near, rng) if n_near else (np.zeros((0, 3)), None)
        near = near_src + rng.normal(0.0, self.near_surface_std, size=near_src.shape)
        lo, hi = self._boxes[index]
        pad = self.box_padding * (hi - lo)
        box = rng.uniform(lo - pad, hi + pad, size=(self.num_off_surface - n_near, 3))
        sample = {
            "surface_points": torch.as_tensor(points, dtype=torch.float32),
            "surface_normals": torch.as_tensor(normals, dtype=torch.float32),
            "surface_parts": torch.as_tensor(parts, dtype=torch.int64),
            "off_points": torch.as_tensor(np.concatenate([near, box]), dtype=torch.float32),
            "registration": torch.from_numpy(self.registrations[index]),
            "keypoints": torch.from_numpy(self.keypoints[index]),
            "identity": torch.tensor(self.identities[index], dtype=torch.int64),
            "index": torch.tensor(index, dtype=torch.int64),
        }
        if self.deterministic:  # evaluation: the ground truth too (module docstring)
            sample.update(
                scan_vertices=scan.vertices,
                scan_faces=scan.faces,
                scan_normals=scan.normals,
                split=self.split,
                scan_name=self.records[index].scan_path.name,
            )
            if self.truth_root is not None:
                truth_vertices, truth_faces = self.truth(index)
                sample.update(truth_vertices=truth_vertices, truth_faces=truth_faces)
        return sample


class ScanDataModule(L.LightningDataModule):
    """Train on the ``train`` split, validate on ``num_val`` of its scans (deterministic points),
    test on each split of ``test_splits``: ``test`` (unseen subjects and poses) and/or
    ``train`` (the training scans with deterministic points, to score the fit itself).

    Args:
        root: the MANO scan layout's root (the world's ``data/world/scans`` or the real archive).
        model_path: the MANO-format model (``MANO_RIGHT.pkl``).
        train_scans: a subset of the training scans to train on (``subjects``, ``poses``,
            ``names``; :func:`select_scans`), or None for all of them.
        truth_root: the scans' true surfaces for the test sets (``truth/<split>/<scan>.ply``):
            a folder, ``"auto"`` (the open world's, :func:`world_truth_root`; none for real
            scans) or None; with them the test phase also scores against the truth.
        test_root: the ``test`` split's MANO-layout root (None: ``root``): the scaling study
            trains on larger worlds and tests every point on the default world's test files
            themselves. With ``truth_root="auto"`` its truths are its own world's.
        sampling: keyword arguments of :class:`ScanDataset` (counts, noise, padding).
    """

    def __init__(
        self,
        root: str,
        model_path: str,
        batch_size: int = 8,
        num_workers: int = 0,
        num_val: int = 4,
        seed: int = 0,
        test_splits: tuple[str, ...] | list[str] = ("test",),
        train_scans: dict | None = None,
        truth_root: str | None = None,
        test_root: str | None = None,
        **sampling,
    ) -> None:
        super().__init__()
        bad = [s for s in test_splits if s not in ("train", "test")]
        if not test_splits or bad:
            raise ValueError(
                f"test_splits: expected a non-empty list of 'train'/'test', got {list(test_splits)}"
            )
        self.test_splits = tuple(test_splits)
        self.root, self.model_path = root, model_path
        self.batch_size, self.num_workers, self.num_val, self.seed = (
            batch_size,
            num_workers,
            num_val,
            seed,
        )
        self.sampling = sampling
        self.train_scans = dict(train_scans) if train_scans else None
        self.truth_root = world_truth_root(root) if truth_root == "auto" else truth_root
        self.test_root = root if test_root is None else test_root
        self.test_truth_root = (
            world_truth_root(self.test_root) if truth_root == "auto" else truth_root
        )
        self.train_set = self.val_set = self.test_set = None
        self.test_sets: dict[str, Dataset] = {}

    def task_arguments(self) -> dict:
        """What the task's config leaves to the data (:func:`phrit.cli.train.build_task`):
        ``num_identities``, the training subjects (the shape-code table's rows)."""
        records = list_mano_scans(self.root, "train")
        if not records:
            raise ValueError(f"no train scans found under {self.root}")
        records = select_scans(records, self.train_scans, "data.train_scans")
        return {"num_identities": len({r.subject for r in records})}

    def setup(self, stage: str | None = None) -> None:
        if self.train_set is None:
            self.train_set = ScanDataset(
                self.root,
                "train",
                self.model_path,
                seed=self.seed,
                selection=self.train_scans,
                **self.sampling,
            )
            val_full = self.train_set.evaluation_view(seed=self.seed + 1)
            step = max(1, len(val_full) // max(self.num_val, 1))
            self.val_set = Subset(val_full, list(range(0, len(val_full), step))[: self.num_val])
        if stage in (None, "test") and not self.test_sets:
            for split in self.test_splits:
                if split == "train":
                    self.test_sets[split] = self.train_set.evaluation_view(
                        seed=self.seed + 3, truth_root=self.truth_root
                    )
                else:
                    self.test_sets[split] = ScanDataset(
                        self.test_root,
                        "test",
                        self.model_path,
                        deterministic=True,
                        seed=self.seed + 2,
                        truth_root=self.test_truth_root,
                        **self.sampling,
                    )
            self.test_set = self.test_sets.get("test")

    def _loader(self, ds, shuffle: bool) -> DataLoader:
        return make_loader(
            self,
            ds,
            shuffle,
            batch_size=self.batch_size,
            num_workers=self.num_workers,
            collate_fn=collate_samples,
            persistent_workers=self.num_workers > 0,
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader(self.train_set, shuffle=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader(self.val_set, shuffle=False)

    def test_dataloader(self) -> list[DataLoader]:
        """One loader per entry of ``test_splits`` (in that order)."""
        return [self._loader(self.test_sets[s], shuffle=False) for s in self.test_splits]
