"""The turntable's RS-232 driver (issue 7): its assumed ASCII command set, the driver against an emulated
positioning drive on a pseudo-terminal (limits, silence, garbage, refusals, faults), and the turntable process
on it in a launched host."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from dsim.bus import Bus
from dsim.config import load
from dsim.spec import Var
from processes.turntable import PROCESS as Turntable
from processes.turntable.ascii_protocol import AsciiTable, ProtocolError
from processes.turntable.rs232 import Device, TableError
from tests.conftest import confirmed, fault_and_recovery, peer, wait_for
from tests.emulators.turntable import TableDrive


def params(**change):
    return {**Turntable.params, "table_timeout_s": 0.05, **change}


@given(st.floats(-1e3, 1e3, allow_nan=False))
def test_requests_and_replies_round_trip(value):
    proto = AsciiTable()
    line = proto.request("MOV", value)
    assert line.endswith(b"\r\n") and float(line.split()[1]) == pytest.approx(value, abs=1e-4)
    assert proto.parse_position(f"POS {value:+.4f}".encode()) == pytest.approx(value, abs=1e-4)


@pytest.mark.parametrize("parse, reply, message", [
    ("parse_ok", b"ERR 3 limit switch", "the drive refused: ERR 3 limit switch"),
    ("parse_position", b"POS abc", "POS needs one number"),
    ("parse_position", b"POS nan", "not finite"),
    ("parse_position", b"OK", "where POS was expected"),
    ("parse_status", b"STA zz", "STA needs one hex number"),
    ("parse_ok", b"\xff\xfe", "not ASCII"),
])
def test_bad_replies_are_named(parse, reply, message):
    with pytest.raises(ProtocolError, match=message):
        getattr(AsciiTable(), parse)(reply)


def test_a_request_needs_a_finite_number():
    with pytest.raises(ValueError, match="MOV needs a finite number"):
        AsciiTable().request("MOV", float("inf"))


def test_the_driver_holds_range_and_rate_whatever_it_is_asked():
    with TableDrive(psi0=2.0) as drive:
        dev = Device(params(psi_rate_max_dps=10.0), lambda *a: 0, port=_serial(drive))
        assert drive.lines[:2] == ["VEL +10.0000", "POS?"] and dev.psi == pytest.approx(2.0)
        dev.command(90.0)  # far beyond psi_max_deg 20
        for _ in range(5):
            dev.step(0.005)
        moves = [float(x.split()[1]) for x in drive.lines if x.startswith("MOV")]
        assert moves == pytest.approx([2.05, 2.1, 2.15, 2.2, 2.25])  # slewed at 10°/s: 0.05° a 5 ms tick
        dev.sent = 19.99
        dev.step(0.005)
        assert float(drive.lines[-2].split()[1]) == 20.0  # and never past the range


@pytest.mark.parametrize("fault, message", [
    ("silent", r"did not answer 'POS\?' within 50 ms"),
    ("garbage", "without a line end"),
    ("refuse", "POS\\?: the drive refused: ERR 3 limit switch"),
    ("fault", r"reports a fault \(status 0x4: fault\)"),
])
def test_a_failing_drive_raises_by_name_and_the_next_tick_recovers(fault, message):
    with TableDrive() as drive:
        dev = Device(params(table_status_every=1), lambda *a: 0, port=_serial(drive))
        setattr(drive, fault, {"silent": True, "garbage": b"x" * 80, "refuse": 1, "fault": True}[fault])
        with pytest.raises(TableError, match=message):
            dev.step(0.005)
        drive.silent, drive.garbage, drive.fault = False, b"", False
        dev.stop()
        assert dev.step(0.005) == pytest.approx(0.0)


def test_split_replies_are_joined():
    with TableDrive(psi0=-3.0) as drive:
        drive.chunk = 3
        dev = Device(params(), lambda *a: 0, port=_serial(drive))
        assert dev.step(0.005) == pytest.approx(-3.0)


def _serial(drive: TableDrive):
    import serial

    return serial.Serial(drive.port, 115200, timeout=0.005)


def test_the_turntable_process_on_the_rs232_driver_in_a_launched_host(up):
    with TableDrive(psi0=0.0) as drive:
        drive.vel = 1000.0  # set by the driver's VEL at start anyway
        u = up(f"""\
        turntable:
          module: processes.turntable
          driver: rs232
          params: {{table_port: {drive.port}, table_timeout_s: 0.05, psi_rate_max_dps: 20.0}}
        """, session="table232")
        router = load(u.hosts).hosts["localhost"].router
        bus = Bus("table232", "tester", zenoh_settings=peer(router), inputs=["table.*", "turntable.*"],
                  outputs=[Var("opt.psi_ref", unit="deg")]).open()
        try:
            wait_for(lambda: bus.read("table.psi") is not None, 30, what="table.psi\n" + u.output())
            bus.write("opt.psi_ref", 4.0)
            wait_for(lambda: confirmed(bus, "opt.psi_ref") and bus.value("table.settled")
                     and abs(bus.value("table.psi") - 4.0) < 0.05, 15, what="the table settled at 4°")
            assert bus.read("table.cmd") is None  # a positioning drive: no motor command
            fault_and_recovery(bus, "turntable", lambda: setattr(drive, "silent", True),
                               lambda: setattr(drive, "silent", False), "did not answer", ("opt.psi_ref",))
        finally:
            bus.close()


@given(st.binary(max_size=40))
def test_any_reply_parses_or_is_a_named_protocol_error(line):
    proto = AsciiTable()
    for parse in (proto.parse_ok, proto.parse_position, proto.parse_status):
        try:
            parse(line)
        except ProtocolError as exc:
            assert str(exc)
