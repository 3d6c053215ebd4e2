"""The MANO scans + registrations layout: listing, registration pickles, scan files.

Shape letters: ``V`` registration vertices (778 for real MANO), ``J = 16`` MANO joints,
``S`` betas, ``N`` scan points, ``F`` scan faces.

The layout mirrors the MANO website's archives (folder names as in the archives):

.. code-block:: text

    root/
      handsOnly_SCANS/NN_PPr.ply                          training scans
      handsOnly_REGISTRATIONS_r_lm___POSES/NN_PPr.pkl     their registrations ("mano_poses_v1_0")
      handsOnly_testDataset_SCANS/NN_PPr.ply              test scans (unseen subjects & poses)
      handsOnly_testDataset_REGISTRATIONS/NN_PPr.pkl      test registrations (or NN_PPr.ply)

``NN`` is the subject, ``PP`` the pose, ``r`` the right hand (``l``: left). A registration
pickle holds ``pose (48,)`` (the full axis-angle pose; with ``ncomps`` > 0 MANO stores
``3 + ncomps`` PCA values instead), ``betas (S,)`` (10 for MANO), ``trans (3,)``, ``v (V, 3)``,
``J_transformed (16, 3)``, ``ncomps`` (0 = full pose space) and ``model_name``
(``'MANO_RIGHT.pkl'``) -- the keys of the real ``mano_poses_v1_0`` files, in metres. Real
registrations are Python-2 pickles and may hold chumpy objects: they are read with the
restricted unpickler of :mod:`phrit.formats.mano_model` (no chumpy, no arbitrary code).

Choices:

* The real test set ships its registrations as meshes (``.ply``); such a registration reads as
  a :class:`Registration` with ``v`` only (``pose``, ``betas``, ``trans``, ``J_transformed``,
  ``ncomps`` None). A ``.pkl`` beside the scan takes precedence over a ``.ply``.
* :func:`list_mano_scans` lists right hands (``sides=("r",)``) by default. Left registrations
  in the real training archive are *mirrored* to right hands under other file names; they are
  not paired automatically.
* A scan without a registration is an error naming the scan and the paths looked for; a
  registration without a scan is a warning naming it (the real archive may hold such files).
  Records are sorted by (subject, pose, side).
* A layout may carry a manifest, ``root/manifest.json`` (:func:`write_manifest`; the open hand
  world writes one), listing every scan and registration of each split. With a manifest the
  listing is exactly the manifest's: a listed file that is missing is a
  :class:`MissingLayoutFileError` naming it and the manifest (so a world with a scan deleted
  does not silently train on the rest), and a scan or registration in the folders that the
  manifest does not list is a ``ValueError`` naming it.
* :class:`Registration` is a read-only mapping of its non-None fields, so it can be passed to
  ``phrit.mano.ManoLayer.forward_registration`` directly.
"""

from __future__ import annotations

import json
import os
import pickle
import re
import warnings
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from phrit.conventions import NUM_MANO_JOINTS
from phrit.formats._checks import as_array, as_vector, atomic_open, load_json, require_dir
from phrit.formats.mano_model import load_pickle
from phrit.formats.ply import PlyMesh, read_ply, write_ply

__all__ = [
    "MANIFEST_NAME",
    "REGISTRATION_DIRS",
    "SCAN_DIRS",
    "MissingLayoutFileError",
    "Registration",
    "ScanRecord",
    "list_mano_scans",
    "read_registration",
    "read_scan",
    "registration_path",
    "scan_path",
    "write_manifest",
    "write_registration",
    "write_scan",
]

SCAN_DIRS = {"train": "handsOnly_SCANS", "test": "handsOnly_testDataset_SCANS"}
REGISTRATION_DIRS = {
    "train": "handsOnly_REGISTRATIONS_r_lm___POSES",
    "test": "handsOnly_testDataset_REGISTRATIONS",
}
_SCAN_NAME = re.compile(r"^(?P<subject>\d+)_(?P<pose>\d+)(?P<side>[rl])\.ply$")
_REG_NAME = re.compile(r"^(?P<subject>\d+)_(?P<pose>\d+)(?P<side>[rl])\.(pkl|ply)$")
MANIFEST_NAME = "manifest.json"
_MANIFEST_FORMAT = "phrit-mano-scans"


class MissingLayoutFileError(FileNotFoundError, ValueError):
    """A file the layout needs (a scan's registration, a file its manifest lists) is missing."""


def _check_split(split: str) -> str:
    if split not in SCAN_DIRS:
        raise ValueError(f"split: expected one of {sorted(SCAN_DIRS)}, got {split!r}")
    return split


def _stem(subject: int, pose: int, side: str) -> str:
    if side not in ("r", "l"):
        raise ValueError(f"side: expected 'r' or 'l', got {side!r}")
    if subject < 0 or pose < 0:
        raise ValueError(f"subject / pose ids must be >= 0, got {subject}, {pose}")
    return f"{subject:02d}_{pose:02d}{side}"


def scan_path(
    root: str | os.PathLike, split: str, subject: int, pose: int, side: str = "r"
) -> Path:
    """``root/<scan folder of split>/NN_PPr.ply``."""
    return Path(root) / SCAN_DIRS[_check_split(split)] / f"{_stem(subject, pose, side)}.ply"


def registration_path(
    root: str | os.PathLike, split: str, subject: int, pose: int, side: str = "r"
) -> Path:
    """``root/<registration folder of split>/NN_PPr.pkl``."""
    folder = REGISTRATION_DIRS[_check_split(split)]
    return Path(root) / folder / f"{_stem(subject, pose, side)}.pkl"


@dataclass(frozen=True)
class ScanRecord:
    """One scan of the layout: ids, side, and its two files."""

    subject: int
    pose: int
    side: str
    scan_path: Path
    registration_path: Path

    @property
    def name(self) -> str:
        return self.scan_path.stem


@dataclass(eq=False)
class Registration(Mapping):
    """A MANO registration (metres). Mapping of its non-None fields (see module doc).

    Attributes:
        v: (V, 3) registered vertices.
        pose: (48,) full axis-angle pose (or (3 + ncomps,) PCA form), or None.
        betas: (S,) shape coefficients, or None.
        trans: (3,) translation, or None.
        J_transformed: (16, 3) posed joints, or None.
        ncomps: 0 for the full pose space, else the PCA size; None for a mesh registration.
        model_name: e.g. ``'MANO_RIGHT.pkl'``, or None.
    """

    v: np.ndarray
    pose: np.ndarray | None = None
    betas: np.ndarray | None = None
    trans: np.ndarray | None = None
    J_transformed: np.ndarray | None = None
    ncomps: int | None = None
    model_name: str | None = None

    def __post_init__(self) -> None:
        self.validate("Registration")

    def validate(self, where: str) -> None:
        """Coerce and check every field; errors start with ``where`` and name the field."""
        self.v = as_array(self.v, f"{where}: v", (None, 3))
        params = (self.pose, self.betas, self.trans, self.J_transformed, self.ncomps)
        if all(x is None for x in params):
            return
        missing = [f.name for f, x in zip(fields(self)[1:6], params, strict=True) if x is None]
        if missing:
            raise ValueError(f"{where}: a parametric registration needs {missing} too")
        ncomps = int(as_vector(self.ncomps, f"{where}: ncomps", 1, kind="int")[0])
        if ncomps < 0:
            raise ValueError(f"{where}: ncomps must be >= 0, got {ncomps}")
        self.ncomps = ncomps
        npose = 3 * NUM_MANO_JOINTS if ncomps == 0 else 3 + ncomps
        self.pose = as_vector(self.pose, f"{where}: pose", npose)
        self.betas = as_vector(self.betas, f"{where}: betas")
        if self.betas.size == 0:
            raise ValueError(f"{where}: betas is empty")
        self.trans = as_vector(self.trans, f"{where}: trans", 3)
        self.J_transformed = as_array(
            self.J_transformed, f"{where}: J_transformed", (NUM_MANO_JOINTS, 3)
        )
        if self.model_name is not None:
            if isinstance(self.model_name, bytes):
                self.model_name = self.model_name.decode("latin-1")
            if not isinstance(self.model_name, str):
                raise ValueError(f"{where}: model_name must be a string")

    def _items(self) -> dict[str, Any]:
        return {
            f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) is not None
        }

    def __getitem__(self, key: str) -> Any:
        items = self._items()
        if key not in items:
            raise KeyError(key)
        return items[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._items())

    def __len__(self) -> int:
        return len(self._items())

    @property
    def is_parametric(self) -> bool:
        return self.pose is not None


def read_registration(path: str | os.PathLike) -> Registration:
    """Read a registration ``.pkl`` (restricted unpickler) or a registration mesh ``.ply``.

    Raises:
        FileNotFoundError: no such file.
        ValueError: not a dict, missing key, wrong shape; the message names file and key.
    """
    p = Path(path)
    if p.suffix.lower() == ".ply":
        mesh = read_ply(p)
        reg = Registration.__new__(Registration)
        reg.v, reg.pose, reg.betas, reg.trans = mesh.vertices, None, None, None
        reg.J_transformed, reg.ncomps, reg.model_name = None, None, None
        reg.validate(str(p))
        return reg
    raw = load_pickle(p, "MANO registration file")
    if not isinstance(raw, dict):
        raise ValueError(f"{p}: expected a dict of registration fields, got {type(raw).__name__}")
    missing = [
        k for k in ("pose", "betas", "trans", "v", "J_transformed", "ncomps") if k not in raw
    ]
    if missing:
        raise ValueError(f"{p}: missing registration key(s) {missing}")
    reg = Registration.__new__(Registration)
    reg.v, reg.pose, reg.betas, reg.trans = raw["v"], raw["pose"], raw["betas"], raw["trans"]
    reg.J_transformed, reg.ncomps = raw["J_transformed"], raw["ncomps"]
    reg.model_name = raw.get("model_name")
    reg.validate(str(p))
    return reg


def write_registration(path: str | os.PathLike, reg: Registration | Mapping) -> Path:
    """Write a parametric registration as a protocol-2 pickle of numpy arrays, atomically.

    ``reg`` is a :class:`Registration` or a mapping with ``pose, betas, trans, v,
    J_transformed`` (e.g. ``ManoFit.registrations()[i]``); ``ncomps`` defaults to 0 and
    ``model_name`` to ``'MANO_RIGHT.pkl'``.
    """
    if not isinstance(reg, Registration):
        if not isinstance(reg, Mapping):
            raise ValueError(f"write_registration: expected a Registration or mapping, got {reg!r}")
        missing = [k for k in ("pose", "betas", "trans", "v", "J_transformed") if k not in reg]
        if missing:
            raise ValueError(f"write_registration({path}): missing key(s) {missing}")
        reg = Registration(
            v=reg["v"],
            pose=reg["pose"],
            betas=reg["betas"],
            trans=reg["trans"],
            J_transformed=reg["J_transformed"],
            ncomps=reg.get("ncomps", 0),
            model_name=reg.get("model_name", "MANO_RIGHT.pkl"),
        )
    reg.validate(f"write_registration({path})")
    if not reg.is_parametric:
        raise ValueError(f"write_registration({path}): a mesh-only registration is a .ply mesh")
    obj = {
        "ncomps": int(reg.ncomps),
        "pose": reg.pose,
        "betas": reg.betas,
        "trans": reg.trans,
        "model_name": reg.model_name or "MANO_RIGHT.pkl",
        "v": reg.v,
        "J_transformed": reg.J_transformed,
    }
    with atomic_open(path, "wb") as fh:
        pickle.dump(obj, fh, protocol=2)
    return Path(path)


def read_scan(path: str | os.PathLike) -> PlyMesh:
    """Read a scan (PLY points, optional normals and faces), metres."""
    return read_ply(path)


def write_scan(
    path: str | os.PathLike,
    points: np.ndarray,
    normals: np.ndarray | None = None,
    faces: np.ndarray | None = None,
    binary: bool = True,
) -> Path:
    """Write a scan: (N, 3) points (metres), optional (N, 3) normals, optional (F, 3) faces."""
    return write_ply(path, points, faces=faces, normals=normals, binary=binary)


def _from_folders(root: Path, split: str, sides: tuple[str, ...]) -> list[ScanRecord]:
    """Every scan of the split's folder with its registration (no manifest)."""
    scan_dir = require_dir(root / SCAN_DIRS[split], f"MANO {split} scan folder")
    reg_dir = root / REGISTRATION_DIRS[split]
    records = []
    for entry in scan_dir.iterdir():
        m = _SCAN_NAME.match(entry.name)
        if m is None or m["side"] not in sides or not entry.is_file():
            continue
        stem = entry.stem
        candidates = [reg_dir / f"{stem}.pkl", reg_dir / f"{stem}.ply"]
        reg = next((c for c in candidates if c.is_file()), None)
        if reg is None:
            raise MissingLayoutFileError(
                f"scan {entry} has no registration (looked for {candidates[0]} and "
                f"{candidates[1].name})"
            )
        records.append(ScanRecord(int(m["subject"]), int(m["pose"]), m["side"], entry, reg))
    if reg_dir.is_dir():
        scans = {r.name for r in records}
        orphans = sorted(
            e.name
            for e in reg_dir.iterdir()
            if (m := _REG_NAME.match(e.name)) and m["side"] in sides and e.stem not in scans
        )
        if orphans:
            more = f" and {len(orphans) - 5} more" if len(orphans) > 5 else ""
            warnings.warn(
                f"{reg_dir}: registration(s) {', '.join(orphans[:5])}{more} has no scan in "
                f"{scan_dir}; not listed",
                stacklevel=3,
            )
    return records


def _manifest_entries(path: Path, split: str) -> list[tuple[str, str]] | None:
    """The (scan, registration) relative paths a manifest lists for ``split``; checked."""
    doc = load_json(path, "MANO layout manifest")
    if not (
        isinstance(doc, dict)
        and doc.get("format") == _MANIFEST_FORMAT
        and doc.get("version") == 1
        and isinstance(doc.get("splits"), dict)
    ):
        raise ValueError(
            f"{path}: not a MANO layout manifest (want an object with format "
            f"{_MANIFEST_FORMAT!r}, version 1 and 'splits')"
        )
    entries = doc["splits"].get(split)
    if entries is None:
        return None
    if not isinstance(entries, list):
        raise ValueError(f"{path}: splits.{split} must be a list")
    out = []
    for i, e in enumerate(entries):
        where = f"{path}: splits.{split}[{i}]"
        if not (isinstance(e, dict) and set(e) == {"scan", "registration"}):
            raise ValueError(f"{where}: expected an object with 'scan' and 'registration'")
        scan, reg = e["scan"], e["registration"]
        folder, _, name = scan.partition("/") if isinstance(scan, str) else ("", "", "")
        rfolder, _, rname = reg.partition("/") if isinstance(reg, str) else ("", "", "")
        if (
            folder != SCAN_DIRS[split]
            or not _SCAN_NAME.match(name)
            or rfolder != REGISTRATION_DIRS[split]
            or not _REG_NAME.match(rname)
            or Path(rname).stem != Path(name).stem
        ):
            raise ValueError(
                f"{where}: expected {SCAN_DIRS[split]}/NN_PPr.ply and its registration "
                f"{REGISTRATION_DIRS[split]}/NN_PPr.pkl (or .ply), got {scan!r}, {reg!r}"
            )
        out.append((scan, reg))
    return out


def _from_manifest(root: Path, split: str, sides: tuple[str, ...], path: Path) -> list[ScanRecord]:
    scan_dir = require_dir(root / SCAN_DIRS[split], f"MANO {split} scan folder")
    entries = _manifest_entries(path, split)
    if entries is None:
        raise ValueError(f"{path}: lists no {split!r} split, but {scan_dir} exists")
    records, listed = [], set()
    for scan_rel, reg_rel in entries:
        scan, reg = root / scan_rel, root / reg_rel
        listed |= {scan.name, reg.name}
        m = _SCAN_NAME.match(scan.name)
        if m["side"] not in sides:
            continue
        for what, p in (("scan", scan), ("registration", reg)):
            if not p.is_file():
                raise MissingLayoutFileError(
                    f"{path} lists {what} {p}, but it is missing (the layout is incomplete: "
                    "restore it or rebuild the world)"
                )
        records.append(ScanRecord(int(m["subject"]), int(m["pose"]), m["side"], scan, reg))
    for folder, pattern in ((scan_dir, _SCAN_NAME), (root / REGISTRATION_DIRS[split], _REG_NAME)):
        if not folder.is_dir():
            continue
        for e in sorted(folder.iterdir()):
            m = pattern.match(e.name)
            if m and m["side"] in sides and e.name not in listed:
                raise ValueError(
                    f"{e} is not in {path} (added after the layout was written? remove it or "
                    "rewrite the manifest)"
                )
    return records


def list_mano_scans(
    root: str | os.PathLike, split: str, sides: tuple[str, ...] = ("r",)
) -> list[ScanRecord]:
    """Every scan of ``split`` (``'train'`` / ``'test'``) with its registration, sorted.

    With a manifest (``root/manifest.json``, module docstring) exactly the scans it lists.

    Raises:
        FileNotFoundError: the split's scan folder is missing; :class:`MissingLayoutFileError`
            (also a ``ValueError``): a scan's registration, or a file the manifest lists.
        ValueError: unknown split / side; a malformed manifest; a scan or registration the
            manifest does not list.
    """
    _check_split(split)
    bad = [s for s in sides if s not in ("r", "l")]
    if bad:
        raise ValueError(f"sides: expected 'r' and/or 'l', got {bad}")
    root = Path(root)
    manifest = root / MANIFEST_NAME
    if manifest.is_file():
        records = _from_manifest(root, split, tuple(sides), manifest)
    else:
        records = _from_folders(root, split, tuple(sides))
    records.sort(key=lambda r: (r.subject, r.pose, r.side))
    return records


def write_manifest(root: str | os.PathLike) -> Path:
    """Write ``root/manifest.json``: every scan (both sides) of each split folder present,
    with its registration, as the folders hold them now; atomically. Returns its path."""
    root = Path(root)
    splits = {}
    for split, folder in SCAN_DIRS.items():
        if (root / folder).is_dir():
            recs = sorted(
                _from_folders(root, split, ("r", "l")), key=lambda r: (r.subject, r.pose, r.side)
            )
            splits[split] = [
                {
                    "scan": r.scan_path.relative_to(root).as_posix(),
                    "registration": r.registration_path.relative_to(root).as_posix(),
                }
                for r in recs
            ]
    doc = {"format": _MANIFEST_FORMAT, "version": 1, "splits": splits}
    path = root / MANIFEST_NAME
    with atomic_open(path, "w") as fh:
        fh.write(json.dumps(doc, indent=1) + "\n")
    return path
