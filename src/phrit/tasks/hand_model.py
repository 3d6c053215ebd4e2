"""Training PHRIT on MANO-layout scans (paper §3.2): a thin LightningModule.

The maths lives in :mod:`phrit.layer.model` (networks, inference layer),
:mod:`phrit.training.objectives` (the seven terms through the deformation field) and
:mod:`phrit.fitting.shape_code` (γ for unseen scans); this module builds them from config, weighs
and logs the terms, schedules the learning rate, and at validation / test time extracts meshes and
scores them.

The network is built in ``__init__`` from the hyper-parameters alone: the canonical template
comes from the MANO-format model file ``template`` (the data's ``model_path``) and the size of
the shape-code table from ``num_identities`` (:func:`phrit.cli.train.train` fills it in from the
datamodule's training subjects). Both are saved with the other hyper-parameters, so
``HandModelTask.load_from_checkpoint(path)`` rebuilds the task; the checkpoint's weights and
template buffers then replace the freshly built ones. The template file must still exist at
load time: a checkpoint moved elsewhere loads with
``load_from_checkpoint(path, template=<MANO_RIGHT.pkl>)``, and one written before these two
hyper-parameters existed with both given as keyword arguments. The inference layer needs neither
(:meth:`phrit.layer.model.HandModel.from_checkpoint` builds the network from the checkpoint's
``network`` config and state dict). The correspondence builder is named from the allow-list
of :mod:`phrit.layer.registry`, checked before anything is built: a checkpoint carries data,
never code.
Validation and test ground truth (the scans, the registrations, the split and the scan's name)
come in the batch (:func:`phrit.data.scans.collate_samples`), never from the datamodule.

Logged (TensorBoard by default): ``train/<term>`` for every loss term and ``train/loss``;
``val/canonical/*`` (RefNet's surface against the template, :mod:`phrit.training.diagnostics`:
signed offset, mean |offset|, volume ratio, in total and per part); ``val/<term>``, ``val/loss`` and
``val/v2s_*_mm`` / ``val/v2v_*_mm`` (the validation scans
reconstructed from their own keypoints and γ); at every validation the canonical mesh and the
first deformed validation hands as TensorBoard meshes and renders
(:class:`phrit.training.callbacks.ValidationMeshes`, from what :meth:`HandModelTask.validation_step`
returns and :meth:`HandModelTask.canonical_mesh`); the learning rate (``LearningRateMonitor``).

Test: every split the datamodule's test loaders hold (each sample names its split). Training
scans are reconstructed with their own trained γ; test scans (unseen subjects) with γ fitted by
:func:`phrit.fitting.shape_code.fit_shape_codes` with the network frozen, from the registration's
keypoints (``phrit``). With ``evaluation.keypoint_fit`` set, each test scan is also fitted as
the MANO-format model's registration was, keypoints *and* γ to the scan
(:func:`phrit.fitting.scan.fit_phrit` from the registration's keypoints, the point-cloud
benchmark's *registration-given* track; ``phrit_fit``): the registration's own pose and shape
were fitted to the scan, so this is the like-for-like comparison, while ``phrit`` inherits the
registration's skeleton error. Its inliers are the scan points within ``outlier_mm`` of the
registration (the benchmark takes them from its own LBS fit). Each scan is scored with
:func:`phrit.benchmarks.metrics.pointcloud_metrics` for PHRIT and for the fitted MANO-format
model (the scan's registration, i.e. the LBS model at its fitted pose and shape) on the same scan;
``test_metrics.json`` and ``test_metrics.md`` (with the canonical-surface diagnostic,
:mod:`phrit.reports.markdown`) go to the log directory.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import lightning as L
import numpy as np
import torch

from phrit.benchmarks.metrics import pointcloud_metrics, truth_metrics
from phrit.fitting.scan import ScanFitConfig, fit_phrit, prepare_scan, select_inliers
from phrit.fitting.shape_code import fit_shape_codes
from phrit.formats.mano_model import load_mano_model
from phrit.layer.model import HandModel, PhritNetwork, template_keypoints
from phrit.layer.registry import correspondence_builder
from phrit.reports.markdown import markdown_table
from phrit.tasks import adam_with_milestones
from phrit.training.diagnostics import CanonicalSurfaceProbe, diagnostic_table
from phrit.training.losses import total_loss
from phrit.training.objectives import CYCLE_MAPS, OffSurfacePool, fit_refnet_to_template, loss_terms
from phrit.util.atomic import write_text

log = logging.getLogger(__name__)

#: test-report rows, in order: method key -> label
METHODS = {
    "phrit": "PHRIT (registration keypoints)",
    "phrit_fit": "PHRIT (keypoints + γ fitted to the scan)",
    "lbs": "LBS (fitted MANO-format model)",
}

METRIC_KEYS = (
    "v2v_recon_to_scan_mm",
    "v2v_scan_to_recon_mm",
    "v2s_recon_to_scan_mm",
    "v2s_scan_to_recon_mm",
)

#: against the scan's true surface, where the data has one (the open world; ``data.truth_root``)
TRUTH_KEYS = ("v2s_recon_to_true_mm", "v2s_true_to_recon_mm")


class HandModelTask(L.LightningModule):
    """PHRIT training on the scan datamodule (:class:`phrit.data.scans.ScanDataModule`).

    Args:
        network: keyword arguments of :class:`phrit.layer.model.PhritNetwork` (sizes, frame rule).
        weights: loss weights ``sdf, normal, cycle, mano, regu, off_surface, igr`` (the paper's
            by default) and ``template`` (E_template, :mod:`phrit.training.objectives`; 0 = not
            computed).
        correspondence: config of a correspondence builder: ``_target_`` one of
            :data:`phrit.layer.registry.CORRESPONDENCE_BUILDERS` (E_mano or E_mano+), ``_partial_``
            and the builder's keyword arguments; it is called with the template's
            ``vertices, faces, weights``.
        sampling: per-step sample counts and Ω₀: ``cap``, ``mano_cap``, ``num_off``,
            ``near_std``, ``alpha``, ``pool_size``, ``domain_radius``, ``num_template``.
        optimizer: ``lr``, ``milestones`` (fractions of the total steps), ``gamma`` (decay factor).
        validation: ``resolution`` (marching cubes of the canonical mesh).
        evaluation: ``resolution``, ``fit_steps``, ``fit_lr``, ``fit_regu``, ``max_parts`` (parts
            the test-time layer blends per vertex, :class:`phrit.layer.model.HandModel`; 1 = each
            vertex deformed by its largest-weight part only, docs/capacity.md), and
            ``keypoint_fit`` (fields of :class:`phrit.fitting.scan.ScanFitConfig`, or None: no
            keypoint + γ fit of the test scans).
        template: path of the MANO-format model (``MANO_RIGHT.pkl``) whose rest mesh, skinning
            weights and skeleton are the canonical template (module docstring).
        num_identities: rows of the shape-code table γ (the training subjects).
        normal_term: compute E_norm through the deformation field (``ablation=no_enorm``:
            false; ``weights.normal`` is then unused).
        warmup: keyword arguments of :func:`phrit.training.objectives.fit_refnet_to_template`,
            run once at the start of a fresh fit (``steps: 0`` = none; skipped on resume).
        fused_step: the training step's shared network calls and hand-written RefNet gradient
            (``loss_terms(fused=True)``, the default); false runs the term-by-term reference
            (same terms to float round-off, slower: ``scripts/bench_train_step.py``).
        cycle: E_cycle's forward map (:func:`phrit.training.objectives.loss_terms`): ``"part"`` (the
            paper's, each point's own part) or ``"blend"`` (the inference layer's
            skinning-weighted blend of the parts; ``capacity_fix=blend_cycle``).
    """

    def __init__(
        self,
        network: dict,
        weights: dict,
        correspondence: dict,
        sampling: dict,
        optimizer: dict,
        validation: dict,
        evaluation: dict,
        template: str,
        num_identities: int,
        normal_term: bool = True,
        warmup: dict | None = None,
        fused_step: bool = True,
        cycle: str = "part",
    ) -> None:
        super().__init__()
        self.save_hyperparameters()
        if cycle not in CYCLE_MAPS:
            raise ValueError(f"cycle: expected one of {list(CYCLE_MAPS)}, got {cycle!r}")
        build = correspondence_builder(self.hparams.correspondence)
        if not isinstance(num_identities, int) or num_identities < 1:
            raise ValueError(
                f"num_identities: expected a positive int (the training subjects), "
                f"got {num_identities!r}"
            )
        if not Path(template).is_file():
            raise FileNotFoundError(
                f"template {template}: no such MANO-format model file (the canonical template; "
                "a checkpoint moved from elsewhere loads with template=<MANO_RIGHT.pkl>)"
            )
        mano = load_mano_model(template)
        if mano.tip_vertex_ids is None:
            raise ValueError(f"{template}: the model has no tip vertex ids (needed for keypoints)")
        kp = template_keypoints(mano.v_template, mano.J_regressor, mano.tip_vertex_ids)
        self.network = PhritNetwork(
            mano.v_template, mano.f, mano.weights, kp, num_identities=num_identities, **network
        )
        # seeded: no global RNG drawn
        self.correspondences = build(mano.v_template, mano.f, mano.weights)
        self.pool: OffSurfacePool | None = None
        self._val_layer: HandModel | None = None
        self._test_layer: HandModel | None = None
        self._fit_layer: HandModel | None = None
        self._test_rows: list[dict] = []

    #: Inference layers built from ``self.network`` for validation / test: plain attributes, not
    #: submodules, so that neither they nor their buffers (the canonical mesh) are part of the
    #: module tree or the checkpoint's ``state_dict`` (the network is saved once, as ``network``).
    _UNREGISTERED = frozenset({"_val_layer", "_test_layer", "_fit_layer"})

    def __setattr__(self, name, value) -> None:
        if name in self._UNREGISTERED:
            object.__setattr__(self, name, value)
        else:
            super().__setattr__(name, value)

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        # checkpoints written before the layers were kept out of the module tree hold them too
        state = checkpoint.get("state_dict", {})
        for key in [k for k in state if k.split(".", 1)[0] in self._UNREGISTERED]:
            del state[key]

    # -- building ----------------------------------------------------------------------------
    def setup(self, stage: str) -> None:
        """The off-surface pool of E_O / E_IGR (seeded, independent of the global RNG), and on
        a fresh fit RefNet's warm start on the template."""
        if self.pool is None:
            s = self.hparams.sampling
            self.pool = OffSurfacePool(
                self.network, size=s["pool_size"], domain_radius=s["domain_radius"]
            )
            resuming = getattr(self.trainer, "ckpt_path", None) is not None
            if stage == "fit" and not resuming and self.hparams.warmup:
                history = fit_refnet_to_template(self.network, **self.hparams.warmup)
                if history:
                    self.print(
                        f"RefNet warm start on the template: objective "
                        f"{history[0]:.4f} -> {history[-1]:.4f} in {len(history)} "
                        "steps"
                    )

    def configure_optimizers(self):
        return adam_with_milestones(
            self.network.parameters(),
            self.hparams.optimizer,
            self.trainer.estimated_stepping_batches,
        )

    # -- losses ------------------------------------------------------------------------------
    def _terms(self, batch) -> dict[str, torch.Tensor]:
        s = self.hparams.sampling
        corr = self.correspondences.to(self.device)
        return loss_terms(
            self.network,
            batch,
            corr,
            self.pool,
            cap=s["cap"],
            mano_cap=s["mano_cap"],
            num_off=s["num_off"],
            near_std=s["near_std"],
            alpha=s["alpha"],
            length_unit=s["length_unit"],
            part_weighting=s.get("part_weighting", "area"),
            with_normals=bool(self.hparams.normal_term),
            # E_template is computed only where it is weighted (fidelity=no_template: 0)
            num_template=s.get("num_template", 0) if self.hparams.weights.get("template") else 0,
            fused=bool(self.hparams.get("fused_step", True)),
            cycle=self.hparams.get("cycle", "part"),
        )

    def _log_terms(self, prefix: str, terms: dict, loss: torch.Tensor, bsz: int) -> None:
        on_step = prefix == "train"
        for k, v in terms.items():
            self.log(f"{prefix}/{k}", v, on_step=on_step, on_epoch=not on_step, batch_size=bsz)
        self.log(
            f"{prefix}/loss",
            loss,
            on_step=on_step,
            on_epoch=not on_step,
            prog_bar=True,
            batch_size=bsz,
        )

    def training_step(self, batch, batch_idx):
        terms = self._terms(batch)
        loss = total_loss(terms, self.hparams.weights)
        self._log_terms("train", terms, loss, batch["keypoints"].shape[0])
        return loss

    # -- validation --------------------------------------------------------------------------
    def on_validation_epoch_start(self) -> None:
        res = self.hparams.validation["resolution"]
        try:
            self._val_layer = HandModel.from_network(self.network, resolution=res)
        except ValueError as err:  # an SDF without a zero level set early in training
            self.print(f"validation: no canonical mesh yet ({err})")
            self._val_layer = None

    def validation_step(self, batch, batch_idx):
        """Terms and metrics of a validation batch; returns what the visualisation callback
        draws: ``vertices (B, V, 3)``, ``faces (F, 3)``, the scans' ``scan_vertices`` /
        ``scan_faces`` (lists), or None before the canonical mesh exists."""
        with torch.enable_grad():
            terms = self._terms(batch)
        loss = total_loss(terms, self.hparams.weights)
        bsz = batch["keypoints"].shape[0]
        self._log_terms("val", {k: v.detach() for k, v in terms.items()}, loss.detach(), bsz)
        if self._val_layer is None:
            return None
        with torch.no_grad():
            gamma = self.network.shape_codes(batch["identity"])
            verts = self._val_layer(batch["keypoints"], gamma).vertices.cpu().numpy()
        faces = self._val_layer.faces().cpu().numpy()
        for b in range(bsz):
            m = pointcloud_metrics(
                verts[b], faces, batch["scan_vertices"][b], batch["scan_faces"][b]
            )
            for k, v in m.items():
                self.log(f"val/{k}", v, on_epoch=True, batch_size=1)
        return {
            "vertices": verts,
            "faces": faces,
            "scan_vertices": batch["scan_vertices"],
            "scan_faces": batch["scan_faces"],
        }

    def canonical_mesh(self) -> tuple[np.ndarray, np.ndarray] | None:
        """``(vertices (V, 3), faces (F, 3))`` of this validation's canonical mesh, or None."""
        if self._val_layer is None:
            return None
        layer = self._val_layer
        return layer.canonical_vertices.cpu().numpy(), layer.canonical_faces.cpu().numpy()

    def _canonical_diagnostic(self):
        """:class:`phrit.training.diagnostics.SurfaceDiagnostic` of RefNet against the template."""
        if getattr(self, "_surface_probe", None) is None:
            object.__setattr__(
                self, "_surface_probe", CanonicalSurfaceProbe.for_network(self.network)
            )
        return self._surface_probe.measure(self.network.refnet)

    def on_validation_epoch_end(self) -> None:
        if self.trainer.sanity_checking:
            return
        diag = self._canonical_diagnostic()
        self.log_dict({f"val/{k}": v for k, v in diag.scalars().items()})

    # -- test --------------------------------------------------------------------------------
    def on_test_epoch_start(self) -> None:
        e = self.hparams.evaluation
        blend = {"max_parts": int(e.get("max_parts", 4))}
        self._test_layer = HandModel.from_network(self.network, resolution=e["resolution"], **blend)
        self._fit_layer = None
        if e.get("keypoint_fit"):
            self._scan_fit = ScanFitConfig(**e["keypoint_fit"])
            self._fit_layer = HandModel.from_network(
                self.network, resolution=self._scan_fit.fit_resolution, **blend
            )
        self._test_rows = []

    def test_step(self, batch, batch_idx, dataloader_idx: int = 0):
        e = self.hparams.evaluation
        splits = set(batch["split"])
        if len(splits) != 1:
            raise ValueError(f"test batch {batch_idx}: scans of several splits {sorted(splits)}")
        split = splits.pop()
        if split == "train":
            gamma = self.network.shape_codes(batch["identity"]).detach()
        else:
            gamma, _ = fit_shape_codes(
                self.network,
                batch["keypoints"],
                batch["surface_points"],
                batch["surface_parts"],
                steps=e["fit_steps"],
                lr=e["fit_lr"],
                regu_weight=e["fit_regu"],
                cap=self.hparams.sampling["cap"],
            )
        with torch.no_grad():
            verts = self._test_layer(batch["keypoints"], gamma).vertices.cpu().numpy()
        faces = self._test_layer.faces().cpu().numpy()
        lbs_faces = self.network.template_faces.cpu().numpy()
        registrations = batch["registration"].cpu().numpy()
        for b in range(verts.shape[0]):
            scan_v, scan_f = batch["scan_vertices"][b], batch["scan_faces"][b]
            row = {"split": split, "scan": batch["scan_name"][b]}
            meshes = {"phrit": (verts[b], faces)}
            if split != "train" and self._fit_layer is not None:
                t0 = time.perf_counter()
                meshes["phrit_fit"] = self._fit_to_scan(batch, b, registrations[b], lbs_faces)
                log.info(
                    "test: keypoints + γ fitted to %s in %.0f s",
                    row["scan"],
                    time.perf_counter() - t0,
                )
            meshes["lbs"] = (registrations[b], lbs_faces)
            truth = (
                (batch["truth_vertices"][b], batch["truth_faces"][b])
                if "truth_vertices" in batch
                else None
            )
            for method, (v, f) in meshes.items():
                m = pointcloud_metrics(v, f, scan_v, scan_f)
                keys = METRIC_KEYS
                if truth is not None:
                    m.update(truth_metrics(v, f, *truth))
                    keys = METRIC_KEYS + TRUTH_KEYS
                row.update({f"{method}/{k}": float(m[k]) for k in keys})
                for k in keys:
                    self.log(
                        f"test/{split}/{method}/{k}", m[k], batch_size=1, add_dataloader_idx=False
                    )
            self._test_rows.append(row)

    def _fit_to_scan(self, batch, b: int, registration, lbs_faces):
        """(vertices, faces) of PHRIT's keypoints and γ fitted to scan b of the batch from its
        registration's keypoints, inliers chosen by the registration (module docstring)."""
        scan = prepare_scan(
            batch["scan_vertices"][b],
            batch["scan_normals"][b],
            batch["scan_faces"][b],
            name=batch["scan_name"][b],
            units="m",
        )
        select_inliers(scan, registration, lbs_faces, self._scan_fit)
        with torch.enable_grad():
            fit = fit_phrit(
                self._fit_layer,
                scan,
                batch["keypoints"][b].double().cpu().numpy(),
                config=self._scan_fit,
                output_layer=self._test_layer,
                check=False,
            )
        return fit.vertices, fit.faces

    def on_test_epoch_end(self) -> None:
        summary = summarise_rows(self._test_rows)
        self.test_summary = summary
        diag = self._canonical_diagnostic()
        self.canonical_surface = diag.to_dict()
        if self.trainer.log_dir is None or not self.trainer.is_global_zero:
            return
        out = Path(self.trainer.log_dir)
        out.mkdir(parents=True, exist_ok=True)
        write_text(
            out / "test_metrics.json",
            json.dumps(
                {
                    "summary": summary,
                    "canonical_surface": self.canonical_surface,
                    "scans": self._test_rows,
                },
                indent=2,
            ),
        )
        write_text(
            out / "test_metrics.md",
            metrics_table(summary)
            + "\nmm. γ: fitted to each test scan with the network frozen (unseen subjects), the "
            "trained code for a training scan. The registration is the MANO-format model fitted "
            "to the scan (pose and shape); *keypoints + γ fitted* fits PHRIT's skeleton to the "
            "scan too, from the registration's keypoints.\n"
            + "\nCanonical surface (RefNet's zero level set) against the template:\n\n"
            + diagnostic_table(diag),
        )


def summarise_rows(rows: list[dict]) -> dict:
    """Mean of every metric per split and method: ``{split: {method: {metric: mm}}}``, for
    the methods of :data:`METHODS` that every row of the split has."""
    out: dict = {}
    for split in sorted({r["split"] for r in rows}):
        sel = [r for r in rows if r["split"] == split]
        out[split] = {"num_scans": len(sel)}
        for method in METHODS:
            if not all(f"{method}/{METRIC_KEYS[0]}" in r for r in sel):
                continue
            keys = METRIC_KEYS + tuple(
                k for k in TRUTH_KEYS if all(f"{method}/{k}" in r for r in sel)
            )
            out[split][method] = {
                k: float(np.mean([r[f"{method}/{k}"] for r in sel])) for k in keys
            }
    return out


def metrics_table(summary: dict) -> str:
    """Markdown: one row per (split, method), the paper's V2V / V2S columns in mm, and V2S
    against the true surface both ways where the summary has it (the open world)."""
    scan_cols = (
        ("v2v_recon_to_scan_mm", "V2V recon→scan"),
        ("v2s_recon_to_scan_mm", "V2S recon→scan"),
        ("v2v_scan_to_recon_mm", "V2V scan→recon"),
        ("v2s_scan_to_recon_mm", "V2S scan→recon"),
    )
    truth_cols = (
        ("v2s_recon_to_true_mm", "V2S recon→true"),
        ("v2s_true_to_recon_mm", "V2S true→recon"),
    )
    blocks = [(split, block, m) for split, block in summary.items() for m in METHODS if m in block]
    with_truth = bool(blocks) and all(TRUTH_KEYS[0] in block[m] for _, block, m in blocks)
    cols = scan_cols + (truth_cols if with_truth else ())
    rows = [
        [
            f"{split} ({block['num_scans']} scans)",
            METHODS[m],
            *(f"{block[m][k]:.3f}" for k, _ in cols),
        ]
        for split, block, m in blocks
    ]
    return markdown_table(["split", "method", *(label for _, label in cols)], rows)
