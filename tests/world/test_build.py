"""The built world: formats read back, the fitted model's error, registrations, atomicity."""

import json
import shutil

import numpy as np
import pytest
import torch

from phrit.formats.freihand import read_freihand
from phrit.formats.mano_model import load_mano_model
from phrit.formats.mano_scans import list_mano_scans, read_registration
from phrit.formats.ply import read_ply
from phrit.formats.yt3d import read_yt3d
from phrit.mano import ManoLayer
from phrit.world.build import summary


def test_layout_and_sizes(tiny_world):
    stats = json.loads((tiny_world / "world.json").read_text())["stats"]
    assert stats["scans"] == {"train": 4, "test": 1}
    assert len(list_mano_scans(tiny_world / "scans", "train")) == 4
    assert len(list_mano_scans(tiny_world / "scans", "test")) == 1
    assert (tiny_world / "contact_sheet.png").stat().st_size > 10_000
    model = load_mano_model(tiny_world / "mano" / "MANO_RIGHT.pkl")
    assert model.v_template.shape == (778, 3) and model.posedirs.shape == (778, 3, 135)
    assert model.tip_vertex_ids.shape == (5,)


def test_true_hands_are_closed(tiny_world):
    for split in ("train", "test"):
        for path in sorted((tiny_world / "truth" / split).glob("*.ply")):
            import trimesh

            t = read_ply(path)
            assert trimesh.Trimesh(t.vertices, t.faces, process=False).is_watertight, path


def test_fit_error_is_small_but_not_zero(tiny_world):
    err = json.loads((tiny_world / "world.json").read_text())["stats"]["fit_error"]
    for split in ("train", "test"):
        for key in ("v2s_recon_to_true_mean_mm", "v2s_true_to_recon_mean_mm"):
            assert 0.01 < err[split][key] < 5.0, (split, key, err[split][key])


def test_registrations_reproduce_their_vertices(tiny_world):
    layer = ManoLayer(tiny_world / "mano" / "MANO_RIGHT.pkl", dtype=torch.float64)
    for split in ("train", "test"):
        for rec in list_mano_scans(tiny_world / "scans", split):
            reg = read_registration(rec.registration_path)
            out = layer(
                pose=torch.as_tensor(reg.pose)[None],
                betas=torch.as_tensor(reg.betas)[None],
                transl=torch.as_tensor(reg.trans)[None],
            )
            assert (out.vertices[0].numpy() - reg.v).__abs__().max() < 1e-6
            np.testing.assert_allclose(out.joints[0].numpy(), reg.J_transformed, atol=1e-6)


def test_scans_have_holes_and_normals(tiny_world):
    recs = list_mano_scans(tiny_world / "scans", "train")
    scan = read_ply(recs[0].scan_path)
    truth = read_ply(tiny_world / "truth" / "train" / f"{recs[0].name}.ply")
    assert scan.normals is not None and scan.faces is not None
    assert len(scan.faces) < len(truth.faces)  # a hole was cut
    np.testing.assert_allclose(np.linalg.norm(scan.normals, axis=1), 1.0, atol=1e-5)


def test_yt3d_and_freihand_read_back(tiny_world):
    test = read_yt3d(tiny_world / "yt3d" / "test.json")
    assert len(test) == 4 and test.is_left.tolist() == [False, False, True, True]
    truth_kp = json.loads((tiny_world / "yt3d" / "truth" / "test_keypoints.json").read_text())
    assert len(truth_kp) == 4
    fh = read_freihand(tiny_world / "freihand", "training")
    assert fh.xyz.shape == (2, 21, 3) and fh.mano.shape == (2, 61)
    # the mano vector holds the registration (pose 48 | betas 10 | trans 3) that gives verts,
    # for the left hand (sample 1) in the layer's left convention
    assert fh.is_left.tolist() == [False, True]
    layer = ManoLayer(tiny_world / "mano" / "MANO_RIGHT.pkl", dtype=torch.float64)
    m = torch.as_tensor(fh.mano)
    out = layer(
        pose=m[:, :48], betas=m[:, 48:58], transl=m[:, 58:], is_left=torch.as_tensor(fh.is_left)
    )
    np.testing.assert_allclose(out.vertices.numpy(), fh.verts, atol=1e-6)
    right = layer(pose=m[1:, :48], betas=m[1:, 48:58], transl=m[1:, 58:])
    assert np.abs(right.vertices.numpy() - fh.verts[1:]).max() > 0.01  # not a right hand


def test_interrupted_build_leaves_nothing(tmp_path, monkeypatch):
    from phrit.world import build as build_mod
    from tests.helpers import compose_world

    def boom(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(build_mod, "generate_world", boom)
    out = tmp_path / "w"
    with pytest.raises(KeyboardInterrupt):
        build_mod.build(compose_world(out))
    assert not out.exists()
    assert not list(tmp_path.glob(".w.build-*"))  # the build's temporary folder is gone too


def test_a_clean_build_raises_no_warning_and_logs_each_long_step_and_a_short_summary(
    tiny_world_build,
):
    b = tiny_world_build
    assert [f"{w.category.__name__}: {w.message}" for w in b.warnings] == []
    # each long step's progress (phrit.world.progress), at least its last line
    for done in (
        "fitting the MANO-format model: 48/48 posed hands",  # 12 identities x 4 poses
        "YT3D sequences: 6/6 frames posed and registered",  # (1 + 2) sequences x 2 frames
        "FreiHAND training samples: 2/2 posed",
        "FreiHAND training samples: 2/2 registered",
        "scanning: 5/5 scans",
        "registering: 5/5 scans",
        "rendering the FreiHAND training images: 4/4 images",  # 2 samples x gs, sample
        "rendering the DHM images: 6/6 images",  # 3 poses x 2 cameras
    ):
        assert any(line.startswith(done + ", ") for line in b.lines), done
    # the end of each step: a few short lines; the JSON is in world.json only
    renderer = b.stats["images"]["renderer"]
    core_end = b.lines.index(next(line for line in b.lines if line.startswith("world written")))
    assert b.lines[core_end : core_end + 4] == summary(b.root, b.core)
    assert b.lines[core_end + 1 : core_end + 3] == [
        "  scans: 4 train, 1 test; YT3D frames: 2 train, 4 test",
        "  image sets (FreiHAND, DHM): not built; the image benchmarks build them when first run "
        "(make data-images builds them now)",
    ]
    assert b.lines[core_end].startswith(f"world written to {b.root} in ")
    assert b.lines[-3].startswith(f"image sets written to {b.root} in ")
    assert b.lines[-2:] == [
        "  FreiHAND samples: 2 training, 1 evaluation",
        f"  images: 5 FreiHAND, 6 DHM ({renderer} renderer)",
    ]
    assert all(len(line) < 300 and "{" not in line for line in b.lines)
    meta = json.loads((b.root / "world.json").read_text())["stats"]
    assert meta["scans"] == b.stats["scans"] and meta["freihand"] == b.stats["freihand"]


def test_the_summary_names_the_audit_figures_and_those_outside_their_target(tmp_path):
    stats = {
        "seconds": 423.4,
        "scans": {"train": 36, "test": 8},
        "yt3d_frames": {"train": 12, "test": 12},
        "freihand": {"training": 800, "evaluation": 200},
        "images": {
            "renderer": "gl",
            "freihand": {"training": {"images": 3200}, "evaluation": {"images": 200}},
            "dhm": {"images": {"train": 432, "test": 144}},
        },
        "audit": {
            "targets": {
                "v2s_scan_to_recon_mm": {"target": 1.57, "tolerance": 0.3, "got": 1.311},
                "v2s_recon_to_scan_mm": {"target": 2.9, "tolerance": 0.5, "got": 2.150},
                "v2v_scan_to_recon_mm": {"target": 3.9, "tolerance": 0.5, "got": 3.584},
            }
        },
    }
    for t in stats["audit"]["targets"].values():
        t["within"] = abs(t["got"] - t["target"]) <= t["tolerance"]
    assert summary(tmp_path / "world", stats) == [
        f"world written to {tmp_path / 'world'} in 423 s (sizes, fit errors, audit: world.json, "
        "AUDIT.md)",
        "  scans: 36 train, 8 test; YT3D frames: 12 train, 12 test",
        "  FreiHAND samples: 800 training, 200 evaluation",
        "  images: 3400 FreiHAND, 576 DHM (gl renderer)",
        "  audit, test scans: V2S scan→recon 1.31 mm (target 1.57 ± 0.3); V2S recon→scan 2.15 mm "
        "(target 2.90 ± 0.5, outside); V2V scan→recon 3.58 mm (target 3.90 ± 0.5)",
    ]


def test_make_data_leaves_the_image_sets_to_a_step_of_their_own(tiny_world_build):
    assert tiny_world_build.core["freihand"] == {} and tiny_world_build.core["images"] == {}
    assert tiny_world_build.stats["freihand"] == {"training": 2, "evaluation": 1}
    assert (tiny_world_build.root / "freihand" / "evaluation_xyz.json").is_file()
    assert (tiny_world_build.root / "images_contact_sheet.png").is_file()


def test_image_sets_there_are_kept_without_generating(tiny_world, monkeypatch):
    from phrit.world import build as build_mod
    from tests.helpers import compose_world

    def boom(*args, **kwargs):
        raise AssertionError("generated again")

    monkeypatch.setattr(build_mod, "generate_world", boom)
    stats = build_mod.build(compose_world(tiny_world), image_sets=True)
    assert stats["freihand"] == {"training": 2, "evaluation": 1}


def test_image_sets_need_a_built_world_and_an_interrupted_step_loses_nothing(
    tiny_world, tmp_path, monkeypatch
):
    from phrit.world import build as build_mod
    from tests.helpers import compose_world

    with pytest.raises(build_mod.OutDirError, match=f"world.out_dir={tmp_path / 'none'}: no "):
        build_mod.add_image_sets(compose_world(tmp_path / "none"))
    # a world whose image sets were never added (its world.json says so)
    out = tmp_path / "w"
    shutil.copytree(tiny_world, out, ignore=shutil.ignore_patterns("freihand", "dhm"))
    meta = json.loads((out / "world.json").read_text())
    meta["config"]["out_dir"] = str(out)
    meta["stats"]["freihand"], meta["stats"]["images"] = {}, {}
    (out / "world.json").write_text(json.dumps(meta))

    def interrupted(cfg, part):
        assert part == "image_sets"
        raise KeyboardInterrupt

    monkeypatch.setattr(build_mod, "generate_world", interrupted)
    with pytest.raises(KeyboardInterrupt):
        build_mod.build(compose_world(out), image_sets=True)
    assert json.loads((out / "world.json").read_text()) == meta
    assert not (out / "freihand").exists() and not list(tmp_path.glob(".w.build-*"))
