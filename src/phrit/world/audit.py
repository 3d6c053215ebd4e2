"""The world's audit: how far the MANO-format (LBS) model misses the scans, and why.

``make audit-world`` (``python -m phrit.world.audit``) builds the world if needed and writes
``audit`` and ``ablation`` into its ``world.json`` and a Markdown report ``AUDIT.md``; the
build itself records the ``audit`` block (no ablation).

The measurements and the report are :mod:`phrit.world.misfit`'s; this module adds the
ablation and the entry point.

**Ablation**: ``world.audit.elements`` maps each element of the world to the overrides that
switch it off; the audit regenerates the (scans-only) world with each, at the size
``world.audit.ablation_overrides`` gives (fewer training scans; the same test scans), and
reports the test numbers and what the element adds (the default at that size minus off).
``world.audit.candidates`` maps each element that the frozen world leaves out (the Loop x3
refinement and its fine detail) to the overrides that switch it on; its row reports
what it would add (on minus the default). ``world.audit.sensitivity`` maps a name to
overrides of a setting that no published statistic fixes (where the wrist cut falls, how
many cameras the rig has, how grazing a surface it still sees); its row reports how far the
targets move with it (varied minus the default). These rows are not a calibration: the frozen
settings stay where the docstrings put them, and the rows say what the unmeasured settings
would have to be, for whoever can measure them on real scans. ``~world.audit.elements`` (or
``~...candidates``, ``~...sensitivity``) leaves one group out; the rows of an earlier audit
that this one does not rerun are kept (:func:`merge_ablation`) when they were measured on the
same worlds -- the same ablation size and the same ``default`` row -- and dropped otherwise.
"""

from __future__ import annotations

import copy
import json
import logging
from pathlib import Path

import hydra
import yaml
from omegaconf import DictConfig, OmegaConf, open_dict

from phrit.util.atomic import write_json, write_text
from phrit.util.config_dir import config_dir
from phrit.world.generate import generate_world
from phrit.world.misfit import TARGETS, audit_world, report

log = logging.getLogger(__name__)


def _apply(cfg: DictConfig, overrides: list[str]) -> DictConfig:
    """A copy of the world config with ``key=value`` overrides (values parsed as YAML)."""
    new = copy.deepcopy(cfg)
    with open_dict(new):
        for item in overrides:
            key, _, value = item.partition("=")
            OmegaConf.update(new, key, yaml.safe_load(value), merge=False)
    return new


GROUPS = {  # audit group -> (row kind, sign of "adds" on (world with the overrides - default))
    "elements": ("element", -1.0),  # the overrides switch it off: adds = default - off
    "candidates": ("candidate", 1.0),  # switch it on: adds = on - default
    "sensitivity": ("sensitivity", 1.0),  # vary the setting: adds = varied - default
}


def ablation(cfg: DictConfig) -> dict:
    """Per entry of ``cfg.audit.elements`` / ``candidates`` / ``sensitivity``: the test audit
    of the world with its overrides, and what it adds (each row's ``kind`` says which group).

    Every world here (the default one included, as ``default``) is generated with
    ``cfg.audit.ablation_overrides`` too (fewer training scans: the test scans and the model
    are what the audit needs), so that the rows differ by the overrides alone.
    """
    small = list(cfg.audit.get("ablation_overrides", []))
    rows, seen = [], {"default"}
    for group, (kind, sign) in GROUPS.items():
        for name, overrides in (cfg.audit.get(group) or {}).items():
            if name in seen:
                raise ValueError(f"world.audit.{group}: {name!r} names a row already taken")
            seen.add(name)
            rows.append((name, kind, sign, list(overrides)))

    def test_audit(overrides):
        world = generate_world(_apply(cfg, small + overrides), part="scans")
        return audit_world(world, splits=("test",))["test"]

    log.info("audit: the default world at the ablation's size (%s)", small)
    base = test_audit([])
    keys = [*TARGETS, "v2v_recon_to_scan_mm"]
    out = {
        "default": {
            "overrides": [],
            "kind": "default",
            "vs_scan": {k: base["vs_scan"][k] for k in keys},
            "adds": {k: 0.0 for k in TARGETS},
            "vs_truth_v2s_truth_to_recon_mm": base["vs_truth"]["v2s_scan_to_recon_mm"],
        }
    }
    for name, kind, sign, overrides in rows:
        log.info("audit: %s %s (%s)", kind, name, overrides)
        got = test_audit(overrides)
        out[name] = {
            "overrides": overrides,
            "kind": kind,
            "vs_scan": {k: got["vs_scan"][k] for k in keys},
            "adds": {k: sign * (got["vs_scan"][k] - base["vs_scan"][k]) for k in TARGETS},
            "vs_truth_v2s_truth_to_recon_mm": got["vs_truth"]["v2s_scan_to_recon_mm"],
        }
    return out


def merge_ablation(
    previous: dict | None, previous_audit: dict | None, rows: dict, audit: dict
) -> tuple[dict, dict, list[str]]:
    """The ablation rows (and the ``audit`` settings) that ``world.json`` keeps after a run.

    Args:
        previous: the ``ablation`` block already in ``world.json`` (None: none);
        previous_audit: the ``config.audit`` settings recorded with it;
        rows: this run's rows (:func:`ablation`); audit: this run's ``world.audit`` settings.

    Returns:
        (rows, audit settings, names kept from ``previous``). The earlier rows that this run
        did not rerun are kept when both runs measured the same worlds: the same
        ``ablation_overrides`` and a ``default`` row of the same numbers; this run's rows
        replace the earlier ones of their names. Otherwise this run's rows alone.
    """
    same = (
        bool(previous)
        and previous_audit is not None
        and list(previous_audit.get("ablation_overrides") or [])
        == list(audit.get("ablation_overrides") or [])
        and previous.get("default", {}).get("vs_scan") == rows["default"]["vs_scan"]
    )
    if not same:
        return rows, audit, []
    kept = [name for name in previous if name not in rows]
    merged_audit = copy.deepcopy(audit)
    for group in GROUPS:
        entries = {k: v for k, v in (previous_audit.get(group) or {}).items() if k in kept}
        entries.update(audit.get(group) or {})
        if entries:
            merged_audit[group] = entries
    return {**previous, **rows}, merged_audit, kept


def write_ablation(root: Path, name: str, audit: dict, rows: dict, settings: dict) -> dict:
    """Write the ablation ``rows`` (run with the ``world.audit`` ``settings``) into the world
    at ``root``: its ``world.json`` (``ablation`` and ``config.audit``, merged with the rows
    of an earlier audit by :func:`merge_ablation`) and ``AUDIT.md`` (with the build's
    ``audit`` block). Returns the rows written."""
    meta = json.loads((root / "world.json").read_text())
    previous_settings = meta["config"].get("audit") if "ablation" in meta else None
    rows, settings, kept = merge_ablation(meta.get("ablation"), previous_settings, rows, settings)
    if kept:
        log.info("audit: kept the earlier audit's rows %s (the same worlds)", kept)
    meta["ablation"] = rows
    # the rows' own settings (the world may have been built with other ablation rows)
    meta["config"]["audit"] = settings
    write_json(root / "world.json", meta, indent=2)
    write_text(root / "AUDIT.md", report(name, audit, rows))
    return rows


@hydra.main(version_base="1.3", config_path=config_dir(), config_name="make_world")
def main(cfg: DictConfig) -> None:
    """Build the world if needed, run the ablation, write world.json's blocks and AUDIT.md."""
    from phrit.cli.errors import hydra_errors
    from phrit.world.build import build

    with hydra_errors("phrit-audit-world"):
        stats = build(cfg.world)
        root = Path(cfg.world.out_dir)
        rows = ablation(cfg.world)
        settings = OmegaConf.to_container(cfg.world.audit, resolve=True)
        write_ablation(root, cfg.world.name, stats["audit"], rows, settings)
        print(root / "AUDIT.md")


if __name__ == "__main__":
    main()
