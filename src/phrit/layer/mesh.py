"""Inference-time mesh utilities (paper §3.3, docs/design.md §3 "Inference").

PHRIT extracts its canonical mesh from the SDF network once by marching cubes, then gives the new
vertices skinning weights upsampled from a MANO-format template ("barycentric on the nearest
template face"), and at run time evaluates, per vertex, only the parts whose weight is not
negligible. Pure numpy / scipy / scikit-image / torch; inputs in metres.

Shape letters::

    R  grid samples per axis          N  query points / triangles paired with them
    V  vertices of the extracted mesh  F  faces (triangles)
    T  template vertices               P  parts (skinning weights per vertex)
    K  parts kept per vertex by :func:`sparse_weights`

Conventions and the choices made where docs/design.md and the paper leave one:

* **Grid** (:func:`extract_mesh`): ``resolution`` is the number of samples per axis (R >= 2),
  placed at ``linspace(bounds_min[a], bounds_max[a], R)`` on axis a, *including* both bounds, so
  the spacing is ``(bounds_max - bounds_min) / (R - 1)`` (it may differ per axis). The SDF is
  evaluated in chunks of ``chunk`` points under ``torch.no_grad()``; the grid coordinates of a
  chunk are made from its flat indices, so the full (R³, 3) coordinate array never exists.
* **Sign**: SDF < 0 inside, > 0 outside (docs/design.md). The surface is the ``level`` set.
  The SDF must be > ``level`` on the box's boundary for the mesh to be closed: a surface cut by
  the box is returned open, unless ``close_at_bounds=True``, which surrounds the sampled grid
  with one layer of "outside" samples (value ``max(SDF max, level) + 1``, one spacing beyond the
  box) so that the cut is capped there and the mesh is always watertight (PHRIT's canonical
  mesh uses it).
* **Orientation**: faces are counter-clockwise seen from outside, i.e. the signed volume
  ``Σ a·(b×c)/6`` of the kept component is positive; the winding is flipped if it is not
  (scikit-image's winding depends on ``gradient_direction`` and the sign convention, so it is
  checked rather than assumed).
* **Largest connected component**: faces connected through shared vertices (scikit-image's
  Lewiner variant welds vertices along grid edges, so a closed level set is one connected
  vertex graph); the component with the largest *surface area* is kept (area rather than face
  count: it does not depend on how finely the grid cuts each piece), ties broken by the lowest
  component label; unreferenced vertices are dropped and faces re-indexed. This drops floating
  blobs of a learnt SDF; a cavity (a second, inner sheet) would be dropped too.
* **Barycentric coordinates** (:func:`barycentric_coordinates`): of the orthogonal projection
  of the point onto the triangle's plane (the Gram-system least-squares solution, which is
  exactly that projection), so points slightly off the plane get well-defined coordinates that
  sum to 1. Degenerate (zero-area) triangles fall back to the nearest point on their longest
  edge (coordinates on that edge's two corners, 0 on the third).
* **Weight upsampling** (:func:`upsample_weights`): exact nearest point on the template surface
  (:func:`phrit.geometry.closest_points_on_mesh`), its barycentric coordinates in that face
  (clipped to [0, 1] against round-off and renormalised), the barycentric blend of the corner
  weights; negative weights from round-off are clipped and every row renormalised to sum 1.
  A vertex at a template vertex gets that vertex's weights (up to round-off), whichever incident
  face the nearest-point search returns.
* **Sparse weights** (:func:`sparse_weights`): per vertex the K largest weights, K = the most
  parts any vertex has above ``threshold``, capped at ``max_parts`` (at least 1: every vertex
  keeps its largest part even if it is below the threshold). Kept weights are renormalised to
  sum 1; slots beyond a vertex's own count hold weight 0 and repeat its top part's index, so
  every index is valid for a gather and ``values > 0`` is the mask of live slots.
* **Decimation for display** (:func:`cluster_decimate`): vertex clustering on a cubic grid whose
  cell grows by 1.25× until the face count is at most ``max_faces``; a cluster's vertex is the
  mean of its members; collapsed and duplicate faces are dropped. Crude but dependency-free;
  meant for TensorBoard's mesh plugin (which garbles meshes above ~65k elements), never for
  metrics.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from skimage import measure

from phrit.geometry.closest import closest_points_on_mesh
from phrit.util.arrays import as_array as _array
from phrit.util.arrays import as_faces as _faces
from phrit.util.arrays import as_points as _points

__all__ = [
    "barycentric_coordinates",
    "close_holes",
    "cluster_decimate",
    "extract_mesh",
    "extract_mesh_mise",
    "largest_component",
    "signed_volume",
    "sparse_weights",
    "upsample_weights",
]

#: Relative squared-area below which a triangle is treated as degenerate.
_DEGENERATE_REL = 1e-14
#: Weights more negative than this (after blending) are an input error, not round-off.
_NEGATIVE_TOL = 1e-6


# --------------------------------------------------------------------------------------------
# Input handling
# --------------------------------------------------------------------------------------------
def _finite(a: np.ndarray, name: str, shape_txt: str, ok: bool) -> np.ndarray:
    if not ok:
        raise ValueError(f"{name}: expected shape {shape_txt}, got {a.shape}")
    if a.size and not np.isfinite(a).all():
        bad = np.flatnonzero(~np.isfinite(a.reshape(a.shape[0], -1)).all(axis=1))
        raise ValueError(f"{name}: non-finite values at rows {bad[:10].tolist()}")
    return a


def _vec3(x, name: str) -> np.ndarray:
    a = _array(x, name)
    return _finite(a, name, "(3,)", a.shape == (3,))


def _int_at_least(x, lo: int, name: str) -> int:
    if isinstance(x, bool) or not isinstance(x, (int, np.integer)) or x < lo:
        raise ValueError(f"{name}: expected an integer >= {lo}, got {x!r}")
    return int(x)


# --------------------------------------------------------------------------------------------
# Mesh helpers
# --------------------------------------------------------------------------------------------
def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Signed enclosed volume ``Σ a·(b×c)/6`` of a mesh (V,3), (F,3); > 0 when outward."""
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces, dtype=np.int64)]
    return float(np.einsum("fi,fi->f", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0)


def largest_component(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    """The connected component of largest surface area of a mesh (V,3), (F,3).

    Faces are connected through shared vertices. Returns the component's vertices (V',3) float64
    and re-indexed faces (F',3) int64, vertex order preserved (unreferenced vertices dropped).
    """
    v = _points(vertices, "vertices")
    f = _faces(faces, v.shape[0], "faces")
    n = v.shape[0]
    rows = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    cols = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    graph = coo_matrix((np.ones(rows.shape[0], dtype=np.int8), (rows, cols)), shape=(n, n))
    n_comp, label = connected_components(graph, directed=False)
    face_label = label[f[:, 0]]
    if n_comp > 1:
        tri = v[f]
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        comp_area = np.bincount(face_label, weights=area, minlength=n_comp)
        keep_faces = f[face_label == int(np.argmax(comp_area))]
    else:
        keep_faces = f
    used = np.zeros(n, dtype=bool)
    used[keep_faces.ravel()] = True
    remap = np.cumsum(used) - 1
    return v[used], remap[keep_faces].astype(np.int64)


def _extraction_args(sdf_fn, bounds_min, bounds_max, chunk, level):
    """Checked ``lo (3,), hi (3,), chunk, level`` of the mesh extractors."""
    lo, hi = _vec3(bounds_min, "bounds_min"), _vec3(bounds_max, "bounds_max")
    if (hi <= lo).any():
        raise ValueError(
            f"bounds_max must exceed bounds_min on every axis, got {lo.tolist()} and {hi.tolist()}"
        )
    chunk = _int_at_least(chunk, 1, "chunk")
    level = float(level)
    if not np.isfinite(level):
        raise ValueError(f"level: expected a finite number, got {level!r}")
    if not callable(sdf_fn):
        raise ValueError(f"sdf_fn: expected a callable, got {type(sdf_fn).__name__}")
    return lo, hi, chunk, level


def _evaluate_chunk(sdf_fn, pts: torch.Tensor) -> np.ndarray:
    """``sdf_fn`` at torch points (n, 3) -> (n,) float64, checked for shape and finiteness."""
    n = pts.shape[0]
    val = torch.as_tensor(sdf_fn(pts))
    if val.shape not in ((n,), (n, 1)):
        raise ValueError(
            f"sdf_fn: expected {n} values of shape ({n},) or ({n}, 1) for a chunk of points "
            f"({n}, 3), got shape {tuple(val.shape)}"
        )
    val = val.detach().to("cpu", torch.float64).reshape(-1).numpy()
    if not np.isfinite(val).all():
        bad = pts[torch.as_tensor(~np.isfinite(val))][0].cpu().tolist()
        raise ValueError(f"sdf_fn: non-finite value at point {bad}")
    return val


def _evaluate_grid(sdf_fn, lo, spacing, res, chunk, device, dtype) -> np.ndarray:
    """SDF on the (R, R, R) grid, float64, axis a = coordinate a (``indexing="ij"``)."""
    total = res**3
    out = np.empty(total, dtype=np.float64)
    lo_t = torch.as_tensor(lo, dtype=dtype, device=device)
    sp_t = torch.as_tensor(spacing, dtype=dtype, device=device)
    with torch.no_grad():
        for s in range(0, total, chunk):
            e = min(s + chunk, total)
            flat = torch.arange(s, e, device=device)
            ijk = torch.stack([flat // (res * res), (flat // res) % res, flat % res], dim=1)
            out[s:e] = _evaluate_chunk(sdf_fn, lo_t + ijk.to(dtype) * sp_t)
    return out.reshape(res, res, res)


def extract_mesh(
    sdf_fn,
    bounds_min,
    bounds_max,
    resolution: int,
    chunk: int = 65536,
    level: float = 0.0,
    device: str | torch.device = "cpu",
    dtype: torch.dtype = torch.float32,
    close_at_bounds: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Marching-cubes mesh of the ``level`` set of an SDF (SDF < level inside).

    Args:
        sdf_fn: callable, torch points (N, 3) of ``dtype`` on ``device`` -> SDF values (N,)
            (or (N, 1)); called on chunks of at most ``chunk`` points under ``torch.no_grad()``.
        bounds_min, bounds_max: (3,) corners of the axis-aligned box, metres.
        resolution: R, samples per axis, bounds included (spacing (max - min) / (R - 1)).
        chunk: points per ``sdf_fn`` call.
        level: the iso-value.
        device, dtype: of the query points.
        close_at_bounds: cap a surface cut by the box (module docstring), so the mesh is closed.

    Returns:
        vertices (V, 3) float64 in world coordinates and faces (F, 3) int64 of the largest
        connected component, oriented outward (positive signed volume).
    """
    lo, hi, chunk, level = _extraction_args(sdf_fn, bounds_min, bounds_max, chunk, level)
    res = _int_at_least(resolution, 2, "resolution")
    spacing = (hi - lo) / (res - 1)
    grid = _evaluate_grid(sdf_fn, lo, spacing, res, chunk, device, dtype)
    if close_at_bounds:
        grid = np.pad(grid, 1, constant_values=max(float(grid.max()), level) + 1.0)
        lo, hi = lo - spacing, hi + spacing
    return _mesh_from_grid(grid, lo, hi, spacing, level)


def _mesh_from_grid(grid, lo, hi, spacing, level) -> tuple[np.ndarray, np.ndarray]:
    """Marching cubes of a sampled grid, largest component, outward orientation."""
    g_min, g_max = float(grid.min()), float(grid.max())
    if not (g_min < level < g_max):
        raise ValueError(
            f"extract_mesh: empty level set, the SDF never crosses level {level} in the box "
            f"[{lo.tolist()}, {hi.tolist()}] at resolution {grid.shape[0]} "
            f"(SDF min {g_min:.6g}, max {g_max:.6g})"
        )
    verts, faces, _, _ = measure.marching_cubes(grid, level=level, spacing=tuple(spacing))
    verts = verts.astype(np.float64) + lo
    faces = faces.astype(np.int64)
    if faces.shape[0] == 0:
        raise ValueError(
            f"extract_mesh: marching cubes found no faces at level {level} in the box "
            f"[{lo.tolist()}, {hi.tolist()}] (SDF min {g_min:.6g}, max {g_max:.6g})"
        )
    verts, faces = largest_component(verts, faces)
    if signed_volume(verts, faces) < 0:
        faces = faces[:, [0, 2, 1]]
    return verts, faces


def _evaluate_points(sdf_fn, pts: torch.Tensor, chunk: int) -> np.ndarray:
    """SDF (M,) float64 at torch points (M, 3), in chunks of ``chunk``."""
    out = np.empty(pts.shape[0], dtype=np.float64)
    with torch.no_grad():
        for s in range(0, pts.shape[0], chunk):
            e = min(s + chunk, pts.shape[0])
            out[s:e] = _evaluate_chunk(sdf_fn, pts[s:e])
    return out


def extract_mesh_mise(
    sdf_fn,
    bounds_min,
    bounds_max,
    resolution: int,
    initial_resolution: int = 33,
    chunk: int = 65536,
    level: float = 0.0,
    device: str | torch.device = "cpu",
    dtype: torch.dtype = torch.float32,
    stats: dict | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`extract_mesh` on a coarse-to-fine grid (Occupancy Networks' MISE).

    The field is sampled on an ``initial_resolution``-per-axis grid; then, ``k`` times, the grid
    is refined ×2 per axis (``R -> 2 (R - 1) + 1``): values are trilinearly interpolated from the
    coarser grid, and recomputed exactly at every new sample that touches an *active* coarse
    cell -- one whose corners straddle ``level``, dilated by one cell. Marching cubes runs on the
    final grid. Far from the surface the interpolated values keep their sign, so the mesh equals
    :func:`extract_mesh`'s at ``resolution`` wherever the coarse grid resolves the shape (a part
    thinner than a coarse cell can be missed).

    Args:
        resolution: final samples per axis ``R``; ``R - 1`` must be ``(initial_resolution - 1)``
            times a power of two.
        stats: if given, receives ``{"evaluations": number of sdf_fn points, "resolution": R}``.
        Others as :func:`extract_mesh`.

    Returns:
        vertices (V, 3) float64 and faces (F, 3) int64 (largest component, outward).
    """
    lo, hi, chunk, level = _extraction_args(sdf_fn, bounds_min, bounds_max, chunk, level)
    res0 = _int_at_least(initial_resolution, 2, "initial_resolution")
    res = _int_at_least(resolution, res0, "resolution")
    ratio = (res - 1) / (res0 - 1)
    levels = int(round(np.log2(ratio))) if ratio >= 1 else -1
    if levels < 0 or (res0 - 1) * 2**levels != res - 1:
        raise ValueError(
            f"resolution - 1 ({res - 1}) must be initial_resolution - 1 ({res0 - 1}) times a "
            "power of two"
        )
    n = res0
    spacing = (hi - lo) / (n - 1)
    grid = torch.from_numpy(_evaluate_grid(sdf_fn, lo, spacing, n, chunk, device, dtype))
    evaluations = n**3
    lo_t = torch.as_tensor(lo, dtype=dtype, device=device)
    for _ in range(levels):
        g = grid[None, None]
        cell_max = F.max_pool3d(g, 2, stride=1)
        cell_min = -F.max_pool3d(-g, 2, stride=1)
        active = ((cell_min <= level) & (cell_max >= level)).to(g.dtype)
        active = F.max_pool3d(active, 3, stride=1, padding=1)  # dilate by one cell
        n = 2 * (n - 1) + 1
        fine = F.interpolate(g, size=(n, n, n), mode="trilinear", align_corners=True)[0, 0]
        cells = active
        for dim in (2, 3, 4):
            cells = cells.repeat_interleave(2, dim=dim)
        touch = F.max_pool3d(cells, 2, stride=1, padding=1)[0, 0] > 0  # (n, n, n) samples
        idx = touch.nonzero()
        spacing = (hi - lo) / (n - 1)
        pts = lo_t + idx.to(device=device, dtype=dtype) * torch.as_tensor(
            spacing, dtype=dtype, device=device
        )
        fine[touch] = torch.from_numpy(_evaluate_points(sdf_fn, pts, chunk))
        grid = fine
        evaluations += int(idx.shape[0])
    if stats is not None:
        stats.update(evaluations=evaluations, resolution=n)
    return _mesh_from_grid(grid.numpy(), lo, hi, spacing, level)


def close_holes(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    """Cap every boundary loop of a mesh with a fan around the loop's centroid.

    Real MANO's mesh is open at the wrist; volume metrics (IoU by winding number) need closed
    meshes. Each boundary loop (edges used by one face) gets one new vertex at its centroid and
    one triangle per boundary edge, wound consistently with the adjacent faces, so an
    outward-oriented open mesh becomes an outward-oriented closed one. A closed mesh comes
    back unchanged. Non-manifold boundaries (a vertex on two loops) raise ``ValueError``.

    Returns:
        vertices (V + L, 3) float64 and faces (F + E_b, 3) int64 (L loops, E_b boundary edges).
    """
    v = _points(vertices, "vertices")
    f = _faces(faces, v.shape[0], "faces")
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    key = directed.min(1) * v.shape[0] + directed.max(1)
    uniq, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    boundary = directed[counts[inverse] == 1]  # each as oriented in its face
    if boundary.shape[0] == 0:
        return v, f
    nxt = {}
    for a, b in boundary:
        if int(a) in nxt:
            raise ValueError(f"faces: non-manifold boundary at vertex {int(a)}")
        nxt[int(a)] = int(b)
    new_v, new_f = [v], [f]
    count = v.shape[0]
    while nxt:
        start = next(iter(nxt))
        loop = [start]
        while True:
            b = nxt.pop(loop[-1], None)
            if b is None:
                raise ValueError(f"faces: open boundary chain at vertex {loop[-1]}")
            if b == start:
                break
            loop.append(b)
        loop_arr = np.array(loop)
        new_v.append(v[loop_arr].mean(0, keepdims=True))
        # the face holds edge a->b, so the cap traverses it b->a: (b, a, centre)
        new_f.append(np.stack([np.roll(loop_arr, -1), loop_arr, np.full(len(loop), count)], 1))
        count += 1
    return np.concatenate(new_v), np.concatenate(new_f).astype(np.int64)


# --------------------------------------------------------------------------------------------
# Skinning weights
# --------------------------------------------------------------------------------------------
def barycentric_coordinates(points, triangles) -> np.ndarray:
    """Barycentric coordinates (N, 3) of points (N, 3) in their triangles (N, 3, 3).

    The coordinates are those of the point's orthogonal projection onto the triangle's plane
    (they sum to 1; outside the triangle some are negative). Degenerate triangles use the
    nearest point on their longest edge.
    """
    p = _points(points, "points")
    t = _array(triangles, "triangles")
    t = _finite(t, "triangles", "(N, 3, 3)", t.ndim == 3 and t.shape[1:] == (3, 3))
    if t.shape[0] != p.shape[0]:
        raise ValueError(
            f"points and triangles: counts differ, {p.shape[0]} points vs {t.shape[0]} triangles"
        )
    a, b, c = t[:, 0], t[:, 1], t[:, 2]
    e0, e1, d = b - a, c - a, p - a
    d00 = np.einsum("ni,ni->n", e0, e0)
    d01 = np.einsum("ni,ni->n", e0, e1)
    d11 = np.einsum("ni,ni->n", e1, e1)
    d20 = np.einsum("ni,ni->n", d, e0)
    d21 = np.einsum("ni,ni->n", d, e1)
    denom = d00 * d11 - d01 * d01
    scale = np.maximum(d00, d11)
    degenerate = denom <= _DEGENERATE_REL * scale * scale
    safe = np.where(degenerate, 1.0, denom)
    v = (d11 * d20 - d01 * d21) / safe
    w = (d00 * d21 - d01 * d20) / safe
    out = np.stack([1.0 - v - w, v, w], axis=1)
    if degenerate.any():
        out[degenerate] = _edge_barycentric(p[degenerate], t[degenerate])
    return out


def _edge_barycentric(p: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Coordinates (N, 3) of the nearest point on each degenerate triangle's longest edge."""
    n = p.shape[0]
    ends = np.array([[0, 1], [1, 2], [2, 0]])
    vec = t[:, ends[:, 1]] - t[:, ends[:, 0]]  # (N, 3 edges, 3)
    longest = np.argmax(np.einsum("nei,nei->ne", vec, vec), axis=1)
    i0, i1 = ends[longest, 0], ends[longest, 1]
    rows = np.arange(n)
    a, ab = t[rows, i0], vec[rows, longest]
    len2 = np.einsum("ni,ni->n", ab, ab)
    s = np.einsum("ni,ni->n", p - a, ab) / np.where(len2 > 0, len2, 1.0)
    s = np.where(len2 > 0, np.clip(s, 0.0, 1.0), 0.0)
    out = np.zeros((n, 3))
    out[rows, i0] = 1.0 - s
    out[rows, i1] += s
    return out


def upsample_weights(vertices, template_vertices, template_faces, template_weights) -> np.ndarray:
    """Skinning weights (V, P) for new vertices (V, 3) from a template's (T, P).

    Each vertex takes the barycentric blend of the corner weights of the template face
    (F, 3) holding its nearest template-surface point. Rows are non-negative and sum to 1.
    """
    q = _points(vertices, "vertices")
    tv = _points(template_vertices, "template_vertices")
    tf = _faces(template_faces, tv.shape[0], "template_faces")
    tw = _array(template_weights, "template_weights")
    tw = _finite(
        tw,
        "template_weights",
        f"({tv.shape[0]}, P) with P >= 1",
        tw.ndim == 2 and tw.shape[0] == tv.shape[0] and tw.shape[1] >= 1,
    )
    neg = np.flatnonzero(tw.min(axis=1) < -_NEGATIVE_TOL)
    if neg.size:
        raise ValueError(
            f"template_weights: negative weights at template vertices {neg[:10].tolist()}"
        )
    used = np.unique(tf)
    zero = used[np.clip(tw[used], 0.0, None).sum(axis=1) <= 0]
    if zero.size:
        raise ValueError(
            f"template_weights: rows of template vertices {zero[:10].tolist()} have no positive "
            f"weight"
        )
    _, closest, face = closest_points_on_mesh(q, tv, tf)
    corners = tf[face]  # (V, 3)
    bary = barycentric_coordinates(closest, tv[corners])
    bary = np.clip(bary, 0.0, 1.0)
    bary /= bary.sum(axis=1, keepdims=True)
    w = np.einsum("vc,vcp->vp", bary, tw[corners])
    w = np.clip(w, 0.0, None)
    return w / w.sum(axis=1, keepdims=True)


def sparse_weights(weights, threshold: float = 1e-3, max_parts: int = 4):
    """Compact per-vertex part lists of dense weights (V, P).

    Returns ``(indices (V, K) int64, values (V, K))``: each row's K largest weights in
    decreasing order, K = the most parts any vertex has above ``threshold`` capped at
    ``max_parts`` (K >= 1). Weights at or below ``threshold`` are zeroed (the largest weight of a
    row is always kept), the kept ones renormalised to sum 1 per row; zeroed slots repeat the
    row's top index. A torch input gives torch outputs on its device (values in its dtype), any
    other input numpy (values float64).
    """
    is_torch = isinstance(weights, torch.Tensor)
    w = weights.detach() if is_torch else torch.as_tensor(_array(weights, "weights"))
    if not w.is_floating_point():
        w = w.to(torch.float64)
    if w.ndim != 2 or w.shape[0] == 0 or w.shape[1] == 0:
        raise ValueError(f"weights: expected shape (V, P) with V, P >= 1, got {tuple(w.shape)}")
    if not torch.isfinite(w).all():
        bad = torch.nonzero(~torch.isfinite(w).all(dim=1)).flatten()[:10].tolist()
        raise ValueError(f"weights: non-finite values at rows {bad}")
    if (w < -_NEGATIVE_TOL).any():
        bad = torch.nonzero((w < -_NEGATIVE_TOL).any(dim=1)).flatten()[:10].tolist()
        raise ValueError(f"weights: negative weights at rows {bad}")
    try:
        threshold = float(threshold)
    except (TypeError, ValueError):
        raise ValueError(f"threshold: expected a number in [0, 1), got {threshold!r}") from None
    if not 0.0 <= threshold < 1.0:
        raise ValueError(f"threshold: expected a number in [0, 1), got {threshold!r}")
    max_parts = _int_at_least(max_parts, 1, "max_parts")
    w = w.clamp_min(0.0)
    if (w.sum(dim=1) <= 0).any():
        bad = torch.nonzero(w.sum(dim=1) <= 0).flatten()[:10].tolist()
        raise ValueError(f"weights: rows {bad} have no positive weight")
    count = (w > threshold).sum(dim=1)
    k = int(min(max(int(count.max()), 1), max_parts, w.shape[1]))
    vals, idx = torch.topk(w, k, dim=1, largest=True, sorted=True)
    keep = vals > threshold
    keep[:, 0] = True
    vals = torch.where(keep, vals, torch.zeros_like(vals))
    vals = vals / vals.sum(dim=1, keepdim=True)
    idx = torch.where(keep, idx, idx[:, :1].expand_as(idx))
    if is_torch:
        return idx.to(torch.int64), vals
    return idx.numpy().astype(np.int64), vals.numpy().astype(np.float64)


def cluster_decimate(vertices, faces, max_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """A mesh (V, 3)/(F, 3) reduced to at most ``max_faces`` faces by vertex clustering.

    Returns the input unchanged (as arrays) when it is already small enough.
    """
    v = _points(vertices, "vertices")
    f = _faces(faces, v.shape[0], "faces")
    max_faces = _int_at_least(max_faces, 1, "max_faces")
    if f.shape[0] <= max_faces:
        return v, f
    extent = float(np.max(v.max(0) - v.min(0)))
    edge = np.linalg.norm(v[f[:, 0]] - v[f[:, 1]], axis=1)
    cell = max(float(np.median(edge)), extent * 1e-6)
    while True:
        keys = np.floor((v - v.min(0)) / cell).astype(np.int64)
        _, label, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
        label = label.reshape(-1)
        new_v = np.zeros((counts.shape[0], 3))
        np.add.at(new_v, label, v)
        new_v /= counts[:, None]
        nf = label[f]
        nf = nf[(nf[:, 0] != nf[:, 1]) & (nf[:, 1] != nf[:, 2]) & (nf[:, 0] != nf[:, 2])]
        nf = np.unique(nf, axis=0) if nf.size else nf
        if nf.shape[0] <= max_faces or cell > extent:
            used = np.unique(nf)
            remap = np.full(new_v.shape[0], -1, dtype=np.int64)
            remap[used] = np.arange(used.shape[0])
            return new_v[used], remap[nf]
        cell *= 1.25
