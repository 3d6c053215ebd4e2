"""A PNG contact sheet of true hands, their scans and their fitted MANO-format (LBS) registrations.

``make contact-sheet`` redraws it from a built world; ``make data`` writes one too. Row 1: true
hands; row 2: their scans (the holes and the wrist cut show as missing surface); row 3: the
registrations fitted to the scans, coloured by the distance to the true surface (dark = 0 mm,
yellow = the sheet's 99th percentile, given in the first title of row 3).
"""

from __future__ import annotations

from pathlib import Path

import hydra
import numpy as np
from omegaconf import DictConfig

from phrit.conventions import MM_PER_M
from phrit.geometry.closest import closest_points_on_mesh
from phrit.imaging.render import contact_sheet
from phrit.util.config_dir import config_dir


def draw(true_meshes, scan_meshes, reg_meshes, names, path: Path) -> None:
    """true_meshes / scan_meshes / reg_meshes: lists of (vertices, faces); names: titles."""
    errs = [
        closest_points_on_mesh(rv, tv, tf)[0] * MM_PER_M
        for (tv, tf), (rv, _) in zip(true_meshes, reg_meshes, strict=True)
    ]
    vmax = float(np.percentile(np.concatenate(errs), 99))
    top = [
        dict(vertices=v, faces=f, title=f"true {n}")
        for (v, f), n in zip(true_meshes, names, strict=True)
    ]
    scans = [
        dict(vertices=v, faces=f, color=(0.6, 0.7, 0.85), title=f"scan, {len(v)} points")
        for v, f in scan_meshes
    ]
    bottom = [
        dict(vertices=v, faces=f, vertex_values=e, vmax=vmax, title=f"LBS, mean {e.mean():.2f} mm")
        for (v, f), e in zip(reg_meshes, errs, strict=True)
    ]
    bottom[0]["title"] += f" (yellow = {vmax:.1f})"
    contact_sheet([top, scans, bottom], path)


def write_contact_sheet(world, path: Path, count: int = 6) -> None:
    pool = world.train + world.test
    samples = pool[:: max(1, len(pool) // count)][:count]
    draw(
        [(s.vertices, world.true_model.faces) for s in samples],
        [(s.scan.points, s.scan.faces) for s in samples],
        [(s.registration["v"], world.model.f) for s in samples],
        [f"{s.subject + 1:02d}_{s.pose_id + 1:02d}" for s in samples],
        path,
    )


@hydra.main(version_base="1.3", config_path=config_dir(), config_name="make_world")
def main(cfg: DictConfig) -> None:
    """Redraw the contact sheet of a built world from its files (truth + registrations)."""
    from phrit.formats.mano_model import load_mano_model
    from phrit.formats.mano_scans import list_mano_scans, read_registration
    from phrit.formats.ply import read_ply

    root = Path(cfg.world.out_dir)
    model = load_mano_model(root / "mano" / "MANO_RIGHT.pkl")
    records = list_mano_scans(root / "scans", "train") + list_mano_scans(root / "scans", "test")
    step = max(1, len(records) // 6)
    chosen = records[::step][:6]
    true_meshes, scans, regs = [], [], []
    for r in chosen:
        split = "test" if "testDataset" in str(r.scan_path) else "train"
        t = read_ply(root / "truth" / split / f"{r.name}.ply")
        true_meshes.append((t.vertices, t.faces))
        sc = read_ply(r.scan_path)
        scans.append((sc.vertices, sc.faces))
        regs.append((read_registration(r.registration_path).v, model.f))
    draw(true_meshes, scans, regs, [r.name for r in chosen], root / "contact_sheet.png")
    print(root / "contact_sheet.png")


if __name__ == "__main__":
    main()
