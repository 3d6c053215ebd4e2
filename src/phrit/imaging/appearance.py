"""Skin, nails, a forearm and lights for rendering the open hand world's true hands.

Shape letters: ``Vf`` true-hand vertices (one topology for every subject and pose), ``K = 21``.

Everything is per vertex on the true-hand topology, computed once from the rest template
(:func:`skin_maps`) and coloured per identity (:func:`sample_skin_tone`, :func:`skin_colors`):

* **Skin tone**: a "melanin" value ``m`` uniform in ``[0, 1]`` picks a base sRGB albedo on a
  piecewise-linear ramp from very light (0.95, 0.80, 0.71) to very dark (0.30, 0.19, 0.13)
  skin (Fitzpatrick I-VI as rendered sRGB, chosen by eye, not fitted to measured
  reflectance), then jittered in redness, yellowness and lightness per identity.
* **Palm**: lighter and pinker on the palmar side (palmar skin has little melanin), the more so
  the darker the skin: ``mix(base, palm, 0.2 + 0.45 m)``.
* **Creases**: the world's own static skin grooves (:meth:`TrueHandModel.skin_relief`) darken
  the albedo by up to 35 %; dorsal bands at the finger joints (knuckle wrinkles) by up to 20 %.
* **Nails**: on the dorsal side of each distal segment, from 35 % of its length to the tip, a
  pink-white plate with a whiter free edge.
* **Low-frequency variation**: six random plane waves over the rest surface (wavelengths
  2.5-10 cm) modulate brightness (+-6 %) and redness (+-4 %), plus per-vertex speckle (1.5 %).

Lighting (:func:`sample_lighting`): 1-3 directional lights with colour temperatures uniform in
2,700-7,500 K (Tanner Helland's fit of the Planckian locus in sRGB), mostly from the camera's
side, one in five from behind as a rim light; a tinted ambient term; specular 0.02-0.3.

The forearm (:func:`forearm_mesh`) is a tapered elliptical tube continuing the wrist, skin or
a sleeve; it is rendered with the hand but outside its mask (the annotations describe the hand).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phrit.conventions import BONE_END, BONE_START, MANO_PARENTS, NUM_PARTS, PART_BONE
from phrit.imaging.renderer import Light, Lighting

__all__ = [
    "SkinMaps",
    "SkinTone",
    "forearm_mesh",
    "kelvin_to_rgb",
    "sample_lighting",
    "sample_skin_tone",
    "skin_colors",
    "skin_maps",
]

#: Distal part of each finger (MANO joint order: index3, middle3, pinky3, ring3, thumb3).
DISTAL_PARTS = (3, 6, 9, 12, 15)
#: (melanin, sRGB) knots of the skin-tone ramp.
TONE_RAMP = (
    (0.0, (0.95, 0.80, 0.71)),
    (0.25, (0.89, 0.69, 0.57)),
    (0.5, (0.76, 0.55, 0.40)),
    (0.75, (0.53, 0.35, 0.24)),
    (1.0, (0.30, 0.19, 0.13)),
)
PALM_COLOR = np.array([0.93, 0.74, 0.67])
NAIL_COLOR = np.array([0.93, 0.79, 0.77])
NAIL_EDGE_COLOR = np.array([0.96, 0.93, 0.88])


def _smoothstep(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    t = np.clip((x - lo) / (hi - lo), 0.0, 1.0)
    return t * t * (3 - 2 * t)


@dataclass(frozen=True)
class SkinMaps:
    """Per-vertex maps (Vf,) in [0, 1] of the true-hand topology and the rest positions (Vf, 3).

    ``palmar``: palmar side; ``crease``: static skin grooves; ``knuckle``: dorsal joint bands;
    ``nail``: nail plate; ``nail_edge``: its free edge.
    """

    rest: np.ndarray
    palmar: np.ndarray
    crease: np.ndarray
    knuckle: np.ndarray
    nail: np.ndarray
    nail_edge: np.ndarray


def skin_maps(true_model) -> SkinMaps:
    """The maps of a :class:`phrit.world.true_hand.TrueHandModel`'s rest template."""
    import trimesh

    t = true_model.template
    rest = np.asarray(true_model.rest_vertices)
    w = np.asarray(true_model.weights)
    kp = t.keypoints
    normals = trimesh.Trimesh(rest, true_model.faces, process=False).vertex_normals
    dorsal_dirs = t.part_rotations[:, :, 1]  # (P, 3): +Y of each part's frame is dorsal
    dorsal = w @ dorsal_dirs
    dorsal /= np.maximum(np.linalg.norm(dorsal, axis=1, keepdims=True), 1e-12)
    side = (normals * dorsal).sum(1)  # +1 dorsal, -1 palmar
    palmar = _smoothstep(-side, -0.15, 0.45)

    relief = np.linalg.norm(true_model.skin_relief(rest, kp), axis=1)
    depth = max(float(true_model.tissue.relief_depth), 1e-9)
    crease = np.clip(relief / depth, 0.0, 1.0)

    knuckle = np.zeros(len(rest))
    nail = np.zeros(len(rest))
    edge = np.zeros(len(rest))
    for part in range(1, NUM_PARTS):
        bone = PART_BONE[part]
        s, e = kp[BONE_START[bone - 1]], kp[BONE_END[bone - 1]]
        length = np.linalg.norm(e - s)
        d = (e - s) / length
        axial = (rest - s) @ d
        local = w[:, part] + w[:, MANO_PARENTS[part]]
        band = np.exp(-((axial / 0.004) ** 2)) * _smoothstep(side, 0.2, 0.7) * np.clip(local, 0, 1)
        knuckle = np.maximum(knuckle, band)
        if part in DISTAL_PARTS:
            du = dorsal_dirs[part] - (dorsal_dirs[part] @ d) * d
            du /= np.linalg.norm(du)
            along = axial / length
            plate = (
                _smoothstep(along, 0.33, 0.42)
                * _smoothstep((normals @ du), 0.55, 0.72)
                * _smoothstep(w[:, part], 0.4, 0.7)
            )
            nail = np.maximum(nail, plate)
            edge = np.maximum(edge, plate * _smoothstep(along, 0.86, 0.93))
    return SkinMaps(rest, palmar, crease, knuckle, nail, edge)


@dataclass(frozen=True)
class SkinTone:
    """One identity's colouring: melanin in [0, 1], base sRGB (3,), and the seeds of its
    low-frequency variation (waves (6, 3) in rad/m, phases (6,), amplitudes (6, 2))."""

    melanin: float
    base: np.ndarray
    waves: np.ndarray
    phases: np.ndarray
    amplitudes: np.ndarray
    nail_tint: float


def tone_at(melanin: float) -> np.ndarray:
    """(3,) sRGB of the ramp at ``melanin`` in [0, 1]."""
    ms = np.array([k for k, _ in TONE_RAMP])
    cs = np.array([c for _, c in TONE_RAMP])
    return np.array([np.interp(melanin, ms, cs[:, i]) for i in range(3)])


def sample_skin_tone(rng: np.random.Generator) -> SkinTone:
    m = float(rng.uniform(0.0, 1.0))
    base = tone_at(m) * np.array([1.0 + rng.normal(0, 0.03), 1.0, 1.0 + rng.normal(0, 0.04)])
    base *= 1.0 + rng.normal(0, 0.04)  # overall lightness
    dirs = rng.normal(size=(6, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    k = 2 * np.pi / rng.uniform(0.025, 0.10, size=6)
    amps = np.stack([rng.uniform(0, 0.06, 6), rng.uniform(0, 0.04, 6)], 1) / np.sqrt(3)
    return SkinTone(
        m,
        np.clip(base, 0, 1),
        dirs * k[:, None],
        rng.uniform(0, 2 * np.pi, 6),
        amps,
        float(rng.uniform(0.3, 0.8)),
    )


def skin_colors(maps: SkinMaps, tone: SkinTone, rng: np.random.Generator) -> np.ndarray:
    """(Vf, 3) sRGB albedo of one identity (module docstring); ``rng`` draws the speckle."""
    m = tone.melanin
    col = np.broadcast_to(tone.base, maps.rest.shape).copy()
    palm = np.clip(0.5 * (tone.base + PALM_COLOR) + 0.15 * (PALM_COLOR - tone.base), 0, 1)
    col += (0.2 + 0.45 * m) * maps.palmar[:, None] * (palm - col)
    phase = maps.rest @ tone.waves.T + tone.phases  # (Vf, 6)
    bright = (np.sin(phase) * tone.amplitudes[:, 0]).sum(1)
    red = (np.cos(phase) * tone.amplitudes[:, 1]).sum(1)
    col *= (1.0 + bright + rng.normal(0, 0.015, len(col)))[:, None]
    col[:, 0] *= 1.0 + red
    col[:, 2] *= 1.0 - 0.5 * red
    col *= (1.0 - 0.35 * maps.crease)[:, None] * np.array([1.0, 0.93, 0.93]) ** maps.crease[:, None]
    col *= (1.0 - (0.08 + 0.12 * m) * maps.knuckle)[:, None]
    nail = tone.nail_tint * NAIL_COLOR + (1 - tone.nail_tint) * np.clip(tone.base * 1.25, 0, 1)
    col += maps.nail[:, None] * (nail - col)
    col += (0.8 * maps.nail_edge)[:, None] * (NAIL_EDGE_COLOR - col)
    return np.clip(col, 0.0, 1.0)


def kelvin_to_rgb(kelvin: float) -> np.ndarray:
    """(3,) sRGB colour of a black body at ``kelvin`` (1,000-40,000 K), max channel 1
    (Tanner Helland's fit)."""
    t = float(np.clip(kelvin, 1000.0, 40000.0)) / 100.0
    r = 255.0 if t <= 66 else 329.698727446 * (t - 60) ** -0.1332047592
    g = (
        99.4708025861 * np.log(t) - 161.1195681661
        if t <= 66
        else (288.1221695283 * (t - 60) ** -0.0755148492)
    )
    b = 255.0 if t >= 66 else (0.0 if t <= 19 else 138.5177312231 * np.log(t - 10) - 305.0447927307)
    rgb = np.clip(np.array([r, g, b]), 0, 255) / 255.0
    return rgb / rgb.max()


def _linear(rgb: np.ndarray) -> np.ndarray:
    return np.asarray(rgb) ** 2.2


def sample_lighting(rng: np.random.Generator) -> Lighting:
    """1-3 lights plus ambient, random colour temperatures and specularity (module docstring)."""
    n = int(rng.integers(1, 4))
    total = rng.uniform(0.7, 1.4)
    share = rng.dirichlet(np.full(n, 2.0)) * total
    lights = []
    for i in range(n):
        d = np.array([rng.normal(0, 0.8), rng.normal(-0.3, 0.8), -rng.uniform(0.3, 1.5)])
        if i > 0 and rng.random() < 0.2:  # a rim light from behind the hand
            d[2] = rng.uniform(0.3, 1.0)
        col = _linear(kelvin_to_rgb(rng.uniform(2700, 7500))) * share[i]
        lights.append(Light(tuple(d / np.linalg.norm(d)), tuple(col)))
    ambient = _linear(kelvin_to_rgb(rng.uniform(3000, 9000))) * rng.uniform(0.08, 0.4)
    return Lighting(
        ambient=tuple(ambient),
        lights=tuple(lights),
        specular=float(rng.uniform(0.02, 0.3)),
        shininess=float(rng.uniform(6.0, 40.0)),
        wrap=float(rng.uniform(0.1, 0.5)),
    )


def forearm_mesh(
    hand_vertices: np.ndarray,
    keypoints: np.ndarray,
    length: float = 0.3,
    segments: int = 24,
    rings: int = 12,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A forearm continuing the wrist of a posed hand.

    Args:
        hand_vertices: (Vf, 3) the posed hand; keypoints: (21, 3) its skeleton.

    Returns:
        vertices (rings * segments, 3), faces (F, 3) (outward), and each vertex's distance
        (rings * segments,) from the wrist along the arm, metres.
    """
    wrist, middle = keypoints[0], keypoints[9]
    axis = wrist - middle
    axis /= np.linalg.norm(axis)
    rel = hand_vertices - wrist
    along = rel @ axis
    ring = rel[np.abs(along) < 0.006] - np.outer(along[np.abs(along) < 0.006], axis)
    if len(ring) < 8:  # no cross-section at the wrist: a generic one
        ring = rel - np.outer(along, axis)
    cov = ring.T @ ring / len(ring)
    evals, evecs = np.linalg.eigh(cov - np.outer(axis, axis) * (axis @ cov @ axis))
    a, b = evecs[:, 2], evecs[:, 1]
    ra = np.sqrt(2 * max(evals[2], 1e-8)) * 0.97  # a uniform ring's radius is sqrt(2 var)
    rb = np.sqrt(2 * max(evals[1], 1e-8)) * 0.97
    start = -0.012  # begins inside the hand, so the wrist's cut is hidden
    ds = start + (length - start) * np.linspace(0, 1, rings) ** 1.5
    grow = 1.0 + 0.35 * np.clip(ds / 0.2, 0, 1)
    theta = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    verts = (
        wrist
        + ds[:, None, None] * axis
        + (grow[:, None] * ra * np.cos(theta))[..., None] * a
        + (grow[:, None] * rb * np.sin(theta))[..., None] * b
    ).reshape(-1, 3)
    faces = []
    for r in range(rings - 1):
        for s in range(segments):
            i0, i1 = r * segments + s, r * segments + (s + 1) % segments
            j0, j1 = i0 + segments, i1 + segments
            faces += [(i0, j0, i1), (i1, j0, j1)]
    faces = np.array(faces, dtype=np.int64)
    # orient outwards
    tri = verts[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    centre_axis = wrist + np.outer(((tri.mean(1) - wrist) @ axis), axis)
    if ((tri.mean(1) - centre_axis) * n).sum() < 0:
        faces = faces[:, ::-1].copy()
    return verts, faces, np.repeat(ds, segments)
