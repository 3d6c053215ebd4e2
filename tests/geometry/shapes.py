"""Shapes with analytic answers shared by the geometry and metrics tests (not a test module)."""

from __future__ import annotations

import numpy as np
import trimesh


def sphere(radius: float = 1.0, subdivisions: int = 3) -> tuple[np.ndarray, np.ndarray]:
    s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(s.vertices), np.asarray(s.faces)


def box(extents=(1.0, 1.0, 1.0), shift=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    b = trimesh.creation.box(extents=extents)
    return np.asarray(b.vertices) + np.asarray(shift), np.asarray(b.faces)


def grid(spacing: float = 0.05, n: int = 4) -> np.ndarray:
    """(n^3, 3) points on a cubic lattice: nearest neighbours are `spacing` apart."""
    ax = np.arange(n) * spacing
    return np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), axis=-1).reshape(-1, 3)


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def directions(n: int, rng: np.random.Generator) -> np.ndarray:
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)
