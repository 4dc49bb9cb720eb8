"""The wire format: msgpack frames with numpy arrays as ext type 1 (README, "Wire format")."""

from __future__ import annotations

import os
import threading
from functools import lru_cache, partial
from math import prod
from typing import Any, NamedTuple

import msgpack
import numpy as np

VERSION = 1
ARRAY_EXT = 1
FULL = 1  # frame flag: a snapshot holding every variable, not just the changed ones
MAX_FRAME_BYTES = 64 * 1024 * 1024
_DTYPES = {np.dtype(d).str: np.dtype(d) for d in ("<f8", "<i8", "|b1")}


def _native() -> Any:
    """dsim._wire, the C hot paths (dsim/_wire.c), or None: not built (no C compiler at install time) or turned
    off by DSIM_PURE_PYTHON=1; everything then runs in Python."""
    if os.environ.get("DSIM_PURE_PYTHON"):
        return None
    try:
        from . import _wire
    except ImportError:
        return None
    _wire.init(msgpack.ExtType)
    return _wire


class FrameError(ValueError):
    """A frame could not be decoded; the message says what was wrong with it."""


class Frame(NamedTuple):
    process: str
    incarnation: int
    frame_seq: int
    t_ns: int
    flags: int
    entries: list[tuple[str, int, int, Any]]  # (name, seq, t_ns, value)


_frame = partial(tuple.__new__, Frame)  # Frame(...) without the Python-level __new__ of a NamedTuple
_new_ext = partial(tuple.__new__, msgpack.ExtType)
_local = threading.local()


def _packer() -> msgpack.Packer:
    """A reusable Packer per thread: msgpack.packb builds a new one on every call, which costs µs."""
    p = getattr(_local, "packer", None)
    if p is None:
        p = _local.packer = msgpack.Packer(default=_default, use_bin_type=True, autoreset=True)
    return p


@lru_cache(maxsize=1024)
def array_prefix(dtype: str, shape: tuple[int, ...]) -> bytes:
    """The bytes of an array's ext payload before its raw data: msgpack [dtype, shape, bin header].

    msgpack's encoding is canonical, so they are the same for every value of a spec: senders prepend them
    (no msgpack work per array) and receivers compare them (no msgpack decode per array)."""
    nbytes = np.dtype(dtype).itemsize * prod(shape)
    whole = msgpack.packb([dtype, list(shape), bytes(nbytes)], use_bin_type=True)
    return whole[:len(whole) - nbytes]


def array_ext(payload: bytes) -> msgpack.ExtType:
    """ExtType(ARRAY_EXT, payload) without the argument checks ExtType.__new__ makes in Python."""
    return _new_ext((ARRAY_EXT, payload))


def wire(arr: np.ndarray) -> msgpack.ExtType:
    """An array as ext type 1: msgpack [dtype str, shape, raw little-endian bytes]."""
    if arr.dtype.str not in _DTYPES:
        arr = np.asarray(arr, dtype=_wire_dtype(arr))
    return array_ext(array_prefix(arr.dtype.str, arr.shape) + arr.tobytes())


def _default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return wire(obj)
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot encode {type(obj).__name__}")


def _wire_dtype(arr: np.ndarray) -> str:
    kind = arr.dtype.kind
    if kind == "b":
        return "|b1"
    if kind in "iu":
        return "<i8"
    if kind == "f":
        return "<f8"
    raise TypeError(f"cannot encode an array of dtype {arr.dtype}")


def array_from_ext(code: int, data: bytes) -> np.ndarray:
    """The read-only array of an ext payload (any valid msgpack form of it); FrameError if it is none."""
    if code != ARRAY_EXT:
        raise FrameError(f"unknown msgpack ext type {code}")
    try:
        dtype, shape, raw = msgpack.unpackb(data)
        dt = _DTYPES[dtype]
        shape = tuple(int(n) for n in shape)
        arr = np.frombuffer(raw, dtype=dt).reshape(shape)
    except FrameError:
        raise
    except Exception as exc:
        raise FrameError(f"malformed array ({type(exc).__name__}: {exc})") from None
    return arr


native = _native()


def pack(obj: Any) -> bytes:
    return _packer().pack(obj)


def _ext_payload(code: int, data: bytes) -> tuple[int, bytes]:
    return (code, data)  # msgpack's own ExtType costs twice as much to build, for nothing here


def unpack(data: bytes, max_bytes: int = MAX_FRAME_BYTES, arrays: bool = True) -> Any:
    """arrays=False leaves each ext payload as a tuple (code, data), for a receiver that checks it against its
    spec (Var.receive). Nothing else decodes to a tuple: msgpack arrays decode to lists."""
    if len(data) > max_bytes:
        raise FrameError(f"payload of {len(data)} bytes is over the {max_bytes}-byte limit")
    try:
        if not arrays:
            return msgpack.unpackb(data, ext_hook=_ext_payload, raw=False, strict_map_key=True)
        return msgpack.unpackb(data, ext_hook=array_from_ext, raw=False, strict_map_key=True)
    except FrameError:
        raise
    except Exception as exc:
        raise FrameError(f"not valid msgpack ({type(exc).__name__}: {exc})") from None


def encode_frame(process: str, incarnation: int, frame_seq: int, t_ns: int, flags: int,
                 entries: list[tuple[str, int, int, Any]]) -> bytes:
    """entries: (name, seq, t_ns, value) in write order."""
    return pack([VERSION, process, incarnation, frame_seq, t_ns, flags, entries])


def decode_frame(data: bytes, max_bytes: int = MAX_FRAME_BYTES, arrays: bool = True) -> Frame:
    """Decode and check the structure of a frame; values are checked later against their specs.

    arrays=False: array values stay ext payloads (code, data) for Var.receive."""
    obj = unpack(data, max_bytes, arrays)
    if not isinstance(obj, list) or len(obj) != 7:
        raise FrameError(f"a frame is a 7-element array, got {type(obj).__name__}"
                         + (f" of {len(obj)}" if isinstance(obj, list) else ""))
    version, process, incarnation, frame_seq, t_ns, flags, raw_entries = obj
    if version != VERSION:
        raise FrameError(f"frame version {version!r} is not {VERSION}")
    if not (type(incarnation) is int and type(frame_seq) is int and type(t_ns) is int and type(flags) is int):
        fields = (("incarnation", incarnation), ("frame_seq", frame_seq), ("t_ns", t_ns), ("flags", flags))
        label, v = next(lv for lv in fields if type(lv[1]) is not int)
        raise FrameError(f"frame field {label} must be an integer, got {type(v).__name__}")
    if type(process) is not str or type(raw_entries) is not list:
        raise FrameError("frame process must be a string and entries an array")
    for e in raw_entries:
        if type(e) is not list or len(e) != 4 or type(e[0]) is not str or type(e[1]) is not int or type(e[2]) is not int:
            raise FrameError(f"malformed entry {str(e)[:60]!r}: expected [name, seq, t_ns, value]")
    return _frame((process, incarnation, frame_seq, t_ns, flags, raw_entries))
