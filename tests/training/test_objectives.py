"""The training objective's plumbing (phrit.training.objectives) and γ fitting
(phrit.fitting.shape_code)."""

from __future__ import annotations

import copy

import pytest
import torch

from phrit.formats.mano_model import load_mano_model
from phrit.geometry import closest_points_on_mesh
from phrit.layer.skeleton import transform_points
from phrit.training.objectives import (
    OffSurfacePool,
    barycentric_correspondences,
    blended_posing,
    fit_refnet_to_template,
    loss_terms,
    vertex_correspondences,
)
from tests.helpers import (
    deformed_layer,
    posed_hands,
    randomise_deformations,
    small_network,
    tiny_scan_batch,
)


@pytest.fixture(scope="module")
def mano(tiny_world):
    return load_mano_model(tiny_world / "mano" / "MANO_RIGHT.pkl")


def test_vertex_correspondences_are_the_vertices(mano):
    corr = vertex_correspondences(mano.v_template, mano.f, mano.weights)
    v = torch.as_tensor(mano.v_template, dtype=torch.float32)
    assert torch.equal(corr.points(v), v)
    assert torch.equal(corr.parts, torch.as_tensor(mano.weights.argmax(1)))


def test_barycentric_correspondences_lie_on_the_mesh(mano):
    corr = barycentric_correspondences(mano.v_template, mano.f, mano.weights, factor=3)
    v = torch.as_tensor(mano.v_template, dtype=torch.float64)
    pts = corr.points(v).numpy()
    assert pts.shape == (3 * len(v), 3)
    d, _, _ = closest_points_on_mesh(pts, mano.v_template, mano.f)
    assert d.max() < 1e-7  # float32 barycentric coordinates
    assert torch.allclose(corr.bary.sum(1), torch.ones(len(pts)))
    # a batch of meshes maps point-wise
    assert corr.points(torch.stack([v, 2 * v])).shape == (2, len(pts), 3)


def test_off_surface_pool_domain(tiny_world):
    net = small_network(tiny_world)
    pool = OffSurfacePool(net, size=4000, domain_radius=0.01)
    lo, hi = net.canonical_bounds
    assert ((pool.points >= lo) & (pool.points <= hi)).all()
    near = ~pool.outside_domain
    d, _, _ = closest_points_on_mesh(
        pool.points.double().numpy(),
        net.template_vertices.double().numpy(),
        net.template_faces.numpy(),
    )
    assert (d[near.numpy()] < 0.0105).all() and (d[~near.numpy()] > 0.0095).all()


def test_template_warm_start_puts_the_template_on_the_zero_set(tiny_world):
    torch.manual_seed(0)
    net = small_network(tiny_world)
    v = net.template_vertices
    before = net.refnet(v).abs().mean()
    history = fit_refnet_to_template(net, steps=60, num_points=512)
    after = net.refnet(v).abs().mean()
    assert len(history) == 60 and history[-1] < history[0]
    assert after < 0.5 * before


def test_loss_terms_on_a_batch(tiny_world):
    batch = tiny_scan_batch(tiny_world)
    net = small_network(tiny_world)
    corr = vertex_correspondences(net.template_vertices, net.template_faces, net.template_weights)
    pool = OffSurfacePool(net, size=2000)
    terms = loss_terms(net, batch, corr, pool, cap=32, mano_cap=8, num_off=64)
    assert set(terms) == {"sdf", "normal", "cycle", "mano", "regu", "off_surface", "igr"}
    for k, v in terms.items():
        assert v.ndim == 0 and torch.isfinite(v), k
    # fresh DeformNets are the identity, and g(g⁻¹(x)) = x exactly
    assert terms["cycle"] < 1e-6
    # E_mano of the rigid unposing is the registration's own non-rigid part: non-zero, < 2 cm
    assert 1e-4 < float(terms["mano"].detach()) * 0.1 < 0.02
    sum(terms.values()).backward()
    assert net.inv_deform.stages[0].weights[-1].grad.abs().sum() > 0
    net.zero_grad()
    skipped = loss_terms(net, batch, corr, pool, cap=32, mano_cap=8, num_off=64, with_normals=False)
    assert "normal" not in skipped
    sum(skipped.values()).backward()  # the graph is intact without E_norm
    assert net.refnet.linears[0].weight.grad.abs().sum() > 0


def test_template_term_is_refnets_distance_from_the_template(tiny_world):
    """E_template = mean |f| on template surface points, in length units (0.1 m): for f ± 1 m
    the two values sum to 2 m / 0.1 m = 20 whatever f is; its gradient reaches RefNet."""
    batch = tiny_scan_batch(tiny_world)
    net = small_network(tiny_world)
    corr = vertex_correspondences(net.template_vertices, net.template_faces, net.template_weights)
    pool = OffSurfacePool(net, size=2000)
    d, _, _ = closest_points_on_mesh(
        pool.surface_points.double().numpy(),
        net.template_vertices.double().numpy(),
        net.template_faces.numpy(),
    )
    assert d.max() < 1e-6  # the pool's surface points lie on the template
    args = dict(cap=32, mano_cap=8, num_off=64, num_template=256)
    values, models = {}, {}
    for shift in (1.0, -1.0):  # f ± 1 m: every |f| on the template is then ±f + 1 m
        model = models[shift] = copy.deepcopy(net)
        with torch.no_grad():
            model.refnet.linears[-1].bias += shift / model.refnet.scale
        torch.manual_seed(7)  # the same template points for both shifts
        values[shift] = loss_terms(model, batch, corr, pool, **args)["template"]
    # (mean f + 1) / 0.1 + (1 − mean f) / 0.1 = 20, whatever RefNet's surface is
    total = float(values[1.0].detach() + values[-1.0].detach())
    assert total == pytest.approx(20.0, rel=1e-5)
    # and E_template is not that constant's half: RefNet's sphere initialisation is off the
    # template by centimetres, so mean f on the template is not 0
    assert abs(float(values[1.0].detach()) - 10.0) > 0.01
    net.zero_grad()
    values[1.0].backward()
    with pytest.raises(ValueError, match="num_template"):
        loss_terms(net, batch, corr, pool, cap=32, mano_cap=8, num_off=64, num_template=-1)


@pytest.mark.parametrize(
    "with_normals,num_template,cycle",
    [(True, 0, "part"), (False, 0, "part"), (True, 48, "part"), (True, 0, "blend")],
)
def test_fused_loss_terms_equal_the_term_by_term_ones(
    tiny_world, with_normals, num_template, cycle
):
    """Shared network calls (and RefNet on the real surface points only) change nothing but
    float round-off: same values, same parameter gradients, same random draws."""
    import copy

    batch = tiny_scan_batch(tiny_world)
    net = small_network(tiny_world)
    randomise_deformations(net, scale=0.3)  # a non-trivial g and g⁻¹ (E_cycle > 0)
    corr = vertex_correspondences(net.template_vertices, net.template_faces, net.template_weights)
    pool = OffSurfacePool(net, size=2000)
    results = []
    for fused in (False, True):
        model = copy.deepcopy(net)
        torch.manual_seed(3)
        terms = loss_terms(
            model,
            batch,
            corr,
            pool,
            cap=32,
            mano_cap=8,
            num_off=64,
            with_normals=with_normals,
            fused=fused,
            num_template=num_template,
            cycle=cycle,
        )
        sum(terms.values()).backward()
        grads = {k: p.grad.clone() for k, p in model.named_parameters() if p.grad is not None}
        results.append((terms, grads))
    (ref, ref_grads), (out, out_grads) = results
    assert set(out) == set(ref)
    assert ("template" in ref) == (num_template > 0)
    assert float(ref["cycle"].detach()) > 1e-4
    for k in ref:
        assert torch.allclose(out[k], ref[k], rtol=1e-5, atol=1e-7), k
    assert set(out_grads) == set(ref_grads)
    for k, g in ref_grads.items():
        assert torch.allclose(out_grads[k], g, rtol=1e-4, atol=1e-6), k


def _grouped(parts, *points):
    """``parts (B, N)`` and point sets ``(B, N, 3)`` -> each in one :func:`group_by_part`
    layout (every point kept), then its ``mask``."""
    from phrit.layer.parts import gather_grouped, group_by_part

    index, mask = group_by_part(parts, 16, parts.shape[1])
    return (*(gather_grouped(p, index) for p in points), mask)


def test_blended_posing_at_rest_with_identity_deformations_is_the_canonical_point(tiny_world):
    """Rest pose (D_j = C_j) and g_j = identity: Σ_j w_j C_j C_j⁻¹ x_c = x_c, as the weights
    sum to 1, whatever part each point came from."""
    net = small_network(tiny_world)  # fresh DeformNets are the identity
    gen = torch.Generator().manual_seed(0)
    xc = net.template_vertices[
        torch.randint(0, len(net.template_vertices), (2, 200), generator=gen)
    ]
    xc = xc + 0.003 * torch.randn(xc.shape, generator=gen)
    parts = torch.randint(0, 16, (2, 200), generator=gen)
    canon = net.canonical_frames  # (16, 4, 4)
    # each point in its (random) part's canonical frame: y = C_p⁻¹ x_c
    local = torch.linalg.solve(
        canon[parts][..., :3, :3], (xc - canon[parts][..., :3, 3])[..., None]
    )
    y, xc_grouped, mask = _grouped(parts, local[..., 0], xc)
    feats = net.skeleton(net.canonical_keypoints.expand(2, 21, 3))
    cond = net.conditioning(feats, net.shape_codes(torch.tensor([0, 1])))
    posed = blended_posing(net, y, mask, feats.part_frames, cond)
    assert torch.allclose(posed[mask], xc_grouped[mask], atol=1e-6)
    assert (posed[~mask] == 0).all()


def test_blended_posing_is_the_layers_blend_at_its_vertices(tiny_world):
    """At the canonical mesh's vertices the blend is HandModel's forward map (paper §3.3):
    the same weights (the closest template point's) and the same parts' DeformNets."""
    net, layer = deformed_layer(tiny_world)
    kp = posed_hands(net, n=2)
    kp = kp - kp[:, :1]  # wrist at the origin: the layer poses about the wrist
    with torch.no_grad():
        out = layer(kp, exact=True).vertices  # (2, V, 3)
        feats = net.skeleton(kp)
        cond = net.conditioning(feats, net.mean_code().expand(2, -1))
        v = layer.canonical_vertices
        w = net.canonical_weights(v)
        parts = w.argmax(1).expand(2, -1)
        canon = net.canonical_frames[parts]
        local = torch.linalg.solve(canon[..., :3, :3], (v - canon[..., :3, 3])[..., None])[..., 0]
        y, out_grouped, mask = _grouped(parts, local, out)
        posed = blended_posing(net, y, mask, feats.part_frames, cond)
        own_part = transform_points(feats.part_frames, net.deform(y, cond))
    assert torch.allclose(w, layer.skinning_weights, atol=1e-6)
    assert (w > 1e-3).sum(1).float().mean() > 1.5  # most vertices blend several parts
    assert (posed[mask] - out_grouped[mask]).norm(dim=-1).max() < 1e-6
    # and it is not the point's own part's map (E_cycle="part"): the parts disagree
    assert (own_part[mask] - out_grouped[mask]).norm(dim=-1).median() > 1e-3
