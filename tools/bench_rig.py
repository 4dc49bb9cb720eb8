#!/usr/bin/env python3
"""Run the simulated rig with `dsim up` and measure it: ticks on time and CPU of every process.

    python tools/bench_rig.py --json [--hosts hosts.yaml] [--seconds 20] [--warmup 5]

Every non-job process of one host of the hosts file runs on a fresh session and a free router port,
loopback only. After the warm-up, two readings of each process's health (`<p>.health`) `--seconds`
apart give the ticks in the window, the overruns and skipped ticks (on time = neither) and the
achieved rate; /proc gives the CPU of the whole process tree in the same window. Prints one JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from dsim.cli import CliError, connect, health  # noqa: E402
from dsim.config import load  # noqa: E402
from tools.bench_bus import free_port  # noqa: E402

CLK = os.sysconf("SC_CLK_TCK")


def stat_fields(pid: int) -> list[str] | None:
    """/proc/<pid>/stat after the command name (state, ppid, ..., utime at 11, stime at 12); None if gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None


def cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of a process, all its threads; None if it is gone."""
    f = stat_fields(pid)
    return None if f is None else _cpu(f)


def _cpu(f: list[str]) -> float:
    """User + system CPU seconds of stat_fields()."""
    return (int(f[11]) + int(f[12])) / CLK


def tree_cpu_s(root: int) -> float:
    """User + system CPU seconds of `root` and all its descendants (from /proc)."""
    parent, cpu = {}, {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            f = stat_fields(int(d.name))
            if f is None:
                continue
            parent[int(d.name)], cpu[int(d.name)] = int(f[1]), _cpu(f)
    keep, todo = set(), [root]
    while todo:
        p = todo.pop()
        keep.add(p)
        todo += [c for c, pp in parent.items() if pp == p and c not in keep]
    return sum(cpu.get(p, 0.0) for p in keep)


def rig_hosts(src: Path, dst: Path, host: str | None) -> list[str]:
    """A copy of the hosts file with only the chosen host's non-job processes, on a fresh session/port;
    a recorder records beside it (a temporary folder), not into the project's runs/."""
    raw = yaml.safe_load(src.read_text())
    cfg = load(src)
    h = cfg.host(host)
    raw["session"] = f"bench{os.getpid()}"
    hraw = raw["hosts"][h.name]
    hraw["router"] = f"tcp/127.0.0.1:{free_port()}"
    hraw["address"] = "127.0.0.1"
    hraw["processes"] = {k: v for k, v in hraw["processes"].items() if not (v or {}).get("job")}
    for name, conf in hraw["processes"].items():  # with no optimiser, a recorder records into its runs_dir
        if cfg.process(name).module == "processes.recorder":
            conf.setdefault("params", {})["runs_dir"] = str(dst.parent / "runs")  # a module: conf is a mapping
    raw["hosts"] = {h.name: hraw}
    dst.write_text(yaml.safe_dump(raw, sort_keys=False))
    return list(hraw["processes"])


@contextmanager
def running_rig(src: Path, host: str | None = None, say=lambda *a: None):
    """The non-job processes of one host of `src` running under `dsim up` on a fresh session and port,
    all up (`running`, or `safe` for an actuator with nothing to command it): yields (launcher Popen, a CLI
    bus on the session, process names)."""
    with tempfile.TemporaryDirectory() as tmp:
        hosts = Path(tmp) / "hosts.yaml"
        names = rig_hosts(src, hosts, host)
        say(f"starting {', '.join(names)}")
        up = subprocess.Popen([sys.executable, "-m", "dsim.cli", "up", str(hosts)], cwd=ROOT,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
        try:
            deadline = time.monotonic() + 60
            bus = None
            while bus is None:
                try:
                    # no subscription: health() asks each owner's snapshot, so the bench adds no load
                    bus = connect(argparse.Namespace(file=str(hosts), host=None, connect=None, user="monitor"))
                except CliError:
                    if time.monotonic() > deadline or up.poll() is not None:
                        raise
                    time.sleep(0.2)  # the launcher's router is not listening yet
            try:
                # safe: an actuator up and holding, as one does with nothing to command it (no optimiser here)
                while time.monotonic() < deadline and not all(health(bus, n).get("state") in ("running", "safe")
                                                               for n in names):
                    time.sleep(0.2)
                yield up, bus, names
            finally:
                bus.close()
        finally:
            os.killpg(up.pid, signal.SIGINT)
            try:
                up.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(up.pid, signal.SIGKILL)


def measure(src: Path, host: str | None = None, seconds: float = 20.0, warmup: float = 5.0,
            say=lambda *a: None) -> dict:
    """Run the non-job processes of one host of `src` and measure them; the report as a dict."""
    with running_rig(src, host, say) as (up, bus, names):
        say(f"all running; warm-up {warmup:g} s")
        time.sleep(warmup)
        h0, c0, t0 = {n: health(bus, n) for n in names}, tree_cpu_s(up.pid), time.monotonic()
        say(f"measuring {seconds:g} s")
        time.sleep(seconds)
        h1, c1, t1 = {n: health(bus, n) for n in names}, tree_cpu_s(up.pid), time.monotonic()
    procs = {}
    for n in names:
        a, b = h0[n], h1[n]
        steps = b.get("steps", 0) - a.get("steps", 0)
        late = (b.get("overruns", 0) - a.get("overruns", 0)) + (b.get("skipped", 0) - a.get("skipped", 0))
        ticks = steps + (b.get("skipped", 0) - a.get("skipped", 0))
        procs[n] = {"target_hz": b.get("target_hz", 0.0), "achieved_hz": steps / (t1 - t0),
                    # event-driven processes (no rate) have no ticks to be late for
                    "on_time_pct": 100.0 * (1 - late / ticks) if ticks and b.get("target_hz") else None,
                    "late_p99_us": b.get("late_p99_us"), "step_p99_us": b.get("step_p99_us"),
                    "cpu_pct": b.get("cpu_pct"), "state": b.get("state"), "last_error": b.get("last_error")}
    cores = (c1 - c0) / (t1 - t0)
    timed = [p for p in procs.values() if p["target_hz"]]
    report = {"seconds": round(t1 - t0, 2), "processes": procs, "cpu_cores_used": round(cores, 3),
              "os_cpus": os.cpu_count(),
              "targets": {"on_time_ge_99pct": all((p["on_time_pct"] or 0) >= 99.0 for p in timed),
                          "one_core_free": cores <= (os.cpu_count() or 2) - 1.0}}
    return report


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--hosts", type=Path, default=ROOT / "hosts.yaml")
    ap.add_argument("--host", default=None)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--warmup", type=float, default=5.0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    say = (lambda *a: None) if args.json else (lambda *a: print(*a, file=sys.stderr, flush=True))
    report = measure(args.hosts, args.host, args.seconds, args.warmup, say)
    print(json.dumps(report, indent=None if args.json else 1))
    return 0 if all(report["targets"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
