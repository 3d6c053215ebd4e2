"""The Makefile's targets name the files they need (make -n on a copy, nothing run)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _dry_run(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    """``make -n <args>`` on a copy of the Makefile beside a built-looking world, nothing run."""
    if shutil.which("make") is None:
        pytest.skip("no make on this machine")
    shutil.copy(ROOT / "Makefile", tmp_path / "Makefile")
    (tmp_path / "data" / "world").mkdir(parents=True)
    (tmp_path / "data" / "world" / "world.json").write_text("{}")
    return subprocess.run(
        ["make", "-n", *args], cwd=tmp_path, capture_output=True, text=True, timeout=60
    )


@pytest.mark.parametrize("target", ["figure-texture", "bench-correspondence", "contact"])
def test_the_layer_targets_need_bench_yt3ds_phrit_run(tmp_path, target):
    """The figure, correspondence and contact targets' checkpoint is bench-yt3d's PHRIT run
    (FIGURE_CKPT), also where no variable is given on the command line: a prerequisite is
    expanded when make reads the rule, so YT3D_DIR must be set above it."""
    done = _dry_run(tmp_path, target)
    assert done.returncode == 0, done.stderr
    # the run is trained first where it is missing, then the target reads it
    assert "hydra.run.dir=outputs/bench-yt3d/phrit" in done.stdout
    assert "--checkpoint outputs/bench-yt3d/phrit/checkpoints/last.ckpt" in done.stdout


def test_stress_fit_fits_the_corpus_with_bench_yt3ds_phrit_run(tmp_path):
    """make stress-fit trains bench-yt3d's PHRIT run where it is missing, then runs the stress
    benchmark on it, the world and the corpus size it names."""
    done = _dry_run(tmp_path, "stress-fit", "STRESS_CASES=5")
    assert done.returncode == 0, done.stderr
    assert "hydra.run.dir=outputs/bench-yt3d/phrit" in done.stdout
    line = done.stdout[done.stdout.index("phrit.benchmarks.stress_fit") :].split("\n\n")[0]
    assert f"checkpoint={tmp_path}/outputs/bench-yt3d/phrit/checkpoints/last.ckpt" in line
    assert f"world_dir={tmp_path}/data/world" in line and "cases=5" in line


@pytest.mark.parametrize(
    "args, builds_image_sets",
    [
        (["bench-freihand"], True),
        (["bench-dhm"], True),
        (["train", "EXP=freihand_mano"], True),
        (["train", "EXP=dhm_phrit_low"], True),
        (["train"], False),
        (["train", "EXP=freihand_mano", "ARGS=data.root=/elsewhere"], False),
    ],
)
def test_the_image_targets_build_the_image_sets_first_and_only_they(
    tmp_path, args, builds_image_sets
):
    """``make data`` leaves the image sets out; a target that reads them builds them first."""
    done = _dry_run(tmp_path, *args)
    assert done.returncode == 0, done.stderr
    step = "-m phrit.world.build world=default image_sets=true"
    assert (step in done.stdout) == builds_image_sets, done.stdout
    if builds_image_sets:  # before anything reads them
        assert done.stdout.index(step) < done.stdout.index("-m phrit.cli.train")
