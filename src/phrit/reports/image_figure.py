"""Figures of the image heads: image | prediction overlay | 3D mesh (matplotlib, CPU).

Used by the TensorBoard callback (:class:`phrit.training.callbacks.ImageValidation`), the benchmark
figures (:mod:`phrit.benchmarks.images`) and ``phrit-image``. Shape letters: ``S`` crop side, ``V``
vertices, ``F`` faces.
"""

from __future__ import annotations

import io

import numpy as np

from phrit.conventions import KEYPOINT_PARENTS
from phrit.imaging.render import draw_mesh, plt

__all__ = ["comparison_png", "denormalise", "draw_overlay", "figure_png", "project", "sample_row"]

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406])
IMAGENET_STD = np.array([0.229, 0.224, 0.225])


def denormalise(image) -> np.ndarray:
    """A normalised ``(3, S, S)`` crop (tensor or array) -> ``(S, S, 3)`` RGB in [0, 1]."""
    x = np.asarray(image.detach().cpu() if hasattr(image, "detach") else image, np.float64)
    return np.clip(x.transpose(1, 2, 0) * IMAGENET_STD + IMAGENET_MEAN, 0.0, 1.0)


def project(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    """``points (N, 3)`` camera frame -> ``(N, 2)`` pixels (centres at integers)."""
    p = np.asarray(points, np.float64) @ np.asarray(K, np.float64).T
    return p[:, :2] / np.maximum(p[:, 2:], 1e-9)


def _skeleton(ax, uv: np.ndarray, color: str) -> None:
    for j in range(1, len(uv)):
        a, b = uv[KEYPOINT_PARENTS[j]], uv[j]
        ax.plot([a[0], b[0]], [a[1], b[1]], color=color, linewidth=1.0)
    ax.scatter(uv[:, 0], uv[:, 1], s=4, c=color, zorder=3)


def draw_overlay(ax, rgb, K, vertices=None, faces=None, keypoints=None, gt_keypoints=None):
    """The crop ``rgb (S, S, 3)`` with the mesh ``vertices (V, 3)`` / ``faces (F, 3)``
    projected by ``K`` (translucent, far to near), the predicted skeleton (red) and the true
    one (green)."""
    from matplotlib.collections import PolyCollection

    ax.imshow(rgb)
    size = rgb.shape[0]
    if vertices is not None and faces is not None:
        uv = project(vertices, K)
        tri = uv[faces]
        order = np.argsort(-np.asarray(vertices)[faces][:, :, 2].mean(1))
        ax.add_collection(
            PolyCollection(tri[order], facecolors=(0.3, 0.6, 1.0, 0.25), edgecolors="none")
        )
    if gt_keypoints is not None:
        _skeleton(ax, project(gt_keypoints, K), "lime")
    if keypoints is not None:
        _skeleton(ax, project(keypoints, K), "red")
    ax.set_xlim(-0.5, size - 0.5)
    ax.set_ylim(size - 0.5, -0.5)
    ax.axis("off")


def sample_row(axes, image, K, vertices, faces, keypoints, gt_keypoints=None, title=""):
    """Three axes: the crop, the overlay, the mesh seen from the camera."""
    rgb = denormalise(image)
    axes[0].imshow(rgb)
    axes[0].axis("off")
    axes[0].set_title(title, fontsize=7)
    draw_overlay(axes[1], rgb, K, vertices, faces, keypoints, gt_keypoints)
    draw_mesh(axes[2], np.asarray(vertices), np.asarray(faces), view_dir=(0.0, 0.0, -1.0))


def figure_png(rows: list[dict], dpi: int = 100) -> bytes:
    """A PNG of one :func:`sample_row` per entry of ``rows`` (its keyword arguments)."""
    fig, axes = plt.subplots(len(rows), 3, figsize=(6.6, 2.2 * len(rows)), squeeze=False)
    for ax_row, row in zip(axes, rows, strict=True):
        sample_row(ax_row, **row)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    return buf.getvalue()


def comparison_png(rows: list[dict], dpi: int = 100) -> bytes:
    """One row per sample: the crop, then per head its overlay (with the true skeleton in
    green) and its mesh. ``rows[i]``: ``image``, ``K``, ``gt_keypoints``, ``heads`` = a list of
    ``{label, vertices, faces, keypoints}``."""
    cols = 1 + 2 * max(len(r["heads"]) for r in rows)
    fig, axes = plt.subplots(len(rows), cols, figsize=(2.0 * cols, 2.1 * len(rows)), squeeze=False)
    for ax_row, row in zip(axes, rows, strict=True):
        rgb = denormalise(row["image"])
        ax_row[0].imshow(rgb)
        ax_row[0].axis("off")
        ax_row[0].set_title("image", fontsize=7)
        for k, h in enumerate(row["heads"]):
            ov, me = ax_row[1 + 2 * k], ax_row[2 + 2 * k]
            draw_overlay(
                ov, rgb, row["K"], h["vertices"], h["faces"], h["keypoints"], row["gt_keypoints"]
            )
            ov.set_title(h["label"], fontsize=7)
            draw_mesh(
                me, np.asarray(h["vertices"]), np.asarray(h["faces"]), view_dir=(0.0, 0.0, -1.0)
            )
        for ax in ax_row[1 + 2 * len(row["heads"]) :]:
            ax.axis("off")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    return buf.getvalue()
