"""The NatNet frame-of-data parser on synthetic packets of 3.x/4.0 and 4.1 framing, and the UDP receiver."""

from __future__ import annotations

import socket
import struct
import time

import numpy as np
import pytest

from processes.vision.natnet import (MARKER, MARKER_OCCLUDED, NAT_FRAMEOFDATA, RIGID_BODY, Frame, NatNetError,
                                     Receiver, marker_array, pack, parse)

VERSIONS = [(3, 0), (3, 1), (4, 0), (4, 1), (4, 2)]


def full_frame(rng: np.random.Generator) -> Frame:
    """A frame using every block: 15 labeled markers, a rigid body, a skeleton, an asset, analog data."""
    rb = np.zeros(2, RIGID_BODY)
    rb["id"], rb["xyz"], rb["quat"], rb["error"], rb["params"] = [1, 2], rng.random((2, 3)), [0, 0, 0, 1], 2e-4, 1
    ids = (1 << 16) | np.arange(15)  # model 1, markers 0..14
    labeled = marker_array(ids, rng.random((15, 3)), size=0.012, params=0x04, residual=1e-4)
    return Frame(frame=123456, marker_sets={"wing": rng.random((15, 3)).astype("f4"), "all": np.zeros((0, 3), "f4")},
                 unlabeled=rng.random((2, 3)).astype("f4"), rigid_bodies=rb, skeletons=((7, rb[:1]),),
                 assets=((9, rb[1:], labeled[:3]),), labeled=labeled,
                 force_plates=((3, (np.arange(4, dtype="f4"), np.ones(2, "f4"))),),
                 devices=((4, (np.zeros(1, "f4"),)),),
                 timecode=0x01020304, timecode_sub=5, timestamp=12.345, stamp_mid_exposure=10**12,
                 stamp_received=10**12 + 500, stamp_transmit=10**12 + 900, precision_s=1700000000,
                 precision_frac=42, params=0x01)


@pytest.mark.parametrize("version", VERSIONS)
def test_round_trip_of_every_block(version):
    f = full_frame(np.random.default_rng(0))
    data = pack(f, version)
    g = parse(data, version)
    assert pack(g, version) == data
    assert g.frame == 123456 and g.timestamp == 12.345 and g.params == 1
    assert list(g.marker_sets) == ["wing", "all"] and g.marker_sets["all"].shape == (0, 3)
    np.testing.assert_array_equal(g.labeled, f.labeled)
    np.testing.assert_array_equal(g.rigid_bodies["quat"], [[0, 0, 0, 1]] * 2)
    assert g.skeletons[0][0] == 7 and g.force_plates[0][1][0].tolist() == [0, 1, 2, 3]
    assert g.stamp_transmit - g.stamp_mid_exposure == 900
    sized = version >= (4, 1)
    assert (len(g.assets), g.precision_s) == ((1, 1700000000) if sized else (0, 0))


def test_layout_bytes_of_a_minimal_3x_frame():
    """Byte by byte from the SDK's unpack order: no [i32 bytes] fields, no assets, no precision stamps."""
    f = Frame(frame=5, labeled=marker_array([0x10003], [[1.0, 2.0, 3.0]], size=0.5, params=1, residual=0.25),
              timestamp=2.0, params=2)
    payload = (struct.pack("<i", 5) + struct.pack("<iii", 0, 0, 0) + struct.pack("<i", 0)  # sets, other, rb, skel
               + struct.pack("<i", 1) + struct.pack("<i3ffhf", 0x10003, 1, 2, 3, 0.5, 1, 0.25)
               + struct.pack("<ii", 0, 0) + struct.pack("<IIdQQQ", 0, 0, 2.0, 0, 0, 0) + struct.pack("<h", 2)
               + struct.pack("<i", 0))
    assert pack(f, (3, 1)) == struct.pack("<HH", NAT_FRAMEOFDATA, len(payload)) + payload
    g = parse(pack(f, (3, 1), end_tag=False), (3, 1))  # the end-of-data tag is optional
    assert g.labeled["id"][0] >> 16 == 1 and g.labeled["id"][0] & 0xFFFF == 3


@pytest.mark.parametrize("version", VERSIONS)
def test_zero_markers(version):
    g = parse(pack(Frame(frame=1), version), version)
    assert g.labeled.shape == (0,) and g.labeled.dtype == MARKER and g.rigid_bodies.shape == (0,)
    assert g.marker_sets == {} and g.unlabeled.shape == (0, 3)
    assert np.isnan(g.positions([0, 1])).all()


def test_positions_in_layout_order_with_occluded_and_missing_as_nan():
    lab = marker_array([5, 3, 4], [[5, 5, 5], [3, 3, 3], [4, 4, 4]])
    lab["params"][2] = MARKER_OCCLUDED
    pos = parse(pack(Frame(labeled=lab))).positions([3, 4, 5, 6])
    np.testing.assert_array_equal(pos[[0, 2]], [[3, 3, 3], [5, 5, 5]])
    assert np.isnan(pos[[1, 3]]).all()


@pytest.mark.parametrize("version", VERSIONS)
def test_every_truncation_is_a_clear_error(version):
    data = pack(full_frame(np.random.default_rng(1)), version, end_tag=False)
    for n in range(len(data)):
        cut = data[:n]
        if n >= 4:  # a header that agrees with the cut: truncation inside the payload
            cut = struct.pack("<HH", NAT_FRAMEOFDATA, n - 4) + data[4:n]
        with pytest.raises(NatNetError):
            parse(cut, version)
    with pytest.raises(NatNetError, match="the header says"):
        parse(data[:-3], version)


def test_wrong_version_is_detected():
    f = full_frame(np.random.default_rng(2))
    with pytest.raises(NatNetError):
        parse(pack(f, (4, 1)), (3, 1))
    with pytest.raises(NatNetError, match="declares|does not fit"):
        parse(pack(f, (3, 1)), (4, 1))


def test_garbage_never_escapes_as_another_exception():
    rng = np.random.default_rng(3)
    valid = pack(full_frame(rng), (4, 1))
    for _ in range(3000):
        data = bytearray(valid)
        if rng.random() < 0.5:  # flip a few bytes of a valid packet
            for i in rng.integers(4, len(data), rng.integers(1, 6)):
                data[i] = rng.integers(256)
        else:  # random bytes under a plausible header
            body = rng.integers(0, 256, rng.integers(0, 300), dtype=np.uint8).tobytes()
            data = bytearray(struct.pack("<HH", NAT_FRAMEOFDATA, len(body)) + body)
        try:
            parse(bytes(data), (4, 1))
        except NatNetError:
            pass
    with pytest.raises(NatNetError, match="not a frame of data"):
        parse(struct.pack("<HH", 5, 0))
    with pytest.raises(NatNetError, match="header"):
        parse(b"\x07")


def test_unsupported_version_and_oversized_frame_refused():
    with pytest.raises(ValueError, match="3.x and 4.x"):
        parse(pack(Frame()), (2, 9))
    with pytest.raises(ValueError, match="u16"):
        pack(Frame(unlabeled=np.zeros((6000, 3), "f4")))


# --- the receiver, on loopback

@pytest.fixture
def receiver():
    with Receiver((4, 1), port=0, group=None, bind="127.0.0.1", timeout_s=2.0) as r:
        yield r


@pytest.fixture
def sender():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        yield s


def test_receiver_gets_packed_frames_in_order(receiver, sender):
    rng = np.random.default_rng(4)
    for i in range(20):
        sender.sendto(pack(Frame(frame=i, labeled=marker_array(np.arange(15), rng.random((15, 3)))), (4, 1)),
                      receiver.address)
    frames = [receiver.recv() for _ in range(20)]
    assert [f.frame for f in frames] == list(range(20))
    assert receiver.frames == receiver.packets == 20 and receiver.bad_packets == 0


def test_receiver_counts_bad_packets_and_keeps_reading(receiver, sender):
    good = pack(Frame(frame=9), (4, 1))
    for data in (b"\x07\x00\xff\xff garbage", good[:-10], struct.pack("<HH", 5, 0), b"", good):
        sender.sendto(data, receiver.address)
    f = receiver.recv()
    assert f is not None and f.frame == 9
    assert receiver.bad_packets == 2 and receiver.other_messages == 2 and receiver.frames == 1
    assert "truncated" in receiver.last_error


def test_receiver_timeout_is_bounded(receiver):
    assert receiver.recv(timeout_s=0.05) is None
    assert receiver.poll() is None


def test_poll_returns_the_newest_frame(receiver, sender):
    for i in range(5):
        sender.sendto(pack(Frame(frame=i)), receiver.address)
    assert receiver.recv().frame == 0
    newest, deadline = None, time.monotonic() + 2.0
    while receiver.frames < 5 and time.monotonic() < deadline:  # bounded: the rest are on their way
        newest = receiver.poll() or newest
    assert newest is not None and newest.frame == 4
    assert receiver.poll() is None
