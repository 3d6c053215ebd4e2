"""A batched, differentiable MANO-format linear blend skinning layer.

The layer evaluates any model in the MANO file format (the real MANO pickle or the open hand
world's fitted linear model, docs/design.md §4) the way MANO does (manopth ``manolayer.py``, smplx
``lbs.py``)::

    v_shaped  = v_template + shapedirs · betas                           (B, V, 3)
    J         = J_regressor · v_shaped                                   (B, 16, 3)
    feature   = concat_k (R_k - I).ravel()  for the 15 non-root joints   (B, 135)
    v_posed   = v_shaped + posedirs · feature                            (B, V, 3)
    G_k       = G_parent(k) · [R_k | J_k - J_parent(k)],  G_0 = [R_0 | J_0]
    v         = sum_k weights[:, k] (G_k · [I | -J_k]) · v_posed  +  transl

so a pure global rotation turns the hand about its root joint J_0 and ``transl`` is added last.
``(R_k - I).ravel()`` is row-major, joint-major: exactly the order of MANO's
``posedirs (V, 3, 135)`` (MANO's ``lrotmin``; smplx reshapes posedirs to ``(135, 3V)``).

Shape letters used in the docstrings:

    B batch   V vertices   F faces   S shape coefficients (betas)   C PCA pose components
    J = 16 MANO joints     K = 21 keypoints (OpenPose order)        N target points

Conventions (where docs/design.md and the paper leave a choice):

* **Pose forms.** ``hand_pose`` is *relative to the mean pose*: ``(B, 45)`` axis-angle, or
  ``(B, C)`` PCA coefficients with ``use_pca`` (``coeffs @ hands_components[:C]``); in both
  cases ``hands_mean`` is added unless ``flat_hand_mean`` -- the manopth / smplx convention.
  ``pose (B, 48)`` is the *full* axis-angle pose (global orient + 15 joint rotations, the
  rotations actually applied; MANO's ``fullpose``); it is used as is, never shifted by
  ``hands_mean``, whatever ``flat_hand_mean`` says. This is the form stored in registrations
  (``pose``, ``betas``, ``trans``) and the one the fitting tools return, so a registration's
  ``pose`` reproduces its ``v`` with any layer built on the same model. ``ManoOutput.full_pose``
  gives the full pose of any call. A 48-vector stored relative to the mean (FreiHAND-style) is
  evaluated with ``global_orient=p[:, :3], hand_pose=p[:, 3:]`` and ``flat_hand_mean=False``.
* **Joints** are the posed MANO joints (``G_k`` translations, + ``transl``) in MANO order;
  **keypoints** are those 16 + the 5 tip vertices (thumb, index, middle, ring, pinky) reordered
  by ``conventions.MANO21_TO_OPENPOSE``.
* **Left hands** (docs/design.md §1: the model is a right hand; a left hand is its mirror x -> -x).
  With ``is_left`` the parameters are those of the *left* hand in its own (mirrored) world:
  the layer maps them to the right hand -- axis-angle vectors (global orient, axis-angle
  ``hand_pose``, ``pose``) ``(rx, ry, rz) -> (rx, -ry, -rz)``, ``transl`` x -> -x -- runs
  the right model, and mirrors vertices, joints and keypoints back (x -> -x). PCA coefficients
  and betas are shared with the right hand (the left pose space is the mirrored right one),
  and the left mean pose is the mirrored ``hands_mean``. Hence
  ``left(mirror(params)) == mirror(right(params))`` exactly. Mirroring flips the triangle
  winding: use ``faces(is_left=True)`` (columns 0, 2, 1) for left meshes. ``is_left`` is a
  bool or a ``(B,)`` bool tensor (mixed batches).
* **Rotations** and the kinematic chain are :mod:`phrit.geometry.transforms`'s.
* ``betas`` may have fewer columns than the model's S (the rest are zero), never more.
* Precision: the layer runs in its ``dtype`` (float32 or float64) end to end.

The fitting tools (Levenberg-Marquardt registration) are :mod:`phrit.mano.fit`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from phrit.conventions import MANO21_TO_OPENPOSE, MANO_PARENTS, NUM_MANO_JOINTS
from phrit.geometry.transforms import (
    axis_angle_to_matrix,
    kinematic_chain,
    skew,
    skinning_transforms,
    so3_left_jacobian,
)
from phrit.layer.skeleton import parse_is_left

__all__ = ["NUM_POSE", "ManoLayer", "ManoOutput", "registration_keypoints"]

NUM_POSE = 3 * NUM_MANO_JOINTS  # 48
NUM_HAND_POSE = NUM_POSE - 3  # 45
NUM_POSE_FEATURE = 9 * (NUM_MANO_JOINTS - 1)  # 135


def registration_keypoints(
    vertices: np.ndarray, joints: np.ndarray | None, j_regressor, tip_vertex_ids: np.ndarray
) -> np.ndarray:
    """(K, 3) OpenPose keypoints of a registration (V, 3): its 16 joints + 5 tip vertices.

    ``joints`` (16, 3) are the registration's posed joints (``J_transformed``); when None they
    are regressed, ``j_regressor (16, V) @ vertices``. The order is
    ``conventions.MANO21_TO_OPENPOSE``, as :attr:`ManoOutput.keypoints`.
    """
    if joints is None:
        joints = j_regressor @ vertices
    return np.concatenate([joints, vertices[tip_vertex_ids]])[MANO21_TO_OPENPOSE]


# --- output -------------------------------------------------------------------------------
@dataclass
class ManoOutput:
    """Result of :class:`ManoLayer`. All in metres, in the caller's (left or right) frame.

    vertices (B, V, 3); joints (B, 16, 3) posed MANO joints in MANO order; keypoints (B, 21, 3)
    in OpenPose order; full_pose (B, 48) the full axis-angle pose applied (registration form);
    betas (B, S) as used (padded to S).
    """

    vertices: Tensor
    joints: Tensor
    keypoints: Tensor
    full_pose: Tensor
    betas: Tensor


# --- the layer ----------------------------------------------------------------------------
def _np(model: Any, name: str) -> np.ndarray:
    if not hasattr(model, name):
        raise ValueError(f"MANO model has no attribute {name!r}")
    value = getattr(model, name)
    if hasattr(value, "toarray"):  # scipy.sparse
        value = value.toarray()
    elif hasattr(value, "r") and not isinstance(value, np.ndarray):  # chumpy
        value = value.r
    return np.asarray(value)


def _check_shape(name: str, arr: np.ndarray, shape: tuple) -> None:
    ok = arr.ndim == len(shape) and all(
        s is None or a == s for a, s in zip(arr.shape, shape, strict=False)
    )
    if not ok:
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"MANO model.{name}: expected shape {want}, got {arr.shape}")
    if np.issubdtype(arr.dtype, np.floating) and not np.isfinite(arr).all():
        raise ValueError(f"MANO model.{name}: contains NaN or inf")


class ManoLayer(nn.Module):
    """MANO-format LBS layer (see the module docstring for every convention).

    Args:
        model: a MANO-format model -- any object with the attributes ``v_template (V, 3)``,
            ``f (F, 3)``, ``weights (V, 16)``, ``J_regressor (16, V)`` (dense or
            scipy.sparse), ``kintree_table (2, 16)``, ``shapedirs (V, 3, S)``,
            ``posedirs (V, 3, 135)``, ``hands_components (>= C, 45)``, ``hands_mean (45,)``,
            ``tip_vertex_ids (5,) | None`` (e.g. ``phrit.formats.mano_model.ManoModelData``),
            or a path to a MANO-format pickle, read with
            ``phrit.formats.mano_model.load_mano_model``.
        use_pca: ``hand_pose`` holds ``num_pca_comps`` PCA coefficients instead of 45 values.
        num_pca_comps: C, 1..len(hands_components).
        flat_hand_mean: if False (default), ``hand_pose`` is relative to ``hands_mean``.
        dtype: torch.float32 or torch.float64; every buffer and output has it.
        tip_vertex_ids: (5,) thumb..pinky tip vertices, overriding the model's (required one
            way or the other: the keypoints need them).
    """

    def __init__(
        self,
        model: Any,
        use_pca: bool = False,
        num_pca_comps: int = 6,
        flat_hand_mean: bool = False,
        dtype: torch.dtype = torch.float32,
        tip_vertex_ids: Any = None,
    ) -> None:
        super().__init__()
        if dtype not in (torch.float32, torch.float64):
            raise ValueError(f"dtype: expected torch.float32 or torch.float64, got {dtype}")
        if isinstance(model, str | os.PathLike):
            path = Path(model)
            if not path.is_file():
                raise FileNotFoundError(f"MANO model file not found: {path}")
            from phrit.formats.mano_model import load_mano_model

            model = load_mano_model(path)

        v_template = _np(model, "v_template").astype(np.float64)
        _check_shape("v_template", v_template, (None, 3))
        nv = v_template.shape[0]
        faces = _np(model, "f")
        _check_shape("f", faces, (None, 3))
        if not np.issubdtype(faces.dtype, np.integer):
            if not np.array_equal(faces, np.round(faces)):
                raise ValueError("MANO model.f: face indices must be integers")
        faces = faces.astype(np.int64)
        if faces.size and (faces.min() < 0 or faces.max() >= nv):
            raise ValueError(f"MANO model.f: vertex index out of range [0, {nv})")
        weights = _np(model, "weights").astype(np.float64)
        _check_shape("weights", weights, (nv, NUM_MANO_JOINTS))
        j_regressor = _np(model, "J_regressor").astype(np.float64)
        _check_shape("J_regressor", j_regressor, (NUM_MANO_JOINTS, nv))
        kintree = _np(model, "kintree_table").astype(np.int64)
        _check_shape("kintree_table", kintree, (2, NUM_MANO_JOINTS))
        parents = kintree[0].copy()
        parents[0] = -1
        if not np.array_equal(parents[1:], MANO_PARENTS[1:]):
            raise ValueError(
                "MANO model.kintree_table: parents "
                f"{parents.tolist()} differ from the MANO hand's {MANO_PARENTS.tolist()}"
            )
        shapedirs = _np(model, "shapedirs").astype(np.float64)
        _check_shape("shapedirs", shapedirs, (nv, 3, None))
        posedirs = _np(model, "posedirs").astype(np.float64)
        _check_shape("posedirs", posedirs, (nv, 3, NUM_POSE_FEATURE))
        components = _np(model, "hands_components").astype(np.float64)
        _check_shape("hands_components", components, (None, NUM_HAND_POSE))
        hands_mean = _np(model, "hands_mean").astype(np.float64).reshape(-1)
        _check_shape("hands_mean", hands_mean, (NUM_HAND_POSE,))
        if tip_vertex_ids is None:
            tip_vertex_ids = getattr(model, "tip_vertex_ids", None)
        if tip_vertex_ids is None:
            raise ValueError(
                "MANO model has no tip_vertex_ids (needed for the 21 keypoints); pass "
                "tip_vertex_ids=... (for the real MANO right hand: "
                "phrit.conventions.MANO_RIGHT_TIP_VERTEX_IDS)"
            )
        tips = np.asarray(tip_vertex_ids).reshape(-1)
        if tips.shape != (5,) or not np.issubdtype(tips.dtype, np.integer):
            raise ValueError(f"tip_vertex_ids: expected 5 integer vertex ids, got {tips!r}")
        if tips.min() < 0 or tips.max() >= nv:
            raise ValueError(f"tip_vertex_ids: {tips.tolist()} out of range [0, {nv})")
        if use_pca and not 1 <= num_pca_comps <= components.shape[0]:
            raise ValueError(
                f"num_pca_comps: expected 1..{components.shape[0]}, got {num_pca_comps}"
            )

        self.use_pca = bool(use_pca)
        self.num_pca_comps = int(num_pca_comps) if use_pca else NUM_HAND_POSE
        self.flat_hand_mean = bool(flat_hand_mean)
        self.parents: list[int] = parents.tolist()

        def buf(name: str, arr: np.ndarray, dt: torch.dtype = dtype, keep: bool = True) -> None:
            tensor = torch.as_tensor(np.ascontiguousarray(arr), dtype=dt)
            self.register_buffer(name, tensor, persistent=keep)

        buf("v_template", v_template)
        buf("shapedirs", shapedirs)
        # (V, 3, 135) -> (135, 3V): feature (B, 135) @ posedirs -> offsets (B, 3V), as smplx.
        buf("posedirs", posedirs.reshape(nv * 3, NUM_POSE_FEATURE).T)
        buf("J_regressor", j_regressor)
        buf("weights", weights)
        buf("faces_right", faces, torch.long)
        buf("tip_vertex_ids", tips.astype(np.int64), torch.long)
        buf("hands_mean", np.zeros(NUM_HAND_POSE) if flat_hand_mean else hands_mean)
        buf("hands_components", components[: self.num_pca_comps] if use_pca else components)
        # Derived tables (not saved in state dicts: rebuilt from the model).
        buf("keypoint_order", MANO21_TO_OPENPOSE.astype(np.int64), torch.long, keep=False)
        buf("parents_index", np.maximum(parents, 0), torch.long, keep=False)
        desc = np.eye(NUM_MANO_JOINTS)
        for k in range(1, NUM_MANO_JOINTS):  # parents precede children (checked above)
            desc[:, k] += desc[:, parents[k]]
        buf("descendant_mask", desc > 0, keep=False)
        # d J / d betas (16, 3, S): the joints' shape directions
        buf("joint_shapedirs", np.einsum("jv,vcs->jcs", j_regressor, shapedirs), keep=False)
        # Layouts for the Jacobian: (15, 9, 3 V) and (S, 3, V) with coordinates before vertices,
        # and the weights summed over each joint's subtree (16, V).
        pd = posedirs.reshape(nv, 3, NUM_MANO_JOINTS - 1, 9).transpose(2, 3, 1, 0)
        buf("posedirs_cv", pd.reshape(NUM_MANO_JOINTS - 1, 9, 3 * nv), keep=False)
        buf("shapedirs_cv", shapedirs.transpose(2, 1, 0), keep=False)
        buf("descendant_weights", (desc > 0) @ weights.T, keep=False)

    # -- properties -----------------------------------------------------------------------
    @property
    def dtype(self) -> torch.dtype:
        return self.v_template.dtype

    @property
    def num_vertices(self) -> int:
        return self.v_template.shape[0]

    @property
    def num_betas(self) -> int:
        return self.shapedirs.shape[-1]

    @property
    def hand_pose_dim(self) -> int:
        """Width of ``hand_pose``: C with ``use_pca``, else 45."""
        return self.num_pca_comps

    def faces(self, is_left: bool = False) -> Tensor:
        """Triangles (F, 3), long; the winding is flipped (columns 0, 2, 1) for a left hand."""
        return self.faces_right[:, [0, 2, 1]] if parse_is_left(is_left, None) else self.faces_right

    # -- input handling -------------------------------------------------------------------
    def _param(self, name: str, x: Any, widths: tuple[int, int]) -> Tensor:
        t = x if isinstance(x, Tensor) else torch.as_tensor(np.asarray(x, dtype=np.float64))
        if not (t.is_floating_point() or t.dtype in (torch.int32, torch.int64)):
            raise ValueError(f"{name}: expected a real-valued tensor, got dtype {t.dtype}")
        t = t.to(dtype=self.dtype, device=self.v_template.device)
        lo, hi = widths
        want = f"(B, {lo})" if lo == hi else f"(B, {lo}..{hi})"
        if t.ndim != 2 or not lo <= t.shape[1] <= hi:
            raise ValueError(f"{name}: expected shape {want}, got {tuple(t.shape)}")
        finite = torch.isfinite(t).all(dim=1)
        if not bool(finite.all()):
            idx = int((~finite).nonzero()[0, 0])
            raise ValueError(f"{name}: NaN or inf at sample index {idx}")
        return t

    def _mirror_sign(self, is_left: Any, batch: int) -> Tensor | None:
        """None for right hands, else (B, 1) with -1 for left samples and +1 for right ones."""
        flags = parse_is_left(is_left, batch)  # strict: "false" / None / 2 are errors
        if isinstance(flags, bool):
            if not flags:
                return None
            return torch.full((batch, 1), -1.0, dtype=self.dtype, device=self.v_template.device)
        return 1.0 - 2.0 * flags.to(device=self.v_template.device, dtype=self.dtype)[:, None]

    def full_pose(
        self,
        global_orient: Any = None,
        hand_pose: Any = None,
        *,
        pose: Any = None,
        is_left: Any = False,
    ) -> Tensor:
        """The full axis-angle pose (B, 48) that these inputs apply (registration form), in the
        caller's (left or right) convention."""
        given, batch = self._validate(global_orient, hand_pose, None, None, pose)
        sign = self._mirror_sign(is_left, batch)
        full = self._assemble(self._to_right(given, sign), batch)[0]
        return full if sign is None else self._mirror(full, sign)

    def _validate(self, global_orient, hand_pose, betas, transl, pose):
        """Check every given parameter; returns ({name: (B, .) tensor}, B)."""
        given = {}
        if pose is not None:
            if global_orient is not None or hand_pose is not None:
                raise ValueError("pose: give either pose (B, 48) or global_orient/hand_pose")
            given["pose"] = self._param("pose", pose, (NUM_POSE, NUM_POSE))
        if global_orient is not None:
            given["global_orient"] = self._param("global_orient", global_orient, (3, 3))
        if hand_pose is not None:
            width = self.hand_pose_dim
            given["hand_pose"] = self._param("hand_pose", hand_pose, (width, width))
        if betas is not None:
            given["betas"] = self._param("betas", betas, (1, self.num_betas))
        if transl is not None:
            given["transl"] = self._param("transl", transl, (3, 3))
        sizes = {k: v.shape[0] for k, v in given.items()}
        if len(set(sizes.values())) > 1:
            desc = ", ".join(f"{k} has B={b}" for k, b in sizes.items())
            raise ValueError(f"batch size mismatch: {desc}")
        return given, next(iter(sizes.values()), 1)

    def _to_right(self, given: dict[str, Tensor], sign: Tensor | None) -> dict[str, Tensor]:
        """Mirror a left hand's caller-side inputs into the right model's frame.

        Axis-angle inputs and transl are mirrored; PCA coefficients and betas are shared (the
        mean and the components then apply in the right frame, i.e. the left mean pose is the
        mirrored ``hands_mean``)."""
        if sign is None:
            return given
        out = dict(given)
        for key in ("pose", "global_orient") + (() if self.use_pca else ("hand_pose",)):
            if key in out:
                out[key] = self._mirror(out[key], sign)
        if "transl" in out:
            out["transl"] = torch.cat([out["transl"][:, :1] * sign, out["transl"][:, 1:]], 1)
        return out

    def _assemble(self, given: dict[str, Tensor], batch: int):
        """Right-frame full pose (B, 48), betas (B, S), transl (B, 3) with defaults."""
        zeros = self.v_template.new_zeros
        if "pose" in given:
            full = given["pose"]
        else:
            orient = given.get("global_orient", zeros(batch, 3))
            if "hand_pose" in given:
                hp = given["hand_pose"]
                hp = hp @ self.hands_components if self.use_pca else hp
            else:
                hp = zeros(batch, NUM_HAND_POSE)
            full = torch.cat([orient, hp + self.hands_mean], dim=1)
        b = given.get("betas", zeros(batch, self.num_betas))
        if b.shape[1] < self.num_betas:
            b = torch.cat([b, zeros(batch, self.num_betas - b.shape[1])], dim=1)
        t = given.get("transl", zeros(batch, 3))
        return full, b, t

    # -- forward --------------------------------------------------------------------------
    def forward(
        self,
        global_orient: Any = None,
        hand_pose: Any = None,
        betas: Any = None,
        transl: Any = None,
        *,
        pose: Any = None,
        is_left: Any = False,
    ) -> ManoOutput:
        """Pose and shape the hand.

        Args:
            global_orient: (B, 3) axis-angle of the root, about the root joint.
            hand_pose: (B, 45) axis-angle or (B, C) PCA coefficients, relative to the mean
                pose unless ``flat_hand_mean``.
            betas: (B, S') shape coefficients, S' <= S (zero-padded).
            transl: (B, 3) translation, metres, added last.
            pose: (B, 48) full axis-angle pose (registration form), instead of
                ``global_orient`` / ``hand_pose``; used as is.
            is_left: bool or (B,) bool: parameters of a mirrored (left) hand.
        Missing parameters are zeros (B from the others, 1 if none is given). Tensors, numpy
        arrays and nested lists are accepted and cast to the layer's dtype and device.

        Returns:
            :class:`ManoOutput` with vertices (B, V, 3), joints (B, 16, 3), keypoints
            (B, 21, 3), full_pose (B, 48), betas (B, S).
        """
        given, batch = self._validate(global_orient, hand_pose, betas, transl, pose)
        sign = self._mirror_sign(is_left, batch)
        full, b, t = self._assemble(self._to_right(given, sign), batch)
        return self._posed(full, b, t, sign)

    def joint_frames(self, pose: Any, betas: Any = None, transl: Any = None) -> Tensor:
        """The posed joints' rigid frames ``[G_k | G_k.t + transl]`` of a right hand, (B, 16, 4, 4).

        ``G_k`` is the kinematic chain of the module docstring: it maps the shaped rest pose's
        joint-``k`` neighbourhood, centred on the rest joint ``J_k``, to the posed hand, so
        ``frames[:, k] @ [x - J_k, 1]`` is the rigid motion of bone ``k`` (no pose correctives)
        and the translation column is the posed joint (:attr:`ManoOutput.joints`). These are
        the "ground-truth bone transformations" NASA and HALO are driven by.

        Args:
            pose: (B, 48) full axis-angle pose (registration form).
            betas: (B, S') shape coefficients (zero-padded), or None.
            transl: (B, 3) metres, or None.
        """
        given, batch = self._validate(None, None, betas, transl, pose)
        full, b, t = self._assemble(given, batch)
        parts = self._lbs_parts(full, b)
        frames = torch.zeros(batch, NUM_MANO_JOINTS, 4, 4, dtype=self.dtype, device=full.device)
        frames[:, :, :3, :3] = parts["g_rot"]
        frames[:, :, :3, 3] = parts["g_t"] + t[:, None]
        frames[:, :, 3, 3] = 1.0
        return frames

    def _posed(
        self, full: Tensor, betas: Tensor, transl: Tensor, sign: Tensor | None, parts=None
    ) -> ManoOutput:
        """Unchecked evaluation from right-frame (B, 48), (B, S), (B, 3); ``sign`` (B, 1) or
        None mirrors the outputs (and reports the full pose) back into the left frame.
        ``parts``: this pose's :meth:`_lbs_parts`, when already computed."""
        if parts is None:
            parts = self._lbs_parts(full, betas)
        verts, joints = parts["verts"], parts["g_t"]
        verts = verts + transl[:, None]
        joints = joints + transl[:, None]
        tips = verts[:, self.tip_vertex_ids]
        keypoints = torch.cat([joints, tips], dim=1)[:, self.keypoint_order]
        if sign is not None:
            flip = torch.cat([sign, torch.ones_like(sign), torch.ones_like(sign)], dim=1)
            verts, joints, keypoints = (x * flip[:, None] for x in (verts, joints, keypoints))
            full = self._mirror(full, sign)
        return ManoOutput(verts, joints, keypoints, full, betas)

    def _evaluate(
        self, pose: Tensor, betas: Tensor, transl: Tensor, sign: Tensor | None
    ) -> ManoOutput:
        """Unchecked evaluation from caller-frame full pose (B, 48), betas (B, S), transl."""
        if sign is not None:
            pose = self._mirror(pose, sign)
            transl = torch.cat([transl[:, :1] * sign, transl[:, 1:]], dim=1)
        return self._posed(pose, betas, transl, sign)

    @staticmethod
    def _mirror(rotvec: Tensor, sign: Tensor) -> Tensor:
        """Mirror (B, 3k) rows where sign (B, 1) is -1: (rx, ry, rz) -> (rx, -ry, -rz)."""
        batch = rotvec.shape[0]
        r = rotvec.reshape(batch, -1, 3)
        s = torch.cat([torch.ones_like(sign), sign, sign], dim=1)[:, None]
        return (r * s).reshape(batch, -1)

    def _lbs_parts(self, full_pose: Tensor, betas: Tensor) -> dict[str, Tensor]:
        """Right-hand LBS (no translation) and the intermediates its Jacobian needs."""
        batch = full_pose.shape[0]
        v_shaped = self.v_template + torch.einsum("vcs,bs->bvc", self.shapedirs, betas)
        joints = torch.einsum("jv,bvc->bjc", self.J_regressor, v_shaped)
        rot = axis_angle_to_matrix(full_pose.reshape(batch, NUM_MANO_JOINTS, 3))
        eye = torch.eye(3, dtype=rot.dtype, device=rot.device)
        feature = (rot[:, 1:] - eye).reshape(batch, NUM_POSE_FEATURE)
        v_posed = v_shaped + (feature @ self.posedirs).reshape(batch, -1, 3)

        # Kinematic chain G_k: (B, 16, 3, 3), (B, 16, 3) = posed joints; A_k = G_k [I | -J_k]
        g_rot_t, g_t_t = kinematic_chain(rot, joints, self.parents)
        a_t = skinning_transforms(g_rot_t, g_t_t, joints)
        t_rot = torch.einsum("vj,bjcd->bvcd", self.weights, g_rot_t)
        t_t = torch.einsum("vj,bjc->bvc", self.weights, a_t)
        verts = (t_rot @ v_posed[..., None])[..., 0] + t_t
        return {
            "verts": verts,
            "g_t": g_t_t,
            "g_rot": g_rot_t,
            "a_t": a_t,
            "t_rot": t_rot,
            "rot": rot,
            "v_posed": v_posed,
        }

    # -- analytic Jacobian ----------------------------------------------------------------
    def jacobian(
        self, pose: Any, betas: Any = None, transl: Any = None, is_left: Any = False
    ) -> tuple[ManoOutput, Tensor, Tensor]:
        """Exact Jacobians of vertices and joints w.r.t. the registration-form parameters.

        Args: pose (B, 48) full pose, betas (B, S') (S' <= S, zero-padded), transl (B, 3),
        is_left as in :meth:`forward`.

        Returns:
            (output, d_vertices (B, V, 3, P), d_joints (B, 16, 3, P)) with the P = 48 + 3 + S
            columns ordered [pose (48, joint-major), transl (3), betas (S)] (strided views).

        Closed form (right frame): a change ``δ`` of joint m's axis-angle turns everything
        below m by the world-frame angular velocity ``ω = G_parent(m) J_l(r_m) δ`` (``J_l``
        the left Jacobian of SO(3)), so ``dv_i = ω × Σ_{k ⊒ m} w_ik (u_ik - g_m)`` (``u_ik`` =
        vertex i moved by joint k, ``g_m`` = posed joint m) plus the pose-corrective term
        ``T_i posedirs_i · dvec(R_m)``; betas act through v_shaped and the joints. Left hands:
        the right Jacobian with rows and columns mirrored.
        """
        given, batch = self._validate(None, None, betas, transl, pose)
        if "pose" not in given:
            raise ValueError("pose: required (B, 48) full pose")
        sign = self._mirror_sign(is_left, batch)
        full, b, t = self._assemble(self._to_right(given, sign), batch)
        out, jv_t, jj_t = self._jacobian_right(full, b, t, sign)
        return out, jv_t.permute(0, 3, 2, 1), jj_t.permute(0, 3, 2, 1)

    def _evaluate_jacobian(
        self, pose: Tensor, betas: Tensor, transl: Tensor, sign: Tensor | None
    ) -> tuple[ManoOutput, Tensor, Tensor]:
        """Unchecked Jacobians from caller-frame (B, 48), (B, S), (B, 3), in the transposed
        layout (B, P, 3, V) and (B, P, 3, 16) (contiguous, for JᵀJ as one matmul)."""
        if sign is not None:
            pose = self._mirror(pose, sign)
            transl = torch.cat([transl[:, :1] * sign, transl[:, 1:]], dim=1)
        return self._jacobian_right(pose, betas, transl, sign)

    def _jacobian_right(self, full, betas, transl, sign):
        batch, nv, nj, ns = full.shape[0], self.num_vertices, NUM_MANO_JOINTS, self.num_betas
        parts = self._lbs_parts(full, betas)
        g_rot, g_t, a_t = parts["g_rot"], parts["g_t"], parts["a_t"]
        rot = parts["rot"]
        t_rot = parts["t_rot"].permute(0, 2, 3, 1)  # (B, 3 c, 3 d, V)
        eye = torch.eye(3, dtype=full.dtype, device=full.device)
        desc = self.descendant_mask  # (16, 16): [m, k] = k is m or below it

        # World-frame angular velocities omega[b, m, j, :] of axis-angle component j.
        j_left = so3_left_jacobian(full.reshape(batch, nj, 3))  # (B, 16, 3, 3)
        g_parent = torch.cat([eye.expand(batch, 1, 3, 3), g_rot[:, self.parents_index[1:]]], 1)
        omega = (g_parent @ j_left).transpose(-1, -2)  # (B, 16 m, 3 j, 3)

        # Vertices: omega x Y_m with Y_m,i = sum_{k below m} w_ik (u_ik - g_m), layout (c, V).
        u = g_rot @ parts["v_posed"].transpose(1, 2)[:, None] + a_t[..., None]  # (B,16,3,V)
        wu = (u * self.weights.T[:, None, :]).reshape(batch, nj, 3 * nv)
        w_below = self.descendant_weights[None, :, None, :]  # (1, 16, 1, V)
        y = (desc @ wu).reshape(batch, nj, 3, nv) - w_below * g_t[..., None]  # (B, 16, 3, V)
        # omega x y = [omega]x y: (B*16, 3j*3c, 3) @ (B*16, 3, V)
        skew_omega = skew(omega).reshape(batch * nj, 9, 3)
        dv_pose = (skew_omega @ y.reshape(batch * nj, 3, nv)).reshape(batch, nj, 3, 3, nv)
        # Pose correctives: dvec(R_m) / dr_mj = ([J_l e_j]x R_m).ravel() for m >= 1, rotated by
        # the vertex's blended transform T_i.
        d_rot = skew(j_left[:, 1:].transpose(-1, -2)) @ rot[:, 1:, None]  # (B,15,3j,3,3)
        d_rot = d_rot.reshape(batch, nj - 1, 3, 9).transpose(0, 1)  # (15, B, 3j, 9)
        dvp = d_rot.reshape(nj - 1, batch * 3, 9) @ self.posedirs_cv  # (15, B*3j, 3d*V)
        dvp = dvp.reshape(nj - 1, batch, 3, 3, nv).transpose(0, 1)  # (B, 15, 3j, 3d, V)
        dv_off = dv_pose[:, 1:]  # += T_i dvp, in place (3 fused multiply-adds, no copies)
        for d in range(3):
            dv_off.addcmul_(t_rot[:, None, None, :, d], dvp[:, :, :, None, d])
        dv_pose = dv_pose.reshape(batch, NUM_POSE, 3, nv)
        # Joints: d g_k / d r_mj = [k below m] omega_mj x (g_k - g_m), layout (c, k).
        diff = (g_t[:, None, :, :] - g_t[:, :, None, :]).transpose(-1, -2)  # (B, 16m, 3, 16k)
        dj_pose = (skew_omega @ diff.reshape(batch * nj, 3, nj)).reshape(batch, nj, 3, 3, nj)
        dj_pose = (dj_pose * desc[None, :, None, None, :]).reshape(batch, NUM_POSE, 3, nj)

        # Betas: through v_shaped and the rest joints J (a chain of translations).
        d_rest = self.joint_shapedirs  # (16, 3, S)
        dg = [d_rest[0].expand(batch, 3, ns)]
        for k in range(1, nj):
            p = self.parents[k]
            dg.append(dg[p] + g_rot[:, p] @ (d_rest[k] - d_rest[p]))
        dg_beta = torch.stack(dg, dim=1)  # (B, 16, 3, S)
        da = dg_beta - g_rot @ d_rest  # (B, 16, 3, S)
        sd = self.shapedirs_cv  # (S, 3 d, V)
        dv_beta = da.permute(0, 3, 2, 1) @ self.weights.T  # (B, S, 3, V)
        for d in range(3):
            dv_beta.addcmul_(t_rot[:, None, :, d], sd[None, :, None, d])
        dj_beta = dg_beta.permute(0, 3, 2, 1)  # (B, S, 3, 16)

        ident = eye[None, :, :, None]
        jv = torch.cat([dv_pose, ident.expand(batch, 3, 3, nv), dv_beta], dim=1)
        jj = torch.cat([dj_pose, ident.expand(batch, 3, 3, nj), dj_beta], dim=1)
        out = self._posed(full, betas, transl, sign, parts)
        if sign is not None:
            ones = torch.ones_like(sign)
            rows = torch.cat([sign, ones, ones], dim=1)[:, None, :, None]  # output x flips
            cols = torch.cat(
                [
                    torch.cat([ones, sign, sign], 1).repeat(1, nj),
                    torch.cat([sign, ones, ones], 1),
                    ones.expand(batch, ns),
                ],
                dim=1,
            )[:, :, None, None]
            jv, jj = jv * rows * cols, jj * rows * cols
        return out, jv, jj

    def forward_registration(self, registration: Mapping, is_left: Any = False) -> ManoOutput:
        """Evaluate a registration-like mapping: ``pose`` (48,) or (B, 48), ``betas`` (S',) or
        (B, S'), ``trans`` (3,) or (B, 3) (missing keys are zeros). The pose is the full pose."""
        if "pose" not in registration:
            raise ValueError("registration: has no 'pose' (the 48-vector full pose)")

        def batched(key: str) -> Any:
            value = registration.get(key)
            if value is None:
                return None
            value = value if isinstance(value, Tensor) else np.asarray(value, dtype=np.float64)
            return value[None] if value.ndim == 1 else value

        return self(
            pose=batched("pose"),
            betas=batched("betas"),
            transl=batched("trans"),
            is_left=is_left,
        )
