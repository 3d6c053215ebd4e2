"""The stress corpus of ``phrit-fit``: hands the model was not trained on, as a user brings them.

The world's own test scans share the training data's sampler (poses, sizes, orientations,
scanner), so they cannot show how the scan-only fit fails on other hands. This corpus is made
by the world's true-hand model and by mesh operations -- nothing downloaded -- along the axes
of issue 34:

* **identities outside the training ranges** (:data:`IDENTITIES`): a small hand with thin
  fingers (scale 0.80), a large one with thick fingers (1.25), thin and thick fingers at scale
  1, a long palm. Every other identity factor is a subject drawn from the world's own ranges;
  the world's ranges are scale 0.88-1.12 and girth 0.85-1.18;
* **poses** (:data:`POSES`): the open rest pose (every joint at 0), spread fingers, a fist, a
  pinch, a natural pose from the world's sampler; the fist and the pinch go through the
  world's collision resolver, so digits do not pass through each other;
* **every global orientation**: a uniform random rotation per case;
* **the mesh** (:func:`remesh`): the closed true surface (18,514 vertices) remeshed by
  marching cubes of its signed distance at the voxel size that gives
  :data:`REMESH_VERTICES` vertices -- another topology, 1k-3k vertices, a closed mesh, as an
  artist's mesh is -- or scanned by the world's scanner (5 cameras, 0.3 mm noise; a partial
  scan, a point cloud with normals);
* **a forearm** (:func:`with_forearm`) of 5-15 cm or none: an elliptic cylinder reaching that
  far below the wrist keypoint along the wrist's axis, its cross-section the wrist's (the
  principal extents of the true surface's band 0-10 mm above the wrist keypoint), smoothly
  united with the hand (4 mm blend);
* **sides and corner orders**: a right hand as built; a left hand (the mirror x -> -x) with
  faces left in the order the mirror gives (inward winding) or reversed;
* **units**: the file in metres, centimetres or millimetres.

Each case's truth is the true hand without the forearm, right-handed and in metres (the
fitting frame of :mod:`phrit.fitting.scan`, where a left case is mirrored back): its mesh and
its 21 keypoints, and its five fingertip surface points (the vertex of each distal part
furthest along its bone: how the MANO-format model defines its tip vertices,
:func:`phrit.world.model_learning.tip_vertex_ids`, the tips of the registration keypoints PHRIT
trains on; the world's own tip keypoints, WebXR's tip joints, lie 6-13 mm short of them,
inside the finger). :func:`build_corpus` writes ``<out>/<case>/input.ply`` and
``<out>/<case>/truth.npz`` and a ``corpus.json`` manifest listing every case's settings;
:mod:`phrit.benchmarks.stress_fit` fits them with ``phrit-fit`` and scores them.

Cases cycle through the axes with co-prime periods, so a corpus of ``n`` cases mixes them
(every identity with several poses, each pose closed and partial, ...) rather than varying one
at a time; orientations, forearm lengths and the natural poses come from the corpus seed.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from phrit.conventions import FINGER_BONES, NUM_PARTS, PART_FINGER, PART_LEVEL
from phrit.geometry.closest import closest_points_on_mesh
from phrit.geometry.winding import winding_number
from phrit.util.atomic import savez, write_json

MM = 1e-3
DEG = np.pi / 180.0

#: Out-of-range identities: overrides of one subject drawn from the world's ranges.
IDENTITIES: dict[str, dict] = {
    "small_thin": {"scale": 0.80, "girth": 0.80},
    "large_thick": {"scale": 1.25, "girth": 1.25},
    "thin_fingers": {"scale": 1.0, "girth": 0.72},
    "thick_fingers": {"scale": 1.0, "girth": 1.32},
    "long_palm": {"scale": 1.05, "palm_length": 1.2},
}
#: The poses of the corpus (see :func:`local_pose`).
POSES = ("rest", "spread", "fist", "pinch", "natural")
#: What the input is: a closed remeshed surface, or a partial scan (point cloud with normals).
SURFACES = ("closed", "partial")
#: The file's side and face corner order: right; left with the mirror's (inward) order; left
#: with the faces reversed (outward).
SIDES = ("right", "left_mirrored", "left_reversed")
UNITS = {"m": 1.0, "cm": 100.0, "mm": 1000.0}
#: The vertex count a remeshed case aims at (marching cubes' voxel chosen for it).
REMESH_VERTICES = (1000, 3000)
#: Forearm lengths (metres) drawn for the cases that have one.
FOREARM_M = (0.05, 0.15)


@dataclass(frozen=True)
class StressCase:
    """One case: its name and the settings that made it (all recorded in ``corpus.json``)."""

    name: str
    identity: str
    pose: str
    surface: str
    side: str
    units: str
    forearm_m: float
    rotation: tuple[float, float, float]  # axis-angle of the global orientation


def case_list(n: int, seed: int = 0) -> list[StressCase]:
    """``n`` cases cycling through the axes (module docstring), seeded."""
    rng = np.random.default_rng([seed, 34])
    ids, units = list(IDENTITIES), list(UNITS)
    out = []
    for i in range(n):
        forearm = float(rng.uniform(*FOREARM_M)) if i % 4 in (1, 2) else 0.0
        rot = Rotation.random(random_state=rng).as_rotvec()
        case = StressCase(
            name="",
            identity=ids[i % len(ids)],
            pose=POSES[(i + i // len(ids)) % len(POSES)],
            surface=SURFACES[(i // 2) % len(SURFACES)],
            side=SIDES[i % len(SIDES)],
            units=units[(i // 3) % len(units)],
            forearm_m=forearm,
            rotation=tuple(float(x) for x in rot),
        )
        out.append(replace(case, name=f"{i:02d}_{case.identity}_{case.pose}_{case.surface}"))
    return out


def local_pose(name: str, rng: np.random.Generator, resolve=None) -> np.ndarray:
    """(16, 2) (flexion, abduction) radians of a named pose (:data:`POSES`); ``resolve`` (the
    world's collision resolver, (n, 16, 2) -> (n, 16, 2)) for the fist and the pinch."""
    from phrit.world.poses import SPREAD_DEG, sample_local_poses

    lp = np.zeros((NUM_PARTS, 2))
    finger, level = PART_FINGER, PART_LEVEL
    fingers = (finger >= 1) & (level >= 0)
    thumb = finger == 0
    if name == "rest":
        return lp
    if name == "spread":
        for p in np.flatnonzero(fingers & (level == 0)):
            lp[p, 1] = 2.2 * SPREAD_DEG[finger[p] - 1] * DEG
        lp[np.flatnonzero(thumb & (level == 0)), 1] = 35 * DEG
        return lp
    if name == "fist":
        flex = {0: 80.0, 1: 95.0, 2: 65.0}
        thumb_flex = {0: 35.0, 1: 45.0, 2: 55.0}
        abd = 10.0
    elif name == "pinch":
        flex = {0: 35.0, 1: 55.0, 2: 35.0}
        thumb_flex = {0: 25.0, 1: 20.0, 2: 25.0}
        abd = 30.0
    elif name == "natural":
        return sample_local_poses(1, rng, resolve=resolve)[0]
    else:
        raise ValueError(f"pose {name!r}: not one of {', '.join(POSES)}")
    for p in np.flatnonzero(fingers):
        scale = 1.0 if name == "fist" or finger[p] == 1 else 0.35  # pinch: the others relaxed
        lp[p, 0] = scale * flex[level[p]] * DEG
    for p in np.flatnonzero(thumb):
        lp[p, 0] = thumb_flex[level[p]] * DEG
        if level[p] == 0:
            lp[p, 1] = abd * DEG
    return lp if resolve is None else resolve(lp[None])[0]


def signed_distance(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(M,) signed distance (metres, negative inside) of ``points`` (M, 3) to a closed mesh."""
    d = closest_points_on_mesh(points, vertices, faces)[0]
    return np.where(winding_number(vertices, faces, points) > 0.5, -d, d)


def _forearm_sdf(points: np.ndarray, wrist: np.ndarray, axis: np.ndarray, radii, frame, length):
    """Signed distance (approximate outside the ellipse's scale) of an elliptic cylinder from
    ``wrist`` back along ``-axis`` for ``length`` metres, flat-capped at its far end."""
    rel = points - wrist
    along = -(rel @ axis)
    u, w = rel @ frame[0], rel @ frame[1]
    r = min(radii)
    radial = (np.sqrt((u / radii[0]) ** 2 + (w / radii[1]) ** 2) - 1.0) * r
    far_cap = along - length
    near = -along - 0.03  # open 3 cm into the palm, where the hand's own surface takes over
    return np.maximum.reduce([radial, far_cap, near])


def _smooth_min(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b * (1 - h) + a * h - k * h * (1 - h)


def wrist_section(vertices: np.ndarray, keypoints: np.ndarray):
    """The forearm's axis (unit, wrist -> middle MCP), its cross-section's two principal
    directions (2, 3), semi-axes (metres) and centre (on the wrist keypoint's plane normal to
    the axis): the true surface's band 0-10 mm above the wrist keypoint."""
    axis = keypoints[9] - keypoints[0]
    axis = axis / np.linalg.norm(axis)
    h = (vertices - keypoints[0]) @ axis
    band = vertices[(h > 0) & (h < 10 * MM)]
    rel = band - keypoints[0]
    rel = rel - np.outer(rel @ axis, axis)
    c = rel.mean(0)
    _, s, vt = np.linalg.svd(rel - c, full_matrices=False)
    frame = vt[:2]
    ext = [np.percentile(np.abs((rel - c) @ d), 98) for d in frame]
    return axis, frame, np.asarray(ext), keypoints[0] + c - (c @ axis) * axis  # on the wrist plane


def remesh(
    sdf,
    lo: np.ndarray,
    hi: np.ndarray,
    target: tuple[int, int] = REMESH_VERTICES,
) -> tuple[np.ndarray, np.ndarray]:
    """A closed mesh of the zero level of ``sdf`` ((M, 3) -> (M,)) in the box ``lo``-``hi`` by
    marching cubes, the voxel size chosen (twice at most) so the vertex count lands in
    ``target``; outward faces."""
    from skimage.measure import marching_cubes

    area = None
    voxel = 4 * MM
    for _ in range(3):
        pad = 2 * voxel
        axes = [np.arange(a - pad, b + pad + voxel, voxel) for a, b in zip(lo, hi, strict=True)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1)
        values = sdf(grid.reshape(-1, 3)).reshape(grid.shape[:3])
        verts, faces, _, _ = marching_cubes(values, 0.0, spacing=(voxel,) * 3)
        verts = verts + np.array([a[0] for a in axes])
        if target[0] <= len(verts) <= target[1]:
            break
        tri = verts[faces]
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        # marching cubes gives about area / (0.55 voxel^2) vertices on smooth surfaces
        voxel = float(np.sqrt(area.sum() / (0.55 * np.mean(target))))
    return verts, faces.astype(np.int64)  # skimage winds them outward of a negative inside


def with_forearm(vertices: np.ndarray, faces: np.ndarray, keypoints: np.ndarray, length: float):
    """(sdf function, box lo, box hi) of the true hand united with a forearm of ``length``
    metres (0: the hand alone)."""
    axis, frame, radii, centre = wrist_section(vertices, keypoints)

    def sdf(points):
        d = signed_distance(vertices, faces, points)
        if length <= 0:
            return d
        return _smooth_min(d, _forearm_sdf(points, centre, axis, radii, frame, length), 4 * MM)

    lo, hi = vertices.min(0), vertices.max(0)
    if length > 0:
        ends = [
            centre - axis * length + s * r * d
            for d, r in zip(frame, radii, strict=True)
            for s in (-1, 1)
        ]
        lo, hi = np.minimum(lo, np.min(ends, 0)), np.maximum(hi, np.max(ends, 0))
    return sdf, lo, hi


def _world_models(world_root: Path):
    from omegaconf import OmegaConf

    from phrit.world.generate import pose_resolver, world_hand_models

    cfg = OmegaConf.create(json.loads((world_root / "world.json").read_text())["config"])
    _, true_model, _ = world_hand_models(cfg)
    return cfg, true_model, pose_resolver(cfg, true_model)


def make_case(case: StressCase, cfg, true_model, resolve, seed: int = 0) -> dict:
    """One case's arrays: ``input`` (vertices, faces or None, normals or None) in the file's
    frame and units, and the truth (``truth_vertices``, ``truth_faces``, ``truth_keypoints``:
    right-handed metres, the fitting frame)."""
    from phrit.world.generate import identity_ranges, scanner_config
    from phrit.world.scanner import scan_surface
    from phrit.world.true_hand import sample_identities

    index = int(case.name.split("_")[0])
    rng = np.random.default_rng([seed, 34, index])
    ident = sample_identities(1, rng, identity_ranges(cfg))[0]
    over = IDENTITIES[case.identity]
    palm_length = float(over.get("palm_length", 1.0))
    bone_scale = ident.bone_scale.copy()
    bone_scale[FINGER_BONES.reshape(-1) - 1] /= palm_length  # the fingers keep their length
    ident = replace(
        ident,
        scale=over.get("scale", ident.scale),
        girth=np.full(5, over["girth"]) if "girth" in over else ident.girth,
        palm_length=palm_length,
        bone_scale=bone_scale,
    )
    v_rest, k_rest = true_model.shape(ident)
    lp = local_pose(case.pose, rng, resolve)
    v, k, _ = true_model.pose(
        v_rest, k_rest, lp, np.asarray(case.rotation), np.zeros(3), ident.compliance
    )
    f = true_model.faces
    from phrit.world.model_learning import tip_vertex_ids

    tips = tip_vertex_ids(v, true_model.weights, k)  # the MANO-format model's tip definition
    out = {
        "truth_vertices": v,
        "truth_faces": f,
        "truth_keypoints": k,
        "truth_tip_surface": v[tips],
    }
    if case.surface == "closed":
        sdf, lo, hi = with_forearm(v, f, k, case.forearm_m)
        pv, pf = remesh(sdf, lo, hi)
        pn = None
    else:
        if case.forearm_m > 0:  # scan the hand with its forearm, not cropped at the wrist
            sdf, lo, hi = with_forearm(v, f, k, case.forearm_m)
            mv, mf = remesh(sdf, lo, hi, target=(15000, 40000))
            scanner = replace(scanner_config(cfg["scans"]), crop_mm=None)
        else:
            mv, mf = v, f
            scanner = scanner_config(cfg["scans"])
        scan = scan_surface(mv, mf, k, rng, scanner)
        pv, pf, pn = scan.points, None, scan.normals
    if case.side != "right":
        pv = pv * np.array([-1.0, 1.0, 1.0])
        if pn is not None:
            pn = pn * np.array([-1.0, 1.0, 1.0])
        if pf is not None and case.side == "left_reversed":
            pf = pf[:, [0, 2, 1]]
    out["input"] = (pv * UNITS[case.units], pf, pn)
    return out


def build_corpus(world_root: Path, out: Path, n: int = 20, seed: int = 0) -> list[StressCase]:
    """Write ``n`` cases (module docstring) into ``out``; a case already written is kept."""
    from phrit.formats.ply import write_ply

    world_root, out = Path(world_root), Path(out)
    cfg, true_model, resolve = _world_models(world_root)
    cases = case_list(n, seed)
    for case in cases:
        folder = out / case.name
        if (folder / "truth.npz").is_file():
            continue
        folder.mkdir(parents=True, exist_ok=True)
        arrays = make_case(case, cfg, true_model, resolve, seed)
        pv, pf, pn = arrays.pop("input")
        write_ply(folder / "input.ply", pv, pf, normals=pn)
        savez(folder / "truth.npz", **arrays)
    write_json(
        out / "corpus.json",
        {"world": str(world_root), "seed": seed, "cases": [asdict(c) for c in cases]},
        indent=2,
    )
    return cases


__all__ = [
    "IDENTITIES",
    "POSES",
    "SIDES",
    "SURFACES",
    "UNITS",
    "StressCase",
    "build_corpus",
    "case_list",
    "local_pose",
    "make_case",
    "remesh",
    "signed_distance",
    "with_forearm",
]
