"""The turntable's RS-232 driver (issue 7): its assumed ASCII command set, the driver against an emulated
positioning drive on a pseudo-terminal (limits, silence, garbled and half replies, refusals, faults, a port that
takes no more bytes), another drive's command set plugged in by configuration, and the turntable process on it
in a launched host (faults and recovery, the encoder read-back's rate)."""

from __future__ import annotations

import re
from contextlib import contextmanager

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from dsim.bus import Bus
from dsim.config import ConfigError, load
from dsim.spec import Var
from processes.turntable import PROCESS as Turntable
from processes.turntable.ascii_protocol import AsciiTable, ProtocolError
from processes.turntable.rs232 import Device, TableError
from tests.conftest import commanding, confirmed, fault_and_recovery, peer, wait_for, write_hosts
from tests.emulators.turntable import TableDrive, TerseDrive

# What the emulated drive can do wrong (its attribute, the value that breaks it) and the error that must name
# it; each heals when the attribute is set back to its type's empty value (False, b"", 0 or 0.0).
FAULTS = {
    "silent": ("silent", True, "did not answer 'POS?' within 50 ms"),
    "no line end": ("garbage", b"x" * 80, "bytes without a line end for 'POS?'"),
    "garbled line": ("garbage", b"POS +1.2\x9f4\r\n", "POS?: reply b'POS +1.2\\x9f4' is not ASCII"),
    "half a reply": ("garbage", b"POS +1.2", "did not answer 'POS?' within 50 ms (partial: b'POS +1.2')"),
    "refused": ("refuse", 1, "POS?: the drive refused: ERR 3 limit switch"),
    "fault": ("fault", True, "the drive reports a fault (status 0x4: fault)"),
    "held off": ("held", 5.0, "the port did not take 'POS?': Write timeout"),
}


def params(**change):
    return {**Turntable.params, "table_timeout_s": 0.05, **change}


def device(drive: TableDrive, **change) -> Device:
    """The driver on the emulated drive, opening the port itself as on the rig (with its timeouts)."""
    return Device(params(table_port=drive.port, **change), lambda *a: 0)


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
        dev = device(drive, psi_rate_max_dps=10.0)
        assert drive.lines[:2] == ["VEL +10.0000", "POS?"] and dev.psi == pytest.approx(2.0)
        dev.command(90.0)  # far beyond psi_max_deg 20
        for _ in range(5):
            dev.step(0.005)
        moves = [float(x.split()[1]) for x in drive.lines if x.startswith("MOV")]
        assert moves == pytest.approx([2.05, 2.1, 2.15, 2.2, 2.25])  # slewed at 10°/s: 0.05° a 5 ms tick
        dev.sent = 19.99
        dev.step(0.005)
        assert float(drive.lines[-2].split()[1]) == 20.0  # and never past the range


@pytest.mark.parametrize("fault", FAULTS)
def test_a_failing_drive_raises_by_name_and_the_next_tick_recovers(fault):
    attr, on, message = FAULTS[fault]
    with TableDrive() as drive:
        dev = device(drive, table_status_every=1)
        setattr(drive, attr, on)
        with pytest.raises(TableError, match=re.escape(message)):
            dev.step(0.005)
        setattr(drive, attr, type(on)())
        dev.stop()
        assert dev.step(0.005) == pytest.approx(0.0)


def test_a_drive_fault_lasts_until_the_drive_clears_it_whatever_the_polls_between():
    with TableDrive() as drive:
        dev = device(drive, table_status_every=20)
        for _ in range(19):
            dev.step(0.005)
        drive.fault = True
        for _ in range(30):  # the 20th tick's status poll finds it; every tick after says it again
            with pytest.raises(TableError, match=re.escape("the drive reports a fault (status 0x4: fault)")):
                dev.step(0.005)
        drive.fault = False
        assert dev.step(0.005) == pytest.approx(0.0)  # cleared: the very next tick asks and finds it gone


def test_an_unplugged_adapter_is_named_and_a_replugged_one_set_up_again_without_moving_the_table(tmp_path):
    link = tmp_path / "usb-table"  # what a udev by-id rule gives: the adapter's name, whatever its ttyUSB
    first = TableDrive(psi0=2.0).__enter__()
    link.symlink_to(first.port)
    dev = Device(params(table_port=str(link), psi_rate_max_dps=10.0), lambda *a: 0)
    try:
        dev.command(5.0)
        assert dev.step(0.005) == pytest.approx(2.0, abs=0.01)
        first.__exit__(None, None, None)  # unplugged
        with pytest.raises(TableError, match=f"lost {link}: "):
            dev.step(0.005)
        dev.stop()  # as the process does on a fault: no port to send STOP on, and no error
        with pytest.raises(TableError, match=f"cannot open {link}: "):
            dev.step(0.005)
        dev.stop()
        with TableDrive(psi0=3.0) as second:  # plugged in again; the drive went on toward a MOV meanwhile
            second.setpoint = 9.0
            link.unlink()
            link.symlink_to(second.port)
            psi = dev.step(0.005)  # set up again (VEL), stopped where it is, and the setpoint taken from there
            assert second.lines == ["VEL +10.0000", "STOP", "POS?"]
            assert second.setpoint == second.psi and psi == pytest.approx(second.psi, abs=1e-4)
            assert dev.sent == psi and second.vel == 10.0
            dev.command(5.0)
            dev.step(0.005)  # slewed from the encoder's angle, at the rate
            assert second.lines[3:] == [f"MOV {psi + 0.05:+.4f}", "POS?"]
    finally:
        if dev.line.port is not None:
            dev.line.port.close()


def test_split_replies_are_joined():
    with TableDrive(psi0=-3.0) as drive:
        drive.chunk = 3
        dev = device(drive)
        assert dev.step(0.005) == pytest.approx(-3.0)


class TerseTable:
    """Another drive's command set (tests/emulators/turntable.py's TerseDrive): one-letter words, integer
    millidegrees, lines ending in CR. All it takes to drive it is this class, named by table_protocol."""

    eol, max_line = b"\r", 16
    WORDS = {"VEL": "V", "MOV": "M", "POS?": "P", "STA?": "S", "STOP": "H"}

    def request(self, command: str, value: float | None = None) -> bytes:
        return f"{self.WORDS[command]}{'' if value is None else round(value * 1000)}".encode() + self.eol

    def _after(self, line: bytes, word: str) -> str:
        text = line.decode("ascii", "replace")
        if not text.startswith(word):
            raise ProtocolError(f"reply {text!r} where {word} was expected")
        return text[len(word):]

    def parse_ok(self, line: bytes) -> None:
        self._after(line, "A")

    def parse_position(self, line: bytes) -> float:
        return int(self._after(line, "P")) / 1000

    def parse_status(self, line: bytes) -> int:
        return int(self._after(line, "S"))


def test_another_drive_is_another_protocol_class():
    with TerseDrive(psi0=-1.234) as drive:
        dev = device(drive, table_protocol=f"{__name__}:TerseTable", table_status_every=1, psi_rate_max_dps=10.0)
        assert drive.lines == ["V10000", "P"] and dev.psi == -1.234
        dev.command(5.0)
        dev.step(0.005)
        dev.stop()
        assert drive.lines[2:] == ["M-1184", "P", "S", "H"]  # MOV answered A, STA? S1 (moving)
        drive.fault = True
        with pytest.raises(TableError, match=r"the drive reports a fault \(status 0x4: fault\)"):
            dev.step(0.005)


@pytest.mark.parametrize("path, words", [
    ("AsciiTable", "table_protocol = 'AsciiTable' must be module:Class"),
    ("processes.turntable.nope:AsciiTable", "cannot import 'processes.turntable.nope' (ModuleNotFoundError"),
    ("processes.turntable.ascii_protocol:Nope", "module processes.turntable.ascii_protocol has no 'Nope'"),
    ("processes.turntable.ascii_protocol:ProtocolError",
     "is not a protocol class (it has no eol, max_line, request, parse_ok, parse_position, parse_status)"),
    ("processes.turntable.ascii_protocol:status_text", "is not a protocol class: see processes/turntable/rs232.py"),
])
def test_a_bad_table_protocol_is_named_when_the_hosts_file_loads(tmp_path, path, words):
    hosts = write_hosts(tmp_path / "hosts.yaml",
                        f"turntable: {{module: processes.turntable, driver: rs232, params: {{table_protocol: '{path}'}}}}")
    with pytest.raises(ConfigError, match=re.escape(words)):
        load(hosts)


@contextmanager
def launched(up, drive: TableDrive, session: str, rate_dps: float):
    """The turntable process on the rs232 driver, on `drive`, in a launched host; yields a test bus that
    reads table.* and turntable.* and writes opt.psi_ref."""
    u = up(f"""\
    turntable:
      module: processes.turntable
      driver: rs232
      params: {{table_port: {drive.port}, table_timeout_s: 0.05, psi_rate_max_dps: {rate_dps}}}
    """, session=session)
    router = load(u.hosts).hosts["localhost"].router
    bus = Bus(session, "tester", zenoh_settings=peer(router), inputs=["table.*", "turntable.*"],
              outputs=[Var("opt.psi_ref", unit="deg")]).open()
    try:
        wait_for(lambda: bus.read("table.psi") is not None, 30, what="table.psi\n" + u.output())
        yield bus
    finally:
        bus.close()


def test_the_turntable_process_on_the_rs232_driver_in_a_launched_host(up):
    with TableDrive(psi0=0.0) as drive, launched(up, drive, "table232", rate_dps=20.0) as bus:
        bus.write("opt.psi_ref", 4.0)
        wait_for(lambda: confirmed(bus, "opt.psi_ref") and bus.value("table.settled")
                 and abs(bus.value("table.psi") - 4.0) < 0.05, 15, what="the table settled at 4°")
        assert bus.read("table.cmd") is None  # a positioning drive: no motor command
        # the faults that last until the drive heals (silence is half a reply with nothing shown)
        for fault in ("garbled line", "half a reply", "held off"):
            attr, on, message = FAULTS[fault]
            fault_and_recovery(bus, "turntable", lambda: setattr(drive, attr, on),
                               lambda: setattr(drive, attr, type(on)()), message, ("opt.psi_ref",))


def test_the_encoder_is_read_back_at_200_hz_in_a_launched_host(up):
    """table.psi is written every tick, from that tick's POS? (not at all when it fails): the rate of its
    updates at a test bus is the rate of the encoder read-back."""
    with TableDrive(psi0=0.0) as drive, launched(up, drive, "table200", rate_dps=10.0) as bus, \
            commanding(bus, "opt.psi_ref"):
        bus.write("opt.psi_ref", 15.0)  # moving for 1.5 s: a MOV and a POS? every tick
        first = wait_for(lambda: (s := bus.read("table.psi")) and s.value > 0.2 and s, 10, what="the table moving")
        got = [first]
        while got[-1].rx_ns - first.rx_ns < 1e9:  # ~1 s of updates, as received
            s = bus.wait("table.psi", newer_than=got[-1].seq, timeout=1.0)
            assert s is not None, f"table.psi fell silent after {len(got)} updates"
            got.append(s)
        rx, seq = np.array([s.rx_ns for s in got]) * 1e-9, np.array([s.seq for s in got])
        edges = rx[0] + 0.1 * np.arange(11)  # ten windows of 0.1 s; the last seq received by each edge:
        rates = np.diff(seq[np.searchsorted(rx, edges, side="right") - 1]) / 0.1
        print(f"table.psi: {np.median(rates):.0f} Hz median over 0.1 s windows, "
              f"{(seq[-1] - seq[0]) / (rx[-1] - rx[0]):.1f} Hz over {rx[-1] - rx[0]:.2f} s")
        assert np.median(rates) >= 150, f"table.psi updated at {rates} Hz (0.1 s windows), the tick is 200 Hz"
        assert abs(drive.psi - got[-1].value) < 0.5  # what it read is the drive's moving encoder


@given(st.binary(max_size=40))
def test_any_reply_parses_or_is_a_named_protocol_error(line):
    proto = AsciiTable()
    for parse in (proto.parse_ok, proto.parse_position, proto.parse_status):
        try:
            parse(line)
        except ProtocolError as exc:
            assert str(exc)
