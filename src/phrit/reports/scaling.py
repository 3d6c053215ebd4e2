"""``python -m phrit.reports.scaling <study dir>``: the scaling study's table and figure.

``make scaling`` trains PHRIT at every point of ``conf/scaling/`` (training subjects x poses x
steps x network size) into ``<study dir>/runs/<tag>/``, fits the references once into
``<study dir>/references/`` (:mod:`phrit.benchmarks.pointcloud` with the LBS fit, the LBS
registration and the per-scan SDF reference), and then calls this collector, which writes

* ``scaling.md``: one row per run -- its world (training subjects, poses, scans), steps, batch,
  training compute (scan-samples seen: steps x batch), network widths, wall time of training and
  of the test phase; the test scans' V2S against their true surfaces, both directions, for PHRIT
  with the registration's keypoints and with keypoints + γ fitted to the scan, and the ratio of
  the latter to the LBS fit's; its scan→recon V2S against the scan; the training scans' V2S.
  Below, the references (the same for every run: the test scans are bitwise identical across
  the study's worlds, which the table checks by hashing every world's test scans and truths),
  the scan floor (the true hand against its own scan), and the fitted trend of each error in
  log(compute), extrapolated to the paper's budget (:data:`PAPER_SAMPLES`).
* ``scaling.png``: test V2S (recon→true, true→recon, and scan→recon against the scan) against
  scan-samples seen (log axis), one line per training-subject count, the paper-width point
  marked apart; the LBS fit, the LBS registration and the per-scan SDF reference as horizontal
  lines, and the scan floor in the scan panel.

The runs' ``test_metrics.json`` come from the hand-model task's test phase
(:mod:`phrit.tasks.hand_model`, scored against the world's true surfaces: ``data.truth_root``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

import numpy as np
import yaml

from phrit.reports.markdown import cell, markdown_table
from phrit.util.atomic import write_bytes, write_text
from phrit.util.digest import sha256_file

R2T, T2R = "v2s_recon_to_true_mm", "v2s_true_to_recon_mm"
R2S, S2R = "v2s_recon_to_scan_mm", "v2s_scan_to_recon_mm"
#: the paper's training: ~1,500 scans x 1,000 epochs (batch 32) = scan-samples seen
PAPER_SAMPLES = 1_500 * 1_000
#: reference rows of the point-cloud benchmark, in the table's order
REFERENCES = {
    "lbs": "LBS fit (MANO-format model fitted to the scan)",
    "lbs_registration": "LBS registration (given)",
    "igr": "per-scan SDF reference (not a hand model)",
}


TEST_FOLDERS = {
    "scans and truths": ("scans/handsOnly_testDataset_SCANS", "truth/test"),
    "registrations": ("scans/handsOnly_testDataset_REGISTRATIONS",),
}


def digest_of_test_scans(world: Path, part: str | None = None) -> str:
    """One SHA-256 over the world's test scans, registrations and true surfaces (names and
    bytes), or over one ``part`` of :data:`TEST_FOLDERS`, so worlds whose test sets are bitwise
    identical have the same digest."""
    h = hashlib.sha256()
    names = TEST_FOLDERS[part] if part else [f for v in TEST_FOLDERS.values() for f in v]
    folders = [world / name for name in names]
    files = sorted(p for folder in folders for p in folder.glob("*") if p.is_file())
    if not files:
        raise FileNotFoundError(f"{world}: no test scans (scans/handsOnly_testDataset_SCANS)")
    for p in files:
        h.update(str(p.relative_to(world)).encode() + b"\0" + sha256_file(p).encode())
    return h.hexdigest()


def _world_of(cfg: dict, key: str = "root") -> Path | None:
    data = cfg.get("data") or {}
    root = data.get(key) or data.get("root")
    return Path(root).parent if root else None


def collect(study: Path) -> list[dict]:
    """One record per finished run under ``study/runs`` (its ``metrics.json`` and
    ``test_metrics.json``), sorted by (training subjects, poses, compute, network width)."""
    runs = []
    for metrics_path in sorted((study / "runs").glob("*/metrics.json")):
        run = metrics_path.parent
        test_path = run / "test_metrics.json"
        if not test_path.is_file():
            continue
        cfg = yaml.safe_load((run / "config.yaml").read_text()) or {}
        world, test_world = _world_of(cfg), _world_of(cfg, "test_root")
        info = json.loads((world / "world.json").read_text()) if world else {}
        wcfg = (info.get("config") or {}).get("scans", {})
        subjects = int(wcfg.get("train_subjects", 0)) + int(wcfg.get("extra_train_subjects", 0))
        poses = int(wcfg.get("train_poses", 0)) + int(wcfg.get("extra_train_poses", 0))
        net = cfg["task"]["network"]
        steps, batch = int(cfg["trainer"]["max_steps"]), int(cfg["data"]["batch_size"])
        result = json.loads(metrics_path.read_text())
        runs.append(
            {
                "tag": str(cfg.get("tag", run.name)),
                "run": str(run),
                "world": str(world) if world else None,
                "test_world": str(test_world) if test_world else None,
                "subjects": subjects,
                "poses": poses,
                "train_scans": int((info.get("stats") or {}).get("scans", {}).get("train", 0)),
                "steps": steps,
                "batch": batch,
                "samples": steps * batch,
                "refnet": f"{net['refnet']['hidden']}x{net['refnet']['layers']}",
                "deformnet": int(net["deformnet"]["hidden"]),
                "seconds": result.get("seconds", {}),
                "summary": json.loads(test_path.read_text())["summary"],
            }
        )
    runs.sort(key=lambda r: (r["subjects"], r["poses"], r["samples"], r["refnet"]))
    return runs


def unfinished(study: Path) -> list[tuple[str, int | None]]:
    """The run folders under ``study/runs`` without test metrics (killed or still training):
    (folder name, the step of its latest ``stepNNNNNN.ckpt`` or None), by name."""
    out = []
    for run in sorted(p for p in (study / "runs").iterdir() if p.is_dir()):
        if (run / "metrics.json").is_file() and (run / "test_metrics.json").is_file():
            continue
        names = [c.stem.removeprefix("step") for c in (run / "checkpoints").glob("step*.ckpt")]
        steps = [int(n) for n in names if n.isdigit()]
        out.append((run.name, max(steps) if steps else None))
    return out


def references(study: Path) -> dict[str, dict]:
    """The point-cloud benchmark's reference rows in ``study/references`` (method -> means)."""
    path = study / "references" / "pointcloud_metrics.json"
    if not path.is_file():
        return {}
    return {
        e["method"]: e for e in json.loads(path.read_text())["summary"] if e["method"] in REFERENCES
    }


def scan_floor(world: Path) -> dict:
    """The true hand against its own scan on the world's test scans (mean over scans, mm):
    ``v2s_scan_to_recon_mm`` / ``v2s_recon_to_scan_mm`` with the truth as the reconstruction,
    the least any reconstruction can score against the scan."""
    from phrit.benchmarks.metrics import pointcloud_metrics
    from phrit.formats.mano_scans import list_mano_scans, read_scan
    from phrit.formats.ply import read_ply

    rows = []
    for rec in list_mano_scans(world / "scans", "test"):
        scan = read_scan(rec.scan_path)
        truth = read_ply(world / "truth" / "test" / f"{rec.scan_path.stem}.ply")
        rows.append(pointcloud_metrics(truth.vertices, truth.faces, scan.vertices, scan.faces))
    return {k: float(np.mean([r[k] for r in rows])) for k in (S2R, R2S)}


def _get(summary: dict, split: str, method: str, key: str) -> float | None:
    value = (summary.get(split) or {}).get(method, {}).get(key)
    return None if value is None else float(value)


def trend(runs: list[dict], split: str, method: str, key: str) -> dict | None:
    """Least-squares ``error = a + b log10(samples)`` over the runs of one world size --
    (training subjects, poses), the most subjects first -- with at least two budgets; its
    slope per decade and value at :data:`PAPER_SAMPLES` (None when no world size has two
    budgets)."""
    sizes = sorted({(r["subjects"], r["poses"]) for r in runs}, reverse=True)
    for n, poses in sizes:
        pts = [
            (r["samples"], _get(r["summary"], split, method, key))
            for r in runs
            if (r["subjects"], r["poses"]) == (n, poses) and r["refnet"] == runs[0]["refnet"]
        ]
        pts = [(s, e) for s, e in pts if e is not None]
        if len({s for s, _ in pts}) >= 2:
            x = np.log10([s for s, _ in pts])
            y = np.array([e for _, e in pts])
            b, a = np.polyfit(x, y, 1)
            return {
                "subjects": n,
                "poses": poses,
                "points": len(pts),
                "per_decade": float(b),
                "at_paper": float(a + b * np.log10(PAPER_SAMPLES)),
            }
    return None


def table(study: Path, runs: list[dict]) -> str:
    refs = references(study)
    lbs_fit = refs.get("lbs", {})
    head = [
        "run",
        "subjects × poses (scans)",
        "steps × batch",
        "scan-samples",
        "RefNet / DeformNet",
        "train / test wall (min)",
        "PHRIT reg. kp r→true / true→r",
        "PHRIT kp + γ fitted r→true / true→r",
        "÷ LBS fit",
        "kp + γ fitted s→r vs scan",
        "train scans s→r vs scan / true→r",
    ]
    rows = []
    for r in runs:
        s = r["summary"]
        fit = [_get(s, "test", "phrit_fit", k) for k in (R2T, T2R)]
        ratio = "–"
        if all(v is not None for v in fit) and lbs_fit:
            ratio = f"{fit[0] / lbs_fit[R2T]:.2f} / {fit[1] / lbs_fit[T2R]:.2f}"
        sec = r["seconds"]
        wall = " / ".join(
            cell(sec[k] / 60 if k in sec else None, "{:.1f}") for k in ("fit", "test")
        )
        rows.append(
            [
                r["tag"],
                f"{r['subjects']} × {r['poses']} ({r['train_scans']})",
                f"{r['steps']:,} × {r['batch']}",
                f"{r['samples']:,}",
                f"{r['refnet']} / {r['deformnet']}",
                wall,
                f"{cell(_get(s, 'test', 'phrit', R2T))} / {cell(_get(s, 'test', 'phrit', T2R))}",
                f"{cell(fit[0])} / {cell(fit[1])}",
                ratio,
                cell(_get(s, "test", "phrit_fit", S2R)),
                f"{cell(_get(s, 'train', 'phrit', S2R))} / {cell(_get(s, 'train', 'phrit', T2R))}",
            ]
        )
    lines = [
        "## PHRIT against training data and compute",
        "",
        "Test scans of the default world (bitwise the same in every world of the study), V2S in "
        "mm against their true surfaces; *kp + γ fitted*: PHRIT's keypoints and shape code "
        "fitted to the scan from the registration's keypoints (the test phase's fit); "
        "÷ LBS fit: that over the MANO-format model fitted to the scan (references below).",
        "",
        markdown_table(head, rows),
    ]
    ref_rows = []
    for method, label in REFERENCES.items():
        e = refs.get(method)
        if e:
            ref_rows.append(
                [label, cell(e.get(R2T)), cell(e.get(T2R)), cell(e.get(S2R)), cell(e.get(R2S))]
            )
    test_worlds = sorted({r["test_world"] for r in runs if r["test_world"]})
    worlds = sorted({r["world"] for r in runs if r["world"]} | set(test_worlds))
    if test_worlds:
        floor = scan_floor(Path(test_worlds[0]))
        ref_rows.append(
            [
                "scan floor (the true hand against its scan)",
                "0",
                "0",
                cell(floor[S2R]),
                cell(floor[R2S]),
            ]
        )
    lines += [
        "",
        "## References (the same test scans)",
        "",
        markdown_table(["reference", "r→true", "true→r", "s→r vs scan", "r→s vs scan"], ref_rows)
        if ref_rows
        else "(none: `make scaling` fits them into references/)\n",
    ]
    where = ", ".join(f"`{w}`" for w in test_worlds) or "–"
    lines += ["", f"Every run is tested on the test files of {where}."]
    for part in TEST_FOLDERS:
        digests = {w: digest_of_test_scans(Path(w), part) for w in worlds}
        same = len(set(digests.values())) <= 1
        lines.append(
            f"Test {part} of the {len(worlds)} worlds (SHA-256 over names and bytes): "
            f"{'identical' if same else 'DIFFERENT'}"
            + (f", `{next(iter(digests.values()))[:16]}…`." if same and digests else ":")
        )
        if not same:
            lines += [f"- {w}: `{d[:16]}…`" for w, d in digests.items()]
    trends = []
    for label, split, method, key in (
        ("kp + γ fitted r→true", "test", "phrit_fit", R2T),
        ("kp + γ fitted true→r", "test", "phrit_fit", T2R),
        ("reg. kp true→r", "test", "phrit", T2R),
    ):
        t = trend(runs, split, method, key)
        if t:
            trends.append(
                [
                    label,
                    f"{t['subjects']} × {t['poses']}",
                    str(t["points"]),
                    f"{t['per_decade']:+.3f}",
                    f"{t['at_paper']:.3f}",
                ]
            )
    if trends:
        lines += [
            "",
            "## Trend in compute (error = a + b log10 scan-samples; "
            f"paper budget {PAPER_SAMPLES:,})",
            "",
            markdown_table(
                ["error", "subjects × poses", "runs", "b (mm per decade)", "at the paper's budget"],
                trends,
            ),
            "A straight line through two or three points: an indication, not a prediction.",
        ]
    return "\n".join(lines) + "\n"


def fit_sweep_table(study: Path) -> str:
    """``make scaling-fit``'s table: PHRIT (registration-given, kp + γ fitted) per fit setting
    in ``study/fit_sweep/steps<S>-res<R>/`` (empty without one)."""
    rows = []
    for path in (study / "fit_sweep").glob("steps*-res*/pointcloud_metrics.json"):
        data = json.loads(path.read_text())
        sizes = data.get("sizes", {})
        for e in data["summary"]:
            if e["method"] != "phrit_registration":
                continue
            rows.append(
                (
                    int(sizes.get("steps", 0)),
                    int(sizes.get("fit_resolution", 0)),
                    [
                        str(sizes.get("steps")),
                        f"{sizes.get('fit_resolution')}³",
                        str(e["scans"]),
                        cell(e.get(S2R)),
                        cell(e.get(R2S)),
                        cell(e.get(R2T)),
                        cell(e.get(T2R)),
                        f"{e['seconds']:.0f}",
                    ],
                )
            )
    if not rows:
        return ""
    head = ["fit steps", "fit mesh", "scans", "s→r vs scan", "r→s vs scan", "r→true", "true→r"]
    body = [r for _, _, r in sorted(rows, key=lambda t: (t[0], t[1]))]
    return (
        "\n## Test-time fit (`make scaling-fit`)\n\nPHRIT's keypoints + γ fitted to each test "
        "scan from its registration's keypoints, V2S in mm; output mesh 128³.\n\n"
        + markdown_table([*head, "s per scan"], body)
    )


def figure(study: Path, runs: list[dict]) -> bytes:
    """``scaling.png``'s PNG bytes (module docstring)."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    refs = references(study)
    test_worlds = sorted({r["test_world"] for r in runs if r["test_world"]})
    floor = scan_floor(Path(test_worlds[0])) if test_worlds else None
    panels = (
        ("test recon→true", "test", R2T),
        ("test true→recon", "test", T2R),
        ("test scan→recon (vs the scan)", "test", S2R),
    )
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6), constrained_layout=True)
    base = runs[0]["refnet"] if runs else None
    styles = {"lbs": ("k", "--"), "lbs_registration": ("0.45", ":"), "igr": ("tab:green", "-.")}
    for ax, (title, split, key) in zip(axes, panels, strict=True):
        for n, poses in sorted({(r["subjects"], r["poses"]) for r in runs}):
            for method, marker, dash in (("phrit_fit", "o", "-"), ("phrit", "s", ":")):
                pts = sorted(
                    (r["samples"], _get(r["summary"], split, method, key))
                    for r in runs
                    if (r["subjects"], r["poses"]) == (n, poses) and r["refnet"] == base
                )
                pts = [(x, y) for x, y in pts if y is not None]
                if pts:
                    what = "kp + γ fitted" if method == "phrit_fit" else "reg. kp"
                    label = f"{n} subjects × {poses} poses, {what}"
                    ax.plot(*zip(*pts, strict=True), marker=marker, linestyle=dash, label=label)
        for r in runs:
            if r["refnet"] != base:
                y = _get(r["summary"], split, "phrit_fit", key)
                if y is not None:
                    ax.plot(
                        [r["samples"]],
                        [y],
                        "r*",
                        markersize=12,
                        label=f"{r['tag']} (RefNet {r['refnet']})",
                    )
        for method, (colour, dash) in styles.items():
            e = refs.get(method)
            if e and np.isfinite(e.get(key, np.nan)):
                ax.axhline(e[key], color=colour, linestyle=dash, label=REFERENCES[method])
        if key == S2R and floor:
            ax.axhline(
                floor[S2R], color="tab:red", linestyle="-", linewidth=0.8, label="scan floor"
            )
        ax.set_xscale("log")
        ax.set_xlabel("scan-samples seen in training (steps × batch)")
        ax.set_ylabel("V2S (mm)")
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    for ax in axes[1:]:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    fig.legend(handles, labels, loc="outside lower center", ncol=4, fontsize=8)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="phrit-scaling-table", description=__doc__.split("\n")[0])
    parser.add_argument("study", type=Path, help="the study folder (make scaling: outputs/scaling)")
    args = parser.parse_args(argv)
    if not (args.study / "runs").is_dir():
        print(
            f"phrit-scaling-table: error: {args.study}/runs: no such folder (run make scaling)",
            file=sys.stderr,
        )
        return 2
    runs = collect(args.study)
    if not runs:
        print(f"phrit-scaling-table: error: {args.study}/runs: no finished run", file=sys.stderr)
        return 2
    body = table(args.study, runs) + fit_sweep_table(args.study)
    waiting = unfinished(args.study)
    if waiting:
        named = ", ".join(
            f"`{name}` ({'no checkpoint' if step is None else f'checkpoint at step {step:,}'})"
            for name, step in waiting
        )
        body += f"\nNot finished (`make scaling` resumes them): {named}.\n"
    command = f"python -m phrit.reports.scaling {args.study}"
    write_text(
        args.study / "scaling.md",
        f"# Scaling study\n\nMade by `{command}` (`make scaling`).\n\n{body}",
    )
    write_bytes(args.study / "scaling.png", figure(args.study, runs))
    write_text(
        args.study / "scaling.json",
        json.dumps({"runs": runs, "references": references(args.study)}, indent=2),
    )
    print(body)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
