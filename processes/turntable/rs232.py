"""The turntable's RS-232 driver: a positioning drive that closes its own loop (ascii_protocol.py).

The drive is sent position setpoints, not motor commands (`positioning = True`: the process does not
run its PID). The limits hold here, whatever the caller asks: every setpoint is clamped to
[psi_min_deg, psi_max_deg] and slewed at psi_rate_max_dps from the last one sent, and VEL is set to
that rate at start. Each tick: `MOV` when the setpoint changed, then `POS?` (at 115200 baud the two
take ~3 ms, inside the 5 ms tick). A reply that does not come within `table_timeout_s`, garbage, an
`ERR` reply or a fault status raises `TableError`; the process shows it as a fault, sends `STOP`
and tries again on the next tick.
"""

from __future__ import annotations

import time
from typing import Any, Callable

from .ascii_protocol import EOL, MAX_LINE, AsciiTable, ProtocolError, status_text

PARAMS = {
    "table_port": "/dev/ttyS0",
    "table_baud": 115200,
    "table_timeout_s": 0.02,
    "table_status_every": 20,  # ticks between status polls (STA?): 10 Hz at 200 Hz
}


class TableError(RuntimeError):
    """The drive did not answer, answered garbage, refused, or reports a fault."""


class LinePort:
    """Request/reply lines on a byte port (pyserial's Serial or alike), with a deadline per reply."""

    def __init__(self, port: Any, timeout_s: float) -> None:
        self.port, self.timeout_s = port, timeout_s
        self.buf = bytearray()

    def ask(self, line: bytes) -> bytes:
        self.port.reset_input_buffer()
        self.buf.clear()
        self.port.write(line)
        end = time.monotonic() + self.timeout_s
        while time.monotonic() < end:
            self.buf += self.port.read(max(1, self.port.in_waiting))
            k = self.buf.find(EOL)
            if k >= 0:
                reply = bytes(self.buf[:k])
                del self.buf[:k + len(EOL)]
                return reply
            if len(self.buf) > MAX_LINE:
                raise TableError(f"the drive sent {len(self.buf)} bytes without a line end for {line.strip()!r}: "
                                 f"{bytes(self.buf[:24])!r}...")
        raise TableError(f"the drive did not answer {line.strip().decode()!r} within {1e3 * self.timeout_s:g} ms"
                         + (f" (partial: {bytes(self.buf)!r})" if self.buf else ""))


class Device:
    positioning = True  # the drive closes the position loop: command(psi) takes a setpoint in degrees

    def __init__(self, p: dict[str, Any], write: Callable[[str, Any], int], port: Any = None) -> None:
        self.lo, self.hi, self.rate_max = p["psi_min_deg"], p["psi_max_deg"], p["psi_rate_max_dps"]
        if port is None:
            import serial  # pyserial: only a real table needs it

            port = serial.Serial(p["table_port"], p["table_baud"], timeout=min(0.005, p["table_timeout_s"]))
        self.proto, self.line = AsciiTable(), LinePort(port, p["table_timeout_s"])
        self.status_every, self._ticks = int(p["table_status_every"]), 0
        self._call("VEL", self.rate_max)
        self.psi = self._position()
        self.sent = min(self.hi, max(self.lo, self.psi))  # the last setpoint sent: where the slew starts
        self._want = self.sent

    def _call(self, command: str, value: float | None = None) -> None:
        self._checked(self.proto.parse_ok, command, value)

    def _position(self) -> float:
        return self._checked(self.proto.parse_position, "POS?")

    def _checked(self, parse, command: str, value: float | None = None):
        reply = self.line.ask(self.proto.request(command, value))
        try:
            return parse(reply)
        except ProtocolError as exc:
            raise TableError(f"{command}{'' if value is None else f' {value:+.4f}'}: {exc}") from None

    def command(self, psi_deg: float) -> None:
        self._want = float(psi_deg)

    def step(self, dt: float) -> float:
        """Send the (limited) setpoint if it moved, read the encoder; TableError on any failure."""
        want = min(self.hi, max(self.lo, self._want))
        step = self.rate_max * dt
        setpoint = self.sent + min(step, max(-step, want - self.sent))
        if setpoint != self.sent:
            self._call("MOV", setpoint)
            self.sent = setpoint
        self.psi = self._position()
        self._ticks += 1
        if self._ticks % self.status_every == 0:
            bits = self._checked(self.proto.parse_status, "STA?")
            if bits & 4:
                raise TableError(f"the drive reports a fault (status 0x{bits:x}: {status_text(bits)})")
        return self.psi

    def stop(self) -> None:
        """Stop where it is (best effort: after a failure the drive may not answer)."""
        try:
            self._call("STOP")
        except TableError:
            pass
        self.sent = self._want = self.psi
