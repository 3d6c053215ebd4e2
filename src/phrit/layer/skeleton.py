"""Skeleton geometry: bone frames, local coordinate systems, local pose and bone lengths.

Paper §3.1 (HALO's construction, made robust); design §2. Pure torch, batched, differentiable
(nothing is detached), no Python loop over the batch.

Shape letters
-------------
``B`` batch (hands), ``K`` = 21 keypoints, ``J`` = 20 bones, ``P`` = 16 parts, ``F`` = 5 fingers,
``N`` points, ``D`` = 17 padded local-pose width, ``E`` = 5 padded bone-length width,
``...`` any leading batch dimensions.

Conventions (keypoint order, bones, parts: :mod:`phrit.conventions`)
--------------------------------------------------------------------
* Keypoints ``(B, 21, 3)`` in metres, OpenPose order, right hands. Bone ``j`` (1..20) runs from
  ``BONE_START[j - 1]`` to keypoint ``j``; per-bone arrays hold bone ``j`` at index ``j - 1``.
* ``b_j = k_j - k_parent(j)``, ``l_j = |b_j|``, ``b̂_j = b_j / l_j``.
* Palm-plane normals ``n_i = normalize(b̂_i × b̂_{i+1})``, i = 0..3, over the palmar bones
  thumb -> pinky. For a right hand this points out of the palm (palmar side). Per-finger
  reference normals ``r = [n0, n1, (n1 + n2) / 2, (n2 + n3) / 2, n3]`` (not re-normalised:
  Gram–Schmidt normalises).
* Bone frame ``B_j`` (4×4, maps bone-local to world): translation = bone midpoint, rotation
  columns (x, y, z), right-handed, orthonormal, ``z = b̂_j``.

  - palmar and level-0 finger bones (the design rule, ``level0_frames="reference"``): ``x`` = the
    finger's reference normal made orthogonal to ``z`` (Gram–Schmidt), ``y = z × x``;
  - level-1 and level-2 finger bones: the parent's frame carried by the *minimal rotation*
    taking the parent's ``z`` onto the child's ``z`` (no added twist).

  ``level0_frames="propagate"`` carries level-0 frames from the palmar frame by the minimal
  rotation too. That is *not* the design default, but note why it exists: under the reference rule
  a level-0 bone flexed by 90° at its first joint (a fist) is parallel to ``r`` and its frame
  is undefined (it flips by 180° about ``z`` as the flexion passes 90°); the propagated frame
  is smooth there. HALO's code (``PoseConverter.compute_local_coordinate_system``) also
  propagates: it builds the frame with ``z`` = the level-0 bone by rotating the palmar frame.
  The canonical frames ``T_i`` must be computed with the same rule as the posed ones.
* Minimal rotation (:func:`minimal_rotation_from_z`), in the parent frame, with ``v`` the
  child direction: ``R = I + [c]× + [c]×² / (1 + v_z)``, ``c = e_z × v``. For ``v_z > 0`` that
  closed form is used as is (it is exact and well conditioned, so nearly coincident ``z``, the
  common case, is fine). For ``v_z <= 0`` it is rewritten with the azimuth
  ``(c_x, c_y) = (v_x, v_y) / |(v_x, v_y)|`` as ``k v_a v_b = (1 - v_z) c_a c_b``, which stays
  bounded up to the antiparallel limit. Exactly antiparallel (a bone folded back onto its
  parent, where no unique minimal rotation exists) falls back to the half turn about the
  parent's ``y`` axis, i.e. the limit of a pure flexion, so the output stays a finite proper
  rotation; :func:`validate_keypoints` rejects such input (within ``angle_eps``) by default.
* Joint angles of a child bone relative to its parent bone's frame, ``v = R_parent^T b̂_child``:
  ``flexion = atan2(v_x, v_z)``, ``abduction = atan2(-v_y, |(v_x, v_z)|)`` (atan2, never
  arccos). For a right hand positive flexion bends the finger towards the palm and positive
  abduction tilts it towards ``-y``, the pinky side. The first joint of each finger is the
  level-0 bone relative to its palmar bone (thumb: at the CMC keypoint).
* Local pose ``θ`` ``(B, 16, 17)`` with a mask (True = real entry, padding = 0):

  - palm (part 0): 4 spreads ``∠(b̂_i, b̂_{i+1})`` of adjacent palmar bones, 3 arches
    ``∠(n_i, n_{i+1})`` (unsigned, in [0, π], as design §2 writes it), then (abduction, flexion) at
    the first joints of thumb, index, middle, ring, pinky = 17;
  - level-0 / level-1 finger part: (abduction, flexion) at its base joint (its bone relative
    to its parent), then at its end joint (its child bone relative to it) = 4;
  - level-2 finger part: its base joint only = 2.

  ``∠(u, v) = 2 atan2(|û - v̂|, |û + v̂|)``. :data:`POSE_ENTRY_NAMES` names every entry.
* Bone-length features ``L`` ``(B, 16, 5)`` with a mask: palm = the 5 palmar bone lengths
  (thumb -> pinky), a finger part = its own bone length.
* Left hands: ``is_left`` mirrors x -> -x first, so every output (frames included) lives in the
  mirrored, right-hand space; map results back with :func:`mirror_keypoints` /
  :func:`mirror_frames`.
* ``validate=False`` skips the checks; degenerate input then still gives finite values (never
  NaN/inf in the forward pass) but they are meaningless, and frames of zero-length bones are
  not orthonormal.
* ``is_left`` is read by :func:`parse_is_left`: a bool (or 0/1), or one flag per hand as a
  ``(B,)`` bool tensor / array / list; anything else (a string such as ``"false"``, a float,
  a wrong length) is a ``ValueError``, never a truthy "mirror everything".
* :func:`sanity_check_hands` is what the hand layers run on top of the geometric validation:
  the scale must be a hand's in metres (else a ``ValueError`` naming the likely unit), and a
  hand whose shape says it is the other side than ``is_left`` claims, or whose finger bones
  do not shrink towards the tips (not OpenPose order), gives a :class:`HandInputWarning`.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from phrit.conventions import (
    BONE_END,
    BONE_START,
    FINGER_BONES,
    FINGERS,
    KEYPOINT_NAMES,
    NUM_BONES,
    NUM_KEYPOINTS,
    NUM_PARTS,
    PALMAR_BONES,
    PART_BONE,
    PART_FINGER,
    PART_LEVEL,
)

__all__ = [
    "HAND_MEDIAN_BONE_RANGE_M",
    "HandInputWarning",
    "LENGTH_DIM",
    "LENGTH_ENTRY_NAMES",
    "LENGTH_MASK",
    "LEVEL0_FRAME_RULES",
    "POSE_DIM",
    "POSE_ENTRY_NAMES",
    "POSE_MASK",
    "SkeletonFeatures",
    "angle_between",
    "bone_directions",
    "bone_frames",
    "bone_lengths",
    "bone_vectors",
    "frames_from_z_and_reference",
    "handedness_score",
    "invert_frames",
    "joint_angles",
    "make_frames",
    "minimal_rotation_from_z",
    "mirror_frames",
    "mirror_keypoints",
    "palm_normals",
    "parse_is_left",
    "reference_normals",
    "sanity_check_hands",
    "skeleton_features",
    "transform_points",
    "validate_keypoints",
]

POSE_DIM = 17
LENGTH_DIM = 5
LEVEL0_FRAME_RULES = ("reference", "propagate")

_TINY = 1e-12  # guards divisions by norms of unit-scale quantities (and lengths in metres)

# --- index tables (numpy, built once) -----------------------------------------------------
_START = torch.as_tensor(BONE_START, dtype=torch.long)
_END = torch.as_tensor(BONE_END, dtype=torch.long)
_PALMAR_IDX = PALMAR_BONES - 1  # (5,) bone indices thumb -> pinky
_FINGER_IDX = FINGER_BONES - 1  # (5, 3) bone indices [finger, level]
# Bones stacked level by level (palmar, level 0, 1, 2; fingers thumb -> pinky within a level)
# back to bone order.
_LEVEL_MAJOR = np.concatenate([_PALMAR_IDX, *(_FINGER_IDX[:, lv] for lv in range(3))])
_FROM_LEVEL_MAJOR = torch.as_tensor(np.argsort(_LEVEL_MAJOR), dtype=torch.long)
_PART_BONE_IDX = torch.as_tensor(PART_BONE - 1, dtype=torch.long)


def _bone_label(j: int) -> str:
    s, e = int(BONE_START[j - 1]), int(BONE_END[j - 1])
    return f"bone {j} ({KEYPOINT_NAMES[s]} -> {KEYPOINT_NAMES[e]}, keypoints {s} -> {e})"


def _pose_tables() -> tuple[np.ndarray, np.ndarray, list[list[str]]]:
    """Gather indices into the flat pose vector, its mask, and the entry names.

    The flat vector is ``[spread (4), arch (3), joint angles (5 fingers × 3 levels × 2), 0]``;
    joint (f, lv) = the level-``lv`` bone of finger ``f`` relative to its parent, components
    (abduction, flexion); the last entry is the zero used for padding.
    """
    pad = 4 + 3 + 30
    index = np.full((NUM_PARTS, POSE_DIM), pad, dtype=np.int64)
    names: list[list[str]] = []

    def joint(f: int, lv: int) -> tuple[list[int], list[str]]:
        kp = KEYPOINT_NAMES[int(BONE_START[_FINGER_IDX[f, lv]])]
        base = 7 + (f * 3 + lv) * 2
        return [base, base + 1], [f"{kp}.abduction", f"{kp}.flexion"]

    palm_idx = list(range(7))
    palm_names = [f"spread.{FINGERS[i]}-{FINGERS[i + 1]}" for i in range(4)]
    palm_names += [f"arch.n{i}-n{i + 1}" for i in range(3)]
    for f in range(5):
        i, n = joint(f, 0)
        palm_idx += i
        palm_names += n
    index[0, : len(palm_idx)] = palm_idx
    names.append(palm_names)
    for p in range(1, NUM_PARTS):
        f, lv = int(PART_FINGER[p]), int(PART_LEVEL[p])
        idx, nm = joint(f, lv)
        if lv < 2:
            i2, n2 = joint(f, lv + 1)
            idx, nm = idx + i2, nm + n2
        index[p, : len(idx)] = idx
        names.append(nm)
    mask = index != pad
    return index, mask, names


def _length_tables() -> tuple[np.ndarray, np.ndarray, list[list[str]]]:
    index = np.full((NUM_PARTS, LENGTH_DIM), NUM_BONES, dtype=np.int64)  # NUM_BONES = the zero
    index[0] = _PALMAR_IDX
    index[1:, 0] = PART_BONE[1:] - 1
    mask = index != NUM_BONES
    names = [
        [f"length.bone{int(j) + 1}" for j, m in zip(row, mrow, strict=True) if m]
        for row, mrow in zip(index, mask, strict=True)
    ]
    return index, mask, names


_POSE_INDEX_NP, _POSE_MASK_NP, POSE_ENTRY_NAMES = _pose_tables()
_LENGTH_INDEX_NP, _LENGTH_MASK_NP, LENGTH_ENTRY_NAMES = _length_tables()
_POSE_INDEX = torch.as_tensor(_POSE_INDEX_NP.reshape(-1))
_LENGTH_INDEX = torch.as_tensor(_LENGTH_INDEX_NP.reshape(-1))
#: (16, 17) bool: True where local_pose holds a real entry (rest is zero padding).
POSE_MASK = torch.as_tensor(_POSE_MASK_NP)
#: (16, 5) bool: True where part_lengths holds a real entry.
LENGTH_MASK = torch.as_tensor(_LENGTH_MASK_NP)


@functools.lru_cache(maxsize=8)
def _tables(device: torch.device) -> dict[str, Tensor]:
    """The index tables on ``device`` (copied once per device, not once per call)."""
    tables = {
        "start": _START,
        "end": _END,
        "from_level_major": _FROM_LEVEL_MAJOR,
        "part_bone": _PART_BONE_IDX,
        "pose_index": _POSE_INDEX,
        "length_index": _LENGTH_INDEX,
        "pose_mask": POSE_MASK,
        "length_mask": LENGTH_MASK,
    }
    return {k: v.to(device) for k, v in tables.items()}


# --- small vector helpers -----------------------------------------------------------------
def _dot(a: Tensor, b: Tensor) -> Tensor:
    return (a * b).sum(-1, keepdim=True)


def _normalize(v: Tensor) -> Tensor:
    """``v / |v|`` over the last dim; a zero vector stays zero (no NaN)."""
    return v / torch.linalg.vector_norm(v, dim=-1, keepdim=True).clamp_min(_TINY)


def _any_perpendicular(z: Tensor) -> Tensor:
    """A unit vector orthogonal to unit ``z`` (...,3), from the world axis least aligned."""
    axis = torch.nn.functional.one_hot(z.detach().abs().argmin(-1), 3).to(z.dtype)
    return _normalize(axis - _dot(axis, z) * z)


def angle_between(u: Tensor, v: Tensor) -> Tensor:
    """Unsigned angle ``2 atan2(|û - v̂|, |û + v̂|)`` in [0, π] between (...,3) vectors -> (...)."""
    u, v = _normalize(u), _normalize(v)
    return 2.0 * torch.atan2(
        torch.linalg.vector_norm(u - v, dim=-1), torch.linalg.vector_norm(u + v, dim=-1)
    )


# --- bones --------------------------------------------------------------------------------
def bone_vectors(keypoints: Tensor) -> Tensor:
    """``b_j = k_j - k_parent(j)``: (..., 21, 3) -> (..., 20, 3), bone j at index j - 1."""
    t = _tables(keypoints.device)
    return keypoints[..., t["end"], :] - keypoints[..., t["start"], :]


def bone_lengths(keypoints: Tensor) -> Tensor:
    """Bone lengths (..., 21, 3) -> (..., 20), metres."""
    return torch.linalg.vector_norm(bone_vectors(keypoints), dim=-1)


def bone_directions(keypoints: Tensor) -> Tensor:
    """Unit bone directions (..., 21, 3) -> (..., 20, 3) (zero for a zero-length bone)."""
    return _normalize(bone_vectors(keypoints))


def palm_normals(directions: Tensor) -> Tensor:
    """Palm-plane normals ``n_i = normalize(b̂_i × b̂_{i+1})``: (..., 20, 3) -> (..., 4, 3)."""
    palmar = directions[..., _PALMAR_IDX, :]
    return _normalize(torch.linalg.cross(palmar[..., :-1, :], palmar[..., 1:, :], dim=-1))


def reference_normals(normals: Tensor) -> Tensor:
    """Per-finger reference normals ``[n0, n1, (n1+n2)/2, (n2+n3)/2, n3]``.

    (..., 4, 3) -> (..., 5, 3), fingers thumb -> pinky.
    """
    n0, n1, n2, n3 = normals.unbind(-2)
    return torch.stack([n0, n1, 0.5 * (n1 + n2), 0.5 * (n2 + n3), n3], dim=-2)


# --- frames -------------------------------------------------------------------------------
def frames_from_z_and_reference(z: Tensor, reference: Tensor) -> Tensor:
    """Rotation with columns (x, y, z): ``x`` = Gram–Schmidt of ``reference`` against unit ``z``,
    ``y = z × x``. (..., 3), (..., 3) -> (..., 3, 3). Where ``reference`` is parallel to ``z``
    (undefined) ``x`` falls back to a fixed perpendicular so the result stays a rotation."""
    x_raw = reference - _dot(reference, z) * z
    nx = torch.linalg.vector_norm(x_raw, dim=-1, keepdim=True)
    ok = nx > _TINY
    x = torch.where(ok, x_raw / torch.where(ok, nx, torch.ones_like(nx)), _any_perpendicular(z))
    y = torch.linalg.cross(z, x, dim=-1)
    return torch.stack([x, y, z], dim=-1)


def minimal_rotation_from_z(v: Tensor) -> Tensor:
    """The minimal rotation taking ``e_z`` onto the direction ``v`` (..., 3) -> (..., 3, 3).

    Rotation axis ``e_z × v``, no twist about it. ``v`` is normalised here (a zero ``v`` reads as
    ``e_z``). Stable for ``v`` near ``+e_z``; bounded near ``-e_z`` by the azimuth form; exactly
    ``-e_z`` gives the half turn about ``e_y`` (see the module docstring).
    """
    n = torch.linalg.vector_norm(v, dim=-1, keepdim=True)
    ok = n > _TINY
    e_z = torch.zeros_like(v)
    e_z[..., 2] = 1.0
    v = torch.where(ok, v / torch.where(ok, n, torch.ones_like(n)), e_z)
    vx, vy, vz = v.unbind(-1)
    # v_z > 0: k = 1 / (1 + v_z) (denominator >= 1 on the branch where it is used).
    k = 1.0 / (1.0 + vz.clamp_min(0.0))
    kxx_p, kxy_p, kyy_p = k * vx * vx, k * vx * vy, k * vy * vy
    # v_z <= 0: k v_a v_b = (1 - v_z) c_a c_b with the unit azimuth c; c = e_x when undefined.
    s = vx * vx + vy * vy
    has_azimuth = s > _TINY * _TINY
    rho = torch.sqrt(torch.where(has_azimuth, s, torch.ones_like(s)))
    cx = torch.where(has_azimuth, vx / rho, torch.ones_like(vx))
    cy = torch.where(has_azimuth, vy / rho, torch.zeros_like(vy))
    w = 1.0 - vz
    upper = vz > 0
    kxx = torch.where(upper, kxx_p, w * cx * cx)
    kxy = torch.where(upper, kxy_p, w * cx * cy)
    kyy = torch.where(upper, kyy_p, w * cy * cy)
    col_x = torch.stack([1.0 - kxx, -kxy, -vx], dim=-1)
    col_y = torch.stack([-kxy, 1.0 - kyy, -vy], dim=-1)
    return torch.stack([col_x, col_y, v], dim=-1)


def _propagate(parent_rot: Tensor, child_dir: Tensor) -> tuple[Tensor, Tensor]:
    """Carry ``parent_rot`` (...,3,3) onto ``child_dir`` (...,3) by the minimal rotation.

    Returns the child rotation (..., 3, 3) and ``v = R_parent^T b̂_child`` (..., 3).
    """
    v = (parent_rot.transpose(-1, -2) @ child_dir.unsqueeze(-1)).squeeze(-1)
    return parent_rot @ minimal_rotation_from_z(v), v


def make_frames(rotation: Tensor, translation: Tensor) -> Tensor:
    """4×4 rigid transforms from rotations (..., 3, 3) and translations (..., 3) -> (..., 4, 4)."""
    top = torch.cat([rotation, translation.unsqueeze(-1)], dim=-1)
    bottom = torch.zeros_like(top[..., :1, :])
    bottom[..., 0, 3] = 1.0
    return torch.cat([top, bottom], dim=-2)


def invert_frames(frames: Tensor) -> Tensor:
    """Rigid inverse of (..., 4, 4) transforms: ``[Rᵀ, -Rᵀ t]``."""
    rot_t = frames[..., :3, :3].transpose(-1, -2)
    t = frames[..., :3, 3]
    return make_frames(rot_t, -(rot_t @ t.unsqueeze(-1)).squeeze(-1))


def transform_points(frames: Tensor, points: Tensor) -> Tensor:
    """Apply (..., 4, 4) transforms to points (..., N, 3) -> (..., N, 3); leading dims broadcast."""
    rot = frames[..., :3, :3]
    return points @ rot.transpose(-1, -2) + frames[..., None, :3, 3]


def mirror_keypoints(keypoints: Tensor) -> Tensor:
    """Mirror x -> -x (left hand <-> right hand): (..., 3) -> (..., 3)."""
    return keypoints * keypoints.new_tensor([-1.0, 1.0, 1.0])


def mirror_frames(frames: Tensor) -> Tensor:
    """Conjugate (..., 4, 4) transforms by the mirror M = diag(-1, 1, 1, 1): ``M T M``.

    Maps a transform of the mirrored space back (a point map ``x -> T x`` in mirrored space is
    ``x -> M T M x`` in the original); its rotation block has determinant +1 again.
    """
    m = frames.new_tensor([-1.0, 1.0, 1.0, 1.0])
    return frames * m[:, None] * m[None, :]


def joint_angles(v: Tensor) -> Tensor:
    """(abduction, flexion) of directions ``v`` (..., 3) given in the parent frame -> (..., 2).

    ``flexion = atan2(v_x, v_z)``, ``abduction = atan2(-v_y, |(v_x, v_z)|)``.
    """
    flex = torch.atan2(v[..., 0], v[..., 2])
    abd = torch.atan2(-v[..., 1], torch.linalg.vector_norm(v[..., [0, 2]], dim=-1))
    return torch.stack([abd, flex], dim=-1)


# --- validation ---------------------------------------------------------------------------
def _check_level0_rule(level0_frames: str) -> None:
    if level0_frames not in LEVEL0_FRAME_RULES:
        raise ValueError(
            f"level0_frames must be one of {LEVEL0_FRAME_RULES}, got {level0_frames!r}"
        )


def _check_tensor(keypoints: Tensor, name: str) -> None:
    """Type, dtype and shape checks shared by the validation and the unchecked path."""
    if not isinstance(keypoints, Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(keypoints).__name__}")
    if not keypoints.is_floating_point():
        raise TypeError(f"{name}: expected a floating-point tensor, got dtype {keypoints.dtype}")
    shape = tuple(keypoints.shape)
    k = NUM_KEYPOINTS
    if not ((keypoints.ndim == 3 and shape[1:] == (k, 3)) or shape == (k, 3)):
        raise ValueError(f"{name}: expected shape (B, {k}, 3) or ({k}, 3), got shape {shape}")


def _first_bad(bad: Tensor) -> tuple[int, list[int]]:
    """For a (B, ...) bool tensor, the first bad sample and the list of all bad samples."""
    samples = bad.reshape(bad.shape[0], -1).any(-1).nonzero().flatten().tolist()
    return samples[0], samples


def _samples_note(samples: list[int]) -> str:
    if len(samples) == 1:
        return ""
    shown = samples[:10] + (["..."] if len(samples) > 10 else [])
    return f" ({len(samples)} samples affected: {', '.join(map(str, shown))})"


def validate_keypoints(
    keypoints: Tensor,
    name: str = "keypoints",
    eps: float = 1e-6,
    angle_eps: float = 1e-4,
    level0_frames: str = "reference",
) -> None:
    """Raise a clear error for keypoints the skeleton geometry cannot handle.

    Args:
        keypoints: (B, 21, 3) or (21, 3) floating tensor, metres. Only detached values are read,
            so autograd is untouched.
        name: how the messages call the input.
        eps: minimal bone length (metres).
        angle_eps: tolerance (radians, compared as sines) for the angular degeneracies below.
        level0_frames: the level-0 frame rule that will be used (see :func:`skeleton_features`).

    Raises:
        TypeError: not a floating torch tensor.
        ValueError: wrong shape; NaN/inf (names sample and keypoints); a bone shorter than
            ``eps`` (sample, bone, its keypoints); adjacent palmar bones collinear (sample,
            bones); opposite palm-plane normals (the middle/ring reference normal vanishes); a
            finger bone folded back onto its parent (antiparallel); with the reference rule, a
            level-0 finger bone parallel to its reference normal (flexion ±90°, frame undefined).
    """
    _check_level0_rule(level0_frames)
    _check_tensor(keypoints, name)
    kp = keypoints.detach()
    if kp.ndim == 2:
        kp = kp.unsqueeze(0)
    if kp.shape[0] == 0:
        return

    bad = ~torch.isfinite(kp).all(-1)  # (B, 21)
    if bad.any():
        b, samples = _first_bad(bad)
        idx = bad[b].nonzero().flatten().tolist()
        kps = ", ".join(f"{i} ({KEYPOINT_NAMES[i]})" for i in idx)
        raise ValueError(
            f"{name}: sample {b} has non-finite (NaN/inf) coordinates at keypoints "
            f"[{kps}]{_samples_note(samples)}"
        )

    vec = bone_vectors(kp)
    length = torch.linalg.vector_norm(vec, dim=-1)  # (B, 20)
    short = length < eps
    if short.any():
        b, samples = _first_bad(short)
        j = int(short[b].nonzero()[0]) + 1
        raise ValueError(
            f"{name}: sample {b}: zero-length {_bone_label(j)}: length "
            f"{float(length[b, j - 1]):.3g} m < eps = {eps:g} m"
            f"{_samples_note(samples)}"
        )

    d = vec / length.unsqueeze(-1)
    palmar = d[:, _PALMAR_IDX]  # (B, 5, 3)
    cross = torch.linalg.cross(palmar[:, :-1], palmar[:, 1:], dim=-1)
    sin = torch.linalg.vector_norm(cross, dim=-1)  # (B, 4)
    collinear = sin < angle_eps
    if collinear.any():
        b, samples = _first_bad(collinear)
        i = int(collinear[b].nonzero()[0])
        j1, j2 = int(PALMAR_BONES[i]), int(PALMAR_BONES[i + 1])
        deg = math.degrees(float(angle_between(palmar[b, i], palmar[b, i + 1])))
        raise ValueError(
            f"{name}: sample {b}: adjacent palmar bones {j1} and {j2} are collinear "
            f"({_bone_label(j1)}, {_bone_label(j2)}, angle {deg:.4g} deg); the palm-plane "
            f"normal n{i} is undefined{_samples_note(samples)}"
        )

    normals = cross / sin.unsqueeze(-1)
    ref = reference_normals(normals)  # (B, 5, 3)
    ref_norm = torch.linalg.vector_norm(ref, dim=-1)
    folded = ref_norm < angle_eps
    if folded.any():
        b, samples = _first_bad(folded)
        f = int(folded[b].nonzero()[0])
        raise ValueError(
            f"{name}: sample {b}: palm-plane normals n{f - 1} and n{f} are opposite "
            f"(palm folded onto itself); the {FINGERS[f]} reference normal "
            f"(n{f - 1} + n{f}) / 2 vanishes{_samples_note(samples)}"
        )

    # Finger bone folded back onto its parent bone (antiparallel): 15 joints, (B, 5, 3).
    child = d[:, _FINGER_IDX]  # (B, 5, 3, 3)
    parent = torch.cat([palmar.unsqueeze(2), child[:, :, :2]], dim=2)
    cos = (child * parent).sum(-1)
    sin_j = torch.linalg.vector_norm(torch.linalg.cross(parent, child, dim=-1), dim=-1)
    back = (cos < 0) & (sin_j < angle_eps)
    if back.any():
        b, samples = _first_bad(back)
        f, lv = (int(x) for x in back[b].nonzero()[0])
        jc = int(FINGER_BONES[f, lv])
        jp = int(PALMAR_BONES[f]) if lv == 0 else jc - 1
        deg = math.degrees(float(angle_between(parent[b, f, lv], child[b, f, lv])))
        raise ValueError(
            f"{name}: sample {b}: {_bone_label(jc)} folds back onto its parent "
            f"{_bone_label(jp)} (angle {deg:.5g} deg, antiparallel); its joint "
            f"angles and frame are undefined{_samples_note(samples)}"
        )

    if level0_frames == "reference":
        z = child[:, :, 0]  # (B, 5, 3) level-0 bones
        r = ref / ref_norm.unsqueeze(-1)
        resid = torch.linalg.vector_norm(r - (r * z).sum(-1, keepdim=True) * z, dim=-1)
        par = resid < angle_eps
        if par.any():
            b, samples = _first_bad(par)
            f = int(par[b].nonzero()[0])
            raise ValueError(
                f"{name}: sample {b}: level-0 {FINGERS[f]} {_bone_label(int(FINGER_BONES[f, 0]))} "
                "is parallel to the finger's reference palm normal (flexion +-90 deg "
                "at its first joint); its reference-rule frame is undefined "
                "(level0_frames='propagate' handles this pose)"
                f"{_samples_note(samples)}"
            )


# --- main entry point ---------------------------------------------------------------------
@dataclass(frozen=True)
class SkeletonFeatures:
    """Everything §3.1 derives from a skeleton (right-hand space; see the module docstring).

    Attributes (shapes for batched input; unbatched (21, 3) input drops the leading B):
        keypoints: (B, 21, 3) the keypoints used (mirrored for left hands).
        bone_vectors: (B, 20, 3) ``b_j``.
        bone_lengths: (B, 20) ``l_j``.
        bone_directions: (B, 20, 3) ``b̂_j``.
        palm_normals: (B, 4, 3) ``n_i``.
        bone_frames: (B, 20, 4, 4) ``B_j`` (bone-local -> world).
        part_frames: (B, 16, 4, 4) ``LCS_i`` (palm = B_9, finger part = its bone's frame).
        joint_angles: (B, 5, 3, 2) [finger, level, (abduction, flexion)] of each finger bone
            relative to its parent bone's frame.
        spread: (B, 4) angles between adjacent palmar bones.
        arch: (B, 3) angles between adjacent palm-plane normals.
        local_pose: (B, 16, 17) ``θ_i``, zero-padded.
        pose_mask: (16, 17) bool, True = real entry of local_pose.
        part_lengths: (B, 16, 5) ``L_i``, zero-padded.
        length_mask: (16, 5) bool, True = real entry of part_lengths.
    """

    keypoints: Tensor
    bone_vectors: Tensor
    bone_lengths: Tensor
    bone_directions: Tensor
    palm_normals: Tensor
    bone_frames: Tensor
    part_frames: Tensor
    joint_angles: Tensor
    spread: Tensor
    arch: Tensor
    local_pose: Tensor
    pose_mask: Tensor
    part_lengths: Tensor
    length_mask: Tensor


_UNBATCHED_KEEP = ("pose_mask", "length_mask")


def parse_is_left(is_left: Any, batch: int | None, name: str = "is_left") -> bool | Tensor:
    """The left/right flag(s) of ``batch`` hands: a Python bool, or a ``(batch,)`` bool tensor.

    Accepted: ``bool`` / ``np.bool_`` / a 0-d bool tensor or array (one flag for every hand),
    the integers 0 and 1, and for ``batch`` hands a ``(batch,)`` bool (or 0/1 integer) tensor,
    numpy array, list or tuple. ``batch=None`` accepts one flag only. Anything else -- a string
    (``"false"`` is truthy), None, a float, another integer, the wrong length -- raises a
    ``ValueError`` naming ``name``; it is never read as truthy. A tensor keeps its device.
    """
    want = f"{name}: expected a bool"
    if batch is not None:
        want += f" or a ({batch},) tensor/array/list of bools"
    if isinstance(is_left, bool | np.bool_):
        return bool(is_left)
    if isinstance(is_left, int | np.integer):
        if is_left in (0, 1):
            return bool(is_left)
        raise ValueError(f"{want}, got the integer {int(is_left)}")
    if isinstance(is_left, Tensor):
        flags = is_left.detach()
    elif isinstance(is_left, np.ndarray | list | tuple):
        try:
            arr = np.asarray(is_left)
        except ValueError:
            raise ValueError(f"{want}, got a ragged {type(is_left).__name__}") from None
        if arr.size == 0:
            arr = arr.astype(bool)
        if not (arr.dtype == np.bool_ or np.issubdtype(arr.dtype, np.integer)):
            raise ValueError(
                f"{want}, got a {type(is_left).__name__} of {arr.dtype} values "
                f"{np.array2string(arr.ravel()[:4], separator=', ')}"
            )
        flags = torch.as_tensor(arr)
    else:
        text = repr(is_left)
        text = text if len(text) <= 40 else text[:37] + "..."
        raise ValueError(f"{want}, got {type(is_left).__name__} {text}")
    if flags.dtype != torch.bool:
        if (
            flags.is_floating_point()
            or flags.is_complex()
            or not bool(((flags == 0) | (flags == 1)).all())
        ):
            raise ValueError(f"{want}, got a tensor of {flags.dtype} values (not 0/1 flags)")
        flags = flags != 0
    if flags.ndim == 0:
        return bool(flags)
    if batch is None or flags.shape != (batch,):
        raise ValueError(f"{want}, got shape {tuple(flags.shape)}")
    return flags


def _mirror_if_left(keypoints: Tensor, is_left: Any) -> Tensor:
    flags = parse_is_left(is_left, keypoints.shape[0])
    if isinstance(flags, bool):
        return mirror_keypoints(keypoints) if flags else keypoints
    flags = flags.to(keypoints.device)
    return torch.where(flags[:, None, None], mirror_keypoints(keypoints), keypoints)


# --- sanity checks of the layers' inputs: unit, side, keypoint order -----------------------
class HandInputWarning(UserWarning):
    """A hand input that is probably wrong but not impossible: the other side than ``is_left``
    says, or keypoints that do not look like the OpenPose order."""


#: The open world's template hand (WebXR generic hand) has bones of 1.2-9.2 cm, median
#: 3.25 cm; the median bone length of a hand in metres must lie in this range (about 0.25x
#: to 3x the template: a small child's hand to far beyond any adult's).
HAND_MEDIAN_BONE_RANGE_M = (0.008, 0.1)
_TEMPLATE_MEDIAN_BONE_M = 0.0325
_OTHER_UNITS = (("centimetres", 0.01), ("millimetres", 0.001))
#: |handedness score| below this is inconclusive (no warning). Right hands of the open world's
#: natural poses (600 sampled, all closures, any global rotation) score >= 0.30, their
#: mirror images <= -0.30; a flat right template scores 0.40.
_HANDEDNESS_MARGIN = 0.15
#: At least this many of the 4 long fingers must break the length order to warn.
_ORDER_MIN_FINGERS = 2


def handedness_score(keypoints: Tensor) -> Tensor:
    """How right-handed keypoints ``(B, 21, 3)`` (OpenPose order) look: ``(B,)``, > 0 right.

    The sum of two pose-robust cues, both odd under mirroring (a mirror image scores exactly the
    negative): the mean signed height of the thumb's MCP, IP and tip above the plane of the
    wrist and the index and pinky MCPs, along the normal ``(k5 - k0) × (k17 - k0)`` (palmar for
    a right hand), in units of the middle palmar bone's length -- the thumb is opposed, in front
    of the palm; plus the mean flexion (radians) of the 8 PIP and DIP joints of the four long
    fingers, which bend towards the palm and barely hyperextend. A left hand passed as a right
    one (or the reverse) scores negative.
    """
    kp = keypoints.detach()
    kp = kp.unsqueeze(0) if kp.ndim == 2 else kp
    kp = kp.to(torch.float64)
    wrist = kp[:, 0]
    normal = _normalize(torch.linalg.cross(kp[:, 5] - wrist, kp[:, 17] - wrist, dim=-1))
    size = torch.linalg.vector_norm(kp[:, 9] - wrist, dim=-1).clamp_min(_TINY)
    height = ((kp[:, [2, 3, 4]] - wrist[:, None]) * normal[:, None]).sum(-1).mean(-1) / size
    feats = _features(kp, "propagate")
    curl = feats.joint_angles[:, 1:, 1:, 1].mean((1, 2))  # (B,) PIP and DIP flexion
    return height + curl


def _unit_message(name: str, b: int, median: float, samples: list[int]) -> str:
    lo, hi = HAND_MEDIAN_BONE_RANGE_M
    head = (
        f"{name}: sample {b}: median bone length {median:.4g} is not a hand's in metres "
        f"(expected {lo:g}-{hi:g} m; the template's is {_TEMPLATE_MEDIAN_BONE_M:g} m)"
    )
    for unit, factor in _OTHER_UNITS:
        if lo <= median * factor <= hi:
            return (
                f"{head}: the keypoints look like {unit}; multiply them by {factor:g} "
                f"(phrit works in metres){_samples_note(samples)}"
            )
    return f"{head}: they are not the size of a hand in metres, millimetres or centimetres" + (
        _samples_note(samples)
    )


def sanity_check_hands(keypoints: Tensor, is_left: Any = False, name: str = "keypoints") -> None:
    """The hand layers' input checks on top of :func:`validate_keypoints` (run that first).

    Args:
        keypoints: (B, 21, 3) or (21, 3) tensor (or numpy array), as the caller gives them
            (left hands as left hands); only detached values are read.
        is_left: as :func:`parse_is_left`.
        name: how the messages call the input.

    Raises:
        ValueError: a hand whose median bone length is not a hand's in metres
            (:data:`HAND_MEDIAN_BONE_RANGE_M`), naming the sample and the likely unit
            (centimetres, millimetres).

    Warns:
        HandInputWarning: (one warning per kind, naming the first sample and the count)
            a hand whose :func:`handedness_score`, once mirrored per ``is_left``, says it is the
            other side ("looks like a left hand; pass is_left=True", or the reverse); a hand
            whose bone lengths do not shrink palm -> proximal -> middle/distal in at least two
            long fingers (not the OpenPose order; e.g. MANO's joint order).
    """
    kp = torch.as_tensor(keypoints).detach()
    kp = kp.unsqueeze(0) if kp.ndim == 2 else kp
    if kp.shape[0] == 0:
        return
    flags = parse_is_left(is_left, kp.shape[0])
    right = _mirror_if_left(kp.to(torch.float64), flags)
    length = bone_lengths(right)  # (B, 20)
    median = length.median(-1).values
    lo, hi = HAND_MEDIAN_BONE_RANGE_M
    bad = (median < lo) | (median > hi)
    if bad.any():
        b, samples = _first_bad(bad)
        raise ValueError(_unit_message(name, b, float(median[b]), samples))

    palmar = length[:, _PALMAR_IDX[1:]]  # (B, 4) wrist -> MCP, index..pinky
    finger = length[:, _FINGER_IDX[1:]]  # (B, 4, 3) proximal, middle, distal
    in_order = (palmar > finger[..., 0]) & (finger[..., :1] > finger[..., 1:]).all(-1)
    misordered = (~in_order).sum(-1) >= _ORDER_MIN_FINGERS
    if misordered.any():
        b, samples = _first_bad(misordered)
        names = [FINGERS[f + 1] for f in (~in_order[b]).nonzero().flatten().tolist()]
        warnings.warn(
            f"{name}: sample {b}: the bone lengths do not shrink from the palm to the tip in "
            f"{len(names)} of 4 fingers ({', '.join(names)}); are the keypoints in OpenPose "
            "order (0 wrist, 1-4 thumb CMC..tip, 5-8 index MCP..tip, ..., 17-20 pinky)? "
            "MANO's 16 joints + 5 tips reorder by phrit.conventions.MANO21_TO_OPENPOSE"
            f"{_samples_note(samples)}",
            HandInputWarning,
            stacklevel=2,
        )

    score = handedness_score(right)
    wrong = (score < -_HANDEDNESS_MARGIN) & ~misordered
    left = flags if isinstance(flags, Tensor) else torch.full_like(wrong, flags)
    left = left.to(wrong.device)
    for mask, side, fix in ((wrong & ~left, "left", "True"), (wrong & left, "right", "False")):
        if mask.any():
            b, samples = _first_bad(mask)
            warnings.warn(
                f"{name}: sample {b} looks like a {side} hand; pass is_left={fix} for it "
                f"(handedness score {float(score[b]):+.2f} < -{_HANDEDNESS_MARGIN:g} as given: "
                f"thumb behind the palm, fingers bent backwards){_samples_note(samples)}",
                HandInputWarning,
                stacklevel=2,
            )


def skeleton_features(
    keypoints: Tensor,
    is_left: bool | Tensor = False,
    validate: bool = True,
    level0_frames: str = "reference",
) -> SkeletonFeatures:
    """Bone frames, LCS, local pose θ and bone-length features of (B, 21, 3) keypoints.

    Args:
        keypoints: (B, 21, 3) or (21, 3) floating tensor, metres, OpenPose order.
        is_left: bool, or (B,) flags (tensor / array / list of bools; see
            :func:`parse_is_left`); left hands are mirrored x -> -x first and every output is in
            that mirrored right-hand space.
        validate: run :func:`validate_keypoints` (on detached values) first.
        level0_frames: ``"reference"`` (docs/design.md: Gram–Schmidt of the reference normal) or
            ``"propagate"`` (minimal rotation from the palmar frame) for level-0 finger bones.

    Returns:
        :class:`SkeletonFeatures`.
    """
    _check_level0_rule(level0_frames)
    if validate:
        validate_keypoints(keypoints, level0_frames=level0_frames)
    else:
        _check_tensor(keypoints, "keypoints")
    unbatched = keypoints.ndim == 2
    kp = keypoints.unsqueeze(0) if unbatched else keypoints
    kp = _mirror_if_left(kp, is_left)
    out = _features(kp, level0_frames)
    if unbatched:
        out = dataclasses.replace(
            out,
            **{
                f.name: getattr(out, f.name)[0]
                for f in dataclasses.fields(out)
                if f.name not in _UNBATCHED_KEEP
            },
        )
    return out


def bone_frames(keypoints: Tensor, level0_frames: str = "reference") -> Tensor:
    """The bone frames ``B_j`` (B, 21, 3) -> (B, 20, 4, 4) (unchecked; see skeleton_features)."""
    _check_level0_rule(level0_frames)
    return _features(keypoints, level0_frames).bone_frames


def _features(kp: Tensor, level0_frames: str) -> SkeletonFeatures:
    """The computation behind :func:`skeleton_features`; ``kp`` is (B, 21, 3)."""
    tab = _tables(kp.device)
    bsz = kp.shape[0]
    vec = bone_vectors(kp)  # (B, 20, 3)
    length = torch.linalg.vector_norm(vec, dim=-1)  # (B, 20)
    d = vec / length.unsqueeze(-1).clamp_min(_TINY)
    normals = palm_normals(d)  # (B, 4, 3)
    ref = reference_normals(normals)  # (B, 5, 3)

    palmar = d[:, _PALMAR_IDX]  # (B, 5, 3)
    fingers = d[:, _FINGER_IDX]  # (B, 5, 3, 3) [finger, level]
    rot_palmar = frames_from_z_and_reference(palmar, ref)  # (B, 5, 3, 3)
    if level0_frames == "reference":
        rot_l0 = frames_from_z_and_reference(fingers[:, :, 0], ref)
        v0 = (rot_palmar.transpose(-1, -2) @ fingers[:, :, 0].unsqueeze(-1)).squeeze(-1)
    else:
        rot_l0, v0 = _propagate(rot_palmar, fingers[:, :, 0])
    rot_l1, v1 = _propagate(rot_l0, fingers[:, :, 1])
    rot_l2, v2 = _propagate(rot_l1, fingers[:, :, 2])

    rot = torch.cat([rot_palmar, rot_l0, rot_l1, rot_l2], dim=1)  # (B, 20, 3, 3) level-major
    rot = rot.index_select(1, tab["from_level_major"])
    mid = 0.5 * (kp[:, tab["end"]] + kp[:, tab["start"]])
    frames = make_frames(rot, mid)  # (B, 20, 4, 4)
    part_frames = frames.index_select(1, tab["part_bone"])

    angles = joint_angles(torch.stack([v0, v1, v2], dim=2))  # (B, 5, 3, 2)
    spread = angle_between(palmar[:, :-1], palmar[:, 1:])  # (B, 4)
    arch = angle_between(normals[:, :-1], normals[:, 1:])  # (B, 3)

    zero = kp.new_zeros(bsz, 1)
    flat = torch.cat([spread, arch, angles.reshape(bsz, 30), zero], dim=1)  # (B, 38)
    theta = flat.index_select(1, tab["pose_index"]).view(bsz, NUM_PARTS, POSE_DIM)
    flat_len = torch.cat([length, zero], dim=1)  # (B, 21)
    lens = flat_len.index_select(1, tab["length_index"]).view(bsz, NUM_PARTS, LENGTH_DIM)

    return SkeletonFeatures(
        keypoints=kp,
        bone_vectors=vec,
        bone_lengths=length,
        bone_directions=d,
        palm_normals=normals,
        bone_frames=frames,
        part_frames=part_frames,
        joint_angles=angles,
        spread=spread,
        arch=arch,
        local_pose=theta,
        pose_mask=tab["pose_mask"],
        part_lengths=lens,
        length_mask=tab["length_mask"],
    )
