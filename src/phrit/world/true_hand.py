"""True hands of the open hand world: the refined template, varied in identity, posed non-linearly.

These are the hands that the world's scans are sampled from. They are built so that a linear
blend skinning model cannot fit them exactly, as real scans are for MANO:

* **Refinement**: the 1,159-vertex template is Loop-subdivided (×2 by default: 18,514 vertices,
  37,024 faces). Vertex i < 1,159 of the refined mesh corresponds to template vertex i.
* **Identity** (non-linear): global scale; palm width and thickness (an affine map in the wrist
  frame); per-bone length scales (a per-finger factor times a per-segment jitter) applied along
  each bone and carried down the finger; per-finger girth (radial scaling about the bone axis)
  that tapers linearly along the finger by a per-finger factor.
  Each finger part maps its vertices through its own bone's change and the results are blended
  by the skinning weights, which makes the identity space curved rather than linear.
* **Skin relief** (static, finer than the template can carry): palmar flexion creases at every
  finger joint and three palm creases (distal, proximal, thenar), grooves ~0.5 mm deep and
  ~1.2 mm wide, scaled per subject. A 1,159-vertex linear model cannot represent them; a
  high-resolution implicit template can.
* **Posing**: dual-quaternion skinning (not LBS) of the 16 part transforms, plus pose-dependent
  soft tissue computed in the rest pose before skinning: a palmar bulge growing with the square
  of each joint's flexion, a narrow palmar crease at the joint line and a dorsal knuckle
  protrusion, both linear in flexion.

Shapes: Vf refined vertices, K = 21 keypoints, P = 16 parts.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from phrit.conventions import (
    BONE_END,
    BONE_PART,
    BONE_START,
    FINGER_BONES,
    FINGER_KEYPOINTS,
    MANO_JOINT_TO_KEYPOINT,
    MANO_PARENTS,
    NUM_BONES,
    NUM_PARTS,
    PART_BONE,
    PART_FINGER,
)
from phrit.world.fit import lbs_transforms
from phrit.world.poses import local_rotations
from phrit.world.subdivision import loop_subdivision_operator
from phrit.world.template import HandTemplate

MM = 1e-3


@dataclass
class IdentityRanges:
    """Uniform ranges (lo, hi) of the identity factors, and the per-segment jitter (std)."""

    scale: tuple[float, float] = (0.88, 1.12)
    palm_width: tuple[float, float] = (0.9, 1.1)
    palm_thickness: tuple[float, float] = (0.85, 1.15)
    finger_length: tuple[float, float] = (0.9, 1.1)
    segment_jitter: float = 0.04
    girth: tuple[float, float] = (0.85, 1.18)
    taper: tuple[float, float] = (-0.15, 0.15)
    relief: tuple[float, float] = (0.6, 1.4)


@dataclass
class Identity:
    """One subject: ``bone_scale`` (20,) bone length factors (palmar ones 1), ``girth`` (5,)."""

    scale: float
    palm_width: float
    palm_thickness: float
    bone_scale: np.ndarray
    girth: np.ndarray
    taper: np.ndarray
    relief: float = 1.0


def sample_identities(n: int, rng: np.random.Generator, ranges: IdentityRanges) -> list[Identity]:
    out = []
    for _ in range(n):
        bone_scale = np.ones(NUM_BONES)
        finger_len = rng.uniform(*ranges.finger_length, size=5)
        for f in range(5):
            jitter = 1 + ranges.segment_jitter * rng.standard_normal(3)
            bone_scale[FINGER_BONES[f] - 1] = finger_len[f] * jitter
        out.append(
            Identity(
                scale=float(rng.uniform(*ranges.scale)),
                palm_width=float(rng.uniform(*ranges.palm_width)),
                palm_thickness=float(rng.uniform(*ranges.palm_thickness)),
                bone_scale=bone_scale,
                girth=rng.uniform(*ranges.girth, size=5),
                taper=rng.uniform(*ranges.taper, size=5),
                relief=float(rng.uniform(*ranges.relief)),
            )
        )
    return out


@dataclass
class SoftTissue:
    """Pose-dependent soft tissue, metres (per radian or radian²) and window widths in metres."""

    bulge: float = 3.0 * MM  # per rad², palmar side
    bulge_width: float = 7.0 * MM
    crease: float = 1.5 * MM  # per rad, palmar side, narrow
    crease_width: float = 1.8 * MM
    knuckle: float = 1.5 * MM  # per rad, dorsal side
    knuckle_width: float = 4.0 * MM
    relief_depth: float = 0.8 * MM  # static skin creases
    relief_width: float = 1.2 * MM


@dataclass
class TrueHandModel:
    """The refined template with identity and posing (see the module docstring)."""

    template: HandTemplate
    refine_iterations: int = 2
    tissue: SoftTissue = field(default_factory=SoftTissue)

    def __post_init__(self) -> None:
        t = self.template
        S, faces = loop_subdivision_operator(t.faces, len(t.vertices), self.refine_iterations)
        self.faces = faces
        self.rest_vertices = S @ t.vertices
        self.weights = np.asarray(S @ t.weights)
        self.num_coarse = len(t.vertices)

    # -- identity ---------------------------------------------------------------------------
    def shape(self, identity: Identity) -> tuple[np.ndarray, np.ndarray]:
        """Rest-pose (Vf, 3) vertices and (K, 3) keypoints of one subject."""
        t = self.template
        wrist = t.keypoints[0]
        frame = t.part_rotations[0]  # wrist frame columns: lateral, dorsal, proximal
        affine = frame @ np.diag([identity.palm_width, identity.palm_thickness, 1.0]) @ frame.T
        v1 = (self.rest_vertices - wrist) @ affine.T + wrist
        kp1 = (t.keypoints - wrist) @ affine.T + wrist

        # New keypoints: palmar bones as the affine left them, finger bones scaled.
        kp = kp1.copy()
        for j in range(1, NUM_BONES + 1):  # parents come before children in this order
            s, e = BONE_START[j - 1], BONE_END[j - 1]
            kp[e] = kp[s] + identity.bone_scale[j - 1] * (kp1[e] - kp1[s])

        finger_length = np.array([
            sum(np.linalg.norm(kp1[BONE_END[b - 1]] - kp1[BONE_START[b - 1]]) for b in bones)
            for bones in FINGER_BONES
        ])  # fmt: skip
        candidates = np.empty((NUM_PARTS, *v1.shape))
        candidates[0] = v1
        for part in range(1, NUM_PARTS):
            bone = PART_BONE[part]
            s, e = BONE_START[bone - 1], BONE_END[bone - 1]
            d = kp1[e] - kp1[s]
            d /= np.linalg.norm(d)
            rel = v1 - kp1[s]
            axial = rel @ d
            radial = rel - axial[:, None] * d
            finger = PART_FINGER[part]
            # girth tapers along the finger: (1 + taper * distance from the finger base / length)
            base = kp1[FINGER_KEYPOINTS[finger, 0]]
            along = np.clip((v1 - base) @ d / finger_length[finger], 0.0, 1.0)
            girth = identity.girth[finger] * (1.0 + identity.taper[finger] * along)
            candidates[part] = (
                kp[s]
                + (identity.bone_scale[bone - 1] * axial)[:, None] * d
                + girth[:, None] * radial
            )
        v = np.einsum("vp,pvc->vc", self.weights, candidates)
        v = v + identity.relief * self.skin_relief(v, kp)
        return (v - wrist) * identity.scale + wrist, (kp - wrist) * identity.scale + wrist

    def skin_relief(self, vertices: np.ndarray, keypoints: np.ndarray) -> np.ndarray:
        """(Vf, 3) static crease displacement (inwards along the normals) of a rest hand."""
        normals = trimesh.Trimesh(vertices, self.faces, process=False).vertex_normals
        depth = self.crease_mask(vertices, keypoints, normals)
        return -(self.tissue.relief_depth * depth)[:, None] * normals

    def crease_mask(
        self, vertices: np.ndarray, keypoints: np.ndarray, normals: np.ndarray | None = None
    ) -> np.ndarray:
        """(Vf,) in [0, 1]: the static creases' groove profile on a rest hand (1 = groove
        floor): flexion creases at every finger joint and three palm creases."""
        tis = self.tissue
        if normals is None:
            normals = trimesh.Trimesh(vertices, self.faces, process=False).vertex_normals
        palmar = -self.template.part_rotations[0][:, 1]
        on_palm_side = np.clip((normals @ palmar - 0.2) / 0.5, 0.0, 1.0)
        depth = np.zeros(len(vertices))

        def groove(point, direction, mask):
            direction = direction / np.linalg.norm(direction)
            dist = (vertices - point) @ direction
            return mask * np.exp(-((dist / tis.relief_width) ** 2))

        # flexion creases at every finger joint, on that finger's palmar side
        for part in range(1, NUM_PARTS):
            bone = PART_BONE[part]
            s, e = BONE_START[bone - 1], BONE_END[bone - 1]
            mask = self.weights[:, part] + self.weights[:, MANO_PARENTS[part]]
            depth = np.maximum(depth, groove(keypoints[s], keypoints[e] - keypoints[s], mask))
        # palm creases: distal and proximal transverse, and the thenar crease
        palm = self.weights[:, 0]
        wrist, mid_mcp, idx_mcp, pinky_mcp = keypoints[[0, 9, 5, 17]]
        axis = mid_mcp - wrist
        depth = np.maximum(
            depth, groove(wrist + 0.78 * axis, axis + 0.3 * (pinky_mcp - idx_mcp), palm)
        )
        depth = np.maximum(
            depth, groove(wrist + 0.62 * axis, axis - 0.2 * (pinky_mcp - idx_mcp), palm)
        )
        thumb_base = keypoints[1]
        depth = np.maximum(depth, groove(0.5 * (thumb_base + idx_mcp), idx_mcp - pinky_mcp, palm))
        return depth * on_palm_side

    # -- posing -----------------------------------------------------------------------------
    def part_transforms(
        self, rest_keypoints: np.ndarray, mano_pose: np.ndarray, transl: np.ndarray
    ) -> np.ndarray:
        """(16, 4, 4) skinning transforms (rest -> posed) of a (48,) MANO-format pose.

        The kinematics are MANO's (:func:`phrit.world.fit.lbs_transforms`) about the subject's
        true joints, then ``transl``.
        """
        pivots = rest_keypoints[MANO_JOINT_TO_KEYPOINT]
        A = lbs_transforms(pivots[None], np.asarray(mano_pose)[None])[0]
        A[:, :3, 3] += transl
        return A

    def soft_tissue(
        self, rest_vertices: np.ndarray, rest_keypoints: np.ndarray, local_pose: np.ndarray
    ) -> np.ndarray:
        """(Vf, 3) rest-pose displacement for (16, 2) local poses (flexion, abduction)."""
        normals = trimesh.Trimesh(rest_vertices, self.faces, process=False).vertex_normals
        disp = np.zeros(len(rest_vertices))
        tis = self.tissue
        pivots = rest_keypoints[MANO_JOINT_TO_KEYPOINT]
        for part in range(1, NUM_PARTS):
            flex = max(float(local_pose[part, 0]), 0.0)
            if flex == 0.0:
                continue
            bone = PART_BONE[part]
            d = rest_keypoints[BONE_END[bone - 1]] - rest_keypoints[BONE_START[bone - 1]]
            d /= np.linalg.norm(d)
            palmar = -self.template.part_rotations[part][:, 1]
            rel = rest_vertices - pivots[part]
            axial = rel @ d
            radial = rel - axial[:, None] * d
            side = (radial @ palmar) / np.maximum(np.linalg.norm(radial, axis=1), 1e-9)
            local = self.weights[:, part] + self.weights[:, MANO_PARENTS[part]]
            gate = np.clip(local * 2.0, 0.0, 1.0)
            pal, dor = np.clip(side, 0, None), np.clip(-side, 0, None)
            disp += gate * (
                tis.bulge * flex**2 * pal**2 * np.exp(-((axial / tis.bulge_width) ** 2))
                - tis.crease * flex * pal * np.exp(-((axial / tis.crease_width) ** 2))
                + tis.knuckle * flex * dor**2 * np.exp(-((axial / tis.knuckle_width) ** 2))
            )
        return disp[:, None] * normals

    def pose(
        self,
        rest_vertices: np.ndarray,
        rest_keypoints: np.ndarray,
        local_pose: np.ndarray,
        global_orient: np.ndarray,
        transl: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pose one subject.

        Args:
            rest_vertices: (Vf, 3) from :meth:`shape`; rest_keypoints: (K, 3).
            local_pose: (16, 2) flexion/abduction (radians), part 0 ignored.
            global_orient: (3,) axis-angle about the wrist; transl: (3,).

        Returns:
            (posed vertices (Vf, 3), posed keypoints (K, 3), MANO-format pose (48,)).
        """
        from scipy.spatial.transform import Rotation

        R = self.template.part_rotations
        Q = R @ local_rotations(local_pose) @ np.swapaxes(R, -1, -2)
        Q[0] = Rotation.from_rotvec(global_orient).as_matrix()
        mano_pose = Rotation.from_matrix(Q).as_rotvec().reshape(-1)
        A = self.part_transforms(rest_keypoints, mano_pose, np.asarray(transl, dtype=np.float64))
        v = rest_vertices + self.soft_tissue(rest_vertices, rest_keypoints, local_pose)
        posed = dual_quaternion_skinning(v, self.weights, A)
        kp_part = np.concatenate([[0], np.where(BONE_PART >= 0, BONE_PART, 0)])
        kp_h = np.concatenate([rest_keypoints, np.ones((len(rest_keypoints), 1))], 1)
        posed_kp = np.einsum("kij,kj->ki", A[kp_part], kp_h)[:, :3]
        return posed, posed_kp, mano_pose


# -- dual quaternions ------------------------------------------------------------------------
def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (..., 4) quaternions stored (w, x, y, z)."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        -1,
    )


def _rot_to_quat(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    xyzw = Rotation.from_matrix(R).as_quat()
    return np.concatenate([xyzw[..., 3:], xyzw[..., :3]], -1)


def dual_quaternion_skinning(
    vertices: np.ndarray, weights: np.ndarray, A: np.ndarray
) -> np.ndarray:
    """Blend rigid transforms with dual quaternions (Kavan et al. 2007).

    Args:
        vertices: (V, 3); weights: (V, P); A: (P, 4, 4) rigid transforms.

    Returns:
        (V, 3) skinned vertices.
    """
    qr = _rot_to_quat(A[:, :3, :3])  # (P, 4)
    t = np.concatenate([np.zeros((len(A), 1)), A[:, :3, 3]], 1)
    qd = 0.5 * _qmul(t, qr)
    ref = qr[np.argmax(weights, axis=1)]  # (V, 4): the dominant part's rotation
    sign = np.sign(ref @ qr.T)  # (V, P): keep every quaternion in the reference hemisphere
    sign[sign == 0] = 1.0
    w = weights * sign
    br, bd = w @ qr, w @ qd
    norm = np.linalg.norm(br, axis=1, keepdims=True)
    br, bd = br / norm, bd / norm
    conj = br * np.array([1.0, -1.0, -1.0, -1.0])
    trans = 2.0 * _qmul(bd, conj)[:, 1:]
    vq = np.concatenate([np.zeros((len(vertices), 1)), vertices], 1)
    rotated = _qmul(_qmul(br, vq), conj)[:, 1:]
    return rotated + trans
