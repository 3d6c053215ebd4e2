"""``make data``: build the open hand world and write it in the real datasets' formats.

Layout of ``world.out_dir`` (``data/world`` by default)::

    README.md, world.json                       what this is; config, sizes and fit errors
    mano/MANO_RIGHT.pkl                         the fitted MANO-format model (MANO pickle layout)
    scans/handsOnly_SCANS/NN_PPr.ply            training scans  (MANO scan layout, see
    scans/handsOnly_REGISTRATIONS_r_lm___POSES/  phrit.formats.mano_scans) + registrations
    scans/handsOnly_testDataset_SCANS/ ...      test scans: unseen subjects in unseen poses
    scans/manifest.json                         every scan + registration written (checked on read)
    truth/{train,test}/NN_PPr.ply               the closed true surfaces the scans came from
    truth/{train,test}_keypoints.json           their true skeletons (21 x 3, metres)
    yt3d/{train,test}.json                      skeleton sequences in the YT3D json layout
    yt3d/truth/{train,test}/<id>.ply, ..._keypoints.json   true meshes and skeletons per annotation
    AUDIT.md                                    the LBS misfit audit (phrit.world.misfit)
    contact_sheet.png                           true hands, scans, fitted-LBS registrations

and the image sets, which only the image benchmarks read, added by a step of their own
(:func:`add_image_sets`: ``make data-images``, or the first image target that needs them)::

    freihand/{training,evaluation}_*.json       FreiHAND-layout annotations (+ _is_left.json), and
    freihand/{training,evaluation}/rgb/, mask/  with world.images its images (phrit.world.images)
    dhm/annotations/, images/, depthmaps/       DeepHandMesh-layout image set (idem)
    images_contact_sheet.png                    a sheet of those images

The image sets draw from streams of their own (:data:`phrit.world.generate.PARTS`), so the
world built in two steps is, file for file, the world built in one.

The world is written into a temporary sibling folder of its own (``.<name>.build-XXXXXXXX``,
one per build, so concurrent builds never share one) and renamed into place at the end, under
a lock (``.<name>.lock``, ``fcntl.flock``): an interrupted build leaves nothing half-written
(the temporary folder of a build that is no longer running is removed by the next one), and of
two concurrent builds of one world the first publishes it and the second, finding that world
complete with its config, keeps it (a build of another config replaces it). Every file is
written atomically too (:mod:`phrit.util.atomic`). A ``world.out_dir`` that is a file, lies under a
file, or whose parent cannot be written (a read-only file system) is an :class:`OutDirError`
naming it and what is wrong, before anything is generated (``phrit-world``: one line, exit 2).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import os
import shutil
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import hydra
import numpy as np
from omegaconf import DictConfig, OmegaConf

from phrit.conventions import MM_PER_M
from phrit.formats.freihand import write_freihand
from phrit.formats.mano_model import save_mano_model
from phrit.formats.mano_scans import (
    registration_path,
    scan_path,
    write_manifest,
    write_registration,
    write_scan,
)
from phrit.formats.ply import write_ply
from phrit.formats.yt3d import YT3DSet, write_yt3d
from phrit.geometry.closest import closest_points_on_mesh
from phrit.util.atomic import write_json, write_text
from phrit.util.config_dir import config_dir
from phrit.world.generate import HandSample, World, generate_world
from phrit.world.misfit import audit_world, report

log = logging.getLogger(__name__)


def fit_errors_mm(
    samples: list[HandSample], model_faces: np.ndarray, true_faces: np.ndarray
) -> dict:
    """V2S of registrations against the true surfaces, both directions: mean and p95 in mm."""
    if not samples:
        return {}
    reg_to_true, true_to_reg = [], []
    for s in samples:
        reg_to_true.append(closest_points_on_mesh(s.registration["v"], s.vertices, true_faces)[0])
        true_to_reg.append(closest_points_on_mesh(s.vertices, s.registration["v"], model_faces)[0])
    out = {}
    for name, d in (("recon_to_true", reg_to_true), ("true_to_recon", true_to_reg)):
        d = np.concatenate(d) * MM_PER_M
        out[f"v2s_{name}_mean_mm"] = float(d.mean())
        out[f"v2s_{name}_p95_mm"] = float(np.percentile(d, 95))
    return out


def _stem(s: HandSample) -> str:
    return f"{s.subject + 1:02d}_{s.pose_id + 1:02d}r"


def export_world(world: World, cfg: DictConfig, out: Path) -> dict:
    """Write the core ``world`` (:func:`generate_world`'s ``"core"`` part) under ``out``: all of
    the module docstring's layout but ``freihand/``, ``dhm/`` and ``images_contact_sheet.png``.
    Returns the stats written to ``world.json``."""
    faces = world.true_model.faces
    save_mano_model(out / "mano" / "MANO_RIGHT.pkl", world.model)
    scans_root = out / "scans"
    for split, samples in (("train", world.train_scans), ("test", world.test)):
        keypoints = {}
        for s in samples:
            write_scan(
                scan_path(scans_root, split, s.subject + 1, s.pose_id + 1),
                s.scan.points,
                s.scan.normals,
                s.scan.faces,
            )
            write_registration(
                registration_path(scans_root, split, s.subject + 1, s.pose_id + 1), s.registration
            )
            write_ply(out / "truth" / split / f"{_stem(s)}.ply", s.vertices, faces)
            keypoints[_stem(s)] = s.keypoints.tolist()
        write_json(out / "truth" / f"{split}_keypoints.json", keypoints)

    write_manifest(scans_root)  # lists every scan: one deleted later is an error, not less data

    # YT3D: MANO-topology meshes (the registrations) per frame; every other test sequence is a
    # left hand, mirrored x -> -x as in the real data.
    for split, seqs in world.sequences.items():
        names, verts, lefts, truth_kp = [], [], [], {}
        for q, frames in enumerate(seqs):
            left = split == "test" and q % 2 == 1
            sign = np.array([-1.0, 1.0, 1.0]) if left else np.ones(3)
            for f, s in enumerate(frames):
                aid = len(verts)
                names.append(f"seq{q:03d}/{f:05d}.png")
                verts.append(s.registration["v"] * sign)
                lefts.append(left)
                tf = faces[:, ::-1] if left else faces
                write_ply(out / "yt3d" / "truth" / split / f"{aid:06d}.ply", s.vertices * sign, tf)
                truth_kp[f"{aid:06d}"] = (s.keypoints * sign).tolist()
        ids = np.arange(len(verts))
        write_yt3d(
            out / "yt3d" / f"{split}.json",
            YT3DSet(
                vertices=np.stack(verts),
                is_left=np.array(lefts),
                image_ids=ids,
                annotation_ids=ids,
                image_table_ids=ids,
                image_names=names,
                image_widths=np.full(len(ids), 640),
                image_heights=np.full(len(ids), 480),
                unit="m",
            ),
        )
        write_json(out / "yt3d" / "truth" / f"{split}_keypoints.json", truth_kp)

    stats = {
        "template": {"vertices": len(world.template.vertices), "faces": len(world.template.faces)},
        "model_template": {"vertices": len(world.model.v_template), "faces": len(world.model.f)},
        "true_hand": {"vertices": len(world.true_model.rest_vertices), "faces": len(faces)},
        "scans": {"train": len(world.train_scans), "test": len(world.test)},
        "yt3d_frames": {k: sum(len(f) for f in v) for k, v in world.sequences.items()},
        "freihand": {},  # the image sets' (export_image_sets): empty until they are built
        "images": {},
        "fit_error": {
            split: fit_errors_mm(samples, world.model.f, faces)
            for split, samples in (("train", world.train), ("test", world.test))
        }
        | (  # a scaling world's extra training scans (phrit.world.generate), kept apart
            {"extra_train": fit_errors_mm(world.extra_train, world.model.f, faces)}
            if world.extra_train
            else {}
        ),
        "scan_points": {
            split: float(np.mean([len(s.scan.points) for s in samples])) if samples else 0.0
            for split, samples in (("train", world.train), ("test", world.test))
        },
        "audit": audit_world(world, int(cfg.audit.train_samples)),
    }
    meta = {"config": OmegaConf.to_container(cfg, resolve=True), "stats": stats}
    write_json(out / "world.json", meta, indent=2)
    write_text(out / "README.md", README.format(name=cfg.name, seed=cfg.seed))
    write_text(out / "AUDIT.md", report(cfg.name, stats["audit"], None))
    from phrit.world.contact_sheet import write_contact_sheet

    write_contact_sheet(world, out / "contact_sheet.png")
    return stats


def export_image_sets(world: World, cfg: DictConfig, out: Path) -> dict:
    """Write the image sets of ``world`` (:func:`generate_world`'s ``"image_sets"`` part) under
    ``out``: ``freihand/`` (annotations, with ``world.images`` their images), ``dhm/`` and
    ``images_contact_sheet.png``. Returns ``world.json``'s ``freihand`` and ``images`` stats."""
    fc = cfg.freihand
    K = np.array([[fc.focal, 0, fc.image_size / 2], [0, fc.focal, fc.image_size / 2], [0, 0, 1]])
    with_images = cfg.get("images") is not None and cfg.images.enabled
    for split, samples in world.freihand.items():
        if not samples or with_images:  # the image sets write them with each image's K
            continue
        reg = [s.registration for s in samples]
        write_freihand(
            out / "freihand",
            split,
            K=np.repeat(K[None], len(samples), 0),
            xyz=np.stack([s.keypoints for s in samples]),
            verts=np.stack([r["v"] for r in reg]),
            mano=np.stack([np.concatenate([r["pose"], r["betas"], r["trans"]]) for r in reg]),
            scale=np.array([np.linalg.norm(s.keypoints[10] - s.keypoints[9]) for s in samples]),
            is_left=np.array([s.is_left for s in samples]),
        )

    images = {}
    if with_images:
        from phrit.world.images import write_image_sets

        images = write_image_sets(world, cfg, out)

    return {"freihand": {k: len(v) for k, v in world.freihand.items()}, "images": images}


README = """# The open hand world ({name}, seed {seed})

Generated by `make data` (phrit.world.build) from the MIT-licensed WebXR generic hand
(`data/webxr-generic-hand`). Everything here is rebuilt from the seed; do not edit by hand.
The layout and the formats are described in `phrit/world/build.py`; `world.json` holds the
config, the sizes, the fitted MANO-format model's error against the true hands and the audit
of that misfit (`AUDIT.md`; `make audit-world` adds what each element of the world adds).
"""


BUILDING = ".building"  # in a temporary build folder: locked while its build runs


@contextlib.contextmanager
def _locked(path: Path, blocking: bool = True) -> Iterator[bool]:
    """``fcntl.flock`` on ``path`` (created) for the block; yields False when ``blocking`` is
    off and another process holds it."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
        except BlockingIOError:
            yield False
            return
        yield True
    finally:
        os.close(fd)


@contextlib.contextmanager
def _building(tmp: Path) -> Iterator[None]:
    """Mark ``tmp`` as the folder of a running build: ``tmp/.building``, locked for the block
    (locked before it gets its name, so no cleaner ever sees it unlocked while the build runs).
    """
    new = tmp / (BUILDING + ".new")
    fd = os.open(new, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        os.rename(new, tmp / BUILDING)
        yield
    finally:
        os.close(fd)


def _remove_stale_builds(out: Path) -> None:
    """Remove the temporary folders of builds of ``out`` that are no longer running (and the
    previous world of an interrupted replacement)."""
    for tmp in out.parent.glob(f".{out.name}.build-*"):
        marker = tmp / BUILDING
        if not marker.is_file():  # just created by a build that has not marked it yet
            continue
        with _locked(marker, blocking=False) as free:
            if free:
                shutil.rmtree(tmp, ignore_errors=True)
    with _locked(out.parent / f".{out.name}.lock"):  # replacements happen under this lock
        for old in out.parent.glob(f".{out.name}.old-*"):
            shutil.rmtree(old, ignore_errors=True)


#: Keys of ``world.audit`` that only ``make audit-world``'s ablation reads: they do not change
#: a single file of the world, so they are not part of what names it.
ABLATION_KEYS = ("ablation_overrides", "elements", "candidates", "sensitivity")


def _identity(config: dict) -> dict:
    """The part of a world's config that its files depend on (all but :data:`ABLATION_KEYS`)."""
    audit = {k: v for k, v in config.get("audit", {}).items() if k not in ABLATION_KEYS}
    return {**config, "audit": audit}


def _existing_world(out: Path, config: dict) -> dict | None:
    """The stats of a complete world at ``out`` built from ``config`` (up to the ablation's
    keys), else None."""
    try:
        meta = json.loads((out / "world.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(meta, dict) or not isinstance(meta.get("config"), dict):
        return None
    return meta.get("stats") if _identity(meta["config"]) == _identity(config) else None


def _publish(tmp: Path, out: Path, config: dict) -> dict | None:
    """Rename the finished ``tmp`` to ``out`` (under the world's lock). Returns the stats of an
    identical complete world already at ``out`` (then ``tmp`` is discarded), else None."""
    with _locked(out.parent / f".{out.name}.lock"):
        existing = _existing_world(out, config)
        if existing is not None:
            shutil.rmtree(tmp, ignore_errors=True)
            return existing
        (tmp / BUILDING).unlink(missing_ok=True)
        if out.exists():  # another world (config) or a broken one: replaced
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
            out.rename(old / out.name)
            tmp.rename(out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(out)
    return None


class OutDirError(OSError):
    """``world.out_dir`` cannot hold a world; the message names it and says why."""


def _prepare_out_dir(out: Path) -> None:
    """Create ``out``'s parent and the world's lock file there, or raise :class:`OutDirError`:
    ``out`` a file, a file above it, or a parent that cannot be created or written."""
    if out.exists() and not out.is_dir():
        raise OutDirError(f"world.out_dir={out}: a file, not a folder")
    above = next(p for p in out.parents if p.exists())  # the root always exists
    if not above.is_dir():
        raise OutDirError(f"world.out_dir={out}: {above} is a file, not a folder")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        os.close(os.open(out.parent / f".{out.name}.lock", os.O_RDWR | os.O_CREAT, 0o644))
    except OSError as err:
        reason = err.strerror or str(err)
        raise OutDirError(f"world.out_dir={out}: cannot write to {out.parent} ({reason})") from None


def build(cfg: DictConfig, image_sets: bool = False) -> dict:
    """Build the world ``cfg`` describes at ``cfg.out_dir``, and with ``image_sets`` its image
    sets too (:func:`add_image_sets`); returns its stats.

    A complete world built from the same config (up to the audit's ablation rows,
    :data:`ABLATION_KEYS`) is kept as it is: its stats are returned without generating
    anything. The config, not the code, names a world, so after a change to the generator
    ``make clean-data`` rebuilds it.
    """
    stats = _build_core(cfg)
    return add_image_sets(cfg) if image_sets else stats


def _build_core(cfg: DictConfig) -> dict:
    """:func:`build` without the image sets."""
    out = Path(cfg.out_dir).absolute()
    _prepare_out_dir(out)
    config = OmegaConf.to_container(cfg, resolve=True)
    with _locked(out.parent / f".{out.name}.lock"):
        existing = _existing_world(out, config)
    if existing is not None:
        log.info("%s: a complete world of this config is there; kept (make clean-data)", out)
        return existing
    _remove_stale_builds(out)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.build-", dir=out.parent))
    umask = os.umask(0o022)
    os.umask(umask)
    tmp.chmod(0o777 & ~umask)  # the world folder gets a plain folder's mode, not mkdtemp's 0700
    t0 = time.time()
    with _building(tmp):
        try:
            world = generate_world(cfg)
            stats = export_world(world, cfg, tmp)
            existing = _publish(tmp, out, config)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    if existing is not None:
        log.info("%s: the same world was published by a concurrent build; kept it", out)
        return existing
    stats["seconds"] = time.time() - t0
    for line in summary(out, stats):
        log.info("%s", line)
    return stats


def has_image_sets(stats: dict) -> bool:
    """Whether the world whose ``world.json`` stats are ``stats`` holds its image sets."""
    return bool(stats.get("freihand"))


def add_image_sets(cfg: DictConfig) -> dict:
    """Add the image sets (FreiHAND annotations and images, DHM images; only the image
    benchmarks read them) to the complete world of ``cfg`` at ``cfg.out_dir``; returns the
    world's stats, with its ``freihand`` and ``images`` blocks filled in.

    Image sets already there are kept. They draw from streams of their own
    (:data:`phrit.world.generate.PARTS`), so a world built in two steps is bitwise the world
    built in one. They are written into a temporary sibling folder and moved in under the
    world's lock, ``world.json`` last: an interrupted run leaves a world whose ``world.json``
    says it has no image sets, and the next run replaces whatever the interrupted one moved in.
    Raises :class:`OutDirError` when no complete world of this config is at ``cfg.out_dir``.
    """
    out = Path(cfg.out_dir).absolute()
    _prepare_out_dir(out)
    config = OmegaConf.to_container(cfg, resolve=True)
    with _locked(out.parent / f".{out.name}.lock"):
        existing = _existing_world(out, config)
    if existing is None:
        raise OutDirError(
            f"world.out_dir={out}: no complete world of this config to add image sets to "
            "(build it first: make data)"
        )
    if has_image_sets(existing):
        log.info("%s: the image sets are there; kept", out)
        return existing
    _remove_stale_builds(out)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.build-", dir=out.parent))
    t0 = time.time()
    with _building(tmp):
        try:
            world = generate_world(cfg, part="image_sets")
            added = export_image_sets(world, cfg, tmp)
            stats = _move_in(tmp, out, config, added)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    for line in image_sets_summary(out, stats, time.time() - t0):
        log.info("%s", line)
    return stats


def _move_in(tmp: Path, out: Path, config: dict, added: dict) -> dict:
    """Move the image sets written under ``tmp`` into the world at ``out`` and add ``added`` to
    its ``world.json`` stats (under the world's lock); returns the stats."""
    with _locked(out.parent / f".{out.name}.lock"):
        meta = json.loads((out / "world.json").read_text())
        if _identity(meta["config"]) != _identity(config):
            raise OutDirError(
                f"world.out_dir={out}: replaced by a world of another config while its image "
                "sets were built"
            )
        if has_image_sets(meta["stats"]):  # a concurrent run added them first
            return meta["stats"]
        for entry in sorted(tmp.iterdir()):
            if entry.name == BUILDING:
                continue
            target = out / entry.name
            if target.is_dir():
                shutil.rmtree(target)
            elif target.exists():
                target.unlink()
            entry.rename(target)
        meta["stats"].update(added)
        write_json(out / "world.json", meta, indent=2)
    return meta["stats"]


#: The audit's headline figures as the summary names them (``stats["audit"]["targets"]``).
_TARGET_NAMES = {
    "v2s_scan_to_recon_mm": "V2S scan→recon",
    "v2s_recon_to_scan_mm": "V2S recon→scan",
    "v2v_scan_to_recon_mm": "V2V scan→recon",
}


def summary(out: Path, stats: dict) -> list[str]:
    """A few lines for a person on the world at ``out`` whose :func:`export_world` stats (with
    ``seconds``) are ``stats``: where it is, its scans and YT3D frames, its image sets (or how
    to build them) and the audit's headline figures against the paper's MANO row (the rest:
    world.json)."""
    lines = [
        f"world written to {out} in {stats['seconds']:.0f} s (sizes, fit errors, audit: "
        "world.json, AUDIT.md)"
    ]
    if "scans" in stats:  # (a stand-in world of the tests has none of these)
        scans, frames = stats["scans"], stats.get("yt3d_frames", {})
        lines.append(
            f"  scans: {scans['train']} train, {scans['test']} test; YT3D frames: "
            f"{frames.get('train', 0)} train, {frames.get('test', 0)} test"
        )
    lines += _image_lines(stats) if has_image_sets(stats) else [
        "  image sets (FreiHAND, DHM): not built; the image benchmarks build them when first "
        "run (make data-images builds them now)"
    ]  # fmt: skip
    targets = stats.get("audit", {}).get("targets")
    if targets:
        figures = [
            f"{_TARGET_NAMES.get(k, k)} {t['got']:.2f} mm (target {t['target']:.2f} ± "
            f"{t['tolerance']:.1f}{'' if t['within'] else ', outside'})"
            for k, t in targets.items()
        ]
        lines.append("  audit, test scans: " + "; ".join(figures))
    return lines


def image_sets_summary(out: Path, stats: dict, seconds: float) -> list[str]:
    """A few lines for a person on the image sets that :func:`add_image_sets` added, in
    ``seconds``, to the world at ``out`` whose stats are now ``stats``."""
    return [f"image sets written to {out} in {seconds:.0f} s", *_image_lines(stats)]


def _image_lines(stats: dict) -> list[str]:
    fh = stats.get("freihand", {})
    lines = [
        f"  FreiHAND samples: {fh.get('training', 0)} training, {fh.get('evaluation', 0)} "
        "evaluation"
    ]
    images = stats.get("images") or {}
    if images:
        n_fh = sum(v["images"] for v in images.get("freihand", {}).values())
        n_dhm = sum((images.get("dhm") or {}).get("images", {}).values())
        lines.append(f"  images: {n_fh} FreiHAND, {n_dhm} DHM ({images['renderer']} renderer)")
    return lines


@hydra.main(version_base="1.3", config_path=config_dir(), config_name="make_world")
def main(cfg: DictConfig) -> None:
    from phrit.cli.errors import hydra_debug, hydra_errors, reported_errors

    # a missing asset path, or an unusable world.out_dir: one line naming it, exit code 2
    with (
        hydra_errors("phrit-world"),
        reported_errors("phrit-world", hydra_debug(), (OutDirError,), other_os_errors=False),
    ):
        build(cfg.world, image_sets=bool(cfg.image_sets))


if __name__ == "__main__":
    main()
