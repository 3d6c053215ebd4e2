"""How faithful RefNet's canonical surface is to the template it should reproduce.

The canonical surface (RefNet's zero level set) is trained only through the deformation field,
so it can drift from the template's rest shape (the MANO-format model's ``v_template``, the mean
shape at zero pose) without any scan term noticing at first: a surface that shrinks by a
millimetre everywhere is absorbed by the DeformNets until they run out of capacity. This module
measures that drift, without Lightning, for the training task's TensorBoard scalars and its test
report (``canonical_surface.md``).

:class:`CanonicalSurfaceProbe` fixes, once per template:

* ``S`` area-uniform samples of the template surface, each with its part (argmax of the
  barycentric skinning weights);
* ``U`` uniform points of the canonical box with their inside-the-template flag (winding
  number) and part (that of the nearest template vertex).

:meth:`CanonicalSurfaceProbe.measure` then evaluates RefNet ``f`` at those points:

* **signed offset** = mean ``f`` over the template surface samples, mm. ``f > 0`` there means
  the template point lies outside the learnt surface: **positive = the canonical surface lies
  inside the template** (it has shrunk), negative = outside.
* **mean |offset|** = mean ``|f|`` over the same samples, mm (the two-sided fit error; the
  offset can be zero while this is not).
* **volume ratio** = (box points with ``f < 0``) / (box points inside the template): 1 when the
  volumes agree, < 1 when the learnt surface is smaller.
* the same three per part (the box points are split by their nearest template vertex's part).

Both are first-order accurate for a near-SDF ``f`` (``‖∇f‖ ≈ 1``, which E_IGR enforces); the
volume ratio's Monte-Carlo error is ~``1/√(inside count)`` (0.4 % with the default 200k box
points, ~60k of them inside).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree

from phrit.geometry import contains, sample_surface
from phrit.reports.markdown import markdown_table

__all__ = ["CanonicalSurfaceProbe", "SurfaceDiagnostic", "diagnostic_table"]


@dataclass
class SurfaceDiagnostic:
    """Canonical surface vs template. Scalars over the whole surface; ``per_part_*`` (16,)."""

    signed_offset_mm: float
    mean_abs_offset_mm: float
    volume_ratio: float
    per_part_signed_offset_mm: np.ndarray
    per_part_mean_abs_offset_mm: np.ndarray
    per_part_volume_ratio: np.ndarray

    def scalars(self, prefix: str = "canonical") -> dict[str, float]:
        """Flat ``{name: value}`` for loggers: the three totals and ``.../part_<k>`` entries."""
        out = {
            f"{prefix}/signed_offset_mm": self.signed_offset_mm,
            f"{prefix}/mean_abs_offset_mm": self.mean_abs_offset_mm,
            f"{prefix}/volume_ratio": self.volume_ratio,
        }
        for k in range(len(self.per_part_signed_offset_mm)):
            out[f"{prefix}/part_{k:02d}/signed_offset_mm"] = float(
                self.per_part_signed_offset_mm[k]
            )
            out[f"{prefix}/part_{k:02d}/volume_ratio"] = float(self.per_part_volume_ratio[k])
        return out

    def to_dict(self) -> dict:
        return {
            "signed_offset_mm": self.signed_offset_mm,
            "mean_abs_offset_mm": self.mean_abs_offset_mm,
            "volume_ratio": self.volume_ratio,
            "per_part": {
                "signed_offset_mm": self.per_part_signed_offset_mm.tolist(),
                "mean_abs_offset_mm": self.per_part_mean_abs_offset_mm.tolist(),
                "volume_ratio": self.per_part_volume_ratio.tolist(),
            },
        }


class CanonicalSurfaceProbe:
    """Fixed template samples for :meth:`measure` (see the module docstring).

    Args:
        template_vertices: (T, 3) metres. template_faces: (F, 3), closed, outward.
        template_weights: (T, P) skinning weights (part = argmax).
        bounds: (2, 3) the canonical box (min, max corners).
        num_surface: ``S`` template surface samples.
        num_box: ``U`` uniform box points.
        seed: of both sample sets.
    """

    def __init__(
        self,
        template_vertices,
        template_faces,
        template_weights,
        bounds,
        num_surface: int = 50_000,
        num_box: int = 200_000,
        seed: int = 0,
    ) -> None:
        v = np.asarray(template_vertices, dtype=np.float64)
        f = np.asarray(template_faces, dtype=np.int64)
        w = np.asarray(template_weights, dtype=np.float64)
        lo, hi = np.asarray(bounds, dtype=np.float64)
        if w.shape != (v.shape[0], w.shape[1]) or w.ndim != 2:
            raise ValueError(f"template_weights: expected ({v.shape[0]}, P), got {w.shape}")
        rng = np.random.default_rng(seed)
        pts, _ = sample_surface(v, f, num_surface, rng=rng)
        tree = cKDTree(v)
        self.num_parts = w.shape[1]
        self.surface_points = torch.as_tensor(pts, dtype=torch.float32)
        self.surface_parts = w[tree.query(pts)[1]].argmax(1)
        box = rng.uniform(lo, hi, size=(num_box, 3))
        self.box_points = torch.as_tensor(box, dtype=torch.float32)
        self.box_parts = w[tree.query(box)[1]].argmax(1)
        self.box_inside_template = contains(v, f, box)

    @classmethod
    def for_network(cls, network, **kwargs) -> CanonicalSurfaceProbe:
        """The probe of a :class:`phrit.layer.model.PhritNetwork`'s template and canonical box."""
        return cls(
            network.template_vertices.detach().cpu().numpy(),
            network.template_faces.detach().cpu().numpy(),
            network.template_weights.detach().cpu().numpy(),
            network.canonical_bounds.detach().cpu().numpy(),
            **kwargs,
        )

    @torch.no_grad()
    def measure(self, sdf_fn, chunk: int = 65_536) -> SurfaceDiagnostic:
        """Evaluate ``sdf_fn`` (torch points (N, 3) -> SDF (N,), metres; e.g. RefNet)."""
        f_surf = _evaluate(sdf_fn, self.surface_points, chunk) * 1e3
        inside = _evaluate(sdf_fn, self.box_points, chunk) < 0.0
        tmpl = self.box_inside_template
        p = self.num_parts
        sp, bp = self.surface_parts, self.box_parts
        cnt = np.bincount(sp, minlength=p).astype(np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            off = np.bincount(sp, weights=f_surf, minlength=p) / cnt
            mabs = np.bincount(sp, weights=np.abs(f_surf), minlength=p) / cnt
            vol = np.bincount(bp[inside], minlength=p) / np.bincount(bp[tmpl], minlength=p)
        return SurfaceDiagnostic(
            signed_offset_mm=float(f_surf.mean()),
            mean_abs_offset_mm=float(np.abs(f_surf).mean()),
            volume_ratio=float(inside.sum() / max(int(tmpl.sum()), 1)),
            per_part_signed_offset_mm=off,
            per_part_mean_abs_offset_mm=mabs,
            per_part_volume_ratio=vol.astype(np.float64),
        )


def _evaluate(sdf_fn, pts: torch.Tensor, chunk: int) -> np.ndarray:
    out = []
    for s in range(0, len(pts), chunk):
        out.append(torch.as_tensor(sdf_fn(pts[s : s + chunk])).detach().double().reshape(-1))
    vals = torch.cat(out).cpu().numpy()
    if not np.isfinite(vals).all():
        raise ValueError("sdf_fn: non-finite SDF values at the diagnostic's sample points")
    return vals


def diagnostic_table(diag: SurfaceDiagnostic, part_names=None) -> str:
    """Markdown: the totals, then one row per part."""
    from phrit.conventions import PART_NAMES

    names = part_names or PART_NAMES
    head = [
        "part",
        "signed offset (mm, + = inside the template)",
        "mean abs offset (mm)",
        "volume ratio",
    ]
    rows = [
        [
            "all",
            f"{diag.signed_offset_mm:+.3f}",
            f"{diag.mean_abs_offset_mm:.3f}",
            f"{diag.volume_ratio:.3f}",
        ]
    ]
    for k in range(len(diag.per_part_signed_offset_mm)):
        rows.append(
            [
                str(names[k] if k < len(names) else k),
                f"{diag.per_part_signed_offset_mm[k]:+.3f}",
                f"{diag.per_part_mean_abs_offset_mm[k]:.3f}",
                f"{diag.per_part_volume_ratio[k]:.3f}",
            ]
        )
    return markdown_table(head, rows)
