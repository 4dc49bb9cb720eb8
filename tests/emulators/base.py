"""What every device emulator shares: a thread that serves the device from `with` to the end of the block,
and, for serial devices, a pseudo-terminal whose other end (`port`) a driver opens like a serial port."""

from __future__ import annotations

import os
import select
import threading
import tty


class Emulator:
    """Runs `_run` on a thread inside `with`; `_stop` is set when the block ends, then `close`."""

    def __init__(self) -> None:
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.close()

    def _run(self) -> None:
        raise NotImplementedError

    def close(self) -> None:
        pass


class PtyEmulator(Emulator):
    """A serial device on a pty in raw mode: `on_bytes` gets what the driver writes; `write` answers."""

    def __init__(self) -> None:
        super().__init__()
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)  # the slave stays open: the pty lives between the driver's opens

    def write(self, data: bytes) -> None:
        os.write(self._master, data)

    def on_bytes(self, data: bytes) -> None:
        raise NotImplementedError

    def _run(self) -> None:
        while not self._stop.is_set():
            if not select.select([self._master], [], [], 0.05)[0]:
                continue
            try:
                data = os.read(self._master, 4096)
            except OSError:
                return
            self.on_bytes(data)

    def close(self) -> None:
        os.close(self._master)
        os.close(self._slave)
