"""The wire format: frames round trip, and garbage is refused with a FrameError, never a crash."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dsim import codec
from dsim.codec import FrameError


def test_frame_round_trip_with_arrays():
    arr = np.arange(6.0).reshape(2, 3)
    entries = [("a.x", 1, 10, 1.5), ("a.v", 2, 11, codec.wire(arr)), ("a.b", 3, 12, np.array([True, False])),
               ("a.s", 4, 13, "text"), ("a.y", 5, 14, b"\x00")]
    f = codec.decode_frame(codec.encode_frame("a", 7, 8, 9, codec.FULL, entries))
    assert (f.process, f.incarnation, f.frame_seq, f.t_ns, f.flags) == ("a", 7, 8, 9, codec.FULL)
    assert f.entries[0] == ["a.x", 1, 10, 1.5]
    assert np.array_equal(f.entries[1][3], arr) and f.entries[1][3].dtype == np.float64
    assert f.entries[2][3].dtype == bool and f.entries[4][3] == b"\x00"


def test_a_plain_msgpack_reader_can_decode_a_frame():
    """What the README promises: ext type 1 holds msgpack [dtype, shape, raw bytes]."""
    data = codec.encode_frame("a", 1, 1, 5, 0, [("a.v", 1, 5, codec.wire(np.array([1.0, 2.0])))])
    raw = msgpack.unpackb(data)
    assert raw[:6] == [1, "a", 1, 1, 5, 0]
    ext = raw[6][0][3]
    assert ext.code == 1
    dtype, shape, buf = msgpack.unpackb(ext.data)
    assert (dtype, shape) == ("<f8", [2]) and np.frombuffer(buf, "<f8").tolist() == [1.0, 2.0]


@settings(max_examples=300)
@given(st.binary(max_size=200))
def test_random_bytes_never_crash_the_decoder(data):
    try:
        codec.decode_frame(data)
    except FrameError:
        pass


@settings(max_examples=200)
@given(st.recursive(st.none() | st.booleans() | st.integers(-2**63, 2**64 - 1) | st.floats() | st.text(max_size=5) | st.binary(max_size=5),
                    lambda children: st.lists(children, max_size=7), max_leaves=20))
def test_random_msgpack_structures_never_crash_the_decoder(obj):
    try:
        codec.decode_frame(msgpack.packb(obj))
    except FrameError:
        pass


@given(st.integers(0, 255), st.binary(max_size=40))
def test_random_ext_payloads_are_refused_cleanly(code, payload):
    data = msgpack.packb([1, "a", 1, 1, 1, 0, [["a.v", 1, 1, msgpack.ExtType(code % 128, payload)]]])
    try:
        codec.decode_frame(data)
    except FrameError:
        pass


@pytest.mark.parametrize("arr", [np.zeros(3), np.arange(12.0).reshape(3, 4), np.array([True, False]),
                                 np.arange(300, dtype=np.int64), np.zeros((70, 1000)), np.zeros(())])
def test_the_cached_prefix_is_exactly_what_msgpack_writes(arr):
    """wire() prepends a cached prefix instead of packing: it must be the canonical msgpack bytes, byte for byte."""
    assert codec.wire(arr).data == msgpack.packb([arr.dtype.str, list(arr.shape), arr.tobytes()])


def test_a_frame_decoded_for_specs_keeps_array_payloads_as_code_and_data():
    arr = np.array([1.0, 2.0])
    f = codec.decode_frame(codec.encode_frame("a", 1, 1, 5, 0, [("a.v", 1, 5, codec.wire(arr)), ("a.l", 2, 5, [1])]),
                           arrays=False)
    assert f.entries[0][3] == (codec.ARRAY_EXT, codec.wire(arr).data)
    assert f.entries[1][3] == [1]  # msgpack arrays stay lists: only ext payloads become tuples
