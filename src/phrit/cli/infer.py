"""``phrit-infer`` / ``python -m phrit.cli.infer``: keypoints file in, hand meshes out.

::

    phrit-infer --checkpoint outputs/train/phrit/full/<time>/checkpoints/last.ckpt \\
        --keypoints hands.json --out meshes/ [--resolution 128] [--format ply] [--left] \\
        [--batch-size 64] [--texture IMAGE|MESH] [--debug]

Keypoints files (metres, OpenPose order, ``(21, 3)`` or ``(B, 21, 3)``):

* ``.json``: a nested list of numbers, or an object with ``"keypoints"`` and optionally
  ``"is_left"`` (``true``/``false`` or 0/1, one for all hands or one per hand) and ``"gamma"``
  (``(B, 128)`` shape codes, or ``(128,)`` for one hand; default the mean code). Read
  strictly: strings (``"false"``), booleans among the numbers, unknown keys and shapes that
  would need reshaping are errors;
* ``.npy``: the array; ``.npz``: arrays ``keypoints`` and optionally ``is_left``, ``gamma``.

Writes ``<out>/hand_<i>.<format>`` (a single-file format trimesh writes: ply, obj, stl, off,
glb), each to a temporary name and renamed, so a failed run leaves no partial mesh, and
``<out>/.phrit-infer.json`` (:data:`MANIFEST`), the names of the meshes it wrote. A folder is
reused cleanly: a rerun removes the meshes the manifest names that it does not write itself (an
earlier run's with more hands, or in another format), so the folder then holds exactly the
meshes the summary line counts (``wrote 4 mesh(es) to <out>; removed 12 of an earlier
phrit-infer run``). Nothing else is ever removed: not a file the manifest does not name, nor a
name the manifest gives that is not phrit-infer's ``hand_<i>.<format>`` inside ``<out>``. The
manifest lists this run's meshes (and the earlier ones) before the first is written, so even an
interrupted run's meshes are removed by the next.

Everything is checked before any compute: the keypoints (shape, NaN, degenerate skeletons, a
scale that is not metres -- millimetres and centimetres are named --, a hand that looks like
the other side, which warns), the checkpoint's existence, the output folder (not a file,
writable) and the format. The hands go through the layer ``--batch-size`` at a time, so memory
stays bounded for any number of hands. Errors are one line ``phrit-infer: error: <file>: <what
is wrong>`` on stderr, exit code 2 for bad input (1 for a failed write); ``--debug`` shows the
traceback instead.
"""

from __future__ import annotations

import argparse
import os
import re
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from phrit.cli.errors import reported_errors
from phrit.formats._checks import atomic_open, check_json_leaves, load_json
from phrit.layer.model import HandModel
from phrit.layer.skeleton import parse_is_left, sanity_check_hands, validate_keypoints
from phrit.nets import SHAPE_CODE_DIM
from phrit.util.atomic import write_json

PROG = "phrit-infer"
MIN_RESOLUTION = 8
_ENTRIES = ("keypoints", "is_left", "gamma", "scale")
#: The record of the meshes phrit-infer wrote into an output folder: ``{"written": [names]}``.
MANIFEST = ".phrit-infer.json"
_MESH_NAME = re.compile(r"hand_\d{4,}\.[a-z0-9]+")


def _numbers(value: Any, where: str, from_json: bool) -> np.ndarray:
    """A float64 array of ``value`` (JSON: nested lists of numbers; numpy: a numeric dtype)."""
    if from_json:
        check_json_leaves(value, where, "float")  # true is not 1.0, "1.5" is not a number
    try:
        arr = np.asarray(value)
    except ValueError:
        raise ValueError(f"{where}: not a regular array (ragged nested lists)") from None
    if arr.dtype == np.bool_ or not np.issubdtype(arr.dtype, np.number) or arr.dtype.kind == "c":
        raise ValueError(f"{where}: expected real numbers, got dtype {arr.dtype}")
    return arr.astype(np.float64)


def _load(path: Path) -> tuple[dict[str, Any], bool]:
    """The raw entries of a keypoints file and whether it was JSON."""
    suffix = path.suffix.lower()
    try:
        if suffix == ".json":
            data = load_json(path, "keypoints file")
            if isinstance(data, list):
                return {"keypoints": data}, True
            if not isinstance(data, dict):
                raise ValueError(
                    f"{path}: expected a list of keypoints or an object with "
                    f"'keypoints', got a JSON {type(data).__name__}"
                )
            return data, True
        if suffix == ".npy":
            return {"keypoints": np.load(path, allow_pickle=False)}, False
        if suffix == ".npz":
            with np.load(path, allow_pickle=False) as z:
                return {k: z[k] for k in z.files}, False
    except (OSError, EOFError, zipfile.BadZipFile) as err:
        raise ValueError(f"{path}: cannot read keypoints ({type(err).__name__}: {err})") from None
    except ValueError as err:
        if str(err).startswith(str(path)):
            raise
        raise ValueError(f"{path}: cannot read keypoints ({err})") from None
    raise ValueError(
        f"{path}: unsupported keypoints file type {suffix!r} (use .json, .npy or .npz)"
    )


def read_keypoints(path: str | Path) -> dict[str, np.ndarray | None]:
    """``{"keypoints": (B, 21, 3), "is_left": (B,) bool | None, "gamma": (B, S) | None,
    "scale": (B,) | None}`` (``scale``: ``phrit-fit``'s global scale about the wrist, one
    positive number or one per hand; :func:`phrit.fitting.scan.scaled_hand`).

    Strict: every problem is a ``ValueError`` naming the file and the entry (a missing file a
    ``FileNotFoundError``); nothing is coerced (``"is_left": "false"`` is an error, not
    truthy) or reshaped (``gamma`` must be ``(B, 128)``, or ``(128,)`` for one hand).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: keypoints file not found")
    data, from_json = _load(path)
    unknown = sorted(set(data) - set(_ENTRIES))
    if unknown:
        names = ", ".join(map(repr, unknown))
        raise ValueError(
            f"{path}: unknown entr{'y' if len(unknown) == 1 else 'ies'} {names} "
            f"(expected {', '.join(_ENTRIES)})"
        )
    if "keypoints" not in data:
        raise ValueError(f"{path}: no 'keypoints' entry")
    kp = _numbers(data["keypoints"], f"{path}: keypoints", from_json)
    shape = kp.shape
    kp = kp[None] if kp.ndim == 2 else kp
    if kp.ndim != 3 or kp.shape[1:] != (21, 3) or kp.shape[0] == 0:
        raise ValueError(
            f"{path}: keypoints must have shape (21, 3) or (B, 21, 3) with B >= 1, got {shape}"
        )
    bsz = kp.shape[0]
    for key in ("is_left", "gamma", "scale"):  # null is not an absent entry
        if key in data and data[key] is None:
            raise ValueError(f"{path}: {key}: null (leave the entry out for the default)")
    is_left = data.get("is_left")
    if is_left is not None:
        if from_json:
            check_json_leaves(is_left, f"{path}: is_left", "bool")  # "false" is not a flag
        flags = parse_is_left(is_left, bsz, name=f"{path}: is_left")
        is_left = np.full(bsz, flags) if isinstance(flags, bool) else flags.cpu().numpy()
    gamma = data.get("gamma")
    if gamma is not None:
        gamma = _numbers(gamma, f"{path}: gamma", from_json)
        if bsz == 1 and gamma.shape == (SHAPE_CODE_DIM,):
            gamma = gamma[None]
        if gamma.shape != (bsz, SHAPE_CODE_DIM):
            raise ValueError(
                f"{path}: gamma: expected shape ({bsz}, {SHAPE_CODE_DIM}) (one "
                f"shape code per hand), got {gamma.shape}"
            )
        bad = ~np.isfinite(gamma).all(axis=1)
        if bad.any():
            raise ValueError(
                f"{path}: gamma: non-finite (NaN/inf) values for hand(s) "
                f"{np.flatnonzero(bad)[:10].tolist()}"
            )
    scale = data.get("scale")
    if scale is not None:
        scale = _numbers(scale, f"{path}: scale", from_json).reshape(-1)
        if scale.shape == (1,):
            scale = np.full(bsz, scale[0])
        if scale.shape != (bsz,) or not (np.isfinite(scale) & (scale > 0)).all():
            raise ValueError(
                f"{path}: scale: expected one positive finite number per hand ({bsz}), got "
                f"{data['scale']!r}"
            )
    return {"keypoints": kp, "is_left": is_left, "gamma": gamma, "scale": scale}


def check_output_folder(out: str | Path) -> Path:
    """``out`` as a Path, or a ``ValueError``: an existing file, a file above it, unwritable."""
    out = Path(out)
    if out.exists():
        if not out.is_dir():
            raise ValueError(f"{out}: the output is not a folder (a file of that name exists)")
        probe = out
    else:
        probe = out.parent
        while not probe.exists() and probe != probe.parent:
            probe = probe.parent
        if not probe.is_dir():
            raise ValueError(f"{out}: cannot create the output folder ({probe} is a file)")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise ValueError(f"{out}: the output folder is not writable ({probe})")
    return out


def earlier_outputs(out: str | Path) -> list[str]:
    """The meshes of earlier runs that ``out``'s :data:`MANIFEST` names and that are still
    there: names of the form ``hand_<i>.<format>`` directly in ``out`` (any other name in it is
    ignored). ``[]`` without a manifest; a ``ValueError`` naming it when it is not one."""
    out = Path(out)
    path = out / MANIFEST
    if not path.exists():
        return []
    data = load_json(path, "phrit-infer manifest")
    names = data.get("written") if isinstance(data, dict) else None
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise ValueError(
            f'{path}: not a phrit-infer manifest (expected {{"written": [mesh names]}}); '
            "remove it to reuse the folder"
        )
    return [n for n in dict.fromkeys(names) if _MESH_NAME.fullmatch(n) and (out / n).is_file()]


def check_mesh_format(fmt: str) -> str:
    """``fmt`` (lower case) if trimesh writes a one-triangle mesh as a single file of it."""
    import trimesh

    fmt = str(fmt).lower().lstrip(".")
    tri = trimesh.Trimesh([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], process=False)
    try:
        data = tri.export(file_type=fmt)
    except Exception as err:  # trimesh: ValueError, ImportError (optional deps), ...
        raise ValueError(
            f"--format {fmt!r}: trimesh cannot write meshes in this format "
            f"({type(err).__name__}: {err}); use ply, obj, off, stl or glb"
        ) from None
    if not isinstance(data, bytes | str):
        raise ValueError(
            f"--format {fmt!r}: not a single-file mesh format; use ply, obj, off, stl or glb"
        )
    return fmt


def _write_mesh(path: Path, vertices: np.ndarray, faces: np.ndarray, fmt: str) -> Path:
    """One mesh, written to a temporary name beside ``path`` and renamed."""
    import trimesh

    data = trimesh.Trimesh(vertices, faces, process=False).export(file_type=fmt)
    data = data.encode("utf-8") if isinstance(data, str) else data
    try:
        with atomic_open(path, "wb") as fh:
            fh.write(data)
    except OSError as err:
        reason = err.strerror or str(err)
        raise OSError(f"{path}: cannot write the mesh ({reason})") from err
    return path


def run(
    checkpoint,
    keypoints,
    out,
    resolution: int = 128,
    fmt: str = "ply",
    left: bool = False,
    batch_size: int = 64,
    texture=None,
) -> list[Path]:
    """Reconstruct every hand of ``keypoints`` (a file) and write one mesh per hand.

    All inputs and the output folder are checked first; the hands then go through the layer
    ``batch_size`` at a time. Returns the paths written, ``<out>/hand_<i>.<fmt>`` (with
    ``texture``, an image in the template's UV layout: textured ``glb``, or ``obj`` with
    ``hand_<i>.mtl`` and ``hand_<i>.png``; or a coloured mesh registered to the template:
    ``ply`` / ``obj`` / ``glb`` with vertex colours, :mod:`phrit.layer.texture`); the files
    of an earlier run in ``out`` that are not rewritten are removed (module docstring).
    """
    if int(batch_size) != batch_size or batch_size < 1:
        raise ValueError(f"batch_size: expected an integer >= 1, got {batch_size!r}")
    if int(resolution) != resolution or resolution < MIN_RESOLUTION:
        raise ValueError(f"resolution: expected an integer >= {MIN_RESOLUTION}, got {resolution!r}")
    data = read_keypoints(keypoints)
    kp = data["keypoints"]
    is_left = data["is_left"] if data["is_left"] is not None else np.full(len(kp), bool(left))
    name = f"{keypoints}: keypoints"
    kp64 = torch.as_tensor(kp, dtype=torch.float64)
    validate_keypoints(kp64, name=name, level0_frames="propagate")
    sanity_check_hands(kp64, torch.as_tensor(is_left), name=name)
    checkpoint = Path(checkpoint)
    if not checkpoint.is_file():
        raise FileNotFoundError(f"{checkpoint}: checkpoint not found")
    out = check_output_folder(out)
    fmt = check_mesh_format(fmt)
    image = None
    if texture is not None:
        from phrit.layer.texture import VertexColours, load_texture_source

        image = load_texture_source(texture)
        coloured = isinstance(image, VertexColours)
        allowed = ("ply", "obj", "glb") if coloured else ("obj", "glb")
        if fmt not in allowed:
            kind = "meshes with vertex colours" if coloured else "textured meshes"
            raise ValueError(f"--texture: {kind} are written as {' or '.join(allowed)}, not {fmt}")
    earlier = earlier_outputs(out)

    layer = HandModel.from_checkpoint(checkpoint, resolution=int(resolution))
    faces = {side: layer.faces(side).cpu().numpy() for side in (False, True)}
    gamma = data["gamma"]
    names = [f"hand_{i:04d}.{fmt}" for i in range(len(kp))]
    extras = ()
    if image is not None and fmt == "obj" and not isinstance(image, VertexColours):
        extras = ("mtl", "png")
    names += [f"hand_{i:04d}.{ext}" for i in range(len(kp)) for ext in extras]
    write_json(out / MANIFEST, {"written": list(dict.fromkeys(earlier + names))})
    paths = []
    for start in range(0, len(kp), int(batch_size)):
        chunk = slice(start, start + int(batch_size))
        g = None if gamma is None else torch.as_tensor(gamma[chunk], dtype=layer.dtype)
        side = torch.as_tensor(is_left[chunk])
        with torch.no_grad():
            if data["scale"] is None:
                verts = layer(torch.as_tensor(kp[chunk]), g, is_left=side, sanity_checks=False)
                verts = verts.vertices
            else:  # phrit-fit's global scale (phrit.fitting.scan.scaled_hand)
                from phrit.fitting.scan import scaled_hand

                s = torch.as_tensor(data["scale"][chunk], dtype=layer.dtype)[:, None, None]
                kp_t = torch.as_tensor(kp[chunk], dtype=layer.dtype)
                verts = scaled_hand(layer, kp_t, g, s, is_left=side, sanity_checks=False)
        for i, v in enumerate(verts.cpu().numpy(), start=start):
            if image is None:
                paths.append(_write_mesh(out / names[i], v, faces[bool(is_left[i])], fmt))
                continue
            path = layer.export(out / names[i], verts[i - start], bool(is_left[i]), image)
            paths += [path] + [path.with_suffix(f".{ext}") for ext in extras]
    for name in set(earlier) - set(names):
        (out / name).unlink(missing_ok=True)
    write_json(out / MANIFEST, {"written": names})
    return paths


def _at_least(minimum: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {value}")
        return value

    return parse


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog=PROG, description="PHRIT: keypoints in, hand meshes out.")
    parser.add_argument("--checkpoint", required=True, help="a PHRIT training checkpoint")
    parser.add_argument("--keypoints", required=True, help=".json / .npy / .npz keypoints")
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument(
        "--resolution",
        type=_at_least(MIN_RESOLUTION),
        default=128,
        help="marching-cubes grid (default 128)",
    )
    parser.add_argument("--format", default="ply", help="mesh file type (ply, obj, off, stl, glb)")
    parser.add_argument("--left", action="store_true", help="treat hands as left hands")
    parser.add_argument(
        "--texture",
        help="an image in the template's UV layout (textured obj / glb meshes), or a "
        ".ply/.obj/.off/.glb hand mesh registered to the template (vertex colours: ply/obj/glb)",
    )
    parser.add_argument(
        "--batch-size",
        type=_at_least(1),
        default=64,
        help="hands per forward pass (bounds memory; default 64)",
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    args = parser.parse_args(argv)
    with reported_errors(PROG, debug=args.debug):
        earlier = earlier_outputs(args.out)
        paths = run(
            args.checkpoint,
            args.keypoints,
            args.out,
            args.resolution,
            args.format,
            args.left,
            args.batch_size,
            args.texture,
        )
    from phrit.layer.model import layer_paths

    removed = len(set(earlier) - {p.name for p in paths})
    tail = f"; removed {removed} of an earlier phrit-infer run" if removed else ""
    meshes = sum(p.suffix == paths[0].suffix for p in paths) if paths else 0
    print(f"wrote {meshes} mesh(es) to {args.out}{tail}; {layer_paths()}")


if __name__ == "__main__":
    main()
