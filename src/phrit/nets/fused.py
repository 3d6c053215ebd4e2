"""The inference layer's DeformNets and skinning blend as one compiled CPU kernel.

:func:`deform_blend` computes ``v'_b = Σ_i w_i D_i g_i(C_i⁻¹ v)`` for the slot layout of
:class:`phrit.layer.model.HandModel` (every live (vertex, part) pair, as ``exact=True`` does), with
``g_i`` the skip-form :class:`~phrit.nets.DeformNet`, but in one pass per slot of points: each
point goes through all stages with its hidden activations in registers
(``fused_deform.c``), where the torch form writes and reads ``(B, P, N, H)`` tensors five
times per stage and spends half its time in ``exp`` / ``log`` passes. Measured on 2 CPU threads
at ~10k vertices: 6-7× faster than the torch per-pair path at batch 64, ~4× at batch 1
(``scripts/bench_layer.py``).

Choices
-------
* **Same function, float32 round-off apart.** The soft-plus is evaluated with two
  polynomials (``2^f``, relative error 1e-7; ``log1p``, absolute error 2e-7 in the unit
  form, i.e. 2e-9 after the ``1/β`` of β = 100), so the vertices agree with the torch path
  to ~1e-8 m (``tests/layer/test_model_fused.py`` asserts ≤ 1e-6 m on a randomised network; the
  benchmark reports the maximum on the trained checkpoint).
* **A backward for the per-hand inputs only.** ``phrit_deform_blend_backward`` gives the
  gradients with respect to the per-(hand, part) first-layer biases (the conditioning: keypoints
  and γ) and the posed part frames (keypoints), recomputing each slot's forward stage by stage
  (its stage inputs kept) and running it back, vectorised over the slot's points; not with
  respect to the DeformNet's own weights. So :class:`~phrit.layer.model.HandModel` uses the kernel
  when autograd is off (``torch.no_grad`` / ``inference_mode``) *or* the DeformNet is frozen
  (fitting keypoints and γ to a scan, the image heads' frozen layer), on CPU, in float32, for a
  skip-form DeformNet whose stages have one hidden layer (the default and the paper-size
  configs); otherwise (a trainable DeformNet) the torch paths run. Gradients equal the exact
  torch path's to ~1e-7 relative (``tests/layer/test_model_fused.py``). ``PHRIT_FUSED_KERNEL=0``
  turns it off.
* **Built on first use, cached, optional.** The C file is compiled with the system C compiler
  (``$CC`` or ``cc``; ``-O3 -fopenmp``, plus ``-mavx2 -mfma`` when torch reports an AVX2 CPU)
  into ``$PHRIT_KERNEL_CACHE`` (default ``~/.cache/phrit/kernels``), named by a hash of the
  source, the flags and the platform (:func:`library_name`; not of the compiler, so a library
  built once is used on a machine, or a PATH, without one). It is written to a temporary name
  with a trailer (a magic line and the SHA-256 of the library, ignored by the loader) and
  renamed: a concurrent build is harmless, and a zero-byte, truncated or damaged cache entry
  is recognised before it is loaded (a truncated ELF may load and fault later) and rebuilt,
  as is one that does not load. A cache folder that cannot be written is replaced by a
  per-user folder in the temp dir (``phrit-kernels-<uid>``, mode 0700, used only while it is
  this user's and no one else can write it: a planted library would run in this process), or
  failing that a fresh temp folder. About a second; no torch headers, no ninja. Without a
  compiler and without a built library, or when the build fails, :func:`available` is False
  and :func:`unavailable_reason` says why (no compiler, no writable folder, or the compiler's
  first error line); :class:`~phrit.layer.model.HandModel` then runs its exact torch path where it
  would have run the kernel (the same vertices, slower) and warns once per process.
* **RefNet's training activations too** (:func:`softplus_and_slope`, :func:`slope_adjoint_`):
  the hand-written gradient pass of :meth:`phrit.nets.RefNet.value_and_gradient` needs the
  soft-plus and its slope of every pre-activation, and in its backward ``β σ (1 − σ) δ̄ D``;
  each is one pass of the same polynomials here (torch: ten and four passes); and the backward
  of the soft-plus pair under autograd (:func:`softplus_pair_backward`, the DeformNets'
  Jacobian in training, :mod:`phrit.nets.activations`). Float32
  contiguous CPU tensors only; they return None otherwise, or without the kernel, and the
  caller computes the same in torch.
* **OpenMP.** The kernel links ``libgomp.so.1``, the soname torch's CPU wheel already loaded,
  so the process keeps one OpenMP runtime; the thread count is ``torch.get_num_threads()``.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import stat
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import torch
from torch import Tensor

if TYPE_CHECKING:  # a type only: the networks import this module's kernels
    from phrit.nets.deformnets import DeformNet

__all__ = [
    "available",
    "deform_blend",
    "deform_jacobian",
    "library_name",
    "slope_adjoint_",
    "softplus_and_slope",
    "softplus_pair_backward",
    "supports",
    "trilinear",
    "unavailable_reason",
]

_SOURCE = Path(__file__).with_name("fused_deform.c")
_state: dict = {}


def _flags() -> list[str]:
    # -fno-trapping-math: lets the portable loops (with floorf) vectorise; no reassociation
    flags = ["-O3", "-fPIC", "-shared", "-std=c11", "-fopenmp", "-fno-math-errno"]
    flags += ["-fno-trapping-math"]
    try:
        capability = torch.backends.cpu.get_cpu_capability()
    except (AttributeError, RuntimeError):
        capability = "DEFAULT"
    if capability.startswith(("AVX2", "AVX512")):
        flags += ["-mavx2", "-mfma"]
    return flags


def _cache_dir() -> Path:
    root = os.environ.get("PHRIT_KERNEL_CACHE")
    if root:
        return Path(root)
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "phrit" / "kernels"


def _private_temp_dir(create: bool) -> Path | None:
    """This user's kernel folder under the system temp dir (``create``: made, mode 0700), used
    only while it is a real folder owned by this user that nobody else can write (another
    user's planted library would run in this process); None otherwise."""
    folder = Path(tempfile.gettempdir()) / f"phrit-kernels-{os.getuid()}"
    try:
        if create:
            folder.mkdir(mode=0o700, exist_ok=True)
        st = os.lstat(folder)
    except OSError:
        return None
    if not stat.S_ISDIR(st.st_mode) or st.st_uid != os.getuid() or st.st_mode & 0o022:
        return None
    return folder


def library_name() -> str:
    """The cached library's file name: a hash of the source, the flags and the platform (not
    of the compiler: a library built once is used without one)."""
    platform_tag = f"{sys.platform}-{platform.machine()}-{'-'.join(platform.libc_ver())}"
    key = _SOURCE.read_bytes() + " ".join(_flags()).encode() + platform_tag.encode()
    return f"fused_deform-{hashlib.sha1(key).hexdigest()[:16]}.so"


#: Trailer appended to a built library (the loader ignores bytes past the ELF's contents):
#: magic + SHA-256 of everything before it, so a zero-byte, truncated or damaged file is seen
#: as such before it is loaded (a truncated ELF can load and then fault on a missing page).
_TRAILER_MAGIC = b"PHRIT-KERNEL-1\n"
_TRAILER = len(_TRAILER_MAGIC) + 32


def _intact(path: Path) -> bool:
    """Whether ``path`` is a whole library written by :func:`_compile`."""
    try:
        data = path.read_bytes()
    except OSError:
        return False
    body, tail = data[:-_TRAILER], data[-_TRAILER:]
    return (
        len(data) > _TRAILER
        and tail.startswith(_TRAILER_MAGIC)
        and hashlib.sha256(body).digest() == tail[len(_TRAILER_MAGIC) :]
    )


def _compile(compiler: str, folder: Path, target: Path) -> None:
    """Build the library into ``folder`` under a temporary name, append the trailer and rename
    it to ``target`` (atomic: a concurrent loader sees the old file, none, or the whole new
    one). Raises OSError when ``folder`` cannot be written, RuntimeError when the compiler
    fails (with the first line of its error)."""
    folder.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp.so", dir=folder)
    os.close(fd)
    try:
        try:
            done = subprocess.run(
                [compiler, *_flags(), str(_SOURCE), "-o", tmp, "-lm"],
                capture_output=True,
                text=True,
                timeout=300,
            )
        except (OSError, subprocess.SubprocessError) as err:
            raise RuntimeError(f"{compiler} failed: {err}") from err
        if done.returncode != 0:
            lines = [ln.strip() for ln in (done.stderr + done.stdout).splitlines() if ln.strip()]
            errors = [ln for ln in lines if "error" in ln.lower()] or lines
            first = errors[0] if errors else f"exit status {done.returncode}"
            raise RuntimeError(f"{compiler} failed: {first[:300]}")
        body = Path(tmp).read_bytes()
        with open(tmp, "ab") as f:
            f.write(_TRAILER_MAGIC + hashlib.sha256(body).digest())
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _load(path: Path) -> ctypes.CDLL:
    """Load an intact library and declare its entry points; raises OSError / AttributeError."""
    lib = ctypes.CDLL(str(path))
    fn = lib.phrit_deform_blend
    p, i64 = ctypes.c_void_p, ctypes.c_int64
    fn.argtypes = [p, p, p, p, i64, i64, p, p, p, p, i64, i64, i64, i64, p, p, p, i64]
    fn.argtypes += [ctypes.c_float, ctypes.c_int]
    fn.restype = ctypes.c_int
    bwd = lib.phrit_deform_blend_backward
    bwd.argtypes = [p, p, p, p, i64, i64, p, p, p, p, i64, i64, i64, i64, p, p, i64]
    bwd.argtypes += [ctypes.c_float, p, p, ctypes.c_int]
    bwd.restype = ctypes.c_int
    act = lib.phrit_softplus_slope
    act.argtypes = [p, p, p, i64, ctypes.c_float, ctypes.c_int]
    act.restype = None
    pair_bwd = lib.phrit_softplus_pair_backward
    pair_bwd.argtypes = [p, p, p, p, i64, ctypes.c_float, ctypes.c_int]
    pair_bwd.restype = None
    adj = lib.phrit_slope_adjoint
    adj.argtypes = [p, p, p, p, i64, i64, i64, ctypes.c_float, ctypes.c_int]
    adj.restype = None
    jac = lib.phrit_deform_jacobian
    jac.argtypes = [p, p, i64, p, p, p, p, i64, i64, i64, ctypes.c_float, p, p, ctypes.c_int]
    jac.restype = ctypes.c_int
    tri = lib.phrit_trilinear
    tri.argtypes = [p, i64, i64, i64, p, p, p, i64, ctypes.c_int]
    tri.restype = None
    return lib


def _cached(path: Path, problems: list[str]) -> ctypes.CDLL | None:
    """The library at ``path`` loaded, or None (with what is wrong with it, if it exists,
    appended to ``problems``)."""
    if not path.is_file():
        return None
    if not _intact(path):
        problems.append(f"{path} is incomplete")
        return None
    try:
        return _load(path)
    except (OSError, AttributeError) as err:
        problems.append(f"{path} does not load ({err})")
        return None


def _build_folders(primary: Path) -> Iterator[Path]:
    """Where to build, in order: the cache, this user's temp folder, a fresh temp folder."""
    yield primary
    private = _private_temp_dir(create=True)
    if private is not None:
        yield private
    try:
        fresh = Path(tempfile.mkdtemp(prefix="phrit-kernels-"))
    except OSError:
        return
    yield fresh


def _build() -> ctypes.CDLL:
    """Load the library from the cache (or this user's temp folder), else compile it there;
    raises RuntimeError saying why there is none.

    A cached file that is not intact or does not load is rebuilt; when the cache folder cannot
    be written the library is built in :func:`_private_temp_dir`, or failing that in a fresh
    temp folder."""
    name, primary = library_name(), _cache_dir()
    problems: list[str] = []
    for folder in (primary, _private_temp_dir(create=False)):
        lib = None if folder is None else _cached(folder / name, problems)
        if lib is not None:
            return lib
    compiler = shutil.which(os.environ.get("CC", "cc"))
    if compiler is None:
        found = "; ".join(problems) or f"none built in {primary}"
        raise RuntimeError(f"no C compiler ($CC or cc) and no usable built kernel ({found})")
    unwritable = []
    for folder in _build_folders(primary):
        try:
            _compile(compiler, folder, folder / name)
        except OSError as err:
            unwritable.append(f"{folder}: {err.strerror or err}")
            continue
        try:
            return _load(folder / name)
        except (OSError, AttributeError) as err:
            raise RuntimeError(f"the kernel built by {compiler} does not load: {err}") from err
    raise RuntimeError(f"no writable kernel cache folder ({'; '.join(unwritable)})")


def _library() -> ctypes.CDLL | None:
    if "lib" not in _state:
        if os.environ.get("PHRIT_FUSED_KERNEL", "1") == "0":
            _state["lib"], _state["reason"] = None, "turned off by PHRIT_FUSED_KERNEL=0"
        else:
            try:
                _state["lib"], _state["reason"] = _build(), None
            except RuntimeError as err:
                _state["lib"], _state["reason"] = None, str(err)
    return _state["lib"]


def available() -> bool:
    """Whether the kernel is built and loaded (builds it on the first call)."""
    return _library() is not None


def unavailable_reason() -> str | None:
    """Why :func:`available` is False (None when it is True)."""
    _library()
    return _state["reason"]


def supports(deform: DeformNet) -> bool:
    """Whether ``deform`` has the form the kernel computes: skip form, 3-D points, every stage
    one hidden layer (two linear layers), one soft-plus β."""
    betas = {m.activation.beta for m in deform.stages}
    return (
        deform.form == "skip"
        and len(betas) == 1
        and all(
            m.num_linear_layers == 2 and m.in_dim == 3 and m.out_dim == 3 and m.cond_dim > 0
            for m in deform.stages
        )
    )


def _layout_args(consts: tuple, b0: Tensor) -> tuple:
    """The arguments both kernel entry points start with: the slot layout, the folded weights
    and biases ``b0 (B, K, P, H)`` (contiguous), and the sizes ``B, K, P, H``."""
    pts, sp_, sv, sw, w0, w1, b1, _ = consts
    slots, q = pts.shape[:2]
    bsz, stages, parts, hidden = b0.shape
    return (
        pts.data_ptr(),
        sp_.data_ptr(),
        sv.data_ptr(),
        sw.data_ptr(),
        slots,
        q,
        w0.data_ptr(),
        b0.data_ptr(),
        w1.data_ptr(),
        b1.data_ptr(),
        bsz,
        stages,
        parts,
        hidden,
    )


class _DeformBlend(torch.autograd.Function):
    """The kernel as an autograd function of the per-(hand, part) inputs: the first-layer
    biases ``b0 (B, K, P, H)`` (they carry the conditioning, i.e. the keypoints and γ) and the
    posed part frames ``frames (B, P, 3, 4)``. The network's weights are constants here."""

    @staticmethod
    def forward(ctx, b0, frames, lib, consts, num_vertices):
        pts, point_scale = consts[0], consts[-1]
        slots, q = pts.shape[:2]
        b0c, frc = b0.contiguous(), frames.contiguous()
        scratch = torch.empty(b0.shape[0], slots, q, 3, dtype=torch.float32)
        verts = torch.zeros(b0.shape[0], num_vertices, 3, dtype=torch.float32)
        status = lib.phrit_deform_blend(
            *_layout_args(consts, b0c),
            frc.data_ptr(),
            scratch.data_ptr(),
            verts.data_ptr(),
            int(num_vertices),
            float(point_scale),
            torch.get_num_threads(),
        )
        if status != 0:
            raise ValueError(f"points: slots of {q} points are above the kernel's 1024")
        ctx.save_for_backward(b0c, frc)
        ctx.lib, ctx.consts, ctx.num_vertices = lib, consts, num_vertices
        return verts

    @staticmethod
    def backward(ctx, grad_verts):
        b0, frames = ctx.saved_tensors
        pts, sp_, point_scale = ctx.consts[0], ctx.consts[1], ctx.consts[-1]
        bsz, stages, parts, hidden = b0.shape
        slots = pts.shape[0]
        grad = grad_verts.to(torch.float32).contiguous()
        grad_b0_slot = torch.empty(bsz, slots, stages, hidden, dtype=torch.float32)
        grad_frames_slot = torch.empty(bsz, slots, 12, dtype=torch.float32)
        status = ctx.lib.phrit_deform_blend_backward(
            *_layout_args(ctx.consts, b0),
            frames.data_ptr(),
            grad.data_ptr(),
            int(ctx.num_vertices),
            float(point_scale),
            grad_b0_slot.data_ptr(),
            grad_frames_slot.data_ptr(),
            torch.get_num_threads(),
        )
        if status != 0:
            raise ValueError(f"the kernel's backward takes at most {MAX_STAGES} stages")
        # each slot's share to its part: (B, S, K, H) -> (B, K, P, H); (B, S, 12) -> (B, P, 12)
        grad_b0 = torch.zeros_like(b0).index_add_(2, sp_, grad_b0_slot.transpose(1, 2))
        grad_frames = torch.zeros(bsz, parts, 12, dtype=torch.float32)
        grad_frames.index_add_(1, sp_, grad_frames_slot)
        return grad_b0, grad_frames.view(bsz, parts, 3, 4), None, None, None


#: Most DeformNet stages the kernel's backward handles (``PHRIT_MAX_K`` in the C file).
MAX_STAGES = 8


def _folded(deform: DeformNet, cond: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The kernel's folded weights of ``deform`` (β applied): ``w0 (K, P, 3, H)``, the
    per-(hand, part) first-layer biases ``b0 (B, K, P, H)`` from ``cond (B, 16, C)`` (with
    ``cond``'s gradients), ``w1 (K, P, H, 3)`` and ``b1 (K, P, 3)`` (constants)."""
    stages, parts, bsz = deform.stages, deform.num_parts, cond.shape[0]
    beta = stages[0].activation.beta
    f32 = torch.float32
    with torch.no_grad():
        w0 = torch.stack([m.weights[0] for m in stages]).to(f32).mul(beta).contiguous()
        w1 = torch.stack([m.weights[1] for m in stages]).to(f32).div(beta).contiguous()
        b1 = torch.stack([m.biases[1] for m in stages]).to(f32).contiguous()
    # the first layers' per-(hand, part) biases: one (P, B, C) @ (P, C, K·H) product
    cond_w = torch.cat([m.cond_weight for m in stages], dim=-1).to(f32)
    base = torch.cat([m.biases[0] for m in stages], dim=-1).to(f32)  # (P, K·H)
    b0 = torch.bmm(cond.to(f32).transpose(0, 1), cond_w) + base[:, None]  # (P, B, K·H)
    hidden = w0.shape[-1]
    b0 = b0.view(parts, bsz, len(stages), hidden).permute(1, 2, 0, 3).mul(beta)
    return w0, b0, w1, b1


def deform_jacobian(
    deform: DeformNet, points: Tensor, part: Tensor, cond: Tensor
) -> tuple[Tensor, Tensor]:
    """The part DeformNets and their Jacobians at part-local points of one hand, no autograd:
    ``g_p(y)`` ``(M, 3)`` metres and ``J (M, 3, 3)``, ``J[i, a, c] = ∂g_c/∂y_a`` (the layout of
    :meth:`phrit.nets.DeformNet.forward_with_jacobian`), float32.

    Args:
        deform: the (skip-form, :func:`supports`) DeformNet ``g``.
        points: ``(M, 3)`` part-local canonical points (metres).
        part: ``(M,)`` long, each point's part.
        cond: ``(1, 16, C)`` the hand's per-part conditioning.

    For Newton's method on the forward map (:meth:`phrit.layer.model.HandModel.sdf`), where
    the torch form costs ~12 µs per point; call it on CPU tensors after :func:`available`.
    """
    lib = _library()
    if lib is None:
        raise RuntimeError(f"the fused kernel is not available: {_state['reason']}")
    if cond.shape[0] != 1:
        raise ValueError(f"cond: expected one hand (1, 16, C), got {tuple(cond.shape)}")
    f32 = torch.float32
    with torch.no_grad():
        w0, b0, w1, b1 = _folded(deform, cond.detach())
        b0 = b0[0].contiguous()
        idx, order = part.to(torch.int64).sort(stable=True)  # the kernel's blocks: one part
        x = points.detach().to(f32)[order].contiguous()
        m = x.shape[0]
        g = torch.empty(m, 3, dtype=f32)
        jac = torch.empty(m, 3, 3, dtype=f32)
        stages, parts, hidden = w0.shape[0], w0.shape[1], w0.shape[-1]
        status = lib.phrit_deform_jacobian(
            x.data_ptr(),
            idx.data_ptr(),
            m,
            w0.data_ptr(),
            b0.data_ptr(),
            w1.data_ptr(),
            b1.data_ptr(),
            stages,
            parts,
            hidden,
            float(deform.point_scale),
            g.data_ptr(),
            jac.data_ptr(),
            torch.get_num_threads(),
        )
        if status != 0:
            raise MemoryError(f"deform_jacobian: no memory for the blocks of {m} points")
        out_g, out_jac = torch.empty_like(g), torch.empty_like(jac)
        out_g[order], out_jac[order] = g, jac
    return out_g, out_jac


def trilinear(grid: Tensor, unit: Tensor, channel: Tensor | None = None) -> Tensor | None:
    """Trilinear reads ``(n,)`` of ``grid (C, R, R, R)`` (``[c, z, y, x]``) at ``unit (n, 3)``
    (``[-1, 1]`` box units, ``x, y, z``) of channels ``channel (n,)`` (None: 0), no autograd:
    ``torch.nn.functional.grid_sample(mode="bilinear", padding_mode="border",
    align_corners=True)`` to float32 round-off, ~10× faster on CPU. None without the kernel
    or for tensors it does not take (not float32 CPU), and the caller uses ``grid_sample``."""
    lib = _library()
    if lib is None or not all(
        t.dtype == torch.float32 and t.device.type == "cpu" for t in (grid, unit)
    ):
        return None
    g = grid.detach().contiguous()
    u = unit.detach().reshape(-1, 3).contiguous()
    ch = None if channel is None else channel.to(torch.int64).contiguous()
    out = torch.empty(u.shape[0], dtype=torch.float32)
    r2, r1, r0 = g.shape[-3:]
    lib.phrit_trilinear(
        g.data_ptr(),
        r0,
        r1,
        r2,
        u.data_ptr(),
        None if ch is None else ch.data_ptr(),
        out.data_ptr(),
        u.shape[0],
        torch.get_num_threads(),
    )
    return out


def deform_blend(
    deform: DeformNet,
    points: Tensor,
    slot_part: Tensor,
    slot_vertex: Tensor,
    slot_weight: Tensor,
    cond: Tensor,
    frames: Tensor,
    num_vertices: int,
) -> Tensor:
    """``Σ_i w_i D_i g_i(y)`` over the slots, for every hand: ``(B, V, 3)`` float32.

    Args:
        deform: the (skip-form, :func:`supports`) DeformNet ``g``.
        points: ``(L, Q, 3)`` part-local canonical points of the ``L`` slots (metres).
        slot_part: ``(L,)`` long, each slot's part.
        slot_vertex, slot_weight: ``(L, Q)`` long / float, each point's vertex and skinning
            weight (0 for padding).
        cond: ``(B, 16, C)`` per-part conditioning.
        frames: ``(B, 16, 4, 4)`` posed part frames ``D_i``.
        num_vertices: ``V``.

    Differentiable with respect to ``cond`` and ``frames`` (hence keypoints and γ), by the
    kernel's own backward; *not* with respect to the DeformNet's stage weights, whose
    gradients would silently be missing: call it under autograd only with them frozen
    (``requires_grad=False``, as the fitting and the image heads' frozen layers have them),
    on CPU tensors, after :func:`available` is True.
    """
    lib = _library()
    if lib is None:
        raise RuntimeError(f"the fused kernel is not available: {_state['reason']}")
    if torch.is_grad_enabled() and len(deform.stages) > MAX_STAGES:
        raise ValueError(f"the kernel's backward takes at most {MAX_STAGES} stages")
    f32 = torch.float32
    w0, b0, w1, b1 = _folded(deform, cond)
    consts = (
        points.detach().to(f32).contiguous(),
        slot_part.to(torch.int64).contiguous(),
        slot_vertex.to(torch.int64).contiguous(),
        slot_weight.detach().to(f32).contiguous(),
        w0,
        w1,
        b1,
        float(deform.point_scale),
    )
    return _DeformBlend.apply(b0, frames[..., :3, :].to(f32), lib, consts, int(num_vertices))


def _elementwise_ok(*tensors: Tensor) -> bool:
    return all(
        t.dtype == torch.float32 and t.device.type == "cpu" and t.is_contiguous() for t in tensors
    )


def softplus_and_slope(z: Tensor, beta: float) -> tuple[Tensor, Tensor] | None:
    """``(softplus_β(z), σ(β z))`` of a float32 CPU tensor in one pass of the kernel's
    polynomials (no autograd; absolute error ~1e-7 / β in the value, ~5e-6 relative in the
    slope's far tail, ~1e-7 elsewhere); None when the kernel is not built or ``z`` is not a
    contiguous float32 CPU tensor.
    """
    lib = _library()
    if lib is None or not _elementwise_ok(z):
        return None
    value, slope = torch.empty_like(z), torch.empty_like(z)
    lib.phrit_softplus_slope(
        z.data_ptr(),
        value.data_ptr(),
        slope.data_ptr(),
        z.numel(),
        float(beta),
        torch.get_num_threads(),
    )
    return value, slope


def softplus_pair_backward(
    value_bar: Tensor, slope_bar: Tensor, slope: Tensor, beta: float
) -> Tensor | None:
    """The adjoint of :func:`softplus_and_slope` given both outputs' adjoints (same shape):
    ``z̄ = σ (h̄ + β (1 − σ) σ̄)`` in one pass; None without the kernel or for other than
    contiguous float32 CPU tensors."""
    lib = _library()
    if lib is None or not _elementwise_ok(value_bar, slope_bar, slope):
        return None
    if value_bar.shape != slope.shape or slope_bar.shape != slope.shape:
        raise ValueError(
            f"softplus_pair_backward: shapes {tuple(value_bar.shape)}, "
            f"{tuple(slope_bar.shape)}, {tuple(slope.shape)} do not match"
        )
    out = torch.empty_like(slope)
    lib.phrit_softplus_pair_backward(
        value_bar.data_ptr(),
        slope_bar.data_ptr(),
        slope.data_ptr(),
        out.data_ptr(),
        slope.numel(),
        float(beta),
        torch.get_num_threads(),
    )
    return out


def slope_adjoint_(delta_bar: Tensor, slope: Tensor, dh: Tensor, beta: float) -> Tensor | None:
    """The adjoint of ``δ = D σ(βz)`` for ``delta_bar, slope (R, H)`` and ``dh`` ``D`` ``(R, H)``
    or ``(1, H)``: returns ``z̄ = β σ (1 − σ) δ̄ D`` and overwrites ``delta_bar`` with
    ``δ̄ σ`` (the adjoint of ``D``); one pass. None (nothing written) without the kernel or
    for other than contiguous float32 CPU tensors."""
    lib = _library()
    if lib is None or not _elementwise_ok(delta_bar, slope, dh):
        return None
    rows, hidden = delta_bar.shape
    if slope.shape != delta_bar.shape or dh.shape not in ((rows, hidden), (1, hidden)):
        raise ValueError(
            f"slope_adjoint_: shapes {tuple(delta_bar.shape)}, {tuple(slope.shape)}, "
            f"{tuple(dh.shape)} do not match"
        )
    out = torch.empty_like(delta_bar)
    lib.phrit_slope_adjoint(
        delta_bar.data_ptr(),
        slope.data_ptr(),
        dh.data_ptr(),
        out.data_ptr(),
        rows,
        hidden,
        hidden if dh.shape[0] == rows else 0,
        float(beta),
        torch.get_num_threads(),
    )
    return out
