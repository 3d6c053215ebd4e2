"""Benchmark PHRIT's hand layer against the MANO-format LBS layer at the same vertex count.

Usage: ``python scripts/bench_layer.py (--checkpoint PATH | --fresh) [--resolutions 128 76]
[--batches 1 64] [--repeats 10] [--exact-repeats 3] [--threads N] [--device cpu|cuda]
[--markdown PATH] [--node-resolutions 56 64 72]``.

For every canonical-mesh resolution (default: 128³, and the resolution that gives about 10k
vertices) and batch size it prints, measured in the same run: the median forward wall time (no
grad, ``torch.inference_mode``) of PHRIT's default path (``HandModel``: the fused kernel where it
builds, else the node-mesh interpolation; the node path is timed too where the kernel replaced
it), of its exact path (``exact=True``, every (vertex, part) pair), and
of the LBS layer (``ManoLayer``) with the world's MANO-format model carried over to PHRIT's
canonical mesh (so both produce the same vertex count); the ratios; and the accuracy of the
default path: the largest distance (mm) of any vertex of any of the batch's hands from the exact
path.
The network is a trained checkpoint's (``--checkpoint``) or, with ``--fresh``, a fresh one
warm-started on the template (speed does not depend on training; the accuracy figure of a fresh
network means little); one of the two is required, so a report never times an unnamed model.
``--device cuda`` runs on the GPU with the queue drained around every timing; a CPU run never
touches CUDA.

A second table (``--grad-batches``, default 1 and 8) times forward + backward as fitting uses
the layer: the network frozen, the gradient of a scalar with respect to the keypoints and γ
(PHRIT, on its autograd path: the fused kernel and its backward where it builds), the node
path, the exact path, and LBS's forward + backward with respect to pose and betas; and the
relative difference of the keypoints' gradient from the exact path's.
"""

from __future__ import annotations

import argparse
import math
import warnings
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import torch
from benchtools import markdown_table, median_time, write_section

from phrit.formats.mano_model import ManoModelData, load_mano_model
from phrit.layer.model import FAST_PATH_TOLERANCE_M, HandModel, PhritNetwork, template_keypoints
from phrit.mano import ManoLayer
from phrit.training.objectives import fit_refnet_to_template

WORLD = Path("data/world")
#: vertex count of the second mesh (the issue's "~10k vertices")
SMALL_MESH_VERTICES = 10_000


def lbs_on_mesh(model: ManoModelData, vertices, faces, weights) -> ManoModelData:
    """The LBS model carried over to another mesh of the same hand (PHRIT's canonical mesh):
    skinning weights given, blend shapes and the joint regressor from the nearest template
    vertex. Only for timing: it has exactly the other mesh's vertex count."""
    from scipy.spatial import cKDTree

    vertices = np.asarray(vertices, dtype=np.float64)
    _, nearest = cKDTree(vertices).query(model.v_template)  # template vertex -> mesh vertex
    _, source = cKDTree(model.v_template).query(vertices)  # mesh vertex -> template vertex
    reg = model.J_regressor.tocoo()
    j_reg = sp.csc_matrix((reg.data, (reg.row, nearest[reg.col])), shape=(16, len(vertices)))
    return ManoModelData(
        v_template=vertices,
        f=np.asarray(faces),
        weights=np.asarray(weights),
        J_regressor=j_reg,
        kintree_table=model.kintree_table,
        shapedirs=model.shapedirs[source],
        posedirs=model.posedirs[source],
        hands_components=model.hands_components,
        hands_mean=model.hands_mean,
        J=model.J,
        tip_vertex_ids=nearest[model.tip_vertex_ids],
    )


def phrit_network(checkpoint: str | None, model: ManoModelData) -> tuple:
    """``(PhritNetwork or checkpoint path, description)``: the checkpoint's, or with None a
    fresh network warm-started on the template."""
    if checkpoint is not None:
        if not Path(checkpoint).is_file():
            raise SystemExit(f"bench_layer: error: --checkpoint {checkpoint}: no such file")
        return checkpoint, checkpoint
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(version_base="1.3", config_dir=str(Path("conf").resolve())):
        net_cfg = compose("train").task.network
    kp = template_keypoints(model.v_template, model.J_regressor, model.tip_vertex_ids)
    net = PhritNetwork(
        model.v_template, model.f, model.weights, kp, num_identities=1, **dict(net_cfg)
    )
    fit_refnet_to_template(net, steps=150)
    return net, "fresh network (template warm start; accuracy not meaningful)"


def build_layer(source, resolution: int, device: str, **kwargs) -> HandModel:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # torch's "sparse CSR is beta" notice
        if isinstance(source, str):
            layer = HandModel.from_checkpoint(
                source, resolution=resolution, map_location=device, **kwargs
            )
        else:
            layer = HandModel.from_network(source.to(device), resolution=resolution, **kwargs)
    return layer


def node_resolution_sweep(source, resolution, node_resolutions, kp, device, repeats) -> str:
    """The node path's accuracy and time against its node mesh's resolution (Markdown)."""
    rows = []
    for nr in node_resolutions:
        layer = build_layer(source, resolution, device, node_resolution=nr, fused=False)
        if not layer.has_fast_path:
            rows.append([f"{nr}³", "–", "no node path (not coarser)", "–"])
            continue
        with torch.inference_mode():
            err = float((layer(kp).vertices - layer(kp, exact=True).vertices).norm(dim=-1).max())
            t = median_time(lambda m=layer, k=kp: m(k), repeats, device)
        ok = "yes" if err <= FAST_PATH_TOLERANCE_M else "NO"
        print(f"  node mesh {nr}^3: {layer.num_nodes} pairs, {t * 1e3:.1f} ms, {err * 1e3:.4f} mm")
        rows.append([f"{nr}³", layer.num_nodes, f"{t * 1e3:.1f}", f"{err * 1e3:.4f} ({ok})"])
    head = ["node mesh", "(node, part) pairs", "node path (ms)", "max |node − exact| (mm)"]
    return (
        f"\n\nNode path against its node mesh's resolution ({resolution}³ mesh, batch "
        f"{kp.shape[0]}, `--node-resolutions`):\n\n" + markdown_table(head, rows)
    )


def grad_rows(layer, lbs, res, batches, repeats, exact_repeats, device, g) -> list[list]:
    """Forward + backward timings of the frozen layer (module docstring), one row a batch."""
    for p in layer.network.parameters():
        p.requires_grad_(False)
    rows = []
    for b in batches:
        pose = 0.3 * torch.randn(b, 45, generator=g).to(device)
        orient = 0.3 * torch.randn(b, 3, generator=g).to(device)
        betas = 0.5 * torch.randn(b, 10, generator=g).to(device)
        with torch.no_grad():
            kp0 = lbs(orient, pose, betas).keypoints
        gamma0 = layer.network.mean_code().detach()[None].expand(b, -1).clone()

        def phrit_step(exact=False, kp0=kp0, gamma0=gamma0):
            kp, gamma = kp0.clone().requires_grad_(True), gamma0.clone().requires_grad_(True)
            layer(kp, gamma, exact=exact, sanity_checks=False).vertices.square().sum().backward()
            return kp.grad

        def lbs_step(o=orient, p=pose, s=betas):
            p, s = p.clone().requires_grad_(True), s.clone().requires_grad_(True)
            lbs(o, p, s).vertices.square().sum().backward()

        path = layer.autograd_path
        grad_fast, grad_exact = phrit_step(), phrit_step(exact=True)
        rel = float((grad_fast - grad_exact).norm() / grad_exact.norm())
        t_fast = median_time(phrit_step, repeats, device)
        t_exact = median_time(lambda: phrit_step(exact=True), exact_repeats, device)
        t_lbs = median_time(lbs_step, repeats, device)
        t_node = None
        if path == "fused" and layer.has_fast_path:
            layer.fused = False
            t_node = median_time(phrit_step, repeats, device)
            layer.fused = True
        print(
            f"  batch {b:3d}, forward + backward: PHRIT {path} {t_fast * 1e3:8.2f} ms  exact "
            f"{t_exact * 1e3:8.2f} ms  LBS {t_lbs * 1e3:8.2f} ms  {path}/LBS "
            f"{t_fast / t_lbs:6.2f}  keypoint gradient vs exact {rel:.1e}"
        )
        rows.append(
            [
                f"{res}³",
                layer.num_vertices,
                b,
                path,
                f"{t_fast * 1e3:.1f}",
                "–" if t_node is None else f"{t_node * 1e3:.1f}",
                f"{t_exact * 1e3:.1f}",
                f"{t_lbs * 1e3:.1f}",
                f"{t_fast / t_lbs:.2f}",
                f"{t_exact / t_lbs:.2f}",
                f"{rel:.1e}",
            ]
        )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    which = parser.add_mutually_exclusive_group(required=True)
    which.add_argument("--checkpoint", default=None, help="a trained PHRIT checkpoint")
    which.add_argument(
        "--fresh", action="store_true", help="a fresh network warm-started on the template"
    )
    parser.add_argument(
        "--resolutions",
        type=int,
        nargs="+",
        default=None,
        help="mesh resolutions (default: 128 and ~10k vertices)",
    )
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 64])
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument(
        "--exact-repeats", type=int, default=3, help="repeats of the (slow) exact path"
    )
    parser.add_argument(
        "--grad-batches", type=int, nargs="*", default=[1, 8], help="forward + backward table"
    )
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--device", default="cpu", help="cpu or cuda[:i]")
    parser.add_argument("--markdown", default=None, help="write the table as a report section")
    parser.add_argument(
        "--node-resolutions",
        type=int,
        nargs="*",
        default=[],
        help="also sweep the node path's node mesh (first mesh, largest batch), e.g. 56 64 72",
    )
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    device = args.device
    if torch.device(device).type == "cuda" and not torch.cuda.is_available():
        raise SystemExit(f"--device {device}: this torch build has no usable CUDA device")
    model = load_mano_model(WORLD / "mano" / "MANO_RIGHT.pkl")
    source, label = phrit_network(args.checkpoint, model)
    resolutions = args.resolutions
    first = build_layer(source, resolutions[0] if resolutions else 128, device)
    if resolutions is None:  # 128³, and the resolution whose mesh has ~10k vertices
        small = round(128 * math.sqrt(SMALL_MESH_VERTICES / first.num_vertices))
        resolutions = [128, small]
    print(
        f"PHRIT: {label}; device {device}, threads {torch.get_num_threads()}; LBS: the "
        "MANO-format model carried over to the same vertices"
    )
    rows, grad_table = [], []
    g = torch.Generator().manual_seed(0)
    for i, res in enumerate(resolutions):
        layer = first if i == 0 else build_layer(source, res, device)
        mesh_model = lbs_on_mesh(
            model,
            layer.canonical_vertices.cpu().numpy(),
            layer.canonical_faces.cpu().numpy(),
            layer.skinning_weights.cpu().numpy(),
        )
        lbs = ManoLayer(mesh_model).to(device)
        print(
            f"marching cubes {res}^3 -> {layer.num_vertices} vertices; fast path: "
            f"{layer.num_nodes} (node, part) pairs ({layer.num_exact_nodes} vertices exact) vs "
            f"{int((layer.slot_weight > 0).sum())} exact pairs"
        )
        for b in args.batches:
            pose = 0.3 * torch.randn(b, 45, generator=g)
            orient = 0.3 * torch.randn(b, 3, generator=g)
            betas = 0.5 * torch.randn(b, 10, generator=g)
            orient, pose, betas = orient.to(device), pose.to(device), betas.to(device)
            path = layer.inference_path
            with torch.inference_mode():
                kp = lbs(orient, pose, betas).keypoints
                if i == 0:
                    sweep_kp = kp  # the first mesh's largest batch, for --node-resolutions
                exact = layer(kp, exact=True).vertices
                err_mm = float((layer(kp).vertices - exact).norm(dim=-1).max()) * 1e3
                t_fast = median_time(lambda m=layer, k=kp: m(k), args.repeats, device)
                t_exact = median_time(
                    lambda m=layer, k=kp: m(k, exact=True), args.exact_repeats, device
                )
                t_lbs = median_time(
                    lambda m=lbs, o=orient, p=pose, s=betas: m(o, p, s), args.repeats, device
                )
                t_node = node_err = None
                if path == "fused" and layer.has_fast_path:  # the node path, for comparison
                    layer.fused = False
                    node_err = float((layer(kp).vertices - exact).norm(dim=-1).max()) * 1e3
                    t_node = median_time(lambda m=layer, k=kp: m(k), args.repeats, device)
                    layer.fused = True
            ok = "yes" if err_mm <= FAST_PATH_TOLERANCE_M * 1e3 else "NO"
            node_txt = (
                f"  node {t_node * 1e3:8.2f} ms ({t_node / t_lbs:.2f}x, {node_err:.4f} mm)"
                if t_node is not None
                else ""
            )
            print(
                f"  batch {b:3d}: PHRIT {path} {t_fast * 1e3:8.2f} ms  exact {t_exact * 1e3:8.2f}"
                f" ms  LBS {t_lbs * 1e3:8.2f} ms  {path}/LBS {t_fast / t_lbs:6.2f}  exact/LBS "
                f"{t_exact / t_lbs:6.2f}  ({t_fast / b * 1e3:.2f} ms per hand)  max |{path} - "
                f"exact| {err_mm:.5f} mm{node_txt}"
            )
            rows.append(
                [
                    f"{res}³",
                    layer.num_vertices,
                    b,
                    path,
                    f"{t_fast * 1e3:.1f}",
                    f"{t_exact * 1e3:.1f}",
                    f"{t_lbs * 1e3:.1f}",
                    f"{t_fast / t_lbs:.2f}",
                    f"{t_exact / t_lbs:.2f}",
                    f"{t_fast / b * 1e3:.2f}",
                    f"{err_mm:.5f} ({ok})",
                    "–"
                    if t_node is None
                    else f"{t_node * 1e3:.1f} ({t_node / t_lbs:.2f}×, {node_err:.4f} mm)",
                ]
            )
        if args.grad_batches:
            flags = [p.requires_grad for p in layer.network.parameters()]
            grad_table += grad_rows(
                layer, lbs, res, args.grad_batches, args.repeats, args.exact_repeats, device, g
            )
            for p, flag in zip(layer.network.parameters(), flags, strict=True):
                p.requires_grad_(flag)
    from phrit.nets import fused

    kernel = "built" if fused.available() else f"not used ({fused.unavailable_reason()})"
    body = (
        f"PHRIT: {label}. Device {device}, {torch.get_num_threads()} threads, median of "
        f"{args.repeats} forward passes ({args.exact_repeats} of the exact path) after a "
        "warm-up, no grad. LBS: the MANO-format model "
        "carried over to PHRIT's canonical mesh (same vertex count). Path: what the layer "
        "runs by default (`fused`: the compiled kernel of `phrit.nets.fused`, every (vertex, "
        "part) pair; `node`: the node-mesh interpolation; `exact`: the torch per-pair path); "
        f"fused kernel: {kernel}. Accuracy: the largest distance of any vertex of the "
        "batch's hands between the default and the exact path "
        f"(target ≤ {FAST_PATH_TOLERANCE_M * 1e3:.2f} mm). Node path: its time, ratio to LBS "
        "and accuracy, where the fused kernel replaced it as the default.\n\n"
        + markdown_table(
            [
                "mesh",
                "vertices",
                "batch",
                "path",
                "PHRIT (ms)",
                "PHRIT exact (ms)",
                "LBS (ms)",
                "PHRIT / LBS",
                "exact / LBS",
                "PHRIT ms per hand",
                "max |PHRIT − exact| (mm)",
                "node path (ms)",
            ],
            rows,
        )
    )
    if grad_table:
        body += (
            "\n\nForward + backward, as fitting uses the layer (network frozen): the gradient "
            "of the vertices' sum of squares with respect to the keypoints and γ (PHRIT, on its "
            "autograd path), or pose and betas (LBS); median of "
            f"{args.repeats} ({args.exact_repeats} for the exact path). Keypoint gradient: "
            "‖g − g_exact‖ / ‖g_exact‖.\n\n"
            + markdown_table(
                [
                    "mesh",
                    "vertices",
                    "batch",
                    "path",
                    "PHRIT (ms)",
                    "node path (ms)",
                    "PHRIT exact (ms)",
                    "LBS (ms)",
                    "PHRIT / LBS",
                    "exact / LBS",
                    "keypoint gradient vs exact",
                ],
                grad_table,
            )
        )
    if args.node_resolutions:
        body += node_resolution_sweep(
            source, resolutions[0], args.node_resolutions, sweep_kp, device, args.repeats
        )
    write_section(args.markdown, "PHRIT layer vs LBS layer", body)


if __name__ == "__main__":
    main()
