"""The entry points find their configs in a checkout and in an installed (non-editable) wheel."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from phrit.util.config_dir import config_dir

REPO = Path(__file__).resolve().parents[2]


def test_the_packaged_configs_win_then_the_checkout(tmp_path):
    package = tmp_path / "site" / "lib" / "phrit"
    (package / "conf").mkdir(parents=True)
    with pytest.raises(FileNotFoundError, match=r"no Hydra configs \(train.yaml\)"):
        config_dir(package)
    (package / "conf" / "train.yaml").write_text("seed: 0\n")
    assert config_dir(package) == str(package / "conf")
    checkout = tmp_path / "repo"
    (checkout / "src" / "phrit").mkdir(parents=True)
    (checkout / "conf").mkdir()
    (checkout / "conf" / "train.yaml").write_text("seed: 0\n")
    assert config_dir(checkout / "src" / "phrit") == str(checkout / "conf")


def test_this_checkout_resolves_to_its_conf():
    assert (Path(config_dir()) / "train.yaml").read_bytes() == (
        REPO / "conf" / "train.yaml"
    ).read_bytes()


@pytest.mark.slow
def test_a_built_wheel_carries_the_configs_and_its_entry_point_reads_them(tmp_path):
    """Build the wheel (no network: --no-build-isolation), check it holds every config, unpack
    it alone and compose a config through ``python -m phrit.cli.train`` from an unrelated folder."""
    pip = [sys.executable, "-m", "pip"]
    subprocess.run(
        [
            *pip,
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(tmp_path / "dist"),
            str(REPO),
        ],
        check=True,
        cwd=tmp_path,
    )
    wheel = next((tmp_path / "dist").glob("phrit-*.whl"))
    names = set(zipfile.ZipFile(wheel).namelist())
    want = {f"phrit/conf/{p.relative_to(REPO / 'conf')}" for p in (REPO / "conf").rglob("*.yaml")}
    assert want <= names, sorted(want - names)
    site = tmp_path / "site"
    subprocess.run(
        [*pip, "install", "-q", "--no-deps", "--target", str(site), str(wheel)], check=True
    )
    env = {**os.environ, "PYTHONPATH": str(site)}
    proc = subprocess.run(
        [sys.executable, "-m", "phrit.cli.train", "exp=nasa", "size=paper", "--cfg", "job"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=env,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "world: ${.root}/data/world-full" in proc.stdout and "name: nasa" in proc.stdout
    where = subprocess.run(
        [sys.executable, "-c", "import phrit.util.config_dir as c; print(c.config_dir())"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=env,
        check=True,
    )
    assert where.stdout.strip() == str(site / "phrit" / "conf")
