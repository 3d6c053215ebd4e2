"""scripts/error_anatomy.py: the classes of the error blotches, the field-free truth and the
field correlation, on shapes whose answers are known."""

import importlib.util
from pathlib import Path

import numpy as np
import trimesh

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "error_anatomy.py"


def _module():
    spec = importlib.util.spec_from_file_location("error_anatomy", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_far_vertex_gets_the_class_its_distances_say():
    m = _module()
    mm = 1e-3
    # x is the wrist axis; the scan starts at x = 0, so x < 0 is past the cut
    v = np.array([[-1, 0, 0], [1, 0, 0], [1, 0, 0], [1, 0, 0], [1, 0, 0]], float) * mm
    d_scan = np.array([3, 3, 3, 3, 1]) * mm
    d_truth = np.array([3, 0.5, 3, 0.5, 0.1]) * mm
    true_to_scan = np.array([0, 2, 0, 0.2, 0]) * mm
    cls = m.classify(v, d_scan, d_truth, true_to_scan, (np.array([1.0, 0, 0]), 0.0), 2 * mm, mm)
    assert [m.CLASSES[c] if c >= 0 else None for c in cls] == [
        "past cut",
        "scan hole",
        "model",
        "scan noise",
        None,
    ]


def test_the_field_free_truth_moves_each_vertex_back_along_its_normal():
    m = _module()
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.01)
    v, f = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    offsets = np.full(len(v), 1e-3)  # a uniform 1 mm layer of tissue
    np.testing.assert_allclose(
        np.linalg.norm(m.without_field(v, f, offsets), axis=1), 0.009, rtol=1e-5
    )


def test_a_reconstruction_missing_the_field_correlates_minus_one_and_one_with_it_does_not():
    m = _module()
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.01)
    v, f = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    normals = sphere.vertex_normals
    offsets = 5e-4 * np.sin(v[:, 0] / 0.003)  # a smooth field on the true surface
    truth = v + offsets[:, None] * normals
    assert m.signed_error_correlation(v, truth, f, offsets) < -0.95  # the field missed
    rng = np.random.default_rng(0)
    noisy = truth + 1e-4 * rng.standard_normal(len(v))[:, None] * normals
    assert abs(m.signed_error_correlation(noisy, truth, f, offsets)) < 0.2
