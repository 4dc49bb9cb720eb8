"""The balance's daqmx driver (issue 7) through NI's own `nidaqmx` client, against an emulated NI gRPC Device
Server on loopback (tests/emulators/daqmx.py): calibrated samples at the DAQ's clock, NI-DAQmx's refusals,
read errors, an overrun, silence and a lost server, each a BalanceError that names it; and the balance
process on this driver in a launched host, with its fault state and recovery."""

from __future__ import annotations

import socket
import sys
import threading
import time

import numpy as np
import pytest

from dsim.bus import Bus
from dsim.config import load
from processes.balance import PROCESS as Balance
from processes.balance.daqmx import Device
from processes.balance.stream import BalanceError
from tests.conftest import fault_and_recovery, peer, wait_for
from tests.emulators.daqmx import DaqmxServer


TIMEOUT_S = 1.0  # stream_timeout_s: also every gRPC call's deadline, which a loaded CI machine's first calls need


def params(server: DaqmxServer, **change):
    return {**Balance.params, "daqmx_grpc": server.address, "stream_timeout_s": TIMEOUT_S, **change}


@pytest.fixture
def daq():
    with DaqmxServer() as server:
        yield server


def collect(dev: Device, n: int) -> np.ndarray:
    """At least n samples from the driver (bounded wait)."""
    got = []
    wait_for(lambda: got.append(dev.samples(5)) or sum(map(len, got)) >= n, 10, interval=0.005,
             what=f"{n} samples")
    return np.concatenate(got)


def test_the_driver_reads_calibrated_samples_at_the_daqs_clock(daq):
    daq.volts[:6] = [0.02, 0.3, -0.1, 0.5, 0.0, 0.0]  # ai3 is not in the calibration's first three rows
    dev = Device(params(daq, stream_offsets=[0.5, 0.0, 0.0]))
    try:
        assert dev.n == 6 and daq.tasks[1].channels == list(range(6)) and daq.tasks[1].rate == 1000.0
        assert daq.tasks[1].buffer == 10_000  # fs_hz × daqmx_buffer_s
        collect(dev, 1)
        t0 = time.monotonic()
        block = collect(dev, 300)
        elapsed = time.monotonic() - t0
        assert block == pytest.approx(np.tile([2.5, 30.0, -1.0], (len(block), 1)))  # C·v + b, float64 all the way
        assert 0.8 * elapsed * 1000 <= len(block) <= 1.2 * elapsed * 1000 + 20  # what the clock acquired
    finally:
        dev.close()
    assert daq.tasks == {}  # the task cleared on the server


@pytest.mark.parametrize("change, message", [
    ({"daqmx_grpc": "localhost"}, "daqmx_grpc = 'localhost' must be host:port of an NI gRPC Device Server"),
    ({"daqmx_grpc": "pc:99999"}, "daqmx_grpc = 'pc:99999' must be host:port"),
    ({"daqmx_channels": " "}, "daqmx_channels = ' ' must name the DAQ's channels"),
    ({"daqmx_buffer_s": 0}, "daqmx_buffer_s = 0 must be > 0"),
    ({"daqmx_task": ""}, "daqmx_task must name the DAQmx task"),
])
def test_bad_daqmx_parameters_are_named(change, message):
    with pytest.raises(ValueError, match=message):
        Balance.check_params({**Balance.params, **change})


@pytest.mark.parametrize("change, message", [
    ({"daqmx_channels": "Dev2/ai0:5"}, "refused the task on Dev2/ai0:5 .*Device identifier is invalid"),
    ({"daqmx_channels": "Dev1/ai10:17"}, "refused the task on Dev1/ai10:17 .*does not exist on this device"),
    ({"daqmx_channels": "Dev1/ai0:3"}, r"stream_calibration must be 3 x 4 for the 4 channels of Dev1/ai0:3"),
    ({"fs_hz": 1e6}, "refused the task .*not a supported value"),
])
def test_ni_daqmx_refusals_are_named_and_leave_no_task(daq, change, message):
    with pytest.raises(BalanceError, match=message):
        Device(params(daq, **change))
    assert daq.tasks == {}


def test_read_errors_an_overrun_and_silence_are_named(daq):
    dev = Device(params(daq, daqmx_buffer_s=0.05))
    try:
        collect(dev, 1)
        daq.read_error = -201003
        with pytest.raises(BalanceError, match=r"NI-DAQmx read on Dev1/ai0:5 \(NI gRPC Device Server "
                                               r".*failed: Device cannot be accessed"):
            wait_for(lambda: len(dev.samples(5)) < 0, 5, what="the read error")
        daq.read_error = 0
        collect(dev, 1)
        time.sleep(0.1)  # the scenario, not a synchronisation: the reader falls 100 ms behind a 50 ms buffer
        with pytest.raises(BalanceError, match="not able to keep up with the hardware acquisition"):
            dev.samples(5)
    finally:
        dev.close()
    dev = Device(params(daq))
    try:
        collect(dev, 1)
        daq.silent = True
        with pytest.raises(BalanceError, match=r"no DAQ sample from Dev1/ai0:5 .* for 1\.\d\d s \(timeout 1 s\)"):
            wait_for(lambda: len(dev.samples(5)) < 0, 5, what="the timeout")
        daq.silent = False

        def answers() -> bool:
            try:
                return len(dev.samples(5)) > 0
            except BalanceError:  # still silent: the restarted clock has not acquired its first sample yet
                return False

        wait_for(answers, 10, interval=0.005, what="samples once the clock runs again")
    finally:
        dev.close()


def test_a_lost_or_absent_server_is_named():
    with DaqmxServer() as daq:
        dev = Device(params(daq))
        collect(dev, 1)
        address = daq.address
    try:  # the server gone under a running task
        with pytest.raises(BalanceError, match=f"NI-DAQmx read on .*{address}.* failed: .*UNAVAILABLE"):
            wait_for(lambda: len(dev.samples(5)) < 0, 5, what="the lost server")
    finally:
        dev.close()
    with pytest.raises(BalanceError, match=f"refused the task on Dev1/ai0:5 .*{address}.*UNAVAILABLE"):
        Device({**Balance.params, "daqmx_grpc": address})


def test_a_server_that_hangs_or_answers_garbage_is_named_within_the_timeout(daq):
    dev = Device(params(daq))
    try:
        collect(dev, 1)
        daq.hung = True
        t0 = time.monotonic()
        with pytest.raises(BalanceError, match="NI-DAQmx read on .* failed: .*DEADLINE_EXCEEDED"):
            dev.samples(5)
        assert time.monotonic() - t0 < TIMEOUT_S + 0.5  # every call's deadline is stream_timeout_s
        daq.hung = False
        collect(dev, 1)
    finally:
        dev.close()
    for answer in (b"", b"\x17\x03\x01junk" * 40):  # a port that takes the connection: silent, or garbage
        with socket.create_server(("127.0.0.1", 0)) as srv:
            port = srv.getsockname()[1]
            threading.Thread(target=lambda: [c.sendall(answer) for c, _ in iter(srv.accept, None)] if answer
                             else [c.recv(1 << 16) for c, _ in iter(srv.accept, None)], daemon=True).start()
            t0 = time.monotonic()
            with pytest.raises(BalanceError, match=f"refused the task on Dev1/ai0:5 .*127.0.0.1:{port}.*"
                                                   "(DEADLINE_EXCEEDED|UNAVAILABLE)"):
                Device({**Balance.params, "daqmx_grpc": f"127.0.0.1:{port}", "stream_timeout_s": 0.3})
            assert time.monotonic() - t0 < 5 * 0.3 + 0.5  # a handful of calls, each within its deadline


def test_without_a_server_the_driver_asks_for_ni_daqmx_on_this_pc():
    try:
        Device(Balance.params).close()
    except BalanceError as exc:
        assert str(exc).startswith("NI-DAQmx refused the task on Dev1/ai0:5: ")
    else:
        pytest.skip("NI-DAQmx is installed here, with a Dev1")


def test_the_driver_says_what_it_needs_when_nidaqmx_is_missing(monkeypatch):
    monkeypatch.setitem(sys.modules, "nidaqmx", None)  # what `import nidaqmx` meets where it is not installed
    with pytest.raises(BalanceError, match=r"needs NI's nidaqmx package .*pip install -e \".\[daqmx\]\""):
        Device(Balance.params)


def test_the_balance_process_on_the_daqmx_driver_in_a_launched_host(up, daq):
    daq.volts[:3] = [0.01, 0.2, 0.0]
    u = up(f"""\
    balance:
      module: processes.balance
      driver: daqmx
      params: {{daqmx_grpc: "{daq.address}", stream_timeout_s: 0.3}}
    """, session="baldaqmx")
    bus = Bus("baldaqmx", "tester", zenoh_settings=peer(load(u.hosts).hosts["localhost"].router),
              inputs=["balance.*"]).open()
    try:
        wait_for(lambda: bus.read("balance.F") is not None, 30, what="balance.F\n" + u.output())
        bus.take("balance.F")
        got = []
        wait_for(lambda: got.extend(bus.take("balance.F")) or len(got) >= 300, 10, interval=0.05,
                 what="0.3 s of samples")
        assert np.array([x.value for x in got]) == pytest.approx(np.tile([1.0, 20.0, 0.0], (len(got), 1)))
        assert np.all(np.diff([x.t_ns for x in got]) > 0)
        fault_and_recovery(bus, "balance", lambda: setattr(daq, "silent", True),
                           lambda: setattr(daq, "silent", False), "no DAQ sample from Dev1/ai0:5")
        fault_and_recovery(bus, "balance", lambda: setattr(daq, "read_error", -200279),
                           lambda: setattr(daq, "read_error", 0), "not able to keep up")
    finally:
        bus.close()
