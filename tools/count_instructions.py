#!/usr/bin/env python3
"""Instructions a tick of the 50-variable writer costs, by callgrind: load-independent, unlike CPU %.

    python tools/count_instructions.py [--ticks 1000] [--json]

bench_bus's sync50 steps (`bench_bus.sync50_steps`) without zenoh, on a Bus (not opened) of 50 float64 state
outputs whose publisher is a no-op: `write` (50 Bus.write + end_step), `write_many` (one Bus.write_many of 50 +
end_step) and `plain_zenoh` (the baseline: the same 50 values, their entries and codec.encode_frame of them,
put). `ring`: a bench_bus ring worker's tick, both ends in one process: the write_many of its (12,) state and
(3,) stream and end_step, the frame handed by the publisher to a reading bus's frame callback (as zenoh's
thread would), and that bus's read of the state and take of the stream. Each step runs twice under `valgrind --tool=callgrind` with PYTHONHASHSEED=0, with 200 warm-up ticks and
then 0 or --ticks ticks; the difference over --ticks is one tick's instructions, the interpreter's start and
imports cancelled.
Needs valgrind (e.g. `apt install valgrind`)."""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any, Callable

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

STEPS = ("write", "write_many", "plain_zenoh", "ring")
WARM_UP = 200


class Pub:
    """A frame publisher without zenoh: put(payload) is `deliver`, or sends nothing."""

    def __init__(self, deliver: Callable[[bytes], None] | None = None) -> None:
        if deliver is not None:
            self.put = deliver  # type: ignore[method-assign]

    def put(self, payload: bytes) -> None:
        """The frame goes nowhere."""


class Payload:
    """A zenoh sample's payload (ZBytes): to_bytes() is the frame."""

    __slots__ = ("frame",)

    def __init__(self, frame: bytes) -> None:
        self.frame = frame

    def to_bytes(self) -> bytes:
        return self.frame


class Sample:
    """What the frame callback reads of a zenoh sample: its payload. Not its own payload, as it once was: that
    made each tick's sample a reference cycle, which only the collector freed (~1k instructions a tick)."""

    __slots__ = ("payload",)

    def __init__(self, frame: bytes) -> None:
        self.payload = Payload(frame)


def ring_tick(end_step: Callable[[Any], None]) -> tuple[Callable[[], None], Callable[[], int]]:
    """bench_bus.RingDsim's tick, its neighbour's frames coming from a writer in this process; and how many
    of the neighbour's stream samples the reader took."""
    import numpy as np

    from dsim.bus import Bus, Peer
    from dsim.spec import Var

    outputs = [Var("w1.state", shape=(12,)), Var("w1.stream", shape=(3,), kind="stream")]
    writer = Bus("count", "w1", outputs=outputs)
    reader = Bus("count", "w0", inputs=["w1.state", "w1.stream"])
    peer = Peer("w1", incarnation=writer.incarnation, specs={v.name: v for v in outputs},
                streams=frozenset({"w1.stream"}))
    peer.plans = reader._plans(peer.specs)
    reader._peers["w1"] = peer
    callback = reader._frame_callback(peer)
    writer._pub = Pub(lambda payload: callback(Sample(payload)))
    state, stream = np.zeros(12), np.zeros(3)
    taken = [0]

    def tick() -> None:
        state[0] = stream[0] = state[0] + 1.0
        writer.write_many({"w1.state": state, "w1.stream": stream})
        end_step(writer)
        reader.read("w1.state")
        taken[0] += len(reader.take("w1.stream"))

    return tick, lambda: taken[0]


def child(step: str, ticks: int) -> None:
    """Run one step's ticks (under callgrind): bench_bus's own sync50 steps, or a ring tick."""
    from dsim.bus import Bus
    from dsim.runtime import freeze_setup
    from dsim.spec import Var
    from tools.bench_bus import SYNC50_NAMES, sync50_steps

    def end_step(bus: Bus) -> None:
        bus._budget, bus._budget_t = 2.0, -1e9  # the rate budget always allows a frame: one per tick
        bus.end_step()

    taken = None
    if step == "ring":
        tick, taken = ring_tick(end_step)
    else:
        bus = Bus("count", "s50w", outputs=[Var(n) for n in SYNC50_NAMES])
        bus._pub = Pub()
        tick = sync50_steps(bus, bus._pub.put, lambda: end_step(bus))[step]
    freeze_setup()  # as Process.serve does after setup: no collection walks the imports' objects again
    for _ in range(WARM_UP + ticks):
        tick()
    if taken is not None and taken() != WARM_UP + ticks:  # each tick's sample, or the count is of something else
        raise SystemExit(f"ring: the reader took {taken()} of {WARM_UP + ticks} stream samples")


def count(step: str, ticks: int) -> int:
    """callgrind's instruction total of one child run."""
    out = subprocess.run(["valgrind", "--tool=callgrind", "--callgrind-out-file=/dev/null", sys.executable,
                          __file__, "--child", step, str(ticks)], capture_output=True, text=True,
                         env={**os.environ, "PYTHONHASHSEED": "0", "OPENBLAS_NUM_THREADS": "1"})
    m = re.search(r"Collected : (\d+)", out.stderr)
    if out.returncode != 0 or m is None:
        raise RuntimeError(f"callgrind of {step} failed (rc {out.returncode}):\n{out.stderr[-2000:]}")
    return int(m.group(1))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ticks", type=int, default=1000, help="ticks counted (default 1000)")
    ap.add_argument("--steps", nargs="+", choices=STEPS, default=list(STEPS))
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--child", nargs=2, metavar=("STEP", "TICKS"), help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        child(a.child[0], int(a.child[1]))
        return 0
    if shutil.which("valgrind") is None:
        print("count_instructions: valgrind is not installed (apt install valgrind)", file=sys.stderr)
        return 2
    if a.ticks < 1:
        print(f"count_instructions: --ticks {a.ticks} must be >= 1", file=sys.stderr)
        return 2
    from dsim import codec
    per_tick = {}
    for step in a.steps:
        if not a.json:
            print(f"{step} ...", file=sys.stderr, flush=True)
        per_tick[step] = round((count(step, a.ticks) - count(step, 0)) / a.ticks)
    result = {"instructions_per_tick": per_tick, "ticks": a.ticks,
              "dsim_hot_paths": "Python" if codec.native is None else "C (dsim/_wire.c)"}
    print(json.dumps(result) if a.json else "\n".join(f"{k:16} {v:>8}" for k, v in per_tick.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
