"""The canonical-surface diagnostic on spheres, where offset and volume ratio are analytic."""

import numpy as np
import pytest
import torch
import trimesh

from phrit.training.diagnostics import CanonicalSurfaceProbe, diagnostic_table


@pytest.fixture(scope="module")
def sphere_probe():
    mesh = trimesh.creation.icosphere(subdivisions=5, radius=0.05)
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    weights = np.zeros((len(v), 16))
    weights[np.arange(len(v)), (v[:, 0] > 0).astype(int)] = 1.0  # part 0: x < 0, part 1: x > 0
    bounds = np.array([[-0.07] * 3, [0.07] * 3])
    return CanonicalSurfaceProbe(v, f, weights, bounds, num_surface=20_000, num_box=100_000)


def _sphere_sdf(radius, shift=(0.0, 0.0, 0.0)):
    c = torch.tensor(shift)
    return lambda x: torch.linalg.vector_norm(x - c, dim=-1) - radius


def test_a_shrunk_surface_reads_as_inside_with_the_cube_of_the_radius_ratio(sphere_probe):
    diag = sphere_probe.measure(_sphere_sdf(0.048))  # 2 mm inside the 50 mm template
    assert diag.signed_offset_mm == pytest.approx(2.0, abs=0.02)
    assert diag.mean_abs_offset_mm == pytest.approx(2.0, abs=0.02)
    assert diag.volume_ratio == pytest.approx((48 / 50) ** 3, abs=0.01)
    np.testing.assert_allclose(diag.per_part_signed_offset_mm[:2], 2.0, atol=0.02)
    assert np.isnan(diag.per_part_signed_offset_mm[2:]).all()  # parts with no samples


def test_the_exact_surface_reads_zero_and_a_grown_one_negative(sphere_probe):
    same = sphere_probe.measure(_sphere_sdf(0.05))
    assert abs(same.signed_offset_mm) < 0.02 and same.volume_ratio == pytest.approx(1, abs=0.01)
    grown = sphere_probe.measure(_sphere_sdf(0.051))
    assert grown.signed_offset_mm == pytest.approx(-1.0, abs=0.02)
    assert grown.volume_ratio > 1.0


def test_a_shift_has_no_mean_offset_but_shows_per_part(sphere_probe):
    diag = sphere_probe.measure(_sphere_sdf(0.05, shift=(0.002, 0.0, 0.0)))
    # moved +2 mm in x: the x < 0 half lies outside the new surface, the x > 0 half inside it
    assert abs(diag.signed_offset_mm) < 0.1
    assert diag.mean_abs_offset_mm > 0.5
    assert diag.per_part_signed_offset_mm[0] == pytest.approx(1.0, abs=0.1)
    assert diag.per_part_signed_offset_mm[1] == pytest.approx(-1.0, abs=0.1)
    assert diag.per_part_volume_ratio[0] < 1.0 < diag.per_part_volume_ratio[1]
    table = diagnostic_table(diag)
    assert table.count("\n") == 2 + 1 + 16 and "| all |" in table


def test_non_finite_sdf_is_an_error(sphere_probe):
    with pytest.raises(ValueError, match="non-finite"):
        sphere_probe.measure(lambda x: torch.full(x.shape[:-1], float("nan")))
