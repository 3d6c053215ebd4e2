"""The audit's known answer: hands made by the LBS model itself are fitted almost exactly; the
built world records the audit and the scans a scanner would give."""

import json

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf, open_dict
from scipy.spatial.transform import Rotation

from phrit.formats.mano_model import load_mano_model
from phrit.mano import ManoLayer
from phrit.world.generate import pose_prior
from phrit.world.misfit import REGIONS, TARGETS, _four, report
from phrit.world.poses import mano_axis_angles, sample_local_poses
from phrit.world.registration import RegistrationConfig, register_to_scans
from phrit.world.scanner import ScannerConfig, scan_surface
from phrit.world.template import load_webxr_hand


@pytest.fixture(scope="module")
def lbs_hands(tiny_world):
    """Three hands posed and shaped by the world's own MANO-format model, and its pose prior."""
    layer = ManoLayer(
        load_mano_model(tiny_world / "mano" / "MANO_RIGHT.pkl"),
        flat_hand_mean=True,
        dtype=torch.float64,
    )
    rot = load_webxr_hand().part_rotations
    rng = np.random.default_rng(0)
    prior = pose_prior(mano_axis_angles(sample_local_poses(300, rng), rot).reshape(300, -1)[:, 3:])
    pose = mano_axis_angles(sample_local_poses(3, rng), rot).reshape(3, -1)
    pose[:, :3] = Rotation.random(3, random_state=1).as_rotvec()
    out = layer(
        pose=torch.as_tensor(pose),
        betas=torch.as_tensor(rng.normal(0, 0.5, (3, 10))),
        transl=torch.as_tensor(rng.normal(0, 0.02, (3, 3))),
    )
    return layer, prior, out.vertices.numpy(), out.keypoints.numpy()


def test_a_world_made_by_the_lbs_model_itself_has_a_misfit_near_zero(lbs_hands):
    layer, prior, verts, keypoints = lbs_hands
    faces = layer.faces().numpy()
    rng = np.random.default_rng(2)
    scanner = ScannerConfig(cameras=6, noise_std=0.0, crop_mm=None)
    scans = [scan_surface(v, faces, k, rng, scanner) for v, k in zip(verts, keypoints, strict=True)]
    regs = register_to_scans(
        layer,
        [(s.points, s.faces, s.normals) for s in scans],
        keypoints,
        prior,
        rng,
        RegistrationConfig(landmark_std=0.003),
    )
    for reg, scan, v in zip(regs, scans, verts, strict=True):
        s2r, r2s, _, _ = _four(reg["v"], faces, scan.points, scan.faces)
        t2r, r2t, _, _ = _four(reg["v"], faces, v, faces)
        # near zero: what is left is the priors' pull and the 3 mm landmark noise (the real
        # world's misfit is several times larger: > 0.5 mm, see test_the_world_records_its_audit)
        assert s2r.mean() < 3e-4 and t2r.mean() < 3e-4 and r2t.mean() < 3e-4, (
            s2r.mean(),
            t2r.mean(),
            r2t.mean(),
        )
        # recon -> scan also counts the model vertices over the scan's occlusion holes
        assert np.median(r2s) < 3e-4 and r2s.mean() < 3e-3
        # the same scans from a hand 3 mm out of place are missed by far more
        s2r_off = _four(reg["v"] + [0.003, 0, 0], faces, scan.points, scan.faces)[0]
        assert s2r_off.mean() > 10 * s2r.mean()


def test_the_world_records_its_audit(tiny_world):
    meta = json.loads((tiny_world / "world.json").read_text())
    audit = meta["stats"]["audit"]
    for split in ("train", "test"):
        a = audit[split]
        for against in ("vs_scan", "vs_truth"):
            for key in TARGETS:
                assert 0.0 < a[against][key] < 20.0, (split, against, key)
        d = a["decomposition"]
        assert d["resolution_floor_model_to_truth_mm"] < 1e-6  # model vertices lie on the truth
        assert 0.0 < d["resolution_floor_truth_to_model_mm"] < 3.0
        assert d["pose_residual_mm"] < d["pose_residual_without_correctives_mm"]
        assert set(a["regions"]) == set(REGIONS)
        # the scan floor: the truth against its own scan. scan -> truth is the scanner's noise
        # along the ray (a point's distance to the surface <= its offset; E|N(0, 0.1 mm)| =
        # 0.08 mm); truth -> scan also counts the truth over holes and past the wrist cut
        f = a["truth_vs_scan"]
        assert 0.0 < f["v2s_scan_to_recon_mm"] <= 0.1 * np.sqrt(2 / np.pi) + 0.005
        assert f["v2s_recon_to_scan_mm"] > 2 * f["v2s_scan_to_recon_mm"]
        assert f["v2s_scan_to_recon_mm"] < a["vs_scan"]["v2s_scan_to_recon_mm"]
    assert set(audit["targets"]) == set(TARGETS)
    # the world's true hands are missed by far more than the LBS model's own (< 0.3 mm)
    assert audit["test"]["vs_truth"]["v2s_scan_to_recon_mm"] > 0.5
    text = (tiny_world / "AUDIT.md").read_text()
    assert "## Decomposition" in text and "## Per region (test)" in text
    assert report("x", audit, None) == text.replace(f"`{meta['config']['name']}`", "`x`")


def test_elements_switch_off_by_config_overrides():
    from phrit.world.audit import _apply
    from tests.helpers import compose_world

    cfg = compose_world("/tmp/unused")
    for name, overrides in cfg.audit.elements.items():
        off = _apply(cfg, list(overrides))
        assert off != cfg, name  # each element's overrides change the world
    off = _apply(cfg, ["scans.crop_mm=null", "identity.knuckle=[0.0, 0.0]", "tissue.thenar=0.0"])
    assert off.scans.crop_mm is None and list(off.identity.knuckle) == [0.0, 0.0]
    assert off.tissue.thenar == 0.0 and cfg.scans.crop_mm is not None  # the original is kept


def test_scan_floor_script_matches_the_audit(tiny_world):
    """scripts/scan_floor.py reads the world's files and gives the audit's floor (the audit
    scores every test scan; the files are float32, so to a few micrometres)."""
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[2] / "scripts" / "scan_floor.py"
    out = subprocess.run(
        [sys.executable, str(script), "--world", str(tiny_world)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    row = next(line for line in out.splitlines() if line.startswith("| test |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    v2s_r2s, v2s_s2r = float(cells[3].split()[0]), float(cells[5].split()[0])
    floor = json.loads((tiny_world / "world.json").read_text())["stats"]["audit"]["test"]
    assert v2s_r2s == pytest.approx(floor["truth_vs_scan"]["v2s_recon_to_scan_mm"], abs=5e-3)
    assert v2s_s2r == pytest.approx(floor["truth_vs_scan"]["v2s_scan_to_recon_mm"], abs=5e-3)


def test_self_contact_is_in_the_world_and_its_element_row_switches_it_off():
    from phrit.world.audit import _apply
    from tests.helpers import compose_world

    cfg = compose_world("/tmp/unused")
    assert cfg.tissue.contact_cap == pytest.approx(0.003)  # 3 mm a side (phrit.world.contact)
    off = _apply(cfg, list(cfg.audit.elements.self_contact))
    assert off.tissue.contact_cap == 0.0
    assert "self_contact" not in cfg.audit.candidates


def test_ablation_rows_say_what_each_element_adds(monkeypatch):
    """Elements: the default minus the world without; candidates: the world with minus the
    default; sensitivity: the world varied minus the default. A stand-in audit whose V2S is
    1 mm + 100 x contact_cap (m) - 0.2 mm without the thenar bulge + 0.01 mm per camera
    tells the signs apart (the tiny world has 4 cameras)."""
    from phrit.world import audit as audit_mod
    from tests.helpers import compose_world

    cfg = compose_world("/tmp/unused")
    with open_dict(cfg):
        cfg.audit.elements = {
            "thenar_bulge": ["tissue.thenar=0.0"],
            "self_contact": list(cfg.audit.elements.self_contact),
        }

    def fake_generate(world_cfg, part):
        return world_cfg

    keys = [*TARGETS, "v2v_recon_to_scan_mm"]

    def fake_audit(world_cfg, splits):
        thenar_off = world_cfg.tissue.get("thenar", 1.0) == 0.0
        v = 1.0 + 100.0 * world_cfg.tissue.contact_cap - (0.2 if thenar_off else 0.0)
        v += 0.01 * world_cfg.scans.cameras
        return {"test": {"vs_scan": dict.fromkeys(keys, v), "vs_truth": {keys[0]: v}}}

    monkeypatch.setattr(audit_mod, "generate_world", fake_generate)
    monkeypatch.setattr(audit_mod, "audit_world", fake_audit)
    rows = audit_mod.ablation(cfg)
    assert set(rows) == {
        "default",
        "thenar_bulge",
        "self_contact",
        *cfg.audit.candidates,
        *cfg.audit.sensitivity,
    }
    kinds = {name: row["kind"] for name, row in rows.items()}
    assert kinds["default"] == "default" and kinds["thenar_bulge"] == "element"
    assert kinds["self_contact"] == "element"
    assert {kinds[n] for n in cfg.audit.candidates} == {"candidate"}
    assert {kinds[n] for n in cfg.audit.sensitivity} == {"sensitivity"}
    assert rows["thenar_bulge"]["adds"]["v2s_scan_to_recon_mm"] == pytest.approx(0.2)
    assert rows["self_contact"]["adds"]["v2s_scan_to_recon_mm"] == pytest.approx(0.3)
    assert rows["fine_detail"]["adds"]["v2s_scan_to_recon_mm"] == pytest.approx(0.0)
    assert cfg.scans.cameras == 4
    assert rows["cameras_16"]["adds"]["v2s_scan_to_recon_mm"] == pytest.approx(0.12)
    assert rows["cameras_3"]["adds"]["v2s_scan_to_recon_mm"] == pytest.approx(-0.01)
    audit = _one_scan_audit()
    text = report("x", audit, rows)
    assert "| fine_detail (candidate: switched on) |" in text
    assert "| self_contact |" in text
    assert "| thenar_bulge |" in text
    head, sensitivity = text.split("## Sensitivity")
    assert "| cameras_16 |" in sensitivity and "| cameras_16 |" not in head
    assert "| +0.12 |" in sensitivity and "| thenar_bulge |" not in sensitivity
    # `~world.audit.elements ~world.audit.sensitivity`: the candidates alone
    with open_dict(cfg):
        del cfg.audit["elements"]
        del cfg.audit["sensitivity"]
    rows = audit_mod.ablation(cfg)
    assert set(rows) == {"default", *cfg.audit.candidates}
    assert "## Sensitivity" not in report("x", audit, rows)
    # one name in two groups would overwrite a row: refused before any world is built
    with open_dict(cfg):
        cfg.audit.sensitivity = {"fine_detail": ["scans.cameras=3"]}
    with pytest.raises(ValueError, match="sensitivity: 'fine_detail'"):
        audit_mod.ablation(cfg)


def test_the_sensitivity_rows_vary_only_settings_with_no_statistic_behind_them():
    """Each sensitivity row changes the scanner's unmeasured settings alone, and the frozen
    world keeps its own values of them."""
    from phrit.world.audit import _apply
    from tests.helpers import CONF_DIR

    cfg = OmegaConf.load(f"{CONF_DIR}/world/default.yaml")
    assert list(cfg.scans.crop_mm) == [-10.0, 0.0] and cfg.scans.cameras == 5
    for name, overrides in cfg.audit.sensitivity.items():
        varied = _apply(cfg, list(overrides))
        changed = {k for k in cfg.scans if varied.scans[k] != cfg.scans[k]}
        assert changed and changed <= {"crop_mm", "cameras", "max_incidence_deg"}, name
        varied.scans = cfg.scans
        assert varied == cfg, name  # nothing outside the scanner moves


AUDIT_KEYS = [*TARGETS, "v2v_recon_to_scan_mm"]


def _one_scan_audit() -> dict:
    """A build-time ``audit`` block of one test scan, every distance 1 mm (for ``report``)."""
    numbers = {**dict.fromkeys(AUDIT_KEYS, 1.0), **{f"{k}_std": 0.0 for k in AUDIT_KEYS}}
    return {
        "test": {
            "samples": 1,
            "vs_scan": numbers,
            "vs_truth": numbers,
            "decomposition": {},
            "regions": {},
        }
    }


def _row(kind: str, value: float, overrides: list[str]) -> dict:
    return {
        "overrides": overrides,
        "kind": kind,
        "vs_scan": dict.fromkeys(AUDIT_KEYS, value),
        "adds": dict.fromkeys(TARGETS, value - 1.0),
        "vs_truth_v2s_truth_to_recon_mm": value,
    }


def test_an_audit_of_one_group_keeps_the_earlier_rows_of_the_same_worlds(tmp_path):
    """`make audit-world ARGS="~world.audit.elements ~world.audit.candidates"` after a full
    audit keeps the element rows in world.json and AUDIT.md (the same ablation size, the same
    default row); a rerun row replaces its old one; another world's rows are dropped."""
    from phrit.world.audit import write_ablation

    audit = _one_scan_audit()
    small = ["scans.train_subjects=1"]
    arch = ["tissue.arch_ring_deg=0.0"]
    (tmp_path / "world.json").write_text(json.dumps({"config": {"audit": {}}, "stats": {}}))

    def run(rows, settings):
        write_ablation(tmp_path, "x", audit, rows, {"ablation_overrides": small, **settings})
        meta = json.loads((tmp_path / "world.json").read_text())
        return meta["ablation"], meta["config"]["audit"], (tmp_path / "AUDIT.md").read_text()

    default = _row("default", 1.0, [])
    run(
        {"default": default, "palm_arch": _row("element", 0.8, arch)},
        {"elements": {"palm_arch": arch}},
    )
    rows, settings, text = run(
        {"default": default, "cameras_3": _row("sensitivity", 1.5, ["scans.cameras=3"])},
        {"sensitivity": {"cameras_3": ["scans.cameras=3"]}},
    )
    assert list(rows) == ["default", "palm_arch", "cameras_3"]
    assert settings["elements"] == {"palm_arch": arch}
    assert settings["sensitivity"] == {"cameras_3": ["scans.cameras=3"]}
    head, sensitivity = text.split("## Sensitivity")
    assert "| palm_arch |" in head and "| cameras_3 |" in sensitivity
    # the element rerun: its new row replaces the old one, the sensitivity row stays
    rows, _, _ = run({"default": default, "palm_arch": _row("element", 0.7, arch)}, {})
    assert rows["palm_arch"]["vs_scan"]["v2s_scan_to_recon_mm"] == 0.7 and "cameras_3" in rows
    # another world (its default row differs): the earlier rows are not its rows
    rows, settings, text = run({"default": _row("default", 1.1, [])}, {})
    assert list(rows) == ["default"] and "elements" not in settings
    assert "palm_arch" not in text
    # the same default numbers at another ablation size are other worlds too
    run(
        {"default": default, "palm_arch": _row("element", 0.8, arch)},
        {"elements": {"palm_arch": arch}},
    )
    write_ablation(tmp_path, "x", audit, {"default": default}, {"ablation_overrides": []})
    assert list(json.loads((tmp_path / "world.json").read_text())["ablation"]) == ["default"]
