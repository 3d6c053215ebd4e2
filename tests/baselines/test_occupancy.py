"""NASA / HALO occupancy networks: inputs, invariances, the loss, checkpoints."""

from __future__ import annotations

import math

import pytest
import torch

from phrit.baselines.occupancy import PartOccupancyNetwork, occupancy_loss
from phrit.layer.skeleton import make_frames
from tests.helpers import template


@pytest.fixture
def rest_hand() -> torch.Tensor:
    """A flat open right hand (21, 3), float64."""
    return torch.as_tensor(template())


def _rotation(angle: float, axis: int) -> torch.Tensor:
    c, s = math.cos(angle), math.sin(angle)
    i, j = [a for a in range(3) if a != axis]
    r = torch.eye(3, dtype=torch.float64)
    r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
    return r


def _random_frames(b: int, gen: torch.Generator) -> torch.Tensor:
    q, _ = torch.linalg.qr(torch.randn(b, 16, 3, 3, generator=gen, dtype=torch.float64))
    q = q * torch.sign(torch.linalg.det(q))[..., None, None]
    return make_frames(q, 0.05 * torch.randn(b, 16, 3, generator=gen, dtype=torch.float64))


@pytest.mark.parametrize("frames", ["ground_truth", "keypoints"])
def test_logits_are_invariant_to_a_rigid_motion_of_everything(rest_hand, frames):
    gen = torch.Generator().manual_seed(0)
    net = PartOccupancyNetwork(frames=frames, hidden=16, layers=3).double()
    kp = rest_hand[None]
    gt = _random_frames(1, gen)
    pts = kp[:, :1] + 0.05 * torch.randn(1, 50, 3, generator=gen, dtype=torch.float64)
    rot, t = _rotation(0.7, 1) @ _rotation(-0.4, 0), torch.tensor([0.1, -0.2, 0.3]).double()
    motion = make_frames(rot, t)
    logits = net(pts, **net.drive(kp, gt))
    moved = net(pts @ rot.T + t, **net.drive(kp @ rot.T + t, motion @ gt))
    assert logits.shape == (1, 16, 50)
    assert torch.allclose(logits, moved, atol=1e-9)


def test_halo_depends_on_bone_lengths_and_nasa_does_not(rest_hand):
    gen = torch.Generator().manual_seed(1)
    gt = _random_frames(1, gen)
    pts = torch.randn(1, 20, 3, generator=gen, dtype=torch.float64) * 0.05
    longer = rest_hand.clone()
    longer[4] = rest_hand[3] + 1.5 * (rest_hand[4] - rest_hand[3])  # a longer thumb tip bone
    for shape_code, changes in ((False, False), (True, True)):
        net = PartOccupancyNetwork(
            frames="ground_truth", shape_code=shape_code, hidden=8, layers=2
        ).double()
        a = net(pts, **net.drive(rest_hand[None], gt))
        b = net(pts, **net.drive(longer[None], gt))
        assert (not torch.allclose(a, b)) == changes


def test_ground_truth_frames_are_required_and_checked(rest_hand):
    net = PartOccupancyNetwork(frames="ground_truth")
    with pytest.raises(ValueError, match="joint_frames: .*none were given"):
        net.drive(rest_hand[None].float())
    with pytest.raises(ValueError, match=r"joint_frames: expected shape \(B, 16, 4, 4\)"):
        net.drive(rest_hand[None].float(), torch.eye(4).expand(1, 15, 4, 4))
    with pytest.raises(ValueError, match="frames must be one of"):
        PartOccupancyNetwork(frames="bones")


def test_loss_at_zero_logits_is_log_two():
    net = PartOccupancyNetwork(smooth_max_beta=1e6)
    logits = torch.zeros(2, 16, 10)
    labels = torch.randint(0, 2, (2, 10)).float()
    parts = torch.randint(0, 16, (2, 10))
    terms = occupancy_loss(net, logits, labels, parts, part_weight=0.5)
    # smooth max of equal logits -> 0 (+ log(16)/beta ~ 0): BCE(0) = log 2 for both terms
    assert terms["occupancy"].item() == pytest.approx(math.log(2), abs=1e-4)
    assert terms["part"].item() == pytest.approx(math.log(2), abs=1e-6)
    assert terms["loss"].item() == pytest.approx(1.5 * math.log(2), abs=1e-4)


def test_max_blend_takes_the_most_confident_part():
    logits = torch.full((1, 16, 3), -5.0)
    logits[0, 7, 1] = 2.0
    assert PartOccupancyNetwork.max_blend(logits).tolist() == [[-5.0, 2.0, -5.0]]


def test_from_checkpoint_names_bad_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.ckpt"):
        PartOccupancyNetwork.from_checkpoint(tmp_path / "nope.ckpt")
    bad = tmp_path / "other.ckpt"
    torch.save({"state_dict": {}}, bad)
    with pytest.raises(ValueError, match="other.ckpt: not an occupancy-task checkpoint"):
        PartOccupancyNetwork.from_checkpoint(bad)
