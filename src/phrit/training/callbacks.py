"""Lightning callbacks of the training configs (``conf/callbacks/default.yaml``).

:class:`RNGState` makes a resumed run continue the interrupted one's random stream: the
checkpoint holds torch's (CPU and CUDA), NumPy's and Python's global RNG states as they were
when it was written, and they are restored when training restarts. Validation is run with the
RNG state put back afterwards, so a validation -- including one a resumed run skips because the
checkpoint was written just before it -- never shifts the training stream. With the training
loader's own state (:class:`phrit.data.sampling.ResumableLoader`), a killed and resumed run
trains on the same batches with the same draws as an uninterrupted one.

:class:`WallClock` keeps the training's wall time in the checkpoint, so a resumed run reports
the time of an uninterrupted one (``metrics.json``'s ``seconds``).

:class:`AtomicCheckpointIO` (the trainer's checkpoint writer in :func:`phrit.cli.train.train`)
writes each checkpoint to a temporary file beside it and renames it into place
(:mod:`phrit.util.atomic`): a process killed while writing ``last.ckpt`` leaves the previous one.
Lightning's own writer goes through the system temporary folder, and a rename from there is a
copy -- not atomic -- when that folder is on another file system.

:class:`ValidationMeshes` is the training's visualisation: at every validation (not the sanity
check) the task's canonical mesh and its first deformed validation hands, as TensorBoard meshes
(decimated) and rendered PNGs (also written to ``<log dir>/renders/``). It reads only what the
task hands out -- ``validation_step``'s return value and ``canonical_mesh()`` -- so a task
without meshes (the occupancy baselines) is left alone.

:class:`ImageValidation` is the image tasks' (:mod:`phrit.tasks.image_recon`): at every
validation, the first validation crops with the predicted (red) and true (green) keypoints
and the predicted mesh projected onto the crop, beside the mesh rendered from the camera
(:mod:`phrit.reports.image_figure`), as the TensorBoard image ``val/predictions`` (and
``<log dir>/renders/``).
"""

from __future__ import annotations

import io
import random
import time
from pathlib import Path

import lightning as L
import numpy as np
import torch
from lightning.pytorch.plugins.io import TorchCheckpointIO

from phrit.layer.mesh import cluster_decimate
from phrit.util.atomic import atomic_open, write_bytes

__all__ = [
    "AtomicCheckpointIO",
    "ImageValidation",
    "RNGState",
    "ValidationMeshes",
    "WallClock",
    "get_rng_states",
    "set_rng_states",
]


def get_rng_states() -> dict:
    """Global RNG states as tensors and plain Python values (``torch.load(weights_only=True)``
    reads them back)."""
    kind, keys, pos, has_gauss, gauss = np.random.get_state()  # noqa: NPY002 (the global one)
    version, state, gauss_next = random.getstate()
    out = {
        "torch": torch.get_rng_state(),
        "numpy": {
            "kind": str(kind),
            "keys": torch.from_numpy(keys.astype(np.int64)),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "gauss": float(gauss),
        },
        "python": {"version": int(version), "state": list(state), "gauss_next": gauss_next},
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        out["cuda"] = torch.cuda.get_rng_state_all()
    return out


def set_rng_states(states: dict) -> None:
    """Restore what :func:`get_rng_states` returned."""
    torch.set_rng_state(states["torch"].cpu())
    n = states["numpy"]
    keys = n["keys"].cpu().numpy().astype(np.uint32)
    np.random.set_state((n["kind"], keys, n["pos"], n["has_gauss"], n["gauss"]))  # noqa: NPY002
    p = states["python"]
    random.setstate((p["version"], tuple(p["state"]), p["gauss_next"]))
    if "cuda" in states and torch.cuda.is_available():
        cuda = [s.cpu() for s in states["cuda"]]
        if len(cuda) == torch.cuda.device_count():
            torch.cuda.set_rng_state_all(cuda)


class RNGState(L.Callback):
    """Global RNG states in the checkpoint, restored on resume; validation RNG-neutral."""

    def __init__(self) -> None:
        self._to_restore: dict | None = None
        self._before_validation: dict | None = None

    def state_dict(self) -> dict:
        return {"rng": get_rng_states()}

    def load_state_dict(self, state_dict: dict) -> None:
        # applied at train start: after set-up (which builds and initialises the networks),
        # the sanity check and the training loader, exactly where the interrupted run went on
        self._to_restore = state_dict.get("rng")

    def on_train_start(self, trainer, pl_module) -> None:
        if self._to_restore is not None:
            set_rng_states(self._to_restore)
            self._to_restore = None

    def on_validation_start(self, trainer, pl_module) -> None:
        self._before_validation = get_rng_states()

    def on_validation_end(self, trainer, pl_module) -> None:
        if self._before_validation is not None:
            set_rng_states(self._before_validation)
            self._before_validation = None


class WallClock(L.Callback):
    """The training's wall time across resumes: seconds spent in ``fit`` (set-up excluded),
    kept in the checkpoint, so a killed and resumed run reports the time an uninterrupted one
    would have taken (the steps redone after the last checkpoint counted once).
    :func:`phrit.cli.train.train` writes it to ``metrics.json`` (``seconds.fit``). A run resumed
    from a checkpoint without a clock (written before it existed) cannot know its earlier
    time: :attr:`known` is then False."""

    def __init__(self) -> None:
        self.seconds = 0.0
        self._restored = self._resumed = False
        self._start: float | None = None

    @property
    def known(self) -> bool:
        """Whether :attr:`seconds` covers the whole training (False for a resume from a
        checkpoint that holds no clock)."""
        return self._restored or not self._resumed

    def elapsed(self) -> float:
        """Seconds of training so far (this process and the runs it resumed)."""
        running = time.perf_counter() - self._start if self._start is not None else 0.0
        return self.seconds + running

    def state_dict(self) -> dict:
        return {"seconds": self.elapsed()}

    def load_state_dict(self, state_dict: dict) -> None:
        self.seconds = float(state_dict.get("seconds", 0.0))
        self._restored = True

    def on_fit_start(self, trainer, pl_module) -> None:
        self._resumed = trainer.ckpt_path is not None

    def on_train_start(self, trainer, pl_module) -> None:
        self._start = time.perf_counter()

    def on_train_end(self, trainer, pl_module) -> None:
        self.seconds, self._start = self.elapsed(), None


class AtomicCheckpointIO(TorchCheckpointIO):
    """:class:`~lightning.pytorch.plugins.io.TorchCheckpointIO` with atomic local writes."""

    def save_checkpoint(self, checkpoint: dict, path, storage_options=None) -> None:
        if storage_options is not None or "://" in str(path):  # remote: Lightning's writer
            return super().save_checkpoint(checkpoint, path, storage_options)
        with atomic_open(path, "wb") as fh:
            torch.save(checkpoint, fh)


class ValidationMeshes(L.Callback):
    """TensorBoard meshes and renders at every validation (module docstring).

    Tags: ``val/canonical_mesh`` and ``val/canonical_render``; ``val/hand_<k>`` (mesh) and
    ``val/hand_<k>_render`` (the reconstruction beside its scan) for the first ``num_hands``
    validation hands.

    Args:
        num_hands: validation hands drawn per validation.
        max_faces: faces of a logged mesh (TensorBoard's mesh plugin garbles > 65k elements).
        render_faces: faces of a rendered mesh.
    """

    def __init__(
        self, num_hands: int = 2, max_faces: int = 20_000, render_faces: int = 40_000
    ) -> None:
        self.num_hands, self.max_faces, self.render_faces = num_hands, max_faces, render_faces
        self._drawn = 0

    @staticmethod
    def _tensorboard(trainer):
        for logger in trainer.loggers:
            exp = getattr(logger, "experiment", None)
            if exp is not None and hasattr(exp, "add_mesh"):
                return exp
        return None

    def _mesh(self, trainer, tag: str, v: np.ndarray, f: np.ndarray) -> None:
        tb = self._tensorboard(trainer)
        if tb is None:
            return
        dv, df = cluster_decimate(v, f, self.max_faces)
        tb.add_mesh(
            tag,
            vertices=torch.as_tensor(dv[None], dtype=torch.float32),
            faces=torch.as_tensor(df[None].astype(np.int32)),
            global_step=trainer.global_step,
        )

    def _render(self, trainer, tag: str, meshes: list[tuple]) -> None:
        from phrit.imaging.render import draw_mesh, plt

        fig, axes = plt.subplots(1, len(meshes), figsize=(2.6 * len(meshes), 2.6), squeeze=False)
        for ax, (v, f, title) in zip(axes[0], meshes, strict=True):
            dv, df = cluster_decimate(v, f, self.render_faces)
            draw_mesh(ax, dv, df, view_dir=(0.0, 0.0, 1.0), title=title)
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=100)
        plt.close(fig)
        log_png(trainer, tag, buf.getvalue())

    def on_validation_epoch_start(self, trainer, pl_module) -> None:
        self._drawn = 0

    def on_validation_batch_end(
        self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx: int = 0
    ) -> None:
        if trainer.sanity_checking or not isinstance(outputs, dict) or "vertices" not in outputs:
            return
        faces = outputs["faces"]
        for b in range(len(outputs["vertices"])):
            if self._drawn >= self.num_hands:
                return
            v = outputs["vertices"][b]
            sv, sf = outputs["scan_vertices"][b], outputs["scan_faces"][b]
            tag = f"val/hand_{self._drawn}"
            self._mesh(trainer, tag, v, faces)
            self._render(trainer, tag + "_render", [(v, faces, "PHRIT"), (sv, sf, "scan")])
            self._drawn += 1

    def on_validation_epoch_end(self, trainer, pl_module) -> None:
        mesh = getattr(pl_module, "canonical_mesh", None)
        if trainer.sanity_checking or mesh is None:
            return
        canonical = mesh()
        if canonical is None:
            return
        v, f = canonical
        self._mesh(trainer, "val/canonical_mesh", v, f)
        self._render(trainer, "val/canonical_render", [(v, f, "canonical")])


class ImageValidation(L.Callback):
    """Keypoint overlays and rendered predictions of the first ``num_images`` validation crops
    (module docstring), from what the image task's ``validation_step`` returns."""

    def __init__(self, num_images: int = 4) -> None:
        self.num_images = int(num_images)
        self._rows: list[dict] = []

    def on_validation_epoch_start(self, trainer, pl_module) -> None:
        self._rows = []

    def on_validation_batch_end(
        self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx: int = 0
    ) -> None:
        if trainer.sanity_checking or not isinstance(outputs, dict) or "image" not in outputs:
            return
        for b in range(len(outputs["image"])):
            if len(self._rows) >= self.num_images:
                return
            left = bool(outputs["is_left"][b])
            faces = outputs["faces"][:, [0, 2, 1]] if left else outputs["faces"]
            self._rows.append(
                {
                    "image": outputs["image"][b].detach().cpu(),
                    "K": outputs["K"][b].detach().cpu().double().numpy(),
                    "vertices": outputs["pred_vertices"][b].detach().cpu().double().numpy(),
                    "faces": faces,
                    "keypoints": outputs["pred_keypoints"][b].detach().cpu().double().numpy(),
                    "gt_keypoints": outputs["gt_keypoints"][b].detach().cpu().double().numpy(),
                    "title": f"{outputs['label']}{' (left)' if left else ''}",
                }
            )

    def on_validation_epoch_end(self, trainer, pl_module) -> None:
        if trainer.sanity_checking or not self._rows:
            return
        from phrit.reports.image_figure import figure_png

        log_png(trainer, "val/predictions", figure_png(self._rows))


def log_png(trainer, tag: str, png: bytes) -> None:
    """Write ``png`` to ``<log_dir>/renders/<tag>_step<N>.png`` (rank zero) and log it to
    TensorBoard under ``tag`` when a TensorBoard logger is attached."""
    if trainer.log_dir is not None and trainer.is_global_zero:
        out = Path(trainer.log_dir) / "renders"
        out.mkdir(parents=True, exist_ok=True)
        write_bytes(out / f"{tag.replace('/', '_')}_step{trainer.global_step:06d}.png", png)
    tb = ValidationMeshes._tensorboard(trainer)
    if tb is not None:
        from PIL import Image

        img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
        tb.add_image(tag, img, global_step=trainer.global_step, dataformats="HWC")
