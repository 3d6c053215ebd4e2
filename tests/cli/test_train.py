"""`make train` end to end on the tiny world, the configs (ablations, trainers), resume (also
after a kill), DDP (phrit.cli.train)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import lightning as L
import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from phrit.cli.train import train
from phrit.tasks.hand_model import HandModelTask
from tests.helpers import CONF_DIR, compose_train

CONF = Path(CONF_DIR)

TERMS = ("sdf", "normal", "cycle", "mano", "regu", "off_surface", "igr")


def _events(log_dir: str) -> EventAccumulator:
    ea = EventAccumulator(log_dir, size_guidance={"scalars": 0, "images": 0, "tensors": 0})
    ea.Reload()
    return ea


def test_training_logs_checkpoints_and_test_metrics(trained_run):
    log_dir = Path(trained_run["log_dir"])
    assert (log_dir / "checkpoints" / "last.ckpt").is_file()
    ea = _events(str(log_dir))
    scalars = set(ea.Tags()["scalars"])
    for term in (*TERMS, "loss"):
        assert f"train/{term}" in scalars and f"val/{term}" in scalars, term
    assert "lr-Adam" in scalars
    assert {"val/v2s_scan_to_recon_mm", "val/v2s_recon_to_scan_mm"} <= scalars
    assert "val/hand_0_render" in ea.Tags()["images"]
    assert "val/canonical_render" in ea.Tags()["images"]
    # meshes are stored by the mesh plugin as tensors (vertices / faces)
    tensors = set(ea.Tags()["tensors"])
    assert any(t.startswith("val/canonical_mesh") for t in tensors)
    assert any(t.startswith("val/hand_0") for t in tensors)
    assert list((log_dir / "renders").glob("val_hand_0_render_step*.png"))

    result = json.loads((log_dir / "test_metrics.json").read_text())
    assert set(result["summary"]) == {"train", "test"}
    for split, block in result["summary"].items():
        for method in ("phrit", "lbs"):
            assert all(v >= 0 for v in block[method].values()), (split, method)
    # the test scans are also fitted keypoints + γ (the training scans keep their own γ)
    test_block = result["summary"]["test"]
    assert "phrit_fit" in test_block and "phrit_fit" not in result["summary"]["train"]
    assert test_block["phrit_fit"] != test_block["phrit"]
    assert all(math.isfinite(v) and v >= 0 for v in test_block["phrit_fit"].values())
    assert "keypoints + γ fitted" in (log_dir / "test_metrics.md").read_text()
    # the LBS row is the registration itself: far below a 4-step PHRIT
    train_block = result["summary"]["train"]
    assert train_block["lbs"]["v2s_scan_to_recon_mm"] < train_block["phrit"]["v2s_scan_to_recon_mm"]
    assert "| train (" in (log_dir / "test_metrics.md").read_text()
    # the tiny world has true surfaces (data.truth_root=auto): scored against them too, and
    # the registration is closer to the truth than a 4-step PHRIT
    for block in result["summary"].values():
        for method in ("phrit", "lbs"):
            assert {"v2s_recon_to_true_mm", "v2s_true_to_recon_mm"} <= block[method].keys()
    lbs, phrit = train_block["lbs"], train_block["phrit"]
    assert lbs["v2s_true_to_recon_mm"] < phrit["v2s_true_to_recon_mm"]
    assert "V2S true→recon" in (log_dir / "test_metrics.md").read_text()


def test_learning_rate_halves_at_the_milestones(trained_run):
    ea = _events(trained_run["log_dir"])
    lrs = [e.value for e in ea.Scalars("lr-Adam")]
    # 4 steps, milestones at 25 % and 50 %: lr 5e-4 -> 2.5e-4 -> 1.25e-4
    assert lrs[0] == pytest.approx(5e-4)
    assert lrs[-1] == pytest.approx(1.25e-4)


def test_resume_from_last_checkpoint(trained_run, tiny_world, tmp_path):
    ckpt = Path(trained_run["log_dir"]) / "checkpoints" / "last.ckpt"
    cfg = compose_train(
        tiny_world, tmp_path, [f"ckpt_path={ckpt}", "trainer.max_steps=6", "test=false"]
    )
    train(cfg)
    state = torch.load(tmp_path / "checkpoints" / "last.ckpt", weights_only=True)
    assert state["global_step"] == 6


def _compose(overrides):
    with initialize_config_dir(version_base="1.3", config_dir=CONF_DIR):
        return compose(config_name="train", overrides=overrides)


def test_ablations_are_configs():
    full = _compose(["exp=phrit"])
    assert full.tag == "full" and full.task.normal_term is True
    no_enorm = _compose(["exp=phrit", "ablation=no_enorm"])
    assert no_enorm.tag == "no_enorm" and no_enorm.task.normal_term is False
    assert no_enorm.task.weights == full.task.weights  # the switch, not a zero weight
    no_skip = _compose(["exp=phrit", "ablation=no_skip"])
    assert no_skip.task.network.deformnet.form == "holistic"
    plus = _compose(["exp=phrit", "ablation=mano_plus"])
    assert plus.task.correspondence._target_.endswith("barycentric_correspondences")
    assert plus.task.correspondence.factor == 10


def test_no_skip_has_the_same_depth():
    from phrit.nets import DeformNet

    full = _compose(["exp=phrit"]).task.network.deformnet
    holistic = _compose(["exp=phrit", "ablation=no_skip"]).task.network.deformnet
    a, b = DeformNet(**full), DeformNet(**holistic)
    assert a.num_linear_layers == b.num_linear_layers == full.stages * full.layers_per_stage
    assert len(a.stages) == full.stages and len(b.stages) == 1


def test_scaling_points_name_their_world_steps_and_sizes():
    """conf/scaling/: each point trains on its world for its steps; the worlds it names are
    conf/world/scaling_*.yaml's (the default world plus extra training subjects / poses)."""
    points = sorted(p.stem for p in (CONF / "scaling").glob("*.yaml"))
    assert {"s6_2k", "s6_8k", "s12_8k", "s24_8k", "s24_32k", "s24_8k_wide"} <= set(points)
    base = _compose(["exp=phrit"])
    for point in points:
        cfg = _compose(["exp=phrit", f"scaling={point}"])
        assert cfg.tag == f"scaling_{point}"
        steps = int(point.split("_")[1].rstrip("k")) * 1000
        assert cfg.trainer.max_steps == steps, point
        # the study keeps the paper's E_cycle, which its first points were trained with
        assert cfg.task.cycle == "part" and base.task.cycle == "blend", point
        world = OmegaConf.to_container(cfg.paths)["world"].rsplit("/", 1)[1]
        name = point.split("_")[0]
        extra = {"s6": 0, "s12": 6, "s12p12": 6, "s24": 18}[name]
        if extra == 0:
            assert world == "world"
            continue
        with initialize_config_dir(version_base="1.3", config_dir=CONF_DIR):
            overrides = [f"world={world.removeprefix('world-')}"]
            wcfg = compose(config_name="make_world", overrides=overrides).world
        assert wcfg.scans.extra_train_subjects == extra and wcfg.scans.train_subjects == 6
        assert wcfg.scans.extra_train_poses == (6 if "p12" in name else 0)
        out_dir = OmegaConf.to_container(wcfg, resolve=False)["out_dir"]
        assert out_dir.endswith(f"/data/{world}") and wcfg.images.enabled is False
        wide = cfg.task.network.refnet.hidden != base.task.network.refnet.hidden
        assert wide == point.endswith("_wide"), point


def test_trainer_configs_compose():
    for name, want in (("cpu", "cpu"), ("gpu", "gpu"), ("ddp", "gpu"), ("ddp_sim", "cpu")):
        cfg = _compose(["exp=phrit", f"trainer={name}"])
        assert cfg.trainer.accelerator == want
        assert cfg.trainer.inference_mode is False
    assert _compose(["trainer=ddp"]).trainer.strategy == "ddp"
    paper = _compose(["exp=phrit", "size=paper"])
    assert paper.trainer.accelerator == "gpu" and paper.data.batch_size == 32
    assert paper.trainer.max_epochs == 1000 and paper.trainer.max_steps == -1
    assert paper.task.network.refnet.hidden == 256
    assert OmegaConf.to_container(paper.paths)["world"].endswith("/data/world-full")
    # the size keeps a trainer chosen on the command line (here DDP) and sets its scale
    ddp = _compose(["exp=phrit", "size=paper", "trainer=ddp"])
    assert ddp.trainer.strategy == "ddp" and ddp.trainer.max_epochs == 1000


@pytest.mark.parametrize(
    ("exp", "frames", "shape_code"),
    [
        ("nasa", "ground_truth", False),
        ("halo", "ground_truth", True),
        ("halo_kp", "keypoints", True),
    ],
)
def test_baseline_configs_compose_at_cpu_and_paper_scale(exp, frames, shape_code):
    cpu = _compose([f"exp={exp}"])
    assert cpu.task._target_ == "phrit.tasks.occupancy.OccupancyTask"
    assert cpu.data._target_ == "phrit.data.occupancy.OccupancyDataModule"
    assert (cpu.task.network.frames, cpu.task.network.shape_code) == (frames, shape_code)
    assert cpu.trainer.accelerator == "cpu" and cpu.trainer.max_steps == 1500
    assert cpu.test is False  # scored by the skeleton-driven benchmark instead
    paper = _compose([f"exp={exp}", "size=paper"])
    assert paper.trainer.accelerator == "gpu" and paper.trainer.max_steps == -1
    assert paper.data.batch_size == 32 and paper.task.network.hidden == 128
    assert paper.task.network.frames == frames  # the size keeps the baseline's design
    assert OmegaConf.to_container(paper.paths)["world"].endswith("/data/world-full")
    assert OmegaConf.to_container(paper.data)["root"] == "${paths.world}/scans"


@pytest.mark.slow
def test_ddp_sim_trains_on_two_cpu_processes(tiny_world, tmp_path):
    cfg = compose_train(tiny_world, tmp_path, ["trainer=ddp_sim", "test=false"])
    train(cfg)
    state = torch.load(tmp_path / "checkpoints" / "last.ckpt", weights_only=True)
    assert state["global_step"] == 4


@pytest.mark.parametrize(
    "launcher, key, value", [("slurm", "gpus_per_node", 1), ("joblib", "n_jobs", 2)]
)
def test_launcher_configs_compose(launcher, key, value):
    with initialize_config_dir(version_base="1.3", config_dir=CONF_DIR):
        cfg = compose(
            config_name="train",
            overrides=["exp=phrit", f"launcher={launcher}"],
            return_hydra_config=True,
        )
    assert cfg.hydra.launcher[key] == value
    assert "Launcher" in cfg.hydra.launcher._target_


@pytest.mark.parametrize("ablation", ["no_enorm", "no_skip", "mano_plus"])
def test_every_ablation_trains_the_model_it_names(ablation, tiny_world, tmp_path):
    """Each ablation trains and its checkpoint holds what the ablation changes: the terms of
    the loss (E_norm), the DeformNets' form (skip connections), the E_mano correspondences."""
    cfg = compose_train(
        tiny_world, tmp_path, [f"ablation={ablation}", "trainer.max_steps=2", "test=false"]
    )
    metrics = train(cfg)["metrics"]
    assert math.isfinite(float(metrics["train/loss"]))
    assert ("train/normal" in metrics) == (ablation != "no_enorm")
    assert "train/sdf" in metrics and "train/mano" in metrics
    task = HandModelTask.load_from_checkpoint(tmp_path / "checkpoints" / "last.ckpt")
    net, stages = task.network, cfg.task.network.deformnet.stages
    want = ("holistic", 1) if ablation == "no_skip" else ("skip", stages)
    assert (net.deform.form, len(net.deform.stages)) == want
    assert (net.inv_deform.form, len(net.inv_deform.stages)) == want
    n_template = len(net.template_vertices)
    n_corr = len(task.correspondences.parts)
    # E_mano: one correspondence per template vertex; E_mano+: 10 barycentric points per vertex
    assert n_corr == (10 * n_template if ablation == "mano_plus" else n_template)


def test_template_anchor_is_the_default_and_a_config_turns_it_off(
    trained_run, tiny_world, tmp_path
):
    """E_template (not a paper term) is weighted, trained and logged by default;
    fidelity=no_template (the paper's seven terms) neither weighs nor computes it."""
    assert float(trained_run["metrics"]["train/template"]) > 0
    assert _compose(["exp=phrit"]).task.weights.template == 1.0
    cfg = compose_train(
        tiny_world, tmp_path, ["fidelity=no_template", "trainer.max_steps=2", "test=false"]
    )
    assert cfg.task.weights.template == 0.0
    metrics = train(cfg)["metrics"]
    assert "train/template" not in metrics and "train/sdf" in metrics


# --- Killed and resumed training: the same final metrics and weights as one uninterrupted run. ---
# The tiny config has 3 training scans in batches of 2 (2 batches an epoch) and validates every
# epoch, so a 5-step run validates after steps 2 and 4; a checkpoint is written after every step.
STEPS = 5
RESUME = [
    f"trainer.max_steps={STEPS}",
    "trainer.check_val_every_n_epoch=1",
    "callbacks.model_checkpoint.every_n_train_steps=1",
    "callbacks.model_checkpoint.save_top_k=-1",
    "callbacks.validation_meshes.num_hands=0",
    "test=false",
]


class Killed(Exception):
    """Stands for the process being killed."""


class KillAtStep(L.Callback):
    """Dies at the start of the step after ``step`` (its checkpoint already written)."""

    def __init__(self, step: int) -> None:
        self.step = step

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        if trainer.global_step >= self.step:
            raise Killed(f"killed after step {self.step}")


def _weights(ckpt: Path) -> dict:
    return torch.load(ckpt, weights_only=True)["state_dict"]


def _assert_same_run(resumed: dict, reference: dict, resumed_dir: Path, reference_dir: Path):
    a, b = reference["metrics"], resumed["metrics"]
    assert a.keys() == b.keys()
    assert {k for k in a if k.startswith("val/v2s")}, "no validation metric to compare"
    differ = {k: (a[k], b[k]) for k in a if a[k] != b[k]}
    assert not differ, f"{len(differ)} of {len(a)} metrics differ: {differ}"
    wa = _weights(reference_dir / "checkpoints" / "last.ckpt")
    wb = _weights(resumed_dir / "checkpoints" / "last.ckpt")
    assert wa.keys() == wb.keys()
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    state = torch.load(resumed_dir / "checkpoints" / "last.ckpt", weights_only=True)
    assert state["global_step"] == STEPS


@pytest.fixture(scope="module")
def uninterrupted(tiny_world, tmp_path_factory):
    out = tmp_path_factory.mktemp("uninterrupted")
    return out, train(compose_train(tiny_world, out, RESUME))


def test_killed_after_a_validation_and_resumed_mid_epoch_matches(
    uninterrupted, tiny_world, tmp_path
):
    ref_dir, reference = uninterrupted
    killed = tmp_path / "killed"
    kill = [f"+callbacks.kill._target_={__name__}.KillAtStep", "+callbacks.kill.step=3"]
    with pytest.raises(Killed):
        train(compose_train(tiny_world, killed, RESUME + kill))
    ckpt = killed / "checkpoints" / "last.ckpt"
    state = torch.load(ckpt, weights_only=True)
    # written after the validation of step 2, in the middle of the second epoch
    loops = state["loops"]["fit_loop"]
    assert state["global_step"] == 3
    assert loops["epoch_loop.val_loop.batch_progress"]["current"]["completed"] == 1
    (loader,) = loops["state_dict"]["combined_loader"]
    assert (loader["epoch"], loader["batches"]) == (1, 1)
    assert "RNGState" in state["callbacks"]
    assert not [k for k in state["state_dict"] if not k.startswith("network.")]
    resumed = tmp_path / "resumed"
    result = train(compose_train(tiny_world, resumed, RESUME + [f"ckpt_path={ckpt}"]))
    _assert_same_run(result, reference, resumed, ref_dir)


def test_resumed_from_the_end_of_an_epoch_before_its_validation_matches(
    uninterrupted, tiny_world, tmp_path
):
    # step 2 ends the first epoch; its checkpoint is written before that epoch's validation,
    # which the resumed run skips (validation leaves the RNG as it found it)
    ref_dir, reference = uninterrupted
    ckpt = ref_dir / "checkpoints" / "step000002.ckpt"
    result = train(compose_train(tiny_world, tmp_path, RESUME + [f"ckpt_path={ckpt}"]))
    _assert_same_run(result, reference, tmp_path, ref_dir)


@pytest.mark.slow
def test_resume_with_loader_workers_matches(tiny_world, tmp_path):
    workers = [*RESUME, "data.num_workers=2"]
    reference = train(compose_train(tiny_world, tmp_path / "full", workers))
    ckpt = tmp_path / "full" / "checkpoints" / "step000003.ckpt"
    resume = [*workers, f"ckpt_path={ckpt}"]
    result = train(compose_train(tiny_world, tmp_path / "resumed", resume))
    _assert_same_run(result, reference, tmp_path / "resumed", tmp_path / "full")


def test_auto_resume_continues_a_killed_run_in_its_folder_and_keeps_a_finished_one(
    uninterrupted, tiny_world, tmp_path
):
    """``ckpt_path=auto`` (``make scaling``'s restartable multirun): a killed run resumes from
    its own folder's last.ckpt and matches the uninterrupted run; a finished run is kept."""
    ref_dir, reference = uninterrupted
    run = tmp_path / "run"
    kill = [f"+callbacks.kill._target_={__name__}.KillAtStep", "+callbacks.kill.step=3"]
    with pytest.raises(Killed):
        train(compose_train(tiny_world, run, [*RESUME, *kill, "ckpt_path=auto"]))
    killed_clock = torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)["callbacks"]
    before = killed_clock["WallClock"]["seconds"]
    assert before > 0.0
    result = train(compose_train(tiny_world, run, [*RESUME, "ckpt_path=auto"]))
    _assert_same_run(result, reference, run, ref_dir)
    assert result["seconds"]["fit"] > before  # the killed part counted, then the rest
    last = run / "checkpoints" / "last.ckpt"
    stamp = last.stat().st_mtime_ns
    again = train(compose_train(tiny_world, run, [*RESUME, "ckpt_path=auto"]))
    assert again == json.loads((run / "metrics.json").read_text())
    assert last.stat().st_mtime_ns == stamp  # nothing trained or written


def test_finished_run_needs_its_test_metrics_when_the_run_tests(tmp_path):
    from phrit.cli.train import finished_run

    assert finished_run(tmp_path, tested=False) is None  # no metrics.json
    (tmp_path / "metrics.json").write_text("{not json")
    assert finished_run(tmp_path, tested=False) is None
    (tmp_path / "metrics.json").write_text(json.dumps({"metrics": {"val/loss": 1.0}}))
    assert finished_run(tmp_path, tested=False) == {"metrics": {"val/loss": 1.0}}
    assert finished_run(tmp_path, tested=True) is None  # killed in its test phase


def test_the_old_exp_name_is_an_alias_that_says_it_is_deprecated(tiny_world, tmp_path):
    """exp=mano (the old name of the PHRIT experiment) composes exp=phrit's run, and says so."""
    from phrit.cli.train import train
    from tests.helpers import compose_config, tiny_train_overrides

    old, new = _compose(["exp=mano"]), _compose(["exp=phrit"])
    assert "deprecated" not in new and "exp=phrit" in old.deprecated
    old = OmegaConf.to_container(old)
    del old["deprecated"]
    assert old == OmegaConf.to_container(new) and new.name == "phrit"
    overrides = [o for o in tiny_train_overrides(tiny_world, tmp_path / "run") if o != "exp=phrit"]
    cfg = compose_config(
        "train", [*overrides, "exp=mano", "trainer.max_steps=1", "test=false"], tmp_path / "run"
    )
    with pytest.warns(FutureWarning, match=r"^exp=mano is deprecated .* now exp=phrit$"):
        result = train(cfg)
    assert Path(result["log_dir"]) == tmp_path / "run"  # and the run is exp=phrit's
