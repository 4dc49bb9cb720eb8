"""A drift-free rate loop: ticks on an absolute grid t0 + k*period, sleep plus an optional final spin."""

from __future__ import annotations

import ctypes
import os
import sys
from array import array
from time import perf_counter, sleep

import numpy as np


def lower_timer_slack(ns: int = 1) -> bool:
    """Ask Linux for a 1 ns timer slack (default 50 us) so that sleeps end closer to their deadline."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(29, ctypes.c_ulong(ns), 0, 0, 0) == 0  # PR_SET_TIMERSLACK
    except (OSError, AttributeError):
        return False


def realtime(priority: int) -> bool:
    """Run this thread, and the threads it starts from now on, at SCHED_FIFO `priority`; False without the
    right to (root, CAP_SYS_NICE or an rtprio limit)."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        return False
    return True


def p50_p99(a: np.ndarray) -> tuple[float, float]:
    """The median and 99th percentile (nearest rank) of a non-empty array, from one partition.

    Health readings run on a thread beside the timed loop and hold the GIL while they compute: this takes
    half of np.percentile's time (0.35 against 0.64 ms for a reading's three, warm)."""
    n = len(a)
    k50, k99 = round(0.5 * (n - 1)), round(0.99 * (n - 1))  # numpy's method="nearest"
    part = np.partition(a, (k50, k99))
    return float(part[k50]), float(part[k99])


class RateLoop:
    """`wait()` returns at the next tick; late ticks count as overruns and missed ticks are skipped."""

    def __init__(self, rate_hz: float, spin_s: float = 0.0, window: int = 4096) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate must be > 0 Hz, got {rate_hz!r}")
        self.period = 1.0 / rate_hz
        self.spin_s = float(spin_s)
        self.t0 = perf_counter()
        self.k = 0
        self.ticks = 0
        self.overruns = 0
        self.skipped = 0
        # ring buffers as array('d'), not numpy: a numpy item store is a dtype dispatch, and at 1 kHz on cold
        # caches the loop's own bookkeeping is a tenth of an idle loop's CPU
        self.window = window
        self.lateness = array("d", bytes(8 * window))  # seconds past each deadline
        self.tick_times = array("d", bytes(8 * window))

    def wait(self) -> float:
        """Sleep to the next deadline; returns the deadline (perf_counter seconds)."""
        self.k += 1
        deadline = self.t0 + self.k * self.period
        now = perf_counter()
        if now > deadline + self.period:  # a whole period late: skip the missed ticks, stay on the grid
            missed = int((now - deadline) / self.period)
            self.k += missed
            self.skipped += missed
            self.overruns += 1
            deadline = self.t0 + self.k * self.period
        remaining = deadline - now
        if remaining > self.spin_s:
            sleep(remaining - self.spin_s)
        if self.spin_s:
            while perf_counter() < deadline:
                pass
        woke = perf_counter()
        i = self.ticks % self.window
        self.lateness[i] = woke - deadline if woke > deadline else 0.0
        self.tick_times[i] = woke
        self.ticks += 1
        return deadline

    def step_done(self) -> None:
        """Call at the end of a step: a step that ran past the next deadline is an overrun."""
        if perf_counter() > self.t0 + (self.k + 1) * self.period:
            self.overruns += 1

    def stats(self) -> dict[str, float]:
        n = min(self.ticks, self.window)
        if n < 2:
            return {"rate_hz": 0.0, "late_p50_us": 0.0, "late_p99_us": 0.0}
        times = np.frombuffer(self.tick_times, count=n)
        span = times.max() - times.min()
        p50, p99 = p50_p99(np.frombuffer(self.lateness, count=n))
        return {"rate_hz": (n - 1) / span if span > 0 else 0.0, "late_p50_us": p50 * 1e6, "late_p99_us": p99 * 1e6}
