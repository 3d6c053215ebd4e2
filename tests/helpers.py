"""Helpers shared by the tests (not a test module; no test imports another test module).

- configs: the real Hydra configs composed tiny (``compose_world``, ``compose_train``, ...);
- an analytic flat right hand (``template``) and a small PHRIT network (``small_network``);
- shapes with analytic answers for the geometry and metrics tests (``sphere``, ``box``, ...);
- small valid MANO-format fields and hand-assembled hostile pickles (``model_fields``, ...);
- a small synthetic MANO-format model and random layer parameters (``make_model``, ...).

The fixtures that use them live in conftest.py.
"""

from __future__ import annotations

import contextlib
import math
import signal
import sys
import types
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp
import torch
import trimesh
from hydra import compose, initialize_config_dir

from phrit.conventions import FINGER_KEYPOINTS, MANO_PARENTS

if TYPE_CHECKING:
    from phrit.layer.model import PhritNetwork

# --- configs ---------------------------------------------------------------------------------
CONF_DIR = str(Path(__file__).resolve().parents[1] / "conf")

#: Overrides that shrink the default world to a few seconds' worth (same code path).
TINY_WORLD = [
    "world.refine_iterations=1",
    "world.model_fit.identities=12",
    "world.model_fit.poses_per_identity=4",
    "world.model_fit.registration_iters=30",
    "world.scans.train_subjects=2",
    "world.scans.train_poses=2",
    "world.scans.test_subjects=1",
    "world.scans.test_poses_per_subject=1",
    "world.scans.cameras=4",
    "world.scans.noise_std=0.0001",
    "world.registration.rounds=2",
    "world.registration.iters=3",
    "world.registration.num_points=500",
    "world.yt3d.train_sequences=1",
    "world.yt3d.test_sequences=2",
    "world.yt3d.frames=2",
    "world.freihand.training=2",
    "world.freihand.evaluation=1",
    "world.images.workers=1",
    "world.images.freihand.image_size=64",
    "world.images.freihand.versions=[gs,sample]",
    "world.images.dhm.train_poses=2",
    "world.images.dhm.test_poses=1",
    "world.images.dhm.frames_per_pose=1",
    "world.images.dhm.cameras=2",
    "world.images.dhm.width=96",
    "world.images.dhm.height=72",
    "world.images.dhm.scan_stride=1",  # every vertex: a dense enough scan to check the depth maps
    "world.audit.train_samples=2",
]


def compose_world(out_dir: Path, overrides: list[str] = ()):
    """The real ``make_world`` config with the tiny overrides and ``out_dir``."""
    with initialize_config_dir(version_base="1.3", config_dir=CONF_DIR):
        cfg = compose(
            config_name="make_world",
            overrides=[*TINY_WORLD, f"world.out_dir={out_dir}", *overrides],
        )
    return cfg.world


#: A few-second PHRIT training on the tiny world: tiny networks and samples, a few steps.
def tiny_train_overrides(world: Path, out_dir: Path) -> list[str]:
    return [
        "exp=phrit",
        f"data.root={world / 'scans'}",
        f"data.model_path={world / 'mano' / 'MANO_RIGHT.pkl'}",
        "data.batch_size=2",
        "data.num_val=1",
        "data.num_surface=256",
        "data.num_off_surface=16",
        "task.network.refnet.hidden=32",
        "task.network.refnet.layers=3",
        "task.network.refnet.skip_in=[2]",
        "task.network.deformnet.hidden=16",
        "task.network.deformnet.stages=2",
        "task.network.bone_encoder.hidden=16",
        "task.sampling.cap=16",
        "task.sampling.mano_cap=8",
        "task.sampling.num_off=128",
        "task.sampling.pool_size=2000",
        "task.warmup.steps=20",
        "task.warmup.num_points=256",
        "task.validation.resolution=24",
        "task.evaluation.resolution=24",
        "task.evaluation.fit_steps=2",
        "task.evaluation.keypoint_fit.steps=3",
        "task.evaluation.keypoint_fit.fit_resolution=24",
        "trainer.max_steps=4",
        "trainer.check_val_every_n_epoch=2",
        "trainer.log_every_n_steps=1",
        "callbacks.model_checkpoint.every_n_train_steps=2",
        "~callbacks.rich_progress_bar",
        f"hydra.run.dir={out_dir}",
    ]


def compose_train(world: Path, out_dir: Path, overrides: list[str] = ()):
    """The real ``train`` config, tiny, with ``${hydra:...}`` resolvable (as under @hydra.main)."""
    return compose_config("train", [*tiny_train_overrides(world, out_dir), *overrides], out_dir)


#: A few-second NASA / HALO training on the tiny world (its scans have holes, so occupancy is
#: labelled against the registrations).
def tiny_occupancy_overrides(world: Path, out_dir: Path, exp: str) -> list[str]:
    return [
        f"exp={exp}",
        f"data.root={world / 'scans'}",
        f"data.model_path={world / 'mano' / 'MANO_RIGHT.pkl'}",
        "data.batch_size=2",
        "data.num_val=1",
        "data.num_points=128",
        "data.pool_size=1024",
        "task.network.hidden=32",
        "task.network.layers=3",
        "task.optimizer.lr=1e-2",
        "trainer.max_steps=80",
        "trainer.check_val_every_n_epoch=10",
        "trainer.log_every_n_steps=1",
        "~callbacks.rich_progress_bar",
        f"hydra.run.dir={out_dir}",
    ]


#: A few-second image-head training on the tiny world: 64² crops, an eighth-width ResNet-18,
#: small heatmaps, a few steps; ``checkpoint`` the PHRIT layer's.
def tiny_image_overrides(world: Path, out_dir: Path, exp: str, checkpoint: Path) -> list[str]:
    dataset = exp.split("_", 1)[0]
    return [
        f"exp={exp}",
        f"data.root={world / dataset}",
        "data.crop_size=64",
        "data.batch_size=2",
        "data.val_samples=1",
        f"task.mano_model={world / 'mano' / 'MANO_RIGHT.pkl'}",
        f"task.phrit_checkpoint={checkpoint}",
        "task.phrit_resolution=24",
        "task.backbone.width=0.125",
        "task.pose.deconv=[16,16,16]",
        "task.pose.depth_bins=16",
        "task.losses.chamfer_points=256",
        "task.losses.depth_points=128",
        "trainer.max_steps=2",
        "trainer.val_check_interval=2",
        "trainer.log_every_n_steps=1",
        "~callbacks.rich_progress_bar",
        f"hydra.run.dir={out_dir}",
    ]


def compose_config(config_name: str, overrides: list[str], out_dir: Path):
    """Any top-level config with ``${hydra:...}`` resolvable (as under @hydra.main)."""
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import open_dict

    with initialize_config_dir(version_base="1.3", config_dir=CONF_DIR):
        cfg = compose(config_name=config_name, overrides=overrides, return_hydra_config=True)
    cfg.hydra.runtime.output_dir = str(out_dir)
    HydraConfig.instance().set_config(cfg)
    with open_dict(cfg):
        del cfg.hydra
    return cfg


def save_task_checkpoint(task, path: Path) -> Path:
    """``task`` written as Lightning writes a training checkpoint (hyper-parameters, weights,
    the version key), without training: what ``<Task>.load_from_checkpoint`` reads."""
    import lightning
    import torch

    torch.save(
        {
            "hyper_parameters": dict(task.hparams),
            "state_dict": task.state_dict(),
            "pytorch-lightning_version": lightning.__version__,
        },
        path,
    )
    return path


def tiny_phrit_checkpoint(world: Path, out_dir: Path, overrides: list[str] = ()) -> Path:
    """An untrained PHRIT task of the tiny training config (2 identities) written as a
    training checkpoint: ``out_dir/tiny.ckpt``."""
    import torch

    from phrit.cli.train import build_task

    torch.manual_seed(0)
    cfg = compose_train(world, out_dir, ["task.num_identities=2", *overrides])
    return save_task_checkpoint(build_task(cfg.task), out_dir / "tiny.ckpt")


# --- the analytic hand --------------------------------------------------------------------
PALMAR_ANGLES = np.radians([50.0, 12.0, 0.0, -11.0, -23.0])  # from -y towards +x (thumb side)
FINGER_ANGLES = np.radians([40.0, 12.0, 0.0, -11.0, -23.0])
PALMAR_LEN = np.array([0.035, 0.090, 0.088, 0.082, 0.078])
FINGER_LEN = np.array(
    [
        [0.040, 0.032, 0.028],
        [0.045, 0.025, 0.022],
        [0.050, 0.030, 0.024],
        [0.047, 0.028, 0.023],
        [0.037, 0.020, 0.020],
    ]
)
PALM_NORMAL = np.array([0.0, 0.0, -1.0])  # out of the palm of this right hand


def direction(angle: float) -> np.ndarray:
    return np.array([np.sin(angle), -np.cos(angle), 0.0])


def template() -> np.ndarray:
    """Flat open right hand (21, 3), metres."""
    kp = np.zeros((21, 3))
    for f in range(5):
        kp[FINGER_KEYPOINTS[f, 0]] = PALMAR_LEN[f] * direction(PALMAR_ANGLES[f])
        d = direction(FINGER_ANGLES[f])
        for lv in range(3):
            kp[FINGER_KEYPOINTS[f, lv + 1]] = kp[FINGER_KEYPOINTS[f, lv]] + FINGER_LEN[f, lv] * d
    return kp


# --- a small PHRIT network -------------------------------------------------------------------
SMALL = dict(
    refnet=dict(hidden=32, layers=3, skip_in=[2], sphere_radius=0.03),
    deformnet=dict(hidden=16, stages=2),
    bone_encoder=dict(hidden=16),
)


def untrained_image_checkpoint(world: Path, out: Path) -> Path:
    """An untrained image task (``freihand_mano``: the mano head) of the tiny config, saved as
    ``out/last.ckpt``."""
    from phrit.cli.train import build_task

    overrides = tiny_image_overrides(world, out, "freihand_mano", out / "none.ckpt")
    task = build_task(compose_config("train", overrides, out).task)
    return save_task_checkpoint(task, out / "last.ckpt")


def small_network(world, **kw) -> PhritNetwork:
    """A small PHRIT network on ``world``'s MANO model (3 identities, fresh weights)."""
    from phrit.formats.mano_model import load_mano_model
    from phrit.layer.model import PhritNetwork, template_keypoints

    m = load_mano_model(world / "mano" / "MANO_RIGHT.pkl")
    kp = template_keypoints(m.v_template, m.J_regressor, m.tip_vertex_ids)
    return PhritNetwork(m.v_template, m.f, m.weights, kp, num_identities=3, **{**SMALL, **kw})


def randomise_deformations(net: PhritNetwork, scale: float = 0.05) -> None:
    """Fresh DeformNets are the identity (zero last layers); give them a small real effect."""
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for deform in (net.deform, net.inv_deform):
            for stage in deform.stages:
                stage.weights[-1].copy_(scale * torch.randn(stage.weights[-1].shape, generator=g))


def deformed_layer(world):
    """``(network, layer)``: :func:`small_network` on ``world`` with DeformNets of a real effect
    (:func:`randomise_deformations`, scale 0.3) and its layer at 48³ (node mesh 24³)."""
    import warnings

    from phrit.layer.model import HandModel

    torch.manual_seed(0)
    net = small_network(world)
    randomise_deformations(net, scale=0.3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # torch's "sparse CSR is beta" notice
        return net, HandModel.from_network(net, resolution=48, node_resolution=24)


def posed_hands(net: PhritNetwork, n: int = 3, seed: int = 0) -> torch.Tensor:
    """(n, 21, 3) right hands: the network's canonical keypoints jittered by 4 mm, rotated by
    0.7, 1.4, ... rad about random axes and moved by ~5 cm (the layers' test inputs)."""
    g = torch.Generator().manual_seed(seed)
    out = []
    for i in range(n):
        rot = torch_rotation(torch.randn(3, generator=g).tolist(), 0.7 * (i + 1))
        kp = net.canonical_keypoints + 0.004 * torch.randn(21, 3, generator=g)
        out.append(kp @ rot.T + 0.05 * torch.randn(3, generator=g))
    return torch.stack(out)


# --- shapes with analytic answers ------------------------------------------------------------
def sphere(radius: float = 1.0, subdivisions: int = 3) -> tuple[np.ndarray, np.ndarray]:
    s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(s.vertices), np.asarray(s.faces)


def box(extents=(1.0, 1.0, 1.0), shift=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    b = trimesh.creation.box(extents=extents)
    return np.asarray(b.vertices) + np.asarray(shift), np.asarray(b.faces)


def grid(spacing: float = 0.05, n: int = 4) -> np.ndarray:
    """(n^3, 3) points on a cubic lattice: nearest neighbours are `spacing` apart."""
    ax = np.arange(n) * spacing
    return np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), axis=-1).reshape(-1, 3)


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def directions(n: int, rng: np.random.Generator) -> np.ndarray:
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


# --- MANO-format fields and hostile pickles --------------------------------------------------
ROOT_PARENT = 4294967295  # the real MANO_RIGHT.pkl's root parent


def model_fields(nv: int = 12, seed: int = 0) -> dict:
    """A valid (tiny) MANO-format model dict: rows of weights and J_regressor sum to 1."""
    rng = np.random.default_rng(seed)
    weights = rng.random((nv, 16))
    weights /= weights.sum(1, keepdims=True)
    reg = rng.random((16, nv)) * (rng.random((16, nv)) < 0.5)
    reg[:, 0] += 1e-3  # no all-zero row
    reg /= reg.sum(1, keepdims=True)
    return {
        "v_template": rng.normal(size=(nv, 3)) * 0.05,
        "f": rng.integers(0, nv, size=(2 * nv, 3)).astype(np.uint32),
        "weights": weights,
        "J_regressor": sp.csc_matrix(reg),
        "kintree_table": np.stack([np.r_[ROOT_PARENT, MANO_PARENTS[1:]], np.arange(16)]),
        "shapedirs": rng.normal(size=(nv, 3, 10)) * 1e-3,
        "posedirs": rng.normal(size=(nv, 3, 135)) * 1e-3,
        "hands_components": rng.normal(size=(45, 45)),
        "hands_mean": rng.normal(size=45) * 0.1,
        "J": rng.normal(size=(16, 3)) * 0.05,
        "bs_style": "lbs",
        "bs_type": "lrotmin",
    }


def registration_fields(nv: int = 12, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    return {
        "pose": rng.normal(size=48) * 0.2,
        "betas": rng.normal(size=10),
        "trans": rng.normal(size=3) * 0.1,
        "v": rng.normal(size=(nv, 3)) * 0.05,
        "J_transformed": rng.normal(size=(16, 3)) * 0.05,
        "ncomps": 0,
        "model_name": "MANO_RIGHT.pkl",
    }


@contextlib.contextmanager
def time_limit(seconds: float) -> Iterator[None]:
    """Fail (TimeoutError) if the block runs longer than ``seconds`` (Python code only)."""

    def _alarm(signum, frame):
        raise TimeoutError(f"took longer than {seconds} s")

    old = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _memo(k: int, op: str) -> bytes:
    """BINPUT / BINGET (k < 256) or LONG_BINPUT / LONG_BINGET."""
    if k < 256:
        return (b"q" if op == "put" else b"h") + bytes([k])
    return (b"r" if op == "put" else b"j") + k.to_bytes(4, "little")


def shared_tuple_key_pickle(levels: int = 60) -> bytes:
    """``{t: 1}`` with ``t = (t', t')`` ``levels`` deep: hashing ``t`` visits 2**levels tuples."""
    out = b"\x80\x02}" + b")" + _memo(0, "put") + b"0"  # 0: POP
    for k in range(levels):
        out += _memo(k, "get") + _memo(k, "get") + b"\x86" + _memo(k + 1, "put") + b"0"
    return out + _memo(levels, "get") + b"K\x01s."


def deep_list_pickle(depth: int) -> bytes:
    """``[[[...]]]`` ``depth`` lists deep (no recursion needed to write or load it)."""
    return b"\x80\x02" + b"]" * depth + b"a" * (depth - 1) + b"."


# --- a small synthetic MANO-format model (16 joints along MANO's kinematic tree) ----------
NUM_BETAS = 10


def make_model(seed: int = 0, verts_per_joint: int = 20, with_tips: bool = True):
    """A random MANO-format right hand: 16 joints on five fingers (MANO order), vertices
    scattered around the joints and bones, weights ~ softmax of distance (rows sum to 1), a
    sparse J_regressor whose rows are convex combinations of nearby vertices, S=10 shapedirs,
    posedirs, orthonormal hands_components and a non-zero hands_mean."""
    rng = np.random.default_rng(seed)
    # Joint positions (m): wrist at 0, fingers along +y, spread in x; MANO order
    # index, middle, pinky, ring (3 each), thumb.
    base_x = {"index": 0.025, "middle": 0.005, "pinky": -0.035, "ring": -0.015}
    joints = [np.zeros(3)]
    for finger in ("index", "middle", "pinky", "ring"):
        for level in range(3):
            joints.append(np.array([base_x[finger], 0.08 + 0.03 * level, 0.0]))
    for level in range(3):
        joints.append(np.array([0.035 + 0.015 * level, 0.02 + 0.025 * level, 0.005]))
    joints = np.asarray(joints)
    nv = 16 * verts_per_joint + 5
    # Vertices: along each segment (joint -> child, or a stub for the last level / palm)
    verts = []
    owner = []
    for j in range(16):
        children = np.flatnonzero(MANO_PARENTS == j)
        end = (
            joints[children].mean(0)
            if len(children)
            else joints[j] + (joints[j] - joints[MANO_PARENTS[j]]) * 0.8
        )
        t = rng.uniform(0.0, 1.0, size=(verts_per_joint, 1))
        pts = joints[j] + t * (end - joints[j]) + rng.normal(0, 0.006, (verts_per_joint, 3))
        verts.append(pts)
        owner += [j] * verts_per_joint
    # Tips: one vertex beyond each last-level joint (thumb, index, middle, ring, pinky).
    tip_joints = [15, 3, 6, 12, 9]
    for j in tip_joints:
        verts.append((joints[j] + 0.02 * np.array([0.0, 1.0, 0.0]))[None])
        owner.append(j)
    v_template = np.concatenate(verts)
    tip_ids = np.arange(16 * verts_per_joint, nv)
    # Skinning weights: softmax of -distance to the joints, sharpened; rows sum to 1.
    d = np.linalg.norm(v_template[:, None] - joints[None], axis=-1)
    logits = -d / 0.006
    logits[np.arange(nv), owner] += 2.0
    w = np.exp(logits - logits.max(1, keepdims=True))
    w /= w.sum(1, keepdims=True)
    # Sparse regressor: each joint = convex combination of 6 of the nearest vertices.
    rows, cols, vals = [], [], []
    for j in range(16):
        near = np.argsort(np.linalg.norm(v_template - joints[j], axis=1))[:6]
        c = rng.uniform(0.5, 1.5, size=6)
        rows += [j] * 6
        cols += near.tolist()
        vals += (c / c.sum()).tolist()
    j_reg = sp.csc_matrix((vals, (rows, cols)), shape=(16, nv))
    faces = rng.integers(0, nv, size=(2 * nv, 3))
    kintree = np.stack([MANO_PARENTS, np.arange(16)]).astype(np.int64)
    kintree[0, 0] = 4294967295  # as in the MANO pickles
    comps, _ = np.linalg.qr(rng.normal(size=(45, 45)))
    return SimpleNamespace(
        v_template=v_template,
        f=faces,
        weights=w,
        J_regressor=j_reg,
        kintree_table=kintree,
        shapedirs=rng.normal(0, 2e-3, size=(nv, 3, NUM_BETAS)),
        posedirs=rng.normal(0, 2e-3, size=(nv, 3, 135)),
        hands_components=comps,
        hands_mean=rng.normal(0, 0.15, size=45),
        J=joints,
        bs_style="lbs",
        bs_type="lrotmin",
        tip_vertex_ids=tip_ids if with_tips else None,
    )


def rand_params(batch: int, seed: int, scale: float = 0.3, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    return {
        "global_orient": torch.randn(batch, 3, generator=g, dtype=dtype),
        "hand_pose": scale * torch.randn(batch, 45, generator=g, dtype=dtype),
        "betas": torch.randn(batch, NUM_BETAS, generator=g, dtype=dtype),
        "transl": 0.1 * torch.randn(batch, 3, generator=g, dtype=dtype),
    }


def rotation_about_axis(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def torch_rotation(axis, angle) -> torch.Tensor:
    """Rodrigues' rotation matrix (3, 3), float32, about ``axis`` by ``angle`` radians."""
    a = torch.as_tensor(axis, dtype=torch.float32)
    a = a / a.norm()
    k = torch.tensor([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return torch.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def tiny_scan_batch(world: Path) -> dict:
    """The first training batch of the tiny world's scans: 2 scans, 256 surface and 8
    off-surface points each (:class:`phrit.data.scans.ScanDataModule`)."""
    from phrit.data.scans import ScanDataModule

    dm = ScanDataModule(
        str(world / "scans"),
        str(world / "mano" / "MANO_RIGHT.pkl"),
        batch_size=2,
        num_surface=256,
        num_off_surface=8,
    )
    dm.setup("fit")
    return next(iter(dm.train_dataloader()))


def fake_chumpy(monkeypatch) -> tuple[type, type]:
    """Install a stand-in ``chumpy`` package whose classes pickle like chumpy's.

    chumpy's ``Ch.__getstate__`` returns its ``__dict__`` minus ``_parents``/``_cache``; a plain
    ``Ch`` keeps its array in ``x``, a ``reordering.Select`` its source in ``a`` plus ``idxs``
    and ``preferred_shape``. Objects pickle by reference to ``chumpy.ch.Ch`` etc.
    """
    pkg = types.ModuleType("chumpy")
    ch_mod = types.ModuleType("chumpy.ch")
    re_mod = types.ModuleType("chumpy.reordering")

    class Ch:
        def __init__(self, x):
            self.x = np.asarray(x, dtype=np.float64)
            self._dirty_vars = {"x"}
            self._itr = None
            self._depends_on_deps = {}
            self._make_dense = False
            self._make_sparse = False
            self._parents = object()  # not picklable state, dropped as chumpy does
            self._cache = {"r": None}

        def __getstate__(self):
            state = dict(self.__dict__)
            del state["_parents"], state["_cache"]
            return state

    class Select(Ch):
        def __init__(self, a, idxs, preferred_shape):
            self.a = a
            self.idxs = np.asarray(idxs)
            self.preferred_shape = preferred_shape
            self._dirty_vars = set()
            self._parents = object()
            self._cache = {}

    Ch.__module__, Ch.__qualname__ = "chumpy.ch", "Ch"
    Select.__module__, Select.__qualname__ = "chumpy.reordering", "Select"
    ch_mod.Ch, re_mod.Select = Ch, Select
    pkg.ch, pkg.reordering = ch_mod, re_mod
    for name, mod in (("chumpy", pkg), ("chumpy.ch", ch_mod), ("chumpy.reordering", re_mod)):
        monkeypatch.setitem(sys.modules, name, mod)
    return Ch, Select
