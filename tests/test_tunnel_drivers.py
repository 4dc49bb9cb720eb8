"""The tunnel's real drivers (issue 7): a pitot/thermometer instrument on a serial line, against an emulator on a
pseudo-terminal (lines in pieces, garbled or non-physical lines, silence), the tunnel process on it in a launched
host, and manual entry of V and rho, in a launched host through `dsim set`."""

from __future__ import annotations

import json
import math
import re
from contextlib import contextmanager

import pytest
from hypothesis import given
from hypothesis import strategies as st

from dsim.bus import Bus
from dsim.config import load
from processes.tunnel import PROCESS as Tunnel
from processes.tunnel.freestream import R_AIR, density
from processes.tunnel.pitot import MAX_LINE, Q_MAX, Q_OFFSET, T_MAX, T_MIN, Device, TunnelError, parse_line, reading
from tests.conftest import fault_and_recovery, peer, wait_for
from tests.emulators.pitot import Pitot


def line(q: float, t: float = 15.0) -> bytes:
    """An instrument line as the emulator sends it, CR LF and all."""
    return f"Q={q:.2f} T={t:.2f}\r\n".encode()


def expected(q: float, t: float, p_pa: float = 101325.0) -> tuple[float, float]:
    """(V, rho) by the driver's documented formulas: rho = p / (R T), V = sqrt(2 q / rho)."""
    rho = p_pa / (R_AIR * (t + 273.15))
    return math.sqrt(2 * q / rho), rho


@pytest.mark.parametrize("text, message", [
    (b"Q=12", "is not 'Q=<Pa> T=<degC>'"), (b"Q=x T=3", "is not"), (b"\xff", "is not"), (b"", "is not"),
    (b"Q=1 T=2 X=3", "is not"), (b"Q=9 Q=1 T=2", "is not"), (b"Q=1\tT=2", "is not"), (b"Q=1 T=2\r", "is not"),
    (b"Q=" + b"0" * MAX_LINE + b"1 T=2", "is not"),  # a runaway line, however it ends
    (b"Q=nan T=15", r"q = nan Pa is outside -20\.\.2000 Pa"), (b"Q=1e9 T=15", "q = 1e\\+09 Pa is outside"),
    (b"Q=-500 T=15", r"q = -500 Pa is outside .*more than a zero offset"),
    (b"Q=100 T=500", r"T = 500 degC is outside -30\.\.60 degC"), (b"Q=100 T=-300", "T = -300 degC is outside"),
])
def test_bad_pitot_lines_are_named(text, message):
    with pytest.raises(ValueError, match=message):
        parse_line(text)


def test_readings_follow_the_documented_formulas_and_stay_within_the_tunnel():
    assert reading(b"Q=250.00 T=22.00", 98000.0) == pytest.approx(expected(250.0, 22.0, 98000.0), rel=1e-12)
    assert reading(b"Q=-3.00 T=15.00", 101325.0) == (0.0, density(101325.0, 288.15))  # a zero offset: V 0
    with pytest.raises(ValueError, match=r"V = 61\.\d m/s \(at rho 1\.06\d kg/m\^3\) is above 60 m/s"):
        reading(b"Q=1999.00 T=59.00", 101325.0)  # a q within range, in air hot enough to be too fast


@given(st.floats(-Q_OFFSET, Q_MAX), st.floats(T_MIN, T_MAX), st.sampled_from(["{:.2f}", "{:g}", "{:.6e}", "{!r}"]))
def test_a_pitot_line_round_trips_in_any_number_format(q, t, fmt):
    line = f"Q={fmt.format(q)} T={fmt.format(t)}".encode()
    assert parse_line(line) == (float(fmt.format(q)), float(fmt.format(t)))  # what the line says, exactly


@given(st.binary(max_size=40))
def test_any_pitot_line_parses_or_is_a_named_error(text):
    try:
        q, t = parse_line(text)
    except ValueError as exc:
        assert "pitot line" in str(exc)
    else:
        assert -Q_OFFSET <= q <= Q_MAX and T_MIN <= t <= T_MAX


@contextmanager
def pitot_device(pitot: Pitot, timeout_s: float = 0.3):
    dev = Device({**Tunnel.params, "pitot_port": pitot.port, "pitot_timeout_s": timeout_s})
    try:
        yield dev
    finally:
        dev.port.close()


def first(dev: Device) -> tuple[float, float]:
    return wait_for(lambda: dev.step(0.1, 0.0), 5, interval=0.005, what="a reading")


def timeout_error(dev: Device, got: tuple[float, float]) -> str:
    """The TunnelError of dev's timeout; until it, dev must go on reading `got` (nothing new taken)."""
    with pytest.raises(TunnelError) as err:
        wait_for(lambda: dev.step(0.1, 0.0) != got, 5, what="the timeout")
    return str(err.value)


def test_the_pitot_driver_reads_V_and_rho_and_names_its_port_when_silent():
    with Pitot(q=137.8, t=15.0) as pitot, pitot_device(pitot) as dev:
        got = first(dev)
        assert got == pytest.approx(expected(137.8, 15.0), rel=1e-12)
        pitot.silent = True
        said = timeout_error(dev, got)
        assert re.fullmatch(rf"no valid pitot line from {re.escape(pitot.port)} for \d+\.\d s \(timeout 0\.3 s\): "
                            r"nothing \(the instrument is silent\)", said), said
        pitot.silent, pitot.q = False, 200.0
        wait_for(lambda: _quiet(dev) == pytest.approx(expected(200.0, 15.0)), 5, what="the new reading")
        assert dev.bad == 0


def _quiet(dev: Device) -> tuple[float, float] | None:
    """dev.step, with the timeout's TunnelError as no reading (while the stream comes back)."""
    try:
        return dev.step(0.1, 0.0)
    except TunnelError:
        return None


def test_a_line_split_at_any_byte_is_read_whole_and_only_when_it_ends():
    with Pitot(silent=True) as pitot, pitot_device(pitot, timeout_s=5.0) as dev:
        got = None
        for k in range(1, len(line(100.0))):  # every cut, the one between CR and LF too
            text = line(100.0 + k)
            pitot.write(text[:k])
            wait_for(lambda: dev.step(0.1, 0.0) == got and dev.buf == text[:k], 5, interval=0.002,
                     what=f"the first {k} bytes read, and not taken as a value")
            pitot.write(text[k:])
            got = wait_for(lambda: (g := dev.step(0.1, 0.0)) != got and g, 5, interval=0.002, what="the line")
            assert got == pytest.approx(expected(100.0 + k, 15.0), rel=1e-12), f"cut after {k} bytes"
        assert dev.bad == 0


def test_a_line_cut_then_silence_is_no_value_and_times_out_saying_so():
    with Pitot(silent=True) as pitot, pitot_device(pitot) as dev:
        pitot.write(line(137.8))
        got = first(dev)
        pitot.write(b"Q=250.0")  # the instrument stops in mid-line
        said = timeout_error(dev, got)
        assert said.startswith(f"no valid pitot line from {pitot.port} for ") and said.endswith(
            "only an unfinished line b'Q=250.0'"), said
        pitot.silent = False  # it starts again with a whole line: the fragment spoils that one only
        wait_for(lambda: _quiet(dev) == pytest.approx(expected(137.8, 15.0)), 5, what="readings again")
        assert dev.bad == 1 and "b'Q=250.0Q=137.80 T=15.00' is not" in dev.last_bad


GARBLED = [b"Q=900.00 T=15.00 X=1", b"Q=900.00 Q=100.00 T=15.00", b"Q=900.00\tT=15.00", b"Q=900.00 T=15.00\x00",
           b"\xffQ=900.00 T=15.00", b"Q=900.00 T=15.00\r", b"Q=900.00\nT=15.00", b"", b"Q=" + b"0" * 70 + b"900 T=15",
           b"Q=-500.00 T=15.00", b"Q=900.00 T=500.00", b"Q=nan T=15.00"]


def test_garbled_and_non_physical_lines_are_counted_said_and_never_taken():
    with Pitot(silent=True) as pitot, pitot_device(pitot) as dev:
        pitot.write(line(137.8))
        got = first(dev)
        pitot.write(b"".join(g + b"\r\n" for g in GARBLED))
        wait_for(lambda: dev.step(0.1, 0.0) == got and dev.bad == len(GARBLED), 5, what="every garbled line counted")
        assert dev.problems() == f"pitot: {len(GARBLED)} bad lines so far, the last: {dev.last_bad}"
        assert dev.last_bad.startswith("pitot line b'Q=nan T=15.00': q = nan Pa is outside")  # the last sent
        assert dev.problems() == ""  # said once, until more come
        said = timeout_error(dev, got)
        assert said.endswith(f": {len(GARBLED)} bad lines, the last: {dev.last_bad}"), said


def test_an_unplugged_adapter_is_named_and_a_replugged_one_read_afresh(tmp_path):
    link = tmp_path / "usb-pitot"  # what a udev by-id rule gives: the adapter's name, whatever its ttyUSB
    before = Pitot(silent=True).__enter__()
    link.symlink_to(before.port)
    dev = Device({**Tunnel.params, "pitot_port": str(link), "pitot_timeout_s": 0.3})
    try:
        before.write(line(137.8))
        got = first(dev)
        assert got == pytest.approx(expected(137.8, 15.0), rel=1e-12)
        before.write(b"Q=250.0")  # cut in mid-line by the unplugging
        wait_for(lambda: dev.step(0.1, 0.0) == got and dev.buf == b"Q=250.0", 5, what="the half line read")
        before.__exit__(None, None, None)  # unplugged
        with pytest.raises(TunnelError, match=f"lost {link}: "):
            dev.step(0.1, 0.0)
        with pytest.raises(TunnelError, match=f"cannot open the pitot instrument at {link}: "):
            dev.step(0.1, 0.0)
        with Pitot(q=200.0, silent=True) as second:  # plugged in again
            link.unlink()
            link.symlink_to(second.port)
            assert dev.step(0.1, 0.0) is None and dev.port is not None  # reopened: the old reading is not given
            second.silent = False  # it streams from now on, to the open line (pyserial drops what came before)
            assert first(dev) == pytest.approx(expected(200.0, 15.0), rel=1e-12)
            assert dev.bad == 0  # the half line from before the loss is not joined to the first new one
    finally:
        if dev.port is not None:
            dev.port.close()


def test_a_missing_instrument_fails_by_name():
    with pytest.raises(TunnelError, match="cannot open the pitot instrument at /dev/nonexistent-pitot"):
        Device({**Tunnel.params, "pitot_port": "/dev/nonexistent-pitot"})


def test_the_tunnel_on_the_pitot_driver_in_a_launched_host(up):
    with Pitot(q=250.0, t=22.0) as pitot:
        u = up(f"""\
        tunnel:
          module: processes.tunnel
          driver: pitot
          params: {{pitot_port: "{pitot.port}", pitot_timeout_s: 0.5, p_pa: 98000.0}}
        """, session="pitottunnel")
        router = load(u.hosts).hosts["localhost"].router
        bus = Bus("pitottunnel", "tester", zenoh_settings=peer(router), inputs=["tunnel.*"]).open()
        try:
            V, rho = expected(250.0, 22.0, 98000.0)
            wait_for(lambda: bus.value("tunnel.V") == pytest.approx(V, rel=1e-9), 30, interval=0.05,
                     what="tunnel.V of the pitot\n" + u.output())
            assert bus.value("tunnel.rho") == pytest.approx(rho, rel=1e-9)
            health = lambda: json.loads(bus.value("tunnel.health", "{}"))  # noqa: E731
            said = "pitot: 1 bad lines so far, the last: pitot line b'Q=?? T=15.00' is not"
            pitot.write(b"Q=?? T=15.00\r\n")
            wait_for(lambda: health().get("last_error", "").startswith(said), 10, what="the bad line said")
            assert health()["state"] == "running" and bus.value("tunnel.V") == pytest.approx(V, rel=1e-9)
            fault_and_recovery(bus, "tunnel", lambda: setattr(pitot, "silent", True),
                               lambda: setattr(pitot, "silent", False), f"no valid pitot line from {pitot.port}")
            pitot.q = 300.0
            wait_for(lambda: bus.value("tunnel.V") == pytest.approx(expected(300.0, 22.0, 98000.0)[0], rel=1e-9),
                     10, interval=0.05, what="tunnel.V following the pitot again")
        finally:
            bus.close()


def test_only_the_manual_driver_has_a_density_to_enter():
    def names(driver: str) -> list[str]:
        return [v.name for v in Tunnel.variables("tunnel", Tunnel.params, driver) if v.settable]
    assert names("manual") == ["tunnel.V_set", "tunnel.rho_set"]
    assert names("sim") == names("pitot") == ["tunnel.V_set"]


def test_manual_tunnel_speed_and_density_are_what_the_operator_sets(up):
    u = up("""\
    tunnel: {module: processes.tunnel, driver: manual, params: {V: 12.0, T_k: 293.15}}
    """, session="manualtunnel")
    router = load(u.hosts).hosts["localhost"].router
    bus = Bus("manualtunnel", "tester", zenoh_settings=peer(router), inputs=["tunnel.*"]).open()
    try:
        wait_for(lambda: bus.value("tunnel.V") == 12.0, 30, interval=0.05, what="tunnel.V\n" + u.output())
        assert bus.value("tunnel.rho") == bus.value("tunnel.rho_set") == pytest.approx(density(101325.0, 293.15))
        assert u.dsim("set", "tunnel.V_set", "14.5").returncode == 0
        assert u.dsim("set", "tunnel.rho_set", "1.183").returncode == 0
        wait_for(lambda: (bus.value("tunnel.V"), bus.value("tunnel.rho")) == (14.5, 1.183), 10, interval=0.05,
                 what="tunnel.V and tunnel.rho at the entries")
        refused = u.dsim("set", "tunnel.rho_set", "2.5")
        assert refused.returncode != 0
        assert "tunnel.rho_set = 2.5 refused: outside the limits [0.5, 1.5]" in refused.stderr, refused.stderr
        assert bus.value("tunnel.rho") == 1.183
    finally:
        bus.close()
