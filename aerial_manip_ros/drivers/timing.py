"""Loop timing and log throttling shared by the drivers (standard library only, so importing it
pulls in neither pymavlink nor dynamixel_sdk)."""

from __future__ import annotations

import logging
import math
import os
import threading
import time

CATCH_UP_S = 0.05
"""A periodic loop catches up on ticks up to this late; after a longer stall it skips them."""


def make_thread_realtime(priority: int) -> str | None:
    """Put the calling thread in SCHED_FIFO at ``priority`` (1-99; 0: leave it alone), so that
    it runs when its deadline comes even if other processes keep the cores busy. Returns why
    it could not (no CAP_SYS_NICE / RLIMIT_RTPRIO, not Linux), or None."""
    if priority <= 0:
        return None
    try:
        os.sched_setscheduler(threading.get_native_id(), os.SCHED_FIFO,
                              os.sched_param(priority))
    except (AttributeError, OSError) as err:
        return f"SCHED_FIFO {priority} refused ({err}); running at normal priority"
    return None


def next_deadline(deadline: float, period: float, now: float) -> tuple[float, int]:
    """The absolute deadline after ``deadline`` (s). A tick that is late runs at once, so the
    average rate holds through scheduling jitter; after a stall of more than ``CATCH_UP_S`` the
    missed periods are skipped instead (phase kept), so no long burst of stale commands goes
    out. Returns (deadline, periods skipped)."""
    deadline += period
    late = now - deadline
    if late <= max(period, CATCH_UP_S):
        return deadline, 0
    skipped = int(late // period)
    return deadline + skipped * period, skipped


class ThrottledLog:
    """Warnings at most once per ``interval_s`` for each key (keeps a flood out of the log)."""

    def __init__(self, log: logging.Logger, interval_s: float = 1.0) -> None:
        self.log = log
        self.interval_s = interval_s
        self._last: dict[str, float] = {}

    def may(self, key: str) -> bool:
        """True, and the key's clock restarted, when ``key`` may log now."""
        now = time.monotonic()
        if now - self._last.get(key, -math.inf) < self.interval_s:
            return False
        self._last[key] = now
        return True

    def warning(self, key: str, message: str) -> None:
        if self.may(key):
            self.log.warning(message)
