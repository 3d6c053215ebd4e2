"""How far the layer's skinning-weight blend stretches its mesh: per test hand of the open
world, the output mesh's longest edges and its V2S against the true hand, for one or more
checkpoints side by side (docs/capacity.md, "The blend at the thumb's web").

Each of the world's 8 test hands is meshed from its true keypoints with the mean γ (no fit), at
``--resolution``. A blend region whose parts' deformations disagree stretches the canonical
mesh's faces between them: in strongly abducted thumbs the web between thumb and index finger
becomes a thin membrane of long edges. Columns: the longest edge and the 99.9th percentile of
the edge lengths (mm), and V2S recon→true / true→recon (mm,
:func:`phrit.benchmarks.metrics.truth_metrics`).

    OMP_NUM_THREADS=1 python scripts/blend_stretch.py --world data/world \\
        --checkpoint NAME=RUN/checkpoints/last.ckpt [NAME=...] [--out table.md]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch


def edge_lengths(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """``(E,)`` lengths of every face's three edges (shared edges counted per face), metres."""
    corners = vertices[faces]  # (F, 3, 3)
    return np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=-1).ravel()


def hand_rows(checkpoint: str, world: Path, resolution: int) -> list[dict]:
    """One row per test hand of ``world``: name, edge statistics (mm), V2S against the truth."""
    from phrit.benchmarks.metrics import truth_metrics
    from phrit.formats.ply import read_ply
    from phrit.layer.model import HandModel

    layer = HandModel.from_checkpoint(checkpoint, resolution=resolution)
    truth = json.loads((world / "truth" / "test_keypoints.json").read_text())
    rows = []
    for name in sorted(truth):
        kp = torch.tensor(np.asarray(truth[name]), dtype=torch.float32)
        with torch.no_grad():
            out = layer(kp, exact=True)
        v = out.vertices.double().numpy()
        f = out.faces.numpy()
        lengths = edge_lengths(v, f) * 1e3
        true = read_ply(world / "truth" / "test" / f"{name}.ply")
        scores = truth_metrics(v, f, true.vertices, true.faces)
        rows.append(
            {
                "hand": name,
                "max_edge_mm": float(lengths.max()),
                "p999_edge_mm": float(np.quantile(lengths, 0.999)),
                **{k: float(scores[k]) for k in ("v2s_recon_to_true_mm", "v2s_true_to_recon_mm")},
            }
        )
    return rows


def table(results: dict[str, list[dict]]) -> str:
    """Markdown: one row per hand, the checkpoints' ``max edge / p99.9 edge / r→true /
    true→r`` side by side, then their means."""
    names = list(results)
    head = "| hand | " + " | ".join(f"{n}: max / p99.9 edge, r→true / true→r" for n in names)
    lines = [head + " |", "|---|" + "---|" * len(names)]
    hands = [r["hand"] for r in results[names[0]]]

    def cell(r: dict) -> str:
        return (
            f"{r['max_edge_mm']:.1f} / {r['p999_edge_mm']:.1f}, "
            f"{r['v2s_recon_to_true_mm']:.3f} / {r['v2s_true_to_recon_mm']:.3f}"
        )

    for i, hand in enumerate(hands):
        lines.append(f"| {hand} | " + " | ".join(cell(results[n][i]) for n in names) + " |")
    means = {
        n: {k: float(np.mean([r[k] for r in rows])) for k in rows[0] if k != "hand"}
        for n, rows in results.items()
    }
    lines.append("| **mean** | " + " | ".join(cell(means[n]) for n in names) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    from phrit.util.atomic import write_text

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--checkpoint", nargs="+", required=True, help="NAME=PATH (or PATH) per checkpoint"
    )
    parser.add_argument("--world", default="data/world")
    parser.add_argument("--resolution", type=int, default=96)
    parser.add_argument("--out", default=None, help="also write the table here (markdown)")
    args = parser.parse_args(argv)
    world = Path(args.world)
    if not (world / "truth" / "test_keypoints.json").is_file():
        parser.error(f"--world {world}: no truth/test_keypoints.json (build it with `make data`)")
    results = {}
    for spec in args.checkpoint:
        name, _, path = spec.rpartition("=")
        if not Path(path).is_file():
            parser.error(f"--checkpoint {spec}: no such file {path}")
        results[name or Path(path).parent.parent.name] = hand_rows(path, world, args.resolution)
    text = table(results)
    print(text, end="")
    if args.out:
        write_text(args.out, text)


if __name__ == "__main__":
    main()
