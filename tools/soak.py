#!/usr/bin/env python3
"""Soak the simulated rig: run it for a long time and print, as JSON, what wears: missed ticks per process,
its receive latency percentiles, and memory growth.

    python tools/soak.py --minutes 30 [--hosts hosts.yaml] [--interval 10] [--warmup 20]

Every non-job process of one host runs under `dsim up` on a fresh session (tools/bench_rig.py). After the
warm-up, every `--interval` seconds each process's health (`<p>.health`: steps, overruns, skipped ticks,
the latency of the frames it received) and its resident memory (/proc/<pid>/status VmRSS) are read.
Per process: missed ticks (skipped, never run) and late ones (overruns) as a share of its ticks; its CPU
(all threads, % of one core, from /proc/<pid>/stat); the median of its rx latency p50 readings and the
largest p99; the garbage collector's collections in the window and its longest pause; RSS after the warm-up, at the end, and the growth between, with the slope of a line through
the readings (a leak shows as a steady slope, a one-off allocation does not). Targets (issue 8): < 0.1 %
missed ticks, < 10 % memory growth.

The machine's floor, in the same run: beside the rig, for each rate and real-time priority of its timed
processes, an empty RateLoop (`floor`; per process `floor_missed_pct`, `floor_late_pct`). A virtual machine
whose vCPUs stall now and then for milliseconds makes even that loop miss ticks; what a process misses above
its floor is its own.
"""

from __future__ import annotations

import argparse
import gc
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

from bench_rig import cpu_s, running_rig  # noqa: E402

from dsim.cli import health  # noqa: E402
from dsim.config import load  # noqa: E402
from dsim.rate import RateLoop, lower_timer_slack, realtime  # noqa: E402


def process_pids(bus, names: list[str]) -> dict[str, int]:
    """name -> pid of each process, from its meta (the fork server's children carry its command line)."""
    peers = bus.peers()
    return {n: int(peers[n].meta["pid"]) for n in names if n in peers and "pid" in peers[n].meta}


def rss_kb(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return None


def summarise(readings: list[dict], t: list[float]) -> dict:
    """Per-process figures from the readings ({name: {health..., rss_kb}} at times t)."""
    out = {}
    for n in readings[0]:
        hs = [r[n] for r in readings]
        a, b = hs[0], hs[-1]
        steps = b.get("steps", 0) - a.get("steps", 0)
        skipped = b.get("skipped", 0) - a.get("skipped", 0)
        late = b.get("overruns", 0) - a.get("overruns", 0)
        ticks = steps + skipped
        rss = np.array([h["rss_kb"] for h in hs if h.get("rss_kb")], float)
        tt = np.array([ti for ti, h in zip(t, hs) if h.get("rss_kb")], float)
        timed = bool(b.get("target_hz")) and ticks > 0
        cpu = [(ti, h["cpu_s"]) for ti, h in zip(t, hs) if h.get("cpu_s") is not None]
        p50 = [h["rx_latency_p50_us"] for h in hs if h.get("rx_latency_p50_us")]
        p99 = [h["rx_latency_p99_us"] for h in hs if h.get("rx_latency_p99_us")]
        out[n] = {
            "target_hz": b.get("target_hz", 0.0), "ticks": ticks if timed else None,
            "missed_pct": round(100.0 * skipped / ticks, 4) if timed else None,
            "late_pct": round(100.0 * late / ticks, 4) if timed else None,
            "rx_latency_p50_us_median": round(float(np.median(p50)), 1) if p50 else None,
            "rx_latency_p99_us_max": round(float(np.max(p99)), 1) if p99 else None,
            "cpu_pct": round(100.0 * (cpu[-1][1] - cpu[0][1]) / (cpu[-1][0] - cpu[0][0]), 1)
            if len(cpu) > 1 and cpu[-1][0] > cpu[0][0] else None,
            "rss_mb_start": round(rss[0] / 1024, 1) if len(rss) else None,
            "rss_mb_end": round(rss[-1] / 1024, 1) if len(rss) else None,
            "rss_growth_pct": round(100.0 * (rss[-1] / rss[0] - 1), 2) if len(rss) else None,
            "rss_slope_mb_per_h": round(float(np.polyfit(tt, rss, 1)[0]) * 3600 / 1024, 2) if len(rss) > 2 else None,
            "gc_collections": b.get("gc_collections", 0) - a.get("gc_collections", 0),
            "gc_pause_max_ms": b.get("gc_pause_max_ms"),  # since the process started
            "state": b.get("state"), "last_error": b.get("last_error") or None,
        }
    return out


def probe(rate: float, priority: int, seconds: float) -> dict:
    """An empty RateLoop at `rate` (SCHED_FIFO `priority`, 0: normal): the ticks this machine misses and is late
    for with no work at all, at the same time as the rig, its floor for a loop of that rate and priority."""
    if priority and not realtime(priority):
        return {"rate_hz": rate, "realtime": priority, "error": "SCHED_FIFO needs root or CAP_SYS_NICE"}
    lower_timer_slack()
    gc.freeze()
    loop = RateLoop(rate)
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        loop.wait()
        loop.step_done()
    ticks = loop.ticks + loop.skipped
    return {"rate_hz": rate, "realtime": priority, "ticks": ticks, "missed_pct": round(100.0 * loop.skipped / ticks, 4),
            "late_pct": round(100.0 * loop.overruns / ticks, 4), "late_p99_us": round(loop.stats()["late_p99_us"], 1)}


def start_probes(kinds: set[tuple[float, int]], seconds: float) -> dict[tuple[float, int], subprocess.Popen]:
    return {k: subprocess.Popen([sys.executable, __file__, "--probe", str(k[0]), str(k[1]), str(seconds)],
                                stdout=subprocess.PIPE, text=True) for k in sorted(kinds)}


def probe_results(probes: dict[tuple[float, int], subprocess.Popen], timeout: float) -> dict[tuple[float, int], dict]:
    out = {}
    for k, pr in probes.items():
        try:
            text, _ = pr.communicate(timeout=timeout)
            out[k] = json.loads(text)
        except (subprocess.TimeoutExpired, json.JSONDecodeError):
            pr.kill()
            out[k] = {"rate_hz": k[0], "realtime": k[1], "error": "the probe gave no result"}
    return out


def main(argv: list[str] | None = None) -> int:
    if argv is None and sys.argv[1:2] == ["--probe"]:  # a floor probe (start_probes): RATE PRIORITY SECONDS
        rate, priority, seconds = sys.argv[2:5]
        print(json.dumps(probe(float(rate), int(priority), float(seconds))))
        return 0
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hosts", type=Path, default=ROOT / "hosts.yaml")
    ap.add_argument("--host", default=None)
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--interval", type=float, default=10.0, help="seconds between readings")
    ap.add_argument("--warmup", type=float, default=20.0, help="seconds before the first reading")
    ap.add_argument("--no-floor", action="store_true", help="no empty loops beside the rig (see probe())")
    a = ap.parse_args(argv)
    if not (a.minutes > 0 and a.interval > 0 and a.warmup >= 0):
        ap.error("--minutes and --interval must be > 0, --warmup >= 0")
    say = lambda *m: print("[soak]", *m, file=sys.stderr, flush=True)  # noqa: E731
    readings, t = [], []
    with running_rig(a.hosts, a.host, say) as (up, bus, names):
        say(f"all running; warm-up {a.warmup:g} s")
        time.sleep(a.warmup)
        pids = process_pids(bus, names)
        cfg = load(a.hosts)
        kind = {n: (float(h["target_hz"]), cfg.process(n).realtime) for n in names  # timed ones: (rate, priority)
                if (h := health(bus, n)).get("target_hz")}
        probes = {} if a.no_floor else start_probes(set(kind.values()), 60.0 * a.minutes)
        t0 = time.monotonic()
        end = t0 + 60.0 * a.minutes
        while True:
            now = time.monotonic()
            readings.append({n: {**health(bus, n), "rss_kb": rss_kb(pids[n]) if n in pids else None,
                                 "cpu_s": cpu_s(pids[n]) if n in pids else None}
                             for n in names})
            t.append(now - t0)
            if now >= end:
                break
            say(f"{(now - t0) / 60:.1f} of {a.minutes:g} min")
            time.sleep(min(a.interval, max(0.0, end - time.monotonic())))
    floor = probe_results(probes, timeout=30.0)
    procs = summarise(readings, t)
    for n, p in procs.items():
        f = floor.get(kind.get(n), {})
        if p["missed_pct"] is not None and "missed_pct" in f:
            p["floor_missed_pct"], p["floor_late_pct"] = f["missed_pct"], f["late_pct"]
    timed = [p for p in procs.values() if p["missed_pct"] is not None]
    grown = [p for p in procs.values() if p["rss_growth_pct"] is not None]
    report = {"minutes": round(t[-1] / 60, 2), "readings": len(readings),
              "cpu_cores": round(sum(p["cpu_pct"] or 0.0 for p in procs.values()) / 100, 2), "processes": procs,
              "floor": list(floor.values()),
              "targets": {"missed_lt_0.1pct": all(p["missed_pct"] < 0.1 for p in timed),
                          "memory_growth_lt_10pct": all(p["rss_growth_pct"] < 10 for p in grown)}}
    print(json.dumps(report, indent=1))
    return 0 if all(report["targets"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
