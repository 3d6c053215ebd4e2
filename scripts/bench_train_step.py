"""Benchmark PHRIT's training step (``loss_terms`` + weighted sum + backward + Adam step).

Usage: ``python scripts/bench_train_step.py [--steps 5] [--threads N] [--profile]
[--markdown PATH] [--override KEY=VALUE ...]``. Builds the default ``make train EXP=phrit``
task (network, correspondences, off-surface pool, loss weights, sampling sizes) on the
world's training scans, without Lightning, and times the step as it was (``before``: the
term-by-term evaluation, ``loss_terms(fused=False)``, with torch's soft-plus under autograd as
then: ``kernel_under_autograd(False)``) against the default (``after``:
``loss_terms(fused=True)``, one InvDeformNet call for the surface and correspondence points,
the Deform / InvDeformNets on the real slots only (packed by part), one RefNet call and one
gradient for the real surface points -- padding skipped -- and the E_O / E_IGR points),
alternating, from the same network state and the same random draws, so
their loss values must agree to float round-off.

``--profile`` prints (and writes) the top operators (torch.profiler) of one step of each.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time
from pathlib import Path

import torch
from benchtools import markdown_table, write_section
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from phrit.layer.model import PhritNetwork, template_keypoints
from phrit.nets.activations import kernel_under_autograd
from phrit.training.losses import total_loss
from phrit.training.objectives import OffSurfacePool, loss_terms

ROOT = Path(__file__).resolve().parents[1]


def build(batch_size: int | None, extra: list[str] | None = None):
    """``(network, correspondences, pool, task config, a training batch)`` of exp=phrit, with
    ``extra`` Hydra overrides."""
    overrides = [
        "exp=phrit",
        f"data.root={ROOT / 'data/world/scans'}",
        f"data.model_path={ROOT / 'data/world/mano/MANO_RIGHT.pkl'}",
    ]
    if batch_size:
        overrides.append(f"data.batch_size={batch_size}")
    overrides += list(extra or [])
    with initialize_config_dir(version_base="1.3", config_dir=str(ROOT / "conf")):
        cfg = compose("train", overrides=overrides)
    dm = instantiate(cfg.data)
    dm.setup("fit")
    train_set = dm.train_set
    mano = train_set.model
    kp = template_keypoints(mano.v_template, mano.J_regressor, mano.tip_vertex_ids)
    task = cfg.task
    torch.manual_seed(0)
    net = PhritNetwork(
        mano.v_template,
        mano.f,
        mano.weights,
        kp,
        num_identities=len(train_set.subjects),
        **task.network,
    )
    corr = instantiate(task.correspondence)(mano.v_template, mano.f, mano.weights)
    s = task.sampling
    pool = OffSurfacePool(net, size=s.pool_size, domain_radius=s.domain_radius)
    batch = next(iter(dm.train_dataloader()))
    return net, corr, pool, task, batch


def step_fn(net, corr, pool, task, batch, fused: bool):
    s, weights = task.sampling, dict(task.weights)
    optim = torch.optim.Adam(net.parameters(), lr=task.optimizer.lr)

    def step() -> dict[str, float]:
        with kernel_under_autograd(fused):
            return _step()

    def _step() -> dict[str, float]:
        terms = loss_terms(
            net,
            batch,
            corr,
            pool,
            cap=s.cap,
            mano_cap=s.mano_cap,
            num_off=s.num_off,
            near_std=s.near_std,
            alpha=s.alpha,
            length_unit=s.length_unit,
            part_weighting=s.part_weighting,
            with_normals=float(weights["normal"]) != 0.0,
            fused=fused,
            num_template=s.num_template if weights.get("template") else 0,  # as the task
            cycle=task.cycle,
        )
        loss = total_loss(terms, weights)
        optim.zero_grad(set_to_none=True)
        loss.backward()
        optim.step()
        return {"loss": float(loss.detach()), **{k: float(v.detach()) for k, v in terms.items()}}

    return step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--batch-size", type=int, default=None, help="default: the config's")
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument(
        "--override", action="append", default=[], help="a Hydra override of exp=phrit (repeatable)"
    )
    parser.add_argument("--profile", action="store_true")
    parser.add_argument("--markdown", default=None)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    net, corr, pool, task, batch = build(args.batch_size, args.override)
    steps = {
        name: step_fn(copy.deepcopy(net), corr, pool, task, batch, fused=name == "after")
        for name in ("before", "after")
    }
    times = {name: [] for name in steps}  # seconds per step
    values = {name: [] for name in steps}
    for i in range(args.steps + 1):  # step 0: warm-up, not timed
        for name, fn in steps.items():
            torch.manual_seed(1000 + i)  # the same sampling draws for both
            t0 = time.perf_counter()
            values[name].append(fn())
            if i > 0:
                times[name].append(time.perf_counter() - t0)
    med = {name: statistics.median(t) for name, t in times.items()}
    keys = list(values["after"][0])

    def rel_diff(name: str, upto: int | None = None) -> float:
        pairs = list(zip(values[name], values["before"], strict=True))[:upto]
        return max(abs(a[k] - b[k]) / max(abs(b[k]), 1e-12) for a, b in pairs for k in keys)

    bsz = batch["keypoints"].shape[0]
    print(
        f"training step, batch {bsz}, threads {torch.get_num_threads()}, median of "
        f"{args.steps}: "
        + ", ".join(f"{n} {t:.3f} s" for n, t in med.items())
        + f"; before/after {med['before'] / med['after']:.2f}; largest relative difference of "
        f"any loss value from before {rel_diff('after'):.1e} over the steps (Adam carries "
        f"round-off forward), {rel_diff('after', 1):.1e} at the first step (the same state)"
    )
    rows = [[k] + [f"{values[n][-1][k]:.7g}" for n in steps] for k in keys]
    for name in steps:
        print(
            f"  {name:>13s} losses (last step): "
            + ", ".join(f"{k} {values[name][-1][k]:.6g}" for k in keys)
        )
    tables = ""
    if args.profile:
        from torch.profiler import ProfilerActivity, profile

        for name, fn in steps.items():
            torch.manual_seed(0)
            with profile(activities=[ProfilerActivity.CPU]) as prof:
                fn()
            table = prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=12)
            print(f"profile, {name}:\n{table}")
            tables += f"\nTop operators of one step, {name} (torch.profiler, self CPU time):\n\n"
            tables += "```\n" + table.strip() + "\n```\n"
    body = (
        f"Default `exp=phrit` step (loss terms, backward, Adam), batch {bsz}, "
        f"{torch.get_num_threads()} threads, median of {args.steps} steps after a warm-up, "
        "both from the same network state and random draws, alternating "
        "(`before`: term by term, `loss_terms(fused=False)`, torch's soft-plus under autograd, "
        "the step as it was; `after`: shared network calls, padding skipped in every network, "
        "the kernel's soft-plus, the default).\n\n"
        + markdown_table(
            [
                "variant",
                "step (s)",
                "before / variant",
                "max rel. loss diff from before, first step",
                "over the steps (Adam carries round-off forward)",
            ],
            [
                [
                    n,
                    f"{t:.3f}",
                    f"{med['before'] / t:.2f}",
                    f"{rel_diff(n, 1):.1e}",
                    f"{rel_diff(n):.1e}",
                ]
                for n, t in med.items()
            ],
        )
        + "\nLoss values of the last step:\n\n"
        + markdown_table(["term", *steps], rows)
        + tables
    )
    write_section(args.markdown, "Training step", body)


if __name__ == "__main__":
    main()
