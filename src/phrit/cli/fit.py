"""``phrit-fit`` / ``python -m phrit.cli.fit``: fit PHRIT and the MANO-format model to a scan.

::

    phrit-fit --checkpoint outputs/train/phrit/full/<time>/checkpoints/last.ckpt \\
        --scan my_hand.ply [--keypoints kp.json | --registration reg.pkl] [--left] \\
        [--units auto|m|cm|mm] [--mano-model MANO_RIGHT.pkl] [--resolution 128] \\
        [--fit-resolution 64] [--steps 100] [--min-explained 0.5] [--texture IMAGE] \\
        [--start-poses mean,flat,curled] --out DIR [--debug]

The scan is a ``.ply`` / ``.obj`` / ``.npz`` mesh or point cloud (normals optional), of any
vertex count, anywhere in space, in metres, centimetres or millimetres (detected, or
``--units``); ``--left`` for a left hand (mirrored, fitted as a right hand, mirrored back).
Without ``--keypoints`` / ``--registration`` the scan-only track of :mod:`phrit.fitting.scan`
places the MANO-format model itself, from each hand pose of ``--start-poses`` (a comma list of
:data:`phrit.fitting.scan.START_POSES`: mean, flat, curled by default, one is three times
faster; also fist), and PHRIT starts from its keypoints; ``--keypoints`` (21 OpenPose
keypoints, ``.json`` / ``.npy`` / ``.npz`` as ``phrit-infer`` reads them) and
``--registration`` (a MANO registration ``.pkl``) are in the scan's own frame and units.

The MANO-format model file is ``--mano-model``, else the training run's ``data.model_path``
(``config.yaml`` two folders above the checkpoint), else ``data/world/mano/MANO_RIGHT.pkl``.

Writes to ``DIR`` (each file to a temporary name, then renamed), in the scan's frame and units:

* ``phrit.ply`` -- the fitted PHRIT mesh; ``lbs.ply`` -- the fitted MANO-format mesh;
* with ``--texture IMAGE`` (an image in the template's UV layout, :mod:`phrit.layer.texture`) also
  ``phrit.obj`` (+ ``phrit.mtl``, ``phrit.png``) and ``phrit.glb``, the PHRIT mesh textured; with
  ``--texture MESH`` (a ``.ply`` / ``.obj`` / ``.off`` / ``.glb`` hand mesh registered to the
  template, with vertex colours) ``phrit.obj`` and ``phrit.glb`` with the colours carried over;
* ``keypoints.json`` -- ``{"keypoints" (21, 3) metres, "is_left", "gamma" (128,), "scale"}``
  (``scale``: the fitted global scale about the wrist, :func:`phrit.fitting.scan.scaled_hand`),
  which ``phrit-infer --keypoints`` reads back (the scan's frame, scaled to metres);
* ``mano_fit.pkl`` -- the MANO-format fit as a registration (pose, betas, trans, v,
  J_transformed; metres, left hands in the left convention);
* ``fit.json`` -- units, side, whether the scan is a closed mesh, the shape test's
  statistics, the side check's residuals, each fit's residuals (V2S both ways, the fraction of
  the scan it explains, its coverage, each fitted fingertip's distance to the scan), the
  paper's four numbers, seconds.

and prints the residuals. Before any fitting, the checkpoint is loaded (an empty, truncated or
non-PHRIT file is an error at once) and the scan must pass the shape test
(:func:`phrit.fitting.scan.check_hand_shape`: a line-like, flat or convex cloud -- a rod, a disc, a
sphere, a box, a cylinder -- is not a hand). Before the LBS fit the side check
(:func:`phrit.fitting.scan.compare_sides`) places the model rigidly on the scan and on its mirror
and warns when the other side fits better. Errors are one line ``phrit-fit: error: <what>``
with exit code 2 (bad input, or a fit that explains less than ``--min-explained`` of the
scan), warnings one line ``phrit-fit: warning: <what>`` (a partial scan, outliers, a hand that
looks like the other side, with both sides' residuals; for a closed mesh, which is complete, a
poorly covered fit is a "misfit", never a partial scan; the fingers whose fitted tips lie more
than :data:`phrit.fitting.scan.TIP_FAR_MM` from the scan are named).
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from phrit.cli.errors import reported_errors
from phrit.cli.infer import check_output_folder, read_keypoints
from phrit.fitting.scan import (
    START_POSES,
    ScanFitConfig,
    ScanFitWarning,
    check_hand_shape,
    compare_sides,
    fit_lbs,
    fit_phrit,
    load_scan,
    registration_keypoints,
    scan_metrics,
)
from phrit.util.atomic import write_json

PROG = "phrit-fit"
_WORLD_MODEL = Path("data/world/mano/MANO_RIGHT.pkl")


def find_mano_model(checkpoint: Path, explicit: str | None) -> Path:
    """The MANO-format model file: ``explicit``, the run's ``data.model_path``, the world's."""
    if explicit:
        path = Path(explicit)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: MANO-format model not found (--mano-model)")
        return path
    config = checkpoint.resolve().parent.parent / "config.yaml"
    if config.is_file():
        from omegaconf import OmegaConf

        try:
            path = OmegaConf.load(config).get("data", {}).get("model_path")
        except Exception:  # an unreadable run config: fall through to the world's model
            path = None
        if path and Path(str(path)).is_file():
            return Path(str(path))
    if _WORLD_MODEL.is_file():
        return _WORLD_MODEL
    raise FileNotFoundError(
        f"no MANO-format model: pass --mano-model (none recorded in {config}, and no "
        f"{_WORLD_MODEL}; `make data` builds the open world's)"
    )


def _write_mesh(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    from phrit.formats.ply import write_ply

    write_ply(path, vertices, faces, double=True)


def parse_start_poses(text: str) -> tuple[str, ...]:
    """``--start-poses``: ``"mean,flat"`` -> ``("mean", "flat")``; unknown or none: a
    ValueError naming the flag and the choices."""
    names = tuple(n.strip() for n in str(text).split(",") if n.strip())
    bad = [n for n in names if n not in START_POSES]
    if not names or bad:
        raise ValueError(
            f"--start-poses: expected a comma list of {', '.join(START_POSES)}, got {text!r}"
        )
    return names


def run(
    checkpoint,
    scan_path,
    out,
    keypoints=None,
    registration=None,
    left=False,
    units="auto",
    mano_model=None,
    resolution=128,
    steps=None,
    min_explained=0.5,
    fit_resolution=None,
    echo=print,
    texture=None,
    start_poses=None,
) -> dict:
    """Fit and write everything (see the module docstring); returns ``fit.json``'s content."""
    if keypoints and registration:
        raise ValueError("give --keypoints or --registration, not both")
    checkpoint = Path(checkpoint)
    if not checkpoint.is_file():
        raise FileNotFoundError(f"{checkpoint}: checkpoint not found")
    out = check_output_folder(out)
    if texture is not None:
        from phrit.layer.texture import load_texture_source

        texture = load_texture_source(texture)
    model_path = find_mano_model(checkpoint, mano_model)
    config = ScanFitConfig(min_explained=float(min_explained))
    if steps is not None:
        config = replace(config, steps=int(steps))
    if fit_resolution is not None:
        config = replace(config, fit_resolution=int(fit_resolution))
    if start_poses is not None:
        config = replace(config, start_poses=parse_start_poses(start_poses))
    from phrit.layer.model import HandModel

    # the checkpoint before the scan: an unusable one is an error before any fitting
    fit_layer = HandModel.from_checkpoint(checkpoint, resolution=config.fit_resolution)
    out_layer = HandModel.from_checkpoint(checkpoint, resolution=int(resolution))
    scan = load_scan(scan_path, units=units, is_left=left)
    shape = check_hand_shape(scan)
    start_kp, reg = None, None
    from phrit.mano import ManoLayer

    layer = ManoLayer(model_path, dtype=torch.float64)
    if keypoints:
        kp = read_keypoints(keypoints)["keypoints"]
        if kp.shape[0] != 1:
            raise ValueError(f"{keypoints}: holds {kp.shape[0]} hands; a scan has one")
        start_kp = scan.from_file_frame(kp[0])
    if registration:
        from phrit.formats.mano_scans import read_registration

        r = read_registration(registration)
        v = scan.from_file_frame(r.v)
        j = None if r.J_transformed is None else scan.from_file_frame(r.J_transformed)
        start_kp = registration_keypoints(layer, v, j)
        if r.is_parametric and not scan.is_left and scan.scale == 1.0:
            reg = {"pose": r.pose, "betas": r.betas, "trans": r.trans}
    side = compare_sides(layer, scan, config)
    t0 = time.perf_counter()
    lbs = fit_lbs(layer, scan, keypoints=start_kp, registration=reg, config=config)
    t_lbs = time.perf_counter() - t0
    t0 = time.perf_counter()
    kp0 = start_kp if start_kp is not None else lbs.keypoints
    phrit = fit_phrit(fit_layer, scan, kp0, config=config, output_layer=out_layer)
    t_phrit = time.perf_counter() - t0

    out.mkdir(parents=True, exist_ok=True)
    _write_mesh(out / "phrit.ply", scan.to_file_frame(phrit.vertices), scan.file_faces(phrit.faces))
    _write_mesh(out / "lbs.ply", scan.to_file_frame(lbs.vertices), scan.file_faces(lbs.faces))
    if texture is not None:
        v_file = torch.as_tensor(scan.to_file_frame(phrit.vertices))
        for name in ("phrit.obj", "phrit.glb"):
            out_layer.export(out / name, v_file, is_left=scan.is_left, texture=texture)
    kp_m = scan.to_file_frame(phrit.keypoints) * scan.scale
    write_json(
        out / "keypoints.json",
        {
            "keypoints": kp_m.tolist(),
            "is_left": bool(scan.is_left),
            "gamma": phrit.gamma.tolist(),
            "scale": phrit.scale,
        },
    )
    from phrit.formats.mano_scans import write_registration

    fields = lbs.registration(scan)
    with torch.no_grad():
        joints = layer(
            pose=fields["pose"][None],
            betas=fields["betas"][None],
            transl=fields["trans"][None],
            is_left=scan.is_left,
        ).joints[0]
    write_registration(out / "mano_fit.pkl", {**fields, "J_transformed": joints.numpy()})
    report = {
        "scan": str(scan_path),
        "points": int(len(scan.points)),
        "units": {1.0: "m", 0.01: "cm", 0.001: "mm"}[scan.scale],
        "is_left": bool(scan.is_left),
        "normals_estimated": bool(scan.normals_estimated),
        "closed": bool(scan.closed),
        "track": "keypoints" if keypoints else "registration" if registration else "scan-only",
        "mano_model": str(model_path),
        "shape": shape.to_dict(),
        "side": side,
        "phrit": {
            **phrit.quality.to_dict(),
            **scan_metrics(phrit.vertices, phrit.faces, scan),
            "vertices": int(len(phrit.vertices)),
            "scale": phrit.scale,
            "seconds": t_phrit,
        },
        "lbs": {
            **lbs.quality.to_dict(),
            **scan_metrics(lbs.vertices, lbs.faces, scan),
            "vertices": int(len(lbs.vertices)),
            "seconds": t_lbs,
        },
        "config": config.__dict__,
    }
    write_json(out / "fit.json", report, indent=2)
    for name, key in (("MANO-format LBS", "lbs"), ("PHRIT", "phrit")):
        q = report[key]
        echo(
            f"{name:16s} V2S scan->fit {q['v2s_scan_to_fit_mm']:.3f} mm, fit->scan "
            f"{q['v2s_fit_to_scan_mm']:.3f} mm; explains {100 * q['explained']:.1f} % of the "
            f"scan, covers {100 * q['coverage']:.1f} % of the fit "
            f"({q['vertices']} vertices, {q['seconds']:.1f} s)"
        )
    return report


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog=PROG, description="Fit PHRIT and the MANO-format LBS model to a hand scan."
    )
    parser.add_argument("--checkpoint", required=True, help="a PHRIT training checkpoint")
    parser.add_argument("--scan", required=True, help=".ply / .obj / .npz mesh or point cloud")
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--keypoints", help="21 OpenPose keypoints (scan frame and units)")
    parser.add_argument("--registration", help="a MANO registration .pkl of the scan")
    parser.add_argument("--left", action="store_true", help="the scan is a left hand")
    parser.add_argument("--units", default="auto", choices=("auto", "m", "cm", "mm"))
    parser.add_argument(
        "--mano-model", help="MANO-format model .pkl (see the docs for the default)"
    )
    parser.add_argument("--resolution", type=int, default=128, help="PHRIT mesh grid (128)")
    parser.add_argument("--fit-resolution", type=int, help="grid of the mesh fitted (64)")
    parser.add_argument("--steps", type=int, help="refinement steps (default: the protocol's)")
    parser.add_argument(
        "--min-explained",
        type=float,
        default=0.5,
        help="refuse a fit explaining less of the scan than this (0.5)",
    )
    parser.add_argument(
        "--texture",
        help="an image in the template's UV layout, or a coloured .ply/.obj/.off/.glb hand mesh "
        "registered to the template: also textured phrit.obj / .glb",
    )
    parser.add_argument(
        "--start-poses",
        help="hand poses the scan-only placement starts from, comma-separated, of "
        f"{', '.join(START_POSES)} (default: all)",
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    args = parser.parse_args(argv)
    with reported_errors(PROG, debug=args.debug), warnings.catch_warnings():
        warnings.simplefilter("always", ScanFitWarning)
        previous = warnings.showwarning

        def show(message, category, filename, lineno, file=None, line=None):
            if issubclass(category, ScanFitWarning):
                print(f"{PROG}: warning: {' '.join(str(message).split())}", file=sys.stderr)
            else:
                previous(message, category, filename, lineno, file, line)

        warnings.showwarning = show
        report = run(
            args.checkpoint,
            args.scan,
            args.out,
            args.keypoints,
            args.registration,
            args.left,
            args.units,
            args.mano_model,
            args.resolution,
            args.steps,
            args.min_explained,
            args.fit_resolution,
            texture=args.texture,
            start_poses=args.start_poses,
        )
    from phrit.layer.model import layer_paths

    textured = "phrit.obj/.mtl/.png, phrit.glb, " if args.texture else ""
    print(
        f"wrote phrit.ply, {textured}lbs.ply, keypoints.json, mano_fit.pkl, fit.json to {args.out} "
        f"({report['units']}, {'left' if report['is_left'] else 'right'} hand); {layer_paths()}"
    )


if __name__ == "__main__":
    main()
