"""Skeleton-driven evaluation data in the YT3D layout (paper §4, "Skeleton-driven hand
reconstruction"): the world's skeleton sequences by default, real YT3D json with ``data.root=``.

Shape letters: K = 21 keypoints, J = 16 bones, V / F ground-truth vertices / faces, W the
MANO-format model's vertices.

From ``<root>/<split>.json`` (:func:`phrit.formats.yt3d.read_yt3d`; vertices in MANO topology)
and the MANO-format model, every annotation gives, **as a right hand** (left hands are mirrored
x -> -x, faces reversed, as HALO does; the metrics are mirror-invariant)::

    keypoints     (K, 3)     float32  the input: ``J_regressor @ v`` + the tip vertices, OpenPose
                                      order (the same kind of keypoints the training scans have;
                                      ``keypoints: truth`` takes ``truth/<split>_keypoints.json``)
    joint_frames  (J, 4, 4)  float32  ground-truth bone transformations: the MANO-format model
                                      fitted to the annotation's vertices
                                      (:func:`phrit.mano.fit_to_vertices`), then
                                      :meth:`phrit.mano.ManoLayer.joint_frames`
    lbs_vertices  (W, 3)     float64  that fitted model's mesh (the LBS oracle)
    gt_vertices   (V, 3)     float64  the ground truth: ``truth/<split>/<id:06d>.ply`` when the
    gt_faces      (F, 3)     int64    root has it (the world's true hands), otherwise the
                                      annotation's own vertices with the model's faces
                                      (wrist hole capped by :func:`phrit.layer.mesh.close_holes`)
    gt_template   (T, 3)     float64  the true hand at the template's vertices (the open world's
                                      ``mt.correspondence @ gt_vertices``: all true hands share
                                      the template's topology), for dense correspondence; None
                                      where the root has no true hands or is not an open world
    annotation_id, is_left

Units: the world's files declare metres. Real YT3D is in pixels (``unit: px``, see
:mod:`phrit.formats.yt3d`); each such hand is scaled so that its mean bone length equals the
model template's, centred on its wrist, i.e. evaluated up to scale (the choice HALO's YT3D
protocol makes by using the authors' metric MANO fits instead).
"""

from __future__ import annotations

from pathlib import Path

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from phrit.formats._checks import json_array, load_json
from phrit.formats.mano_model import load_mano_model
from phrit.formats.ply import read_ply
from phrit.formats.yt3d import read_yt3d
from phrit.layer.mesh import close_holes
from phrit.layer.skeleton import bone_lengths
from phrit.mano import ManoLayer, fit_to_vertices, registration_keypoints

KEYPOINT_SOURCES = ("registration", "truth")
_MIRROR = np.array([-1.0, 1.0, 1.0])


def _first(batch: list):
    """Collate for batch size 1 with variable-size meshes: the sample itself."""
    if len(batch) != 1:
        raise ValueError(f"the YT3D loaders use batch_size 1, got a batch of {len(batch)}")
    return batch[0]


class YT3DSkeletonDataset(Dataset):
    """One YT3D-layout split, prepared for skeleton-driven reconstruction (module docstring).

    Args:
        root: folder holding ``<split>.json`` (and optionally ``truth/``).
        split: ``train`` / ``val`` / ``test`` (the json's stem).
        model_path: the MANO-format model (``MANO_RIGHT.pkl``) of the vertices' topology.
        keypoints: ``registration`` or ``truth`` (module docstring).
        limit: evaluate only the first ``limit`` annotations (None = all).
        fit_iters: Levenberg-Marquardt iterations of the bone-transformation fit.
    """

    def __init__(
        self,
        root: str | Path,
        split: str,
        model_path: str | Path,
        keypoints: str = "registration",
        limit: int | None = None,
        fit_iters: int = 30,
    ) -> None:
        if keypoints not in KEYPOINT_SOURCES:
            raise ValueError(f"keypoints must be one of {KEYPOINT_SOURCES}, got {keypoints!r}")
        self.root, self.split = Path(root), split
        path = self.root / f"{split}.json"
        data = read_yt3d(path)
        model = load_mano_model(model_path)
        if data.num_vertices != model.v_template.shape[0]:
            raise ValueError(
                f"{path}: vertices have {data.num_vertices} points, the model {model_path} has "
                f"{model.v_template.shape[0]} (they must share the MANO topology)"
            )
        if model.tip_vertex_ids is None:
            raise ValueError(
                f"{model_path}: the model has no tip vertex ids (needed for keypoints)"
            )
        n = len(data) if limit is None else min(int(limit), len(data))
        if n < 1:
            raise ValueError(f"{path}: no annotations to evaluate")
        self.annotation_ids = data.annotation_ids[:n]
        self.is_left = data.is_left[:n]
        sign = np.where(self.is_left[:, None, None], _MIRROR, 1.0)
        verts = data.vertices[:n] * sign  # right hands
        faces = np.asarray(model.f, dtype=np.int64)
        j_reg = model.J_regressor
        kp = np.stack([registration_keypoints(v, None, j_reg, model.tip_vertex_ids) for v in verts])
        if data.unit == "px":
            verts, kp = _to_metric(verts, kp, model, j_reg)
        if keypoints == "truth":
            kp = self._truth_keypoints(sign[:, 0])
        self.keypoints = kp.astype(np.float32)

        layer = ManoLayer(model, dtype=torch.float64)
        fit = fit_to_vertices(layer, verts, iters=fit_iters)
        self.fit_error_m = fit.mean_error.numpy()
        self.joint_frames = (
            layer.joint_frames(fit.pose, fit.betas, fit.trans).numpy().astype(np.float32)
        )
        self.lbs_vertices = fit.vertices.numpy()
        self.lbs_faces = close_holes(self.lbs_vertices[0], faces)[1]
        self._verts, self._faces = verts, faces
        self.truth_dir = self.root / "truth" / split
        # the open world's true hands share the template's topology: their places at the
        # template's vertices (``gt_template``) measure dense correspondence; real data has none
        self._model_template = None
        if self.truth_dir.is_dir():
            from phrit.world.generate import world_model_template

            self._model_template = world_model_template(self.root.parent)

    def _truth_keypoints(self, sign: np.ndarray) -> np.ndarray:
        path = self.root / "truth" / f"{self.split}_keypoints.json"
        if not path.is_file():
            raise FileNotFoundError(f"keypoints=truth: {path} does not exist")
        table = load_json(path, "YT3D truth keypoints file")
        if not isinstance(table, dict):
            raise ValueError(f"{path}: expected an object of annotation id -> (21, 3) keypoints")
        out = []
        for aid, s in zip(self.annotation_ids, sign, strict=True):
            key = f"{int(aid):06d}"
            if key not in table:
                raise ValueError(f"{path}: no keypoints for annotation {key}")
            out.append(json_array(table[key], f"{path}: annotation {key}", (21, 3)) * s)
        return np.stack(out)

    def __len__(self) -> int:
        return len(self.annotation_ids)

    def ground_truth(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """(V, 3), (F, 3) ground-truth mesh of annotation ``index`` as a right hand."""
        ply = self.truth_dir / f"{int(self.annotation_ids[index]):06d}.ply"
        if ply.is_file():
            mesh = read_ply(ply)
            if mesh.faces is None:
                raise ValueError(f"{ply}: a ground-truth mesh needs faces")
            v, f = mesh.vertices.astype(np.float64), np.asarray(mesh.faces, dtype=np.int64)
            if self.is_left[index]:
                v, f = v * _MIRROR, f[:, ::-1].copy()
            return v, f
        return close_holes(self._verts[index], self._faces)

    def __getitem__(self, index: int) -> dict:
        gt_v, gt_f = self.ground_truth(index)
        mt = self._model_template
        truth_ply = self.truth_dir / f"{int(self.annotation_ids[index]):06d}.ply"
        template = None
        if mt is not None and truth_ply.is_file():
            template = np.asarray(mt.correspondence @ gt_v)  # linear: mirrored with gt_v
        return {
            "gt_template": template,
            "keypoints": torch.from_numpy(self.keypoints[index]),
            "joint_frames": torch.from_numpy(self.joint_frames[index]),
            "lbs_vertices": self.lbs_vertices[index],
            "lbs_faces": self.lbs_faces,
            "gt_vertices": gt_v,
            "gt_faces": gt_f,
            "annotation_id": int(self.annotation_ids[index]),
            "is_left": bool(self.is_left[index]),
            "index": index,
        }


def _to_metric(verts: np.ndarray, kp: np.ndarray, model, j_reg) -> tuple[np.ndarray, np.ndarray]:
    """Pixel-unit hands -> metres: mean bone length set to the template's, wrist at the origin."""
    tmpl = registration_keypoints(np.asarray(model.v_template), None, j_reg, model.tip_vertex_ids)
    ref = float(bone_lengths(torch.as_tensor(tmpl)).mean())
    lengths = bone_lengths(torch.as_tensor(kp)).mean(dim=1).numpy()  # (N,)
    if (lengths <= 0).any():
        raise ValueError(f"YT3D annotation {int(np.argmin(lengths))}: degenerate skeleton")
    scale = (ref / lengths)[:, None, None]
    wrist = kp[:, :1]
    return (verts - wrist) * scale, (kp - wrist) * scale


class YT3DDataModule(L.LightningDataModule):
    """The test split of a YT3D-layout root for the skeleton-driven benchmark (batch size 1).

    Args: ``root``, ``model_path``, ``split`` (default ``test``) and the keyword arguments of
    :class:`YT3DSkeletonDataset`.
    """

    def __init__(self, root: str, model_path: str, split: str = "test", **options) -> None:
        super().__init__()
        self.root, self.model_path, self.split, self.options = root, model_path, split, options
        self.test_set = None

    def setup(self, stage: str | None = None) -> None:
        if self.test_set is None:
            self.test_set = YT3DSkeletonDataset(
                self.root, self.split, self.model_path, **self.options
            )

    def test_dataloader(self) -> DataLoader:
        return DataLoader(self.test_set, batch_size=1, shuffle=False, collate_fn=_first)
