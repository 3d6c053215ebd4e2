"""Periodic progress lines for the world's long steps (``make data``).

:class:`Progress` logs "<what>: <done>/<total> <unit>, <seconds> s" through the step's module
logger when at least ``every`` seconds (10 by default) have passed since the step started or
since its previous line, and once when the step is complete: a step that takes longer than
``every`` shows that it is running, a short one logs a single line at its end.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

__all__ = ["Progress"]


class Progress:
    """Progress of one step of ``total`` items (``unit``: what an item is, e.g. "posed hands").

    Args:
        log: the step's module logger (lines at INFO).
        what: the step, e.g. "fitting the MANO-format model".
        clock: seconds (``time.monotonic``; a test passes its own).
    """

    def __init__(
        self,
        log: logging.Logger,
        what: str,
        total: int,
        unit: str,
        every: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.log, self.what, self.total, self.unit = log, what, int(total), unit
        self.every, self.clock = float(every), clock
        self.done = 0
        self.start = self._last = clock()

    def advance(self, n: int = 1) -> None:
        """``n`` more items done: a line when ``every`` seconds have passed since the last one,
        or when this completes the step (``n`` = 0: nothing)."""
        if n <= 0:
            return
        self.done += int(n)
        now = self.clock()
        if self.done >= self.total or now - self._last >= self.every:
            self._last = now
            self.log.info(
                "%s: %d/%d %s, %.0f s",
                self.what,
                self.done,
                self.total,
                self.unit,
                now - self.start,
            )
