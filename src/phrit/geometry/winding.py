"""Generalised winding number and the inside test of a closed triangle mesh.

Shape letters: ``V`` vertices, ``F`` faces, ``N`` query points.

* **Winding number** (:func:`winding_number`): ``w(q) = Σ_f Ω_f(q)/4π`` (Jacobson et al. 2013),
  exact for a closed mesh (1 inside, 0 outside, self-overlaps count their multiplicity).
  ``exact=True`` sums the solid angles of every face (Van Oosterom–Strackee), O(N F).
  Otherwise libigl's fast winding number (``igl.fast_winding_number``, Barill et al. 2018:
  a bounding-volume tree whose far nodes use a second-order expansion, acceptance
  ``distance > 2 × node radius``), approximate. Measured max |error| against the exact sum:
  0.0024 on the twice Loop-subdivided template hand (37k faces; scripts/bench_metrics.py).
* **Inside test** (:func:`contains`): *inside* means ``w > 1/2``. Safety net: any point whose
  approximate ``w`` is more than 0.25 away from the nearest integer is recomputed exactly,
  against every face, so no approximation error below 0.75 can flip a point. The mesh must be
  closed, i.e. every directed edge ``(i, j)`` is matched by a reverse ``(j, i)`` (checked;
  duplicate seam vertices must be welded first), and outward oriented (positive volume; an
  inside-out mesh is an error, not silently flipped). 100k points against the hand: ~0.2 s
  (the hand-written tree this replaced took ~1.7 s). Points outside the mesh's bounding box
  are outside without a query; :class:`InsideTest` keeps the checked mesh and libigl's
  hierarchy for many query sets (the metrics' ground truth, tested by every method).
"""

from __future__ import annotations

import igl
import numpy as np

from phrit.util.arrays import as_mesh_arrays, as_points

__all__ = ["InsideTest", "check_closed", "contains", "winding_number"]

#: Pair (point x triangle) evaluations per vectorised block.
_PAIR_BLOCK = 1 << 19


def _solid_angles(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Signed solid angles (...,) of triangles with corners a, b, c (..., 3) relative to the query.

    Van Oosterom & Strackee 1983; positive when the triangle is counter-clockwise seen from the
    query's side opposite its normal (i.e. the query is behind an outward face).
    """
    la, lb, lc = (np.sqrt(np.einsum("...i,...i->...", x, x)) for x in (a, b, c))
    det = np.einsum("...i,...i->...", a, np.cross(b, c))
    den = (
        la * lb * lc
        + np.einsum("...i,...i->...", a, b) * lc
        + np.einsum("...i,...i->...", b, c) * la
        + np.einsum("...i,...i->...", c, a) * lb
    )
    return 2.0 * np.arctan2(det, den)


def _exact_winding(tri: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Brute-force winding numbers (N,) of points q (N,3) against all triangles tri (F,3,3)."""
    out = np.empty(q.shape[0])
    step = max(1, _PAIR_BLOCK // tri.shape[0])
    for s in range(0, q.shape[0], step):
        qq = q[s : s + step, None, :]
        omega = _solid_angles(tri[None, :, 0] - qq, tri[None, :, 1] - qq, tri[None, :, 2] - qq)
        out[s : s + step] = omega.sum(axis=1) / (4.0 * np.pi)
    return out


def check_closed(v: np.ndarray, f: np.ndarray, name: str) -> None:
    """Every directed edge matched by its reverse, and positive enclosed volume."""
    nv = np.int64(v.shape[0])
    i = f.ravel()
    j = np.roll(f, -1, axis=1).ravel()
    fwd, cnt_f = np.unique(i * nv + j, return_counts=True)
    rev, cnt_r = np.unique(j * nv + i, return_counts=True)
    if fwd.shape != rev.shape or (fwd != rev).any() or (cnt_f != cnt_r).any():
        unmatched = np.setdiff1d(fwd, rev).size + np.setdiff1d(rev, fwd).size
        raise ValueError(
            f"{name}: mesh is not closed or not consistently oriented ({max(unmatched, 1)} "
            "directed edges without a reverse twin; weld duplicate vertices, e.g. "
            "trimesh merge_vertices, and fill holes first)"
        )
    tri = v[f]
    volume = np.einsum("ti,ti->", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])) / 6.0
    scale = np.ptp(v, axis=0).max() ** 3
    if volume <= 1e-12 * scale:
        raise ValueError(
            f"{name}: mesh encloses a non-positive volume ({volume:.3g} m^3): it is inside out "
            "(faces must be counter-clockwise seen from outside) or flat"
        )


def _fast_winding(v: np.ndarray, f: np.ndarray, q: np.ndarray) -> np.ndarray:
    """libigl's fast winding numbers (N,) of checked float64 / int64 arrays."""
    return igl.fast_winding_number(
        np.ascontiguousarray(v), np.ascontiguousarray(f), np.ascontiguousarray(q)
    )


def _tree_winding(bvh, q: np.ndarray) -> np.ndarray:
    """Winding numbers (N,) of contiguous points q (N, 3) from a built ``FastWindingNumberBVH``
    (order 2, accuracy 2: ``igl.fast_winding_number``'s settings)."""
    return bvh.winding_number(q, 2.0)


def winding_number(vertices, faces, points, *, exact: bool = False) -> np.ndarray:
    """Generalised winding numbers (N,) of points (N,3) w.r.t. a mesh (V,3), (F,3).

    ``exact=True`` sums every face (O(N F)); otherwise libigl's fast winding number (module
    docstring). No closedness check: for an open mesh the result is the (real-valued)
    generalised number.
    """
    v, f = as_mesh_arrays(vertices, faces, "mesh")
    q = as_points(points, "points")
    return _exact_winding(v[f], q) if exact else _fast_winding(v, f, q)


class InsideTest:
    """:func:`contains` of one closed mesh, prepared once for many query sets.

    The mesh is checked closed and outward once, libigl's winding-number hierarchy is built once
    (``igl.FastWindingNumberBVH``: the same numbers as ``igl.fast_winding_number``, which builds
    it on every call), and a point outside the mesh's bounding box is answered *outside*
    without a query (its winding number is 0). The safety net is :func:`contains`'s.

    Args:
        v: (V, 3) float64 and f: (F, 3) int64, already checked arrays. name: the mesh in errors.
    """

    def __init__(self, v: np.ndarray, f: np.ndarray, name: str) -> None:
        check_closed(v, f, name)
        self._v, self._f = np.ascontiguousarray(v), np.ascontiguousarray(f)
        self._lo, self._hi = self._v.min(axis=0), self._v.max(axis=0)
        self._bvh = igl.FastWindingNumberBVH()
        self._bvh.init(self._v, self._f, 2)

    def __call__(self, q: np.ndarray) -> np.ndarray:
        """Inside (N,) bool of checked points q (N, 3)."""
        out = np.zeros(q.shape[0], dtype=bool)
        near = np.flatnonzero(((q >= self._lo) & (q <= self._hi)).all(axis=1))
        if near.size == 0:
            return out
        qn = np.ascontiguousarray(q[near])
        w = _tree_winding(self._bvh, qn)
        unsure = np.abs(w - np.round(w)) > 0.25  # approximation safety net (module docstring)
        if unsure.any():
            w[unsure] = _exact_winding(self._v[self._f], qn[unsure])
        out[near] = w > 0.5
        return out


def contains_checked(v: np.ndarray, f: np.ndarray, q: np.ndarray, name: str) -> np.ndarray:
    """:func:`contains` on already checked arrays; ``name`` names the mesh in errors."""
    return InsideTest(v, f, name)(q)


def contains(vertices, faces, points) -> np.ndarray:
    """Inside test (N,) bool of points (N,3) for a closed, outward-oriented mesh (V,3), (F,3).

    Generalised winding number > 1/2 (libigl's fast one), with an exact recomputation of any point
    whose approximate winding number is more than 0.25 away from an integer. Raises ValueError
    for an open or inside-out mesh.
    """
    v, f = as_mesh_arrays(vertices, faces, "mesh")
    return contains_checked(v, f, as_points(points, "points"), "mesh")
