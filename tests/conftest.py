"""Shared fixtures: real zenoh sessions on loopback, a free port per test, bounded waits."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import pytest
import zenoh

from dsim.bus import Bus, Sample, zenoh_config
from dsim.runtime import CONFIRM_S

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(predicate, timeout: float = 10.0, interval: float = 0.02, what: str = "condition"):
    """Poll `predicate` until it returns a truthy value; fail the test after `timeout` seconds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def confirmed(bus: Bus, *commands: str) -> bool:
    """Confirm commands as their owner's runtime does (an actuator holds when they fall silent); True."""
    bus.confirm(commands)
    bus.end_step()
    return True


@contextmanager
def commanding(bus: Bus, *commands: str):
    """While inside, the bus's commands are confirmed every CONFIRM_S from a thread, as a process's runtime
    does: for a test that plays the optimiser or the controller to the actuators."""
    stop = threading.Event()

    def loop() -> None:
        while not stop.wait(CONFIRM_S):
            confirmed(bus, *commands)
    t = threading.Thread(target=loop, daemon=True)
    t.start()
    try:
        yield bus
    finally:
        stop.set()
        t.join()


def fault_and_recovery(bus, process: str, fail, heal, message: str, commands: tuple[str, ...] = ()) -> None:
    """After fail() (its device stops answering, say) `process` must show the fault state with `message` in
    its health; after heal(), be back to running. `commands`: the bus's, confirmed meanwhile."""
    health = lambda: confirmed(bus, *commands) and json.loads(bus.value(f"{process}.health", "{}"))  # noqa: E731
    fail()
    wait_for(lambda: health().get("state") == "fault", 10, what=f"{process} in its fault state")
    assert message in health()["last_error"]
    heal()
    wait_for(lambda: health().get("state") == "running", 10, what=f"{process} running again")


class Values(dict):
    """Stands in for the bus of a process stepped by a test: what it wrote, and the inputs the test sets,
    each as if just sent (the safe states have tests of their own: tests/test_safe_states.py)."""

    def write(self, name, value, t_ns=None):
        self[name] = value

    def write_many(self, values, t_ns=None):
        self.update(values)

    def value(self, name, default=None):
        return self.get(name, default)

    def read(self, name):
        return Sample(self[name], time.time_ns(), 1, 0, time.monotonic_ns()) if name in self else None


def peer(endpoint: str) -> dict:
    return {"mode": "peer", "listen": ["tcp/127.0.0.1:0"], "connect": [endpoint]}


@pytest.fixture
def router():
    """A zenoh router on a free loopback port; yields its endpoint."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    z = zenoh.open(zenoh_config({"mode": "router", "listen": [endpoint]}))
    yield endpoint
    z.close()


@pytest.fixture
def session_name(request) -> str:
    return "t" + str(abs(hash(request.node.nodeid)) % 10**8)


@pytest.fixture
def make_bus(router, session_name):
    """make_bus(process, outputs=..., inputs=...) -> an open Bus on the test's router; closed afterwards."""
    buses = []

    def make(process: str, **kw) -> Bus:
        bus = Bus(session_name, process, zenoh_settings=peer(router), **kw).open()
        buses.append(bus)
        return bus

    yield make
    for b in buses:
        b.close()


def write_hosts(path: Path, processes: str, session: str = "test", port: int | None = None,
                mode: str = "peer") -> Path:
    """A hosts.yaml with one host `localhost` whose router is on a free port; `processes` is YAML text."""
    port = port or free_port()
    path.write_text(textwrap.dedent(f"""\
        session: {session}
        zenoh: {{mode: {mode}}}
        hosts:
          localhost:
            address: 127.0.0.1
            router: tcp/127.0.0.1:{port}
            processes:
        """) + textwrap.indent(textwrap.dedent(processes), " " * 6))
    return path


class Up:
    """`dsim up` running as a child process, its output collected."""

    def __init__(self, hosts: Path, *args: str) -> None:
        self.hosts = hosts
        self.log = hosts.with_suffix(".log")
        self._out = open(self.log, "w")
        self.proc = subprocess.Popen([sys.executable, "-m", "dsim.cli", "up", str(hosts), *args], cwd=ROOT,
                                     stdout=self._out, stderr=subprocess.STDOUT, start_new_session=True,
                                     env={**os.environ, "PYTHONUNBUFFERED": "1"})

    def output(self) -> str:
        return self.log.read_text()

    def dsim(self, *args: str, timeout: float = 20.0) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "dsim.cli", *args, "-f", str(self.hosts)], cwd=ROOT,
                              capture_output=True, text=True, timeout=timeout)

    def wait_alive(self, names: list[str], timeout: float = 15.0) -> None:
        wait_for(lambda: all(f"started {n}" in self.output() for n in names), timeout, what=f"{names} started")
        wait_for(lambda: all(n in self.dsim("ls", "--json", timeout=10).stdout for n in names), timeout,
                 interval=0.2, what=f"{names} alive")

    def stop(self) -> int:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
        try:
            return self.proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            return self.proc.wait()
        finally:
            self._out.close()


@pytest.fixture
def up(tmp_path):
    """up(processes_yaml, session=...) -> a running `dsim up`; stopped afterwards."""
    running = []

    def start(processes: str, session: str = "test", mode: str = "peer", args: tuple[str, ...] = ()) -> Up:
        u = Up(write_hosts(tmp_path / "hosts.yaml", processes, session, mode=mode), *args)
        running.append(u)
        return u

    yield start
    for u in running:
        u.stop()
