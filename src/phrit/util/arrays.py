"""Input validation shared by the pure numeric modules (geometry, metrics, mesh).

Each function turns an array-like or torch tensor into a checked float64 / int64 numpy array,
or raises a ``ValueError`` that names the argument and what is wrong with it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def as_array(x, name: str, dtype=np.float64) -> np.ndarray:
    """Any array-like / torch tensor -> numpy array of ``dtype`` (a clear error otherwise)."""
    if hasattr(x, "detach") and hasattr(x, "cpu"):  # torch.Tensor, without importing torch
        x = x.detach().cpu().numpy()
    try:
        return np.asarray(x, dtype=dtype)
    except (TypeError, ValueError) as err:
        raise ValueError(
            f"{name}: cannot be read as a {np.dtype(dtype).name} array ({err})"
        ) from None


def as_points(x, name: str) -> np.ndarray:
    """(N, 3) finite float64 points, N >= 1."""
    p = as_array(x, name)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{name}: expected shape (N, 3), got {p.shape}")
    if p.shape[0] == 0:
        raise ValueError(f"{name}: empty point set (shape {p.shape})")
    bad = ~np.isfinite(p).all(axis=1)
    if bad.any():
        raise ValueError(
            f"{name}: non-finite coordinates at rows {np.flatnonzero(bad)[:10].tolist()}"
        )
    return p


def as_faces(faces, n_vertices: int, name: str) -> np.ndarray:
    f = as_array(faces, name, dtype=np.float64)
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"{name}: expected shape (F, 3), got {f.shape}")
    if f.shape[0] == 0:
        raise ValueError(f"{name}: no faces (shape {f.shape})")
    if not np.isfinite(f).all() or (f != np.round(f)).any():
        raise ValueError(f"{name}: face indices must be integers")
    f = f.astype(np.int64)
    if f.min() < 0 or f.max() >= n_vertices:
        raise ValueError(
            f"{name}: face indices must lie in [0, {n_vertices}), got [{f.min()}, {f.max()}]"
        )
    return f


def as_mesh_arrays(vertices, faces, name: str) -> tuple[np.ndarray, np.ndarray]:
    """Checked ``vertices (V, 3)`` float64 and ``faces (F, 3)`` int64 of a mesh named ``name``."""
    v = as_points(vertices, f"{name} vertices")
    return v, as_faces(faces, v.shape[0], f"{name} faces")


def as_mesh(mesh, name: str) -> tuple[np.ndarray, np.ndarray]:
    """A ``(vertices, faces)`` pair or a ``trimesh.Trimesh`` -> :func:`as_mesh_arrays`."""
    if hasattr(mesh, "vertices") and hasattr(mesh, "faces"):
        return as_mesh_arrays(mesh.vertices, mesh.faces, name)
    if isinstance(mesh, Sequence) and not isinstance(mesh, str) and len(mesh) == 2:
        return as_mesh_arrays(mesh[0], mesh[1], name)
    raise ValueError(
        f"{name}: expected a (vertices, faces) pair or a trimesh.Trimesh, got {type(mesh).__name__}"
    )


def as_rng(rng) -> np.random.Generator:
    """A numpy Generator from a Generator (returned as is), an int seed, or None (seed 0)."""
    if rng is None:
        return np.random.default_rng(0)
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
        return np.random.default_rng(int(rng))
    raise ValueError(
        f"rng: expected a numpy Generator, an int seed or None, got {type(rng).__name__}"
    )


def as_count(n, name: str) -> int:
    """A positive integer (bools rejected)."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"{name}: expected a positive integer, got {n!r}")
    return int(n)


def as_positive(x, name: str) -> float:
    """A finite number > 0."""
    try:
        x = float(x)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a positive number, got {x!r}") from None
    if not np.isfinite(x) or x <= 0:
        raise ValueError(f"{name}: expected a positive number, got {x!r}")
    return x
