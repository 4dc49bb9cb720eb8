"""NatNet (OptiTrack Motive) client for the 3-D marker stream: frame parser, UDP receiver, packet packer.

Motive solves the markers itself and streams 3-D positions and rigid bodies, not 2-D centroids
(DESIGN §6): with this source the vision process skips undistortion and triangulation. Pure core:
numpy and the standard library (no zenoh, no dsim); our own parser, as the format is small and fixed.

The format, written from NaturalPoint's NatNet SDK (Apache-2.0): the PythonClient's NatNetClient.py
(`__unpack_mocap_data` and the functions it calls) and PacketClient.cpp (`UnpackDataSize`, the 4.1+
precision timestamps, the end-of-data tag). Little-endian; a packet is u16 message id, u16 payload
bytes, then the payload, for NAT_FRAMEOFDATA (7):

    i32 frame number
    marker sets      i32 n [i32 bytes]  n x (name NUL, i32 m, m x 3 f32)
    other markers    i32 n [i32 bytes]  n x 3 f32                      ("legacy" unlabeled markers)
    rigid bodies     i32 n [i32 bytes]  n x RIGID_BODY
    skeletons        i32 n [i32 bytes]  n x (i32 id, i32 m, m x RIGID_BODY)
    assets (4.1+)    i32 n  i32 bytes   n x (i32 id, i32 m, m x RIGID_BODY, i32 k, k x MARKER)
    labeled markers  i32 n [i32 bytes]  n x MARKER
    force plates     i32 n [i32 bytes]  n x (i32 id, i32 channels, channels x (i32 m, m x f32))
    devices          i32 n [i32 bytes]  as force plates
    suffix           u32 timecode, u32 subframe, f64 timestamp (s), u64 camera mid-exposure, u64 data
                     received, u64 transmit (host clock ticks), [4.1+: u32 precision s, u32 fraction],
                     i16 params (0x01 recording, 0x02 tracked models changed)
    [i32 end-of-data tag]                                              (PacketClient reads it; 0)

[i32 bytes] exists from NatNet 4.1 on: the size of the rest of the block; the parser checks it, so a
stream of another version fails loudly instead of decoding garbage. Positions are as Motive streams them
(m by default, its own frame: the ground plane step in Motive places it). The version is not in the
packet (the server's NAT_SERVERINFO reply on the command port 1510 says it; the command channel is not
implemented here: multicast, Motive's default, needs none), so the parser is told: 3.x or 4.x.
"""

from __future__ import annotations

import socket
import struct
import time
from dataclasses import dataclass, field
from collections.abc import Sequence

import numpy as np

NAT_FRAMEOFDATA = 7
DATA_PORT = 1511
MULTICAST_GROUP = "239.255.42.99"  # Motive's default
MAX_PAYLOAD = 0xFFFF  # the header's u16
# Labeled marker params (NatNetTypes.h): 0x01 occluded, 0x02 point-cloud solved, 0x04 model solved,
# 0x08 has model, 0x10 unlabeled, 0x20 active LED marker. The id is model id << 16 | marker id.
MARKER_OCCLUDED = 0x01
RIGID_BODY_VALID = 0x01  # rigid body params: tracked in this frame

MARKER = np.dtype([("id", "<i4"), ("xyz", "<f4", 3), ("size", "<f4"), ("params", "<i2"), ("residual", "<f4")])
RIGID_BODY = np.dtype([("id", "<i4"), ("xyz", "<f4", 3), ("quat", "<f4", 4), ("error", "<f4"), ("params", "<i2")])
_XYZ = np.dtype(("<f4", 3))
_I32, _U16 = struct.Struct("<i"), struct.Struct("<H")
_SUFFIX_3 = struct.Struct("<IIdQQQ")
_PRECISION = struct.Struct("<II")
_PARAMS = struct.Struct("<h")


class NatNetError(ValueError):
    """A packet that is not a valid NatNet frame of data for the configured version."""


def _empty(dtype) -> np.ndarray:
    return np.zeros(0, dtype)


@dataclass(eq=False)
class Frame:
    """One NAT_FRAMEOFDATA. Arrays as streamed (float32); MARKER and RIGID_BODY are structured dtypes."""

    frame: int = 0
    marker_sets: dict[str, np.ndarray] = field(default_factory=dict)  # name -> (m, 3)
    unlabeled: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))  # "other markers"
    rigid_bodies: np.ndarray = field(default_factory=lambda: _empty(RIGID_BODY))
    skeletons: tuple[tuple[int, np.ndarray], ...] = ()  # (id, RIGID_BODY array)
    assets: tuple[tuple[int, np.ndarray, np.ndarray], ...] = ()  # (id, RIGID_BODY array, MARKER array)
    labeled: np.ndarray = field(default_factory=lambda: _empty(MARKER))
    force_plates: tuple[tuple[int, tuple[np.ndarray, ...]], ...] = ()  # (id, per channel (m,) float32)
    devices: tuple[tuple[int, tuple[np.ndarray, ...]], ...] = ()
    timecode: int = 0
    timecode_sub: int = 0
    timestamp: float = 0.0  # s since Motive started
    stamp_mid_exposure: int = 0  # host clock ticks
    stamp_received: int = 0
    stamp_transmit: int = 0
    precision_s: int = 0  # 4.1+, e.g. PTP
    precision_frac: int = 0
    params: int = 0

    def positions(self, ids: Sequence[int]) -> np.ndarray:
        """Labeled marker positions (len(ids), 3) float64 in the order of `ids` (full ids, model << 16 |
        marker), NaN for a marker absent or flagged occluded."""
        out = np.full((len(ids), 3), np.nan)
        lab = self.labeled[(self.labeled["params"] & MARKER_OCCLUDED) == 0]
        where = {int(i): k for k, i in enumerate(lab["id"])}
        for row, i in enumerate(ids):
            if i in where:
                out[row] = lab["xyz"][where[i]]
        return out


def marker_array(ids, xyz, *, size: float = 0.01, params: int = 0, residual: float = 0.0) -> np.ndarray:
    """A MARKER array from ids (n,) and positions (n, 3)."""
    out = np.zeros(len(ids), MARKER)
    out["id"], out["xyz"], out["size"], out["params"], out["residual"] = ids, xyz, size, params, residual
    return out


def _check_version(version: tuple[int, int]) -> tuple[int, int]:
    major, minor = (int(v) for v in version)
    if major not in (3, 4) or minor < 0:
        raise ValueError(f"NatNet version {major}.{minor}: this client reads 3.x and 4.x")
    return major, minor


# --- parsing

class _Reader:
    """Bounds-checked reads from a payload; every failure is a NatNetError saying what was being read."""

    def __init__(self, data: bytes, pos: int, end: int) -> None:
        self.data, self.pos, self.end = data, pos, end

    def _take(self, n: int, what: str) -> int:
        if n > self.end - self.pos:
            raise NatNetError(f"truncated in {what}: needs {n} bytes at offset {self.pos}, "
                              f"{self.end - self.pos} left")
        start, self.pos = self.pos, self.pos + n
        return start

    def unpack(self, st: struct.Struct, what: str) -> tuple:
        return st.unpack_from(self.data, self._take(st.size, what))

    def i32(self, what: str) -> int:
        return self.unpack(_I32, what)[0]

    def count(self, what: str, item_bytes: int) -> int:
        """A non-negative i32 count of items of at least item_bytes each, that fit in what is left."""
        n = self.i32(what)
        if n < 0 or n * item_bytes > self.end - self.pos:
            raise NatNetError(f"{what}: count {n} does not fit the {self.end - self.pos} bytes left")
        return n

    def array(self, dtype: np.dtype, n: int, what: str) -> np.ndarray:
        return np.frombuffer(self.data, dtype, n, self._take(n * dtype.itemsize, what)).copy()

    def name(self, what: str) -> str:
        nul = self.data.find(b"\0", self.pos, self.end)
        if nul < 0:
            raise NatNetError(f"truncated in {what}: no NUL ends the name at offset {self.pos}")
        start = self._take(nul + 1 - self.pos, what)
        return self.data[start:nul].decode("utf-8", "replace")


def _rigid_bodies(r: _Reader, what: str) -> np.ndarray:
    return r.array(RIGID_BODY, r.count(what, RIGID_BODY.itemsize), what)


def _analog(r: _Reader, what: str) -> tuple[int, tuple[np.ndarray, ...]]:
    ident = r.i32(what)
    channels = tuple(r.array(np.dtype("<f4"), r.count(f"{what} channel", 4), f"{what} channel")
                     for _ in range(r.count(f"{what} channels", 4)))
    return ident, channels


class _Parser:
    def __init__(self, data: bytes, version: tuple[int, int]) -> None:
        if len(data) < 4:
            raise NatNetError(f"{len(data)} bytes: shorter than the 4-byte header")
        msg, size = struct.unpack_from("<HH", data)
        if msg != NAT_FRAMEOFDATA:
            raise NatNetError(f"message id {msg}, not a frame of data ({NAT_FRAMEOFDATA})")
        if len(data) < 4 + size:
            raise NatNetError(f"truncated: the header says {size} payload bytes, the packet has {len(data) - 4}")
        self.r = _Reader(bytes(data), 4, 4 + size)
        major, minor = version
        self.sized = (major, minor) >= (4, 1)

    def block(self, what: str, item_bytes: int, read) -> list:
        """A counted block: n items of read(i), with the 4.1+ byte count checked against what was read."""
        r = self.r
        n = r.count(what, item_bytes)
        declared = r.i32(f"{what} byte count") if self.sized else None
        start = r.pos
        items = [read(i) for i in range(n)]
        if declared is not None and r.pos - start != declared:
            raise NatNetError(f"{what}: {r.pos - start} bytes read but the block declares {declared}")
        return items

    def frame(self) -> Frame:
        r, f = self.r, Frame()
        f.frame = r.i32("frame number")
        f.marker_sets = dict(self.block("marker sets", 5, lambda i: (
            r.name(f"marker set {i} name"),
            r.array(_XYZ, r.count(f"marker set {i}", 12), f"marker set {i}"))))
        f.unlabeled = self._flat("other markers", _XYZ)
        f.rigid_bodies = self._flat("rigid bodies", RIGID_BODY)
        f.skeletons = tuple(self.block("skeletons", 8, lambda i: (
            r.i32(f"skeleton {i} id"), _rigid_bodies(r, f"skeleton {i} rigid bodies"))))
        if self.sized:
            f.assets = tuple(self.block("assets", 12, lambda i: (
                r.i32(f"asset {i} id"), _rigid_bodies(r, f"asset {i} rigid bodies"),
                r.array(MARKER, r.count(f"asset {i} markers", MARKER.itemsize), f"asset {i} markers"))))
        f.labeled = self._flat("labeled markers", MARKER)
        f.force_plates = tuple(self.block("force plates", 8, lambda i: _analog(r, f"force plate {i}")))
        f.devices = tuple(self.block("devices", 8, lambda i: _analog(r, f"device {i}")))
        (f.timecode, f.timecode_sub, f.timestamp, f.stamp_mid_exposure, f.stamp_received,
         f.stamp_transmit) = r.unpack(_SUFFIX_3, "frame suffix")
        if self.sized:
            f.precision_s, f.precision_frac = r.unpack(_PRECISION, "precision timestamp")
        f.params = r.unpack(_PARAMS, "frame params")[0]
        left = r.end - r.pos
        if left not in (0, 4):  # nothing, or the end-of-data tag
            raise NatNetError(f"{left} bytes after the frame suffix: not NatNet "
                              f"{'4.1+' if self.sized else '3.x/4.0'} framing?")
        return f

    def _flat(self, what: str, dtype: np.dtype) -> np.ndarray:
        """A block of fixed-size records, read as one array."""
        r = self.r
        n = r.count(what, dtype.itemsize)
        declared = r.i32(f"{what} byte count") if self.sized else None
        if declared is not None and declared != n * dtype.itemsize:
            raise NatNetError(f"{what}: {n} records of {dtype.itemsize} bytes but the block declares {declared}")
        return r.array(dtype, n, what)


def parse(data: bytes, version: tuple[int, int] = (4, 1)) -> Frame:
    """Decode one NAT_FRAMEOFDATA packet (header included); NatNetError on anything malformed."""
    return _Parser(data, _check_version(version)).frame()


def message_id(data: bytes) -> int | None:
    """The packet's message id, None if it is shorter than that."""
    return _U16.unpack_from(data)[0] if len(data) >= 2 else None


# --- packing (synthetic packets for tests and replay)

def _pack_analog(items) -> bytes:
    out = bytearray()
    for ident, channels in items:
        out += _I32.pack(ident) + _I32.pack(len(channels))
        for ch in channels:
            out += _I32.pack(len(ch)) + np.asarray(ch, "<f4").tobytes()
    return bytes(out)


def pack(frame: Frame, version: tuple[int, int] = (4, 1), end_tag: bool = True) -> bytes:
    """A NAT_FRAMEOFDATA packet of `frame` as Motive would send it for `version` (ValueError if the payload
    exceeds the u16 size field). end_tag: append PacketClient's 4-byte end-of-data tag."""
    major, minor = _check_version(version)
    sized = (major, minor) >= (4, 1)

    def block(n: int, body: bytes) -> bytes:
        return _I32.pack(n) + (_I32.pack(len(body)) if sized else b"") + body

    def rigid(rb: np.ndarray) -> bytes:
        return _I32.pack(len(rb)) + np.asarray(rb, RIGID_BODY).tobytes()

    sets = b"".join(name.encode() + b"\0" + _I32.pack(len(xyz)) + np.asarray(xyz, "<f4").reshape(-1, 3).tobytes()
                    for name, xyz in frame.marker_sets.items())
    parts = [_I32.pack(frame.frame), block(len(frame.marker_sets), sets),
             block(len(frame.unlabeled), np.asarray(frame.unlabeled, "<f4").reshape(-1, 3).tobytes()),
             block(len(frame.rigid_bodies), np.asarray(frame.rigid_bodies, RIGID_BODY).tobytes()),
             block(len(frame.skeletons), b"".join(_I32.pack(i) + rigid(rb) for i, rb in frame.skeletons))]
    if sized:
        parts.append(block(len(frame.assets), b"".join(
            _I32.pack(i) + rigid(rb) + _I32.pack(len(m)) + np.asarray(m, MARKER).tobytes()
            for i, rb, m in frame.assets)))
    parts += [block(len(frame.labeled), np.asarray(frame.labeled, MARKER).tobytes()),
              block(len(frame.force_plates), _pack_analog(frame.force_plates)),
              block(len(frame.devices), _pack_analog(frame.devices)),
              _SUFFIX_3.pack(frame.timecode, frame.timecode_sub, frame.timestamp, frame.stamp_mid_exposure,
                             frame.stamp_received, frame.stamp_transmit)]
    if sized:
        parts.append(_PRECISION.pack(frame.precision_s, frame.precision_frac))
    parts.append(_PARAMS.pack(frame.params) + (_I32.pack(0) if end_tag else b""))
    payload = b"".join(parts)
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"payload of {len(payload)} bytes exceeds NatNet's u16 size field")
    return struct.pack("<HH", NAT_FRAMEOFDATA, len(payload)) + payload


# --- the UDP receiver

class Receiver:
    """Frames from Motive's data stream (UDP, port 1511 by default), multicast (group given) or unicast.

    A malformed packet never raises out of the reader: it is counted in `bad_packets` and its error kept
    in `last_error`; packets of other message ids are counted in `other_messages` and skipped."""

    def __init__(self, version: tuple[int, int] = (4, 1), *, port: int = DATA_PORT,
                 group: str | None = MULTICAST_GROUP, interface: str = "0.0.0.0", bind: str = "0.0.0.0",
                 timeout_s: float = 0.1, rcvbuf: int = 1 << 20) -> None:
        self.version = _check_version(version)
        self.timeout_s = float(timeout_s)
        self.packets = self.frames = self.bad_packets = self.other_messages = 0
        self.last_error = ""
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)  # 250 Hz bursts while we stall
            if group is None:
                self.sock.bind((bind, port))
            else:
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # other clients on this host
                self.sock.bind(("", port))
                self.sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                                     socket.inet_aton(group) + socket.inet_aton(interface))
        except OSError:
            self.sock.close()
            raise

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def _decode(self, data: bytes) -> Frame | None:
        self.packets += 1
        if message_id(data) != NAT_FRAMEOFDATA:
            self.other_messages += 1
            return None
        try:
            frame = parse(data, self.version)
        except NatNetError as exc:
            self.bad_packets += 1
            self.last_error = str(exc)
            return None
        self.frames += 1
        return frame

    def recv(self, timeout_s: float | None = None) -> Frame | None:
        """The next valid frame, or None when none arrives within timeout_s (default: the receiver's)."""
        deadline = time.monotonic() + (self.timeout_s if timeout_s is None else timeout_s)
        while (left := deadline - time.monotonic()) > 0:
            self.sock.settimeout(left)
            try:
                data = self.sock.recv(MAX_PAYLOAD + 4)
            except TimeoutError:
                return None
            if (frame := self._decode(data)) is not None:
                return frame
        return None

    def poll(self) -> Frame | None:
        """Without waiting: drain what has arrived and return the newest valid frame (None if none)."""
        self.sock.settimeout(0.0)
        newest = None
        while True:
            try:
                data = self.sock.recv(MAX_PAYLOAD + 4)
            except (BlockingIOError, TimeoutError):
                return newest
            newest = self._decode(data) or newest

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> Receiver:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class Source:
    """The vision process's `natnet` driver: Motive's labeled 3-D markers, mapped to the layout's ids.

    Motive triangulates, so this source gives points (15, 3) mm in Motive's frame, which its ground-plane
    calibration must make the tunnel frame F_T; the vision process then fits F_B and the displacements
    as for the 2-D path. Parameters: natnet_ids (Motive's full marker id of layout marker 0..14),
    natnet_port, natnet_group ("" = unicast), natnet_version, natnet_scale (Motive units to mm)."""

    inputs = ()  # nothing from the bus: the frames come over UDP
    kind = "points"

    def __init__(self, proc) -> None:
        p = proc.p
        self.ids = [int(i) for i in p["natnet_ids"]]
        self.scale = float(p["natnet_scale"])
        self.rx = Receiver(tuple(p["natnet_version"]), port=int(p["natnet_port"]),
                           group=p["natnet_group"] or None, bind="0.0.0.0")

    def frames(self, timeout: float) -> list[tuple[int, np.ndarray]]:
        first = self.rx.recv(timeout)
        if first is None:
            return []
        newest = self.rx.poll() or first  # behind: only the newest counts (its own frame counter says how many)
        return [(time.time_ns(), self.scale * newest.positions(self.ids))]

    def close(self) -> None:
        self.rx.close()
