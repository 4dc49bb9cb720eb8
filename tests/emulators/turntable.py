"""A positioning turntable drive on a pseudo-terminal, speaking processes/turntable/ascii_protocol.py's command
set: the table moves toward the last MOV at the VEL limit. What a test can make go wrong: `silent` (no reply),
`garbage` (these bytes instead of a reply: a garbled line, a half reply, bytes without a line end), `refuse`
(the next replies are ERR), `fault` (the fault status bit), `chunk` (replies split into pieces written apart),
`held` (seconds the drive holds its input off, as flow control does: the port takes no bytes meanwhile; 0: not).
Every request line is kept in `lines`. TerseDrive is the same drive speaking another command set.
"""

from __future__ import annotations

import termios
import threading
import time

from .base import PtyEmulator


class TableDrive(PtyEmulator):
    eol = b"\r\n"

    def __init__(self, psi0: float = 0.0) -> None:
        super().__init__()
        self.psi, self.setpoint, self.vel = float(psi0), float(psi0), 5.0
        self.silent = self.fault = False
        self._held, self._release = 0.0, threading.Timer(0, lambda: None)
        self.garbage = b""
        self.refuse = 0
        self.chunk = 0
        self.lines: list[str] = []
        self._t = time.monotonic()
        self._buf = bytearray()

    @property
    def held(self) -> float:
        return self._held

    @held.setter
    def held(self, seconds: float) -> None:
        # the tty's output stopped, as by an XOFF: a write to the port blocks, or times out. It ends by
        # itself, so that a driver that would wait for the port fails a test instead of hanging it
        self._release.cancel()
        termios.tcflow(self._slave, termios.TCOOFF if seconds else termios.TCOON)
        self._held = seconds
        if seconds:
            self._release = threading.Timer(seconds, setattr, (self, "held", 0.0))
            self._release.daemon = True
            self._release.start()

    def close(self) -> None:
        self._release.cancel()
        super().close()

    def on_bytes(self, data: bytes) -> None:
        self._buf += data
        while self.eol in self._buf:
            line, _, rest = bytes(self._buf).partition(self.eol)
            self._buf[:] = rest
            self._reply(line.decode("ascii", "replace"))

    def _move(self) -> None:
        now = time.monotonic()
        step = self.vel * (now - self._t)
        self._t = now
        self.psi += min(step, max(-step, self.setpoint - self.psi))

    def _reply(self, line: str) -> None:
        self.lines.append(line)
        self._move()
        if self.silent:
            return
        if self.garbage:
            self.write(self.garbage)
            return
        data = self._answer(line).encode() + self.eol
        step = self.chunk or len(data)
        for k in range(0, len(data), step):
            self.write(data[k:k + step])
            if self.chunk:
                time.sleep(0.0005)

    def _answer(self, line: str) -> str:
        """The reply to a request line, both in ascii_protocol's words."""
        if self.refuse:
            self.refuse -= 1
            return "ERR 3 limit switch"
        word, _, arg = line.partition(" ")
        if word in ("VEL", "MOV"):
            try:
                v = float(arg)
            except ValueError:
                return "ERR 1 bad number"
            if word == "VEL":
                self.vel = v
            else:
                self.setpoint = v
            return "OK"
        if word == "POS?":
            return f"POS {self.psi:+.4f}"
        if word == "STA?":
            return f"STA {(1 if self.psi != self.setpoint else 0) | (4 if self.fault else 0):x}"
        if word == "STOP":
            self.setpoint = self.psi
            return "OK"
        return "ERR 2 unknown command"


class TerseDrive(TableDrive):
    """The drive with a terse command set: lines end in CR, one-letter words, integer millidegrees. Requests
    `V<mdeg/s>`, `M<mdeg>`, `P`, `S`, `H` (halt); replies `A` (done), `P<mdeg>`, `S<status bits>`, `N<why>`."""

    eol = b"\r"
    WORDS = {"V": "VEL", "M": "MOV", "P": "POS?", "S": "STA?", "H": "STOP"}

    def _answer(self, line: str) -> str:
        word, arg = self.WORDS.get(line[:1], "?"), line[1:]
        reply = super()._answer(f"{word} {int(arg) / 1000}" if arg else word)  # the same drive, in its words
        head, _, rest = reply.partition(" ")
        if head == "POS":
            return f"P{round(float(rest) * 1000)}"
        if head == "STA":
            return f"S{int(rest, 16)}"
        return "A" if head == "OK" else f"N{rest}"
