"""Two hosts in network namespaces joined by a veth pair (issue 8): the actuators on host `rig`, what
commands them on host `opt`, through one hosts.yaml. The link is cut for a few seconds: the loss is
detected (zenoh lease 0.5 s), the actuators go to their safe state, and all recovers when the link
returns. The addresses exist only inside the namespaces this test makes; skipped where it cannot make
them (not root, no `ip`)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from tests.conftest import ROOT, wait_for

SUBNET = "10.231.7"  # inside the test's namespaces only
CUT_S = 3.0


def _ip(*args: str, ns: str | None = None) -> subprocess.CompletedProcess:
    cmd = (["ip", "netns", "exec", ns] if ns else []) + ["ip", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=10)


@pytest.fixture
def namespaces():
    """Namespaces `rig` and `opt` joined by a veth pair, 10.231.7.1 and .2; removed afterwards."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("network namespaces need root and iproute2's `ip`")
    tag = f"dsim{os.getpid()}"
    names = {"rig": f"{tag}r", "opt": f"{tag}o"}
    made = []
    try:
        for ns in names.values():
            r = _ip("netns", "add", ns)
            if r.returncode != 0:
                pytest.skip(f"cannot make a network namespace here: {r.stderr.strip()}")
            made.append(ns)
        veth = {"rig": f"{tag}a", "opt": f"{tag}b"}
        assert _ip("link", "add", veth["rig"], "type", "veth", "peer", "name", veth["opt"]).returncode == 0
        for k, (host, ns) in enumerate(names.items(), start=1):
            for args in (("link", "set", veth[host], "netns", ns),):
                assert _ip(*args).returncode == 0
            for args in (("addr", "add", f"{SUBNET}.{k}/24", "dev", veth[host]), ("link", "set", veth[host], "up"),
                         ("link", "set", "lo", "up")):
                r = _ip(*args, ns=ns)
                assert r.returncode == 0, r.stderr
        yield names, veth
    finally:
        for ns in made:
            _ip("netns", "del", ns)


HOSTS = """\
session: multi
zenoh:
  extra: {{"transport/link/tx/lease": 500}}   # a cut link is detected within a second
hosts:
  rig:
    address: {net}.1
    router: tcp/{net}.1:7447
    connect: [tcp/{net}.2:7447]
    processes:
      servos: {{module: processes.servos}}
      turntable: {{module: processes.turntable}}
      watcher: {{module: tests.procs.watcher, params: {{path: {events}}}}}
  opt:
    address: {net}.2
    router: tcp/{net}.2:7447
    connect: [tcp/{net}.1:7447]
    processes:
      commander: {{module: tests.procs.commander}}
"""


def test_a_cut_link_is_detected_the_actuators_go_safe_and_all_recovers(namespaces, tmp_path):
    names, veth = namespaces
    events = tmp_path / "events.jsonl"
    hosts = tmp_path / "hosts.yaml"
    hosts.write_text(textwrap.dedent(HOSTS.format(net=SUBNET, events=events)))
    ups = {}
    for host, ns in names.items():
        log = open(tmp_path / f"{host}.log", "w")
        ups[host] = (subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, "-m", "dsim.cli", "up", str(hosts),
                                       "--host", host], cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
                                      start_new_session=True, env={**os.environ, "PYTHONUNBUFFERED": "1"}), log)

    def logs() -> str:
        return "\n".join(f"--- {h}\n" + (tmp_path / f"{h}.log").read_text() for h in names)

    def state() -> dict:
        seen = {}
        for line in (events.read_text().splitlines() if events.exists() else []):
            e = json.loads(line)
            seen[e["key"]] = e
        return seen

    def at(key: str, ok) -> dict | None:
        e = state().get(key)
        return e if e is not None and ok(e["value"]) else None

    try:
        following = lambda: at("servos.safe", lambda v: v == "") and at("table.safe", lambda v: v == "")  # noqa: E731
        wait_for(following, 60, interval=0.1, what="the rig following the commands from the other host\n" + logs())
        assert at("alive.commander", lambda v: v is True)
        cut = time.time_ns()
        assert _ip("link", "set", veth["rig"], "down", ns=names["rig"]).returncode == 0
        safe = {var: wait_for(lambda var=var: at(var, lambda v: bool(v)), 5, what=f"{var} after the cut\n" + logs())
                for var in ("servos.safe", "table.safe")}
        lost = wait_for(lambda: at("alive.commander", lambda v: v is False), 5, what="the commander lost\n" + logs())
        time.sleep(max(0.0, CUT_S - (time.time_ns() - cut) / 1e9))  # the fault's duration, not a synchronisation
        healed = time.time_ns()
        assert _ip("link", "set", veth["rig"], "up", ns=names["rig"]).returncode == 0
        wait_for(following, 20, interval=0.05, what="the rig following again\n" + logs())
        back = (time.time_ns() - healed) / 1e9
    finally:
        for proc, log in ups.values():
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
        for proc, log in ups.values():
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
            log.close()
    figures = {var: (e["t_ns"] - cut) / 1e6 for var, e in safe.items()}
    detected = (lost["t_ns"] - cut) / 1e9
    print(json.dumps({"safe_ms": figures, "lost_s": detected, "recovered_s": back}))
    assert safe["servos.safe"]["value"] == "control.theta_cmd silent for over 100 ms"
    assert safe["table.safe"]["value"] == "opt.psi_ref silent for over 100 ms"
    assert all(ms <= 150 for ms in figures.values()), figures
    assert detected <= 1.0, f"the cut link was detected after {detected:.2f} s"
    assert Path(events).stat().st_size > 0
