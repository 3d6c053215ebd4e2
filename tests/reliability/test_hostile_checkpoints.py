"""Checkpoints carry data, never code: what a checkpoint names (the E_mano correspondence
builder, the image head's builder) comes from the project's allow-lists (phrit.layer.registry), and
a name outside them is a one-line ValueError before anything runs; the PHRIT layer loads from
the checkpoint's network config and weights alone (no Lightning, no MANO file)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from phrit.layer.model import HandModel
from tests.helpers import save_task_checkpoint

ALLOWED_CORRESPONDENCE = "phrit.training.objectives.vertex_correspondences"


@pytest.fixture(scope="module")
def legit(trained_run) -> Path:
    return Path(trained_run["log_dir"]) / "checkpoints" / "last.ckpt"


def _edited(source: Path, out: Path, edit) -> Path:
    """A copy of checkpoint ``source`` at ``out`` with ``edit(hyper_parameters)`` applied."""
    ckpt = torch.load(source, map_location="cpu", weights_only=True)
    edit(ckpt["hyper_parameters"])
    torch.save(ckpt, out)
    return out


def _payloads(victim: Path, legit: Path) -> dict[str, dict]:
    """Correspondence configs that write ``victim`` when instantiated."""
    return {
        "write_text": {
            "_target_": "phrit.util.atomic.write_text",
            "path": str(victim),
            "text": "x",
        },
        "copyfile": {"_target_": "shutil.copyfile", "src": str(legit), "dst": str(victim)},
        "os.system": {"_target_": "os.system", "command": f"touch {victim}"},
        # an allowed builder whose argument is itself a config (Hydra instantiates it first)
        "nested": {
            "_target_": "phrit.training.objectives.barycentric_correspondences",
            "_partial_": True,
            "factor": {
                "_target_": "phrit.util.atomic.write_text",
                "path": str(victim),
                "text": "x",
            },
        },
    }


PAYLOADS = ["write_text", "copyfile", "os.system", "nested"]
#: what the refusal names: the allowed builders, or the argument that is a config
NAMED = dict.fromkeys(PAYLOADS[:3], ALLOWED_CORRESPONDENCE) | {
    "nested": "correspondence.factor: expected a number"
}


def _hostile(legit: Path, tmp_path: Path, kind: str) -> tuple[Path, Path]:
    victim = tmp_path / "victim.txt"
    payload = _payloads(victim, legit)[kind]

    def edit(hp):
        hp["correspondence"] = payload

    return _edited(legit, tmp_path / "hostile.ckpt", edit), victim


def _assert_refused(err: BaseException | str, key: str, named: str) -> None:
    text = str(err)
    assert "\n" not in text, text
    assert key in text and named in text, text


@pytest.mark.parametrize("kind", PAYLOADS)
def test_hand_model_from_checkpoint_refuses_a_correspondence_outside_the_allow_list(
    legit, tmp_path, kind
):
    path, victim = _hostile(legit, tmp_path, kind)
    with pytest.raises(ValueError) as info:
        HandModel.from_checkpoint(path, resolution=24, cache=False)
    _assert_refused(info.value, "correspondence", NAMED[kind])
    assert "hostile.ckpt" in str(info.value)
    assert not victim.exists()


@pytest.mark.parametrize("kind", PAYLOADS)
def test_task_load_from_checkpoint_refuses_a_correspondence_outside_the_allow_list(
    legit, tmp_path, kind
):
    from phrit.tasks.hand_model import HandModelTask

    path, victim = _hostile(legit, tmp_path, kind)
    with pytest.raises(ValueError) as info:
        HandModelTask.load_from_checkpoint(path, map_location="cpu", weights_only=True)
    _assert_refused(info.value, "correspondence", NAMED[kind])
    assert not victim.exists()


@pytest.mark.parametrize("kind", PAYLOADS)
def test_phrit_infer_refuses_a_hostile_checkpoint_in_one_line(legit, tmp_path, capsys, kind):
    from phrit.cli.infer import main as infer_main

    path, victim = _hostile(legit, tmp_path, kind)
    kp = torch.load(legit, weights_only=True)["state_dict"]["network.canonical_keypoints"]
    hands = tmp_path / "hands.json"
    hands.write_text(json.dumps(kp.tolist()))
    out = tmp_path / "out"
    argv = ["--checkpoint", str(path), "--keypoints", str(hands), "--out", str(out)]
    with pytest.raises(SystemExit) as info:
        infer_main([*argv, "--resolution", "24"])
    assert info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("phrit-infer: error:"), err
    _assert_refused(err[0], "correspondence", NAMED[kind])
    assert not victim.exists()
    assert not out.exists() or not any(out.iterdir())


def test_an_unknown_argument_of_an_allowed_builder_is_named(legit, tmp_path):
    def edit(hp):
        hp["correspondence"] = {"_target_": ALLOWED_CORRESPONDENCE, "_partial_": True, "seed": 1}

    path = _edited(legit, tmp_path / "extra.ckpt", edit)
    from phrit.tasks.hand_model import HandModelTask

    with pytest.raises(ValueError, match=r"correspondence: .*'seed'") as info:
        HandModelTask.load_from_checkpoint(path, map_location="cpu", weights_only=True)
    assert "\n" not in str(info.value)


def test_the_configs_correspondences_are_allowed(tiny_world, tmp_path):
    """Both builders the project's conf/ names (E_mano and ablation=mano_plus) still build."""
    from phrit.cli.train import build_task
    from tests.helpers import compose_train

    for extra in ([], ["ablation=mano_plus"]):
        cfg = compose_train(tiny_world, tmp_path, ["task.num_identities=2", *extra])
        task = build_task(cfg.task)
        template = task.network.template_vertices.shape[0]
        want = template * (10 if extra else 1)
        assert task.correspondences.parts.shape == (want,), extra


def test_a_legit_checkpoint_gives_the_same_vertices_as_the_lightning_task(legit):
    from phrit.tasks.hand_model import HandModelTask

    task = HandModelTask.load_from_checkpoint(legit, map_location="cpu", weights_only=True)
    old = HandModel.from_network(task.network, resolution=24)
    new = HandModel.from_checkpoint(legit, resolution=24, cache=False)
    want, got = task.network.state_dict(), new.network.state_dict()
    assert got.keys() == want.keys() and all(torch.equal(got[k], want[k]) for k in want)
    assert torch.equal(new.canonical_vertices, old.canonical_vertices)
    kp = task.network.canonical_keypoints[None] * 1.05
    with torch.no_grad():
        assert torch.equal(new(kp).vertices, old(kp).vertices)


def test_from_checkpoint_needs_no_template_file_and_no_lightning(legit, tmp_path):
    """The checkpoint's template buffers are the template: the MANO file it was trained with
    may be gone, and neither Lightning nor Hydra is imported."""

    def edit(hp):
        hp["template"] = str(tmp_path / "gone" / "MANO_RIGHT.pkl")

    moved = _edited(legit, tmp_path / "moved.ckpt", edit)
    code = (
        "import sys\n"
        "from phrit.layer.model import HandModel\n"
        f"layer = HandModel.from_checkpoint({str(moved)!r}, resolution=24, cache=False)\n"
        "print(layer.num_vertices)\n"
        "print(sorted({m.split('.')[0] for m in sys.modules} & "
        "{'lightning', 'pytorch_lightning', 'lightning_fabric', 'hydra'}))\n"
    )
    src = str(Path(__file__).resolve().parents[2] / "src")
    run = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env={"PYTHONPATH": src, "PATH": "/usr/bin:/bin"},
        check=False,
    )
    assert run.returncode == 0, run.stderr
    count, imported = run.stdout.strip().splitlines()
    assert imported == "[]"
    want = HandModel.from_checkpoint(legit, resolution=24, cache=False).num_vertices
    assert int(count) == want


def test_a_lightning_instantiator_in_a_checkpoint_is_refused(legit, tmp_path):
    victim = tmp_path / "victim.txt"

    def edit(hp):
        hp["_instantiator"] = "phrit.util.atomic.write_text"

    path = _edited(legit, tmp_path / "inst.ckpt", edit)
    with pytest.raises(ValueError, match=r"inst.ckpt: .*_instantiator") as info:
        HandModel.from_checkpoint(path, resolution=24, cache=False)
    assert "\n" not in str(info.value)
    from phrit.tasks.hand_model import HandModelTask

    with pytest.raises(ValueError, match="_instantiator|instantiator"):
        HandModelTask.load_from_checkpoint(path, map_location="cpu", weights_only=True)
    assert not victim.exists()


# --- the occupancy baselines ----------------------------------------------------------------
@pytest.fixture
def nasa_ckpt(tmp_path) -> Path:
    from phrit.tasks.occupancy import OccupancyTask

    task = OccupancyTask(
        network={"frames": "ground_truth", "shape_code": False, "hidden": 8, "layers": 2},
        loss={"part_weight": 0.5},
        optimizer={"lr": 1e-3, "milestones": [0.5], "gamma": 0.5},
    )
    return save_task_checkpoint(task, tmp_path / "nasa.ckpt")


def test_a_nasa_checkpoint_given_to_the_layer_says_what_it_is(nasa_ckpt):
    with pytest.raises(ValueError) as info:
        HandModel.from_checkpoint(nasa_ckpt, resolution=24, cache=False)
    text = str(info.value)
    assert "\n" not in text
    assert "nasa.ckpt" in text and "occupancy-baseline checkpoint" in text, text
    assert "PartOccupancyNetwork.from_checkpoint" in text and "old" not in text, text


def test_an_occupancy_checkpoint_naming_an_instantiator_is_refused(nasa_ckpt, tmp_path):
    from phrit.baselines.occupancy import PartOccupancyNetwork

    victim = tmp_path / "victim.txt"

    def edit(hp):
        hp["_instantiator"] = "phrit.util.atomic.write_text"

    path = _edited(nasa_ckpt, tmp_path / "inst.ckpt", edit)
    with pytest.raises(ValueError, match=r"inst.ckpt: .*_instantiator") as info:
        PartOccupancyNetwork.from_checkpoint(path)
    assert "\n" not in str(info.value)
    assert not victim.exists()


# --- the image heads ------------------------------------------------------------------------
@pytest.fixture
def mano_head_ckpt(tiny_world, tmp_path) -> Path:
    """A small untrained ``head=mano`` image task written as a training checkpoint."""
    from phrit.tasks.image_recon import ImageReconTask

    torch.manual_seed(0)
    task = ImageReconTask(
        backbone={"depth": 18, "width": 0.125},
        head={"builder": "phrit.tasks.image_recon.mano_head", "args": {"hidden": 16}},
        mano_model=str(tiny_world / "mano" / "MANO_RIGHT.pkl"),
        crop_size=64,
        pose={"deconv": [16, 16, 16], "depth_bins": 16},
    )
    return save_task_checkpoint(task, tmp_path / "mano_head.ckpt")


def _hostile_head(source: Path, tmp_path: Path) -> tuple[Path, Path]:
    victim = tmp_path / "victim.txt"

    def edit(hp):
        hp["head"] = {
            "builder": "hydra.utils.instantiate",
            "args": {"_target_": "phrit.util.atomic.write_text", "path": str(victim), "text": "x"},
        }

    return _edited(source, tmp_path / "hostile_head.ckpt", edit), victim


def test_image_task_refuses_a_head_builder_outside_the_allow_list(mano_head_ckpt, tmp_path):
    from phrit.tasks.image_recon import ImageReconTask

    legit_task = ImageReconTask.load_from_checkpoint(mano_head_ckpt, weights_only=True)
    assert legit_task.head.__class__.__name__ == "ManoHead"
    path, victim = _hostile_head(mano_head_ckpt, tmp_path)
    with pytest.raises(ValueError) as info:
        ImageReconTask.load_from_checkpoint(path, weights_only=True)
    _assert_refused(info.value, "head.builder", "phrit.tasks.image_recon.mano_head")
    assert not victim.exists()


def test_phrit_image_refuses_a_hostile_head_in_one_line(mano_head_ckpt, tmp_path, capsys):
    from phrit.cli.image import main as image_main

    path, victim = _hostile_head(mano_head_ckpt, tmp_path)
    photos = tmp_path / "photos"
    photos.mkdir()
    with pytest.raises(SystemExit) as info:
        image_main([str(photos), "--checkpoint", str(path), "--out", str(tmp_path / "out")])
    assert info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("phrit-image: error:"), err
    _assert_refused(err[0], "head.builder", "phrit.tasks.image_recon.mano_head")
    assert not victim.exists()


def test_an_unknown_argument_of_an_allowed_head_is_named(mano_head_ckpt, tmp_path):
    from phrit.tasks.image_recon import ImageReconTask

    def edit(hp):
        hp["head"]["args"] = {"hidden": 16, "_target_": "os.system"}

    path = _edited(mano_head_ckpt, tmp_path / "args.ckpt", edit)
    with pytest.raises(ValueError, match=r"head.args: .*'_target_'"):
        ImageReconTask.load_from_checkpoint(path, weights_only=True)
