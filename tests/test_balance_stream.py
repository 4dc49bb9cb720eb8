"""The balance's stream driver (issue 7): its binary frames, and the driver and the balance process against an
emulated streaming balance on loopback UDP (calibration, lost and bad frames, garbage, silence)."""

from __future__ import annotations

import socket
import struct

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from dsim.bus import Bus
from dsim.config import load
from processes.balance import PROCESS as Balance
from processes.balance.stream import BalanceError, Device, frame_format
from processes.balance.wire import FrameFormat, FrameParser, calibrate
from tests.conftest import fault_and_recovery, peer, wait_for
from tests.emulators.balance import StreamingBalance

FMT = FrameFormat()
C = [[100.0, 0, 0, 0, 0, 0], [0, 100.0, 0, 0, 0, 0], [0, 0, 10.0, 0, 0, 0]]


def frame(counter: int, raw) -> bytes:
    return FMT.pack((counter, *raw))


channel = st.floats(-100, 100, width=32, allow_nan=False)


@given(st.lists(st.lists(channel, min_size=6, max_size=6), min_size=1, max_size=6),
       st.binary(max_size=12).map(lambda b: b.replace(b"\xa5", b"")), st.lists(st.integers(1, 30), max_size=5))
def test_frames_survive_garbage_and_any_split(rows, garbage, cuts):
    wire = garbage + b"".join(frame(k, r) for k, r in enumerate(rows))
    parser, out, k = FrameParser(FMT), [], 0
    for c in cuts:
        out.append(parser.feed(wire[k:k + c]))
        k += c
    out.append(parser.feed(wire[k:]))
    assert np.vstack(out) == pytest.approx(np.array(rows, float))
    assert parser.garbage == len(garbage) and parser.bad == parser.lost == 0


def test_bad_checksums_and_counter_gaps_are_counted_across_the_wrap():
    bad = bytearray(frame(1, [1] * 6))
    bad[-1] ^= 1
    parser = FrameParser(FMT)
    got = parser.feed(frame(2**32 - 2, [0] * 6) + bytes(bad) + frame(2**32 - 1, [2] * 6) + frame(3, [3] * 6))
    assert got[:, 0].tolist() == [0, 2, 3] and parser.bad == 1 and parser.lost == 3  # 0, 1, 2 missing


def test_calibration_is_the_matrix_and_offsets():
    raw = np.array([[0.1, 0.2, 0.3, 0, 0, 0]])
    assert calibrate(raw, C, [1, 2, 3]) == pytest.approx(np.array([[11.0, 22.0, 6.0]]))


@pytest.mark.parametrize("change, message", [
    ({"stream_sync": "zz"}, "stream_sync = 'zz' must be hex"),
    ({"stream_fields": "<Q?"}, "must be indices among the 2 fields"),
    ({"stream_fields": "<I6y"}, "is not a struct format"),
    ({"stream_calibration": [[1, 2]]}, "stream_calibration must be 3 x 6"),
])
def test_bad_stream_parameters_are_named(change, message):
    with pytest.raises(ValueError, match=message):
        Balance.check_params({**Balance.params, **change})


def params(**change):
    return {**Balance.params, "stream_source": "udp://127.0.0.1:0", "stream_timeout_s": 0.3, **change}


def test_the_driver_delivers_calibrated_samples_and_names_what_went_wrong():
    dev = Device(params(stream_offsets=[0.5, 0.0, 0.0]))
    try:
        with StreamingBalance(dev.address) as bal:
            bal.raw = [0.02, 0.3, -0.1, 0, 0, 0]
            block = wait_for(lambda: (b := dev.samples(5)).size and [b], 5, what="samples")[0]
            assert block[-1] == pytest.approx([2.5, 30.0, -1.0], abs=1e-4)  # float32 on the wire
            bal.skip, bal.corrupt, bal.garbage = 7, 2, b"\x00junk"
            wait_for(lambda: dev.samples(5) is not None and dev.parser.lost >= 7 and dev.parser.bad >= 2, 5,
                     what="the lost and bad frames counted")
            said = dev.problems()
            assert f"{dev.parser.lost} frames lost" in said and f"{dev.parser.bad} bad checksums" in said
            assert "bytes of garbage" in said
            bal.silent = True
            with pytest.raises(BalanceError, match="no balance frame from udp://127.0.0.1:0 for"):
                wait_for(lambda: dev.samples(5) is None, 5, what="the timeout")
            bal.silent = False
            wait_for(lambda: len(quiet(dev)), 5, what="frames again")
    finally:
        dev.close()


def quiet(dev: Device) -> np.ndarray:
    """dev.samples, with the timeout's BalanceError as no samples (while the stream comes back)."""
    try:
        return dev.samples(5)
    except BalanceError:
        return np.empty((0, 3))


def test_a_busy_port_fails_by_name():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        with pytest.raises(BalanceError, match=f"cannot listen on udp://127.0.0.1:{port}"):
            Device(params(stream_source=f"udp://127.0.0.1:{port}"))


def udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_the_balance_process_on_the_stream_driver_in_a_launched_host(up):
    port = udp_port()
    u = up(f"""\
    balance:
      module: processes.balance
      driver: stream
      params: {{stream_source: "udp://127.0.0.1:{port}", stream_timeout_s: 0.3}}
    """, session="balstream")
    router = load(u.hosts).hosts["localhost"].router
    bus = Bus("balstream", "tester", zenoh_settings=peer(router), inputs=["balance.*"]).open()
    try:
        with StreamingBalance(("127.0.0.1", port)) as bal:
            bal.raw = [0.01, 0.2, 0.0, 0, 0, 0]
            wait_for(lambda: bus.read("balance.F") is not None, 30, what="balance.F\n" + u.output())
            bus.take("balance.F")
            got = []
            wait_for(lambda: got.extend(bus.take("balance.F")) or len(got) >= 500, 10, interval=0.05,
                     what="half a second of samples")
            assert np.array([x.value for x in got]) == pytest.approx(np.tile([1.0, 20.0, 0.0], (len(got), 1)),
                                                                     abs=1e-4)
            t = np.diff([x.t_ns for x in got])
            assert np.all(t > 0)  # every sample stamped, in order
            fault_and_recovery(bus, "balance", lambda: setattr(bal, "silent", True),
                               lambda: setattr(bal, "silent", False), "no balance frame")
    finally:
        bus.close()


def test_struct_sizes():
    assert FMT.size == 2 + struct.calcsize("<I6f") + 1


def test_the_stream_driver_reads_a_serial_balance_too():
    from tests.emulators.base import PtyEmulator

    class SerialBalance(PtyEmulator):
        def on_bytes(self, data: bytes) -> None:  # it only talks
            pass

    with SerialBalance() as line:
        dev = Device(params(stream_source=line.port))
        try:
            line.write(b"\x00\x01" + frame(0, [0.1, 0.2, 0.3, 0, 0, 0]) + frame(1, [0.4, 0.5, 0.6, 0, 0, 0])[:9])
            first = wait_for(lambda: (b := dev.samples(5)).size and [b], 5, what="the first frame")[0]
            assert first == pytest.approx(np.array([[10.0, 20.0, 3.0]]), abs=1e-4)
            line.write(frame(1, [0.4, 0.5, 0.6, 0, 0, 0])[9:])  # the rest of a frame split across reads
            second = wait_for(lambda: (b := dev.samples(5)).size and [b], 5, what="the second frame")[0]
            assert second == pytest.approx(np.array([[40.0, 50.0, 6.0]]), abs=1e-4)
            assert dev.parser.garbage == 2 and dev.parser.lost == 0
        finally:
            dev.close()


def test_a_serial_balance_that_falls_silent_sends_bad_frames_or_is_unplugged_is_named(tmp_path):
    from tests.emulators.base import PtyEmulator

    class SerialBalance(PtyEmulator):
        def on_bytes(self, data: bytes) -> None:  # it only talks
            pass

    link = tmp_path / "usb-balance"  # what a udev by-id rule gives: the adapter's name, whatever its ttyUSB
    first = SerialBalance().__enter__()
    link.symlink_to(first.port)
    dev = Device(params(stream_source=str(link)))
    try:
        first.write(frame(0, [0.1, 0.2, 0.3, 0, 0, 0]))
        wait_for(lambda: dev.samples(5).size, 5, what="the first frame")
        with pytest.raises(BalanceError, match=f"no balance frame from {link} for"):  # silent
            wait_for(lambda: dev.samples(5) is None, 5, what="the timeout")
        bad = bytearray(frame(1, [0.4, 0.5, 0.6, 0, 0, 0]))
        bad[-1] ^= 0xFF
        first.write(bytes(bad) + frame(3, [0.4, 0.5, 0.6, 0, 0, 0]))  # 1 bad, then 2 missing (1 and 2)
        got = wait_for(lambda: (b := quiet(dev)).size and [b], 5, what="the good frame")[0]
        assert got == pytest.approx(np.array([[40.0, 50.0, 6.0]]), abs=1e-4)
        assert (dev.parser.bad, dev.parser.lost) == (1, 2) and "1 bad checksums" in dev.problems()
        first.__exit__(None, None, None)  # unplugged
        with pytest.raises(BalanceError, match=f"lost {link}: "):
            wait_for(lambda: dev.samples(5) is None, 5, what="the lost line")
        with pytest.raises(BalanceError, match=f"cannot open {link}: "):
            dev.samples(5)
        with SerialBalance() as second:  # plugged in again
            link.unlink()
            link.symlink_to(second.port)
            # it streams on (pyserial drops what came before it opened the line)
            got = wait_for(lambda: second.write(frame(4, [0.7, 0.8, 0.9, 0, 0, 0])) or (b := quiet(dev)).size
                           and [b], 5, what="frames after the replug")[0]
            assert got == pytest.approx(np.tile([70.0, 80.0, 9.0], (len(got), 1)), abs=1e-4)
    finally:
        dev.close()


def test_a_big_endian_frame_without_counter_or_checksum_is_read():
    change = {"stream_sync": "ff00", "stream_fields": ">hh3d", "stream_counter": -1, "stream_channels": [2, 3, 4],
              "stream_checksum": False, "stream_calibration": [[2.0, 0, 0], [0, 3.0, 0], [0, 0, -1.0]]}
    dev = Device(params(**change))
    try:
        with StreamingBalance(dev.address, frame_format(params(**change))) as bal:
            bal.raw = [1.5, -2.0, 4.25]
            block = wait_for(lambda: (b := dev.samples(5)).size and [b], 5, what="samples")[0]
            assert block[-1] == pytest.approx([3.0, -6.0, -4.25])  # float64 fields: exact
            assert dev.parser.lost == 0 and dev.parser.bad == 0
    finally:
        dev.close()


@given(st.binary(max_size=400))
def test_the_frame_parser_takes_any_bytes_without_raising(data):
    parser = FrameParser(FMT)
    out = parser.feed(data)
    assert out.shape[1] == 6 and len(out) <= len(data) // FMT.size
    assert len(parser.buf) < FMT.size  # nothing piles up: at most one unfinished frame waits
