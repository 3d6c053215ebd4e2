"""Where PHRIT's reconstruction of its own training scans loses accuracy (issue: capacity).

For a trained checkpoint and the training scans it was trained on, each scan reconstructed
from its registration's keypoints and its own trained γ, this measures (mm, against the scan)
one stage of the model at a time:

* ``implicit``: ``|f(C_p g_p⁻¹(D_p⁻¹ x))|`` at scan surface points ``x`` (part ``p`` of the
  nearest registration vertex, the training rule): how well the InvDeformNets + RefNet fit;
* ``posed_sdf``: the zero level set of that posed-space SDF itself (marching cubes on a grid
  over the scan, each grid point through the part of its nearest registration vertex), V2S
  both ways: the implicit representation's own surface, no forward DeformNet involved;
* ``cycle``: ``|g_p⁻¹(g_p(C_p⁻¹ v)) - C_p⁻¹ v|`` at the canonical mesh's vertices for their
  largest-weight part (how far the forward DeformNets are from inverting the inverse ones);
* ``layer``: the inference layer's mesh (forward DeformNets blended by skinning weights,
  exact path), V2S both ways: what the test reports;
* ``layer_argmax``: the same with each vertex deformed by its largest-weight part only (no
  blend): separates the blend's error from the forward maps';
* ``floor`` (when the world's truth for the scan is given): the true surface against the scan.

Usage::

    python scripts/capacity_probe.py --ckpt RUN/checkpoints/last.ckpt --world data/world \
        [--names 01_01r ...] [--resolution 128] [--out probe.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from phrit.benchmarks.metrics import pointcloud_metrics
from phrit.conventions import MM_PER_M
from phrit.data.scans import ScanDataset
from phrit.formats.ply import read_ply
from phrit.geometry import closest_points_on_mesh
from phrit.layer.mesh import _mesh_from_grid
from phrit.layer.model import HandModel
from phrit.layer.skeleton import invert_frames, transform_points


def posed_sdf(network, points, registration, part_of_vertex, frames, cond, chunk=65536):
    """(N,) the posed-space SDF ``f(C_p g_p⁻¹(D_p⁻¹ x))`` at ``points (N, 3)``, part ``p`` of
    the nearest registration vertex; ``frames (16, 4, 4)``, ``cond (16, C)`` of one hand."""
    tree = cKDTree(registration)
    out = np.empty(len(points))
    inv = invert_frames(frames)
    for s in range(0, len(points), chunk):
        p = points[s : s + chunk]
        part = part_of_vertex[tree.query(p)[1]]
        x = torch.as_tensor(p, dtype=torch.float32)
        parts = torch.as_tensor(part)
        local = transform_points(inv[parts], x[:, None, :])[:, 0]  # (n, 3)
        y = torch.empty_like(local)
        for k in parts.unique().tolist():  # part-batched: one DeformNet call per part
            sel = parts == k
            lk = local[sel][None, None]  # (1, 1, n_k, 3)
            yk = network.inv_deform(lk, cond[None, k : k + 1], parts=torch.tensor([k]))
            y[sel] = yk[0, 0]
        xc = transform_points(network.canonical_frames[parts], y[:, None, :])[:, 0]
        out[s : s + chunk] = network.refnet(xc).double().numpy()
    return out


def posed_mesh(network, scan_v, registration, part_of_vertex, frames, cond, resolution):
    """Marching cubes of :func:`posed_sdf` over the scan's box (padded 10 %)."""
    lo, hi = scan_v.min(0), scan_v.max(0)
    pad = 0.1 * (hi - lo)
    lo, hi = lo - pad, hi + pad
    spacing = (hi - lo) / (resolution - 1)
    axes = [lo[i] + spacing[i] * np.arange(resolution) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    values = posed_sdf(network, grid, registration, part_of_vertex, frames, cond)
    return _mesh_from_grid(values.reshape((resolution,) * 3), lo, hi, spacing, 0.0)


def run_selection(ckpt: Path) -> dict | None:
    """The training-scan selection (``data.train_scans``) of the run that wrote ``ckpt``, from
    the run folder's ``config.yaml`` (``<run>/checkpoints/<name>.ckpt``), or None."""
    import yaml

    config = ckpt.resolve().parent.parent / "config.yaml"
    if not config.is_file():
        return None
    selection = (yaml.safe_load(config.read_text()).get("data") or {}).get("train_scans")
    return dict(selection) if selection else None


def probe(ckpt: Path, world: Path, names: list[str] | None, resolution: int) -> dict:
    layer = HandModel.from_checkpoint(ckpt, resolution=resolution, cache=False, fused=False)
    network = layer.network
    for p in network.parameters():
        p.requires_grad_(False)
    data = ScanDataset(
        world / "scans",
        "train",
        world / "mano" / "MANO_RIGHT.pkl",
        num_surface=20000,
        num_off_surface=0,
        deterministic=True,
        seed=7,
        selection={"names": names} if names else run_selection(ckpt),
    )
    if data.model.v_template.shape[0] != network.template_vertices.shape[0]:
        raise SystemExit(f"{ckpt}: trained on another MANO-format model than {world}")
    argmax = HandModel(
        network,
        layer.canonical_vertices.numpy(),
        layer.canonical_faces.numpy(),
        max_parts=1,
        node_resolution=None,
        fused=False,
    )
    part_of_vertex = np.asarray(data.model.weights).argmax(1)
    # cycle at the canonical mesh, largest-weight part
    top = layer.skinning_weights.argmax(1)
    inv_c = invert_frames(network.canonical_frames)
    rows = []
    for i, rec in enumerate(data.records):
        sample = data[i]
        kp = sample["keypoints"][None]
        gamma = network.shape_codes(sample["identity"][None])
        feats = network.skeleton(kp)
        cond = network.conditioning(feats, gamma)[0]  # (16, C)
        frames = feats.part_frames[0]
        scan_v, scan_f = sample["scan_vertices"], sample["scan_faces"]
        reg = sample["registration"].numpy().astype(np.float64)
        row = {"scan": rec.name}
        with torch.no_grad():
            pts = sample["surface_points"].numpy().astype(np.float64)
            row["implicit_mm"] = float(
                np.abs(posed_sdf(network, pts, reg, part_of_vertex, frames, cond)).mean() * MM_PER_M
            )
            v, f = posed_mesh(network, scan_v, reg, part_of_vertex, frames, cond, resolution)
            m = pointcloud_metrics(v, f, scan_v, scan_f)
            row["posed_sdf"] = {k: m[k] for k in ("v2s_recon_to_scan_mm", "v2s_scan_to_recon_mm")}
            for key, model in (("layer", layer), ("layer_argmax", argmax)):
                out = model(kp, gamma, exact=True).vertices[0].double().numpy()
                m = pointcloud_metrics(out, model.faces().numpy(), scan_v, scan_f)
                row[key] = {k: m[k] for k in ("v2s_recon_to_scan_mm", "v2s_scan_to_recon_mm")}
            local = transform_points(inv_c[top], layer.canonical_vertices[:, None, :])[:, 0]
            err = torch.empty(len(local))
            for k in top.unique().tolist():
                sel = top == k
                xk = local[sel][None, None]
                c = cond[None, k : k + 1]
                pk = torch.tensor([k])
                back = network.inv_deform(network.deform(xk, c, parts=pk), c, parts=pk)
                err[sel] = (back - xk)[0, 0].norm(dim=-1)
            row["cycle_mm"] = float(err.mean() * MM_PER_M)
            row["cycle_p95_mm"] = float(err.quantile(0.95) * MM_PER_M)
        truth = world / "truth" / "train" / f"{rec.name}.ply"
        if truth.is_file():
            t = read_ply(truth)
            tv, tf = t.vertices, t.faces
            d_r = closest_points_on_mesh(tv, scan_v, scan_f)[0].mean() * MM_PER_M
            d_s = closest_points_on_mesh(scan_v, tv, tf)[0].mean() * MM_PER_M
            row["floor"] = {"v2s_recon_to_scan_mm": float(d_r), "v2s_scan_to_recon_mm": float(d_s)}
        rows.append(row)
        print(json.dumps(row), flush=True)
    return {"checkpoint": str(ckpt), "resolution": resolution, "scans": rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ckpt", type=Path, required=True)
    ap.add_argument("--world", type=Path, default=Path("data/world"))
    ap.add_argument("--names", nargs="*", default=None)
    ap.add_argument("--resolution", type=int, default=128)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    torch.set_grad_enabled(False)
    result = probe(args.ckpt, args.world, args.names, args.resolution)
    if args.out:
        from phrit.util.atomic import write_text

        write_text(args.out, json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
