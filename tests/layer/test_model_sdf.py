"""The layer's correspondence and posed-space signed distance (HandModel.correspondence,
canonical_points, sdf, rest_keypoints)."""

from __future__ import annotations

import copy

import pytest
import torch
import trimesh

from phrit.conventions import BONE_END, BONE_START, PART_BONE
from phrit.layer.model import HandModel
from phrit.layer.skeleton import mirror_keypoints
from tests.helpers import randomise_deformations, small_network, torch_rotation


@pytest.fixture(scope="module")
def net_layer(tiny_world):
    """A small network whose DeformNets and InvDeformNets have a real, independent effect (so
    the inverse maps are not the forward maps' inverses), and its layer at 48³."""
    torch.manual_seed(0)
    net = small_network(tiny_world)
    randomise_deformations(net, scale=0.05)
    return net, HandModel.from_network(net, resolution=48, node_resolution=None)


@pytest.fixture(scope="module")
def posed(net_layer):
    """One right hand: the rest skeleton turned by 0.6 rad and moved 3 cm, its mesh."""
    net, layer = net_layer
    rot = torch_rotation([0.2, 1.0, -0.4], 0.6)
    kp = (layer.rest_keypoints @ rot.T + torch.tensor([0.03, -0.01, 0.02]))[None]
    with torch.no_grad():
        out = layer(kp)
    return kp, out.vertices[0], out.faces


def _single_part(layer: HandModel) -> torch.Tensor:
    """Vertices deformed by one part alone (dominant skinning weight > 0.99)."""
    return (layer.skinning_weights.max(1).values > 0.99).nonzero().flatten()


def test_rest_keypoints_are_the_template_skeleton(net_layer):
    net, layer = net_layer
    kp = layer.rest_keypoints
    assert kp.shape == (21, 3)
    assert torch.equal(kp, net.canonical_keypoints)
    kp += 1.0  # a copy: the layer's skeleton is untouched
    assert not torch.equal(kp, net.canonical_keypoints)


def test_correspondence_of_the_template_mesh_is_its_own_vertices(tiny_world):
    """A layer whose canonical mesh is the template: each vertex lies on the template, so its
    face and barycentric coordinates give it back."""
    net = small_network(tiny_world)
    tv, tf = net.template_vertices, net.template_faces
    layer = HandModel(net, tv.numpy(), tf.numpy(), node_resolution=None)
    c = layer.correspondence()
    assert c.canonical.shape == (len(tv), 3) and c.face.shape == (len(tv),)
    assert c.face.dtype == torch.int64 and c.barycentric.shape == (len(tv), 3)
    assert torch.allclose(c.barycentric.sum(1), torch.ones(len(tv)))
    assert (c.barycentric >= 0).all()
    rebuilt = (c.barycentric[:, :, None] * tv[tf[c.face]]).sum(1)
    assert torch.allclose(rebuilt, tv, atol=1e-6)


def test_sign_far_outside_and_inside(net_layer, posed):
    net, layer = net_layer
    kp, verts, faces = posed
    mesh = trimesh.Trimesh(verts.numpy(), faces.numpy(), process=False)
    normals = torch.as_tensor(mesh.vertex_normals, dtype=torch.float32)
    ids = _single_part(layer)
    far = kp[0, :1] + torch.tensor([[0.4, 0.0, 0.0], [0.0, -0.5, 0.0], [0.0, 0.0, 0.6]])
    pts = torch.cat([far, verts[ids] - 0.002 * normals[ids], verts[ids] + 0.004 * normals[ids]])
    with torch.no_grad():
        d = layer.sdf(pts[None], kp)[0]
    assert (d[:3] > 0.2).all()  # 0.4-0.6 m from the wrist, the hand ~0.2 m long
    n = len(ids)
    assert (d[3 : 3 + n] < 0).float().mean() > 0.95
    assert (d[3 + n :] > 0).float().mean() > 0.95


def test_sdf_vanishes_on_the_layers_own_vertices(net_layer, posed):
    """Single-part vertices are inverted exactly by the Newton steps (to the 1 % weight of the
    other parts), so the distance is RefNet's at the canonical vertex (marching cubes' linear
    interpolation error at 48³). Blended vertices too, by the Newton step on the layer's
    blended map, but for the few where the weight grid's weights differ from the vertex's own
    (measured: p95 0.06 mm, median 0.003 mm; 0.71 / 0.20 mm with a part's own map alone)."""
    net, layer = net_layer
    kp, verts, _ = posed
    with torch.no_grad():
        d = layer.sdf(verts[None], kp)[0].abs()
        f_canon = net.refnet(layer.canonical_vertices).abs()
    ids = _single_part(layer)
    assert len(ids) > 10
    assert (d[ids] - f_canon[ids]).abs().max() < 2e-5, (d[ids] - f_canon[ids]).abs().max()
    blended = (layer.skinning_weights.max(1).values < 0.9).nonzero().flatten()
    assert len(blended) > 100
    err = (d[blended] - f_canon[blended]).abs()
    assert err.quantile(0.95) < 2e-4 and err.median() < 2e-5, (err.quantile(0.95), err.median())
    assert d.max() < 3e-3, d.max()


def test_canonical_points_of_vertices_are_their_canonical_vertices(net_layer, posed):
    net, layer = net_layer
    kp, verts, _ = posed
    ids = _single_part(layer)
    with torch.no_grad():
        c = layer.canonical_points(verts[ids][None], kp)
    assert c.canonical.shape == (1, len(ids), 3) and c.part.shape == (1, len(ids))
    assert c.face.shape == (1, len(ids)) and c.barycentric.shape == (1, len(ids), 3)
    assert torch.allclose(c.canonical[0], layer.canonical_vertices[ids], atol=1e-5)
    assert torch.equal(c.part[0], layer.skinning_weights[ids].argmax(1))
    want = layer.correspondence()
    same = c.face[0] == want.face[ids]
    assert same.float().mean() > 0.9  # ties between faces at shared edges aside
    # the same template point (to the canonical points' 1e-5 m)
    tv, tf = net.template_vertices, net.template_faces
    got = (c.barycentric[0][:, :, None] * tv[tf[c.face[0]]]).sum(1)
    ref = (want.barycentric[ids][:, :, None] * tv[tf[want.face[ids]]]).sum(1)
    assert torch.allclose(got, ref, atol=2e-5)


def test_gradients_match_finite_differences(net_layer, posed):
    net, layer = net_layer
    layer64 = copy.deepcopy(layer).double()
    kp, verts, faces = posed
    mesh = trimesh.Trimesh(verts.numpy(), faces.numpy(), process=False)
    ids = _single_part(layer)[:4]
    normals = torch.as_tensor(mesh.vertex_normals[ids.numpy()])
    # 3 mm out (refined by Newton's method) and 3 cm out (the candidate itself)
    pts = torch.cat([verts[ids].double() + 0.003 * normals, verts[ids].double() + 0.03 * normals])
    pts = pts[None].requires_grad_(True)
    kp64 = kp.double().requires_grad_(True)
    gamma = layer64.network.mean_code().detach()[None].clone().requires_grad_(True)
    d = layer64.sdf(pts, kp64, gamma)
    g_pts, g_kp, g_gamma = torch.autograd.grad(d.sum(), [pts, kp64, gamma])
    assert torch.isfinite(g_pts).all() and torch.isfinite(g_kp).all()
    eps = 1e-6

    def fd(tensor, index):
        plus, minus = tensor.detach().clone(), tensor.detach().clone()
        plus[index] += eps
        minus[index] -= eps
        args = {"pts": pts.detach(), "kp": kp64.detach(), "gamma": gamma.detach()}
        name = {id(pts): "pts", id(kp64): "kp", id(gamma): "gamma"}[id(tensor)]
        with torch.no_grad():
            sdf = lambda **a: layer64.sdf(a["pts"], a["kp"], a["gamma"]).sum()  # noqa: E731
            up, down = sdf(**{**args, name: plus}), sdf(**{**args, name: minus})
        return float((up - down) / (2 * eps))

    for n in range(pts.shape[1]):
        for a in range(3):
            assert fd(pts, (0, n, a)) == pytest.approx(float(g_pts[0, n, a]), abs=1e-5)
    for j, a in ((8, 0), (12, 2), (4, 1)):
        assert fd(kp64, (0, j, a)) == pytest.approx(float(g_kp[0, j, a]), abs=1e-5)
    for k in (0, 50):
        assert fd(gamma, (0, k)) == pytest.approx(float(g_gamma[0, k]), abs=1e-5)


def _full_rule(layer: HandModel) -> HandModel:
    """The layer with sdf's shortcuts off: every part's candidate, RefNet itself, Newton's
    method for every point."""
    full = copy.copy(layer)
    full.SDF_CANDIDATE_PARTS, full.SDF_GRID, full.NEWTON_NEAR_M = None, None, float("inf")
    return full


def test_the_shortcuts_keep_the_full_rules_distances(net_layer, posed):
    """Near the surface the points the fast rule refines get the full rule's distances;
    farther out, where it takes the candidate as it is, the same sign and nearly the same
    distance."""
    net, layer = net_layer
    kp, verts, faces = posed
    mesh = trimesh.Trimesh(verts.numpy(), faces.numpy(), process=False)
    normals = torch.as_tensor(mesh.vertex_normals.copy(), dtype=torch.float32)
    ids = torch.arange(0, len(verts), 7)
    offsets = torch.tensor([-0.002, 0.001, 0.003, 0.02, 0.04])
    pts = (verts[ids][None] + offsets[:, None, None] * normals[ids][None]).reshape(1, -1, 3)
    with torch.no_grad():
        fast = layer.sdf(pts, kp)[0].view(len(offsets), -1)
        full = _full_rule(layer).sdf(pts, kp)[0].view(len(offsets), -1)
    near = (fast[:3] - full[:3]).abs()
    assert near.median() < 1e-5 and near.quantile(0.9) < 3e-4, (near.median(), near.quantile(0.9))
    far = fast[3:] - full[3:]
    assert (fast[4] > 0.01).float().mean() > 0.95  # really far from the hand (past 1 cm)
    assert (torch.sign(fast[3:]) == torch.sign(full[3:])).float().mean() > 0.99
    assert far.abs().median() < 1e-3, far.abs().median()


def test_candidate_parts_are_the_palm_and_the_nearest_bones(net_layer):
    """A point on a finger bone's midpoint gets that bone's part first after the palm; every
    row is the palm and SDF_CANDIDATE_PARTS - 1 distinct finger parts."""
    net, layer = net_layer
    kp = layer.rest_keypoints
    bones = PART_BONE[1:] - 1  # parts 1..15
    mid = 0.5 * (kp[BONE_START[bones]] + kp[BONE_END[bones]])  # (15, 3)
    parts = layer._candidate_parts(mid, kp)
    k = layer.SDF_CANDIDATE_PARTS
    assert parts.shape == (15, k)
    assert (parts[:, 0] == 0).all()
    assert torch.equal(parts[:, 1], torch.arange(1, 16))
    assert all(len(set(row.tolist())) == k for row in parts)
    everything = copy.copy(layer)
    everything.SDF_CANDIDATE_PARTS = None
    assert torch.equal(everything._candidate_parts(mid, kp)[0], torch.arange(16))


def test_the_refnet_grid_follows_refnets_weights(net_layer, posed):
    """Points past NEWTON_NEAR_M read RefNet's grid; when RefNet's weights change (its output
    bias moved by 5 mm) the grid is rebuilt, so their distances move with it."""
    net, layer = net_layer
    kp, verts, faces = posed
    moved = copy.deepcopy(layer)
    pts = (verts[::50] + torch.tensor([0.0, 0.0, 0.03]))[None]
    with torch.no_grad():
        before = moved.sdf(pts, kp)[0]
        bias = moved.network.refnet.linears[-1].bias
        bias += 0.005 / moved.network.refnet.scale
        after = moved.sdf(pts, kp)[0]
    far = before > moved.NEWTON_NEAR_M + 0.005
    assert far.sum() > 5
    # inside the canonical box the distance moves by the bias; past it, by less
    shift = after[far] - before[far]
    assert (shift > 0).all() and (shift <= 0.005 + 1e-6).all()
    assert (shift - 0.005).abs().median() < 1e-6, shift


def test_shapes_chunks_and_the_kernel(net_layer, posed):
    net, layer = net_layer
    kp, verts, _ = posed
    pts = verts[::40][None].expand(2, -1, -1) + torch.tensor([[[0.0, 0, 0]], [[0.001, 0, 0]]])
    kp2 = torch.cat([kp, kp + torch.tensor([0.001, 0.0, 0.0])])
    with torch.no_grad():
        whole = layer.sdf(pts, kp2)
        chunked = copy.copy(layer)
        chunked.SDF_CHUNK_POINTS = 7
        assert torch.allclose(chunked.sdf(pts, kp2), whole, atol=1e-7)
        torch_only = copy.copy(layer)
        torch_only.fused = False
        assert torch.allclose(torch_only.sdf(pts, kp2), whole, atol=1e-6)
        single = layer.sdf(pts[0], kp2[0])
    assert whole.shape == (2, pts.shape[1]) and single.shape == (pts.shape[1],)
    assert torch.allclose(whole[0], whole[1], atol=1e-6)  # the same shift of hand and points
    assert torch.allclose(single, whole[0], atol=1e-7)


def test_left_hand_is_the_mirrored_right(net_layer, posed):
    net, layer = net_layer
    kp, verts, _ = posed
    pts = verts[::30][None] + 0.002
    with torch.no_grad():
        right = layer.canonical_points(pts, kp)
        left = layer.canonical_points(mirror_keypoints(pts), mirror_keypoints(kp), is_left=True)
    assert torch.allclose(left.sdf, right.sdf, atol=1e-6)
    assert torch.allclose(left.canonical, right.canonical, atol=1e-6)
    assert torch.equal(left.face, right.face)


@pytest.mark.parametrize(
    "points, match",
    [
        (torch.zeros(1, 5, 2), r"points: expected a floating \(B, N, 3\)"),
        (torch.zeros(5, 3, dtype=torch.int64)[None], r"points: expected a floating"),
        (torch.zeros(2, 5, 3), r"points: expected \(B, N, 3\) with B = 1"),
        (torch.tensor([[[0.0, 0, 0], [float("nan"), 0, 0]]]), r"points: hand 0 .*index 1"),
    ],
)
def test_bad_points_are_named(net_layer, posed, points, match):
    kp = posed[0]
    with pytest.raises(ValueError, match=match):
        net_layer[1].sdf(points, kp)


def test_bad_keypoints_are_named(net_layer):
    kp = net_layer[1].rest_keypoints[None].clone()
    kp[0, 5, 1] = float("nan")
    with pytest.raises(ValueError, match="keypoints"):
        net_layer[1].sdf(torch.zeros(1, 3, 3), kp)
    with pytest.raises(ValueError, match="gamma"):
        net_layer[1].sdf(
            torch.zeros(1, 3, 3),
            net_layer[1].rest_keypoints[None],
            gamma=torch.zeros(1, 7),
        )
