"""The model's own decimated template and its surface correspondence to the true hands."""

import numpy as np
import pytest
import trimesh

from phrit.benchmarks.metrics import closest_points_on_mesh
from phrit.world.model_template import barycentric, decimated_template
from phrit.world.template import load_webxr_hand
from phrit.world.true_hand import TrueHandModel


@pytest.fixture(scope="module")
def true_model():
    return TrueHandModel(load_webxr_hand(), refine_iterations=1)


def test_decimated_template_is_a_closed_778_vertex_hand_on_the_refined_surface(true_model):
    t = true_model.template
    mt = decimated_template(
        t.vertices, t.faces, true_model.rest_vertices, true_model.faces, true_model.weights, 778
    )
    assert mt.vertices.shape == (778, 3) and mt.faces.shape == (2 * 778 - 4, 3)
    mesh = trimesh.Trimesh(mt.vertices, mt.faces, process=False)
    assert mesh.is_watertight and mesh.volume > 0
    C = mt.correspondence
    assert C.shape == (778, len(true_model.rest_vertices))
    np.testing.assert_allclose(np.asarray(C.sum(1)).ravel(), 1.0, atol=1e-12)
    assert C.getnnz(1).max() <= 3  # one triangle per model vertex
    np.testing.assert_allclose(mt.weights.sum(1), 1.0, atol=1e-12)
    # no model vertex is a true-hand vertex, but each lies on the refined surface
    d = closest_points_on_mesh(mt.vertices, true_model.rest_vertices, true_model.faces)[0]
    assert d.max() < 1e-9
    assert np.asarray(C.max(1).todense()).ravel().min() < 1 - 1e-6


def test_null_keeps_the_template_with_its_shared_vertices(true_model):
    t = true_model.template
    mt = decimated_template(
        t.vertices, t.faces, true_model.rest_vertices, true_model.faces, true_model.weights, None
    )
    np.testing.assert_array_equal(mt.faces, t.faces)
    np.testing.assert_allclose(
        mt.correspondence @ true_model.rest_vertices, true_model.rest_vertices[: len(t.vertices)]
    )
    with pytest.raises(ValueError, match="template_vertices"):
        decimated_template(
            t.vertices,
            t.faces,
            true_model.rest_vertices,
            true_model.faces,
            true_model.weights,
            5000,
        )


def test_barycentric_recovers_known_coordinates():
    rng = np.random.default_rng(0)
    tri = rng.normal(size=(50, 3, 3))
    w = rng.dirichlet(np.ones(3), size=50)
    p = np.einsum("nk,nkc->nc", w, tri)
    np.testing.assert_allclose(barycentric(p, tri), w, atol=1e-9)
