"""A positioning turntable drive on a pseudo-terminal, speaking processes/turntable/ascii_protocol.py's command
set: the table moves toward the last MOV at the VEL limit. What a test can make go wrong: `silent` (no reply),
`garbage` (bytes without a line end instead of a reply), `refuse` (the next replies are ERR), `fault` (the
fault status bit), `chunk` (replies split into pieces written apart). Every request line is kept in `lines`.
"""

from __future__ import annotations

import os
import select
import threading
import time
import tty


class TableDrive:
    def __init__(self, psi0: float = 0.0) -> None:
        self.psi, self.setpoint, self.vel = float(psi0), float(psi0), 5.0
        self.silent = self.fault = False
        self.garbage = b""
        self.refuse = 0
        self.chunk = 0
        self.lines: list[str] = []
        self._t = time.monotonic()
        self._master, slave = os.openpty()
        tty.setraw(slave)
        self.port, self._slave = os.ttyname(slave), slave
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)

    def __enter__(self) -> TableDrive:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        os.close(self._master)
        os.close(self._slave)

    def _serve(self) -> None:
        buf = bytearray()
        while not self._stop.is_set():
            if not select.select([self._master], [], [], 0.05)[0]:
                continue
            try:
                buf += os.read(self._master, 4096)
            except OSError:
                return
            while b"\r\n" in buf:
                line, _, rest = bytes(buf).partition(b"\r\n")
                buf[:] = rest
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
            os.write(self._master, self.garbage)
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
            os.write(self._master, data[k:k + step])
            if self.chunk:
                time.sleep(0.0005)
