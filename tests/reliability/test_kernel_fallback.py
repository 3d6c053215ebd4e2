"""The fused kernel's cache and what the layer does without the kernel (phrit.nets.fused,
phrit.layer.model.HandModel): a built kernel is used without a compiler, a broken cache entry is
rebuilt, a read-only cache folder is worked around, and without any kernel the layer runs the
exact path and says so once."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import warnings
from pathlib import Path

import pytest
import torch

from phrit.layer import model as model_module
from phrit.layer.model import FAST_PATH_TOLERANCE_M, HandModel, KernelFallbackWarning, layer_paths
from phrit.nets import fused
from tests.helpers import deformed_layer, posed_hands

COMPILER = shutil.which(os.environ.get("CC", "cc"))
needs_compiler = pytest.mark.skipif(COMPILER is None, reason="no C compiler here")


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path | None:
    """The kernel built once for this module (None without a compiler): tests copy it into
    their own cache."""
    if COMPILER is None:
        return None
    saved = dict(fused._state)
    folder = tmp_path_factory.mktemp("kernel")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("PHRIT_KERNEL_CACHE", str(folder))
        mp.delenv("PHRIT_FUSED_KERNEL", raising=False)
        fused._state.clear()
        assert fused.available(), fused.unavailable_reason()
    fused._state.clear()
    fused._state.update(saved)
    (library,) = folder.glob("*.so")
    return library


def install(built: Path, cache: Path) -> Path:
    """A copy of the built kernel in ``cache``, as an earlier process would have left it."""
    cache.mkdir(parents=True, exist_ok=True)
    return Path(shutil.copy2(built, cache / built.name))


@pytest.fixture
def kernel(monkeypatch, tmp_path):
    """A fresh kernel state for one test: its own cache (``PHRIT_KERNEL_CACHE``) and temp
    folder, nothing loaded, the once-per-process warning and the path record reset; restored
    after."""
    saved = dict(fused._state)
    fused._state.clear()
    cache = tmp_path / "cache"
    monkeypatch.setenv("PHRIT_KERNEL_CACHE", str(cache))
    monkeypatch.delenv("PHRIT_FUSED_KERNEL", raising=False)
    (tmp_path / "tmp").mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    monkeypatch.setitem(model_module._KERNEL_MISSING, "warned", False)
    monkeypatch.setattr(model_module, "_PATHS_RUN", {})
    yield cache
    fused._state.clear()
    fused._state.update(saved)


def no_compiler(monkeypatch, tmp_path) -> None:
    """No ``$CC`` and an empty PATH: ``shutil.which`` finds no compiler."""
    empty = tmp_path / "empty-bin"
    empty.mkdir(exist_ok=True)
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setenv("PATH", str(empty))


def reload() -> bool:
    """Forget the loaded kernel and look for it again (as a new process would)."""
    fused._state.clear()
    return fused.available()


@pytest.fixture(scope="module")
def deformed(tiny_world):
    return deformed_layer(tiny_world)


@needs_compiler
def test_a_built_kernel_is_used_without_a_compiler(kernel, built, monkeypatch, tmp_path, deformed):
    install(built, kernel)
    no_compiler(monkeypatch, tmp_path)
    assert shutil.which("cc") is None
    assert fused.available(), fused.unavailable_reason()
    assert fused.unavailable_reason() is None
    assert deformed[1].inference_path == "fused"


def test_without_compiler_or_kernel_the_layer_runs_the_exact_path_and_warns_once(
    kernel, monkeypatch, tmp_path, deformed
):
    net, layer = deformed
    no_compiler(monkeypatch, tmp_path)
    assert not fused.available()
    assert "no C compiler" in fused.unavailable_reason()
    assert layer.inference_path == "exact"
    kp = posed_hands(net, n=2)
    with torch.no_grad():
        with pytest.warns(KernelFallbackWarning, match="no C compiler") as caught:
            out = layer(kp).vertices
        assert len(caught) == 1
        assert "exact" in str(caught[0].message) and "0.24 mm" in str(caught[0].message)
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # once per process: the second forward is quiet
            again = layer(kp).vertices
        exact = layer(kp, exact=True).vertices
        layer.fused = False  # what the layer ran here before: the node path
        node = layer(kp).vertices
        layer.fused = True
    assert torch.equal(out, again)
    assert (out - exact).norm(dim=-1).max() < 1e-6 < FAST_PATH_TOLERANCE_M  # metres
    assert (node - exact).norm(dim=-1).max() > 1e-6  # the node path is not what ran
    summary = layer_paths()
    assert summary.startswith("layer path: exact") and "no C compiler" in summary


def test_a_frozen_layer_under_autograd_runs_the_exact_path_without_the_kernel(
    kernel, monkeypatch, tmp_path, deformed
):
    """Fitting (keypoints and γ through a frozen layer) gets the exact path's gradients, not
    the node path's, when the kernel is unavailable."""
    net, layer = deformed
    no_compiler(monkeypatch, tmp_path)
    flags = [p.requires_grad for p in net.deform.parameters()]
    for p in net.deform.parameters():
        p.requires_grad_(False)
    try:
        assert layer.autograd_path == "exact"
        grads = []
        for exact in (False, True):
            kp = posed_hands(net, n=1).requires_grad_(True)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", KernelFallbackWarning)
                layer(kp, exact=exact).vertices.square().sum().backward()
            grads.append(kp.grad)
        torch.testing.assert_close(grads[0], grads[1], rtol=0, atol=0)
    finally:
        for p, flag in zip(net.deform.parameters(), flags, strict=True):
            p.requires_grad_(flag)


@needs_compiler
@pytest.mark.parametrize("damage", ["zero bytes", "truncated", "not a library"])
def test_a_broken_cache_entry_is_rebuilt(kernel, built, damage, deformed):
    path = install(built, kernel)
    whole = path.read_bytes()
    broken = {"zero bytes": b"", "truncated": whole[: len(whole) // 2]}.get(damage, b"\0" * 4096)
    path.write_bytes(broken)
    assert fused.available(), fused.unavailable_reason()
    assert path.read_bytes() == whole  # rebuilt in place (the build is deterministic)
    assert deformed[1].inference_path == "fused"
    assert not [p for p in kernel.iterdir() if p != path]  # no temporary file left


@needs_compiler
def test_a_broken_cache_entry_without_a_compiler_is_named(kernel, built, monkeypatch, tmp_path):
    path = install(built, kernel)
    path.write_bytes(built.read_bytes()[:-1])
    no_compiler(monkeypatch, tmp_path)
    assert not fused.available()  # a truncated library is never opened
    assert "no C compiler" in fused.unavailable_reason()
    assert f"{path} is incomplete" in fused.unavailable_reason()


@needs_compiler
def test_a_read_only_cache_folder_builds_in_a_private_temp_folder(
    kernel, monkeypatch, tmp_path, deformed
):
    kernel.mkdir()
    kernel.chmod(0o555)
    real_mkstemp = tempfile.mkstemp

    def mkstemp(*args, dir=None, **kwargs):  # EACCES there, as for a non-root user
        if dir is not None and Path(dir) == kernel:
            raise PermissionError(13, "Permission denied", str(dir))
        return real_mkstemp(*args, dir=dir, **kwargs)

    monkeypatch.setattr(tempfile, "mkstemp", mkstemp)
    try:
        assert fused.available(), fused.unavailable_reason()
        assert deformed[1].inference_path == "fused"
        assert list(kernel.iterdir()) == []
        private = tmp_path / "tmp" / f"phrit-kernels-{os.getuid()}"
        assert len(list(private.glob("*.so"))) == 1
        assert private.stat().st_mode & 0o777 == 0o700
        # the next process finds it there, compiler or not
        no_compiler(monkeypatch, tmp_path)
        assert reload(), fused.unavailable_reason()
    finally:
        kernel.chmod(0o755)


@needs_compiler
def test_a_temp_folder_others_can_write_is_not_used(kernel, built, monkeypatch, tmp_path):
    """A library in a shared folder could be anyone's: not loaded from there."""
    private = tmp_path / "tmp" / f"phrit-kernels-{os.getuid()}"
    install(built, private)
    private.chmod(0o777)
    no_compiler(monkeypatch, tmp_path)
    assert not reload()
    private.chmod(0o700)
    assert reload(), fused.unavailable_reason()


def test_a_compiler_error_gives_its_first_error_line(kernel, monkeypatch, tmp_path):
    fake = tmp_path / "fake-cc"
    fake.write_text(
        "#!/bin/sh\n"
        "echo 'fused_deform.c: In function f:' >&2\n"
        "echo 'fused_deform.c:3:1: error: unknown type name x' >&2\n"
        "echo 'fused_deform.c:9:1: error: the second error' >&2\n"
        "exit 1\n"
    )
    fake.chmod(0o755)
    monkeypatch.setenv("CC", str(fake))
    assert not fused.available()
    reason = fused.unavailable_reason()
    assert reason == f"{fake} failed: fused_deform.c:3:1: error: unknown type name x"
    assert list(kernel.iterdir()) == []  # no partial library


def test_the_infer_summary_line_names_the_layer_path(
    kernel, monkeypatch, tmp_path, trained_run, capsys
):
    checkpoint = Path(trained_run["log_dir"]) / "checkpoints" / "last.ckpt"
    kp = HandModel.from_checkpoint(checkpoint, resolution=24).network.canonical_keypoints
    hands = tmp_path / "hands.json"
    hands.write_text(json.dumps([kp.tolist()]))
    from phrit.cli.infer import main

    args = ["--checkpoint", str(checkpoint), "--keypoints", str(hands), "--resolution", "24"]
    if COMPILER is not None:
        main([*args, "--out", str(tmp_path / "a")])
        assert capsys.readouterr().out.strip().endswith("; layer path: fused")
    monkeypatch.setenv("PHRIT_KERNEL_CACHE", str(tmp_path / "empty-cache"))
    monkeypatch.setattr(model_module, "_PATHS_RUN", {})  # a new process
    no_compiler(monkeypatch, tmp_path)
    fused._state.clear()
    with pytest.warns(KernelFallbackWarning):
        main([*args, "--out", str(tmp_path / "b")])
    line = capsys.readouterr().out.strip()
    assert "; layer path: exact (fused kernel unavailable: no C compiler" in line
