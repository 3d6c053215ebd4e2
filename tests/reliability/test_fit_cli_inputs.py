"""phrit-fit on what it must refuse or question: clouds that are not hands (a disc, a rod, a
sphere, a box, a cylinder) and unusable checkpoints are one-line errors before any fitting; a
hand given as the wrong side gets a warning naming the side that fits better."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from phrit.cli import fit as fit_cli


class Reached(Exception):
    """Raised by a stand-in for a step the test must not (or need not) get to."""


def _never(*args, **kwargs):
    raise Reached("a fit was started")


def _checkpoint(trained_run) -> Path:
    return Path(trained_run["log_dir"]) / "checkpoints" / "last.ckpt"


def _main(capsys, args: list[str]) -> tuple[int, list[str]]:
    """phrit-fit's exit code (0: returned) and its stderr lines."""
    try:
        fit_cli.main(args)
        code = 0
    except SystemExit as exc:
        code = exc.code
    return code, capsys.readouterr().err.strip().splitlines()


def _sphere(rng, n):
    v = rng.normal(size=(n, 3))
    return 0.06 * v / np.linalg.norm(v, axis=1, keepdims=True)


def _box(rng, n):
    """The surface of an 18 x 9 x 5 cm box: a hand's extents."""
    size = np.array([0.18, 0.09, 0.05])
    p = (rng.random((n, 3)) - 0.5) * size
    axis = rng.integers(0, 3, n)
    p[np.arange(n), axis] = np.where(rng.random(n) < 0.5, -0.5, 0.5) * size[axis]
    return p


def _cylinder(rng, n):
    a = rng.random(n) * 2 * np.pi
    return np.c_[(rng.random(n) - 0.5) * 0.18, 0.04 * np.cos(a), 0.04 * np.sin(a)]


def _disc(rng, n):
    r, a = 0.08 * np.sqrt(rng.random(n)), rng.random(n) * 2 * np.pi
    return np.c_[r * np.cos(a), r * np.sin(a), np.zeros(n)]


def _rod(rng, n):
    return (rng.random((n, 1)) - 0.5) * [[0.18, 0.0, 0.0]] + rng.normal(0, 1e-3, (n, 3))


@pytest.mark.parametrize(
    "make, what",
    [
        (_disc, "flat, not a hand: "),
        (_rod, "line-like, not a hand"),
        (_sphere, "convex (a sphere, box, cylinder or the like), not a hand"),
        (_box, "convex (a sphere, box, cylinder or the like), not a hand"),
        (_cylinder, "convex (a sphere, box, cylinder or the like), not a hand"),
    ],
    ids=["disc", "rod", "sphere", "box", "cylinder"],
)
def test_not_a_hand_is_one_line_before_any_fit(
    make, what, trained_run, tiny_world, tmp_path, capsys, monkeypatch
):
    """Hand-sized, millimetre-noisy point clouds (a disc of 8 cm radius, an 18 cm rod, a 6 cm
    sphere, an 18 x 9 x 5 cm box, an 18 cm cylinder) are refused by the shape test with one
    line naming the scan, and no fit starts."""
    rng = np.random.default_rng(0)
    points = make(rng, 4000) + rng.normal(0, 2e-4, (4000, 3))
    scan = tmp_path / "cloud.npz"
    np.savez(scan, points=points * 1000.0)  # millimetres
    monkeypatch.setattr(fit_cli, "fit_lbs", _never)
    code, err = _main(
        capsys,
        [
            *("--checkpoint", str(_checkpoint(trained_run)), "--scan", str(scan)),
            *("--out", str(tmp_path / "out"), "--resolution", "24", "--fit-resolution", "24"),
            *("--mano-model", str(tiny_world / "mano" / "MANO_RIGHT.pkl")),
        ],
    )
    assert code == 2
    assert len(err) == 1 and err[0].startswith(f"phrit-fit: error: {scan}: {what}")
    assert not (tmp_path / "out").exists()


def _ckpt_cases(trained_run, tmp_path: Path) -> dict[str, Path]:
    real = _checkpoint(trained_run).read_bytes()
    cases = {
        "empty": b"",
        "truncated": real[: len(real) // 3],
        "text": b"not a checkpoint\n",
    }
    out = {}
    for name, data in cases.items():
        path = tmp_path / f"{name}.ckpt"
        path.write_bytes(data)
        out[name] = path
    return out


@pytest.mark.parametrize("case", ["empty", "truncated", "text"])
def test_unusable_checkpoint_is_one_line_before_any_fit(
    case, trained_run, tiny_world, tmp_path, capsys, monkeypatch
):
    """A zero-byte, truncated or non-checkpoint file is reported at once (one line naming it),
    not after the LBS fit."""
    from phrit.formats.mano_scans import list_mano_scans

    ckpt = _ckpt_cases(trained_run, tmp_path)[case]
    rec = list_mano_scans(tiny_world / "scans", "test")[0]
    monkeypatch.setattr(fit_cli, "fit_lbs", _never)
    monkeypatch.setattr(fit_cli, "load_scan", _never)
    code, err = _main(
        capsys,
        [
            *("--checkpoint", str(ckpt), "--scan", str(rec.scan_path)),
            *("--out", str(tmp_path / "out")),
            *("--mano-model", str(tiny_world / "mano" / "MANO_RIGHT.pkl")),
        ],
    )
    assert code == 2
    assert len(err) == 1 and err[0].startswith(f"phrit-fit: error: {ckpt}: ")


def test_every_world_scan_passes_the_shape_test(tiny_world):
    """The world's scans (every train and test scan of the tiny world) pass, with the margin
    the limits were set with (module docstring of phrit.fitting.scan: hands at least 0.47 /
    0.34 / 0.47 on the world's scans)."""
    from phrit.fitting.scan import HAND_SHAPE_LIMITS, check_hand_shape, load_scan
    from phrit.formats.mano_scans import list_mano_scans

    recs = [r for split in ("train", "test") for r in list_mano_scans(tiny_world / "scans", split)]
    assert len(recs) >= 5
    for rec in recs:
        shape = check_hand_shape(load_scan(rec.scan_path))
        assert shape.line > 2 * HAND_SHAPE_LIMITS["line"]
        assert shape.flat > 2 * HAND_SHAPE_LIMITS["flat"]
        assert shape.concave > 2 * HAND_SHAPE_LIMITS["concave"]


@pytest.mark.parametrize(
    "mirror, left, warned",
    [(False, False, None), (True, False, "left"), (False, True, "right")],
    ids=["right-as-right", "left-as-right", "right-as-left"],
)
def test_wrong_side_is_warned_with_both_residuals(
    mirror, left, warned, trained_run, tiny_world, tmp_path, capsys, monkeypatch
):
    """A world scan (a right hand) mirrored into a left one and given without --left, or given
    as it is with --left, gets one warning, before the LBS fit, naming the side that fits
    better with both sides' residuals; given as what it is, none."""
    from phrit.formats.mano_scans import list_mano_scans, read_scan
    from phrit.formats.ply import write_ply

    rec = list_mano_scans(tiny_world / "scans", "train")[-1]
    s = read_scan(rec.scan_path)
    v, n, f = s.vertices, s.normals, s.faces
    if mirror:
        flip = np.array([-1.0, 1.0, 1.0])
        v, n, f = v * flip, n * flip, f[:, [0, 2, 1]]
    scan = tmp_path / "hand.ply"
    write_ply(scan, v, f, normals=n)
    monkeypatch.setattr(fit_cli, "fit_lbs", _never)
    with pytest.raises(Reached):
        fit_cli.main(
            [
                *("--checkpoint", str(_checkpoint(trained_run)), "--scan", str(scan)),
                *("--out", str(tmp_path / "out"), "--resolution", "24", "--fit-resolution", "24"),
                *("--mano-model", str(tiny_world / "mano" / "MANO_RIGHT.pkl")),
                *(["--left"] if left else []),
            ]
        )
    err = capsys.readouterr().err.strip().splitlines()
    side = [line for line in err if "looks like a" in line]
    if warned is None:
        assert side == []
        return
    other = "right" if warned == "left" else "left"
    assert len(side) == 1
    assert side[0].startswith(
        f"phrit-fit: warning: {scan}: this looks like a {warned} hand, not a {other} one: "
        "the mean-pose model placed rigidly on it is "
    )
    near, far = (float(x) for x in re.findall(r"([\d.]+) mm", side[0]))
    assert near < far
