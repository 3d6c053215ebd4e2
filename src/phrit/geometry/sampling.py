"""Area-uniform random points on a triangle mesh: the one sampler of the project.

Shape letters: ``V`` vertices, ``F`` faces, ``N`` samples.

Random-number use (part of the contract: callers' numbers depend on it): one draw of
``rng.random(N)`` picks the faces, then one of ``rng.random((2, N))`` the barycentric
coordinates. A face is picked with probability proportional to its area by the inverse CDF,
``searchsorted(cumsum(2 area), u * total, side="right")``, so a zero-area face (a zero step of
the CDF) can never be drawn; this consumes the generator exactly as
``rng.choice(F, size=N, p=area / area.sum())`` does. In the face the point is
``a + w1 (b - a) + w2 (c - a)`` with ``w1 = sqrt(r1) (1 - r2)``, ``w2 = sqrt(r1) r2`` (the
standard square-root warp, uniform over the triangle); its barycentric coordinates are
``(1 - sqrt(r1), w1, w2)``.

:class:`SurfaceSampler` prepares a mesh once (face cross products, doubled areas, their CDF)
for repeated draws -- the training scans are sampled every step -- and gives the same numbers
as :func:`sample_surface` from the same generator, to the bit.
"""

from __future__ import annotations

import numpy as np

from phrit.util.arrays import as_array, as_count, as_mesh_arrays, as_rng

__all__ = ["SurfaceSampler", "sample_barycentric", "sample_surface"]


def _face_areas2(tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Face cross products (F, 3) and their norms = twice the areas (F,)."""
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return cross, np.linalg.norm(cross, axis=1)


def _area_cdf(dbl_area: np.ndarray, name: str) -> np.ndarray:
    """The CDF (F,) of the doubled face areas; a mesh without area is an error."""
    cdf = np.cumsum(dbl_area)
    if not cdf[-1] > 0:
        raise ValueError(f"{name}: total surface area is zero, cannot sample it")
    return cdf


def _draw(cdf: np.ndarray, n: int, rng: np.random.Generator):
    """Face ids (n,) and barycentric coordinates (n, 3) by the module's recipe, from the area
    CDF (F,)."""
    fid = np.searchsorted(cdf, rng.random(n) * cdf[-1], side="right")
    fid = np.minimum(fid, cdf.shape[0] - 1)
    r1, r2 = rng.random((2, n))
    s = np.sqrt(r1)
    bary = np.stack([1.0 - s, s * (1.0 - r2), s * r2], axis=1)
    return fid, bary


def sample_barycentric(vertices, faces, n: int, rng=None) -> tuple[np.ndarray, np.ndarray]:
    """Area-uniform face ids and barycentric coordinates on a mesh.

    Args:
        vertices: (V, 3). faces: (F, 3). n: number of samples.
        rng: Generator / int seed / None (seed 0).

    Returns:
        face ids (n,) int64 and barycentric coordinates (n, 3) (rows sum to 1), so that the
        points are ``Σ_k bary[:, k] · vertices[faces[fid, k]]``.
    """
    v, f = as_mesh_arrays(vertices, faces, "mesh")
    _, dbl_area = _face_areas2(v[f])
    return _draw(_area_cdf(dbl_area, "mesh"), as_count(n, "n"), as_rng(rng))


class SurfaceSampler:
    """A triangle mesh prepared for repeated area-uniform sampling with normals.

    Args:
        vertices: (V, 3) metres. faces: (F, 3) vertex indices, counter-clockwise from outside.
        vertex_normals: optional (V, 3); then each sample's normal is the barycentric blend of
            its face's corner normals, renormalised (a zero blend stays ~0); otherwise the unit
            normal of its face.
        name: what the errors call the mesh.

    The face cross products (F, 3) and the area CDF (F,) are computed once; :meth:`sample`
    then costs O(n log F) and consumes the generator as :func:`sample_surface` does.
    """

    def __init__(self, vertices, faces, *, vertex_normals=None, name: str = "mesh") -> None:
        v, f = as_mesh_arrays(vertices, faces, name)
        cross, dbl_area = _face_areas2(v[f])
        self._cdf = _area_cdf(dbl_area, name)
        self._v, self._f = v, f
        self._vn = None
        if vertex_normals is None:
            self._cross, self._dbl_area = cross, dbl_area
        else:
            vn = as_array(vertex_normals, "vertex_normals")
            if vn.shape != v.shape:
                raise ValueError(f"vertex_normals: expected shape {v.shape}, got {vn.shape}")
            self._vn = vn

    def sample(self, n: int, rng=None) -> tuple[np.ndarray, np.ndarray]:
        """Points (n, 3) and normals (n, 3); ``rng``: Generator / int seed / None (seed 0)."""
        fid, bary = _draw(self._cdf, as_count(n, "n"), as_rng(rng))
        fv = self._f[fid]
        t = self._v[fv]
        points = t[:, 0] + bary[:, 1:2] * (t[:, 1] - t[:, 0]) + bary[:, 2:3] * (t[:, 2] - t[:, 0])
        if self._vn is None:
            return points, self._cross[fid] / self._dbl_area[fid, None]
        normals = np.einsum("nk,nkc->nc", bary, self._vn[fv])
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        return points, normals


def sample_surface(
    vertices, faces, n: int, rng=None, *, vertex_normals=None
) -> tuple[np.ndarray, np.ndarray]:
    """Area-weighted uniform samples on a triangle mesh, with normals.

    Args:
        vertices: (V, 3) metres. faces: (F, 3) vertex indices, counter-clockwise from outside.
        n: number of samples. rng: Generator / int seed / None (seed 0).
        vertex_normals: optional (V, 3); then each sample's normal is the barycentric blend of
            its face's corner normals, renormalised (a zero blend stays ~0); otherwise the unit
            normal of its face.

    Returns:
        points (n, 3) and normals (n, 3). For many draws on one mesh, :class:`SurfaceSampler`.
    """
    return SurfaceSampler(vertices, faces, vertex_normals=vertex_normals).sample(n, rng)
