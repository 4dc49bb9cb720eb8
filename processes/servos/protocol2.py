"""Dynamixel protocol 2.0 packets (pure: bytes in, bytes out; no serial port).

An instruction packet is  FF FF FD 00 | ID | LEN_L LEN_H | INST | params | CRC_L CRC_H  and a status
packet the same with INST = 0x55 and an error byte before its params. LEN counts INST, the (stuffed)
params and the CRC. Byte stuffing: wherever FF FF FD would appear after the header, an FD is inserted
after it (so the receiver never mistakes data for a header), and the CRC covers the stuffed packet.
The CRC is CRC-16 with polynomial 0x8005, initial value 0, not reflected (ROBOTIS e-Manual, "Protocol
2.0"). Multi-byte values are little-endian.

`Parser` takes bytes as they come off the bus (garbage, split and joined packets) and gives whole,
CRC-checked packets, counting what it had to drop and why.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

HEADER = b"\xff\xff\xfd\x00"
BROADCAST = 0xFE
MAX_ID = 0xFC  # 0..252 are servo ids; 0xFD is reserved, 0xFE broadcast
MAX_LENGTH = 1024  # longest LEN accepted: far above anything this rig sends, short of a runaway length


class Inst(IntEnum):
    PING = 0x01
    READ = 0x02
    WRITE = 0x03
    REBOOT = 0x08
    STATUS = 0x55
    SYNC_READ = 0x82
    SYNC_WRITE = 0x83


ERRORS = {1: "result fail", 2: "instruction error", 3: "CRC error", 4: "data range error",
          5: "data length error", 6: "data limit error", 7: "access error"}
ALERT = 0x80  # error-byte bit: the servo has a hardware error (read its Hardware Error Status)


def _crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else crc << 1
        table.append(crc & 0xFFFF)
    return tuple(table)


_TABLE = _crc_table()


def crc16(data: bytes, crc: int = 0) -> int:
    """The protocol's CRC-16 of data (continuing from crc)."""
    for b in data:
        crc = ((crc << 8) ^ _TABLE[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


def stuff(body: bytes) -> bytes:
    """INST and params as sent: an FD after every FF FF FD."""
    return body.replace(b"\xff\xff\xfd", b"\xff\xff\xfd\xfd")


def unstuff(body: bytes) -> bytes:
    """The inverse of `stuff`."""
    return body.replace(b"\xff\xff\xfd\xfd", b"\xff\xff\xfd")


def _check_id(dxl_id: int, broadcast: bool) -> None:
    if not (0 <= dxl_id <= MAX_ID or (broadcast and dxl_id == BROADCAST)):
        raise ValueError(f"servo id {dxl_id} must be 0..{MAX_ID}" + (" or 0xFE (broadcast)" if broadcast else ""))


def packet(dxl_id: int, inst: int, params: bytes = b"") -> bytes:
    """An instruction packet (or, with inst STATUS, a status packet whose params start with the error)."""
    _check_id(dxl_id, broadcast=True)
    body = stuff(bytes([inst]) + bytes(params))
    if len(body) + 2 > MAX_LENGTH:
        raise ValueError(f"a packet of {len(body) + 2} bytes after its length field exceeds {MAX_LENGTH}")
    head = HEADER + bytes([dxl_id]) + (len(body) + 2).to_bytes(2, "little")
    crc = crc16(head + body)
    return head + body + crc.to_bytes(2, "little")


def status(dxl_id: int, error: int = 0, params: bytes = b"") -> bytes:
    """A status packet (what a servo answers)."""
    return packet(dxl_id, Inst.STATUS, bytes([error]) + bytes(params))


def ping(dxl_id: int) -> bytes:
    return packet(dxl_id, Inst.PING)


def read(dxl_id: int, address: int, length: int) -> bytes:
    _check_id(dxl_id, broadcast=False)
    return packet(dxl_id, Inst.READ, _u16(address) + _u16(length))


def write(dxl_id: int, address: int, data: bytes) -> bytes:
    return packet(dxl_id, Inst.WRITE, _u16(address) + bytes(data))


def sync_write(address: int, length: int, data: dict[int, bytes]) -> bytes:
    """One packet that writes `length` bytes at `address` of every servo in data {id: bytes}."""
    params = bytearray(_u16(address) + _u16(length))
    for dxl_id, d in data.items():
        _check_id(dxl_id, broadcast=False)
        if len(d) != length:
            raise ValueError(f"sync write to servo {dxl_id}: {len(d)} bytes, expected {length}")
        params += bytes([dxl_id]) + bytes(d)
    return packet(BROADCAST, Inst.SYNC_WRITE, bytes(params))


def sync_read(address: int, length: int, ids: list[int]) -> bytes:
    """One packet that asks each servo in ids, in that order, for `length` bytes at `address`."""
    for dxl_id in ids:
        _check_id(dxl_id, broadcast=False)
    return packet(BROADCAST, Inst.SYNC_READ, _u16(address) + _u16(length) + bytes(ids))


def _u16(v: int) -> bytes:
    if not 0 <= v <= 0xFFFF:
        raise ValueError(f"{v} does not fit the protocol's 16-bit address or length")
    return v.to_bytes(2, "little")


def error_text(error: int) -> str:
    """The status error byte in words."""
    parts = [ERRORS.get(error & 0x7F, f"error {error & 0x7F}")] if error & 0x7F else []
    if error & ALERT:
        parts.append("hardware error alert")
    return ", ".join(parts) or "no error"


@dataclass(frozen=True)
class Packet:
    """A received packet, unstuffed: for a status packet `error` is its error byte and `params` follow it."""
    id: int
    inst: int
    params: bytes
    error: int | None = None


class Parser:
    """Whole packets out of a byte stream. `feed` returns the packets completed so far; the rest waits.

    Bytes before a header are dropped (`garbage`); a packet whose CRC fails (`crc_errors`) or whose length
    is impossible (`bad_length`) is dropped and the search for the next header resumes one byte after the
    rejected header, so a header inside corrupted data is still found."""

    def __init__(self) -> None:
        self.buf = bytearray()
        self.garbage = self.crc_errors = self.bad_length = 0

    def unfinished(self) -> str:
        """What waits of a packet begun but not ended (an answer cut short), in words; '' when nothing does."""
        if not self.buf.startswith(HEADER[:3]):
            return ""
        of = f" of {7 + int.from_bytes(self.buf[5:7], 'little')}" if len(self.buf) >= 7 else ""
        sender = f" from id {self.buf[4]}" if len(self.buf) >= 5 else ""
        return f"a packet{sender} cut short after {len(self.buf)}{of} bytes"

    def feed(self, data: bytes) -> list[Packet]:
        self.buf += data
        out = []
        while True:
            start = self.buf.find(HEADER[:3])
            if start < 0:
                keep = 2 if self.buf.endswith(b"\xff\xff") else 1 if self.buf.endswith(b"\xff") else 0
                self.garbage += len(self.buf) - keep
                del self.buf[:len(self.buf) - keep]
                return out
            if start:
                self.garbage += start
                del self.buf[:start]
            if len(self.buf) < 7:
                return out
            if self.buf[3] != 0x00:  # FF FF FD FD is stuffed data, not a header
                self.garbage += 1
                del self.buf[:1]
                continue
            length = int.from_bytes(self.buf[5:7], "little")
            if not 3 <= length <= MAX_LENGTH:
                self.bad_length += 1
                del self.buf[:1]
                continue
            end = 7 + length
            if len(self.buf) < end:
                return out
            raw = bytes(self.buf[:end])
            if crc16(raw[:-2]) != int.from_bytes(raw[-2:], "little"):
                self.crc_errors += 1
                del self.buf[:1]
                continue
            del self.buf[:end]
            body = unstuff(raw[7:-2])
            inst, params = body[0], body[1:]
            if inst == Inst.STATUS:
                if not params:
                    self.bad_length += 1
                    continue
                out.append(Packet(raw[4], inst, params[1:], params[0]))
            else:
                out.append(Packet(raw[4], inst, params))
