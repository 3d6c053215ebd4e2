"""Generalised winding number and the inside test of a closed triangle mesh.

Shape letters: ``V`` vertices, ``F`` faces, ``N`` query points.

* **Winding number** (:func:`winding_number`): ``w(q) = Σ_f Ω_f(q)/4π`` (Jacobson et al. 2013),
  exact for a closed mesh (1 inside, 0 outside, self-overlaps count their multiplicity). Solid
  angles by Van Oosterom–Strackee. Accelerated as in Barill et al. 2018 ("fast winding
  numbers"): a bounding-volume tree over the faces (median splits, leaves of <= 16 faces); a
  (point, node) pair whose distance to the node's centre exceeds ``beta`` (2) times the node's
  radius uses the node's far-field expansion to second order (dipole ``Σ a n`` plus the exact
  first moment ``Σ a (c - p̃) nᵀ``), every nearer leaf is summed exactly. The tree is walked
  breadth-first over all (point, node) pairs at once, in chunks of points. Measured |error| of
  the approximate ``w`` at beta = 2: <= 0.08 (spheres, the subdivided template hand).
* **Inside test** (:func:`contains`): *inside* means ``w > 1/2``. Safety net: any point whose
  approximate ``w`` is more than 0.25 away from the nearest integer is recomputed exactly,
  against every face, so no approximation error below 0.75 can flip a point. The mesh must be
  closed, i.e. every directed edge ``(i, j)`` is matched by a reverse ``(j, i)`` (checked;
  duplicate seam vertices must be welded first), and outward oriented (positive volume; an
  inside-out mesh is an error, not silently flipped). Timing: scripts/bench_metrics.py.
"""

from __future__ import annotations

import numpy as np

from phrit.arrays import as_mesh_arrays, as_points, as_positive

__all__ = ["check_closed", "contains", "winding_number"]

#: Points processed together in the tree walks.
_CHUNK_POINTS = 8192
#: Pair (point x triangle) evaluations per vectorised block.
_PAIR_BLOCK = 1 << 19
#: Faces per leaf of the winding-number tree.
_LEAF_SIZE = 16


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


class _WindingTree:
    """Bounding-volume tree over the faces with far-field moments (Barill et al. 2018)."""

    def __init__(self, v: np.ndarray, f: np.ndarray, leaf_size: int = _LEAF_SIZE):
        tri = v[f]  # (F, 3, 3)
        self.tri = tri
        centroid = tri.mean(axis=1)
        area_n = 0.5 * np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # a_t n_t
        area = np.linalg.norm(area_n, axis=1)
        centers, radii, dipoles, moments, children, leaf_of, leaves = [], [], [], [], [], [], []
        stack = [(np.arange(f.shape[0]), -1, 0)]  # (face ids, parent node, child slot)
        while stack:
            ids, parent, slot = stack.pop()
            node = len(centers)
            if parent >= 0:
                children[parent][slot] = node
            w = area[ids]
            c = (w @ centroid[ids]) / w.sum() if w.sum() > 0 else centroid[ids].mean(axis=0)
            centers.append(c)
            radii.append(np.sqrt(((tri[ids] - c) ** 2).sum(axis=2).max()))
            dipoles.append(area_n[ids].sum(axis=0))
            moments.append(np.einsum("ti,tj->ij", centroid[ids] - c, area_n[ids]))
            children.append([-1, -1])
            if ids.size <= leaf_size:
                leaf_of.append(len(leaves))
                leaves.append(ids)
                continue
            leaf_of.append(-1)
            pts = centroid[ids]
            axis = int(np.argmax(pts.max(axis=0) - pts.min(axis=0)))
            half = ids.size // 2
            order = np.argpartition(pts[:, axis], half)
            stack.append((ids[order[half:]], node, 1))
            stack.append((ids[order[:half]], node, 0))
        self.center = np.array(centers)
        self.radius = np.array(radii)
        self.dipole = np.array(dipoles)
        self.moment = np.array(moments)
        self.children = np.array(children, dtype=np.int64)
        self.leaf_of = np.array(leaf_of, dtype=np.int64)
        # Leaves padded to leaf_size with degenerate triangles (all corners at the origin), whose
        # solid angle is exactly 0 from any query point.
        self.leaf_tri = np.zeros((len(leaves), leaf_size, 3, 3))
        for i, ids in enumerate(leaves):
            self.leaf_tri[i, : ids.size] = tri[ids]

    def _far_field(self, r: np.ndarray, node: np.ndarray) -> np.ndarray:
        """Second-order expansion of Σ Ω_t for pairs with r = centre - query (P,3) -> (P,)."""
        d2 = np.einsum("pi,pi->p", r, r)
        d = np.sqrt(d2)
        inv3 = 1.0 / (d2 * d)
        m = self.moment[node]
        first = np.einsum("pi,pi->p", r, self.dipole[node]) * inv3
        rmr = np.einsum("pi,pij,pj->p", r, m, r)
        second = np.trace(m, axis1=1, axis2=2) * inv3 - 3.0 * rmr * inv3 / d2
        return first + second

    def winding(self, q: np.ndarray, beta: float) -> np.ndarray:
        out = np.empty(q.shape[0])
        for s in range(0, q.shape[0], _CHUNK_POINTS):
            out[s : s + _CHUNK_POINTS] = self._winding_chunk(q[s : s + _CHUNK_POINTS], beta)
        return out

    def _winding_chunk(self, q: np.ndarray, beta: float) -> np.ndarray:
        n = q.shape[0]
        omega = np.zeros(n)
        pid = np.arange(n)
        nid = np.zeros(n, dtype=np.int64)
        leaf_p, leaf_l = [], []
        while pid.size:
            r = self.center[nid] - q[pid]
            far = np.einsum("pi,pi->p", r, r) > (beta * self.radius[nid]) ** 2
            if far.any():
                omega += np.bincount(pid[far], self._far_field(r[far], nid[far]), minlength=n)
            near = ~far
            leaf = self.leaf_of[nid] >= 0
            hit = near & leaf
            leaf_p.append(pid[hit])
            leaf_l.append(self.leaf_of[nid[hit]])
            down = near & ~leaf
            pid = np.repeat(pid[down], 2)
            nid = self.children[nid[down]].ravel()
        lp, ll = np.concatenate(leaf_p), np.concatenate(leaf_l)
        step = max(1, _PAIR_BLOCK // self.leaf_tri.shape[1])
        for s in range(0, lp.size, step):
            p, lf = lp[s : s + step], ll[s : s + step]
            t = self.leaf_tri[lf] - q[p, None, None, :]
            ang = _solid_angles(t[:, :, 0], t[:, :, 1], t[:, :, 2]).sum(axis=1)
            omega += np.bincount(p, ang, minlength=n)
        return omega / (4.0 * np.pi)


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


def winding_number(
    vertices, faces, points, *, exact: bool = False, beta: float = 2.0
) -> np.ndarray:
    """Generalised winding numbers (N,) of points (N,3) w.r.t. a mesh (V,3), (F,3).

    ``exact=True`` sums every face (O(N F)); otherwise the tree-accelerated evaluation described
    in the module docstring, with far-field acceptance ``distance > beta * node radius``.
    No closedness check: for an open mesh the result is the (real-valued) generalised number.
    """
    v, f = as_mesh_arrays(vertices, faces, "mesh")
    q = as_points(points, "points")
    beta = as_positive(beta, "beta")
    if exact:
        return _exact_winding(v[f], q)
    return _WindingTree(v, f).winding(q, beta)


def contains_checked(v: np.ndarray, f: np.ndarray, q: np.ndarray, name: str) -> np.ndarray:
    """:func:`contains` on already checked arrays; ``name`` names the mesh in errors."""
    check_closed(v, f, name)
    tree = _WindingTree(v, f)
    w = tree.winding(q, 2.0)
    unsure = np.abs(w - np.round(w)) > 0.25  # approximation safety net (see module docstring)
    if unsure.any():
        w[unsure] = _exact_winding(tree.tri, q[unsure])
    return w > 0.5


def contains(vertices, faces, points) -> np.ndarray:
    """Inside test (N,) bool of points (N,3) for a closed, outward-oriented mesh (V,3), (F,3).

    Generalised winding number > 1/2, tree-accelerated, with an exact recomputation of any point
    whose approximate winding number is more than 0.25 away from an integer. Raises ValueError
    for an open or inside-out mesh.
    """
    v, f = as_mesh_arrays(vertices, faces, "mesh")
    return contains_checked(v, f, as_points(points, "points"), "mesh")
