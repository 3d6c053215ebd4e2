"""Benchmark phrit.layer.skeleton.skeleton_features: median wall time of forward and
forward+backward.

Usage: ``python scripts/bench_skeleton.py [--batch 1024] [--repeats 20] [--dtype float32]
[--no-validate] [--level0-frames reference|propagate] [--threads N] [--markdown PATH]``.
Prints one line (and, with ``--markdown``, writes it as a report section).
"""

from __future__ import annotations

import argparse

import torch
from benchtools import markdown_table, median_time, write_section

from phrit.conventions import BONE_START, FINGER_KEYPOINTS
from phrit.layer.skeleton import LEVEL0_FRAME_RULES, skeleton_features


def plausible_hands(batch: int, dtype: torch.dtype, seed: int = 0) -> torch.Tensor:
    """(batch, 21, 3) hands: a fanned flat hand with random bends and rigid motions (metres)."""
    g = torch.Generator().manual_seed(seed)
    fan = torch.tensor([0.87, 0.21, 0.0, -0.19, -0.40], dtype=torch.float64)  # rad, thumb -> pinky
    lengths = torch.tensor(  # per finger: palmar, level 0, 1, 2 (= bone order 1..20)
        [
            [0.035, 0.040, 0.032, 0.028],
            [0.090, 0.045, 0.025, 0.022],
            [0.088, 0.050, 0.030, 0.024],
            [0.082, 0.047, 0.028, 0.023],
            [0.078, 0.037, 0.020, 0.020],
        ],
        dtype=torch.float64,
    ).flatten()
    fan_b = fan + 0.05 * torch.randn(batch, 5, generator=g, dtype=torch.float64)
    flex = torch.rand(batch, 5, 4, generator=g, dtype=torch.float64) * 1.2
    flex[:, :, 0] = 0.1 * torch.randn(batch, 5, generator=g, dtype=torch.float64)  # palm arch
    kp = torch.zeros(batch, 21, 3, dtype=torch.float64)
    for f in range(5):  # 5 fingers x 4 bones: a loop over the skeleton, not over the batch
        heading = torch.zeros(batch, dtype=torch.float64)
        for lv in range(4):
            j = int(FINGER_KEYPOINTS[f, lv])
            heading = heading + flex[:, f, lv]
            d = torch.stack(
                [
                    torch.sin(fan_b[:, f]) * torch.cos(heading),
                    -torch.cos(fan_b[:, f]) * torch.cos(heading),
                    -torch.sin(heading),
                ],
                dim=-1,
            )
            kp[:, j] = kp[:, int(BONE_START[j - 1])] + lengths[j - 1] * d
    q = torch.randn(batch, 4, generator=g, dtype=torch.float64)
    q = q / q.norm(dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    rot = torch.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).view(batch, 3, 3)
    kp = kp @ rot.transpose(-1, -2) + 0.3 * torch.randn(batch, 1, 3, generator=g, dtype=kp.dtype)
    return kp.to(dtype)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    ap.add_argument("--no-validate", action="store_true")
    ap.add_argument("--level0-frames", choices=LEVEL0_FRAME_RULES, default="reference")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    ap.add_argument("--markdown", default=None, help="write the figures as a report section")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    kp = plausible_hands(args.batch, getattr(torch, args.dtype))
    validate = not args.no_validate

    def forward():
        with torch.no_grad():
            skeleton_features(kp, validate=validate, level0_frames=args.level0_frames)

    def forward_backward():
        x = kp.detach().requires_grad_(True)
        f = skeleton_features(x, validate=validate, level0_frames=args.level0_frames)
        (f.local_pose.sum() + f.part_frames.sum() + f.part_lengths.sum()).backward()

    t_f = median_time(forward, args.repeats)
    t_fb = median_time(forward_backward, args.repeats)
    print(
        f"skeleton_features B={args.batch} {args.dtype} validate={validate} "
        f"level0={args.level0_frames} threads={torch.get_num_threads()}: "
        f"forward {t_f * 1e3:.2f} ms, forward+backward {t_fb * 1e3:.2f} ms "
        f"(median of {args.repeats})"
    )
    row = [args.batch, f"{t_f * 1e3:.2f}", f"{t_fb * 1e3:.2f}"]
    table = markdown_table(["hands", "forward (ms)", "forward+backward (ms)"], [row])
    write_section(
        args.markdown,
        "Skeleton features",
        f"`skeleton_features`, {args.dtype}, validate={validate}, "
        f"level0={args.level0_frames}, median of {args.repeats}.\n\n{table}",
    )


if __name__ == "__main__":
    main()
