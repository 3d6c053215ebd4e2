"""The stress corpus of phrit-fit (phrit.world.stress): its axes, its poses, its meshes."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from phrit.conventions import PART_FINGER, PART_LEVEL
from phrit.fitting.scan import is_closed
from phrit.world import stress
from phrit.world.poses import DEG
from phrit.world.template import load_webxr_hand
from phrit.world.true_hand import IdentityRanges, TrueHandModel, sample_identities


def test_twenty_cases_cover_every_axis_and_mix_them():
    cases = stress.case_list(20)
    assert len({c.name for c in cases}) == 20
    assert {c.identity for c in cases} == set(stress.IDENTITIES)
    assert {c.pose for c in cases} == set(stress.POSES)
    assert {c.surface for c in cases} == set(stress.SURFACES)
    assert {c.side for c in cases} == set(stress.SIDES)
    assert {c.units for c in cases} == set(stress.UNITS)
    # mixed, not one axis at a time: every identity meets four poses, both surfaces
    for ident in stress.IDENTITIES:
        mine = [c for c in cases if c.identity == ident]
        assert len({c.pose for c in mine}) == 4
        assert {c.surface for c in mine} == set(stress.SURFACES)
    with_arm = [c.forearm_m for c in cases if c.forearm_m > 0]
    assert len(with_arm) == 10 and min(with_arm) >= 0.05 and max(with_arm) <= 0.15
    assert {c.surface for c in cases if c.forearm_m > 0} == set(stress.SURFACES)
    rotations = np.array([c.rotation for c in cases])
    assert len(np.unique(rotations.round(6), axis=0)) == 20  # every case its own orientation
    assert stress.case_list(20) == cases and stress.case_list(20, seed=1) != cases


def test_named_poses():
    rng = np.random.default_rng(0)
    np.testing.assert_array_equal(stress.local_pose("rest", rng), np.zeros((16, 2)))
    fist = stress.local_pose("fist", rng)
    fingers = (PART_FINGER >= 1) & (PART_LEVEL <= 1) & (PART_LEVEL >= 0)
    assert (fist[fingers, 0] > 60 * DEG).all()
    spread = stress.local_pose("spread", rng)
    index_mcp = np.flatnonzero((PART_FINGER == 1) & (PART_LEVEL == 0))[0]
    pinky_mcp = np.flatnonzero((PART_FINGER == 4) & (PART_LEVEL == 0))[0]
    assert spread[index_mcp, 1] * spread[pinky_mcp, 1] < 0  # fanned apart
    assert min(abs(spread[index_mcp, 1]), abs(spread[pinky_mcp, 1])) > 15 * DEG
    assert (spread[:, 0] == 0).all()
    with pytest.raises(ValueError, match="'wave': not one of rest"):
        stress.local_pose("wave", rng)


def test_remesh_of_a_sphere_is_closed_with_the_target_vertex_count_and_its_volume():
    r = 0.05

    def sdf(p):
        return np.linalg.norm(p, axis=1) - r

    v, f = stress.remesh(sdf, np.full(3, -r), np.full(3, r))
    assert 1000 <= len(v) <= 3000
    assert is_closed(v, f)
    mesh = trimesh.Trimesh(v, f, process=False)
    assert mesh.volume == pytest.approx(4 / 3 * np.pi * r**3, rel=0.03)  # outward, positive


@pytest.fixture(scope="module")
def hand():
    model = TrueHandModel(load_webxr_hand(), refine_iterations=1)
    ident = sample_identities(1, np.random.default_rng(0), IdentityRanges())[0]
    v, k = model.shape(ident)
    return model, v, k


def test_a_forearm_extends_the_closed_hand_by_its_length(hand):
    model, v, k = hand
    axis = (k[9] - k[0]) / np.linalg.norm(k[9] - k[0])
    below = {}
    for length in (0.0, 0.1):
        sdf, lo, hi = stress.with_forearm(v, model.faces, k, length)
        mv, mf = stress.remesh(sdf, lo, hi)
        assert is_closed(mv, mf) and trimesh.Trimesh(mv, mf, process=False).volume > 0
        below[length] = -((mv - k[0]) @ axis).min()
    assert below[0.0] < 0.03  # the hand alone ends at its wrist
    assert below[0.1] == pytest.approx(0.1, abs=0.006)  # the forearm 10 cm below the wrist


def test_a_long_palm_is_longer_and_keeps_its_fingers(hand):
    model, _, k = hand
    ident = sample_identities(1, np.random.default_rng(0), IdentityRanges())[0]
    from dataclasses import replace

    from phrit.conventions import FINGER_BONES

    scale = ident.bone_scale.copy()
    scale[FINGER_BONES.reshape(-1) - 1] /= 1.2
    _, k2 = model.shape(replace(ident, palm_length=1.2, bone_scale=scale))
    palm, palm2 = np.linalg.norm(k[9] - k[0]), np.linalg.norm(k2[9] - k2[0])
    assert palm2 / palm == pytest.approx(1.2, abs=0.03)
    finger = np.linalg.norm(np.diff(k[[9, 10, 11, 12]], axis=0), axis=1).sum()
    finger2 = np.linalg.norm(np.diff(k2[[9, 10, 11, 12]], axis=0), axis=1).sum()
    assert finger2 / finger == pytest.approx(1.0, abs=0.03)


def test_cases_from_a_built_world(tiny_world, tmp_path):
    cases = stress.build_corpus(tiny_world, tmp_path, n=4)
    from phrit.fitting.scan import load_scan

    for case in cases:
        truth = np.load(tmp_path / case.name / "truth.npz")
        tv = truth["truth_vertices"]
        scan = load_scan(tmp_path / case.name / "input.ply", is_left=case.side != "right")
        assert scan.scale == {"m": 1.0, "cm": 0.01, "mm": 0.001}[case.units]  # units detected
        assert scan.closed == (case.surface == "closed")
        if case.surface == "closed":
            assert 1000 <= len(scan.points) <= 3000
        # in the fitting frame the input lies on the truth (a forearm aside)
        d = stress.signed_distance(tv, truth["truth_faces"], scan.points)
        near = np.abs(d) < 0.005
        assert near.mean() > (0.5 if case.forearm_m > 0 else 0.97)
    # a left copy with the mirror's corner order winds inwards, the reversed one outwards
    import dataclasses

    left = [
        dataclasses.replace(cases[0], side=s, surface="closed", forearm_m=0.0, name=f"00_{s}")
        for s in ("left_mirrored", "left_reversed")
    ]
    cfg, model, resolve = stress._world_models(tiny_world)
    vols = []
    for case in left:
        pv, pf, _ = stress.make_case(case, cfg, model, resolve)["input"]
        vols.append(trimesh.Trimesh(pv, pf, process=False).volume)
    assert vols[0] < 0 < vols[1] and vols[0] == pytest.approx(-vols[1])
    # a second build keeps the cases written
    before = (tmp_path / cases[0].name / "truth.npz").stat().st_mtime_ns
    stress.build_corpus(tiny_world, tmp_path, n=4)
    assert (tmp_path / cases[0].name / "truth.npz").stat().st_mtime_ns == before
