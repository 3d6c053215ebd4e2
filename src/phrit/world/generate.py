"""Generate the open hand world in memory: subjects, poses, true hands, model, registrations.

Everything is drawn from one seed through independent named streams, so changing one count
(e.g. the number of test scans) does not change the other draws.

Splits mirror MANO's: the model is fitted on ``model_fit.identities`` subjects (the first
``scans.train_subjects`` of them are the training-scan subjects, who all perform the same
``scans.train_poses`` poses); the test scans are *unseen* subjects in *unseen* poses.

Larger training sets for a scaling study (``scans.extra_train_subjects``,
``scans.extra_train_poses``): the extra subjects are the next model-fit identities and every
training subject performs the extra poses too. All extra scans draw their poses, global
placements, scanner noise and registrations from streams of their own, after everything else,
so the core training scans, the test scans, their truths, the YT3D and FreiHAND sets and the
MANO-format model are bitwise those of the world without extras. Extra subjects are numbered
after the test subjects (the test scans keep their names): with 6 + 4 core and test subjects,
the first extra subject's scans are ``11_01r`` ...

The model lives on its own template (:mod:`.model_template`, 778 vertices by default) and
learns its shape space, correctives and joint regressor from the fitting subjects sampled at
that template's surface correspondence. Scans are simulated by :mod:`.scanner`; with
``registration.source = scan`` (default) their registrations are fitted to the scans from
perturbed landmarks (:mod:`.registration`), with ``truth`` to the true hand sampled at the
correspondence from the true parameters (the old, ideal registration). YT3D and FreiHAND
annotations are model meshes (as the real ones are MANO fits): fitted to the true hand at the
correspondence.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from phrit.conventions import MANO21_TO_OPENPOSE, MANO_JOINT_TO_KEYPOINT
from phrit.formats.mano_model import ManoModelData
from phrit.mano import ManoLayer, fit_to_vertices
from phrit.world import model_learning
from phrit.world.model_template import ModelTemplate, decimated_template
from phrit.world.poses import random_global_rotations, sample_local_poses
from phrit.world.progress import Progress
from phrit.world.registration import RegistrationConfig, register_to_scans
from phrit.world.scanner import Scan, ScannerConfig, scan_surface
from phrit.world.subdivision import loop_subdivision_operator
from phrit.world.template import HandTemplate, load_webxr_hand
from phrit.world.true_hand import (
    Identity,
    IdentityRanges,
    SoftTissue,
    TrueHandModel,
    sample_identities,
)

log = logging.getLogger(__name__)


@dataclass
class HandSample:
    """One posed true hand and its registration.

    Shapes: Vf true-hand vertices, V model vertices, K = 21.
    """

    subject: int
    pose_id: int
    vertices: np.ndarray  # (Vf, 3) true posed surface
    keypoints: np.ndarray  # (K, 3) true skeleton
    mano_pose: np.ndarray  # (48,) the true pose as MANO-format axis-angles
    transl: np.ndarray  # (3,)
    registration: dict = field(default_factory=dict)  # pose, betas, trans, v, J_transformed
    scan: Scan | None = None  # what the scanner saw (train / test scans only)
    local_pose: np.ndarray | None = None  # (16, 2) flexion / abduction, radians
    is_left: bool = False  # FreiHAND samples: mirrored x -> -x in the camera frame


@dataclass
class World:
    template: HandTemplate
    true_model: TrueHandModel
    model_template: ModelTemplate
    model: ManoModelData
    train: list[HandSample]  # the core training scans (train_subjects x train_poses)
    test: list[HandSample]
    sequences: dict[str, list[list[HandSample]]]  # split -> sequences -> frames
    freihand: dict[str, list[HandSample]]
    test_rest: list[tuple[np.ndarray, np.ndarray]]  # unseen subjects' rest (Vf, 3), (K, 3)
    train_rest: list[tuple[np.ndarray, np.ndarray]]  # training-scan subjects' rest shapes
    freihand_model: TrueHandModel | None = None  # the FreiHAND samples' (None: true_model)
    extra_train: list[HandSample] = field(default_factory=list)  # the scaling study's extras

    @property
    def train_scans(self) -> list[HandSample]:
        """Every training scan: the core ones, then the extras."""
        return self.train + self.extra_train

    @property
    def image_model(self) -> TrueHandModel:
        """The true-hand model (topology) of the FreiHAND samples' vertices."""
        return self.true_model if self.freihand_model is None else self.freihand_model


#: The world's random streams, spawned from its seed in this order (a stream's place fixes its
#: draws: append new ones at the end).
STREAMS = (
    "fit_ids",
    "fit_poses",
    "test_ids",
    "train_poses",
    "test_poses",
    "globals",
    "sequences",
    "freihand",
    "scans",
    "registration",
    "extra_poses",  # streams of the extra training scans (module docstring), after all else
    "extra_globals",
    "extra_scans",
    "extra_registration",
)


def identity_ranges(cfg) -> IdentityRanges:
    """The identity ranges of the world config ``cfg`` (the ``world`` group or a built world's
    ``world.json`` ``config``)."""
    return IdentityRanges(
        **{k: v if isinstance(v, int | float) else tuple(v) for k, v in cfg["identity"].items()}
    )


def test_identities(cfg) -> list[Identity]:
    """The test subjects of the world config ``cfg``, as the world draws them: test subject
    ``s`` (0-based) is scan subject ``train_subjects + s + 1`` (the ``07`` of ``07_01r`` in a
    six-subject world)."""
    rng = _streams(int(cfg["seed"]), *STREAMS)["test_ids"]
    return sample_identities(int(cfg["scans"]["test_subjects"]), rng, identity_ranges(cfg))


def _streams(seed: int, *names: str) -> dict[str, np.random.Generator]:
    seqs = np.random.SeedSequence(seed).spawn(len(names))
    return {n: np.random.default_rng(s) for n, s in zip(names, seqs, strict=True)}


def fit_mano_model(
    true_model: TrueHandModel,
    mt: ModelTemplate,
    rest: list[tuple[np.ndarray, np.ndarray]],
    compliances: list[float],
    rng: np.random.Generator,
    poses_per_identity: int,
    num_betas: int,
    ridge: float,
    resolve=None,
) -> tuple[ManoModelData, np.ndarray]:
    """Fit the MANO-format model on template ``mt`` to rest shapes ``rest`` [(Vf,3), (K,3)]
    and posed samples of them, sampled at ``mt.correspondence`` (their poses drawn with
    ``resolve``, :func:`pose_resolver`'s).

    Returns the model, the subjects' betas (N, S) and the fitted hand poses (M, 45).
    Logs its progress every ~10 s (:class:`~phrit.world.progress.Progress`).
    """
    t = true_model.template
    C = mt.correspondence
    rest_v = np.stack([C @ v for v, _ in rest])
    rest_j = np.stack([k[MANO_JOINT_TO_KEYPOINT] for _, k in rest])
    j_regressor = model_learning.fit_joint_regressor(mt.vertices, rest_v, rest_j)
    v_template, shapedirs = model_learning.fit_shape_space(rest_v, num_betas)
    betas = model_learning.project_betas(rest_v, v_template, shapedirs)

    posed, poses, shaped, joints = [], [], [], []
    progress = Progress(
        log, "fitting the MANO-format model", len(rest) * poses_per_identity, "posed hands"
    )
    for s, (v_rest, k_rest) in enumerate(rest):
        v_shaped = v_template + shapedirs @ betas[s]
        J = j_regressor @ v_shaped
        for lp in sample_local_poses(poses_per_identity, rng, resolve=resolve):
            pv, _, mp = true_model.pose(
                v_rest, k_rest, lp, np.zeros(3), np.zeros(3), compliances[s]
            )
            posed.append(C @ pv)
            poses.append(mp)
            shaped.append(v_shaped)
            joints.append(J)
            progress.advance()
    posed, poses = np.stack(posed), np.stack(poses)
    posedirs = model_learning.fit_pose_correctives(
        posed,
        np.stack(shaped),
        np.stack(joints),
        poses,
        np.zeros((len(poses), 3)),
        mt.weights,
        ridge=ridge,
    )
    comps, mean = model_learning.fit_pose_space(poses[:, 3:])
    model = ManoModelData(
        v_template=v_template,
        f=mt.faces.copy(),
        weights=mt.weights.copy(),
        J_regressor=j_regressor,
        kintree_table=model_learning.kintree_table(),
        shapedirs=shapedirs,
        posedirs=posedirs,
        hands_components=comps,
        hands_mean=mean,
        J=j_regressor @ v_template,
        bs_style="lbs",
        bs_type="lrotmin",
        tip_vertex_ids=model_learning.tip_vertex_ids(mt.vertices, mt.weights, t.keypoints),
    )
    return model, betas, poses[:, 3:]


def pose_prior(hand_poses: np.ndarray, floor: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """Gaussian prior of (M, 45) hand poses: (mean (45,), precision (45, 45)); ``floor`` rad²
    is added to the covariance's diagonal (the directions the poses never use, e.g. twist)."""
    mu = hand_poses.mean(0)
    cov = np.cov(hand_poses.T) + floor * np.eye(hand_poses.shape[1])
    return mu, np.linalg.inv(cov)


def register(
    layer: ManoLayer,
    samples: list[HandSample],
    betas_init: np.ndarray,
    mt: ModelTemplate,
    iters: int,
) -> None:
    """Fit a registration (pose, betas, trans, v, J_transformed) to each sample's true hand at
    the correspondence, from the true pose (known correspondence: the ideal registration), in
    place."""
    if not samples:
        return
    target = torch.as_tensor(np.stack([mt.correspondence @ s.vertices for s in samples]))
    init = {
        "pose": torch.as_tensor(np.stack([s.mano_pose for s in samples])),
        "betas": torch.as_tensor(betas_init),
        "trans": torch.as_tensor(np.stack([s.transl for s in samples])),
    }
    result = fit_to_vertices(layer, target, init=init, iters=iters)
    for sample, reg in zip(samples, result.registrations(), strict=True):
        sample.registration = reg


def pose_resolver(cfg, true_model: TrueHandModel):
    """The pose sampler's ``resolve`` from ``cfg.poses.max_overlap`` (metres; null / missing:
    None): :mod:`phrit.world.collision` on ``true_model``'s template and tissue."""
    max_overlap = (cfg.get("poses") or {}).get("max_overlap")
    if max_overlap is None:
        return None
    from phrit.world.collision import DigitCapsules

    return DigitCapsules(true_model.template, true_model.tissue).resolver(float(max_overlap))


def scanner_config(sc) -> ScannerConfig:
    """The ``world.scans`` block's scanner settings."""
    crop = sc.get("crop_mm")
    return ScannerConfig(
        cameras=int(sc.cameras),
        distance=float(sc.camera_distance),
        max_incidence_deg=float(sc.max_incidence_deg),
        visibility_tol=float(sc.visibility_tol),
        noise_std=float(sc.noise_std),
        crop_mm=None if crop is None else tuple(map(float, crop)),
        normal_neighbours=int(sc.normal_neighbours),
    )


def registration_config(rc) -> RegistrationConfig:
    """The ``world.registration`` block (less ``source``)."""
    return RegistrationConfig(**{k: v for k, v in rc.items() if k != "source"})


@contextlib.contextmanager
def pinned_threads(threads: int | None) -> Iterator[None]:
    """Run the block with ``threads`` torch and BLAS / OpenMP threads (None: as they are),
    restoring them afterwards. A world is bitwise reproducible only at a fixed thread count:
    the order of a parallel sum's terms follows the count, and the registration fits amplify
    that round-off (on the tiny world, 1 vs 2 threads moved registration vertices by 2.7 mm).
    The CPU's instruction set still matters (another BLAS kernel sums otherwise)."""
    if threads is None:
        yield
        return
    if threads < 1:
        raise ValueError(f"world.threads: expected a positive count or null, got {threads}")
    from threadpoolctl import threadpool_limits

    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        with threadpool_limits(limits=threads):
            yield
    finally:
        torch.set_num_threads(before)


def world_hand_models(cfg) -> tuple[HandTemplate, TrueHandModel, ModelTemplate]:
    """The WebXR template, the true-hand model and the MANO-format model's own template (with
    its correspondence to the true hands) of the world config ``cfg`` (the ``world`` group, or
    a built world's ``world.json`` ``config`` as a plain dict)."""
    template = load_webxr_hand()
    true_model = TrueHandModel(
        template,
        refine_iterations=int(cfg["refine_iterations"]),
        tissue=SoftTissue(**cfg.get("tissue", {})),
    )
    tv = cfg["model_fit"].get("template_vertices")
    mt = decimated_template(
        template.vertices,
        template.faces,
        true_model.rest_vertices,
        true_model.faces,
        true_model.weights,
        None if tv is None else int(tv),
    )
    return template, true_model, mt


def world_model_template(world: Path) -> ModelTemplate | None:
    """The model template of a built open world at ``world`` (its correspondence to the true
    hands: ``mt.correspondence @ true_vertices`` is a true hand at the template's vertices),
    rebuilt from ``world.json``'s config and checked against the world's MANO-format model's
    faces; None for a folder that is not an open world (real data: no ``world.json``)."""
    import json

    from phrit.formats.mano_model import load_mano_model

    world = Path(world)
    if not (world / "world.json").is_file():
        return None
    cfg = json.loads((world / "world.json").read_text()).get("config")
    if cfg is None:
        return None
    _, _, mt = world_hand_models(cfg)
    model = load_mano_model(world / "mano" / "MANO_RIGHT.pkl")
    if not np.array_equal(np.asarray(model.f), mt.faces):
        raise ValueError(f"{world}: the rebuilt model template differs from the MANO model's")
    return mt


#: What :func:`generate_world` draws: the core world (the MANO-format model, the scans and
#: the YT3D sequences: what ``make data`` writes), the scans alone (the audit's ablations), or
#: the FreiHAND samples of the image sets alone (``make data-images``; only the image
#: benchmarks read them). Each part draws from streams of its own, so a part drawn alone is
#: bitwise the same part of the whole.
PARTS = ("core", "scans", "image_sets")


def generate_world(cfg, part: str = "core") -> World:
    """Build the ``part`` (:data:`PARTS`) of the world described by ``cfg`` (the ``world`` Hydra
    config group), with ``cfg.threads`` threads (:func:`pinned_threads`).

    Every part fits the MANO-format model first (the other parts are built on it). The lists a
    part does not draw are empty: ``"image_sets"`` has no scans or sequences, ``"core"`` and
    ``"scans"`` no FreiHAND samples, ``"scans"`` no sequences.
    """
    if part not in PARTS:
        raise ValueError(f"generate_world: part must be one of {PARTS}, got {part!r}")
    threads = cfg.get("threads")
    with pinned_threads(None if threads is None else int(threads)):
        return _generate_world(cfg, part)


def _generate_world(cfg, part: str) -> World:
    rngs = _streams(int(cfg.seed), *STREAMS)
    ranges = identity_ranges(cfg)
    mf, sc = cfg.model_fit, cfg.scans
    if sc.train_subjects > mf.identities:
        raise ValueError(
            f"world.scans.train_subjects ({sc.train_subjects}) must not exceed "
            f"world.model_fit.identities ({mf.identities}): training subjects are model-fit ones"
        )
    n_extra, extra_poses = (
        int(sc.get("extra_train_subjects", 0)),
        int(sc.get("extra_train_poses", 0)),
    )
    if n_extra < 0 or extra_poses < 0:
        raise ValueError(
            f"world.scans.extra_train_subjects ({n_extra}) and extra_train_poses ({extra_poses}) "
            "must not be negative"
        )
    if sc.train_subjects + n_extra > mf.identities:
        raise ValueError(
            f"world.scans.train_subjects + extra_train_subjects ({sc.train_subjects} + {n_extra}) "
            f"must not exceed world.model_fit.identities ({mf.identities}): training subjects "
            "are model-fit ones"
        )
    source = str(cfg.registration.source)
    if source not in ("scan", "truth"):
        raise ValueError(f"world.registration.source: expected 'scan' or 'truth', got {source!r}")
    template, true_model, mt = world_hand_models(cfg)
    fit_ids: list[Identity] = sample_identities(int(mf.identities), rngs["fit_ids"], ranges)
    rest = [true_model.shape(i) for i in fit_ids]
    log.info(
        "fitting the MANO-format model (%d vertices) on %d identities x %d poses",
        len(mt.vertices),
        len(rest),
        mf.poses_per_identity,
    )
    resolve = pose_resolver(cfg, true_model)
    model, fit_betas, fit_poses = fit_mano_model(
        true_model,
        mt,
        rest,
        [i.compliance for i in fit_ids],
        rngs["fit_poses"],
        int(mf.poses_per_identity),
        int(mf.num_betas),
        float(mf.ridge),
        resolve,
    )
    layer = ManoLayer(model, flat_hand_mean=True, dtype=torch.float64)

    test_ids = sample_identities(int(sc.test_subjects), rngs["test_ids"], ranges)
    test_rest = [true_model.shape(i) for i in test_ids]
    test_betas = model_learning.project_betas(
        np.stack([mt.correspondence @ v for v, _ in test_rest]).reshape(len(test_rest), -1, 3)
        if test_rest
        else np.zeros((0, len(mt.vertices), 3)),
        model.v_template,
        model.shapedirs,
    )

    n_train = int(sc.train_subjects)
    if part == "image_sets":  # the FreiHAND samples alone: no scan subjects posed
        freihand, freihand_model = _freihand(
            cfg,
            true_model,
            layer,
            mt,
            rngs["freihand"],
            fit_ids[:n_train],
            rest[:n_train],
            fit_betas[:n_train],
            test_ids,
            test_rest,
            test_betas,
        )
        return World(
            template, true_model, mt, model, [], [], {}, freihand, test_rest, rest[:n_train],
            freihand_model,
        )  # fmt: skip

    def posed_samples(
        subjects, ids, rests, betas, local_poses, rng_glob, global_rotation, pose_ids
    ):
        out, binit = [], []
        for s, ident, (v_rest, k_rest), b in zip(subjects, ids, rests, betas, strict=True):
            for p, lp in zip(pose_ids, local_poses, strict=True):
                go = random_global_rotations(1, rng_glob, global_rotation)[0]
                tr = rng_glob.normal(0, float(sc.transl_std), size=3)
                v, k, mp = true_model.pose(v_rest, k_rest, lp, go, tr, ident.compliance)
                out.append(HandSample(s, p, v, k, mp, tr, local_pose=lp))
                binit.append(b)
        return out, np.stack(binit) if binit else np.zeros((0, model.shapedirs.shape[-1]))

    train_poses = sample_local_poses(int(sc.train_poses), rngs["train_poses"], resolve=resolve)
    train, train_b = posed_samples(
        range(n_train),
        fit_ids[:n_train],
        rest[:n_train],
        fit_betas[:n_train],
        train_poses,
        rngs["globals"],
        bool(sc.global_rotation),
        range(int(sc.train_poses)),
    )
    # unseen poses: each test subject performs its own poses, drawn from a separate stream
    test, test_b = [], []
    for s in range(len(test_ids)):
        lps = sample_local_poses(
            int(sc.test_poses_per_subject), rngs["test_poses"], resolve=resolve
        )
        got, b = posed_samples(
            [n_train + s],
            [test_ids[s]],
            [test_rest[s]],
            test_betas[s : s + 1],
            lps,
            rngs["globals"],
            bool(sc.global_rotation),
            range(s * len(lps), (s + 1) * len(lps)),
        )
        test += got
        test_b.append(b)
    test_b = np.concatenate(test_b) if test_b else np.zeros((0, fit_betas.shape[1]))

    sequences, freihand, freihand_model = {}, {}, None
    if part == "core":
        sequences = _sequences(
            cfg,
            true_model,
            layer,
            mt,
            rngs["sequences"],
            n_train,
            fit_ids,
            rest,
            fit_betas,
            test_ids,
            test_rest,
            test_betas,
        )

    scanner = scanner_config(sc)
    log.info("scanning and registering %d train and %d test scans", len(train), len(test))
    progress = Progress(log, "scanning", len(train) + len(test), "scans")
    for smp in train + test:
        smp.scan = scan_surface(
            smp.vertices, true_model.faces, smp.keypoints, rngs["scans"], scanner
        )
        progress.advance()

    def registered(samples, betas, rng_reg, progress):
        if source == "truth" or not samples:
            register(layer, samples, betas, mt, int(mf.registration_iters))
            progress.advance(len(samples))
            return
        tips = model.tip_vertex_ids
        landmarks = np.stack(
            [
                np.concatenate(
                    [
                        smp.keypoints[MANO_JOINT_TO_KEYPOINT],
                        (mt.correspondence @ smp.vertices)[tips],
                    ]
                )[MANO21_TO_OPENPOSE]
                for smp in samples
            ]
        )
        regs = register_to_scans(
            layer,
            [(smp.scan.points, smp.scan.faces, smp.scan.normals) for smp in samples],
            landmarks,
            pose_prior(fit_poses),
            rng_reg,
            registration_config(cfg.registration),
            progress,
        )
        for smp, reg in zip(samples, regs, strict=True):
            smp.registration = reg

    progress = Progress(log, "registering", len(train) + len(test), "scans")
    registered(train, train_b, rngs["registration"], progress)
    registered(test, test_b, rngs["registration"], progress)

    # the scaling study's extra training scans (module docstring): own streams, numbered after
    # the test subjects
    extra: list[HandSample] = []
    if n_extra or extra_poses:
        more_poses = sample_local_poses(extra_poses, rngs["extra_poses"], resolve=resolve)
        first_extra = n_train + len(test_ids)
        n_core_poses = int(sc.train_poses)
        blocks = [  # (subject ids, fit-identity indices, poses, pose ids)
            (
                range(n_train),
                range(n_train),
                more_poses,
                range(n_core_poses, n_core_poses + extra_poses),
            ),
            (
                range(first_extra, first_extra + n_extra),
                range(n_train, n_train + n_extra),
                np.concatenate([train_poses, more_poses]) if extra_poses else train_poses,
                range(n_core_poses + extra_poses),
            ),
        ]
        extra_b = []
        for subjects, idx, lps, pose_ids in blocks:
            if not len(subjects) or not len(lps):
                continue
            got, b = posed_samples(
                subjects,
                [fit_ids[i] for i in idx],
                [rest[i] for i in idx],
                fit_betas[list(idx)],
                lps,
                rngs["extra_globals"],
                bool(sc.global_rotation),
                pose_ids,
            )
            extra += got
            extra_b.append(b)
        log.info("scanning and registering %d extra train scans", len(extra))
        progress = Progress(log, "scanning the extra train scans", len(extra), "scans")
        for smp in extra:
            smp.scan = scan_surface(
                smp.vertices, true_model.faces, smp.keypoints, rngs["extra_scans"], scanner
            )
            progress.advance()
        progress = Progress(log, "registering the extra train scans", len(extra), "scans")
        registered(extra, np.concatenate(extra_b), rngs["extra_registration"], progress)
    return World(
        template,
        true_model,
        mt,
        model,
        train,
        test,
        sequences,
        freihand,
        test_rest,
        rest[:n_train],
        freihand_model,
        extra,
    )


def _sequences(
    cfg,
    true_model,
    layer,
    mt,
    rng,
    n_train,
    fit_ids,
    rest,
    fit_betas,
    test_ids,
    test_rest,
    test_betas,
) -> dict[str, list[list[HandSample]]]:
    """YT3D-layout skeleton sequences: per split, sequences of frames between two key poses."""
    sequences = {}
    yc = cfg.yt3d
    resolve = pose_resolver(cfg, true_model)
    total = (int(yc.train_sequences) + int(yc.test_sequences)) * int(yc.frames)
    progress = Progress(log, "YT3D sequences", total, "frames posed and registered")
    for split, subjects, ids, rests, betas in (
        ("train", range(n_train), fit_ids[:n_train], rest[:n_train], fit_betas[:n_train]),
        ("test", range(n_train, n_train + len(test_ids)), test_ids, test_rest, test_betas),
    ):
        seqs = []
        for q in range(int(yc[f"{split}_sequences"])):
            s = q % len(rests)
            key = sample_local_poses(2, rng, resolve=resolve)
            alphas = np.linspace(0, 1, int(yc.frames))
            lps = np.stack([(1 - a) * key[0] + a * key[1] for a in alphas])
            if resolve is not None:  # a frame between two resolved keys can cross again
                lps = resolve(lps)
            go0 = random_global_rotations(1, rng, True)[0]
            frames = []
            for f, (a, lp) in enumerate(zip(alphas, lps, strict=True)):
                go = go0 * (1 - 0.3 * a)
                v, k, mp = true_model.pose(
                    rests[s][0], rests[s][1], lp, go, np.zeros(3), ids[s].compliance
                )
                frames.append(HandSample(subjects[s], f, v, k, mp, np.zeros(3), local_pose=lp))
            register(
                layer,
                frames,
                np.repeat(betas[s : s + 1], len(frames), 0),
                mt,
                int(cfg.model_fit.registration_iters),
            )
            progress.advance(len(frames))
            seqs.append(frames)
        sequences[split] = seqs
    return sequences


def image_hand_model(true_model: TrueHandModel, refine_iterations: int) -> TrueHandModel:
    """The world's true-hand model at a coarser Loop refinement, for images (the same template,
    identities and soft tissue; ``true_model`` itself at its own refinement)."""
    it, world_it = int(refine_iterations), int(true_model.refine_iterations)
    if not 0 <= it <= world_it:
        raise ValueError(
            f"refine_iterations of an image set: expected 0..{world_it} (world.refine_iterations)"
            f", got {it}"
        )
    if it == world_it:
        return true_model
    return TrueHandModel(true_model.template, refine_iterations=it, tissue=true_model.tissue)


def coarse_correspondence(mt: ModelTemplate, true_model: TrueHandModel, coarse: TrueHandModel):
    """(Vm, Vc) sparse: ``mt.correspondence`` (on ``true_model``'s vertices) applied to the
    Loop refinement of ``coarse``'s vertices up to ``true_model``'s: the model template's
    surface points on a coarser true hand."""
    steps = int(true_model.refine_iterations) - int(coarse.refine_iterations)
    up, faces = loop_subdivision_operator(coarse.faces, len(coarse.rest_vertices), steps)
    if not np.array_equal(faces, true_model.faces):  # pragma: no cover - one template
        raise ValueError("coarse_correspondence: the two models have different templates")
    return (mt.correspondence @ up).tocsr()


def mirror_sample(s: HandSample) -> None:
    """Make ``s`` (a posed right hand and its registration, camera frame) the left hand that
    mirrors it, x -> -x, in place: vertices, keypoints, the registration's vertices, joints and
    trans mirrored, its axis-angle pose in the left convention of :class:`phrit.mano.ManoLayer`
    ``(rx, -ry, -rz)`` per joint (so ``layer(..., is_left=True)`` gives the mirrored vertices).
    Faces must be reversed to keep the left surface's normals outwards."""
    m = np.array([-1.0, 1.0, 1.0])
    s.vertices = s.vertices * m
    s.keypoints = s.keypoints * m
    s.transl = s.transl * m
    s.mano_pose = (s.mano_pose.reshape(-1, 3) * [1.0, -1.0, -1.0]).reshape(-1)
    reg = dict(s.registration)
    for key in ("v", "J_transformed", "trans"):
        if key in reg:
            reg[key] = reg[key] * m
    if "pose" in reg:
        reg["pose"] = (reg["pose"].reshape(-1, 3) * [1.0, -1.0, -1.0]).reshape(-1)
    s.registration = reg
    s.is_left = True


def left_sample(index: int, share: float) -> bool:
    """Whether FreiHAND sample ``index`` is a left hand: ``share`` of the samples, evenly spread
    (sample i is left iff floor((i + 1) share) > floor(i share); 0.5: every odd sample)."""
    return int(np.floor((index + 1) * share)) > int(np.floor(index * share))


#: FreiHAND samples are registered in chunks of this many: the batched LM's cost per sample
#: grows with the batch (778-vertex model, 60 iterations: 31 ms CPU per sample at 8-16,
#: 33 at 32, 143 at 128; one batch of 800 took minutes).
REGISTER_CHUNK = 32


def _freihand(
    cfg,
    true_model,
    layer,
    mt,
    rng,
    train_ids,
    train_rest,
    train_betas,
    test_ids,
    test_rest,
    test_betas,
) -> tuple[dict[str, list[HandSample]], TrueHandModel]:
    """FreiHAND-layout samples: split -> posed hands of random subjects, registered, a share of
    them mirrored into left hands (``freihand.left_share``); and their true-hand model.

    The true hands are built at ``freihand.refine_iterations`` (default: the world's): the
    same identities and poses at a coarser Loop refinement (a 128-pixel image cannot show the
    finer detail), registered at the model template's correspondence carried down to that
    refinement (:func:`coarse_correspondence`). Their keypoints do not depend on the
    refinement."""
    freihand = {}
    fc = cfg.freihand
    resolve = pose_resolver(cfg, true_model)
    model = image_hand_model(true_model, fc.get("refine_iterations", cfg.refine_iterations))
    if model is not true_model:
        mt = replace(mt, correspondence=coarse_correspondence(mt, true_model, model))
        train_rest = [model.shape(i) for i in train_ids]
        test_rest = [model.shape(i) for i in test_ids]
    share = float(fc.get("left_share", 0.0))
    if not 0.0 <= share <= 1.0:
        raise ValueError(f"world.freihand.left_share: expected a share in [0, 1], got {share}")
    for split, count in (("training", int(fc.training)), ("evaluation", int(fc.evaluation))):
        ids, rests, betas = (
            (train_ids, train_rest, train_betas)
            if split == "training"
            else (test_ids, test_rest, test_betas)
        )
        samples = []
        lps = sample_local_poses(count, rng, resolve=resolve)
        progress = Progress(log, f"FreiHAND {split} samples", count, "posed")
        for i in range(count):
            s = int(rng.integers(len(rests)))
            go = random_global_rotations(1, rng, True)[0]
            tr = np.array([0.0, 0.0, rng.uniform(0.45, 0.8)])
            v, k, mp = model.pose(rests[s][0], rests[s][1], lps[i], go, tr, ids[s].compliance)
            samples.append(HandSample(s, i, v, k, mp, tr, local_pose=lps[i]))
            samples[-1].registration = {"betas": betas[s]}
            progress.advance()
        progress = Progress(log, f"FreiHAND {split} samples", count, "registered")
        for c in range(0, len(samples), REGISTER_CHUNK):
            chunk = samples[c : c + REGISTER_CHUNK]
            register(
                layer,
                chunk,
                np.stack([s.registration["betas"] for s in chunk]),
                mt,
                int(cfg.model_fit.registration_iters),
            )
            progress.advance(len(chunk))
        for i, s in enumerate(samples):
            if left_sample(i, share):
                mirror_sample(s)
        freihand[split] = samples
    return freihand, model


__all__ = [
    "HandSample",
    "World",
    "coarse_correspondence",
    "fit_mano_model",
    "generate_world",
    "image_hand_model",
    "left_sample",
    "mirror_sample",
    "register",
]
