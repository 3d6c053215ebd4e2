"""Exact closest points on a triangle mesh (point-to-mesh distance).

Shape letters: ``V`` vertices, ``F`` faces, ``N`` query points, ``P`` (point, face) pairs.

:func:`closest_points_on_mesh`: an upper bound from the triangles of the 8 nearest face
centroids, then every triangle whose bounding sphere reaches within that bound is tested exactly
(Ericson's closest point on a triangle, §5.1.5; a degenerate triangle by its three edges), so the
result is the true minimum over all faces up to floating point.
"""

from __future__ import annotations

from itertools import chain

import numpy as np
from scipy.spatial import cKDTree

from phrit.arrays import as_mesh_arrays, as_points

__all__ = ["closest_points_on_mesh", "closest_points_on_triangles"]

#: Points processed together in the ball queries.
_CHUNK_POINTS = 8192
#: Pair (point x triangle) evaluations per vectorised block.
_PAIR_BLOCK = 1 << 19
#: Nearest face centroids used for the first upper bound.
_NEAREST_K = 8


def _closest_on_segment(p, a, b):
    ab = b - a
    den = np.einsum("ni,ni->n", ab, ab)
    t = np.where(den > 0, np.einsum("ni,ni->n", p - a, ab) / np.where(den > 0, den, 1.0), 0.0)
    return a + np.clip(t, 0.0, 1.0)[:, None] * ab


def closest_points_on_triangles(p, a, b, c):
    """Closest points (P,3) on triangles (a, b, c) (P,3 each) to points p (P,3); Ericson §5.1.5."""
    ab, ac = b - a, c - a
    ap, bp, cp = p - a, p - b, p - c
    d1, d2 = np.einsum("ni,ni->n", ab, ap), np.einsum("ni,ni->n", ac, ap)
    d3, d4 = np.einsum("ni,ni->n", ab, bp), np.einsum("ni,ni->n", ac, bp)
    d5, d6 = np.einsum("ni,ni->n", ab, cp), np.einsum("ni,ni->n", ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        den = va + vb + vc
        out = a + ab * (vb / den)[:, None] + ac * (vc / den)[:, None]  # face interior
        w_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        reg = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)
        out = np.where(reg[:, None], b + w_bc[:, None] * (c - b), out)
        reg = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        out = np.where(reg[:, None], a + (d2 / (d2 - d6))[:, None] * ac, out)
        out = np.where(((d6 >= 0) & (d5 <= d6))[:, None], c, out)
        reg = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        out = np.where(reg[:, None], a + (d1 / (d1 - d3))[:, None] * ab, out)
        out = np.where(((d3 >= 0) & (d4 <= d3))[:, None], b, out)
        out = np.where(((d1 <= 0) & (d2 <= 0))[:, None], a, out)
    bad = ~np.isfinite(out).all(axis=1)
    if bad.any():  # degenerate (zero-area) triangles: closest point on their three edges
        pb = p[bad]
        ends = ((a[bad], b[bad]), (b[bad], c[bad]), (c[bad], a[bad]))
        cands = [_closest_on_segment(pb, x, y) for x, y in ends]
        dist = np.stack([np.linalg.norm(pb - x, axis=1) for x in cands], axis=1)
        out[bad] = np.stack(cands, axis=1)[np.arange(pb.shape[0]), dist.argmin(axis=1)]
    return out


def _pair_distances(q, tri, pid, fid):
    """Exact distances and closest points for (point, face) pairs, in blocks."""
    d = np.empty(pid.size)
    cp = np.empty((pid.size, 3))
    for s in range(0, pid.size, _PAIR_BLOCK):
        p, f = pid[s : s + _PAIR_BLOCK], fid[s : s + _PAIR_BLOCK]
        t = tri[f]
        c = closest_points_on_triangles(q[p], t[:, 0], t[:, 1], t[:, 2])
        cp[s : s + _PAIR_BLOCK] = c
        d[s : s + _PAIR_BLOCK] = np.linalg.norm(q[p] - c, axis=1)
    return d, cp


def closest_points_on_mesh(points, vertices, faces) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact nearest surface points of a triangle mesh.

    Args:
        points: (N, 3). vertices: (V, 3). faces: (F, 3).

    Returns:
        distances (N,), closest points (N, 3) and the index (N,) of the face they lie on.

    Exactness: with ``u`` the distance to the nearest of the triangles owning the 8 nearest face
    centroids, every triangle ``t`` with ``|q - centroid_t| - radius_t <= u`` (radius_t = largest
    centroid-to-corner distance, so this is a lower bound of the distance to t) is tested exactly;
    the nearest triangle always passes that test, so the minimum is the true one. The candidates
    come from ball queries on KD-trees of the centroids, one per class of face radius (classes
    doubling from 1.5x the median radius), so that a few large faces do not widen every ball.
    """
    q = as_points(points, "points")
    v, f = as_mesh_arrays(vertices, faces, "mesh")
    tri = v[f]
    cent = tri.mean(axis=1)
    rad = np.sqrt(((tri - cent[:, None]) ** 2).sum(axis=2).max(axis=1))
    tree = cKDTree(cent)
    edge = 1.5 * max(float(np.median(rad)), 1e-300)
    cls = np.ceil(np.log2(np.maximum(rad, edge) / edge)).astype(np.int64)
    groups = []
    for c in np.unique(cls):
        ids = np.flatnonzero(cls == c)
        groups.append((ids, cKDTree(cent[ids]), float(rad[ids].max())))
    k = min(_NEAREST_K, f.shape[0])
    dist = np.empty(q.shape[0])
    closest = np.empty((q.shape[0], 3))
    face = np.empty(q.shape[0], dtype=np.int64)
    for s in range(0, q.shape[0], _CHUNK_POINTS):
        qc = q[s : s + _CHUNK_POINTS]
        n = qc.shape[0]
        _, knn = tree.query(qc, k=k, workers=-1)
        pids, fids = [np.repeat(np.arange(n), k)], [knn.reshape(n, k).ravel()]
        d0, c0 = _pair_distances(qc, tri, pids[0], fids[0])
        ub = d0.reshape(n, k).min(axis=1)
        ds, cs = [d0], [c0]
        for ids, sub, r_max in groups:
            slack = 1e-9 * (ub + r_max)  # rounding headroom for the bound
            balls = sub.query_ball_point(qc, ub + r_max + slack, workers=-1, return_sorted=False)
            counts = np.fromiter((len(x) for x in balls), dtype=np.int64, count=n)
            local = np.fromiter(chain.from_iterable(balls), dtype=np.int64, count=int(counts.sum()))
            pid1, fid1 = np.repeat(np.arange(n), counts), ids[local]
            lower = np.linalg.norm(qc[pid1] - cent[fid1], axis=1) - rad[fid1]
            keep = lower <= ub[pid1] + slack[pid1]
            pid1, fid1 = pid1[keep], fid1[keep]
            d1, c1 = _pair_distances(qc, tri, pid1, fid1)
            pids.append(pid1), fids.append(fid1), ds.append(d1), cs.append(c1)
        pid_all, d_all = np.concatenate(pids), np.concatenate(ds)
        order = np.lexsort((d_all, pid_all))
        first = order[np.unique(pid_all[order], return_index=True)[1]]
        dist[s : s + n] = d_all[first]
        closest[s : s + n] = np.concatenate(cs)[first]
        face[s : s + n] = np.concatenate(fids)[first]
    return dist, closest, face
