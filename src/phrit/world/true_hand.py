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
  Per finger also: an elliptic cross-section (lateral vs palmar-dorsal radius ratio scaled by
  U(0.9, 1.1), area kept; finger breadth exceeds depth by ~10-20 % in hand anthropometry,
  Garrett 1971, and the ratio varies between people by several per cent) and knuckles wider
  than the shafts (girth + U(0, 15) % at each phalanx's proximal joint, 5 mm half-width: joint
  breadths exceed phalanx breadths by ~5-15 %, Greiner 1991, US Army hand anthropometry).
  And the subject's own soft-tissue thickness: a smooth random field along the normals
  (squared-exponential, 10 mm correlation length, RMS 1 mm on the palmar side and half that
  on the dorsal side: palmar pulp / subcutaneous tissue is a few mm thick and, on ultrasound,
  varies between adults by roughly 0.5-1 mm SD, the dorsal skin and fat being thinner; these
  figures are this module's reading of that literature's range, not one study's value) --
  local shape that 10 PCA betas cannot span. Each subject's soft tissue also has its own
  compliance, a factor U(0.75, 1.25) on every pose-dependent displacement below (a pose x
  shape interaction; in-vivo indentation finds skin moduli differing between subjects by a
  factor of ~2, Pailler-Mattei et al. 2008, Med Eng Phys).
* **Skin relief** (static, finer than the template can carry): palmar flexion creases at every
  finger joint and three palm creases (distal, proximal, thenar), grooves ~0.5 mm deep and
  ~1.2 mm wide, scaled per subject. A 1,159-vertex linear model cannot represent them; a
  high-resolution implicit template can.
* **Posing**: dual-quaternion skinning (not LBS) of the 16 part transforms, plus pose-dependent
  soft tissue computed in the rest pose before skinning: a palmar bulge growing with the square
  of each joint's flexion, a narrow palmar crease at the joint line and a dorsal knuckle
  protrusion, both linear in flexion; and a thenar bulge coupled across the thumb's joints
  (∝ CMC flexion × MCP flexion, 2.5 mm per rad², 14 mm wide: the thenar muscles, ~10 mm thick
  at rest, thicken in contraction; skeletal muscles thicken by ~10-25 % on ultrasound,
  Hodges et al. 2003, Muscle Nerve) -- a product of two joints' angles, outside the span
  of per-joint correctives.
* **Palm arch**: the 4th and 5th metacarpals flex at their carpometacarpal joints as the hand
  closes (up to ~10-15° and ~20-30°, El-Shennawy et al. 2001, J Hand Surg; here the upper ends,
  15° and 30°, times the MCP flexion / 90°). The ring and little rays rotate about a point near
  their metacarpal bases, the palm blending in over 15 mm around each metacarpal; the MCP joints
  move with them. MANO's palm is one rigid part, so its best is to fold the rotation into the MCP
  joints (as the MANO-format pose returned here does) and miss the moved joint and the bent palm.
* **Self-contact** (:mod:`phrit.world.contact`, after skinning): where skinning makes one part
  pass into another (fingertips into the palm in a fist, neighbouring fingers pressed
  together, the thumb across the palm), both sides flatten to their mid-surface, each by at
  most ``contact_cap`` (3 mm x the subject's compliance), and the volume they lose bulges out as
  a rim around the contact patch. ``tissue.contact_cap = 0`` switches it off; the
  default world has it on since 2026-12-23 (``conf/world/default.yaml``; before, a candidate),
  the audit's ``self_contact`` element row measures what it adds.
* **Fine detail** (for a finer refinement, Loop x3: ~0.8 mm edges; off in the frozen world,
  a candidate of the audit): a raised **nail plate** on each distal segment's dorsal side
  (the distal 55 % of the segment's surface, from the DIP joint to the fingertip, ending in a
  free edge 2 mm short of the fingertip, +/-50 deg about the dorsal midline, both x the subject's
  nail size U(0.9, 1.1)), 0.5 mm above its surroundings -- the plate's thickness: measured by
  20 MHz ultrasound (Jemec & Serup 1989, Arch Dermatol 125: 643-646), commonly quoted as
  0.5 mm in women and 0.6 mm in men; nail width / length ratios and curvature differ between
  people and fingers (Jung et al. 2015, Arch Plast Surg 42: 753-760) -- rising from the groove
  of its proximal and lateral **nail folds** (0.3 mm deep, 0.6 mm wide); and **dorsal
  knuckle wrinkles**, three transverse folds 2 mm apart over every PIP and DIP joint (the
  thumb's MCP and IP), 0.3 mm deep and 0.6 mm wide in extension, filled in linearly as the
  joint flexes to 90 deg (the dorsal skin is stretched over the knuckle). The fold and wrinkle
  sizes are this module's reading of the hand's surface anatomy, not one study's values. The
  palmar flexion creases already deepen with flexion (the pose-dependent crease above).

Shapes: Vf refined vertices, K = 21 keypoints, P = 16 parts.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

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
    PART_LEVEL,
)
from phrit.geometry.transforms import lbs_transforms
from phrit.world.contact import self_contact
from phrit.world.poses import local_rotations
from phrit.world.subdivision import loop_subdivision_operator
from phrit.world.template import HandTemplate

MM = 1e-3
DEG = np.pi / 180.0
KNUCKLE_W = 5.0 * MM  # half-width of the knuckle bump along the bone
NAIL_FREE_EDGE = 2.0 * MM  # the nail's free edge, short of the fingertip's end (the pulp's)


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
    ellipticity: tuple[float, float] = (0.9, 1.1)
    knuckle: tuple[float, float] = (0.0, 0.15)
    fat_rms: float = 1.0e-3  # palmar side; the dorsal side gets half
    fat_length: float = 10e-3
    compliance: tuple[float, float] = (0.75, 1.25)
    nail: tuple[float, float] = (0.9, 1.1)  # nail plate size (length and width)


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
    ellipticity: np.ndarray = field(default_factory=lambda: np.ones(5))
    knuckle: np.ndarray = field(default_factory=lambda: np.zeros(5))
    fat_seed: int = 0
    compliance: float = 1.0
    fat_rms: float = 0.0
    fat_length: float = 10e-3
    nail: float = 1.0
    #: the palm's length along the wrist frame's proximal axis (1: the template's); the
    #: stress corpus (:mod:`phrit.world.stress`) stretches it, the world's subjects keep 1
    palm_length: float = 1.0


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
                ellipticity=rng.uniform(*ranges.ellipticity, size=5),
                knuckle=rng.uniform(*ranges.knuckle, size=5),
                fat_seed=int(rng.integers(2**31)),
                fat_rms=float(ranges.fat_rms),
                fat_length=float(ranges.fat_length),
                compliance=float(rng.uniform(*ranges.compliance)),
            )
        )
        # drawn from the subject's own seed, so that the main stream (and every world built
        # before the nail size existed) is unchanged
        out[-1].nail = float(np.random.default_rng([out[-1].fat_seed, 1]).uniform(*ranges.nail))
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
    arch_ring_deg: float = 15.0  # palm arch: 4th / 5th metacarpal flexion at full closure
    arch_pinky_deg: float = 30.0
    arch_width: float = 15.0 * MM
    thenar: float = 2.5 * MM  # per rad² of thumb CMC x MCP flexion, palmar thenar region
    thenar_width: float = 14.0 * MM
    contact_cap: float = 3.0 * MM  # self-contact: largest flattening of one side (0: off)
    contact_rim_width: float = 4.0 * MM
    contact_margin: float = 5.0 * MM
    nail_height: float = 0.5 * MM  # fine detail: the nail plate above its folds (0: off)
    nail_fold_depth: float = 0.3 * MM  # the proximal and lateral nail folds' groove
    nail_fold_width: float = 0.6 * MM
    nail_length: float = 0.55  # the plate's share of the distal segment, from the tip
    nail_half_angle_deg: float = 50.0  # the plate's half-width about the dorsal midline
    wrinkle_depth: float = 0.3 * MM  # dorsal knuckle wrinkles in extension (0: off)
    wrinkle_width: float = 0.6 * MM
    wrinkle_spacing: float = 2.0 * MM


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
        self.body = self.weights.argmax(1)  # (Vf,) the part of each vertex, for self-contact
        self.num_coarse = len(t.vertices)

    # -- identity ---------------------------------------------------------------------------
    def shape(self, identity: Identity) -> tuple[np.ndarray, np.ndarray]:
        """Rest-pose (Vf, 3) vertices and (K, 3) keypoints of one subject."""
        t = self.template
        wrist = t.keypoints[0]
        frame = t.part_rotations[0]  # wrist frame columns: lateral, dorsal, proximal
        scales = [identity.palm_width, identity.palm_thickness, identity.palm_length]
        affine = frame @ np.diag(scales) @ frame.T
        v1 = (self.rest_vertices - wrist) @ affine.T + wrist
        kp1 = (t.keypoints - wrist) @ affine.T + wrist

        # New keypoints: palmar bones as the affine left them, finger bones scaled.
        kp = kp1.copy()
        for j in range(1, NUM_BONES + 1):  # parents come before children in this order
            s, e = BONE_START[j - 1], BONE_END[j - 1]
            kp[e] = kp[s] + identity.bone_scale[j - 1] * (kp1[e] - kp1[s])

        finger_length = np.array(
            [
                sum(np.linalg.norm(kp1[BONE_END[b - 1]] - kp1[BONE_START[b - 1]]) for b in bones)
                for bones in FINGER_BONES
            ]
        )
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
            # knuckles wider than the shafts: a bump at the phalanx's proximal joint
            girth = girth * (1.0 + identity.knuckle[finger] * np.exp(-((axial / KNUCKLE_W) ** 2)))
            # elliptic cross-section: palmar-dorsal vs lateral, area kept
            dorsal = self.template.part_rotations[part][:, 1]
            dp = (radial @ dorsal)[:, None] * dorsal
            e = np.sqrt(identity.ellipticity[finger])
            candidates[part] = (
                kp[s]
                + (identity.bone_scale[bone - 1] * axial)[:, None] * d
                + girth[:, None] * ((radial - dp) * e + dp / e)
            )
        v = np.einsum("vp,pvc->vc", self.weights, candidates)
        v = v + self.fat_field(v, identity)
        v = v + identity.relief * self.skin_relief(v, kp)
        if self.has_fine_detail:
            plate, fold, wrinkle = self.detail_profiles(v, kp, identity.nail)
            tis = self.tissue
            depth = tis.nail_height * plate - tis.nail_fold_depth * fold
            depth = depth - tis.wrinkle_depth * wrinkle.max(1)
            v = v + depth[:, None] * self.vertex_normals(v)
        return (v - wrist) * identity.scale + wrist, (kp - wrist) * identity.scale + wrist

    @property
    def has_fine_detail(self) -> bool:
        tis = self.tissue
        return bool(tis.nail_height or tis.nail_fold_depth or tis.wrinkle_depth)

    def vertex_normals(self, vertices: np.ndarray) -> np.ndarray:
        """(Vf, 3) the unit vertex normals of this topology at (Vf, 3) vertices."""
        return trimesh.Trimesh(vertices, self.faces, process=False).vertex_normals

    def detail_profiles(
        self, vertices: np.ndarray, keypoints: np.ndarray, nail_size: float = 1.0
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The fine detail's profiles on a rest hand (module docstring), each in [0, 1]:
        (Vf,) nail plate, (Vf,) nail-fold groove, (Vf, P) dorsal wrinkles per joint (column
        ``p``: the wrinkles over the joint at the start of part ``p``'s bone; 0 for level 0)."""
        tis = self.tissue
        R = self.template.part_rotations
        plate = np.zeros(len(vertices))
        fold = np.zeros(len(vertices))
        wrinkle = np.zeros((len(vertices), NUM_PARTS))
        edge = 0.3 * MM  # the plate's soft edge
        for part in range(1, NUM_PARTS):
            bone = PART_BONE[part]
            s, e = BONE_START[bone - 1], BONE_END[bone - 1]
            d = keypoints[e] - keypoints[s]
            length = np.linalg.norm(d)
            d = d / length
            dorsal = R[part][:, 1] - (R[part][:, 1] @ d) * d
            dorsal /= np.linalg.norm(dorsal)
            rel = vertices - keypoints[s]
            axial = rel @ d
            radial = rel - axial[:, None] * d
            r = np.maximum(np.linalg.norm(radial, axis=1), 1e-9)
            phi = np.arccos(np.clip(radial @ dorsal / r, -1.0, 1.0))  # 0 on the dorsal midline
            local = self.weights[:, part] + self.weights[:, MANO_PARENTS[part]]
            gate = np.clip(2.0 * local, 0.0, 1.0)
            if PART_LEVEL[part] == 2:  # the distal segment carries the nail
                # the segment's surface runs from the DIP joint to the fingertip, past the
                # tip keypoint (which the WebXR skeleton puts about half-way along it)
                tip = float(axial[self.weights[:, part] > 0.5].max())
                t0 = tip * (1.0 - tis.nail_length * nail_size)  # the proximal fold
                t1 = tip - NAIL_FREE_EDGE  # the free edge
                half = tis.nail_half_angle_deg * DEG * nail_size
                # signed distance to the plate's proximal / lateral edges (> 0 on the plate;
                # lateral: arc length), the plate rising from the fold's groove just outside;
                # its free edge short of the fingertip, with no fold
                m = np.minimum(axial - t0, r * (half - phi))
                own = np.clip(2.0 * self.weights[:, part], 0.0, 1.0)
                w = tis.nail_fold_width
                free = _smoothstep((t1 - axial) / edge)
                plate = np.maximum(plate, own * free * _smoothstep(m / edge))
                fold = np.maximum(fold, own * free * np.exp(-(((m + w) / w) ** 2)))
            if PART_LEVEL[part] >= 1:  # wrinkles over the joint this part's bone starts at
                dorsal_side = np.clip((np.cos(phi) - 0.3) / 0.5, 0.0, 1.0)
                folds = sum(
                    np.exp(-(((axial - k * tis.wrinkle_spacing) / tis.wrinkle_width) ** 2))
                    for k in (-1, 0, 1)
                )
                wrinkle[:, part] = np.clip(folds, 0.0, 1.0) * dorsal_side * gate
        return plate, fold, wrinkle

    def fat_field(self, vertices: np.ndarray, identity: Identity, features: int = 96) -> np.ndarray:
        """(Vf, 3) the subject's soft-tissue thickness variation along the normals: a smooth
        Gaussian random field on the rest template (random Fourier features of a squared-
        exponential covariance, length ``fat_length``), RMS ``fat_rms`` palmar, half dorsal."""
        if identity.fat_rms == 0:
            return np.zeros_like(vertices)
        rng = np.random.default_rng(identity.fat_seed)
        omega = rng.normal(0.0, 1.0 / identity.fat_length, size=(features, 3))
        phase = rng.uniform(0.0, 2 * np.pi, size=features)
        amp = rng.normal(size=features)
        field_ = np.cos(self.rest_vertices @ omega.T + phase) @ amp * np.sqrt(2.0 / features)
        normals = self.vertex_normals(vertices)
        palmar = -self.template.part_rotations[0][:, 1]
        side = 0.75 + 0.25 * np.clip(normals @ palmar, -1.0, 1.0)  # 1 palmar .. 0.5 dorsal
        return (identity.fat_rms * side * field_)[:, None] * normals

    def skin_relief(self, vertices: np.ndarray, keypoints: np.ndarray) -> np.ndarray:
        """(Vf, 3) static crease displacement (inwards along the normals) of a rest hand."""
        normals = self.vertex_normals(vertices)
        depth = self.crease_mask(vertices, keypoints, normals)
        return -(self.tissue.relief_depth * depth)[:, None] * normals

    def crease_mask(
        self, vertices: np.ndarray, keypoints: np.ndarray, normals: np.ndarray | None = None
    ) -> np.ndarray:
        """(Vf,) in [0, 1]: the static creases' groove profile on a rest hand (1 = groove
        floor): flexion creases at every finger joint and three palm creases."""
        tis = self.tissue
        if normals is None:
            normals = self.vertex_normals(vertices)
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

        The kinematics are MANO's (:func:`phrit.geometry.transforms.lbs_transforms`) about the
        subject's true joints, then ``transl``.
        """
        pivots = rest_keypoints[MANO_JOINT_TO_KEYPOINT]
        A = lbs_transforms(pivots[None], np.asarray(mano_pose)[None], MANO_PARENTS)[0]
        A[:, :3, 3] += transl
        return A

    def soft_tissue(
        self, rest_vertices: np.ndarray, rest_keypoints: np.ndarray, local_pose: np.ndarray
    ) -> np.ndarray:
        """(Vf, 3) rest-pose displacement for (16, 2) local poses (flexion, abduction)."""
        normals = self.vertex_normals(rest_vertices)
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
        if tis.thenar:  # thenar eminence: bulges as the thumb opposes (CMC x MCP flexion)
            coupling = max(float(local_pose[13, 0]), 0.0) * max(float(local_pose[14, 0]), 0.0)
            centre = 0.5 * (rest_keypoints[1] + rest_keypoints[2])
            palmar = -self.template.part_rotations[0][:, 1]
            side = np.clip(normals @ palmar, 0.0, None)
            near = np.exp(
                -((np.linalg.norm(rest_vertices - centre, axis=1) / tis.thenar_width) ** 2)
            )
            region = (self.weights[:, 0] + self.weights[:, 13]) * near * side
            disp += tis.thenar * coupling * region
        return disp[:, None] * normals

    def wrinkle_fill(
        self, rest_vertices: np.ndarray, rest_keypoints: np.ndarray, local_pose: np.ndarray
    ) -> np.ndarray:
        """(Vf, 3) the rest-pose displacement that fills the dorsal wrinkles in by each
        joint's flexion / 90 degrees (all of them at 90 degrees and beyond; none at rest)."""
        wrinkle = self.detail_profiles(rest_vertices, rest_keypoints)[2]
        flat = np.clip(np.maximum(local_pose[:, 0], 0.0) / (90.0 * DEG), 0.0, 1.0)
        left = (wrinkle * (1.0 - flat)).max(1)
        fill = self.tissue.wrinkle_depth * (wrinkle.max(1) - left)
        return fill[:, None] * self.vertex_normals(rest_vertices)

    def palm_arch(
        self, rest_vertices: np.ndarray, rest_keypoints: np.ndarray, local_pose: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, dict[int, np.ndarray]]:
        """The palm's arch (module docstring): ring and little rays rotated about their CMC
        joints -> (rest vertices (Vf, 3), rest keypoints (K, 3), {MCP part: (3, 3) rotation})."""
        tis = self.tissue
        v, kp = rest_vertices.copy(), rest_keypoints.copy()
        rotations = {}
        for finger, deg in ((3, tis.arch_ring_deg), (4, tis.arch_pinky_deg)):
            parts = np.flatnonzero(PART_FINGER == finger)
            mcp_part = int(parts[PART_LEVEL[parts] == 0][0])
            closure = float(np.clip(local_pose[mcp_part, 0] / (90.0 * DEG), 0.0, 1.0))
            if deg == 0 or closure == 0:
                continue
            ray = FINGER_KEYPOINTS[finger]
            mcp = kp[ray[0]]
            cmc = kp[0] + 0.15 * (mcp - kp[0])  # near the metacarpal's base
            axis = -self.template.part_rotations[mcp_part][:, 0]  # flexes like the MCP joint
            R = Rotation.from_rotvec(deg * DEG * closure * axis).as_matrix()
            u = mcp - cmc
            length = np.linalg.norm(u)
            u /= length
            rel = v - cmc
            along = np.clip(rel @ u / length, 0.0, 1.0)
            radial = np.linalg.norm(rel - (rel @ u)[:, None] * u, axis=1)
            a = self.weights[:, parts].sum(1) + self.weights[:, 0] * along * np.exp(
                -((radial / tis.arch_width) ** 2)
            )
            v = v + a[:, None] * ((v - cmc) @ R.T + cmc - v)
            kp[ray] = (kp[ray] - cmc) @ R.T + cmc
            rotations[mcp_part] = R
        return v, kp, rotations

    def pose(
        self,
        rest_vertices: np.ndarray,
        rest_keypoints: np.ndarray,
        local_pose: np.ndarray,
        global_orient: np.ndarray,
        transl: np.ndarray,
        compliance: float = 1.0,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pose one subject (``compliance``: the subject's soft-tissue factor, Identity).

        Args:
            rest_vertices: (Vf, 3) from :meth:`shape`; rest_keypoints: (K, 3).
            local_pose: (16, 2) flexion/abduction (radians), part 0 ignored.
            global_orient: (3,) axis-angle about the wrist; transl: (3,).

        Returns:
            (posed vertices (Vf, 3), posed keypoints (K, 3), MANO-format pose (48,)).
        """
        rest_vertices, rest_keypoints, A, mano_pose = self.skeleton(
            rest_vertices, rest_keypoints, local_pose, global_orient, transl
        )
        v = rest_vertices + compliance * self.soft_tissue(rest_vertices, rest_keypoints, local_pose)
        if self.tissue.wrinkle_depth:  # dorsal wrinkles smooth out as their joints flex
            v = v + self.wrinkle_fill(rest_vertices, rest_keypoints, local_pose)
        posed = dual_quaternion_skinning(v, self.weights, A)
        tis = self.tissue
        if tis.contact_cap > 0:
            posed, _ = self_contact(
                posed,
                v,
                self.faces,
                self.body,
                cap=compliance * tis.contact_cap,
                rim_width=tis.contact_rim_width,
                margin=tis.contact_margin,
            )
        return posed, posed_keypoints(rest_keypoints, A), mano_pose

    def skeleton(
        self,
        rest_vertices: np.ndarray,
        rest_keypoints: np.ndarray,
        local_pose: np.ndarray,
        global_orient: np.ndarray,
        transl: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The kinematics of :meth:`pose` (arguments as there), without the skin.

        Returns:
            rest vertices (Vf, 3) and keypoints (K, 3) with the palm's arch, the (16, 4, 4)
            skinning transforms, and the (48,) MANO-format pose (the arch folded into the MCP
            joints: a rigid palm's best).
        """
        R = self.template.part_rotations
        Q = R @ local_rotations(local_pose) @ np.swapaxes(R, -1, -2)
        Q[0] = Rotation.from_rotvec(global_orient).as_matrix()
        rest_vertices, rest_keypoints, arch = self.palm_arch(
            rest_vertices, rest_keypoints, local_pose
        )
        A = self.part_transforms(
            rest_keypoints,
            Rotation.from_matrix(Q).as_rotvec().reshape(-1),
            np.asarray(transl, dtype=np.float64),
        )
        for part, rot in arch.items():
            Q[part] = Q[part] @ rot
        mano_pose = Rotation.from_matrix(Q).as_rotvec().reshape(-1)
        return rest_vertices, rest_keypoints, A, mano_pose


def posed_keypoints(rest_keypoints: np.ndarray, transforms: np.ndarray) -> np.ndarray:
    """(K, 3) keypoints moved by their bones' parts' (16, 4, 4) transforms (the wrist and the
    palmar bones' ends by the palm's)."""
    kp_part = np.concatenate([[0], np.where(BONE_PART >= 0, BONE_PART, 0)])
    kp_h = np.concatenate([rest_keypoints, np.ones((len(rest_keypoints), 1))], 1)
    return np.einsum("kij,kj->ki", transforms[kp_part], kp_h)[:, :3]


def _smoothstep(x: np.ndarray) -> np.ndarray:
    """0 below 0, 1 above 1, C1 in between."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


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
