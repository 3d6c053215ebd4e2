"""The image pipeline's heads on the tiny world's MANO-format model and an untrained tiny PHRIT
checkpoint: shapes, gradients, the degenerate-skeleton guard, the template correspondence."""

import numpy as np
import pytest
import torch

from phrit.layer.model import HandModel
from phrit.mano import ManoLayer
from phrit.nets.image_heads import (
    LixelMeshHead,
    ManoHead,
    PhritHead,
    PoseStage,
    replace_degenerate,
    rot6d_to_matrix,
    template_correspondence,
)
from phrit.nets.resnet import ResNet
from tests.helpers import tiny_phrit_checkpoint

S = 64


@pytest.fixture(scope="module")
def mano(tiny_world):
    return ManoLayer(tiny_world / "mano" / "MANO_RIGHT.pkl")


@pytest.fixture(scope="module")
def phrit_ckpt(tiny_world, tmp_path_factory):
    return tiny_phrit_checkpoint(tiny_world, tmp_path_factory.mktemp("heads"))


def _batch(bsz=2):
    torch.manual_seed(0)
    K = torch.tensor([[180.0, 0, 31.5], [0, 180, 31.5], [0, 0, 1]]).repeat(bsz, 1, 1)
    return torch.randn(bsz, 3, S, S), K, torch.tensor([False, True])[:bsz]


def _stage():
    net = ResNet(18, 0.125)
    return net, PoseStage(net.out_channels, (8, 8, 8), depth_bins=8)


def test_rot6d_gives_rotations_and_the_identity():
    r = rot6d_to_matrix(torch.randn(5, 6))
    eye = torch.eye(3).expand(5, 3, 3)
    assert torch.allclose(r @ r.transpose(1, 2), eye, atol=1e-5)
    assert torch.allclose(torch.linalg.det(r), torch.ones(5), atol=1e-5)
    assert torch.allclose(rot6d_to_matrix(torch.tensor([1.0, 0, 0, 0, 1, 0])), torch.eye(3))


def test_pose_stage_keypoints_project_to_their_lixel_positions():
    net, stage = _stage()
    img, K, _ = _batch()
    pose = stage(net(img), K, S)
    assert pose.keypoints.shape == (2, 21, 3) and pose.lixel.hx.shape == (2, 21, 16)
    p = pose.keypoints @ K.transpose(1, 2)
    uv = p[..., :2] / p[..., 2:]
    assert torch.allclose(uv, pose.lixel.position[..., :2] * S - 0.5, atol=1e-3)
    # RootNet's prior at delta = 0 (zero-initialised): f * 0.15 m / S
    assert torch.allclose(pose.z_root, torch.full((2,), 180 * 0.15 / S))


def _check_grads(out, modules):
    loss = out.vertices.square().mean() + out.keypoints.square().mean()
    loss.backward()
    for m in modules:
        assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in m.parameters())


def test_mano_head_forward_backward(mano):
    net, stage = _stage()
    head = ManoHead(mano, net.out_channels, hidden=16)
    img, K, left = _batch()
    pose = stage(net(img), K, S)
    out = head(pose, K, S, left)
    assert out.vertices.shape == (2, mano.num_vertices, 3)
    # the mesh's wrist is the pose stage's
    assert torch.allclose(out.keypoints[:, 0], pose.keypoints[:, 0], atol=1e-6)
    _check_grads(out, [net, stage, head.mlp])
    assert all(p.grad is None for p in head.layer.parameters())


def test_lixel_mesh_head_forward_backward(mano):
    net, stage = _stage()
    head = LixelMeshHead(mano, net.out_channels, (8, 8, 8), depth_bins=8)
    img, K, left = _batch()
    feats = net(img)
    out = head(feats, stage(feats, K, S), K, S, left)
    assert out.vertices.shape == (2, mano.num_vertices, 3) and out.keypoints.shape == (2, 21, 3)
    _check_grads(out, [net, head.up, head.lixel])


@pytest.mark.parametrize("mesh", ["template", "canonical"])
def test_phrit_heads_forward_backward_from_the_template_skeleton(phrit_ckpt, mesh):
    layer = HandModel.from_checkpoint(phrit_ckpt, resolution=24, cache=False)
    net_ = layer.network
    tv = net_.template_vertices.numpy()
    if mesh == "template":
        head_layer = HandModel(net_, tv, net_.template_faces.numpy(), node_resolution=None)
        corr = None
    else:
        head_layer = layer
        corr = template_correspondence(
            tv, layer.canonical_vertices.numpy(), layer.canonical_faces.numpy()
        )
    net, stage = _stage()
    head = PhritHead(head_layer, net.out_channels, hidden=16, correspondence=corr)
    img, K, left = _batch()
    pose = stage(net(img), K, S)
    out = head(pose, K, S, left)
    # zero-initialised offsets: the template skeleton at the pose stage's wrist (mirrored left)
    assert torch.allclose(out.keypoints, head.template_skeletons(pose.keypoints[:, 0], left))
    assert not out.extras["degenerate"].any()
    assert out.template_vertices.shape == (2, len(tv), 3)
    assert out.vertices.shape == (2, head_layer.num_vertices, 3)
    # (the untrained layer's DeformNets start as identities: γ cannot move it yet)
    assert out.extras["gamma"].requires_grad
    _check_grads(out, [net, stage, head.skeleton_mlp])
    assert all(p.grad is None for p in head.layer.parameters())


def test_degenerate_skeletons_are_replaced_not_fatal(phrit_ckpt):
    layer = HandModel.from_checkpoint(phrit_ckpt, resolution=24, cache=False)
    net_ = layer.network
    tmpl = net_.canonical_keypoints[None].repeat(3, 1, 1)
    bad = tmpl.clone()
    bad[1] = 0.0  # every keypoint at one point: zero-length bones
    bad[2, 5:9] = bad[2, 5]  # a collapsed index finger
    bad[0, 3, 0] = float("nan")
    safe, flags = replace_degenerate(bad, tmpl + 1.0)
    assert flags.tolist() == [True, True, True]
    assert torch.allclose(safe, tmpl + 1.0)
    good, flags = replace_degenerate(tmpl, tmpl + 1.0)
    assert not flags.any() and torch.equal(good, tmpl)
    # a head whose skeleton MLP collapses every keypoint onto the wrist still runs
    head_layer = HandModel(
        net_, net_.template_vertices.numpy(), net_.template_faces.numpy(), node_resolution=None
    )
    net, stage = _stage()
    head = PhritHead(head_layer, net.out_channels, hidden=16)
    with torch.no_grad():
        head.skeleton_mlp[-1].bias.copy_(-head.template_skeleton.flatten() * 10.0)
    img, K, left = _batch()
    out = head(stage(net(img), K, S), K, S, torch.zeros(2, dtype=torch.bool))
    assert out.extras["degenerate"].all() and torch.isfinite(out.vertices).all()


def test_template_correspondence_of_the_template_itself_is_the_identity(mano):
    v = mano.v_template.numpy()
    f = mano.faces_right.numpy()
    tri, bary = template_correspondence(v, v, f)
    picked = (v[f[tri]] * bary[:, :, None]).sum(1)
    np.testing.assert_allclose(picked, v, atol=1e-9)
