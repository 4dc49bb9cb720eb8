"""Dynamixel protocol 2.0: the codec (against the e-Manual's examples and the official dynamixel-sdk), and the
servos' driver against an emulated bus on a pseudo-terminal, failures included."""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from processes.servos import PROCESS as Servos
from processes.servos import protocol2 as p2
from processes.servos.dynamixel import Angles, Device, ServoError
from tests.emulators.dynamixel import GOAL, PRESENT, TORQUE_ENABLE, DynamixelBus

IDS = list(range(1, 13))


# ------------------------------------------------------------------------------------------------ the codec
def test_packets_match_the_e_manual_examples():
    assert p2.ping(1).hex(" ") == "ff ff fd 00 01 03 00 01 19 4e"
    assert p2.status(1, 0, bytes([0x06, 0x04, 0x26])).hex(" ") == "ff ff fd 00 01 07 00 55 00 06 04 26 65 5d"


def test_stuffing_hides_a_header_in_the_data_and_the_length_counts_it():
    pkt = p2.write(1, 116, b"\xff\xff\xfd\x00")
    assert pkt[7:].startswith(b"\x03\x74\x00\xff\xff\xfd\xfd\x00")  # one FD added after FF FF FD
    assert int.from_bytes(pkt[5:7], "little") == len(pkt) - 7
    (got,) = p2.Parser().feed(pkt)
    assert got == p2.Packet(1, p2.Inst.WRITE, b"\x74\x00\xff\xff\xfd\x00")


@given(st.integers(0, p2.MAX_ID), st.sampled_from(list(p2.Inst)), st.binary(max_size=80),
       st.binary(max_size=20).map(lambda b: b.replace(b"\xff", b"")), st.lists(st.integers(1, 40), max_size=6))
def test_any_packet_survives_garbage_and_any_split(dxl_id, inst, params, garbage, cuts):
    if inst == p2.Inst.STATUS and not params:
        params = b"\x00"
    wire = garbage + p2.packet(dxl_id, inst, params) + p2.ping(7)
    parser, out, k = p2.Parser(), [], 0
    for c in cuts:
        out += parser.feed(wire[k:k + c])
        k += c
    out += parser.feed(wire[k:])
    first = (p2.Packet(dxl_id, inst, params[1:], params[0]) if inst == p2.Inst.STATUS
             else p2.Packet(dxl_id, inst, params))
    assert out == [first, p2.Packet(7, p2.Inst.PING, b"")]
    assert parser.garbage == len(garbage) and parser.crc_errors == 0


def test_a_bad_crc_is_dropped_and_counted_and_the_next_packet_found():
    bad = bytearray(p2.status(3, 0, b"\x01\x02"))
    bad[-1] ^= 0x55
    parser = p2.Parser()
    assert parser.feed(bytes(bad) + p2.status(4, 0, b"\x05")) == [p2.Packet(4, p2.Inst.STATUS, b"\x05", 0)]
    assert parser.crc_errors == 1


def test_a_packet_cut_short_is_told_with_its_sender_and_length():
    parser, pkt = p2.Parser(), p2.status(7, 0, b"\x01\x02\x03\x04")
    assert parser.feed(pkt[:4]) == [] and parser.unfinished() == "a packet cut short after 4 bytes"
    assert parser.feed(pkt[4:12]) == [] and parser.unfinished() == "a packet from id 7 cut short after 12 of 15 bytes"
    assert parser.feed(pkt[12:]) == [p2.Packet(7, p2.Inst.STATUS, b"\x01\x02\x03\x04", 0)]
    assert parser.unfinished() == ""


@pytest.mark.parametrize("call, message", [
    (lambda: p2.read(0xFE, 0, 4), "servo id 254 must be 0..252"),
    (lambda: p2.sync_write(116, 4, {1: b"\x00\x00"}), "2 bytes, expected 4"),
    (lambda: p2.read(1, 70000, 1), "70000 does not fit"),
])
def test_impossible_packets_are_refused_by_name(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def test_error_bytes_in_words():
    assert p2.error_text(0) == "no error"
    assert p2.error_text(6) == "data limit error"
    assert p2.error_text(0x80) == "hardware error alert"


# ----------------------------------------------------------------------------- against the official SDK
def test_the_official_sdk_sends_what_the_codec_builds_and_reads_what_the_emulator_answers():
    sdk = pytest.importorskip("dynamixel_sdk")
    with DynamixelBus(IDS) as bus:
        port = sdk.PortHandler(bus.port)
        assert port.openPort()
        try:
            ph = sdk.PacketHandler(2.0)
            model, result, error = ph.ping(port, 3)
            assert (model, result, error) == (1020, sdk.COMM_SUCCESS, 0)
            assert ph.write1ByteTxRx(port, 5, TORQUE_ENABLE, 1)[0] == sdk.COMM_SUCCESS
            sw = sdk.GroupSyncWrite(port, ph, GOAL, 4)
            for i in IDS:
                sw.addParam(i, list((2048 + 10 * i).to_bytes(4, "little")))
            assert sw.txPacket() == sdk.COMM_SUCCESS
            sr = sdk.GroupSyncRead(port, ph, PRESENT, 4)
            for i in IDS:
                sr.addParam(i)
            assert sr.txRxPacket() == sdk.COMM_SUCCESS
            assert sr.getData(5, PRESENT, 4) == 2098 and sr.getData(6, PRESENT, 4) == 2048  # torque on at 5 only
            value, result, _ = ph.read4ByteTxRx(port, 12, GOAL)
            assert (value, result) == (2168, sdk.COMM_SUCCESS)
        finally:
            port.closePort()
        ours = (p2.ping(3) + p2.write(5, TORQUE_ENABLE, b"\x01")
                + p2.sync_write(GOAL, 4, {i: (2048 + 10 * i).to_bytes(4, "little") for i in IDS})
                + p2.sync_read(PRESENT, 4, IDS) + p2.read(12, GOAL, 4))
        assert bytes(bus.raw) == ours  # byte for byte


def test_the_official_sdk_stuffs_a_header_in_the_data_as_the_codec_does():
    """The SDK's stuffer against the codec. Its Python txPacket drops what its addStuffing returns (a new, longer
    list; dynamixel-sdk 4.1.0), so it sends such data unstuffed: first shown, then kept, as the SDK means to."""
    sdk = pytest.importorskip("dynamixel_sdk")

    class Stuffed(sdk.Protocol2PacketHandler):
        def addStuffing(self, packet):
            packet[:] = super().addStuffing(packet)  # in place, as txPacket expects (and the C SDK does)
            return packet

    data = b"\xff\xff\xfd\xff"  # goal -131073 ticks (32 turns back: extended position mode)
    with DynamixelBus(IDS) as bus:
        port = sdk.PortHandler(bus.port)
        assert port.openPort()
        try:
            assert sdk.PacketHandler(2.0).writeTxRx(port, 3, GOAL, 4, list(data)) == (sdk.COMM_SUCCESS, 0)
            n = len(bus.raw)
            ph = Stuffed()
            assert ph.writeTxRx(port, 3, GOAL, 4, list(data)) == (sdk.COMM_SUCCESS, 0)
            sw = sdk.GroupSyncWrite(port, ph, GOAL, 4)
            assert sw.addParam(4, list(data))
            assert sw.txPacket() == sdk.COMM_SUCCESS
            # the emulator's answer carries the header too, stuffed by the codec for the SDK to unstuff
            assert ph.read4ByteTxRx(port, 4, GOAL) == (int.from_bytes(data, "little"), sdk.COMM_SUCCESS, 0)
        finally:
            port.closePort()
        assert bus.position(3) == bus.position(4) == -131073
        ours = p2.write(3, GOAL, data) + p2.sync_write(GOAL, 4, {4: data}) + p2.read(4, GOAL, 4)
        assert bus.raw[:n].hex(" ") == "ff ff fd 00 03 09 00 03 74 00 ff ff fd ff e0 45"  # the stock SDK: unstuffed
        assert ours.count(b"\xff\xff\xfd\xfd") == 2  # the WRITE's and the SYNC_WRITE's data, stuffed
        assert bytes(bus.raw[n:]) == ours  # byte for byte


# --------------------------------------------------------------------------------------------- the driver
def params(**change):
    return {**Servos.params, "dynamixel_timeout_s": 0.05, **change}


def ticks(theta_deg: float) -> int:
    return 2048 + round(theta_deg * 4096 / 360)


def test_angles_round_trip_and_hold_the_limit_whatever_is_asked():
    a = Angles([1.0] * 12, [1, -1] * 6, 25.0)
    theta = np.linspace(-20, 20, 12)
    assert a.degrees(a.ticks(theta)) == pytest.approx(theta, abs=360 / 4096)
    far = a.ticks([90.0, -1e9] + [0.0] * 10)
    assert a.degrees(far)[:2] == pytest.approx([25.0, -25.0], abs=360 / 4096)
    with pytest.raises(ValueError, match="must be 12 finite angles"):
        a.ticks([np.nan] * 12)


def test_the_driver_pings_enables_torque_commands_and_reads_back():
    with DynamixelBus(IDS) as bus:
        dev = Device(params(dynamixel_port=bus.port, dynamixel_offset_deg=[2.0] * 12), lambda *a: 0)
        assert all(bus.tables[i][TORQUE_ENABLE] == 1 for i in IDS)
        cmd = np.r_[np.linspace(-24, 24, 11), 40.0]  # the last beyond the ±25° limit
        dev.command(cmd)
        theta = dev.step(0.005)
        assert theta == pytest.approx(np.r_[cmd[:11], 25.0], abs=360 / 4096)
        assert max(abs(bus.position(i) - 2048) for i in IDS) <= round(27 * 4096 / 360)  # 25° + offset, never 40°
        n = len(bus.received)
        dev.step(0.005)  # the same command is not sent again before the refresh: only the SYNC_READ
        assert [p.inst for p in bus.received[n:]] == [p2.Inst.SYNC_READ]


def test_a_silent_servo_is_named_and_the_next_tick_recovers():
    with DynamixelBus(IDS) as bus:
        dev = Device(params(dynamixel_port=bus.port), lambda *a: 0)
        bus.silent = {7}
        with pytest.raises(ServoError, match=r"servo 7 did not answer SYNC_READ of 4 bytes at 132 within 50 ms \(3 tries"):
            dev.step(0.005)
        bus.silent = set()
        assert dev.step(0.005) == pytest.approx(np.zeros(12))


def test_a_lost_goal_is_sent_again_at_the_next_refresh():
    with DynamixelBus(IDS) as bus:
        dev = Device(params(dynamixel_port=bus.port, dynamixel_refresh_s=0.1), lambda *a: 0)
        dev.command(np.full(12, 10.0))
        bus.lose = 1  # the SYNC_WRITE of the new goals never arrives
        theta = [dev.step(0.005)[0] for _ in range(20)]  # 20 ticks of 5 ms: the last one refreshes
        assert theta[:19] == [0.0] * 19 and theta[19] == pytest.approx(10.0, abs=0.1)
        assert [p.inst for p in bus.received].count(p2.Inst.SYNC_WRITE) == 2


def test_a_rebooted_servo_is_a_fault_until_a_restart_which_holds_it_where_it_is():
    with DynamixelBus(IDS) as bus:
        p = params(dynamixel_port=bus.port, dynamixel_refresh_s=0.1)
        dev = Device(p, lambda *a: 0)
        dev.command(np.full(12, 10.0))
        dev.step(0.005)
        bus.reboot(5)
        dev.command(np.full(12, -10.0))  # the others follow; servo 5, limp, only stores it
        assert dev.step(0.005)[4] == pytest.approx(10.0, abs=0.1)  # unseen until the refresh
        limp = "servo 5 lost torque without a hardware error: rebooted"
        with pytest.raises(ServoError, match=limp):
            for _ in range(19):
                dev.step(0.005)
        with pytest.raises(ServoError, match=limp):  # on the next tick too, not only a refresh's
            dev.step(0.005)
        assert bus.tables[5][TORQUE_ENABLE] == 0 and bus.position(5) == ticks(-10.0)
        dev.bus.port.close()
        dev = Device(p, lambda *a: 0)  # the process restarted: torque on, where the servo stands
        theta = dev.step(0.005)
        assert theta[4] == pytest.approx(10.0, abs=0.1) and np.delete(theta, 4) == pytest.approx(-10.0, abs=0.1)
        assert bus.tables[5][TORQUE_ENABLE] == 1 and bus.position(5) == bus.position(5, PRESENT) == ticks(10.0)


def test_an_answer_cut_short_times_out_is_retried_and_names_the_servo():
    with DynamixelBus(IDS) as bus:
        dev = Device(params(dynamixel_port=bus.port), lambda *a: 0)
        bus.cut, n = {7}, len(bus.received)  # servo 7 stops 3 bytes short; those after it wait for its end
        with pytest.raises(ServoError, match=r"servos 7, 8, 9, 10, 11, 12 did not answer SYNC_READ .* \(3 tries; "
                           r"the last try ended in a packet from id 7 cut short after 12 of 15 bytes\)"):
            dev.step(0.005)
        assert [p.inst for p in bus.received[n:]] == [p2.Inst.SYNC_READ] * 3
        bus.cut = set()
        assert dev.step(0.005) == pytest.approx(np.zeros(12))


@pytest.mark.parametrize("call, message", [
    (lambda dev: dev.step(0.005), "servo 4 answered SYNC_READ of 4 bytes at 132 with 3 bytes of data"),
    (lambda dev: dev.bus.read(4, GOAL, 4), "servo 4 answered READ of 4 bytes at 116 with 3 bytes of data"),
])
def test_an_answer_of_the_wrong_length_names_the_servo_and_the_lengths(call, message):
    with DynamixelBus(IDS) as bus:
        dev = Device(params(dynamixel_port=bus.port), lambda *a: 0)
        bus.short = {4}
        with pytest.raises(ServoError, match=re.escape(message + " (a wrong length)")):
            call(dev)


def test_a_missing_servo_stops_the_setup_by_name():
    with DynamixelBus(IDS[:11]) as bus, pytest.raises(ServoError, match="servo 12 did not answer PING"):
        Device(params(dynamixel_port=bus.port), lambda *a: 0)


def test_garbage_split_answers_and_a_broken_crc_are_survived():
    with DynamixelBus(IDS) as bus:
        dev = Device(params(dynamixel_port=bus.port, dynamixel_timeout_s=0.3), lambda *a: 0)
        bus.garbage, bus.chunk = b"\x00\x13\x37", 7  # every answer after junk, in pieces 0.5 ms apart
        dev.command(np.full(12, 10.0))
        assert dev.step(0.005) == pytest.approx(np.full(12, 10.0), abs=0.1)
        bus.corrupt = 1  # one answer of the next SYNC_READ is garbled: the read is retried
        assert dev.step(0.005) == pytest.approx(np.full(12, 10.0), abs=0.1)
        assert dev.bus.parser.crc_errors == 0 and dev.bus.parser.garbage > 0  # the retry parsed cleanly


def test_a_hardware_error_is_reported_with_its_bits():
    with DynamixelBus(IDS) as bus:
        dev = Device(params(dynamixel_port=bus.port), lambda *a: 0)
        bus.hardware_error(4, 0b100100)
        with pytest.raises(ServoError, match=r"servo 4 status 0x24 \(overheating, overload\)"):
            dev.step(0.005)


def test_an_unplugged_adapter_is_named_and_a_replugged_one_read_back_before_anything_is_written(tmp_path):
    link = tmp_path / "usb-servos"  # what a udev by-id rule gives: the adapter's name, whatever its ttyUSB
    first = DynamixelBus(IDS).__enter__()
    link.symlink_to(first.port)
    dev = Device(params(dynamixel_port=str(link)), lambda *a: 0)
    try:
        dev.command(np.full(12, 10.0))
        assert dev.step(0.005) == pytest.approx(np.full(12, 10.0), abs=0.1)
        first.__exit__(None, None, None)  # unplugged; the servos keep their power, torque on, at 10°
        dev.command(np.full(12, -10.0))  # and the command goes on meanwhile
        with pytest.raises(ServoError, match=f"lost {link}: "):
            dev.step(0.005)
        with pytest.raises(ServoError, match=f"cannot open {link}: "):
            dev.step(0.005)

        def replug(servos: DynamixelBus, tables) -> None:  # the same servos, on an adapter plugged in again
            for i in IDS:
                servos.tables[i][:] = tables[i]
            link.unlink()
            link.symlink_to(servos.port)

        with DynamixelBus(IDS) as second:
            replug(second, first.tables)
            # first the servos are read back where they stand, and their torque, before anything is written
            assert dev.step(0.005) == pytest.approx(np.full(12, 10.0), abs=0.1)
            assert [p.inst for p in second.received] == [p2.Inst.SYNC_READ] * 2
            assert dev.step(0.005) == pytest.approx(np.full(12, -10.0), abs=0.1)  # then the command, as any
            assert [p.inst for p in second.received[2:]] == [p2.Inst.SYNC_WRITE, p2.Inst.SYNC_READ]
        with pytest.raises(ServoError, match=f"lost {link}: "):  # unplugged again; servo 5 browns out meanwhile
            dev.step(0.005)
        with DynamixelBus(IDS) as third:
            replug(third, second.tables)
            third.reboot(5)
            limp = "servo 5 lost torque without a hardware error: rebooted"
            with pytest.raises(ServoError, match=limp):  # found on the reopened port's first tick
                dev.step(0.005)
            with pytest.raises(ServoError, match=limp):  # and limp it stays: the driver does not re-enable it
                dev.step(0.005)
            assert p2.Inst.WRITE not in [p.inst for p in third.received] and third.tables[5][TORQUE_ENABLE] == 0
    finally:
        if dev.bus.port is not None:
            dev.bus.port.close()


@pytest.mark.parametrize("change, message", [
    ({"dynamixel_ids": [1] * 12}, "12 different ids"),
    ({"dynamixel_direction": [1] * 11 + [0]}, "must be 1 or -1"),
    ({"dynamixel_registers": {"goal_position": [116, 3]}}, "dynamixel_registers"),
    ({"dynamixel_timeout_s": 0}, "dynamixel_timeout_s must be > 0"),
    ({"dynamixel_refresh_s": -0.1}, "dynamixel_refresh_s > 0"),
    ({"dynamixel_protocol": "1.0"}, "dynamixel_protocol = '1.0' is not one of 2.0"),
])
def test_bad_driver_parameters_are_named(change, message):
    with pytest.raises(ValueError, match=message):
        Servos.check_params({**Servos.params, **change})


def test_an_error_status_is_a_refusal_that_names_the_servo_and_the_error():
    with DynamixelBus(IDS) as bus:
        dev = Device(params(dynamixel_port=bus.port), lambda *a: 0)
        with pytest.raises(ServoError, match="servo 3 refused READ of 4 bytes at 300: access error"):
            dev.bus.read(3, 300, 4)  # past the control table


@given(st.binary(max_size=300))
def test_the_parser_takes_any_bytes_without_raising(data):
    parser = p2.Parser()
    for pkt in parser.feed(data):
        assert 0 <= pkt.id <= 0xFF and isinstance(pkt.params, bytes)
    assert len(parser.buf) <= len(data)
