"""RefNet's warm start on the template: how far each variant leaves the canonical surface.

Usage: ``python scripts/fidelity_warmstart.py [--model data/world/mano/MANO_RIGHT.pkl]
[--variants before,alpha_units,decay_300,decay_600,default,pos_enc] [--out FILE]``.
For each variant, a fresh PhritNetwork (the CPU default's sizes, seed 0) is warm-started on
the MANO-format template (:func:`phrit.training.objectives.fit_refnet_to_template`) and measured by
:class:`phrit.training.diagnostics.CanonicalSurfaceProbe`: signed offset (+ = the surface lies
inside the template), mean |offset| and volume ratio. Prints a Markdown table (the README's
warm-start table) and each variant's wall time.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from phrit.formats.mano_model import load_mano_model
from phrit.layer.model import PhritNetwork, template_keypoints
from phrit.training.diagnostics import CanonicalSurfaceProbe
from phrit.training.objectives import fit_refnet_to_template
from phrit.util.atomic import write_text

REFNET = dict(hidden=128, layers=6, skip_in=[3], softplus_beta=100.0, sphere_radius=0.08, scale=0.1)
DEFORMNET = dict(hidden=64, layers_per_stage=2, stages=4, form="skip", point_scale=0.05)
DEFAULT = dict(steps=600, lr=2e-3, final_lr_fraction=0.05, alpha=1000.0, length_unit=0.1)
VARIANTS = {
    "before": (
        "previous default: 300 steps, lr 1e-3 constant, E_SDF in metres, α 100 / m",
        dict(steps=300, lr=1e-3, final_lr_fraction=1.0, alpha=100.0, length_unit=1.0),
        0,
    ),
    "alpha_units": (
        "α 1000 / m, E_SDF in 0.1 m; 300 steps, lr 1e-3 constant",
        dict(steps=300, lr=1e-3, final_lr_fraction=1.0),
        0,
    ),
    "decay_300": (
        "+ lr 1e-3 decayed to 10 %, 300 steps",
        dict(steps=300, lr=1e-3, final_lr_fraction=0.1),
        0,
    ),
    "decay_600": (
        "+ 600 steps (lr 1e-3 to 10 %)",
        dict(steps=600, lr=1e-3, final_lr_fraction=0.1),
        0,
    ),
    "default": ("**default**: 600 steps, lr 2e-3 decayed to 5 %", {}, 0),
    "pos_enc": (
        "600 steps, lr 1e-3 to 10 %, positional encoding (6 frequencies)",
        dict(steps=600, lr=1e-3, final_lr_fraction=0.1),
        6,
    ),
}


def run(model_path: Path, name: str) -> tuple[str, dict, float]:
    label, overrides, freqs = VARIANTS[name]
    m = load_mano_model(model_path)
    kp = template_keypoints(m.v_template, m.J_regressor, m.tip_vertex_ids)
    torch.manual_seed(0)
    net = PhritNetwork(
        m.v_template,
        m.f,
        m.weights,
        kp,
        num_identities=1,
        refnet={**REFNET, "pos_enc_freqs": freqs},
        deformnet=DEFORMNET,
    )
    probe = CanonicalSurfaceProbe.for_network(net)
    start = time.perf_counter()
    fit_refnet_to_template(net, **{**DEFAULT, **overrides})
    seconds = time.perf_counter() - start
    d = probe.measure(net.refnet)
    row = dict(offset=d.signed_offset_mm, abs=d.mean_abs_offset_mm, volume=d.volume_ratio)
    return label, row, seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=Path("data/world/mano/MANO_RIGHT.pkl"))
    parser.add_argument("--variants", default=",".join(VARIANTS))
    parser.add_argument("--out", type=Path, default=None, help="also write the table here")
    args = parser.parse_args()
    if not args.model.is_file():
        raise SystemExit(f"{args.model}: no such file (run `make data` first)")
    names = [n for n in args.variants.split(",") if n]
    unknown = sorted(set(names) - set(VARIANTS))
    if unknown:
        raise SystemExit(f"--variants: unknown {unknown}; choose from {list(VARIANTS)}")
    lines = [
        "| warm start | signed offset (mm) | mean abs offset (mm) | volume ratio | s |",
        "|---|---|---|---|---|",
    ]
    for name in names:
        label, r, seconds = run(args.model, name)
        lines.append(
            f"| {label} | {r['offset']:+.3f} | {r['abs']:.3f} | {r['volume']:.3f} | {seconds:.0f} |"
        )
        print(lines[-1], flush=True)
    table = "\n".join(lines) + "\n"
    print(table)
    if args.out is not None:
        write_text(args.out, table)


if __name__ == "__main__":
    main()
