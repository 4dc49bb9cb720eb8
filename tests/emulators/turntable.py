"""A positioning turntable drive on a pseudo-terminal, speaking processes/turntable/ascii_protocol.py's command
set: the table moves toward the last MOV at the VEL limit. What a test can make go wrong: `silent` (no reply),
`garbage` (bytes without a line end instead of a reply), `refuse` (the next replies are ERR), `fault` (the
fault status bit), `chunk` (replies split into pieces written apart). Every request line is kept in `lines`.
"""

from __future__ import annotations

import time

from .base import PtyEmulator


class TableDrive(PtyEmulator):
    def __init__(self, psi0: float = 0.0) -> None:
        super().__init__()
        self.psi, self.setpoint, self.vel = float(psi0), float(psi0), 5.0
        self.silent = self.fault = False
        self.garbage = b""
        self.refuse = 0
        self.chunk = 0
        self.lines: list[str] = []
        self._t = time.monotonic()
        self._buf = bytearray()

    def on_bytes(self, data: bytes) -> None:
        self._buf += data
        while b"\r\n" in self._buf:
            line, _, rest = bytes(self._buf).partition(b"\r\n")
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
        if self.refuse:
            self.refuse -= 1
            out = "ERR 3 limit switch"
        else:
            word, _, arg = line.partition(" ")
            if word in ("VEL", "MOV"):
                try:
                    v = float(arg)
                except ValueError:
                    out = "ERR 1 bad number"
                else:
                    if word == "VEL":
                        self.vel = v
                    else:
                        self.setpoint = v
                    out = "OK"
            elif word == "POS?":
                out = f"POS {self.psi:+.4f}"
            elif word == "STA?":
                out = f"STA {(1 if self.psi != self.setpoint else 0) | (4 if self.fault else 0):x}"
            elif word == "STOP":
                self.setpoint = self.psi
                out = "OK"
            else:
                out = "ERR 2 unknown command"
        data = out.encode() + b"\r\n"
        step = self.chunk or len(data)
        for k in range(0, len(data), step):
            self.write(data[k:k + step])
            if self.chunk:
                time.sleep(0.0005)
