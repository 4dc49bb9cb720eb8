"""The tunnel's pitot driver: a pitot-static pressure transducer and a thermometer on a serial line.

The instrument is assumed to stream ASCII lines `Q=<Pa> T=<degC>` (dynamic pressure, air temperature),
CR LF terminated, at any rate; the static pressure is the `p_pa` parameter (the lab's barometer). Then
rho = p / (R T) and V = sqrt(2 q / rho) (q < 0, a transducer's zero offset at wind off, reads as V 0).
A line that does not parse is counted and skipped; no valid line for `pitot_timeout_s` raises
TunnelError, which the process shows as its fault state.
"""

from __future__ import annotations

import math
import time
from typing import Any

from .freestream import density

PARAMS = {"pitot_port": "/dev/ttyUSB2", "pitot_baud": 9600, "pitot_timeout_s": 2.0}
Q_MAX = 2000.0  # Pa: above 55 m/s at sea level, more than this tunnel's 40 m/s (tunnel.V's limits hold)


class TunnelError(RuntimeError):
    """The pitot/thermometer stream stopped or cannot be opened."""


def parse_line(line: bytes) -> tuple[float, float]:
    """(q Pa, T degC) of one instrument line; ValueError naming what is wrong."""
    try:
        fields = dict(f.split("=", 1) for f in line.decode("ascii").split())
        q, t = float(fields["Q"]), float(fields["T"])
    except (UnicodeDecodeError, ValueError, KeyError):
        raise ValueError(f"pitot line {line!r} is not 'Q=<Pa> T=<degC>'") from None
    if not (-Q_MAX < q < Q_MAX and -30.0 < t < 60.0):  # (NaN fails these too)
        raise ValueError(f"pitot line {line!r}: q must be within ±{Q_MAX:g} Pa and T within -30…60 degC")
    return q, t


class Device:
    def __init__(self, p: dict[str, Any], port: Any = None) -> None:
        if port is None:
            import serial  # pyserial: only a real instrument needs it

            try:
                port = serial.Serial(p["pitot_port"], p["pitot_baud"], timeout=0)
            except (serial.SerialException, ValueError) as exc:
                raise TunnelError(f"cannot open the pitot instrument at {p['pitot_port']}: {exc}") from None
        self.port, self.p_pa, self.timeout_s = port, float(p["p_pa"]), float(p["pitot_timeout_s"])
        self.buf = bytearray()
        self.bad = 0
        self.V, self.rho = 0.0, density(self.p_pa, 288.15)
        self._heard = time.monotonic()

    def step(self, dt: float, V_set: float) -> tuple[float, float]:
        self.buf += self.port.read(self.port.in_waiting or 0)
        *lines, rest = bytes(self.buf).split(b"\r\n")
        self.buf[:] = rest[-256:]  # a runaway line without an end is cut
        for line in lines:
            try:
                q, t = parse_line(line)
            except ValueError:
                self.bad += 1
                continue
            self.rho = density(self.p_pa, t + 273.15)
            self.V = math.sqrt(2.0 * max(q, 0.0) / self.rho)
            self._heard = time.monotonic()
        if time.monotonic() - self._heard > self.timeout_s:
            raise TunnelError(f"no valid pitot line for {time.monotonic() - self._heard:.1f} s "
                              f"(timeout {self.timeout_s:g} s; {self.bad} bad lines)")
        return self.V, self.rho
