"""Image sets of the open hand world: FreiHAND- and DeepHandMesh-layout photographs of the true
hands, written by ``make data`` (``world.images``; :func:`write_image_sets`).

Rendering: :mod:`phrit.imaging` (skin albedo per identity, forearm, 1-3 lights, backgrounds,
occluders, camera effects, JPEG). Every image is drawn from its own seed
(``world.seed``, set, split, sample, version), so an image does not change when a count does.

**The true hands photographed** are the world's hands at a coarser Loop refinement than its
scans' (``world.freihand.refine_iterations``, ``images.dhm.refine_iterations``: 1 by default,
4,630 vertices, against the world's 2, 18,514; ``world=full``: 2): the same identities, poses,
soft tissue and keypoints (which do not depend on the refinement). Choice: at the default
128-pixel crops a hand of ~18 cm spans ~70-110 pixels, 1.6-2.6 mm a pixel, so the finer mesh's
sub-millimetre detail (the 1.2 mm wide skin grooves) cannot show; the coarser hand renders
2.4x and poses 4x faster (CPU time; the grooves and crease colours are sampled more coarsely).
The world's scans, registrations and everything else keep ``world.refine_iterations``.

**FreiHAND layout** (``freihand/``, read by :func:`phrit.formats.freihand.read_freihand`
unchanged): the world's FreiHAND samples (``world.freihand``: true hands posed in the camera
frame, with MANO-format registrations) rendered as ``images.freihand.image_size``² crops.
``world.freihand.left_share`` of them (every other one by default) are left hands: the
posed right hand and its registration mirrored x -> -x in the camera frame
(:func:`phrit.world.generate.mirror_sample`; the MANO pose in the left convention of
:class:`phrit.mano.ManoLayer`), rendered with reversed faces; real FreiHAND has right hands
only, so ``{split}_is_left.json`` beside the standard files says which (the reader reads the
standard files unchanged; without the extra file every hand is right).
Each sample gets its own intrinsics, as in FreiHAND, chosen so that the hand's projected
bounding box fills ``images.freihand.fill`` of the crop with a random offset of up to
``images.freihand.shift`` of it: the annotation files are written again with these K (xyz,
verts and mano unchanged). Training samples come in FreiHAND's versions
(``images.freihand.versions``; image ``i + N k`` is version k of sample i), which here differ
in the scene, not just in the post-processing: ``gs`` a green screen, ``hom`` a plain or
cluttered backdrop, ``sample`` a photograph with occluders, ``auto`` a photograph or clutter
with occluders and strong camera effects; lights are drawn per image, the skin once per
identity. ``training/mask/%08d.jpg``: the ``gs`` image's hand mask (the hand, not the
forearm; 255 = hand). The evaluation split has one version: photographs, clutter or plain
backdrops, with occluders.

**DHM layout** (``dhm/``, :mod:`phrit.formats.dhm`): one identity (drawn from
``world.identity``'s ranges with a stream of its own), ``images.dhm.train_poses`` +
``test_poses`` key poses, each a sequence ``NN_pose`` of ``frames_per_pose`` frames (the key
pose, then small jitters of it): the split is by pose. ``images.dhm.cameras`` fixed cameras on
a dome (Fibonacci points over the upper 80 % of a sphere of radius ``distance`` around the
hand, looking at it), one studio lighting fixed in the world and a dark backdrop, as in a
capture dome. Per frame: ``annotations/keypoints/subject_1/keypointsFFFF.pts`` (the 21 right
keypoints, world frame, mm), ``annotations/3D_scans_decimated/subject_1/FFFFFF.ply`` (every
``scan_stride``-th vertex of the true surface: the "3D reconstruction"), and per camera
``images/subject_1/{train,test}/NN_pose/camCAM/imageFFFF.jpg`` with its depth map
``depthmaps/...`` (:func:`phrit.formats.dhm.write_dhm_depth`). ``annotations/KRT_512`` holds
the cameras; its K is in pixels of the images written (``width`` x ``height``), not of
DeepHandMesh's 512-pixel images. DHM's hand model files are not written (the image heads do
not read them).
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np
from omegaconf import DictConfig

from phrit.conventions import NUM_KEYPOINTS
from phrit.formats.dhm import (
    DHM_PTS_TO_OPENPOSE,
    DHMCameras,
    dhm_depth_path,
    dhm_image_path,
    dhm_keypoints_path,
    dhm_krt_path,
    dhm_scan_path,
    write_dhm_depth,
    write_dhm_keypoints,
    write_dhm_scan,
    write_krt,
)
from phrit.formats.freihand import freihand_image_path, write_freihand, write_jpeg
from phrit.imaging.appearance import (
    SkinMaps,
    kelvin_to_rgb,
    sample_skin_tone,
    skin_colors,
    skin_maps,
)
from phrit.imaging.backgrounds import Backgrounds
from phrit.imaging.renderer import Camera, Light, Lighting, make_renderer
from phrit.imaging.scene import ImageStyle, render_hand_image
from phrit.util.config_dir import config_dir
from phrit.world.generate import image_hand_model, pose_resolver
from phrit.world.progress import Progress

log = logging.getLogger(__name__)

__all__ = [
    "DHM_SUBJECT",
    "FREIHAND_STYLES",
    "crop_intrinsics",
    "dome_cameras",
    "write_dhm_images",
    "write_freihand_images",
    "write_image_contact_sheet",
    "write_image_sets",
]

DHM_SUBJECT = 1
_SET_IDS = {"freihand": 1, "dhm": 2}
_SPLIT_IDS = {"training": 0, "evaluation": 1, "train": 0, "test": 1}


def _rng(seed: int, *keys: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), *map(int, keys)])


#: Scene of each FreiHAND version: (background kinds to draw from, occluder probability,
#: camera-effect strength).
FREIHAND_STYLES = {
    "gs": (("green_screen",), 0.0, 0.3),
    "hom": (("plain", "clutter"), 0.15, 0.6),
    "sample": (("photo",), 0.3, 0.8),
    "auto": (("photo", "clutter"), 0.35, 1.0),
    "evaluation": (("photo", "clutter", "plain"), 0.25, 0.7),
}


def crop_intrinsics(points: np.ndarray, size: int, fill: float, shift: np.ndarray) -> np.ndarray:
    """(3, 3) K that frames camera-frame (N, 3) ``points`` in a ``size``² crop: their
    bounding box's longer side spans ``fill`` of it, its centre offset by ``shift`` (2,)
    times the crop from the crop's centre."""
    uv = points[:, :2] / points[:, 2:3]
    lo, hi = uv.min(0), uv.max(0)
    f = fill * size / max(float((hi - lo).max()), 1e-9)
    c = (size - 1) / 2 + shift * size - f * (lo + hi) / 2
    return np.array([[f, 0.0, c[0]], [0.0, f, c[1]], [0.0, 0.0, 1.0]])


class _Painter:
    """Renderer, backgrounds and skin maps shared by the sets of one build; renders the jobs
    in this process or, with ``workers`` > 1, in as many spawned processes (each with its own
    EGL context: a forked one would inherit llvmpipe's threads and hang).

    ``models``: the true-hand models whose topologies the jobs use, by name (a job's
    ``topology``)."""

    def __init__(self, models: dict, cfg: DictConfig):
        self.renderer = make_renderer(str(cfg.renderer), int(cfg.samples))
        self.samples = int(cfg.samples)
        self.backgrounds = Backgrounds()
        self.models = dict(models)
        self._maps: dict[str, SkinMaps] = {}
        self.faces = {name: m.faces for name, m in self.models.items()}
        self.seed = int(cfg.seed)
        self.workers = int(cfg.get("workers", 1))
        self._tones: dict = {}
        self._pool = None

    def colors(self, key: tuple[int, ...], topology: str) -> np.ndarray:
        """(Vf, 3) albedo of identity ``key`` on ``topology``, drawn once from its own seed
        (the same tone and variation on every topology; the speckle is per vertex)."""
        if (key, topology) not in self._tones:
            if topology not in self._maps:
                self._maps[topology] = skin_maps(self.models[topology])
            rng = _rng(self.seed, 7, *key)
            tone = sample_skin_tone(rng)
            self._tones[key, topology] = skin_colors(self._maps[topology], tone, rng)
        return self._tones[key, topology]

    def run(self, jobs, count: int, what: str) -> None:
        """Render and write the ``count`` jobs of the iterable ``jobs`` (:func:`_render_job`):
        here, or in the worker processes when there are workers and at least
        :data:`MIN_PARALLEL_IMAGES` jobs (starting a worker costs seconds). Logs the progress
        of rendering ``what`` (e.g. "the FreiHAND training images") every ~10 s."""
        progress = Progress(log, f"rendering {what}", count, "images")
        if self.workers <= 1 or count < MIN_PARALLEL_IMAGES:
            _WORKER.update(renderer=self.renderer, backgrounds=self.backgrounds, faces=self.faces)
            for job in jobs:
                _render_job(job)
                progress.advance()
            return
        from concurrent.futures import FIRST_COMPLETED, wait

        pool, pending = self._workers(), set()
        for job in jobs:
            pending.add(pool.submit(_render_job, job))
            if len(pending) >= 4 * self.workers:  # bounded: a job holds a posed hand
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for d in done:
                    d.result()
                progress.advance(len(done))
        done = wait(pending).done
        for d in done:
            d.result()
        progress.advance(len(done))

    def _workers(self):
        if self._pool is None:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            self._pool = ProcessPoolExecutor(
                self.workers,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_init_worker,
                initargs=(self.renderer.name, self.samples, self.faces),
            )
        return self._pool

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None


#: Fewer images than this are rendered in the building process whatever ``images.workers``.
MIN_PARALLEL_IMAGES = 256

_WORKER: dict = {}


def _init_worker(renderer: str, samples: int, faces: dict) -> None:
    _WORKER.update(
        renderer=make_renderer(renderer, samples), backgrounds=Backgrounds(), faces=faces
    )


def _render_job(job: dict) -> None:
    """Render one image and write it (and its mask / depth map).

    ``job``: vertices (Vf, 3), keypoints (21, 3), colors (Vf, 3), topology (the name of the
    faces), camera, seed (ints), kinds (background kinds to draw from), occluders, effects,
    jpeg_quality, image (path), optional left (a mirrored hand: the faces reversed), mask /
    depth (paths), lighting (camera frame; drawn when absent), backdrop (a grey level: a dark
    studio backdrop instead of ``kinds``).
    """
    w = _WORKER
    rng = np.random.default_rng(list(job["seed"]))
    kinds = job["kinds"]
    style = ImageStyle(
        str(kinds[int(rng.integers(len(kinds)))]),
        job["occluders"],
        job["effects"],
        jpeg_quality=tuple(job["jpeg_quality"]),
    )
    cam = job["camera"]
    bg = None
    if job.get("backdrop") is not None:
        bg = np.full((cam.height, cam.width, 3), job["backdrop"])
        bg = bg + rng.normal(0, 0.01, bg.shape)
    faces = w["faces"][job["topology"]]
    img = render_hand_image(
        w["renderer"],
        w["backgrounds"],
        job["vertices"],
        faces[:, ::-1] if job.get("left") else faces,
        job["colors"],
        job["keypoints"],
        cam,
        style,
        rng,
        lighting=job.get("lighting"),
        background=bg,
    )
    write_jpeg(job["image"], img.rgb, img.jpeg_quality)
    if job.get("mask") is not None:
        write_jpeg(job["mask"], np.repeat((img.mask * 255).astype(np.uint8)[..., None], 3, 2), 95)
    if job.get("depth") is not None:
        write_dhm_depth(job["depth"], img.depth)


def write_freihand_images(world, cfg: DictConfig, painter: _Painter, root: Path) -> dict:
    """Render the FreiHAND layout under ``root`` (module docstring). Returns its counts."""
    ic = cfg.images.freihand
    size = int(ic.image_size)
    versions = list(ic.versions)
    counts = {}
    for split, samples in world.freihand.items():
        if not samples:
            continue
        sid = _SPLIT_IDS[split]
        n = len(samples)
        names = versions if split == "training" else ["gs"]
        Ks = []
        for i, s in enumerate(samples):
            rng = _rng(painter.seed, _SET_IDS["freihand"], sid, i, 99)
            Ks.append(
                crop_intrinsics(
                    np.concatenate([s.vertices, s.keypoints]),
                    size,
                    float(rng.uniform(*ic.fill)),
                    rng.uniform(-1, 1, 2) * float(ic.shift),
                )
            )

        def jobs(split=split, samples=samples, sid=sid, n=n, names=names, Ks=Ks):
            for i, s in enumerate(samples):
                for k, version in enumerate(names):
                    kinds, occ, fx = FREIHAND_STYLES[version if split == "training" else split]
                    yield {
                        "vertices": s.vertices,
                        "keypoints": s.keypoints,
                        "colors": painter.colors((sid, s.subject), "freihand"),
                        "topology": "freihand",
                        "left": s.is_left,
                        "camera": Camera(Ks[i], size, size),
                        "seed": (painter.seed, _SET_IDS["freihand"], sid, i, k),
                        "kinds": kinds,
                        "occluders": occ,
                        "effects": fx,
                        "jpeg_quality": tuple(ic.jpeg_quality),
                        "image": freihand_image_path(root, split, i, n, version),
                        "mask": root / "training" / "mask" / f"{i:08d}.jpg"
                        if split == "training" and k == 0
                        else None,
                    }

        painter.run(jobs(), n * len(names), f"the FreiHAND {split} images")
        reg = [s.registration for s in samples]
        write_freihand(
            root,
            split,
            K=np.stack(Ks),
            xyz=np.stack([s.keypoints for s in samples]),
            verts=np.stack([r["v"] for r in reg]),
            mano=np.stack([np.concatenate([r["pose"], r["betas"], r["trans"]]) for r in reg]),
            scale=np.array([np.linalg.norm(s.keypoints[10] - s.keypoints[9]) for s in samples]),
            is_left=np.array([s.is_left for s in samples]),
        )
        counts[split] = {
            "samples": n,
            "images": n * len(names),
            "left": int(sum(s.is_left for s in samples)),
        }
    return counts


def dome_cameras(
    count: int, distance: float, width: int, height: int, focal: float, names: list[str]
) -> DHMCameras:
    """``count`` cameras at Fibonacci points of a sphere of radius ``distance`` between
    heights ``y = -0.95`` and ``+0.6`` (times ``distance``; -y is the dome's top), looking at
    the origin with image rows along +y; K has ``focal`` and the centre of the image."""
    i = np.arange(count) + 0.5
    y = -0.95 + 1.55 * i / count
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    r = np.sqrt(1 - y**2)
    centres = distance * np.stack([r * np.cos(phi), y, r * np.sin(phi)], 1)
    Rs, ts = [], []
    for c in centres:
        z = -c / np.linalg.norm(c)  # forward, towards the hand
        up = np.array([0.0, -1.0, 0.0]) if abs(z[1]) < 0.95 else np.array([0.0, 0.0, 1.0])
        x = np.cross(z, up)
        x /= np.linalg.norm(x)
        y_ = np.cross(z, x)
        R = np.stack([x, y_, z])
        Rs.append(R)
        ts.append(-R @ c)
    K = np.array([[focal, 0, (width - 1) / 2], [0, focal, (height - 1) / 2], [0, 0, 1.0]])
    return DHMCameras(
        list(names), np.repeat(K[None], count, 0), np.zeros((count, 5)), np.stack(Rs), np.stack(ts)
    )


def _identity_ranges(cfg):
    from phrit.world.true_hand import IdentityRanges

    return IdentityRanges(
        **{k: tuple(v) if not isinstance(v, float) else v for k, v in cfg.identity.items()}
    )


def write_dhm_images(world, cfg: DictConfig, painter: _Painter, root: Path) -> dict:
    """Render the DHM layout under ``root`` (module docstring). Returns its counts."""
    from phrit.world.poses import random_global_rotations, sample_local_poses
    from phrit.world.true_hand import sample_identities

    dc = cfg.images.dhm
    rng = _rng(painter.seed, _SET_IDS["dhm"], 0)
    identity = sample_identities(1, rng, _identity_ranges(cfg))[0]
    tm = painter.models["dhm"]
    rest_v, rest_k = tm.shape(identity)
    n_train, n_test = int(dc.train_poses), int(dc.test_poses)
    keys = sample_local_poses(n_train + n_test, rng, resolve=pose_resolver(cfg, tm))
    w, h = int(dc.width), int(dc.height)
    focal = 0.8 * min(w, h) * float(dc.distance) / 0.18  # a 18 cm hand spans 80 % of the frame
    names = [f"{400002 + 2 * c:06d}" for c in range(int(dc.cameras))]
    cams = dome_cameras(int(dc.cameras), float(dc.distance), w, h, focal, names)
    write_krt(dhm_krt_path(root), cams)
    # the studio: three lights fixed in the world, 5,500 K, a dark backdrop
    studio = [
        (np.array([0.3, -1.0, 0.2]), 0.55),
        (np.array([-0.8, -0.2, 0.6]), 0.35),
        (np.array([0.6, 0.3, -0.8]), 0.3),
    ]
    white = kelvin_to_rgb(5500.0) ** 2.2
    colors = painter.colors((_SET_IDS["dhm"], 1_000_000), "dhm")
    lightings = [
        Lighting(
            (0.12, 0.12, 0.12),
            tuple(
                Light(tuple(cams.R[c] @ (d / np.linalg.norm(d))), tuple(white * s))
                for d, s in studio
            ),
            specular=0.12,
            shininess=25.0,
            wrap=0.35,
        )
        for c in range(len(names))
    ]
    counts = {"train": 0, "test": 0}
    written = []  # frames

    def jobs():
        frame = 0
        for p, key in enumerate(keys):
            split = "train" if p < n_train else "test"
            seq = f"{p:02d}_pose"
            go = random_global_rotations(1, rng, True)[0]
            for j in range(int(dc.frames_per_pose)):
                lp = key if j == 0 else key + rng.normal(0, 0.05, key.shape) * (key != 0)
                v, k, _ = tm.pose(
                    rest_v, rest_k, lp, go + rng.normal(0, 0.05, 3) * (j > 0), np.zeros(3)
                )
                centre = v.mean(0)
                v, k = v - centre, k - centre
                pts = np.zeros((NUM_KEYPOINTS, 3))
                pts[DHM_PTS_TO_OPENPOSE] = k
                write_dhm_keypoints(dhm_keypoints_path(root, DHM_SUBJECT, frame), pts)
                write_dhm_scan(dhm_scan_path(root, DHM_SUBJECT, frame), v[:: int(dc.scan_stride)])
                for c, name in enumerate(names):
                    counts[split] += 1
                    yield {
                        "vertices": v,
                        "keypoints": k,
                        "colors": colors,
                        "topology": "dhm",
                        "camera": Camera(cams.K[c], w, h, cams.R[c], cams.t[c]),
                        "seed": (painter.seed, _SET_IDS["dhm"], 2, frame, c),
                        "kinds": ("plain",),
                        "occluders": 0.0,
                        "effects": float(dc.effects),
                        "jpeg_quality": tuple(dc.jpeg_quality),
                        "lighting": lightings[c],
                        "backdrop": 0.04,
                        "image": dhm_image_path(root, DHM_SUBJECT, split, seq, name, frame),
                        "depth": dhm_depth_path(root, DHM_SUBJECT, split, seq, name, frame),
                    }
                written.append(frame)
                frame += 1

    painter.run(jobs(), len(keys) * int(dc.frames_per_pose) * len(names), "the DHM images")
    return {"frames": len(written), "cameras": len(names), "images": counts}


def write_image_sets(world, cfg: DictConfig, out: Path) -> dict:
    """Write the image sets of ``cfg.images`` under ``out`` (``freihand/``, ``dhm/``).

    Returns counts and timings (seconds, and milliseconds per image) for ``world.json``.
    """
    ic = cfg.images
    t0 = time.time()
    options = {
        "renderer": ic.renderer,
        "samples": ic.samples,
        "seed": cfg.seed,
        "workers": ic.get("workers", 1),
    }
    models = {"freihand": world.image_model}
    if ic.dhm.enabled:
        models["dhm"] = image_hand_model(
            world.true_model, ic.dhm.get("refine_iterations", cfg.refine_iterations)
        )
    painter = _Painter(models, DictConfig(options))
    stats: dict = {
        "renderer": painter.renderer.name,
        "true_hand_vertices": {k: len(m.rest_vertices) for k, m in models.items()},
    }
    t1 = time.time()
    try:
        stats["freihand"] = write_freihand_images(world, cfg, painter, out / "freihand")
        t2 = time.time()
        stats["dhm"] = write_dhm_images(world, cfg, painter, out / "dhm") if ic.dhm.enabled else {}
    finally:
        painter.close()
    t3 = time.time()
    n_fh = sum(v["images"] for v in stats["freihand"].values())
    n_dhm = sum(stats["dhm"].get("images", {}).values())
    stats["seconds"] = {"setup": t1 - t0, "freihand": t2 - t1, "dhm": t3 - t2}
    stats["ms_per_image"] = {
        "freihand": 1000 * (t2 - t1) / max(n_fh, 1),
        "dhm": 1000 * (t3 - t2) / max(n_dhm, 1),
    }
    log.info(
        "image sets: %d FreiHAND and %d DHM images in %.0f s (%s renderer)",
        n_fh,
        n_dhm,
        t3 - t0,
        painter.renderer.name,
    )
    write_image_contact_sheet(out, out / "images_contact_sheet.png")
    return stats


def _tile(
    path: Path, size: int, points: np.ndarray | None = None, label: str | None = None
) -> np.ndarray:
    from PIL import Image, ImageDraw

    with Image.open(path) as im:
        im = im.convert("RGB")
        scale = size / max(im.size)
        im = im.resize((max(1, round(im.size[0] * scale)), max(1, round(im.size[1] * scale))))
        if points is not None:
            draw = ImageDraw.Draw(im)
            for u, v in (points + 0.5) * scale - 0.5:
                draw.ellipse((u - 1.5, v - 1.5, u + 1.5, v + 1.5), fill=(255, 255, 0))
        canvas = Image.new("RGB", (size, size))
        canvas.paste(im, ((size - im.size[0]) // 2, (size - im.size[1]) // 2))
        if label:
            draw = ImageDraw.Draw(canvas)
            draw.rectangle((1, 1, 12, 13), fill=(0, 0, 0))
            draw.text((3, 2), label, fill=(255, 255, 255))
        return np.asarray(canvas)


def write_image_contact_sheet(root: Path, path: Path, columns: int = 8, tile: int = 128) -> Path:
    """A PNG of a built world's images: one row per FreiHAND training version, the evaluation
    split with its keypoints projected by the stored K (yellow), and one row of DHM views.
    FreiHAND's left hands are labelled ``L``."""
    from phrit.formats.freihand import VERSIONS, read_freihand
    from phrit.util.atomic import atomic_open

    rows = []
    fh = root / "freihand"
    if (fh / "training" / "rgb").is_dir():
        train = read_freihand(fh, "training")
        for version in VERSIONS:
            shown = range(min(columns, len(train)))
            paths = [train.image_path(i, version) for i in shown]
            if paths and paths[0].is_file():
                labels = ["L" if train.is_left[i] else None for i in shown]
                rows.append([_tile(p, tile, label=b) for p, b in zip(paths, labels, strict=True)])
    if (fh / "evaluation" / "rgb").is_dir():
        ev = read_freihand(fh, "evaluation")
        row = []
        for i in range(min(columns, len(ev))):
            uv = ev.xyz[i] @ ev.K[i].T
            label = "L" if ev.is_left[i] else None
            row.append(_tile(ev.image_path(i), tile, uv[:, :2] / uv[:, 2:], label))
        rows.append(row)
    views = sorted((root / "dhm" / "images").glob("subject_*/test/*/cam*/image*.jpg"))
    if views:
        step = max(1, len(views) // columns)
        rows.append([_tile(p, tile) for p in views[::step][:columns]])
    if not rows:
        raise FileNotFoundError(f"{root}: no FreiHAND or DHM images to draw")
    width = max(len(r) for r in rows)
    blank = np.zeros((tile, tile, 3), np.uint8)
    sheet = np.concatenate([np.concatenate(r + [blank] * (width - len(r)), 1) for r in rows], 0)
    from PIL import Image

    with atomic_open(path, "wb") as fh_out:
        Image.fromarray(sheet).save(fh_out, format="PNG")
    return path


def main() -> None:
    """``make contact-sheet-images``: redraw ``images_contact_sheet.png`` of a built world."""
    import hydra

    @hydra.main(version_base="1.3", config_path=config_dir(), config_name="make_world")
    def run(cfg: DictConfig) -> None:
        from phrit.cli.errors import hydra_errors

        root = Path(cfg.world.out_dir)
        with hydra_errors("phrit-image-sheet"):
            print(write_image_contact_sheet(root, root / "images_contact_sheet.png"))

    run()


if __name__ == "__main__":
    main()
