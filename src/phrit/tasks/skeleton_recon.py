"""The skeleton-driven reconstruction benchmark (paper §4, YT3D table) as a thin LightningModule.

``python -m phrit.cli.evaluate exp=yt3d`` (or ``make bench-yt3d``, which first trains what is
missing). Every method of ``methods`` -- a reconstructor config from
:mod:`phrit.baselines.reconstruct` plus a ``label`` and a note on its ``inputs`` -- is called on
every test annotation of :class:`phrit.data.yt3d.YT3DDataModule` and scored against the ground
truth by the same code, :func:`phrit.benchmarks.metrics.skeleton_recon_metrics` (docs/design.md §5:
IoU over
``n_points`` uniform points in the padded box of both meshes, Chamfer-L1 and normal consistency
over ``n_samples`` surface samples; the same random stream per annotation for every method), its
ground-truth half computed once per annotation and shared by the methods
(:class:`phrit.benchmarks.metrics.SkeletonReconReference`, the same numbers).
Each call is timed (wall clock, after one untimed warm-up call per method, which also loads
lazily built state: the method's ``warm_up(sample)`` where it has one, e.g. one small network
call of an occupancy baseline, else a whole call); the table gives the mean seconds per hand
and the ratio to PHRIT's.

Written to ``output_dir``:

* ``yt3d_table.md`` -- the paper-style table (mean over annotations) with times and ratios,
  each method's stated mesh resolution, and the paper's real-YT3D numbers for reference;
* ``yt3d_metrics.json`` -- the summary and every (method, annotation) row;
* ``yt3d_figure.png`` -- ``figure.hands`` test hands side by side: ground truth, then each method
  of ``figure.columns``, coloured by each vertex's distance to the ground-truth surface (mm).

A method that raises ``ValueError`` on a hand (an occupancy field with no surface in the box),
or whose mesh the metrics reject (an open mesh has no inside test), is recorded as failed on
it: its row has ``failed`` (the message) and NaN metrics; the summary averages the metrics
over the hands that were meshed and reports the count ("meshed").

On the open world the methods with a template (PHRIT: its output vertices' template
locations; the LBS oracle: its own vertices') also get dense correspondence: each vertex against
the true hand at its template location, mean and 95th percentile (mm;
:func:`phrit.benchmarks.metrics.correspondence_error`).

Logged: ``test/<method>/{iou,chamfer_l1_mm,normal_consistency,seconds_per_hand}``.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import lightning as L
import numpy as np
from hydra.utils import instantiate

from phrit.benchmarks.metrics import SkeletonReconReference, correspondence_error
from phrit.conventions import MM_PER_M
from phrit.geometry.closest import closest_points_on_mesh
from phrit.imaging.render import contact_sheet
from phrit.reports.markdown import markdown_table
from phrit.util.atomic import write_json, write_text

log = logging.getLogger(__name__)

METRICS = ("iou", "chamfer_l1_mm", "normal_consistency")
#: Dense correspondence (:func:`phrit.benchmarks.metrics.correspondence_error`), for the methods
#: with ``template_locations`` on annotations with a ``gt_template`` (the open world).
CORR_METRICS = ("corr_mean_mm", "corr_p95_mm")
#: The paper's YT3D table (real data): IoU, Chamfer-L1 (mm), normal consistency.
PAPER_YT3D = {
    "NASA": (0.896, 1.057, 0.955),
    "HALO": (0.932, 0.719, 0.959),
    "HALO (keypoints)": (0.930, 0.740, 0.959),
    "PHRIT": (0.949, 0.432, 0.979),
}


def summarise(rows: list[dict], order: list[str]) -> list[dict]:
    """Per-method means over ``rows`` (one per method and annotation), in ``order``: of
    :data:`METRICS` and ``vertices`` over the hands the method produced a mesh for, of
    ``seconds`` over all; ``failed`` counts the others; ``ratio_to_phrit`` where a ``phrit``
    method is present."""
    out = []
    for name in order:
        mine = [r for r in rows if r["method"] == name]
        if not mine:
            continue
        scored = [r for r in mine if not r.get("failed")]
        entry = {
            "method": name,
            "label": mine[0]["label"],
            "inputs": mine[0]["inputs"],
            "mesh": mine[0]["mesh"],
            "hands": len(mine),
            "failed": len(mine) - len(scored),
        }
        for k in (*METRICS, "vertices"):
            entry[k] = float(np.mean([r[k] for r in scored])) if scored else float("nan")
        for k in CORR_METRICS:
            vals = [r[k] for r in scored if k in r]
            entry[k] = float(np.mean(vals)) if vals else float("nan")
        entry["seconds"] = float(np.mean([r["seconds"] for r in mine]))
        out.append(entry)
    ref = next((e["seconds"] for e in out if e["method"] == "phrit"), None)
    for e in out:
        e["ratio_to_phrit"] = e["seconds"] / ref if ref else None
    return out


def table_markdown(summary: list[dict], title: str) -> str:
    """The Markdown table of :func:`summarise`'s output, and the paper's for reference."""
    head = [
        "method",
        "driven by",
        "IoU ↑",
        "Chamfer-L1 (mm) ↓",
        "normal consistency ↑",
        "correspondence mean / p95 (mm) ↓",
        "time / hand (s)",
        "× PHRIT",
        "meshed",
        "mesh",
    ]
    rows = []
    for e in summary:
        ratio = f"{e['ratio_to_phrit']:.1f}" if e["ratio_to_phrit"] is not None else "–"
        size = "–" if np.isnan(e["vertices"]) else f"{e['vertices']:.0f}"
        rows.append(
            [
                e["label"],
                e["inputs"],
                f"{e['iou']:.3f}",
                f"{e['chamfer_l1_mm']:.3f}",
                f"{e['normal_consistency']:.3f}",
                "–"
                if np.isnan(e.get("corr_mean_mm", float("nan")))
                else f"{e['corr_mean_mm']:.2f} / {e['corr_p95_mm']:.2f}",
                f"{e['seconds']:.3f}",
                ratio,
                f"{e['hands'] - e['failed']}/{e['hands']}",
                f"{e['mesh']}; {size} vertices",
            ]
        )
    paper = "; ".join(f"{k} {a:.3f} / {b:.3f} / {c:.3f}" for k, (a, b, c) in PAPER_YT3D.items())
    return (
        f"### {title}\n\n"
        + markdown_table(head, rows)
        + f"\nPaper (real YT3D, for reference): {paper} (IoU / Chamfer-L1 mm / NC).\n"
    )


def _palm_normal(keypoints: np.ndarray) -> np.ndarray:
    """Unit normal of the wrist / index-MCP / pinky-MCP plane (a view direction)."""
    n = np.cross(keypoints[5] - keypoints[0], keypoints[17] - keypoints[0])
    return n / max(np.linalg.norm(n), 1e-12)


class SkeletonReconTask(L.LightningModule):
    """Args:
    methods: name -> reconstructor config (``_target_`` and arguments) with ``label`` and
        ``inputs``; a ``null`` entry is skipped (e.g. ``task.methods.nasa=null``).
    metrics: ``n_points``, ``n_samples``, ``padding`` of the metrics, ``seed`` of their points.
    figure: ``hands`` (how many test hands), ``columns`` (method names), ``error_vmax_mm``.
    output_dir: where the table, the json and the figure go.
    title: the table's heading.
    """

    def __init__(
        self,
        methods: dict,
        metrics: dict,
        figure: dict,
        output_dir: str,
        title: str = "Skeleton-driven reconstruction",
    ) -> None:
        super().__init__()
        self.save_hyperparameters()
        self.method_configs = {k: dict(v) for k, v in methods.items() if v is not None}
        if not self.method_configs:
            raise ValueError("methods: nothing to evaluate (every entry is null)")
        for name, cfg in self.method_configs.items():
            missing = {"_target_", "label", "inputs"} - set(cfg)
            if missing:
                raise ValueError(f"methods.{name}: missing {sorted(missing)}")
        bad = [c for c in figure.get("columns", []) if c not in self.method_configs]
        if bad:
            raise ValueError(
                f"figure.columns: {bad} are not among the methods {list(self.method_configs)}"
            )
        self.methods: dict = {}
        self.rows: list[dict] = []
        self._figure_hands: dict[int, dict] = {}

    def setup(self, stage: str | None = None) -> None:
        if stage in (None, "test") and not self.methods:
            for name, cfg in self.method_configs.items():
                args = {k: v for k, v in cfg.items() if k not in ("label", "inputs")}
                self.methods[name] = instantiate(args)

    def _figure_indices(self, n: int) -> set[int]:
        k = min(int(self.hparams.figure.get("hands", 0)), n)
        return set(np.linspace(0, n - 1, k).round().astype(int).tolist()) if k else set()

    def on_test_epoch_start(self) -> None:
        self.rows, self._figure_hands, self._warm = [], {}, set()
        # the test loader has one annotation per batch: its length is the number of hands
        self._wanted = self._figure_indices(int(self.trainer.num_test_batches[0]))

    def test_step(self, sample, batch_idx):
        m = self.hparams.metrics
        gt = (sample["gt_vertices"], sample["gt_faces"])
        keep = sample["index"] in self._wanted
        if keep:
            kp = sample["keypoints"].numpy()
            self._figure_hands[sample["index"]] = {"gt": gt, "keypoints": kp, "pred": {}}
        reference = None
        for name, method in self.methods.items():
            if name not in self._warm:  # untimed warm-up; a failure shows in the timed call
                self._warm.add(name)
                try:
                    getattr(method, "warm_up", method)(sample)
                except ValueError:
                    pass
            start = time.perf_counter()
            try:
                mesh, failure = method(sample), None
            except ValueError as err:  # e.g. an occupancy field without a surface in the box
                mesh, failure = None, str(err)
                log.warning("%s failed on annotation %s: %s", name, sample["annotation_id"], err)
            seconds = time.perf_counter() - start
            scores = dict.fromkeys(METRICS, float("nan"))
            if mesh is not None:
                try:
                    if reference is None:  # the ground truth's half, once for every method
                        reference = SkeletonReconReference(
                            gt,
                            n_points=m["n_points"],
                            n_samples=m["n_samples"],
                            padding=m["padding"],
                            rng=np.random.default_rng([m["seed"], sample["index"]]),
                        )
                    scores = reference.score(mesh)
                    locate = getattr(method, "template_locations", None)
                    if locate is not None and sample.get("gt_template") is not None:
                        face, bary, template_faces = locate(sample)
                        scores.update(
                            correspondence_error(
                                mesh[0], face, bary, template_faces, sample["gt_template"]
                            )
                        )
                except ValueError as err:  # e.g. an open mesh: no inside test, no IoU
                    failure = f"not scored: {err}"
                    log.warning(
                        "%s: mesh of annotation %s not scored: %s",
                        name,
                        sample["annotation_id"],
                        err,
                    )
            cfg = self.method_configs[name]
            self.rows.append(
                {
                    "method": name,
                    "label": cfg["label"],
                    "inputs": cfg["inputs"],
                    "mesh": method.describe(),
                    "annotation_id": sample["annotation_id"],
                    "is_left": sample["is_left"],
                    "seconds": seconds,
                    "vertices": 0 if mesh is None else int(mesh[0].shape[0]),
                    "failed": failure,
                    **scores,
                }
            )
            if keep and name in self.hparams.figure.get("columns", []):
                self._figure_hands[sample["index"]]["pred"][name] = (mesh, scores)

    def on_test_epoch_end(self) -> None:
        summary = summarise(self.rows, list(self.methods))
        for e in summary:
            for k in (*METRICS, "seconds"):
                key = "seconds_per_hand" if k == "seconds" else k
                self.log(f"test/{e['method']}/{key}", e[k])
        out = Path(self.hparams.output_dir)
        out.mkdir(parents=True, exist_ok=True)
        n = len({r["annotation_id"] for r in self.rows})
        title = f"{self.hparams.title} ({n} test hands)"
        write_text(out / "yt3d_table.md", table_markdown(summary, title))
        write_json(out / "yt3d_metrics.json", {"summary": summary, "rows": self.rows}, indent=2)
        if self._figure_hands:
            self._write_figure(out / "yt3d_figure.png")

    def _write_figure(self, path: Path) -> None:
        vmax = float(self.hparams.figure.get("error_vmax_mm", 5.0))
        panels = []
        for index in sorted(self._figure_hands):
            hand = self._figure_hands[index]
            view = _palm_normal(hand["keypoints"])
            gv, gf = hand["gt"]
            row = [
                {
                    "vertices": gv,
                    "faces": gf,
                    "view_dir": view,
                    "title": f"ground truth #{index} (error 0-{vmax:g} mm)",
                }
            ]
            for name in self.hparams.figure["columns"]:
                mesh, scores = hand["pred"][name]
                label = self.method_configs[name]["label"]
                if mesh is None:
                    row.append({"title": f"{label}: no surface"})
                    continue
                v, f = mesh
                dist, _, _ = closest_points_on_mesh(v, gv, gf)
                row.append(
                    {
                        "vertices": v,
                        "faces": f,
                        "view_dir": view,
                        "vertex_values": dist * MM_PER_M,
                        "vmax": vmax,
                        "cmap": "inferno",
                        "title": f"{label}: CD {scores['chamfer_l1_mm']:.2f} mm",
                    }
                )
            panels.append(row)
        contact_sheet(panels, path, panel_size=2.6)
