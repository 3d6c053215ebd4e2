"""Natural hand poses for the open hand world.

A pose is 15 (flexion, abduction) pairs in radians, one per finger part (MANO joint order,
parts 1..15), about each part's anatomical joint frame (the WebXR joint frame: bone along -Z,
+Y dorsal; flexion towards the palm = rotation about -X, abduction = rotation about +Y).

Sampling follows anatomical ranges (degrees, after Hume et al. and the ranges MANO's poses
span) with finger synergies: a global closure ``g ~ U(0, 1)`` that all fingers share, per-finger
deviations correlated between neighbours, DIP flexion coupled to PIP (~2/3), a spread that
fans the fingers apart and fades as they close, and an independent thumb. The MANO-format
axis-angle of a part is its joint rotation expressed in the world-aligned rest frame:
``Q_k = R_k  Rot_local  R_k^T`` with ``R_k`` the part's rest joint orientation.

The joints are drawn independently of where the other digits are; ``sample_local_poses``'s
``resolve`` undoes digits passing through each other (:mod:`phrit.world.collision`: the thumb
stops at contact; ``world.poses.max_overlap``, 6 mm in the default world).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.spatial.transform import Rotation

from phrit.conventions import NUM_PARTS, PART_FINGER, PART_LEVEL

DEG = np.pi / 180.0

# (lo, hi) flexion ranges per level, fingers (index..pinky) and thumb, degrees.
FINGER_FLEX = {0: (-15.0, 85.0), 1: (0.0, 100.0), 2: (0.0, 75.0)}
THUMB_FLEX = {0: (-10.0, 40.0), 1: (-5.0, 55.0), 2: (-10.0, 75.0)}
THUMB_ABD = (-15.0, 35.0)
SPREAD_DEG = np.array([-9.0, -3.0, 3.0, 9.0])  # index, middle, ring, pinky at unit spread


def sample_local_poses(
    n: int,
    rng: np.random.Generator,
    closure_max: float = 1.0,
    resolve: Callable[[np.ndarray], np.ndarray] | None = None,
) -> np.ndarray:
    """Sample ``n`` natural poses.

    Args:
        resolve: None, or (n, 16, 2) -> (n, 16, 2) applied to the drawn poses (e.g.
            :meth:`phrit.world.collision.DigitCapsules.resolver`: crossing digits undone); it
            draws nothing from ``rng``, so the stream is the same with it and without.

    Returns:
        (n, 16, 2) array of (flexion, abduction) in radians; part 0 (palm) is always zero.
    """
    out = _draw(n, rng, closure_max)
    return out if resolve is None else resolve(out)


def _draw(n: int, rng: np.random.Generator, closure_max: float) -> np.ndarray:
    """(n, 16, 2) poses from the synergy model of the module docstring."""
    out = np.zeros((n, NUM_PARTS, 2))
    g = rng.uniform(0.0, closure_max, size=n)
    # correlated per-finger deviations, index..pinky (an AR(1) chain across neighbours)
    z = rng.normal(size=(n, 4))
    dev = np.empty_like(z)
    dev[:, 0] = z[:, 0]
    for f in range(1, 4):
        dev[:, f] = 0.7 * dev[:, f - 1] + np.sqrt(1 - 0.49) * z[:, f]
    closure = np.clip(g[:, None] + 0.25 * dev, 0.0, 1.0)  # (n, 4)
    spread = rng.normal(0.0, 1.0, size=n)
    for part in range(1, NUM_PARTS):
        finger, level = PART_FINGER[part], PART_LEVEL[part]
        if finger == 0:
            continue
        c = closure[:, finger - 1]
        lo, hi = FINGER_FLEX[level]
        flex = lo + (hi - lo) * c + rng.normal(0, 4.0, size=n)
        if level == 2:  # DIP follows PIP
            pip = out[:, part - 1, 0] / DEG
            flex = 0.67 * pip + rng.normal(0, 5.0, size=n)
        out[:, part, 0] = np.clip(flex, lo, hi) * DEG
        if level == 0:
            abd = SPREAD_DEG[finger - 1] * spread * (1 - 0.8 * c) + rng.normal(0, 2.0, size=n)
            out[:, part, 1] = abd * DEG
    # thumb: its own closure, mildly tied to the fingers'
    ct = np.clip(0.5 * g + 0.5 * rng.uniform(size=n), 0, 1)
    for part in range(1, NUM_PARTS):
        if PART_FINGER[part] != 0:
            continue
        level = PART_LEVEL[part]
        lo, hi = THUMB_FLEX[level]
        out[:, part, 0] = np.clip(lo + (hi - lo) * ct + rng.normal(0, 5.0, size=n), lo, hi) * DEG
        if level == 0:
            out[:, part, 1] = rng.uniform(*THUMB_ABD, size=n) * DEG
    return out


def local_rotations(local_pose: np.ndarray) -> np.ndarray:
    """(…, 16, 2) (flexion, abduction) -> (…, 16, 3, 3) rotations in the joints' own frames.

    ``Rot_local = R_y(abduction) R_x(-flexion)``: flex about -X (towards the palm), then abduct.
    """
    flex, abd = local_pose[..., 0], local_pose[..., 1]
    rx = Rotation.from_rotvec(np.stack([-flex, 0 * flex, 0 * flex], -1).reshape(-1, 3))
    ry = Rotation.from_rotvec(np.stack([0 * abd, abd, 0 * abd], -1).reshape(-1, 3))
    return (ry * rx).as_matrix().reshape(*local_pose.shape[:-1], 3, 3)


def mano_axis_angles(local_pose: np.ndarray, part_rotations: np.ndarray) -> np.ndarray:
    """(…, 16, 2) local poses -> (…, 16, 3) MANO-format axis-angles (part 0 = zero here).

    Args:
        local_pose: (…, 16, 2).
        part_rotations: (16, 3, 3) rest joint orientations (HandTemplate.part_rotations).
    """
    R = part_rotations
    Q = R @ local_rotations(local_pose) @ np.swapaxes(R, -1, -2)
    return Rotation.from_matrix(Q.reshape(-1, 3, 3)).as_rotvec().reshape(*local_pose.shape[:-1], 3)


def random_global_rotations(n: int, rng: np.random.Generator, enabled: bool = True) -> np.ndarray:
    """(n, 3) axis-angles, uniform on SO(3) (or zero when disabled)."""
    if not enabled:
        return np.zeros((n, 3))
    return Rotation.random(n, random_state=rng).as_rotvec()
