"""The point-cloud benchmark (paper §4.3, the MANO-test-set table) on MANO-layout test scans.

``python -m phrit.benchmarks.pointcloud [size=cpu|paper] [bench_dir=...] [out=...]`` (Hydra,
``conf/pointcloud.yaml``; ``make bench-pointcloud`` trains what is missing first). Its sizes
(scans, mesh resolutions, steps, device) are the ``pointcloud`` block of that config for
``size=cpu`` and ``conf/size_task/pointcloud_paper.yaml`` for ``size=paper``, which also
points ``paths.world`` at the full-size world (``conf/size/paper.yaml``): one place for the
sizes of every benchmark.

Every method is fitted to every test scan by the protocol of :mod:`phrit.fitting.scan` (the same
points, trimming, data terms and steps for all) and scored by the same code:

* ``lbs`` -- the MANO-format LBS model fitted to the scan alone (pose, betas, translation);
* ``lbs_registration`` -- the scan's own registration (a reference: fitted by the layout's
  maker, on the world with vertex correspondence to the true hand);
* ``phrit_registration`` -- PHRIT, keypoints from the registration, then keypoints and γ fitted
  (*registration-given* track, closest to the paper);
* ``phrit_scan`` -- PHRIT from the scan alone, keypoints from the fitted LBS model, then refined
  (*scan-only* track);
* ``nasa``, ``halo``, ``halo_kp`` -- the skeleton-driven benchmark's occupancy networks
  (``<bench-dir>/{nasa,halo,halo_kp}``, where trained), driven by the fitted LBS model's bone
  transformations / keypoints. They have no shape code: nothing else is fitted;
* ``igr`` -- a model-free reference: an SDF MLP fitted to this one scan alone (IGR-style:
  ``|f|`` and ``‖∇f − n‖`` on the scan, eikonal term around it; geometric initialisation),
  meshed by marching cubes. It knows nothing of hands and is not a hand model.

The paper's VolSDF, NARF and LISA rows (and its MANO, NASA and PHRIT rows on the real MANO test
set) are printed under the table as *reported, not reproduced*.

Metrics (mm; :func:`phrit.benchmarks.metrics.pointcloud_metrics`): V2V and V2S, reconstruction ->
scan and scan -> reconstruction (the paper's protocol), and where the layout has the true surfaces
(``<world>/truth/test/<scan>.ply``, the open world) V2S both ways against them; a diagnostic
V2S r→s over only the vertices on the scanned side of the scan's wrist cut (:func:`wrist_cut`:
the plane across the registration's wrist → middle-MCP axis through the scan's last point)
with the share of vertices past it -- a closed model's forearm stub beyond the cut counts in
the paper's r→s although no scan could explain it; each method's
vertex count (nearest-vertex V2V rewards dense meshes) and seconds per scan (wall clock of the
method's own work: the LBS fit that places the skeleton for the scan-only PHRIT track and for
NASA / HALO is counted in the ``lbs`` row only). Written to ``--out``:
``pointcloud_rows.jsonl`` (one JSON row per method and scan, appended as they finish),
``pointcloud_metrics.json`` (summary + rows),
``pointcloud_table.md`` and ``pointcloud_figure.png`` (scan | LBS fit | PHRIT fit, the fits
coloured by each vertex's distance to the scan surface).

A method that fails on a scan (a fit that explains too little of it, an occupancy field without
surface) gets a row with ``failed`` and no metrics; the table counts them.

Every row records what made it (``provenance``): the SHA-256 of the PHRIT checkpoint's bytes,
of the world's MANO model and of the scan's files (scan, registration, true surface), the
resolved world and ``bench_dir``, the sizes and the fitting protocol's settings, and for NASA /
HALO the SHA-256 of their own checkpoint. Resuming (``resume=true``, the default): a row
already in ``pointcloud_rows.jsonl`` is kept when this run would make it the same way, and
every other (method, scan) pair is fitted -- a missing one, or one whose row was made by other
weights, inputs or sizes (refitted, with one log line naming what differs) -- so an
interrupted run, or one with ``methods=[...]`` a subset, is completed by running the same
command again. The LBS fit of a scan is redone (seeded: the same fit) whenever another of its
rows is fitted, since every other method uses its outlier trimming and skeleton.
``resume=false`` empties the rows file (and removes the summary, table and figure) before it
fits anything, so a run killed early leaves no rows for the next to adopt.
``pointcloud_run.json`` records the current run's provenance and checkpoint path. One run at a
time writes to an ``out``: the run holds its lock (:mod:`phrit.training.run_dir`), and a second run
into it stops with a one-line error naming the folder and the holder's pid.
The figure's meshes are kept as ``meshes/<scan>_<method>.npz``, with their row's provenance.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import logging
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from phrit.benchmarks.metrics import closest_points_on_mesh, pointcloud_metrics, truth_metrics
from phrit.conventions import MM_PER_M
from phrit.fitting.scan import (
    START_POSES,
    Scan,
    ScanFitConfig,
    ScanFitWarning,
    fit_lbs,
    fit_phrit,
    fit_quality,
    load_scan,
    registration_keypoints,
)
from phrit.training.run_dir import LOCK_NAME, RunDirInUse, claim_run_dir, release_run_dir
from phrit.util.atomic import savez, write_json, write_text
from phrit.util.digest import sha256_file

log = logging.getLogger("phrit.benchmarks.pointcloud")

METRICS = (
    "v2v_recon_to_scan_mm",
    "v2s_recon_to_scan_mm",
    "v2v_scan_to_recon_mm",
    "v2s_scan_to_recon_mm",
)
TRUTH_METRICS = ("v2s_recon_to_true_mm", "v2s_true_to_recon_mm")
#: V2S r→s over the vertices on the scanned side of the scan's wrist cut (:func:`wrist_cut`),
#: and the share of vertices past it (a reconstruction's forearm stub the scan never covers).
CUT_METRICS = ("v2s_recon_to_scan_in_cut_mm", "past_cut")
#: Dense correspondence on the open world (:func:`phrit.benchmarks.metrics.correspondence_error`):
#: each vertex against the true hand at its template location (PHRIT: its output vertices'
#: ``HandModel.correspondence()``; the LBS fit and registration: their own vertices'), the
#: mean and 95th percentile over the vertices, mm; the methods without a template
#: (NASA, HALO, the per-scan SDF) have none.
CORR_METRICS = ("corr_mean_mm", "corr_p95_mm")
LABELS = {
    "lbs": ("MANO-format LBS fit", "scan alone: pose, betas, translation"),
    "lbs_registration": ("LBS registration (given, reference)", "the scan's registration"),
    "phrit_registration": ("PHRIT, registration-given", "registration keypoints; kp + γ fitted"),
    "phrit_scan": ("PHRIT, scan-only", "LBS-fit keypoints; kp + γ fitted"),
    "nasa": ("NASA", "LBS-fit bone transformations (no shape code)"),
    "halo": ("HALO", "LBS-fit bone transformations (no shape code)"),
    "halo_kp": ("HALO (keypoints)", "LBS-fit keypoints (no shape code)"),
    "igr": ("per-scan SDF fit (IGR-style; reference, not a hand model)", "this scan only"),
}
#: The paper's table (real MANO test set): V2V r→s, V2S r→s, V2V s→r, V2S s→r (mm).
PAPER = {
    "MANO": (3.14, 2.92, 3.90, 1.57),
    "VolSDF": (3.69, 2.22, 2.37, 2.23),
    "NASA": (5.31, 3.80, 2.57, 2.33),
    "NARF": (4.02, 2.69, 2.11, 2.06),
    "LISA-im": (3.09, 1.96, 1.19, 1.13),
    "LISA-geom": (0.36, 0.16, 0.81, 0.26),
    "LISA-full": (1.45, 0.64, 0.64, 0.58),
    "PHRIT": (0.37, 0.27, 0.37, 0.31),
}
#: The size keys of the config's ``pointcloud`` block (conf/pointcloud.yaml).
SIZE_KEYS = (
    "scans",
    "resolution",
    "fit_resolution",
    "steps",
    "start_poses",
    "placement_candidates",
    "igr_steps",
    "igr_resolution",
    "occupancy_resolution",
    "device",
)
OCCUPANCY = ("nasa", "halo", "halo_kp")
ROWS_NAME = "pointcloud_rows.jsonl"
#: What a ``resume=false`` run removes before it fits anything (with the rows).
SUMMARY_NAMES = ("pointcloud_metrics.json", "pointcloud_table.md", "pointcloud_figure.png")


# --------------------------------------------------------------------------------------------
# The model-free reference: an SDF fitted to one scan (IGR-style)
# --------------------------------------------------------------------------------------------
class _SdfMlp(torch.nn.Module):
    """A softplus MLP with the geometric (sphere) initialisation of SAL / IGR."""

    def __init__(self, hidden: int = 128, layers: int = 4, radius: float = 0.5) -> None:
        super().__init__()
        dims = [3] + [hidden] * layers + [1]
        self.lins = torch.nn.ModuleList(
            torch.nn.Linear(a, b) for a, b in zip(dims, dims[1:], strict=False)
        )
        for i, lin in enumerate(self.lins):
            if i == len(self.lins) - 1:
                torch.nn.init.normal_(lin.weight, mean=np.sqrt(np.pi) / np.sqrt(dims[i]), std=1e-4)
                torch.nn.init.constant_(lin.bias, -radius)
            else:
                torch.nn.init.normal_(lin.weight, 0.0, np.sqrt(2) / np.sqrt(dims[i + 1]))
                torch.nn.init.zeros_(lin.bias)
        self.act = torch.nn.Softplus(beta=100)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for lin in self.lins[:-1]:
            x = self.act(lin(x))
        return self.lins[-1](x)[..., 0]


def fit_igr(
    scan: Scan, steps: int, resolution: int, seed: int = 0, device: str = "cpu", batch: int = 2048
) -> tuple[np.ndarray, np.ndarray]:
    """Mesh (V, 3), (F, 3) of an SDF MLP fitted to the scan's inliers alone (normalised to
    the unit ball around their centroid): ``|f| + ‖∇f − n‖`` on the scan, ``0.1 (‖∇f‖ − 1)²``
    at jittered (local σ) and uniform points; Adam 5e-3 decayed to 10 %."""
    from phrit.layer.mesh import extract_mesh

    gen = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    pts = scan.points[scan.inlier] if scan.inlier is not None else scan.points
    nrm = scan.normals[scan.inlier] if scan.inlier is not None else scan.normals
    centre, radius = pts.mean(0), float(np.linalg.norm(pts - pts.mean(0), axis=1).max())
    p = torch.as_tensor((pts - centre) / radius, dtype=torch.float32, device=device)
    n = torch.as_tensor(nrm, dtype=torch.float32, device=device)
    net = _SdfMlp().to(device)
    optim = torch.optim.Adam(net.parameters(), lr=5e-3)
    sched = torch.optim.lr_scheduler.LambdaLR(optim, lambda i: 0.1 ** (i / max(steps, 1)))
    for _ in range(steps):
        idx = torch.randint(0, len(p), (batch,), generator=gen).to(device)
        x = p[idx]
        near = x + 0.02 * torch.randn(x.shape, generator=gen).to(device)
        box = torch.rand((batch // 4, 3), generator=gen).to(device) * 2.4 - 1.2
        q = torch.cat([x, near, box]).requires_grad_(True)
        f = net(q)
        (grad,) = torch.autograd.grad(f.sum(), q, create_graph=True)
        b = len(x)
        loss = (
            f[:b].abs().mean()
            + (grad[:b] - n[idx]).norm(dim=-1).mean()
            + 0.1 * ((grad[b:].norm(dim=-1) - 1) ** 2).mean()
        )
        optim.zero_grad()
        loss.backward()
        optim.step()
        sched.step()
    net.eval()
    lo, hi = (pts.min(0) - centre) / radius - 0.05, (pts.max(0) - centre) / radius + 0.05
    v, f = extract_mesh(net, lo, hi, resolution, device=device)
    return v * radius + centre, f


# --------------------------------------------------------------------------------------------
# The benchmark
# --------------------------------------------------------------------------------------------
def wrist_cut(scan_points: np.ndarray, keypoints: np.ndarray) -> tuple[np.ndarray, float]:
    """The scan's wrist cut: ``(axis (3,), offset)`` with ``axis`` the unit wrist → middle-MCP
    direction of ``keypoints (21, 3)`` (OpenPose order) and ``offset`` the lowest ``x · axis``
    of the scan's points, so ``x · axis >= offset`` is the side of the cut the scan covers."""
    axis = np.asarray(keypoints[9], dtype=np.float64) - np.asarray(keypoints[0], dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    return axis, float((np.asarray(scan_points, dtype=np.float64) @ axis).min())


def _row_metrics(v: np.ndarray, f: np.ndarray, scan: Scan, truth, cut=None) -> dict:
    m = pointcloud_metrics(v, f, scan.points, scan.faces)
    row = {k: float(m[k]) for k in METRICS if k in m}
    if cut is not None and scan.faces is not None:  # r→s over what the scan could have seen
        axis, offset = cut
        kept = np.asarray(v, dtype=np.float64) @ axis >= offset
        d = closest_points_on_mesh(np.asarray(v)[kept], scan.points, scan.faces)[0]
        row["v2s_recon_to_scan_in_cut_mm"] = float(d.mean() * MM_PER_M)
        row["past_cut"] = float(1.0 - kept.mean())
    if truth is not None:
        row.update(truth_metrics(v, f, *truth))
    return row


def _occupancy_checkpoints(bench_dir: Path | None, wanted=OCCUPANCY) -> dict[str, Path]:
    """The checkpoints of NASA / HALO / HALO (keypoints) -- those of them ``wanted`` -- from the
    finished runs under ``bench_dir`` (a run is finished when its ``metrics.json`` is there, as
    ``make bench-yt3d`` marks it: a training still running has a ``last.ckpt`` too)."""
    out = {}
    for name in (n for n in OCCUPANCY if n in wanted):
        run_dir = None if bench_dir is None else bench_dir / name
        ckpt = None if run_dir is None else run_dir / "checkpoints" / "last.ckpt"
        if ckpt is not None and ckpt.is_file() and (run_dir / "metrics.json").is_file():
            out[name] = ckpt
        else:
            log.warning("%s: no finished run under %s; its rows are skipped", name, bench_dir)
    return out


def _files_sha256(paths: list[Path]) -> str:
    """One SHA-256 over the files' digests in order (a missing file counts as missing)."""
    digest = hashlib.sha256()
    for path in paths:
        digest.update(f"{sha256_file(path) if path.is_file() else 'missing'}\n".encode())
    return digest.hexdigest()


def _differences(made: dict, wanted: dict) -> set[str]:
    """The keys of two provenance dicts whose values differ (``sizes.steps`` inside a dict)."""
    keys = set()
    for k in {*made, *wanted}:
        a, b = made.get(k), wanted.get(k)
        if isinstance(a, dict) and isinstance(b, dict):
            keys |= {f"{k}.{sub}" for sub in {*a, *b} if a.get(sub) != b.get(sub)}
        elif a != b:
            keys.add(k)
    return keys


def _stale_rows(rows: list[dict], provenance, methods: list[str], scans: set[str]) -> list[dict]:
    """The rows of ``methods`` x ``scans`` whose recorded provenance is not
    ``provenance(method, scan)`` (what this run would record); one log line says what differs.
    The rows of other methods and scans are not this run's to reuse and are not checked."""
    stale, why = [], set()
    for row in rows:
        if row["method"] not in methods or row["scan"] not in scans:
            continue
        made, wanted = row.get("provenance"), provenance(row["method"], row["scan"])
        if not isinstance(made, dict):
            stale.append(row)
            why.add("provenance (none recorded)")
        elif made != wanted:
            stale.append(row)
            why |= _differences(made, wanted)
    if stale:
        log.warning(
            "%d kept row(s) were made with other %s; they are refitted",
            len(stale),
            ", ".join(sorted(why)),
        )
    return stale


@contextlib.contextmanager
def _out_lock(out: Path):
    """Hold ``out``'s run-folder lock (:func:`phrit.training.run_dir.claim_run_dir`; created if
    missing) for the block. Raises :class:`~phrit.training.run_dir.RunDirInUse` naming the folder
    and the holder's pid when another live process holds it."""
    try:
        took = claim_run_dir(out)
    except RunDirInUse:
        holder = (out / LOCK_NAME).read_text(errors="replace").strip()
        who = f" (pid {holder})" if holder.isdigit() else ""
        raise RunDirInUse(
            f"{out.resolve()}: another point-cloud benchmark run{who} is writing to this "
            "folder; wait for it to end or give this run another out="
        ) from None
    try:
        yield
    finally:
        if took:
            release_run_dir(out)


def _kept_mesh(path: Path, provenance: dict | None) -> tuple[np.ndarray, np.ndarray] | None:
    """The mesh ``(V, 3), (F, 3)`` kept at ``path`` when it was made with ``provenance``
    (its row's), else None."""
    if provenance is None or not path.is_file():
        return None
    with np.load(path) as z:
        if "provenance" not in z or json.loads(str(z["provenance"])) != provenance:
            return None
        return z["vertices"], z["faces"]


def check_sizes(sizes) -> dict:
    """The ``pointcloud`` size block as a plain dict (every :data:`SIZE_KEYS` key, no other);
    ``device: cuda`` falls back to ``cpu`` where there is no GPU."""
    given = dict(sizes)
    missing = [k for k in SIZE_KEYS if k not in given]
    extra = sorted(set(given) - set(SIZE_KEYS))
    if missing or extra:
        raise ValueError(f"pointcloud sizes: missing {missing}, unknown {extra}")
    given["start_poses"] = [str(p) for p in given["start_poses"]]  # a Hydra list: JSON rows
    unknown = [p for p in given["start_poses"] if p not in START_POSES]
    if unknown or not given["start_poses"]:
        raise ValueError(
            f"pointcloud.start_poses {given['start_poses']}: each one of {', '.join(START_POSES)}"
        )
    if given["device"] == "cuda" and not torch.cuda.is_available():
        log.warning("pointcloud.device=cuda but no GPU: running on the CPU")
        given["device"] = "cpu"
    return given


def _read_rows(path: Path) -> list[dict]:
    rows = []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError as err:
            raise ValueError(f"{path}: line {lineno}: not JSON ({err}); resume=false") from None
        if not isinstance(row, dict) or "method" not in row or "scan" not in row:
            raise ValueError(f"{path}: line {lineno}: not a (method, scan) row; resume=false")
        rows.append(row)
    return rows


def _start_rows(out: Path, run_info: dict, resume: bool) -> list[dict]:
    """The rows already in ``out`` (``resume``), or none: then the rows file is emptied
    (atomically) and the previous summary removed before anything is fitted. Writes
    ``run_info`` to ``pointcloud_run.json``."""
    rows_path = out / ROWS_NAME
    if resume and rows_path.is_file():
        rows = _read_rows(rows_path)
    else:
        rows = []
        write_text(rows_path, "")
        for name in SUMMARY_NAMES:
            (out / name).unlink(missing_ok=True)
    write_json(out / "pointcloud_run.json", run_info, indent=2)
    return rows


def run(
    world: Path,
    out: Path,
    checkpoint: Path,
    bench_dir: Path | None,
    sizes: dict,
    methods: list[str] | None = None,
    figure_scans: int = 3,
    resume: bool = True,
) -> dict:
    """Fit and score every method on the test scans under ``world/scans``; write the outputs.

    ``sizes``: the config's ``pointcloud`` block (:data:`SIZE_KEYS`); ``resume``: keep the
    rows already in ``out`` (see the module docstring)."""
    from phrit.formats.mano_scans import list_mano_scans

    s = check_sizes(sizes)
    wanted = list(methods) if methods else list(LABELS)
    unknown = sorted(set(wanted) - set(LABELS))
    if unknown:
        raise ValueError(f"methods: unknown {unknown} (known: {list(LABELS)})")
    records = list_mano_scans(world / "scans", "test")
    if not records:
        raise ValueError(f"{world / 'scans'}: no test scans")
    records = records[: s["scans"]] if s["scans"] else records
    if not checkpoint.is_file():
        raise FileNotFoundError(f"{checkpoint}: PHRIT checkpoint not found")
    with _out_lock(out):
        return _fit_all(world, out, checkpoint, bench_dir, s, wanted, records, figure_scans, resume)


def _fit_all(
    world: Path,
    out: Path,
    checkpoint: Path,
    bench_dir: Path | None,
    s: dict,
    wanted: list[str],
    records: list,
    figure_scans: int,
    resume: bool,
) -> dict:
    """:func:`run`'s work once its arguments are checked and ``out`` is locked."""
    from phrit.baselines.reconstruct import OccupancyReconstructor
    from phrit.formats.mano_scans import read_registration
    from phrit.formats.ply import read_ply
    from phrit.layer.model import HandModel
    from phrit.mano import ManoLayer

    config = ScanFitConfig(
        steps=s["steps"],
        fit_resolution=s["fit_resolution"],
        start_poses=tuple(s["start_poses"]),
        placement_candidates=s["placement_candidates"],
    )
    mano_path = world / "mano" / "MANO_RIGHT.pkl"
    layer = ManoLayer(mano_path, dtype=torch.float64)
    lbs_faces = layer.faces().numpy()
    occupancy_ckpts = _occupancy_checkpoints(bench_dir, wanted)
    wanted = [m for m in wanted if m in occupancy_ckpts or m not in OCCUPANCY]
    made_by = {
        "checkpoint_sha256": sha256_file(checkpoint),
        "world": str(world.resolve()),
        "mano_sha256": sha256_file(mano_path),
        "bench_dir": None if bench_dir is None else str(bench_dir.resolve()),
        "sizes": {k: v for k, v in s.items() if k != "scans"},  # more scans: a resume
        "fit": dataclasses.asdict(config),
    }
    scan_sha256 = {
        rec.name: _files_sha256(
            [rec.scan_path, rec.registration_path, world / "truth" / "test" / f"{rec.name}.ply"]
        )
        for rec in records
    }
    weights_sha256 = {name: sha256_file(path) for name, path in occupancy_ckpts.items()}

    def provenance(method: str, name: str) -> dict:
        """What a row of ``method`` on scan ``name`` is made with in this run (as JSON reads
        it back)."""
        made = {**made_by, "scan_sha256": scan_sha256[name]}
        if method in weights_sha256:
            made["weights_sha256"] = weights_sha256[method]
        return json.loads(json.dumps(made))

    rows = _start_rows(out, {**made_by, "checkpoint": str(checkpoint.resolve())}, resume)
    stale = _stale_rows(rows, provenance, wanted, set(scan_sha256))
    stale_ids = {id(r) for r in stale}
    rows = [r for r in rows if id(r) not in stale_ids]
    done = {(r["method"], r["scan"]) for r in rows}
    dev = s["device"]  # PHRIT and the per-scan SDF run there; the LBS fits on the CPU
    fit_layer = HandModel.from_checkpoint(checkpoint, config.fit_resolution, map_location=dev)
    out_layer = HandModel.from_checkpoint(checkpoint, s["resolution"], map_location=dev)
    from phrit.benchmarks.metrics import correspondence_error, vertex_locations
    from phrit.world.generate import world_model_template

    mt = world_model_template(world)  # None on real data: no correspondence columns
    locations = {}
    if mt is not None:
        lbs_loc = vertex_locations(mt.faces, len(mt.vertices))
        locations = {"lbs": lbs_loc, "lbs_registration": lbs_loc}
        if np.array_equal(out_layer.network.template_faces.cpu().numpy(), mt.faces):
            c = out_layer.correspondence()  # (a layer of another world's template has none)
            phrit_loc = (c.face.cpu().numpy(), c.barycentric.cpu().double().numpy())
            locations.update(phrit_registration=phrit_loc, phrit_scan=phrit_loc)
    true_template: dict[str, np.ndarray] = {}
    res = s["occupancy_resolution"]
    occupancy = {
        name: OccupancyReconstructor(str(path), resolution=res)
        for name, path in occupancy_ckpts.items()
    }
    rows_path = out / ROWS_NAME
    meshes_dir = out / "meshes"
    lines = [json.dumps(r) for r in rows]
    figure = []

    def kept_mesh(method: str, name: str) -> tuple[np.ndarray, np.ndarray] | None:
        """The kept mesh of the kept row of ``method`` on scan ``name``, when it is that row's
        (made with its provenance)."""
        row = next((r for r in rows if (r["method"], r["scan"]) == (method, name)), None)
        if row is None or "failed" in row:
            return None
        return _kept_mesh(meshes_dir / f"{name}_{method}.npz", row.get("provenance"))

    def record(method: str, name: str, fn, scan: Scan, truth, keep_mesh: bool, cut=None):
        """Fit ``method`` to a scan (unless its row is there), append its row; its mesh."""
        mesh_path = meshes_dir / f"{name}_{method}.npz"
        if method not in wanted or (method, name) in done:
            return kept_mesh(method, name) if keep_mesh else None
        made = provenance(method, name)
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", ScanFitWarning)
                v, f = fn()
            seconds = time.perf_counter() - t0
            row = {
                "method": method,
                "scan": name,
                "seconds": seconds,
                "vertices": int(len(v)),
                **_row_metrics(v, f, scan, truth, cut),
                **fit_quality(v, f, scan, config.explained_mm).to_dict(),
                **(
                    correspondence_error(v, *locations[method], mt.faces, true_template[name])
                    # a mesh on the method's own output topology (its vertices' locations)
                    if method in locations
                    and name in true_template
                    and len(v) == len(locations[method][0])
                    else {}
                ),
                "warnings": [str(w.message) for w in caught],
                "provenance": made,
            }
            mesh = (v, f)
            if keep_mesh:
                meshes_dir.mkdir(exist_ok=True)
                savez(
                    mesh_path,
                    vertices=np.asarray(v),
                    faces=np.asarray(f),
                    provenance=np.array(json.dumps(made)),
                )
        except ValueError as err:
            row = {
                "method": method,
                "scan": name,
                "seconds": time.perf_counter() - t0,
                "failed": " ".join(str(err).split()),
                "provenance": made,
            }
            mesh = None
            mesh_path.unlink(missing_ok=True)
        rows.append(row)
        done.add((method, name))
        lines.append(json.dumps(row))
        write_text(rows_path, "\n".join(lines) + "\n")
        log.info(
            "%s %s: %s",
            name,
            method,
            row.get("failed")
            or f"V2S {row['v2s_recon_to_scan_mm']:.3f} / {row['v2s_scan_to_recon_mm']:.3f} mm, "
            f"{row['seconds']:.1f} s",
        )
        return mesh

    def shown(method: str, mesh):
        """A figure cell: the mesh, or why there is none (a method this run was not asked for)."""
        return mesh if mesh is not None or method in wanted else "not run"

    for index, rec in enumerate(records):
        name = rec.name
        in_figure = index < figure_scans
        missing = [m for m in wanted if (m, name) not in done]
        failed = {(r["method"], r["scan"]) for r in rows if "failed" in r}
        # a kept figure row whose mesh is missing or another run's: refitted for the figure
        refit = [
            m
            for m in ("lbs", "phrit_scan")
            if in_figure
            and m in wanted
            and (m, name) in done
            and (m, name) not in failed
            and kept_mesh(m, name) is None
        ]
        if not missing and not refit:
            if in_figure:
                scan = load_scan(rec.scan_path)
                figure.append(
                    (
                        name,
                        scan,
                        shown("lbs", record("lbs", name, None, scan, None, True)),
                        shown("phrit_scan", record("phrit_scan", name, None, scan, None, True)),
                    )
                )
            continue
        for m in refit:
            done.discard((m, name))
            rows[:] = [r for r in rows if (r["method"], r["scan"]) != (m, name)]
        lines[:] = [json.dumps(r) for r in rows]
        scan = load_scan(rec.scan_path)
        reg = read_registration(rec.registration_path)
        truth_path = world / "truth" / "test" / f"{name}.ply"
        truth = None
        if truth_path.is_file():
            t = read_ply(truth_path)
            truth = (t.vertices, t.faces)
            if mt is not None:
                true_template[name] = np.asarray(mt.correspondence @ t.vertices)
        fits: dict = {}
        kp_reg = registration_keypoints(layer, reg.v, reg.J_transformed)
        cut = wrist_cut(scan.points, kp_reg)

        def lbs_fit(scan=scan, fits=fits):
            fits["lbs"] = fit_lbs(layer, scan, config=config)
            return fits["lbs"].vertices, lbs_faces

        lbs_mesh = record("lbs", name, lbs_fit, scan, truth, in_figure, cut)
        if "lbs" not in fits:  # its row was there (or failed): every other row needs the fit
            lbs_row = (
                next(r for r in rows if r["method"] == "lbs" and r["scan"] == name)
                if ("lbs", name) in done
                else None
            )
            if lbs_row is not None and "failed" in lbs_row:
                continue
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", ScanFitWarning)
                    lbs_fit()
            except ValueError:  # failed before: so do the rows that need it
                continue
        record(
            "lbs_registration", name, lambda reg=reg: (reg.v, lbs_faces), scan, truth, False, cut
        )
        phrit_mesh = None
        for method, kp in (("phrit_registration", kp_reg), ("phrit_scan", fits["lbs"].keypoints)):

            def phrit_fit(kp=kp, scan=scan):
                p = fit_phrit(fit_layer, scan, kp, config=config, output_layer=out_layer)
                return p.vertices, p.faces

            keep = in_figure and method == "phrit_scan"
            mesh = record(method, name, phrit_fit, scan, truth, keep, cut)
            phrit_mesh = mesh if method == "phrit_scan" else phrit_mesh
        lf = fits["lbs"]
        with torch.no_grad():
            frames = layer.joint_frames(
                torch.as_tensor(lf.pose)[None],
                torch.as_tensor(lf.betas)[None],
                torch.as_tensor(lf.trans)[None],
            )[0]
        sample = {"keypoints": torch.as_tensor(lf.keypoints), "joint_frames": frames}
        for method, recon in occupancy.items():

            def occupancy_mesh(recon=recon, sample=sample):
                return recon(sample)

            record(method, name, occupancy_mesh, scan, truth, False, cut)

        def igr(scan=scan):
            return fit_igr(scan, s["igr_steps"], s["igr_resolution"], device=s["device"])

        record("igr", name, igr, scan, truth, False, cut)
        if in_figure:
            figure.append((name, scan, shown("lbs", lbs_mesh), shown("phrit_scan", phrit_mesh)))

    names = {rec.name for rec in records}
    rows = [r for r in rows if r["scan"] in names]  # a resumed run with fewer scans
    summary = summarise(rows, wanted)
    write_json(
        out / "pointcloud_metrics.json", {"sizes": s, "summary": summary, "rows": rows}, indent=2
    )
    table = table_markdown(
        summary, f"Point-cloud reconstruction, {len(records)} test scans of {world}"
    )
    write_text(out / "pointcloud_table.md", table)
    if figure:
        write_figure(out / "pointcloud_figure.png", figure)
    return {"summary": summary, "table": table}


def summarise(rows: list[dict], order: list[str]) -> list[dict]:
    """Per method: means over the scans it fitted, the count of failures, mean seconds."""
    out = []
    for method in order:
        mine = [r for r in rows if r["method"] == method]
        if not mine:
            continue
        ok = [r for r in mine if "failed" not in r]
        e = {
            "method": method,
            "label": LABELS[method][0],
            "inputs": LABELS[method][1],
            "scans": len(mine),
            "failed": len(mine) - len(ok),
            "seconds": float(np.mean([r["seconds"] for r in mine])),
        }
        keys = (*METRICS, *TRUTH_METRICS, *CUT_METRICS, *CORR_METRICS)
        for k in (*keys, "vertices", "explained", "coverage"):
            vals = [r[k] for r in ok if k in r]
            e[k] = float(np.mean(vals)) if vals else float("nan")
        out.append(e)
    return out


def table_markdown(summary: list[dict], title: str) -> str:
    """The paper-style table (mm), truth columns, sizes and times; the paper's rows below."""
    lines = [
        f"### {title}",
        "",
        "| method | input | V2V r→s | V2S r→s | V2V s→r | V2S s→r | V2S r→true | "
        "V2S true→r | V2S r→s within the wrist cut | past the cut | correspondence mean / p95 "
        "| vertices | s / scan | fitted |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for e in summary:
        cells = " | ".join(
            "–" if np.isnan(e[k]) else f"{e[k]:.3f}" for k in (*METRICS, *TRUTH_METRICS)
        )
        within = e.get("v2s_recon_to_scan_in_cut_mm", float("nan"))
        past = e.get("past_cut", float("nan"))
        cut_cells = ("–" if np.isnan(within) else f"{within:.3f}") + " | "
        cut_cells += "–" if np.isnan(past) else f"{100 * past:.1f} %"
        size = "–" if np.isnan(e["vertices"]) else f"{e['vertices']:.0f}"
        cm, cp = e.get("corr_mean_mm", float("nan")), e.get("corr_p95_mm", float("nan"))
        corr = "–" if np.isnan(cm) else f"{cm:.2f} / {cp:.2f}"
        lines.append(
            f"| {e['label']} | {e['inputs']} | {cells} | {cut_cells} | {corr} | {size} | "
            f"{e['seconds']:.1f} | {e['scans'] - e['failed']}/{e['scans']} |"
        )
    paper = "; ".join(f"{k} {' / '.join(f'{x:.2f}' for x in v)}" for k, v in PAPER.items())
    lines += [
        "",
        "r→s: reconstruction to scan, s→r: scan to reconstruction (the paper's protocol); "
        "r→true / true→r: against the true hand surface (the open world only); within the "
        "wrist cut: V2S r→s over the vertices on the scanned side of the plane across the "
        "registration's wrist → middle-MCP axis through the scan's last point (past the cut: "
        "the share of vertices beyond it, which no scan point can explain); correspondence: "
        "each vertex against the true hand at its template location (the open world only; "
        "models with a template). mm.",
        "",
        "Reported, not reproduced (the paper, real MANO test set; V2V r→s / V2S r→s / "
        f"V2V s→r / V2S s→r): {paper}.",
    ]
    return "\n".join(lines) + "\n"


def write_figure(path: Path, figure: list) -> None:
    """Rows of scan | LBS fit | PHRIT fit (scan-only), fits coloured by distance to the scan;
    ``figure``: ``(name, scan, lbs_mesh, phrit_mesh)`` per row, a mesh ``(vertices, faces)``,
    or a string saying why there is none (``"not run"``), or None (failed)."""
    from phrit.imaging.render import contact_sheet

    panels = []
    for name, scan, lbs_mesh, phrit_mesh in figure:
        view = np.linalg.svd(scan.points - scan.points.mean(0), full_matrices=False)[2][2]
        row = []
        if scan.faces is not None:
            row.append(
                {
                    "vertices": scan.points,
                    "faces": scan.faces,
                    "view_dir": view,
                    "title": f"scan {name}",
                }
            )
        else:
            row.append({"title": f"scan {name} (point cloud)"})
        for label, mesh in (("LBS fit", lbs_mesh), ("PHRIT fit", phrit_mesh)):
            if mesh is None or isinstance(mesh, str):
                row.append({"title": f"{label}: {mesh or 'failed'}"})
                continue
            v, f = mesh
            if scan.faces is not None:
                d = closest_points_on_mesh(v, scan.points, scan.faces)[0] * MM_PER_M
            else:
                from scipy.spatial import cKDTree

                d = cKDTree(scan.points).query(v)[0] * MM_PER_M
            row.append(
                {
                    "vertices": v,
                    "faces": f,
                    "view_dir": view,
                    "vertex_values": d,
                    "vmax": 3.0,
                    "title": f"{label}: {d.mean():.2f} mm (0-3 mm)",
                }
            )
        panels.append(row)
    contact_sheet(panels, path)


def bench(cfg) -> dict:
    """Run :func:`run` from the composed ``conf/pointcloud.yaml``."""
    from omegaconf import OmegaConf

    bench_dir = Path(cfg.bench_dir) if cfg.bench_dir else None
    methods = list(cfg.methods) if cfg.methods else None
    return run(
        Path(cfg.paths.world),
        Path(cfg.out),
        Path(cfg.checkpoint),
        bench_dir,
        OmegaConf.to_container(cfg.pointcloud, resolve=True),
        methods,
        int(cfg.figure_scans),
        bool(cfg.resume),
    )


def _hydra_main():
    import hydra

    from phrit.util.config_dir import config_dir

    @hydra.main(version_base="1.3", config_path=config_dir(), config_name="pointcloud")
    def main(cfg) -> None:
        from phrit.cli.errors import hydra_errors

        logging.getLogger("phrit.benchmarks.pointcloud").setLevel(logging.INFO)
        prog = "phrit-bench-pointcloud"
        try:
            with hydra_errors(prog):
                print(bench(cfg)["table"])
        except RunDirInUse as err:
            print(f"{prog}: error: {err}", file=sys.stderr)
            raise SystemExit(2) from None

    return main


def main() -> None:
    """``python -m phrit.benchmarks.pointcloud [overrides]`` (Hydra, ``conf/pointcloud.yaml``)."""
    _hydra_main()()


if __name__ == "__main__":
    main()
