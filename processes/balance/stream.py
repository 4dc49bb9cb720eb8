"""The balance's stream driver: a streaming balance (or its DAQ) sending binary frames (wire.py) at its
sampling rate, over UDP (`stream_source: udp://ADDRESS:PORT`, the address to listen on) or a serial line
(`stream_source: /dev/ttyUSB1`, at `stream_baud`). Each tick delivers every frame that arrived since the
last, calibrated to [Fx, Fy, Mz]; no frame for `stream_timeout_s` raises BalanceError, and frames lost
(counter gaps) or dropped (bad checksum, garbage) are counted and said in the process's health. A serial
line that fails (an unplugged adapter) raises BalanceError too, and is opened again at each later call
until it is back (a udev by-id link finds a replugged adapter under its old name).
"""

from __future__ import annotations

import socket
import time
from typing import Any

import numpy as np

from processes.serial_line import LINE_ERRORS, lost, open_port

from .wire import FrameFormat, FrameParser, calibrate

PARAMS = {
    "stream_source": "udp://0.0.0.0:5005",
    "stream_baud": 921600,
    "stream_sync": "a55a",  # hex
    "stream_fields": "<I6f",
    "stream_counter": 0,  # field index of the frame counter (-1: none)
    "stream_channels": [1, 2, 3, 4, 5, 6],
    "stream_checksum": True,
    # [Fx, Fy, Mz] = C r + b: the balance's calibration matrix (3 x channels) and offsets (N, N, N m)
    "stream_calibration": [[100.0, 0, 0, 0, 0, 0], [0, 100.0, 0, 0, 0, 0], [0, 0, 10.0, 0, 0, 0]],
    "stream_offsets": [0.0, 0.0, 0.0],
    "stream_timeout_s": 0.5,
}


class BalanceError(RuntimeError):
    """The balance stream stopped or cannot be opened; the message says which."""


def frame_format(p: dict[str, Any]) -> FrameFormat:
    """The FrameFormat of the stream_* params (ValueError naming what is wrong)."""
    try:
        sync = bytes.fromhex(p["stream_sync"])
    except (TypeError, ValueError):
        raise ValueError(f"stream_sync = {p['stream_sync']!r} must be hex bytes, e.g. 'a55a'") from None
    fmt = FrameFormat(sync, p["stream_fields"], int(p["stream_counter"]), tuple(p["stream_channels"]),
                      bool(p["stream_checksum"]))
    C = np.asarray(p["stream_calibration"], float)
    if C.shape != (3, len(fmt.channels)) or np.asarray(p["stream_offsets"], float).shape != (3,):
        raise ValueError(f"stream_calibration must be 3 x {len(fmt.channels)} (one row per Fx, Fy, Mz) and "
                         f"stream_offsets 3 numbers, got {C.shape} and {p['stream_offsets']}")
    return fmt


class Device:
    def __init__(self, p: dict[str, Any]) -> None:
        self.fmt = frame_format(p)
        self.parser = FrameParser(self.fmt)
        self.C, self.b = np.asarray(p["stream_calibration"], float), np.asarray(p["stream_offsets"], float)
        self.source, self.timeout_s = p["stream_source"], float(p["stream_timeout_s"])
        self._sock = self._port = None
        if self.source.startswith("udp://"):
            host, _, port = self.source[6:].rpartition(":")
            try:
                self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self._sock.bind((host, int(port)))
            except (OSError, ValueError) as exc:
                raise BalanceError(f"cannot listen on {self.source}: {exc}") from None
            self._sock.setblocking(False)
        else:
            self._baud = p["stream_baud"]
            self._open_serial()
        self._heard = time.monotonic()
        self.counts = (0, 0, 0)  # lost, bad, garbage: what last_error last said

    @property
    def address(self) -> tuple[str, int] | None:
        """The UDP address listened on (port 0 in the source picks a free one)."""
        return self._sock.getsockname() if self._sock else None

    def _open_serial(self) -> None:
        self._port = open_port(self.source, self._baud, BalanceError, timeout=0)

    def _read(self) -> bytes:
        if self._sock is None:
            if self._port is None:  # lost: try again each tick, so a replugged adapter is taken back
                self._open_serial()
            try:
                return self._port.read(self._port.in_waiting or 0)
            except LINE_ERRORS as exc:  # the adapter unplugged, the line hung up
                error = lost(self._port, self.source, BalanceError, exc)
                self._port = None
                raise error from None
        chunks = []
        while True:
            try:
                chunks.append(self._sock.recv(65536))
            except BlockingIOError:
                return b"".join(chunks)

    def samples(self, n: int) -> np.ndarray:
        """Every sample that arrived since the last call (k, 3) [Fx, Fy, Mz]; n (the nominal count) unused."""
        raw = self.parser.feed(self._read())
        now = time.monotonic()
        if len(raw):
            self._heard = now
        elif now - self._heard > self.timeout_s:
            raise BalanceError(f"no balance frame from {self.source} for {now - self._heard:.2f} s "
                               f"(timeout {self.timeout_s:g} s)")
        return calibrate(raw, self.C, self.b)

    def problems(self) -> str:
        """What went wrong with the stream since the last call that said something ('' if nothing new)."""
        p = self.parser
        now = (p.lost, p.bad, p.garbage)
        if now == self.counts:
            return ""
        self.counts = now
        return f"balance stream: {p.lost} frames lost (counter gaps), {p.bad} bad checksums, {p.garbage} bytes of garbage"

    def close(self) -> None:
        for h in (self._sock, self._port):
            if h is not None:
                h.close()
