"""The tunnel's pitot driver: a pitot-static pressure transducer and a thermometer on a serial line.

The instrument is assumed to stream ASCII lines `Q=<Pa> T=<degC>` (dynamic pressure, air temperature),
CR LF terminated, at any rate; the static pressure is the `p_pa` parameter (the lab's barometer). Then
rho = p / (R T) and V = sqrt(2 q / rho); a q down to -Q_OFFSET (a transducer's zero offset at wind off)
reads as V 0. A line that does not parse or reads a non-physical value (q outside -Q_OFFSET..Q_MAX, T
outside T_MIN..T_MAX degC, V above V_MAX) is counted, skipped and said in the process's health; nothing is
published before the first valid line, and no valid line for `pitot_timeout_s` raises TunnelError naming
the port and what came instead, which the process shows as its fault state.

A serial line that fails (an unplugged USB adapter, a line hung up) is closed and raises TunnelError
(`lost <port>: ...`); each later call tries to open it again (`cannot open the pitot instrument at
<port>: ...` until it is back: a udev by-id link finds a replugged adapter under its old name). The
reopened line starts afresh, as at start: no half line or reading from before the loss is taken, and
the timeout counts from the reopening.
"""

from __future__ import annotations

import math
import re
import time
from typing import Any

from processes.serial_line import LINE_ERRORS, lost, open_port

from .freestream import density

PARAMS = {"pitot_port": "/dev/ttyUSB2", "pitot_baud": 9600, "pitot_timeout_s": 2.0}
Q_MAX = 2000.0  # Pa: above 55 m/s at sea level, more than this tunnel's 40 m/s
Q_OFFSET = 20.0  # Pa: 1 % of a 2 kPa transducer's span; more negative is tubes swapped or a fault, not a zero
T_MIN, T_MAX = -30.0, 60.0  # degC: the lab's air, with margin
V_MAX = 60.0  # m/s: tunnel.V's upper limit (process.py takes it from here)
MAX_LINE = 64  # bytes: a line is about 20; this many without a line end is noise
LINE = re.compile(rb"Q=(\S+) T=(\S+)")


class TunnelError(RuntimeError):
    """The pitot/thermometer stream stopped or cannot be opened."""


def parse_line(line: bytes) -> tuple[float, float]:
    """(q Pa, T degC) of one instrument line (its CR LF taken off); ValueError naming what is wrong."""
    m = LINE.fullmatch(line) if len(line) <= MAX_LINE else None
    try:
        q, t = float(m[1]), float(m[2])
    except (TypeError, ValueError):  # TypeError: no match
        raise ValueError(f"pitot line {line[:MAX_LINE]!r} is not 'Q=<Pa> T=<degC>'") from None
    if not -Q_OFFSET <= q <= Q_MAX:  # (NaN fails these too)
        why = " (more than a zero offset: pressure tubes swapped?)" if q < 0 else ""
        raise ValueError(f"pitot line {line!r}: q = {q:g} Pa is outside -{Q_OFFSET:g}..{Q_MAX:g} Pa{why}")
    if not T_MIN <= t <= T_MAX:
        raise ValueError(f"pitot line {line!r}: T = {t:g} degC is outside {T_MIN:g}..{T_MAX:g} degC")
    return q, t


def reading(line: bytes, p_pa: float) -> tuple[float, float]:
    """(V m/s, rho kg/m^3) of one instrument line at static pressure p_pa; ValueError naming what is wrong."""
    q, t = parse_line(line)
    rho = density(p_pa, t + 273.15)
    V = math.sqrt(2.0 * max(q, 0.0) / rho)
    if V > V_MAX:  # hot or thin air: a q within Q_MAX can still be faster than tunnel.V may be
        raise ValueError(f"pitot line {line!r}: V = {V:.1f} m/s (at rho {rho:.3f} kg/m^3) is above {V_MAX:g} m/s")
    return V, rho


class Device:
    """`step(dt, V_set) -> (V, rho)` of the last valid line, None before the first (V_set unused: the
    tunnel's own controller holds its speed). `bad` counts the lines refused, `last_bad` says why."""

    def __init__(self, p: dict[str, Any]) -> None:
        self.name, self._baud = p["pitot_port"], p["pitot_baud"]
        self.port = self._open()
        self.p_pa, self.timeout_s = float(p["p_pa"]), float(p["pitot_timeout_s"])
        self.buf = bytearray()
        self.bad, self.last_bad = 0, ""
        self._bad_since = self._said = 0  # bad lines since the last valid one; `bad` when problems() last spoke
        self.got: tuple[float, float] | None = None
        self._heard = time.monotonic()

    def _open(self) -> Any:
        return open_port(self.name, self._baud, TunnelError, "the pitot instrument at ", timeout=0)

    def _read(self) -> bytes:
        if self.port is None:  # lost: tried again each call, so a replugged adapter is taken back
            self.port = self._open()
            self.buf.clear()  # afresh, as at start
            self.got, self._heard, self._bad_since = None, time.monotonic(), 0
        try:
            return self.port.read(self.port.in_waiting or 0)
        except LINE_ERRORS as exc:  # the adapter unplugged, the line hung up
            error = lost(self.port, self.name, TunnelError, exc)
            self.port = None
            raise error from None

    def step(self, dt: float, V_set: float) -> tuple[float, float] | None:
        *lines, rest = bytes(self.buf + self._read()).split(b"\r\n")
        self.buf[:] = rest[:MAX_LINE + 1]  # a runaway line keeps its head only: too long, it is refused when it ends
        for line in lines:
            try:
                self.got = reading(line, self.p_pa)
            except ValueError as exc:
                self.bad, self._bad_since, self.last_bad = self.bad + 1, self._bad_since + 1, str(exc)
                continue
            self._heard, self._bad_since = time.monotonic(), 0
        quiet = time.monotonic() - self._heard
        if quiet > self.timeout_s:
            raise TunnelError(f"no valid pitot line from {self.name} for {quiet:.1f} s (timeout {self.timeout_s:g} s): "
                              f"{self._instead()}")
        return self.got

    def _instead(self) -> str:
        """What came instead of a valid line since the last one."""
        if self._bad_since:
            return f"{self._bad_since} bad lines, the last: {self.last_bad}"
        return f"only an unfinished line {bytes(self.buf)!r}" if self.buf else "nothing (the instrument is silent)"

    def problems(self) -> str:
        """The lines refused so far, when more came since the last call that said something ('' if none)."""
        if self.bad == self._said:
            return ""
        self._said = self.bad
        return f"pitot: {self.bad} bad lines so far, the last: {self.last_bad}"
