"""Where the Hydra configs are, for the entry points (``phrit-train``, ``python -m
phrit.cli.train``).

In a checkout (or an editable install) they are the repository's ``conf/`` beside ``src/``; a
built wheel carries the same files as package data, ``phrit/conf/`` (``pyproject.toml``: the
link ``src/phrit/conf -> ../../conf`` is copied into the wheel as a folder). The packaged copy
wins where both exist (they are then the same files), so an installed package never reads a
``conf/`` of whatever folder it happens to be run from.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["config_dir"]

#: The ``phrit`` package folder (this file is ``phrit/util/config_dir.py``).
_PACKAGE = Path(__file__).resolve().parents[1]


def config_dir(package_dir: Path = _PACKAGE) -> str:
    """Absolute path of the config folder (holding ``train.yaml``) for ``hydra.main``.

    ``package_dir``: the installed ``phrit`` package folder (a parameter for tests).
    Raises ``FileNotFoundError`` naming both places when neither holds the configs.
    """
    candidates = (package_dir / "conf", package_dir.parents[1] / "conf")
    for folder in candidates:
        if (folder / "train.yaml").is_file():
            return str(folder)
    raise FileNotFoundError(
        f"no Hydra configs (train.yaml) in {candidates[0]} (an installed package) or "
        f"{candidates[1]} (a checkout): a broken installation"
    )
