"""The MANO-format model's own template: coarser than the true hands, with no shared vertices.

Real MANO lives on a 778-vertex artist mesh while the scans it was learned from are far denser,
and no scan vertex corresponds to a model vertex. The world's model template is built the same
way: the welded WebXR hand (1,159 vertices) is quadric-decimated (Garland & Heckbert 1997, the
``fast-simplification`` package) to ``num_vertices`` (778 by default, MANO's count; a closed
genus-0 mesh has 2V - 4 faces), and each of its vertices is put on the *refined* rest surface
of the true hands at its closest point (face and barycentric coordinates there). Skinning
weights are transferred by interpolating the refined weights at those points.

The barycentric rows form a sparse (Vm, Vf) operator ``correspondence``: applied to any true
hand (rest or posed) it gives that hand sampled at the model's resolution. The world uses it
where MANO's authors had their best registrations -- to learn the model's shape space, pose
correctives and joint regressor from the training subjects -- and in the audit (the resolution
floor and the oracle fits); the scan registrations never see it (phrit.world.registration).

``num_vertices = None`` keeps the old arrangement (the template's own 1,159 vertices, which are
the first vertices of every refinement): the element the audit switches off.

Shapes: Vm model vertices, Vf true-hand vertices, P = 16 parts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from phrit.geometry.closest import closest_points_on_mesh


@dataclass(frozen=True)
class ModelTemplate:
    """vertices (Vm, 3) rest, faces (Fm, 3), weights (Vm, P), correspondence (Vm, Vf) sparse."""

    vertices: np.ndarray
    faces: np.ndarray
    weights: np.ndarray
    correspondence: sp.csr_matrix


def barycentric(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(N, 3) barycentric coordinates of (N, 3) points in (N, 3, 3) triangles (projected)."""
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    v0, v1, v2 = b - a, c - a, points - a
    d00, d01, d11 = (v0 * v0).sum(1), (v0 * v1).sum(1), (v1 * v1).sum(1)
    d20, d21 = (v2 * v0).sum(1), (v2 * v1).sum(1)
    den = np.maximum(d00 * d11 - d01**2, 1e-300)
    w1 = (d11 * d20 - d01 * d21) / den
    w2 = (d00 * d21 - d01 * d20) / den
    bary = np.clip(np.stack([1 - w1 - w2, w1, w2], 1), 0.0, 1.0)
    return bary / bary.sum(1, keepdims=True)


def surface_operator(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> sp.csr_matrix:
    """(N, V) sparse rows: each point's closest surface point as barycentric weights."""
    _, closest, face = closest_points_on_mesh(points, vertices, faces)
    bary = barycentric(closest, vertices[faces[face]])
    rows = np.repeat(np.arange(len(points)), 3)
    return sp.csr_matrix(
        (bary.ravel(), (rows, faces[face].ravel())), shape=(len(points), len(vertices))
    )


def decimated_template(
    coarse_vertices: np.ndarray,
    coarse_faces: np.ndarray,
    fine_vertices: np.ndarray,
    fine_faces: np.ndarray,
    fine_weights: np.ndarray,
    num_vertices: int | None,
) -> ModelTemplate:
    """The model template (module docstring) from the welded template and its refinement."""
    if num_vertices is None:
        n = len(coarse_vertices)
        C = sp.eye(n, len(fine_vertices), format="csr")
        return ModelTemplate(coarse_vertices.copy(), coarse_faces.copy(), C @ fine_weights, C)
    import fast_simplification

    if not 100 <= num_vertices < len(coarse_vertices):
        raise ValueError(
            f"world.model_fit.template_vertices: expected 100 <= n < {len(coarse_vertices)} "
            f"(or null for the full template), got {num_vertices}"
        )
    v, f = fast_simplification.simplify(
        np.ascontiguousarray(coarse_vertices, dtype=np.float64),
        np.ascontiguousarray(coarse_faces, dtype=np.int32),
        target_count=2 * num_vertices - 4,
    )
    C = surface_operator(v, fine_vertices, fine_faces)
    weights = np.asarray(C @ fine_weights)
    weights /= weights.sum(1, keepdims=True)
    return ModelTemplate(np.asarray(C @ fine_vertices), f.astype(np.int64), weights, C)


__all__ = ["ModelTemplate", "barycentric", "decimated_template", "surface_operator"]
