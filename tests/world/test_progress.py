"""Progress lines of the world's long steps (phrit.world.progress)."""

from __future__ import annotations

import logging

from phrit.world.progress import Progress


def test_a_line_every_ten_seconds_and_one_at_the_end(caplog):
    times = iter([0.0, 4.0, 10.5, 12.0, 19.0, 21.0, 22.0])  # the start, then one per item
    log = logging.getLogger("phrit.world.test_progress")
    progress = Progress(log, "posing", 6, "hands", clock=lambda: next(times))
    with caplog.at_level(logging.INFO, logger=log.name):
        for _ in range(6):
            progress.advance()
    assert [r.getMessage() for r in caplog.records] == [
        "posing: 2/6 hands, 10 s",  # 10.5 s since the start
        "posing: 5/6 hands, 21 s",  # 10.5 s since the previous line
        "posing: 6/6 hands, 22 s",  # the end
    ]


def test_a_short_step_logs_one_line_at_its_end_and_chunks_count_their_items(caplog):
    times = iter([0.0, 1.0, 2.0])
    log = logging.getLogger("phrit.world.test_progress")
    progress = Progress(log, "registering", 16, "scans", clock=lambda: next(times))
    with caplog.at_level(logging.INFO, logger=log.name):
        progress.advance(8)
        progress.advance(8)
    assert [r.getMessage() for r in caplog.records] == ["registering: 16/16 scans, 2 s"]
