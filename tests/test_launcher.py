"""`dsim up`: log prefixes, restarts after kill -9, the restart limit, the job, and clean stops."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys

import pytest

from tests.conftest import ROOT, wait_for

TUNNEL = """\
tunnel:
  module: processes.tunnel
  restart: {max: 3, backoff_s: 0.1}
"""


def pid_of(up, name: str) -> int:
    r = up.dsim("ls", "--json")
    procs = json.loads(r.stdout)["processes"] if r.returncode == 0 else {}
    return procs[name]["pid"] if name in procs else -1


def stat(pid: int) -> list[str]:
    """/proc/<pid>/stat after the command name: state, ppid (1), ..., nice (16)."""
    return open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()


def parent(pid: int) -> int:
    return int(stat(pid)[1])


@pytest.mark.parametrize("args", [(), ("--spawn",)])
def test_a_killed_process_is_restarted(up, args):
    u = up(TUNNEL, args=args)
    u.wait_alive(["tunnel"])
    first = pid_of(u, "tunnel")
    os.kill(first, signal.SIGKILL)
    wait_for(lambda: "tunnel killed by signal 9; restart 1/3" in u.output(), 10, what="restart notice")
    wait_for(lambda: pid_of(u, "tunnel") not in (-1, first), 10, interval=0.2, what="a new tunnel process")
    assert re.search(r"^\[dsim\s*\] started tunnel \(pid \d+", u.output(), re.M)
    # forked by the fork server (a child of it, not of `dsim up`), or with --spawn a new interpreter of its own
    assert (parent(pid_of(u, "tunnel")) == u.proc.pid) == bool(args)


def nice_of(pid: int) -> int:
    return int(stat(pid)[16])


@pytest.mark.parametrize("args", [(), ("--spawn",)])
def test_each_process_runs_at_its_nice(up, args):
    u = up(TUNNEL + "trainer: {module: processes.trainer}\nwave: {module: processes.demo.wave, nice: 3}\n", args=args)
    u.wait_alive(["tunnel", "trainer", "wave"])
    base = os.getpriority(os.PRIO_PROCESS, 0)  # what the launcher inherits from this test
    # the class's default (a timed loop 0, the trainer 10) and the hosts file's own
    assert [nice_of(pid_of(u, n)) - base for n in ("tunnel", "trainer", "wave")] == [0, 10, 3]


def rt_can_be_set() -> bool:
    """Whether this machine lets a process take SCHED_FIFO (root, CAP_SYS_NICE or an rtprio limit)."""
    r = subprocess.run([sys.executable, "-c", "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))"],
                       capture_output=True)
    return r.returncode == 0


def test_a_realtime_process_and_all_its_threads_run_sched_fifo_or_it_says_why_not(up):
    u = up(TUNNEL + "wave: {module: processes.demo.wave, realtime: 7}\n")
    u.wait_alive(["tunnel", "wave"])
    wave, tunnel = pid_of(u, "wave"), pid_of(u, "tunnel")
    if rt_can_be_set():
        threads = [int(t) for t in os.listdir(f"/proc/{wave}/task")]
        assert len(threads) > 3  # zenoh's and the runtime's threads, started after the policy was set
        policy = {t: (open(f"/proc/{wave}/task/{t}/comm").read().strip(), os.sched_getscheduler(t),
                      os.sched_getparam(t).sched_priority) for t in threads}
        # zenoh's shared-memory watchdogs set a real-time priority of their own; every other thread inherits 7
        assert {(p, prio) for name, p, prio in policy.values() if not name.startswith("Watchdog")} == {(os.SCHED_FIFO, 7)}, policy
        assert {p for _, p, _ in policy.values()} == {os.SCHED_FIFO} and policy[wave][2] == 7, policy
    else:
        wait_for(lambda: "warning: wave: realtime 7 (SCHED_FIFO) needs root" in u.output(), 10, what="the warning")
        assert os.sched_getscheduler(wave) == os.SCHED_OTHER
    assert os.sched_getscheduler(tunnel) == os.SCHED_OTHER  # only the one that asked


def test_a_process_that_keeps_crashing_is_given_up(up):
    u = up("""\
        crasher:
          module: tests.procs.crasher
          restart: {max: 2, backoff_s: 0.05}
        """)
    wait_for(lambda: "gave up after 2 restarts" in u.output(), 20, what="giving up")
    out = u.output()
    assert re.search(r"^\[crasher\s*\] .*deliberate crash for the test", out, re.M)  # child logs, prefixed
    assert "restart 1/2" in out and "restart 2/2" in out
    wait_for(lambda: u.proc.poll() is not None, 10, what="launcher exit")
    assert u.proc.returncode == 1 and "no process left running" in u.output()


@pytest.mark.parametrize("mode", ["peer", "client"])
def test_the_job_ending_stops_the_session(up, mode):
    u = up("""\
        wave:
          module: processes.demo.wave
        meter:
          module: processes.demo.meter
          job: true
          params: {seconds: 2.0}
        """, mode=mode)
    wait_for(lambda: u.proc.poll() is not None, 20, what="session end")
    out = u.output()
    assert u.proc.returncode == 0, out
    assert "job meter finished; stopping the session" in out and "stopped wave" in out
    summary = json.loads(re.search(r"meter: summary (\{.*\})", out).group(1))
    assert summary["samples"] > 100 and summary["missing_in_sequence"] == 0  # wave starts at its own pace


def test_sigint_stops_every_process(up):
    u = up(TUNNEL)
    u.wait_alive(["tunnel"])
    pid = pid_of(u, "tunnel")
    os.killpg(u.proc.pid, signal.SIGINT)
    assert u.proc.wait(timeout=15) == 0
    assert "stopped tunnel" in u.output()
    wait_for(lambda: gone_or_zombie(pid), 5, what="tunnel gone")


def gone_or_zombie(pid: int) -> bool:
    try:
        return stat(pid)[0] == "Z"
    except FileNotFoundError:  # reaped between any check and the read: gone
        return True


def test_a_second_launcher_on_the_same_router_port_is_refused(up):
    u = up(TUNNEL)
    u.wait_alive(["tunnel"])
    r = subprocess.run([sys.executable, "-m", "dsim.cli", "up", str(u.hosts)], capture_output=True, text=True,
                       timeout=20, cwd=ROOT)
    assert r.returncode == 1 and "cannot start the router of host localhost" in r.stderr, r.stderr
    assert "another `dsim up`" in r.stderr
