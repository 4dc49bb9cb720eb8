"""A pitot-static transducer and thermometer on a pseudo-terminal, streaming `Q=<Pa> T=<degC>` lines at 20 Hz
(processes/tunnel/pitot.py). `q` and `t` are what it reads; `silent` stops it, `garbage` sends that line
instead."""

from __future__ import annotations

import os
import threading
import tty


class Pitot:
    def __init__(self, q: float = 137.8, t: float = 15.0) -> None:
        self.q, self.t = q, t
        self.silent = False
        self.garbage = b""
        self._master, slave = os.openpty()
        tty.setraw(slave)
        self.port, self._slave = os.ttyname(slave), slave
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> Pitot:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        os.close(self._master)
        os.close(self._slave)

    def _run(self) -> None:
        while not self._stop.wait(0.05):
            if not self.silent:
                os.write(self._master, (self.garbage or f"Q={self.q:.2f} T={self.t:.2f}".encode()) + b"\r\n")
