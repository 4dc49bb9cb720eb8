"""The turntable's RS-232 driver: a positioning drive that closes its own loop.

The drive is sent position setpoints, not motor commands (`positioning = True`: the process does not
run its PID). The limits hold here, whatever the caller asks: every setpoint is clamped to
[psi_min_deg, psi_max_deg] and slewed at psi_rate_max_dps from the last one sent, and VEL is set to
that rate at start. Each tick: `MOV` when the setpoint changed, then `POS?` (at 115200 baud the two
take ~3 ms, inside the 5 ms tick). A reply that does not come within `table_timeout_s`, garbage, an
`ERR` reply, a fault status or a request the port does not take within a tick (its output held off)
raises `TableError`; the process shows it as a fault, sends `STOP` and tries again on the next tick.

An I/O error on the port (an unplugged USB adapter, a line hung up) closes it and is a `TableError`
saying `lost <port>: ...`; each later tick tries to open it again (`cannot open <port>: ...` until it is
back: a udev by-id link finds a replugged adapter under its old name), and `stop()` meanwhile only
re-synchronises the setpoint, with no port to send STOP on. The first tick on the reopened port does
what setup does for the drive: `VEL`, then `STOP` (the STOP the process sent while the line was down never
arrived) instead of a `MOV`, and the setpoint starts again from the encoder's `POS?`.

The drive's command set is a class named by `table_protocol` ("module:Class", checked when hosts.yaml
loads; ascii_protocol.AsciiTable by default), so another drive is another small class. Its instances need:

- `eol: bytes`, the end of every reply line, and `max_line: int`, the longest reply that is not garbage;
- `request(command, value=None) -> bytes`: the request line, eol included, for the driver's commands
  `VEL` (value: deg/s), `MOV` (value: deg), `POS?`, `STA?`, `STOP`;
- `parse_ok(line)` for the replies to VEL, MOV and STOP; `parse_position(line) -> float`, the table angle
  in degrees; `parse_status(line) -> int`, the drive's status as ascii_protocol.STATUS_BITS (4: fault).

Each `line` is a reply without its eol; a parser raises ascii_protocol.ProtocolError naming a bad one.
"""

from __future__ import annotations

import importlib
import time
from typing import Any, Callable

from processes.serial_line import LINE_ERRORS, lost, open_port

from .ascii_protocol import ProtocolError, status_text

PARAMS = {
    "table_port": "/dev/ttyS0",
    "table_baud": 115200,
    "table_timeout_s": 0.02,
    "table_status_every": 20,  # ticks between status polls (STA?): 10 Hz at 200 Hz
    "table_protocol": "processes.turntable.ascii_protocol:AsciiTable",  # the drive's command set: "module:Class"
}
PROTOCOL = ("eol", "max_line", "request", "parse_ok", "parse_position", "parse_status")  # what it must have
# One tick at the process's 200 Hz. A request line is a few bytes that the OS buffer takes at once: a port
# that does not take it within a tick is held off (flow control) or stuck, and the tick must not wait on it.
TICK_S = 0.005


def protocol_class(path: str) -> type:
    """The protocol class `path` ("module:Class") names; ValueError saying what is wrong with it."""
    module, _, name = path.partition(":")
    if not (module and name):
        raise ValueError(f"table_protocol = {path!r} must be module:Class, e.g. {PARAMS['table_protocol']!r}")
    try:
        mod = importlib.import_module(module)
    except Exception as exc:  # noqa: BLE001 - any import failure is a config error to report
        raise ValueError(f"table_protocol = {path!r}: cannot import {module!r} ({type(exc).__name__}: {exc})") from None
    cls = getattr(mod, name, None)
    if cls is None:
        raise ValueError(f"table_protocol = {path!r}: module {module} has no {name!r}")
    missing = [m for m in PROTOCOL if not hasattr(cls, m)]
    if not isinstance(cls, type) or missing:
        raise ValueError(f"table_protocol = {path!r} is not a protocol class"
                         + (f" (it has no {', '.join(missing)})" if isinstance(cls, type) else "")
                         + ": see processes/turntable/rs232.py for what one needs")
    return cls


class TableError(RuntimeError):
    """The drive did not answer, answered garbage, refused, reports a fault, or its port did not take a request."""


def _write_timeout(exc: OSError) -> bool:
    """Whether exc is a write that timed out (the port held off), not a port that failed."""
    try:
        from serial import SerialTimeoutException
    except ImportError:  # a port that is not pyserial's
        return isinstance(exc, TimeoutError)
    return isinstance(exc, (SerialTimeoutException, TimeoutError))


class LinePort:
    """Request/reply lines on a byte port (pyserial's Serial or alike), with a deadline per reply. A port
    that fails (OSError but a write timeout, termios.error) raises that error: the Device's to handle."""

    def __init__(self, port: Any, timeout_s: float, eol: bytes, max_line: int) -> None:
        self.port, self.timeout_s, self.eol, self.max_line = port, timeout_s, eol, max_line
        self.buf = bytearray()

    def ask(self, line: bytes) -> bytes:
        name = line.strip().decode("ascii", "replace")
        self.port.reset_input_buffer()
        self.buf.clear()
        try:
            self.port.write(line)
        except OSError as exc:  # pyserial's errors are OSErrors, its write timeout too
            if not _write_timeout(exc):
                raise
            raise TableError(f"the port did not take {name!r}: {exc}") from None
        end = time.monotonic() + self.timeout_s
        while time.monotonic() < end:
            self.buf += self.port.read(max(1, self.port.in_waiting))
            k = self.buf.find(self.eol)
            if k >= 0:
                reply = bytes(self.buf[:k])
                del self.buf[:k + len(self.eol)]
                return reply
            if len(self.buf) > self.max_line:
                raise TableError(f"the drive sent {len(self.buf)} bytes without a line end for {name!r}: "
                                 f"{bytes(self.buf[:24])!r}...")
        raise TableError(f"the drive did not answer {name!r} within {1e3 * self.timeout_s:g} ms"
                         + (f" (partial: {bytes(self.buf)!r})" if self.buf else ""))


class Device:
    positioning = True  # the drive closes the position loop: command(psi) takes a setpoint in degrees

    def __init__(self, p: dict[str, Any], write: Callable[[str, Any], int], port: Any = None) -> None:
        self.lo, self.hi, self.rate_max = p["psi_min_deg"], p["psi_max_deg"], p["psi_rate_max_dps"]
        self.name, self._baud, self._read_s = p["table_port"], p["table_baud"], min(TICK_S, p["table_timeout_s"])
        self.proto = protocol_class(p["table_protocol"])()
        self.line = LinePort(self._open() if port is None else port, p["table_timeout_s"], self.proto.eol,
                             self.proto.max_line)
        self.status_every, self._ticks, self._drive_fault = int(p["table_status_every"]), 0, ""
        self._reopened = False  # the port was opened again: the drive set up again, the setpoint from the encoder
        self._call("VEL", self.rate_max)
        self.psi = self._position()
        self.sent = min(self.hi, max(self.lo, self.psi))  # the last setpoint sent: where the slew starts
        self._want = self.sent

    def _call(self, command: str, value: float | None = None) -> None:
        self._checked(self.proto.parse_ok, command, value)

    def _position(self) -> float:
        return self._checked(self.proto.parse_position, "POS?")

    def _open(self) -> Any:
        return open_port(self.name, self._baud, TableError, timeout=self._read_s, write_timeout=TICK_S)

    def _checked(self, parse, command: str, value: float | None = None):
        try:
            reply = self.line.ask(self.proto.request(command, value))
        except LINE_ERRORS as exc:  # unplugged, hung up
            error = lost(self.line.port, self.name, TableError, exc)
            self.line.port = None
            raise error from None
        try:
            return parse(reply)
        except ProtocolError as exc:
            raise TableError(f"{command}{'' if value is None else f' {value:+.4f}'}: {exc}") from None

    def command(self, psi_deg: float) -> None:
        self._want = float(psi_deg)

    def step(self, dt: float) -> float:
        """Send the (limited) setpoint if it moved, read the encoder; TableError on any failure."""
        if self.line.port is None:  # lost: tried again each tick, so a replugged adapter is taken back
            self.line.port = self._open()
            self._reopened = True
        if self._reopened:  # until it all went through: the drive's state after the loss is not known
            self._call("VEL", self.rate_max)
            self._call("STOP")
            self.psi = self._position()
            self.sent = self._want = min(self.hi, max(self.lo, self.psi))  # as setup: the slew starts here
            self._reopened = False
        else:
            want = min(self.hi, max(self.lo, self._want))
            step = self.rate_max * dt
            setpoint = self.sent + min(step, max(-step, want - self.sent))
            if setpoint != self.sent:
                self._call("MOV", setpoint)
                self.sent = setpoint
            self.psi = self._position()
        self._ticks += 1
        # a drive in fault stays so until its status says otherwise, and is asked every tick meanwhile: a
        # good POS? between two status polls must not clear the process's fault state
        if self._drive_fault or self._ticks % self.status_every == 0:
            bits = self._checked(self.proto.parse_status, "STA?")
            self._drive_fault = f"the drive reports a fault (status 0x{bits:x}: {status_text(bits)})" if bits & 4 else ""
        if self._drive_fault:
            raise TableError(self._drive_fault)
        return self.psi

    def stop(self) -> None:
        """Stop where it is (best effort: after a failure the drive may not answer; a lost port is not
        opened here, but at the next step, which sends STOP first)."""
        if self.line.port is not None:
            try:
                self._call("STOP")
            except TableError:
                pass
        self.sent = self._want = self.psi
