"""What a received sample costs zenoh's threads, with and without dsim's two settings of them.

One publisher process puts --size bytes at --rate to one subscriber process whose callback (on zenoh's thread,
as dsim's frame callbacks run) counts them. The subscriber reads the CPU of each of its threads from
/proc/self/task/*/schedstat over --seconds, and the figure is the CPU of all its threads but the main one,
per sample. Four variants, each in fresh processes (zenoh reads ZENOH_RUNTIME once, when it starts), taken in
turn for --rounds rounds:
  neither       zenoh's default runtimes (ZENOH_RUNTIME="(rx: (worker_threads: 2))"), no thread state kept
  kept          the callback calls dsim._wire.keep_thread_state(), as dsim's receiver does
  handover      dsim.bus.ZENOH_RUNTIME (acc and net handed over to rx)
  both          what dsim does
Prints one JSON object. Linux only (thread CPU from /proc)."""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import zenoh  # noqa: E402

from dsim import codec  # noqa: E402
from dsim.bus import ZENOH_RUNTIME, zenoh_config  # noqa: E402
from dsim.rate import RateLoop  # noqa: E402
from tools.bench_bus import free_port  # noqa: E402

DEFAULT_RUNTIMES = "(rx: (worker_threads: 2))"  # zenoh's own default, spelt out: an unset one dsim would set
VARIANTS = {"neither": (False, False), "kept": (True, False), "handover": (False, True), "both": (True, True)}
WAIT_S = 20.0


def thread_cpu_ns() -> dict[str, int]:
    """CPU time (ns) of each thread of this process, by thread id and name."""
    out = {}
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/comm") as f:
                name = f.read().strip()
            with open(f"/proc/self/task/{tid}/schedstat") as f:
                out[f"{name}/{tid}"] = int(f.read().split()[0])
        except (OSError, ValueError, IndexError):  # a thread that ended meanwhile
            continue
    return out


def subscriber(a: argparse.Namespace) -> int:
    """Count samples on zenoh's thread; once --warmup arrived, measure --seconds; print the figures."""
    if a.keep and (codec.native is None or not hasattr(codec.native, "keep_thread_state")):
        raise SystemExit("zenoh_threads: --keep needs dsim._wire built")
    count = [0]

    def on_sample(sample: zenoh.Sample) -> None:
        if a.keep:
            codec.native.keep_thread_state()
        sample.payload.to_bytes()
        count[0] += 1

    z = zenoh.open(zenoh_config({"mode": "peer", "listen": ["tcp/127.0.0.1:0"], "connect": [a.router]}))
    try:
        z.declare_subscriber(a.key, zenoh.handlers.Callback(on_sample, indirect=False))
        print("ready", flush=True)
        deadline = time.monotonic() + WAIT_S
        while count[0] < a.warmup:
            if time.monotonic() > deadline:
                raise SystemExit(f"zenoh_threads: {count[0]} of {a.warmup} warm-up samples within {WAIT_S:.0f} s")
            time.sleep(0.01)
        main = f"{threading.current_thread().native_id}"
        before, n0 = thread_cpu_ns(), count[0]
        time.sleep(a.seconds)
        after, n = thread_cpu_ns(), count[0] - n0
        per = {}
        for k, v in after.items():
            if not k.endswith(f"/{main}") and v > before.get(k, v):
                name = k.split("/")[0]
                per[name] = per.get(name, 0) + v - before.get(k, v)
        print(json.dumps({"samples": n, "us_per_sample": round(sum(per.values()) / max(1, n) / 1e3, 1),
                          "by_thread": {k: round(v / max(1, n) / 1e3, 1) for k, v in sorted(per.items())},
                          "zenoh_runtime": os.environ.get("ZENOH_RUNTIME")}), flush=True)
    finally:
        z.close()
    return 0


def publisher(a: argparse.Namespace) -> int:
    """Put --size bytes at --rate until stdin closes."""
    z = zenoh.open(zenoh_config({"mode": "peer", "listen": ["tcp/127.0.0.1:0"], "connect": [a.router]}))
    stop = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
    try:
        pub = z.declare_publisher(a.key, priority=zenoh.Priority.DATA_HIGH,
                                  congestion_control=zenoh.CongestionControl.DROP)
        payload, loop = bytes(a.size), RateLoop(a.rate)
        while not stop.is_set():
            loop.wait()
            pub.put(payload)
    finally:
        z.close()
    return 0


def one(a: argparse.Namespace, variant: str, k: int) -> dict:
    """One variant in fresh subscriber and publisher processes."""
    keep, handover = VARIANTS[variant]
    env = {**os.environ, "ZENOH_RUNTIME": ZENOH_RUNTIME if handover else DEFAULT_RUNTIMES}
    common = ["--router", a.router, "--key", f"zt/{os.getpid()}/{k}", "--size", str(a.size), "--rate", str(a.rate),
              "--seconds", str(a.seconds), "--warmup", str(a.warmup)]
    sub = subprocess.Popen([sys.executable, __file__, "--role", "subscriber", *common, *(["--keep"] if keep else [])],
                           stdout=subprocess.PIPE, text=True, env=env)
    pub = None
    try:
        if sub.stdout.readline().strip() != "ready":
            raise SystemExit(f"zenoh_threads: the {variant} subscriber did not start")
        pub = subprocess.Popen([sys.executable, __file__, "--role", "publisher", *common], stdin=subprocess.PIPE,
                               env=env)
        out, _ = sub.communicate(timeout=WAIT_S + a.seconds + 10)
        if sub.returncode != 0:
            raise SystemExit(f"zenoh_threads: the {variant} subscriber failed (rc {sub.returncode})")
        return json.loads(out.strip().splitlines()[-1])
    finally:
        if pub is not None:
            pub.stdin.close()
            pub.wait(timeout=10)
        if sub.poll() is None:
            sub.kill()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=3, help="rounds of the four variants in turn (default 3)")
    ap.add_argument("--seconds", type=float, default=3.0, help="measured seconds of each variant (default 3)")
    ap.add_argument("--rate", type=float, default=1000.0, help="samples per second (default 1000)")
    ap.add_argument("--size", type=int, default=1300, help="sample bytes (default 1300: a ring frame's order)")
    ap.add_argument("--warmup", type=int, default=500, help="samples before the window (default 500)")
    ap.add_argument("--role", choices=("subscriber", "publisher"), help=argparse.SUPPRESS)
    ap.add_argument("--keep", action="store_true", help=argparse.SUPPRESS)
    for hidden in ("--router", "--key"):
        ap.add_argument(hidden, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.role:
        return subscriber(a) if a.role == "subscriber" else publisher(a)
    if not sys.platform.startswith("linux"):
        print("zenoh_threads: thread CPU is read from /proc: Linux only", file=sys.stderr)
        return 2
    if a.rounds < 1 or a.seconds <= 0 or a.rate <= 0 or a.size < 1 or a.warmup < 1:
        ap.error("--rounds, --size and --warmup must be >= 1, --seconds and --rate > 0")
    a.router = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(zenoh_config({"mode": "router", "listen": [a.router]}))
    runs: dict[str, list[dict]] = {v: [] for v in VARIANTS}
    try:
        for r in range(a.rounds):
            for k, variant in enumerate(VARIANTS):
                print(f"[zenoh_threads] round {r + 1} of {a.rounds}: {variant}", file=sys.stderr, flush=True)
                runs[variant].append(one(a, variant, r * len(VARIANTS) + k))
    finally:
        router.close()
    print(json.dumps({"rate_hz": a.rate, "size_bytes": a.size, "seconds": a.seconds, "loadavg": os.getloadavg(),
                      "us_per_sample": {v: {"median": statistics.median(x["us_per_sample"] for x in rs),
                                            "runs": [x["us_per_sample"] for x in rs]} for v, rs in runs.items()},
                      "runs": runs}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
