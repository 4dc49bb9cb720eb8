"""The wire format of a streaming force balance: binary frames (pure: bytes in, samples out).

A frame is a sync word, then the fields of a struct format (little-endian by default), then an optional
one-byte checksum (the sum of the frame's other bytes, mod 256). Which field is the frame counter and
which are the raw channels is configuration, and a calibration matrix C (3 x channels) with offsets b
maps the raw channels r to [Fx, Fy, Mz] = C r + b. The default is a 6-component balance's frame:
sync A5 5A, a uint32 counter, six float32 bridge voltages (mV/V), a checksum.

`FrameParser` takes bytes as they come (a serial line or UDP datagrams), finds frames by their sync word,
drops those whose checksum fails, and counts frames lost by counter gaps.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FrameFormat:
    sync: bytes = b"\xa5\x5a"
    fields: str = "<I6f"  # struct format of what follows the sync word
    counter: int = 0  # index of the frame counter among the fields (-1: none)
    channels: tuple[int, ...] = (1, 2, 3, 4, 5, 6)  # indices of the raw channels among the fields
    checksum: bool = True
    counter_bits: int = 32  # where the counter wraps

    def __post_init__(self) -> None:
        try:
            s = struct.Struct(self.fields)
        except struct.error as exc:
            raise ValueError(f"frame format: fields {self.fields!r} is not a struct format: {exc}") from None
        n = len(s.unpack(bytes(s.size)))
        indices = (*self.channels, *((self.counter,) if self.counter != -1 else ()))
        if not self.sync or not self.channels or not all(0 <= k < n for k in indices):
            raise ValueError(f"frame format: sync {self.sync!r}, channels {list(self.channels)} and counter "
                             f"{self.counter} must be indices among the {n} fields of {self.fields!r}")

    @property
    def size(self) -> int:
        return len(self.sync) + struct.calcsize(self.fields) + int(self.checksum)

    def pack(self, values: tuple) -> bytes:
        """A frame of these field values (what the balance sends; for emulators and tests)."""
        body = self.sync + struct.pack(self.fields, *values)
        return body + (bytes([sum(body) & 0xFF]) if self.checksum else b"")


class FrameParser:
    def __init__(self, fmt: FrameFormat) -> None:
        self.fmt, self._s = fmt, struct.Struct(fmt.fields)
        self.buf = bytearray()
        self.bad = self.garbage = self.lost = 0
        self._last: int | None = None

    def feed(self, data: bytes) -> np.ndarray:
        """(n, channels) raw channel values of the whole frames completed by data, in order."""
        self.buf += data
        fmt, out = self.fmt, []
        while True:
            k = self.buf.find(fmt.sync)
            if k < 0:
                keep = len(fmt.sync) - 1
                self.garbage += max(0, len(self.buf) - keep)
                del self.buf[:max(0, len(self.buf) - keep)]
                break
            if k:
                self.garbage += k
                del self.buf[:k]
            if len(self.buf) < fmt.size:
                break
            frame = bytes(self.buf[:fmt.size])
            if fmt.checksum and sum(frame[:-1]) & 0xFF != frame[-1]:
                self.bad += 1
                del self.buf[:1]  # a sync word inside the bad frame is looked at next
                continue
            del self.buf[:fmt.size]
            values = self._s.unpack_from(frame, len(fmt.sync))
            if fmt.counter >= 0:
                c = int(values[fmt.counter])
                if self._last is not None:
                    gap = (c - self._last - 1) % (1 << fmt.counter_bits)
                    self.lost += gap if gap < 1 << (fmt.counter_bits - 1) else 0  # else: a repeat, not a gap
                self._last = c
            out.append([values[i] for i in fmt.channels])
        return np.array(out, float).reshape(-1, len(fmt.channels))


def calibrate(raw: np.ndarray, C: np.ndarray, b: np.ndarray) -> np.ndarray:
    """[Fx, Fy, Mz] (n, 3) of raw channel rows (n, channels): C (3, channels), offsets b (3,)."""
    return np.asarray(raw, float) @ np.asarray(C, float).T + np.asarray(b, float)
