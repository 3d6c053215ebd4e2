"""The FreiHAND samples' generation helpers: left hands (mirror, share) and the coarser true
hands of the image sets (refinement, correspondence)."""

import numpy as np
import pytest
import torch

from phrit.mano import ManoLayer
from phrit.world.generate import (
    HandSample,
    coarse_correspondence,
    image_hand_model,
    left_sample,
    mirror_sample,
)
from phrit.world.model_template import decimated_template
from phrit.world.template import load_webxr_hand
from phrit.world.true_hand import TrueHandModel
from tests.helpers import make_model


def test_left_share_is_exact_and_evenly_spread():
    assert [left_sample(i, 0.5) for i in range(6)] == [False, True] * 3
    assert not any(left_sample(i, 0.0) for i in range(50))
    assert all(left_sample(i, 1.0) for i in range(50))
    picks = np.array([left_sample(i, 0.3) for i in range(100)])
    assert picks.sum() == 30 and np.diff(np.flatnonzero(picks)).max() <= 4


def test_mirrored_sample_is_what_the_left_layer_gives():
    """mirror_sample's registration, evaluated by ManoLayer(is_left=True), is the mirrored
    right-hand registration; keypoints and vertices are mirrored x -> -x."""
    layer = ManoLayer(make_model(), flat_hand_mean=True, dtype=torch.float64)
    rng = np.random.default_rng(0)
    pose, betas, trans = rng.normal(0, 0.3, 48), rng.normal(0, 1, 10), np.array([0.02, -0.01, 0.6])
    out = layer(
        pose=torch.tensor(pose[None]),
        betas=torch.tensor(betas[None]),
        transl=torch.tensor(trans[None]),
    )
    v, j = out.vertices[0].numpy(), out.joints[0].numpy()
    kp = rng.normal(size=(21, 3))
    reg = {"pose": pose, "betas": betas, "trans": trans, "v": v, "J_transformed": j}
    s = HandSample(0, 0, v.copy(), kp, pose.copy(), trans.copy(), dict(reg))
    mirror_sample(s)
    m = np.array([-1.0, 1.0, 1.0])
    assert s.is_left
    np.testing.assert_array_equal(s.keypoints, kp * m)
    np.testing.assert_array_equal(s.vertices, v * m)
    np.testing.assert_array_equal(s.registration["betas"], betas)
    left = layer(
        pose=torch.tensor(s.registration["pose"][None]),
        betas=torch.tensor(betas[None]),
        transl=torch.tensor(s.registration["trans"][None]),
        is_left=True,
    )
    np.testing.assert_allclose(left.vertices[0].numpy(), s.registration["v"], atol=1e-12)
    np.testing.assert_allclose(left.vertices[0].numpy(), v * m, atol=1e-12)
    np.testing.assert_allclose(left.joints[0].numpy(), s.registration["J_transformed"], atol=1e-12)


def test_coarse_correspondence_is_exact_on_the_refined_rest_template():
    """The model template's points on a Loop x1 hand, carried up to Loop x2, are the points
    on the Loop x2 hand (exactly, for the rest template, which refines linearly)."""
    fine = TrueHandModel(load_webxr_hand(), refine_iterations=2)
    coarse = image_hand_model(fine, 1)
    assert len(coarse.rest_vertices) == 4630 and image_hand_model(fine, 2) is fine
    mt = decimated_template(
        fine.template.vertices,
        fine.template.faces,
        fine.rest_vertices,
        fine.faces,
        fine.weights,
        400,
    )
    C = coarse_correspondence(mt, fine, coarse)
    assert C.shape == (len(mt.vertices), 4630)
    np.testing.assert_allclose(
        C @ coarse.rest_vertices, mt.correspondence @ fine.rest_vertices, atol=1e-12
    )
    with pytest.raises(ValueError, match=r"expected 0\.\.2 \(world.refine_iterations\), got 3"):
        image_hand_model(fine, 3)


def test_extra_training_scans_leave_every_other_draw_of_the_world_bitwise_unchanged():
    """The scaling study's worlds (conf/world/scaling_*.yaml) add training subjects and poses
    without moving the test scans, their truths, the core training scans or the model."""
    from phrit.world.generate import generate_world
    from tests.helpers import compose_world

    base = generate_world(compose_world("/tmp/unused"))
    more = generate_world(
        compose_world(
            "/tmp/unused", ["world.scans.extra_train_subjects=2", "world.scans.extra_train_poses=1"]
        )
    )
    assert base.extra_train == [] and base.train_scans == base.train
    for a, b in zip(base.train + base.test, more.train + more.test, strict=True):
        assert (a.subject, a.pose_id) == (b.subject, b.pose_id)
        for name in ("vertices", "keypoints", "mano_pose", "transl"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        np.testing.assert_array_equal(a.scan.points, b.scan.points)
        np.testing.assert_array_equal(a.scan.normals, b.scan.normals)
        for key in ("pose", "betas", "trans", "v"):
            np.testing.assert_array_equal(a.registration[key], b.registration[key])
    np.testing.assert_array_equal(base.model.shapedirs, more.model.shapedirs)
    np.testing.assert_array_equal(base.model.posedirs, more.model.posedirs)
    for split, seqs in base.sequences.items():
        for sa, sb in zip(seqs, more.sequences[split], strict=True):
            for fa, fb in zip(sa, sb, strict=True):
                np.testing.assert_array_equal(fa.registration["v"], fb.registration["v"])
    # tiny world: 2 subjects x 2 poses, 1 test subject (number 2); extras: the core subjects'
    # third pose, then subjects 3 and 4 (after the test subject) in all three poses
    got = [(s.subject, s.pose_id) for s in more.extra_train]
    assert got == [(0, 2), (1, 2)] + [(s, p) for s in (3, 4) for p in range(3)]
    assert {s.subject for s in more.test} == {2}
    core_poses = {s.pose_id: s.local_pose for s in more.train if s.subject == 0}
    for s in more.extra_train:  # every training subject performs the same poses
        if s.pose_id in core_poses:
            np.testing.assert_array_equal(s.local_pose, core_poses[s.pose_id])
        assert s.scan is not None and s.registration["v"].shape == (len(more.model.v_template), 3)
    assert not np.allclose(more.extra_train[0].vertices, base.train[0].vertices)


def test_extra_training_subjects_beyond_the_model_fit_identities_are_refused():
    from phrit.world.generate import generate_world
    from tests.helpers import compose_world

    with pytest.raises(ValueError, match="extra_train_subjects"):
        generate_world(compose_world("/tmp/unused", ["world.scans.extra_train_subjects=11"]))
    with pytest.raises(ValueError, match="must not be negative"):
        generate_world(compose_world("/tmp/unused", ["world.scans.extra_train_poses=-1"]))


_REGISTRATIONS = """
import sys
import numpy as np
from phrit.world.generate import generate_world
from tests.helpers import compose_world
w = generate_world(compose_world("/tmp/unused"), part="scans")
np.save(sys.argv[1], np.stack([s.registration["v"] for s in w.train + w.test]))
"""


def test_the_world_is_the_same_whatever_thread_count_the_machine_gives(tmp_path):
    """``world.threads`` pins torch's and BLAS's threads: the tiny world built under
    OMP_NUM_THREADS=1 and =2 has the same registrations to the bit (without the pin they
    differed by millimetres: the registration fits amplify the sums' round-off)."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    out = {}
    for n in (1, 2):
        env = {**os.environ, "OMP_NUM_THREADS": str(n), "OPENBLAS_NUM_THREADS": str(n)}
        out[n] = tmp_path / f"reg{n}.npy"
        subprocess.run(
            [sys.executable, "-c", _REGISTRATIONS, str(out[n])], cwd=root, env=env, check=True
        )
    np.testing.assert_array_equal(np.load(out[1]), np.load(out[2]))


def test_pinned_threads_restores_the_count_and_rejects_a_bad_one():
    from phrit.world.generate import pinned_threads

    before = torch.get_num_threads()
    with pinned_threads(1):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == before
    with pytest.raises(ValueError, match="world.threads"):
        with pinned_threads(0):
            pass
