"""Shared fixtures: a tiny open hand world built once per test session from the real config."""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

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


@pytest.fixture(scope="session")
def tiny_world(tmp_path_factory) -> Path:
    """Build the tiny world once; returns its root folder."""
    from phrit.world.build import build

    out = tmp_path_factory.mktemp("world") / "world"
    build(compose_world(out))
    return out


#: A few-second PHRIT training on the tiny world: tiny networks and samples, a few steps.
def tiny_train_overrides(world: Path, out_dir: Path) -> list[str]:
    return [
        "exp=mano",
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


@pytest.fixture(scope="session")
def trained_run(tiny_world, tmp_path_factory) -> dict:
    """One tiny training + test run; returns ``train()``'s result (``log_dir``, ``metrics``)."""
    from phrit.train import train

    out = tmp_path_factory.mktemp("train")
    return train(compose_train(tiny_world, out))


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
        "data.label_mesh=registration",
        "task.network.hidden=32",
        "task.network.layers=3",
        "task.optimizer.lr=1e-2",
        "trainer.max_steps=80",
        "trainer.check_val_every_n_epoch=10",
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


@pytest.fixture(scope="session")
def bench_dir(tiny_world, trained_run, tmp_path_factory) -> Path:
    """``make bench-yt3d``'s layout, tiny: <dir>/{phrit,nasa,halo,halo_kp} trained runs."""
    from phrit.train import train

    root = tmp_path_factory.mktemp("bench")
    (root / "phrit").symlink_to(Path(trained_run["log_dir"]).resolve(), target_is_directory=True)
    for exp in ("nasa", "halo", "halo_kp"):
        out = root / exp
        train(compose_config("train", tiny_occupancy_overrides(tiny_world, out, exp), out))
    return root


def save_task_checkpoint(task, path: Path) -> Path:
    """``task`` written as Lightning writes a training checkpoint (hyper-parameters, weights,
    the version key), without training: what ``<Task>.load_from_checkpoint`` reads."""
    import lightning
    import torch

    torch.save({"hyper_parameters": dict(task.hparams), "state_dict": task.state_dict(),
                "pytorch-lightning_version": lightning.__version__}, path)  # fmt: skip
    return path


def tiny_phrit_checkpoint(world: Path, out_dir: Path, overrides: list[str] = ()) -> Path:
    """An untrained PHRIT task of the tiny training config (2 identities) written as a
    training checkpoint: ``out_dir/tiny.ckpt``."""
    import torch

    from phrit.train import build_task

    torch.manual_seed(0)
    cfg = compose_train(world, out_dir, ["task.num_identities=2", *overrides])
    return save_task_checkpoint(build_task(cfg.task), out_dir / "tiny.ckpt")
