"""A pitot-static transducer and thermometer on a pseudo-terminal, streaming `Q=<Pa> T=<degC>` lines at 20 Hz
(processes/tunnel/pitot.py). `q` and `t` are what it reads; `silent` stops it. A test sends anything else
(garbled lines, a line in pieces) with `write`: one write reaches the line whole, never inside a line of its own."""

from __future__ import annotations

from .base import PtyEmulator


class Pitot(PtyEmulator):
    def __init__(self, q: float = 137.8, t: float = 15.0, silent: bool = False) -> None:
        super().__init__()
        self.q, self.t = q, t
        self.silent = silent

    def _run(self) -> None:  # it talks, and never listens
        while not self._stop.wait(0.05):
            if not self.silent:
                self.write(f"Q={self.q:.2f} T={self.t:.2f}\r\n".encode())
