"""Digits that pass through each other: a capsule test and its resolution for the pose sampler.

The pose sampler (:mod:`phrit.world.poses`) draws each joint from its anatomical range with
finger synergies, but knows nothing of where the other digits are: a thumb flexed across a
closed hand passes through the index and middle fingers (a quarter of the sampled poses cross
by more than 6 mm, almost all of them thumb against finger), which no real hand can do and no
real scan shows. :mod:`phrit.world.contact` flattens shallow contact; a crossing deeper than
soft tissue can take is resolved here, in the pose, as a real hand resolves it: the thumb
stops where it meets the fingers.

The test, on the template's skeleton (the mean subject; a pose is resolved alike for every
subject):

* **Capsules**: one per phalanx of each digit, around the segment between its two keypoints
  (the thumb's proximal and distal phalanges, and the proximal, middle and distal phalanges
  of each finger), with the radius of its part's skin: the median distance from the segment of
  the template vertices whose largest skinning weight is that part. The thumb's metacarpal is
  left out: it lies inside the thenar eminence, whose skin is continuous with the palm and the
  first web, so its capsule would overlap the index ray's at rest.
* **Kinematics**: the world's own (:class:`phrit.world.true_hand.TrueHandModel`: the palm
  arch, then MANO's kinematic chain about the template's joints), so that the capsules go
  where the true hands' digits go.
* **Overlap** of two capsules = the sum of their radii minus the distance between their
  segments (closed form, :func:`segment_distances`); a pose's overlap is the largest over the
  pairs of capsules on different digits. The template's rest pose scores -1.2 mm: no two
  digits touch.
* **Resolution** (:meth:`DigitCapsules.resolve`) of a pose whose overlap exceeds
  ``max_overlap``: when its deepest pair involves the thumb, the thumb's three flexions are
  scaled by the largest factor in [0, 1] that brings the overlap within ``max_overlap``
  (bisection, 12 steps: the thumb stops at contact, as it does on a fist); a pair of fingers
  (crossing with their spread) has the four MCP abductions scaled the same way; up to three
  rounds, for a pose with more than one crossing. A pose that neither undoes (none in 1,000
  sampled) is left at the least crossing found. The closure of the hand, the other joints and
  the random streams are untouched, so a world with the resolution on has the same subjects,
  poses and scans as one without, except where digits crossed.

``poses.max_overlap`` (metres; null: no resolution, the world before 2026-12-23; 6 mm in the
default world since, the audit's ``collision_free`` element row) is the largest overlap
a pose may keep: ``2 x tissue.contact_cap`` (6 mm), what the two sides of a contact can absorb
between them (:mod:`phrit.world.contact`: each pad yields at most 3 mm; Serina et al. 1997,
Pawluk & Howe 1999). Applied to every pose the world draws (the YT3D sequences' frames, each
an interpolation of two key poses, each resolved in turn).

Not resolved: fingertips against the palm. :func:`fingertip_palm_depths` measures them on the
skinned hand itself (no capsule stands in for the palm): each digit's distal-phalanx skin,
taken into the palm's frame, inside the arched rest hand, nearest to its palm skin. On 1,000
sampled poses (``scripts/fingertip_palm.py``, resolved at 6 mm) the middle fingertip, the
longest, enters the palm in 8.5 % of them, by more than 3 mm in 2.9 % and by at most 5.3 mm;
no other fingertip does (without the resolution the thumb's does too, in 0.8 %, by up to
4.9 mm). That is within what the two sides of a contact absorb (2 x 3 mm,
:mod:`phrit.world.contact`), so self-contact flattens them and the pose keeps them. Measured
on the mean hand; a subject's longer fingers reach a little deeper.

Shapes: n poses, C capsules, N segment pairs.
"""

from __future__ import annotations

from dataclasses import replace
from functools import partial

import numpy as np

from phrit.conventions import BONE_PART, FINGER_KEYPOINTS, KEYPOINT_PARENTS, PART_FINGER, PART_LEVEL
from phrit.geometry import closest_points_on_mesh, contains
from phrit.world.template import HandTemplate
from phrit.world.true_hand import SoftTissue, TrueHandModel, posed_keypoints


def segment_distances(p1: np.ndarray, q1: np.ndarray, p2: np.ndarray, q2: np.ndarray):
    """(N,) distances between the segments p1-q1 and p2-q2, each (N, 3).

    The closest points of two segments (Ericson, *Real-Time Collision Detection*, 2005,
    §5.1.9), degenerate (zero-length) segments included.
    """
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e = (d1 * d1).sum(-1), (d2 * d2).sum(-1)
    b, c, f = (d1 * d2).sum(-1), (d1 * r).sum(-1), (d2 * r).sum(-1)
    eps = 1e-18
    den = a * e - b * b
    # the closest point on line 1 to line 2, clamped to the segment (any point if parallel);
    # a point for segment 2: the closest point of segment 1 to it
    s = np.where(den > eps, np.clip((b * f - c * e) / np.maximum(den, eps), 0.0, 1.0), 0.0)
    s = np.where(e > eps, s, np.clip(-c / np.maximum(a, eps), 0.0, 1.0))
    t = np.where(e > eps, (b * s + f) / np.maximum(e, eps), 0.0)
    # t outside [0, 1]: clamp it and recompute s for it
    t_c = np.clip(t, 0.0, 1.0)
    s = np.where(t != t_c, np.clip((b * t_c - c) / np.maximum(a, eps), 0.0, 1.0), s)
    s = np.where(a > eps, s, 0.0)
    t = t_c
    return np.linalg.norm((p1 + s[:, None] * d1) - (p2 + t[:, None] * d2), axis=-1)


class DigitCapsules:
    """The capsule test of the module docstring, for one template and its soft tissue."""

    def __init__(self, template: HandTemplate, tissue: SoftTissue | None = None) -> None:
        self.model = TrueHandModel(template, refine_iterations=0, tissue=tissue or SoftTissue())
        kp = template.keypoints
        ends = [k for digit in FINGER_KEYPOINTS for k in digit[1:] if k != FINGER_KEYPOINTS[0, 1]]
        #: (C,) keypoint at each capsule's start and end, (C,) its digit 0..4
        self.ends = np.array(ends)
        self.starts = KEYPOINT_PARENTS[self.ends]
        self.digit = (self.ends - 1) // 4
        body = self.model.body
        radii = []
        for a, b in zip(self.starts, self.ends, strict=True):
            v = template.vertices[body == BONE_PART[b - 1]]
            n = len(v)
            dist = segment_distances(
                np.repeat(kp[a][None], n, 0), np.repeat(kp[b][None], n, 0), v, v
            )
            radii.append(float(np.median(dist)))
        #: (C,) radii, metres
        self.radii = np.array(radii)
        i, j = np.triu_indices(len(self.ends), 1)
        apart = self.digit[i] != self.digit[j]
        self.pairs = (i[apart], j[apart])
        self.thumb_parts = np.flatnonzero(PART_FINGER == 0)
        self.finger_mcp_parts = np.flatnonzero((PART_FINGER > 0) & (PART_LEVEL == 0))

    def keypoints(self, local_pose: np.ndarray) -> np.ndarray:
        """(K, 3) template keypoints posed by a (16, 2) local pose (no global rotation)."""
        t = self.model.template
        _, kp, A, _ = self.model.skeleton(
            t.vertices, t.keypoints, local_pose, np.zeros(3), np.zeros(3)
        )
        return posed_keypoints(kp, A)

    def overlap(self, local_poses: np.ndarray) -> np.ndarray:
        """(n,) each pose's largest overlap (metres) between capsules of different digits.

        Args:
            local_poses: (n, 16, 2) flexion / abduction, radians.
        """
        return np.array([self._worst(lp)[0] for lp in _checked(local_poses)])

    def _worst(self, local_pose: np.ndarray) -> tuple[float, bool]:
        """One (16, 2) pose's overlap (metres) and whether its deepest pair has the thumb."""
        i, j = self.pairs
        kp = self.keypoints(local_pose)
        d = segment_distances(
            kp[self.starts[i]], kp[self.ends[i]], kp[self.starts[j]], kp[self.ends[j]]
        )
        overlap = self.radii[i] + self.radii[j] - d
        k = int(np.argmax(overlap))
        return float(overlap[k]), bool(self.digit[i[k]] == 0 or self.digit[j[k]] == 0)

    def resolve(self, local_poses: np.ndarray, max_overlap: float, steps: int = 12) -> np.ndarray:
        """(n, 16, 2) the poses with their crossings undone (module docstring); a pose within
        ``max_overlap`` (metres) is returned as it is."""
        max_overlap = _positive(max_overlap)
        out = _checked(local_poses).copy()
        for n, lp in enumerate(out):
            for _ in range(3):
                overlap, thumb = self._worst(lp)
                if overlap <= max_overlap:
                    break
                parts, column = (self.thumb_parts, 0) if thumb else (self.finger_mcp_parts, 1)
                lp = self._scaled_back(lp, parts, column, max_overlap, steps)
            out[n] = lp
        return out

    def _scaled_back(self, lp, parts, column, max_overlap, steps) -> np.ndarray:
        """``lp`` with ``lp[parts, column]`` scaled by the largest factor in [0, 1] (to
        ``steps`` bisection steps) that keeps the overlap within ``max_overlap``; factor 0
        when none does."""

        def scaled(factor):
            p = lp.copy()
            p[parts, column] *= factor
            return p

        if self._worst(scaled(0.0))[0] > max_overlap:
            return scaled(0.0)
        lo, hi = 0.0, 1.0  # within at lo, past it at hi
        for _ in range(steps):
            mid = 0.5 * (lo + hi)
            if self._worst(scaled(mid))[0] <= max_overlap:
                lo = mid
            else:
                hi = mid
        return scaled(lo)

    def resolver(self, max_overlap: float):
        """The ``resolve`` of :func:`phrit.world.poses.sample_local_poses`: (n, 16, 2) ->
        (n, 16, 2), :meth:`resolve` at ``max_overlap`` metres (checked here, before any pose)."""
        return partial(self.resolve, max_overlap=_positive(max_overlap))


def fingertip_palm_depths(
    template: HandTemplate,
    local_poses: np.ndarray,
    tissue: SoftTissue | None = None,
    refine_iterations: int = 1,
) -> np.ndarray:
    """(n, 5) how deep (metres; 0: not at all) each digit's fingertip lies inside the palm.

    The mean hand (the template refined ``refine_iterations`` times, posed by the world's own
    kinematics and skinning, self-contact off: the crossing as the skinning leaves it). A
    vertex of a distal phalanx (largest skinning weight) counts when, taken into the palm's
    frame, it lies inside the rest hand (with the pose's palm arch) and its closest point
    there is on palm skin (every vertex of the face: the palm part); its depth is the distance
    to that point.

    Args:
        local_poses: (n, 16, 2) flexion / abduction, radians (no global rotation).
        tissue: the soft tissue (its ``contact_cap`` is ignored); None: the defaults.
    """
    tissue = replace(tissue or SoftTissue(), contact_cap=0.0)
    model = TrueHandModel(template, refine_iterations=refine_iterations, tissue=tissue)
    rest, faces, body = model.rest_vertices, model.faces, model.body
    tips = np.flatnonzero(PART_LEVEL[body] == 2)
    digit = PART_FINGER[body[tips]]
    local_poses = _checked(local_poses)
    zero = np.zeros(3)
    out = np.zeros((len(local_poses), 5))
    for n, lp in enumerate(local_poses):
        arched, _, A, _ = model.skeleton(rest, template.keypoints, lp, zero, zero)
        posed = model.pose(rest, template.keypoints, lp, zero, zero)[0]
        q = (posed[tips] - A[0, :3, 3]) @ A[0, :3, :3]  # into the palm's (rest) frame
        inside = np.flatnonzero(contains(arched, faces, q))
        if len(inside) == 0:
            continue
        depth, _, face = closest_points_on_mesh(q[inside], arched, faces)
        palm = np.all(body[faces[face]] == 0, axis=1)
        np.maximum.at(out[n], digit[inside[palm]], depth[palm])
    return out


def _positive(max_overlap: float) -> float:
    if not max_overlap > 0:
        raise ValueError(f"world.poses.max_overlap: expected > 0 metres, got {max_overlap}")
    return max_overlap


def _checked(local_poses) -> np.ndarray:
    local_poses = np.asarray(local_poses, dtype=np.float64)
    if local_poses.ndim != 3 or local_poses.shape[1:] != (16, 2):
        raise ValueError(f"local_poses: expected (n, 16, 2), got {local_poses.shape}")
    return local_poses
