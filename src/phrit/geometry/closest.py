"""Exact closest points on a triangle mesh (point-to-mesh distance).

Shape letters: ``V`` vertices, ``F`` faces, ``N`` query points.

:func:`closest_points_on_mesh` is libigl's ``point_mesh_squared_distance``: an axis-aligned
bounding-box tree over the faces and an exact closest point on each candidate triangle, so the
result is the true minimum over all faces up to floating point. Degenerate triangles are handled
(a triangle ``[i, j, j]`` is the segment ``[i, j]``, ``[i, i, i]`` the point). Where several
faces are equally near (the closest point is a shared vertex or edge) any of them may be
returned. It replaced a hand-written search (k nearest face centroids, then ball queries and
Ericson's closest point on a triangle), which it matches to 1e-17 m and beats ~5-12x
(scripts/bench_metrics.py).
"""

from __future__ import annotations

import igl
import numpy as np

from phrit.util.arrays import as_mesh_arrays, as_points

__all__ = ["closest_points_on_mesh"]


def closest_points_on_mesh(points, vertices, faces) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact nearest surface points of a triangle mesh.

    Args:
        points: (N, 3). vertices: (V, 3). faces: (F, 3).

    Returns:
        distances (N,), closest points (N, 3) and the index (N,) of the face they lie on.
    """
    q = as_points(points, "points")
    v, f = as_mesh_arrays(vertices, faces, "mesh")
    sq_dist, face, closest = igl.point_mesh_squared_distance(
        np.ascontiguousarray(q), np.ascontiguousarray(v), np.ascontiguousarray(f)
    )
    return np.sqrt(sq_dist), closest, face.astype(np.int64)
