"""Skeleton-driven reconstructors: the occupancy mesher on a field with a known surface."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from phrit.baselines.occupancy import PartOccupancyNetwork
from phrit.baselines.reconstruct import LbsOracle, OccupancyReconstructor
from phrit.layer.mesh import signed_volume
from phrit.tasks.occupancy import OccupancyTask
from tests.helpers import save_task_checkpoint, template

RADIUS = 0.02


@pytest.fixture
def checkpoint(tmp_path):
    """An OccupancyTask checkpoint of a small HALO (keypoints) network."""
    config = {"frames": "keypoints", "shape_code": True, "hidden": 8, "layers": 2}
    task = OccupancyTask(
        network=config,
        loss={"part_weight": 0.5},
        optimizer={"lr": 1e-3, "milestones": [0.5], "gamma": 0.5},
    )
    return save_task_checkpoint(task, tmp_path / "halo.ckpt"), task.network


def test_checkpoint_round_trip(checkpoint):
    path, net = checkpoint
    loaded = PartOccupancyNetwork.from_checkpoint(path)
    for (k, a), (_, b) in zip(net.state_dict().items(), loaded.state_dict().items(), strict=True):
        assert torch.equal(a, b), k


def test_occupancy_mesh_of_a_known_field_is_that_surface(checkpoint):
    """A field that is inside within RADIUS of the wrist (for every part) meshes to that sphere,
    through the skeleton-driven inputs and the MISE grid over the keypoints' box."""
    rec = OccupancyReconstructor(
        str(checkpoint[0]), resolution=65, initial_resolution=17, padding=0.03
    )

    def sphere(points, frames, root, lengths):
        d = torch.linalg.vector_norm(points - root[:, None], dim=-1)  # (B, N)
        return (100.0 * (RADIUS - d))[:, None].expand(-1, 16, -1)

    rec.network.forward = sphere
    kp = torch.as_tensor(template(), dtype=torch.float32)
    v, f = rec({"keypoints": kp, "joint_frames": torch.eye(4).expand(16, 4, 4)})
    dist = np.linalg.norm(v - kp[0].numpy(), axis=1)
    spacing = (kp.max(0).values - kp.min(0).values + 0.06).max().item() / 64
    assert np.abs(dist - RADIUS).max() < 0.5 * spacing
    assert signed_volume(v, f) == pytest.approx(4 / 3 * np.pi * RADIUS**3, rel=0.05)
    assert rec.last_stats["resolution"] == 65 and rec.last_stats["evaluations"] < 65**3 / 4
    assert "17³ -> 65³" in rec.describe()


def test_lbs_oracle_returns_the_fitted_mesh():
    v, f = np.random.default_rng(0).random((5, 3)), np.array([[0, 1, 2]])
    got_v, got_f = LbsOracle()({"lbs_vertices": v, "lbs_faces": f})
    np.testing.assert_array_equal(got_v, v)
    assert got_f is f
