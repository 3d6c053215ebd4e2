"""Occupancy samples of the scans (NASA / HALO training data)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from phrit.data.occupancy import OccupancyDataModule, OccupancyDataset
from phrit.data.scans import ScanDataset
from phrit.geometry import contains


@pytest.fixture(scope="module")
def scans(tiny_world):
    return ScanDataset(
        tiny_world / "scans",
        "train",
        tiny_world / "mano" / "MANO_RIGHT.pkl",
        num_surface=1,
        num_off_surface=0,
    )


@pytest.fixture(scope="module")
def occupancy(scans):
    return OccupancyDataset(scans, num_points=256, pool_size=1024, label_mesh="registration")


def test_labels_are_the_inside_test_of_the_registration(scans, occupancy):
    faces = np.asarray(scans.model.f)
    for i in range(len(occupancy)):
        pts, labels = occupancy.pool_points[i], occupancy.pool_labels[i]
        want = contains(scans.registrations[i].astype(np.float64), faces, pts.astype(np.float64))
        np.testing.assert_array_equal(labels.astype(bool), want)
        assert 0.05 < labels.mean() < 0.95  # both classes present


def test_joint_frames_put_the_root_on_the_wrist_keypoint(scans, occupancy):
    sample = occupancy[0]
    assert sample["points"].shape == (256, 3) and sample["occupancy"].shape == (256,)
    assert sample["joint_frames"].shape == (16, 4, 4)
    # keypoint 0 (wrist) is MANO joint 0, the translation of the root frame
    torch.testing.assert_close(
        sample["joint_frames"][0, :3, 3], sample["keypoints"][0], atol=1e-5, rtol=0
    )
    assert sample["point_parts"].min() >= 0 and sample["point_parts"].max() < 16


def test_evaluation_view_is_fixed_and_training_draws_vary(occupancy):
    view = occupancy.evaluation_view(seed=3)
    assert torch.equal(view[1]["points"], view[1]["points"])
    assert not torch.equal(occupancy[1]["points"], occupancy[1]["points"])


def test_open_scans_cannot_label_occupancy(scans):
    # the tiny world's scans have a hole (world.scans.holes=1)
    with pytest.raises(ValueError, match=r"\.ply: cannot label occupancy: .*not closed"):
        OccupancyDataset(scans, num_points=16, pool_size=64, label_mesh="scan")
    with pytest.raises(ValueError, match="label_mesh must be one of"):
        OccupancyDataset(scans, label_mesh="truth")


def test_datamodule_splits(tiny_world):
    dm = OccupancyDataModule(
        str(tiny_world / "scans"),
        str(tiny_world / "mano" / "MANO_RIGHT.pkl"),
        batch_size=2,
        num_val=1,
        num_points=32,
        pool_size=128,
        label_mesh="registration",
    )
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    assert batch["points"].shape == (2, 32, 3)
    assert len(dm.val_set) == 1
