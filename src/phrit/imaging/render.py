"""Small offscreen mesh renderer for contact sheets and TensorBoard images (matplotlib, CPU).

Orthographic, Lambert-shaded, painter's-algorithm polygons: slow for millions of faces but fine
for a handful of hands (~40k faces each). Optional per-vertex scalar colouring (error maps).
"""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import PolyCollection  # noqa: E402


def draw_mesh(
    ax,
    vertices: np.ndarray,
    faces: np.ndarray,
    view_dir=(1.0, 0.0, 0.0),
    up=(0.0, -1.0, 0.0),
    color=(0.85, 0.7, 0.6),
    vertex_values: np.ndarray | None = None,
    vmax: float | None = None,
    cmap: str = "viridis",
    title: str | None = None,
    vertex_colors: np.ndarray | None = None,
) -> None:
    """Draw a mesh (V,3)/(F,3) into a 2-D axis as seen from ``view_dir`` (orthographic),
    coloured by ``vertex_values (V,)`` through ``cmap`` (0 to ``vmax``), or by ``vertex_colors
    (V, 3)`` RGB in [0, 1] (each face the mean of its corners), or plainly in ``color``."""
    view = np.asarray(view_dir, dtype=float) / np.linalg.norm(view_dir)
    up = np.asarray(up, dtype=float)
    up = up - (up @ view) * view
    up /= np.linalg.norm(up)
    right = np.cross(up, view)
    P = np.stack([right, up, view])  # rows: screen x, screen y, depth (towards the viewer)
    v = (vertices - vertices.mean(0)) @ P.T
    tri = v[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    light = np.array([0.3, 0.5, 0.8])
    light /= np.linalg.norm(light)
    shade = 0.25 + 0.75 * np.clip(n @ light, 0, 1)
    if vertex_values is not None:
        vals = vertex_values[faces].mean(1)
        vm = vmax if vmax is not None else max(float(np.percentile(vals, 99)), 1e-12)
        base = plt.get_cmap(cmap)(np.clip(vals / vm, 0, 1))[:, :3]
    elif vertex_colors is not None:
        base = np.asarray(vertex_colors, dtype=float)[faces].mean(1)
    else:
        base = np.tile(np.asarray(color, dtype=float), (len(faces), 1))
    rgb = np.clip(base * shade[:, None], 0, 1)
    order = np.argsort(tri[:, :, 2].mean(1))  # far to near
    keep = order[n[order, 2] > 0]  # back-face culling for closed meshes
    polys = PolyCollection(tri[keep, :, :2], facecolors=rgb[keep], edgecolors=rgb[keep])
    polys.set_linewidth(0.3)
    ax.add_collection(polys)
    lim = np.abs(v[:, :2]).max() * 1.05
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    ax.axis("off")
    if title:
        ax.set_title(title, fontsize=8)


def contact_sheet(panels: list[list[dict]], path, panel_size: float = 2.2, dpi: int = 110) -> None:
    """Write a grid of meshes to a PNG; ``panels[row][col]`` holds :func:`draw_mesh` kwargs
    (a dict without ``vertices`` is drawn as its ``title`` alone)."""
    rows, cols = len(panels), max(len(r) for r in panels)
    fig, axes = plt.subplots(
        rows, cols, figsize=(panel_size * cols, panel_size * rows), squeeze=False
    )
    for r in range(rows):
        for c in range(cols):
            ax = axes[r][c]
            if c < len(panels[r]) and "vertices" in panels[r][c]:
                draw_mesh(ax, **panels[r][c])
            else:  # an empty cell, or a panel with only a title (e.g. "no surface")
                ax.axis("off")
                if c < len(panels[r]):
                    ax.set_title(panels[r][c].get("title", ""), fontsize=8)
    fig.tight_layout()
    if isinstance(path, str | os.PathLike):
        from phrit.util.atomic import atomic_path

        with atomic_path(path) as tmp:  # a temporary name with the suffix savefig reads
            fig.savefig(tmp, dpi=dpi)
    else:  # a file object
        fig.savefig(path, dpi=dpi)
    plt.close(fig)
