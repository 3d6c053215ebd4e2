"""Helpers of the reliability tests: small valid MANO-format fields, hand-assembled pickles."""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Iterator

import numpy as np
import scipy.sparse as sp

from phrit.conventions import MANO_PARENTS

ROOT_PARENT = 4294967295  # the real MANO_RIGHT.pkl's root parent


def model_fields(nv: int = 12, seed: int = 0) -> dict:
    """A valid (tiny) MANO-format model dict: rows of weights and J_regressor sum to 1."""
    rng = np.random.default_rng(seed)
    weights = rng.random((nv, 16))
    weights /= weights.sum(1, keepdims=True)
    reg = rng.random((16, nv)) * (rng.random((16, nv)) < 0.5)
    reg[:, 0] += 1e-3  # no all-zero row
    reg /= reg.sum(1, keepdims=True)
    return {
        "v_template": rng.normal(size=(nv, 3)) * 0.05,
        "f": rng.integers(0, nv, size=(2 * nv, 3)).astype(np.uint32),
        "weights": weights,
        "J_regressor": sp.csc_matrix(reg),
        "kintree_table": np.stack([np.r_[ROOT_PARENT, MANO_PARENTS[1:]], np.arange(16)]),
        "shapedirs": rng.normal(size=(nv, 3, 10)) * 1e-3,
        "posedirs": rng.normal(size=(nv, 3, 135)) * 1e-3,
        "hands_components": rng.normal(size=(45, 45)),
        "hands_mean": rng.normal(size=45) * 0.1,
        "J": rng.normal(size=(16, 3)) * 0.05,
        "bs_style": "lbs",
        "bs_type": "lrotmin",
    }


def registration_fields(nv: int = 12, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    return {
        "pose": rng.normal(size=48) * 0.2,
        "betas": rng.normal(size=10),
        "trans": rng.normal(size=3) * 0.1,
        "v": rng.normal(size=(nv, 3)) * 0.05,
        "J_transformed": rng.normal(size=(16, 3)) * 0.05,
        "ncomps": 0,
        "model_name": "MANO_RIGHT.pkl",
    }


@contextlib.contextmanager
def time_limit(seconds: float) -> Iterator[None]:
    """Fail (TimeoutError) if the block runs longer than ``seconds`` (Python code only)."""

    def _alarm(signum, frame):
        raise TimeoutError(f"took longer than {seconds} s")

    old = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _memo(k: int, op: str) -> bytes:
    """BINPUT / BINGET (k < 256) or LONG_BINPUT / LONG_BINGET."""
    if k < 256:
        return (b"q" if op == "put" else b"h") + bytes([k])
    return (b"r" if op == "put" else b"j") + k.to_bytes(4, "little")


def shared_tuple_key_pickle(levels: int = 60) -> bytes:
    """``{t: 1}`` with ``t = (t', t')`` ``levels`` deep: hashing ``t`` visits 2**levels tuples."""
    out = b"\x80\x02}" + b")" + _memo(0, "put") + b"0"  # 0: POP
    for k in range(levels):
        out += _memo(k, "get") + _memo(k, "get") + b"\x86" + _memo(k + 1, "put") + b"0"
    return out + _memo(levels, "get") + b"K\x01s."


def deep_list_pickle(depth: int) -> bytes:
    """``[[[...]]]`` ``depth`` lists deep (no recursion needed to write or load it)."""
    return b"\x80\x02" + b"]" * depth + b"a" * (depth - 1) + b"."
