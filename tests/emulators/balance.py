"""A streaming balance on loopback UDP, sending processes/balance/wire.py frames at 1 kHz in datagrams of 5.

`raw` is the channel values it sends; what a test can make go wrong: `silent` (nothing sent), `skip` (counters
skipped: frames lost), `corrupt` (frames with a bad checksum), `garbage` (junk datagrams between frames).
"""

from __future__ import annotations

import socket
import struct
import time

from processes.balance.wire import FrameFormat

from .base import Emulator


class StreamingBalance(Emulator):
    def __init__(self, address: tuple[str, int], fmt: FrameFormat = FrameFormat(), fs: float = 1000.0,
                 per_datagram: int = 5) -> None:
        super().__init__()
        self.address, self.fmt, self.fs, self.per = address, fmt, fs, per_datagram
        self.raw = [0.0] * len(fmt.channels)
        self.silent = False
        self.skip = self.corrupt = 0
        self.garbage = b""
        self.counter = 0
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def close(self) -> None:
        self._sock.close()

    def _frame(self) -> bytes:
        values = [0] * len(struct.unpack(self.fmt.fields, bytes(struct.calcsize(self.fmt.fields))))
        for k, v in zip(self.fmt.channels, self.raw):
            values[k] = v
        if self.fmt.counter != -1:  # -1: a format without a counter
            values[self.fmt.counter] = self.counter % (1 << self.fmt.counter_bits)
        self.counter += 1 + self.skip
        self.skip = 0
        f = self.fmt.pack(tuple(values))
        if self.corrupt:
            self.corrupt -= 1
            f = f[:-1] + bytes([f[-1] ^ 0x5A])
        return f

    def _run(self) -> None:
        period = self.per / self.fs
        t = time.monotonic()
        while not self._stop.is_set():
            t += period
            time.sleep(max(0.0, t - time.monotonic()))
            if self.silent:
                continue
            data = b"".join(self._frame() for _ in range(self.per))
            if self.garbage:
                data = self.garbage + data
            self._sock.sendto(data, self.address)
