"""Benchmark PHRIT's hand layer against the MANO-format LBS layer at the same vertex count.

Usage: ``python scripts/bench_layer.py [--checkpoint PATH] [--resolution 128]
[--batches 1 64] [--repeats 10] [--threads N]``. Prints one line per batch size: median forward
wall time (no grad) of PHRIT (``HandModel``) and of the LBS layer (``ManoLayer``) with the
world's MANO-format model carried over to PHRIT's canonical mesh (so both produce exactly the
same vertices), and their ratio, measured in the same run. Without ``--checkpoint`` the newest
``outputs/train/**/last.ckpt`` is used, or, when there is none, a fresh network warm-started on
the template (speed does not depend on training, only on the network sizes and vertex count).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import torch
from benchtools import median_time

from phrit.formats.mano_model import ManoModelData, load_mano_model
from phrit.mano import ManoLayer
from phrit.model import HandModel, PhritNetwork, template_keypoints
from phrit.objectives import fit_refnet_to_template

WORLD = Path("data/world")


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
    return ManoModelData(v_template=vertices, f=np.asarray(faces), weights=np.asarray(weights),
                         J_regressor=j_reg, kintree_table=model.kintree_table,
                         shapedirs=model.shapedirs[source], posedirs=model.posedirs[source],
                         hands_components=model.hands_components, hands_mean=model.hands_mean,
                         J=model.J, tip_vertex_ids=nearest[model.tip_vertex_ids])  # fmt: skip


def phrit_layer(checkpoint: str | None, resolution: int, model: ManoModelData) -> tuple:
    if checkpoint is None:
        found = sorted(Path("outputs/train").glob("**/checkpoints/last.ckpt"),
                       key=lambda p: p.stat().st_mtime)  # fmt: skip
        checkpoint = str(found[-1]) if found else None
    if checkpoint is not None:
        return HandModel.from_checkpoint(checkpoint, resolution=resolution), checkpoint
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(version_base="1.3", config_dir=str(Path("conf").resolve())):
        net_cfg = compose("train").task.network
    kp = template_keypoints(model.v_template, model.J_regressor, model.tip_vertex_ids)
    net = PhritNetwork(model.v_template, model.f, model.weights, kp, num_identities=1,
                       **dict(net_cfg))  # fmt: skip
    fit_refnet_to_template(net, steps=150)
    return HandModel.from_network(net, resolution=resolution), "fresh network (template warm start)"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=None)
    parser.add_argument("--resolution", type=int, default=128)
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 64])
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--threads", type=int, default=None)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    model = load_mano_model(WORLD / "mano" / "MANO_RIGHT.pkl")
    layer, source = phrit_layer(args.checkpoint, args.resolution, model)
    mesh_model = lbs_on_mesh(
        model,
        layer.canonical_vertices.numpy(),
        layer.canonical_faces.numpy(),
        layer.skinning_weights.numpy(),
    )
    lbs = ManoLayer(mesh_model)
    print(f"PHRIT: {source}; marching cubes {args.resolution}^3 -> {layer.num_vertices} "
          f"vertices; LBS: the MANO-format model on the same {len(mesh_model.v_template)} "
          f"vertices; threads {torch.get_num_threads()}")  # fmt: skip
    g = torch.Generator().manual_seed(0)
    for b in args.batches:
        pose = 0.3 * torch.randn(b, 45, generator=g)
        orient, betas = 0.3 * torch.randn(b, 3, generator=g), 0.5 * torch.randn(b, 10, generator=g)
        with torch.no_grad():
            kp = lbs(orient, pose, betas).keypoints
            t_phrit = median_time(lambda kp=kp: layer(kp), args.repeats)
            t_lbs = median_time(lambda o=orient, p=pose, s=betas: lbs(o, p, s), args.repeats)
        print(
            f"batch {b:3d}: PHRIT {t_phrit * 1e3:8.2f} ms  LBS {t_lbs * 1e3:8.2f} ms  "
            f"ratio PHRIT/LBS {t_phrit / t_lbs:6.2f}  ({t_phrit / b * 1e3:.2f} ms per hand)"
        )


if __name__ == "__main__":
    main()
