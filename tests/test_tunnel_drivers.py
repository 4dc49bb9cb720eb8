"""The tunnel's real drivers (issue 7): a pitot/thermometer instrument on a serial line, against an emulator on a
pseudo-terminal, and manual entry, in a launched host through `dsim set`."""

from __future__ import annotations

import json
import math

import pytest
import serial
from hypothesis import given
from hypothesis import strategies as st

from processes.tunnel import PROCESS as Tunnel
from processes.tunnel.freestream import density
from processes.tunnel.pitot import Device, TunnelError, parse_line
from tests.conftest import wait_for
from tests.emulators.pitot import Pitot


@pytest.mark.parametrize("line, message", [
    (b"Q=12", "is not 'Q=<Pa> T=<degC>'"), (b"Q=x T=3", "is not"), (b"\xff", "is not"),
    (b"Q=nan T=15", "q must be within"), (b"Q=100 T=90", "T within"), (b"Q=1e9 T=15", "q must be within"),
])
def test_bad_pitot_lines_are_named(line, message):
    with pytest.raises(ValueError, match=message):
        parse_line(line)


def test_the_pitot_driver_gives_V_and_rho_skips_garbage_and_times_out():
    with Pitot(q=137.8, t=15.0) as pitot:
        port = serial.Serial(pitot.port, 9600, timeout=0)
        dev = Device({**Tunnel.params, "pitot_timeout_s": 0.4}, port=port)
        wait_for(lambda: dev.step(0.1, 0.0)[0] > 0, 5, what="a reading")
        rho = density(101325.0, 288.15)
        assert dev.step(0.1, 0.0) == pytest.approx((math.sqrt(2 * 137.8 / rho), rho), rel=1e-3)
        pitot.garbage = b"Q=?? T=##"
        wait_for(lambda: dev.step(0.1, 0.0) and dev.bad >= 2, 5, what="bad lines counted")
        with pytest.raises(TunnelError, match=r"no valid pitot line for .* bad lines"):
            wait_for(lambda: dev.step(0.1, 0.0) is None, 5, what="the timeout")
        pitot.garbage, pitot.q = b"", -3.0  # a zero offset at wind off: V 0, not an error
        wait_for(lambda: _quiet(dev) == 0.0, 5, what="V 0 at a negative q")
        port.close()


def _quiet(dev: Device) -> float | None:
    try:
        return dev.step(0.1, 0.0)[0]
    except TunnelError:
        return None


def test_a_missing_instrument_fails_by_name():
    with pytest.raises(TunnelError, match="cannot open the pitot instrument at /dev/nonexistent-pitot"):
        Device({**Tunnel.params, "pitot_port": "/dev/nonexistent-pitot"})


def test_manual_tunnel_speed_is_what_the_operator_sets(up):
    u = up("""\
    tunnel: {module: processes.tunnel, driver: manual, params: {V: 12.0, T_k: 293.15}}
    """, session="manualtunnel")
    u.wait_alive(["tunnel"])
    echo = lambda var: json.loads(u.dsim("echo", var, "--once", "--json").stdout)  # noqa: E731
    assert u.dsim("set", "tunnel.V_set", "14.5").returncode == 0
    wait_for(lambda: echo("tunnel.V")["value"] == 14.5, 10, interval=0.2, what="tunnel.V at the entry")
    assert echo("tunnel.rho")["value"] == pytest.approx(density(101325.0, 293.15))


@given(st.binary(max_size=40))
def test_any_pitot_line_parses_or_is_a_named_error(line):
    try:
        q, t = parse_line(line)
    except ValueError as exc:
        assert "pitot line" in str(exc)
    else:
        assert abs(q) < 2000 and -30 < t < 60
