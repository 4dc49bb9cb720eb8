#!/usr/bin/env python3
"""Benchmark of the dsim bus on one machine, against plain zenoh put/subscribe of the same bytes.

    python tools/bench_bus.py --json [--n 8] [--seconds 5] [--rate 1000] [--repeat K [--pause S]]

One zenoh router (started here, loopback only) and, one phase after another, each on its own session name:
ring (N workers, each with a dsim bus and, on the same zenoh session, the plain-zenoh baseline; the two take
turns in short slots, all workers switching together), sync50 (50 scalars at --rate), idle. With
--repeat K, all of it K times: each run's headline figures, their medians and ranges, and in how many runs
each of the issue's targets was met; --pause S idles S seconds before each run after the first, so that a run
does not start under the load average the last one left (on the 2-core VM a run leaves it at 6-8).
Workers are subprocesses of this script (hidden --worker role); they meet the parent through files
(ready-NAME, start, NAME.json/NAME.npz) in a temporary folder. Progress goes to stderr.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import itertools
import json
import os
import platform
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from pathlib import Path
from typing import Any, Callable

import numpy as np
import zenoh

from dsim import codec
from dsim.bus import Bus, Peer, RxStats, zenoh_config
from dsim.rate import RateLoop
from dsim.runtime import Process, freeze_setup, tune_timing
from dsim.spec import Var

READY_TIMEOUT = 30.0  # s for a worker to see its peer and get the start signal
PRE_PERIOD = 0.01  # s between writes before the measurement, and the polling interval of every wait
START_LEAD = 0.3  # s from the start signal to the start of the measurement
DRAIN = 0.3  # s a ring worker keeps receiving after its window
SYNC50_ROUNDS = 5  # sync50 steps taken in turn this many times
RING_ROUNDS = 5  # rounds of the ring's two modes, each round one slot of each
EXIT_TIMEOUT = 20.0  # s a worker has, after its window, to exit before it is killed
STALE_NS = 10_000_000  # a state input that got no newer value for this long counts as a stale gap
HEAD = struct.Struct("<qq")  # baseline payload prefix: sent t_ns, frame seq

Arrays = dict[str, np.ndarray]


# ---------------------------------------------------------------------------------------------- shared helpers
def peer_settings(a: argparse.Namespace) -> dict[str, Any]:
    """A worker's zenoh settings: a peer on loopback, connected to the bench's router, with --zenoh-extra."""
    return {"mode": "peer", "listen": ["tcp/127.0.0.1:0"], "connect": [a.router], "extra": zenoh_extra(a)}


def zenoh_extra(a: argparse.Namespace) -> dict[str, Any]:
    """--zenoh-extra: zenoh config paths and values (hosts.yaml's zenoh.extra) for every participant."""
    try:
        extra = json.loads(a.zenoh_extra)
    except json.JSONDecodeError as exc:
        raise SystemExit(f"--zenoh-extra {a.zenoh_extra!r} is not JSON: {exc}") from None
    if not isinstance(extra, dict):
        raise SystemExit(f"--zenoh-extra {a.zenoh_extra!r}: expected a JSON object of zenoh config paths to values")
    return extra


def sleep_until(t_wall: float) -> None:
    """Sleep until a wall-clock time (time.time() seconds); at once if it is past."""
    time.sleep(max(0.0, t_wall - time.time()))


def dist_us(ns: np.ndarray) -> dict[str, float | int | None]:
    """p50/p99/p99.9/max in µs of samples given in ns."""
    if not len(ns):
        return {"p50": None, "p99": None, "p99_9": None, "max": None, "samples": 0}
    p50, p99, p999 = np.percentile(ns, [50, 99, 99.9]) / 1e3
    return {"p50": round(float(p50), 1), "p99": round(float(p99), 1), "p99_9": round(float(p999), 1),
            "max": round(float(np.max(ns)) / 1e3, 1), "samples": int(len(ns))}


class Sync:
    """One worker's side of the file handshake: touch ready-NAME, read `start` (a wall-clock time written by
    the parent), write NAME.npz then NAME.json (renamed into place, so the parent never reads half a file)."""

    def __init__(self, folder: Path, name: str) -> None:
        self.folder, self.name = folder, name

    def ready(self) -> None:
        (self.folder / f"ready-{self.name}").touch()

    def start_time(self) -> float | None:
        try:
            return float((self.folder / "start").read_text())
        except (FileNotFoundError, ValueError):
            return None

    def result(self, data: dict[str, Any], **arrays: np.ndarray) -> None:
        np.savez(self.folder / f"{self.name}.npz", **arrays)
        tmp = self.folder / f"{self.name}.json.tmp"
        tmp.write_text(json.dumps(data))
        tmp.rename(self.folder / f"{self.name}.json")


def start_after(sync: Sync, tick: Callable[[], bool]) -> float:
    """Call tick() every PRE_PERIOD; once it returns True (the peer is seen) say ready, and keep ticking until
    the parent's start time, which is returned. Bounded by READY_TIMEOUT."""
    deadline = time.monotonic() + READY_TIMEOUT
    seen = False
    while time.monotonic() < deadline:
        if tick() and not seen:
            seen = True
            sync.ready()
        t0 = sync.start_time() if seen else None
        if t0 is not None and time.time() >= t0 - PRE_PERIOD:
            return t0
        time.sleep(PRE_PERIOD)
    raise TimeoutError(f"{sync.name}: {'no start signal' if seen else 'peer not seen'} within {READY_TIMEOUT:.0f} s")


MARK_CLOCKS = ("wall", "cpu", "main", "ns")  # a slot mark's clocks; its other entries are counts
Slot = tuple[str, dict[str, Any], np.ndarray, list[int]]  # step name, stats, lateness (ns), wall window [t0, t1) ns


def interleaved_loop(rate: float, slot_s: float, steps: dict[str, Callable[[], Any]], order: list[str],
                     counters: Callable[[], dict[str, int]] = dict) -> list[Slot]:
    """The steps in turn on one RateLoop: slot i runs steps[order[i]] for the ticks of grid index
    [i·n, (i+1)·n), n = round(slot_s·rate), so processes that started together switch together. Per slot: CPU %
    of one core (the process's, and of it the loop's own thread's: the rest is zenoh's threads and the bus's), the
    ticks, in `counts` the overruns, skipped ticks and growth of each of counters(), every tick's lateness as
    RateLoop.wait() measured it (read from its ring buffer after each tick, so none is overwritten) and the slot's
    wall window."""
    per_slot = max(1, round(slot_s * rate))
    loop = RateLoop(rate)
    slots: list[Slot] = []
    slot, late, start = -1, [], {}

    def mark() -> dict[str, Any]:
        return {"wall": time.perf_counter(), "cpu": time.process_time(), "main": time.thread_time(),
                "ns": time.time_ns(), "overruns": loop.overruns, "skipped": loop.skipped, **counters()}

    while True:
        loop.wait()
        i = (loop.k - 1) // per_slot  # the grid index, not the ticks run: a skipped tick does not shift the slots
        if i != slot:
            end = mark()
            if slot >= 0:
                wall, cpu, main = (end[k] - start[k] for k in ("wall", "cpu", "main"))
                stats = {"cpu_pct": round(100.0 * cpu / wall, 2), "cpu_s": cpu, "wall_s": wall,
                         "cpu_main_pct": round(100.0 * main / wall, 2), "main_cpu_s": main,
                         "cpu_us_per_tick": round(1e6 * cpu / max(1, len(late)), 1), "ticks": len(late),
                         "slot": slot, "counts": {k: end[k] - start[k] for k in end if k not in MARK_CLOCKS}}
                slots.append((order[slot], stats, np.asarray(late) * 1e9, [start["ns"], end["ns"]]))
            if i >= len(order):
                return slots
            slot, late, start = i, [], end
        late.append(loop.lateness[(loop.ticks - 1) % loop.window])
        steps[order[i]]()
        loop.step_done()


def turns(names: tuple[str, ...], rounds: int, mirrored: bool = False) -> list[str]:
    """The slot order of `rounds` rounds of the names; mirrored, every other round reversed (A B, B A, A B, ...),
    so that a drift of the machine over the rounds weighs on each name alike."""
    return [n for k in range(rounds) for n in (names[::-1] if mirrored and k % 2 else names)]


def pooled(slots: list[Slot]) -> dict[str, Any]:
    """One step's slots as one window: CPU over their summed time, every tick's lateness, and the slots'
    wall-clock windows (ns), by which a reader's samples are told apart."""
    cpu, wall = sum(s["cpu_s"] for _, s, _, _ in slots), sum(s["wall_s"] for _, s, _, _ in slots)
    main = sum(s["main_cpu_s"] for _, s, _, _ in slots)
    ticks = sum(s["ticks"] for _, s, _, _ in slots)
    return {"cpu_pct": round(100.0 * cpu / wall, 2), "cpu_main_pct": round(100.0 * main / wall, 2),
            "cpu_pct_rounds": [s["cpu_pct"] for _, s, _, _ in slots],
            "cpu_us_per_tick": round(1e6 * cpu / max(1, ticks), 1), "ticks": ticks,
            **{k: sum(s["counts"][k] for _, s, _, _ in slots) for k in slots[0][1]["counts"]},
            "lateness_us": dist_us(np.concatenate([late for _, _, late, _ in slots])),
            "windows_ns": [w for _, _, _, w in slots]}


class Runs:
    """The sequence numbers seen, as contiguous runs [first, last]."""

    def __init__(self) -> None:
        self.runs: list[list[int]] = []
        self.out_of_order = 0

    def add(self, seq: int) -> None:
        if self.runs and seq <= self.runs[-1][1]:
            self.out_of_order += 1
        elif self.runs and seq == self.runs[-1][1] + 1:
            self.runs[-1][1] = seq
        else:
            self.runs.append([seq, seq])


def overlap(runs: list[list[int]], first: int, last: int) -> int:
    """How many seqs of [first, last] the runs hold."""
    return sum(max(0, min(b, last) - max(a, first) + 1) for a, b in runs)


def gaps(runs: list[list[int]]) -> int:
    """How many seqs are missing between the runs."""
    return sum(b[0] - a[1] - 1 for a, b in zip(runs, runs[1:]))


# ---------------------------------------------------------------------------------------------- worker roles
class RecordingBus(Bus):
    """A Bus that, while `recording`, notes for each live frame of `source` the moment its values are readable (the
    frame callback, Bus._frame_callback's, has stored them and returned), with the moment it entered the
    callback, the last live frame's header t_ns and `state`'s table row then; `frames()` makes the figures of
    them afterwards. The note is a tuple appended, no more Python on zenoh's thread than the baseline's
    callback runs."""

    def __init__(self, *args: Any, source: str, state: str, **kw: Any) -> None:
        super().__init__(*args, **kw)
        self.source, self.state = source, state
        self.recording = False
        self.marks: list[tuple[int, int, int, int, int]] = []  # entered, readable, header t_ns, state t_ns, seq

    def _frame_callback(self, peer: Peer) -> Callable[[zenoh.Sample], None]:
        inner = super()._frame_callback(peer)
        if peer.process != self.source:
            return inner
        live, table, state, marks, clock = memoryview(self.rx.live), self._table, self.state, self.marks, time.time_ns

        def on_frame(sample: zenoh.Sample) -> None:
            entered, frames = clock(), live[RxStats.FRAMES]
            inner(sample)
            now = clock()
            if self.recording and live[RxStats.FRAMES] != frames:  # a live frame (RxStats counts them), not a blob
                row = table.get(state)
                marks.append((entered, now, live[RxStats.LAST_T], *(row[1:3] if row else (0, 0))))

        return on_frame

    def frames(self) -> tuple[dict[str, int], Arrays]:
        """Of the live frames noted: readable − header t_ns (`lat`), the header t_ns (`sent`), readable −
        entry into the callback (`rx_path`: dsim's own share of the latency), and of those that brought a new
        value of `state` readable − its t_ns (`lat_write`); the state's seq skips and its stale gaps: no newer
        value for more than STALE_NS beyond the writer's own pause between the two writes (in the ring it pauses
        through the baseline's slots)."""
        m = np.asarray(self.marks, np.int64).reshape(-1, 5)
        new = m[(m[:, 4] != 0) & (np.diff(m[:, 4], prepend=0) != 0)]
        step, idle = np.diff(new[:, 4]), np.diff(new[:, 1]) - np.diff(new[:, 3])
        return ({"state_skips": int(np.sum(step > 1)), "state_skipped": int(np.sum(step[step > 1] - 1)),
                 "stale_gaps": int(np.sum(idle > STALE_NS))},
                {"lat": m[:, 1] - m[:, 2], "sent": m[:, 2], "rx_path": m[:, 1] - m[:, 0],
                 "lat_write": new[:, 1] - new[:, 3]})


class RingDsim:
    """Ring worker on the dsim bus: owns wI.state (12) and wI.stream (3), reads those of w(I+1)."""

    def __init__(self, a: argparse.Namespace) -> None:
        me, nb = f"w{a.index}", f"w{(a.index + 1) % a.n}"
        self.names = (f"{me}.state", f"{me}.stream")
        self.nb_state, self.nb_stream = f"{nb}.state", f"{nb}.stream"
        self.bus = RecordingBus(a.session, me, zenoh_settings=peer_settings(a), source=nb,
                                state=self.nb_state, inputs=[self.nb_state, self.nb_stream],
                                outputs=[Var(self.names[0], shape=(12,)), Var(self.names[1], shape=(3,), kind="stream")])
        self.state, self.stream = np.zeros(12), np.zeros(3)
        self.runs = Runs()
        self.seq = self.deferred = self.first = self.tx0 = 0

    def open(self) -> None:
        self.bus.open()

    def close(self) -> None:
        self.bus.close()

    def tick(self) -> bool:
        self.state[0] = self.stream[0] = self.state[0] + 1.0
        before = self.bus.tx_frames
        self.seq = self.bus.write_many({self.names[0]: self.state, self.names[1]: self.stream})[1]
        self.bus.end_step()
        self.deferred += self.bus.tx_frames == before
        self.bus.read(self.nb_state)
        self.poll()
        return bool(self.runs.runs)

    def poll(self) -> None:
        for s in self.bus.take(self.nb_stream):
            self.runs.add(s.seq)

    def begin(self) -> None:
        self.bus.recording = True
        self.first, self.deferred, self.tx0 = self.seq + 1, 0, self.bus.tx_frames

    def end(self) -> None:
        self.bus.recording = False

    def results(self) -> tuple[dict[str, Any], Arrays]:
        b = self.bus
        state, arrays = b.frames()
        return ({"sent": [self.first, self.seq], "runs": self.runs.runs, "out_of_order": self.runs.out_of_order,
                 "tx_frames": b.tx_frames - self.tx0, "deferred": self.deferred,
                 "bus_rx_lost": b.rx.lost, "bus_rx_repairs": getattr(b.rx, "repairs", None),
                 "rx_rejected": b.rx.rejected, **state}, arrays)


class RingZenoh:
    """Baseline ring worker on a zenoh session it is given (the dsim worker's own): plain put/subscribe (DATA_HIGH,
    DROP, like Bus) of the exact frame dsim would send for the same two writes, packed each tick with the current
    t_ns, prefixed by HEAD (t_ns, seq)."""

    def __init__(self, a: argparse.Namespace, z: zenoh.Session) -> None:
        self.me, nb = f"w{a.index}", f"w{(a.index + 1) % a.n}"
        self.key, self.nb_key = f"bench/{a.session}/{self.me}", f"bench/{a.session}/{nb}"
        self.z = z
        self.incarnation = time.time_ns()
        self.state, self.stream = np.zeros(12), np.zeros(3)
        self.runs = Runs()
        self.lat: list[int] = []
        self.sent: list[int] = []
        self.recording = False
        self.seq = self.first = 0

    def open(self) -> None:
        self.pub = self.z.declare_publisher(self.key, priority=zenoh.Priority.DATA_HIGH,
                                            congestion_control=zenoh.CongestionControl.DROP)
        # the same callback mode as dsim's frame subscribers (on zenoh's receiving thread), for a fair baseline
        self.sub = self.z.declare_subscriber(self.nb_key, zenoh.handlers.Callback(self.on_sample, indirect=False))

    def close(self) -> None:
        self.sub.undeclare()
        self.pub.undeclare()

    def on_sample(self, sample: zenoh.Sample) -> None:
        t_ns, seq = HEAD.unpack_from(sample.payload.to_bytes())
        now = time.time_ns()
        self.runs.add(seq)
        if self.recording:
            self.lat.append(now - t_ns)
            self.sent.append(t_ns)

    def tick(self) -> bool:
        self.seq += 1
        self.state[0] = self.stream[0] = self.state[0] + 1.0
        ws, wt = codec.wire(self.state), codec.wire(self.stream)
        t = time.time_ns()
        entries = [(f"{self.me}.state", self.seq, t, ws), (f"{self.me}.stream", self.seq, t, wt)]
        self.pub.put(HEAD.pack(t, self.seq) + codec.encode_frame(self.me, self.incarnation, self.seq, t, 0, entries))
        return bool(self.runs.runs)

    def poll(self) -> None:
        """Samples arrive on zenoh's callback thread: nothing to do here."""

    def begin(self) -> None:
        self.recording, self.first = True, self.seq + 1

    def end(self) -> None:
        self.recording = False

    def results(self) -> tuple[dict[str, Any], Arrays]:
        return ({"sent": [self.first, self.seq], "runs": self.runs.runs, "out_of_order": self.runs.out_of_order},
                {"lat": np.asarray(self.lat), "sent": np.asarray(self.sent)})


RING_MODES = ("zenoh", "dsim")


def ring_worker(a: argparse.Namespace, sync: Sync) -> int:
    """Meet the ring on dsim and on plain zenoh (one zenoh session), then from the common start (worker I offset
    by I/(N·rate)) tick --seconds of each, the two taking turns in RING_ROUNDS mirrored rounds; drain, report both."""
    tune_timing()
    d = RingDsim(a)
    d.open()
    z = RingZenoh(a, d.bus.z)
    z.open()
    freeze_setup()
    try:
        def both() -> bool:
            seen = d.tick()
            return z.tick() and seen

        t0 = start_after(sync, both)
        sleep_until(t0 + a.index / (a.n * a.rate))
        d.begin()
        z.begin()
        slots = interleaved_loop(a.rate, a.seconds / RING_ROUNDS, {"dsim": d.tick, "zenoh": z.tick},
                                 turns(RING_MODES, RING_ROUNDS, mirrored=True))
        d.end()
        z.end()
        drain_end = time.monotonic() + DRAIN
        while time.monotonic() < drain_end:
            d.poll()
            time.sleep(PRE_PERIOD)
        data: dict[str, Any] = {"windows_ns": [[stats["slot"], name, *window] for name, stats, _, window in slots]}
        arrays: Arrays = {}
        for name, w in (("dsim", d), ("zenoh", z)):
            mine = [s for s in slots if s[0] == name]
            stats, samples = w.results()
            data[name] = {**pooled(mine), **stats}
            arrays.update({f"{name}_{k}": v for k, v in samples.items()},
                          **{f"{name}_late": np.concatenate([late for _, _, late, _ in mine])})
        sync.result(data, **arrays)
    finally:
        z.close()
        d.close()
    return 0


SYNC50_NAMES = tuple(f"s50w.x{k:02d}" for k in range(50))
# each value's offset from the tick's base, as a float: a float + int add converts the int first (~170
# instructions a value against ~20: docs/performance.md, "The bench's own loop"), work of no process's sync
SYNC50_OFFSETS = tuple(float(k) for k in range(50))


def sync50_steps(bus: Bus, put: Callable[[bytes], Any], end_step: Callable[[], None]) -> dict[str, Callable[[], Any]]:
    """The sync50 writer's steps on `bus` (its outputs SYNC50_NAMES), each changing all 50 values: `write` (50
    bus.write) and `write_many` (one bus.write_many), each then end_step(); `plain_zenoh`, the baseline: the same
    values, the entries write_many would send and codec.encode_frame of them, given to put."""
    counter = itertools.count()

    def each() -> None:
        v = float(next(counter))
        for n, o in zip(SYNC50_NAMES, SYNC50_OFFSETS):
            bus.write(n, v + o)
        end_step()

    def many() -> bool:
        v = float(next(counter))
        bus.write_many({n: v + o for n, o in zip(SYNC50_NAMES, SYNC50_OFFSETS)})
        end_step()
        return True

    def plain() -> None:
        v, k = float(next(counter)), next(counter)
        values = {n: v + o for n, o in zip(SYNC50_NAMES, SYNC50_OFFSETS)}
        t = time.time_ns()
        put(codec.encode_frame("s50w", bus.incarnation, k, t, 0, [(n, k, t, x) for n, x in values.items()]))

    return {"write": each, "write_many": many, "plain_zenoh": plain}


def sync50_writer(a: argparse.Namespace, sync: Sync) -> int:
    """50 float64 scalars, all changed every tick: 50 × write, write_many, and the baseline (the frame write_many
    would send, encoded and put with plain zenoh), --seconds/2 each, taken in turn in SYNC50_ROUNDS rounds so that
    the machine's drift over the phase weighs on all three alike."""
    bus = Bus(a.session, "s50w", zenoh_settings=peer_settings(a), outputs=[Var(n) for n in SYNC50_NAMES])
    tune_timing()
    bus.open()
    zpub = bus.z.declare_publisher(f"bench/{a.session}/s50z", priority=zenoh.Priority.DATA_HIGH,
                                   congestion_control=zenoh.CongestionControl.DROP)
    freeze_setup()
    try:
        steps = sync50_steps(bus, zpub.put, bus.end_step)
        sleep_until(start_after(sync, steps["write_many"]))
        slots = interleaved_loop(a.rate, a.seconds / 2 / SYNC50_ROUNDS, steps, turns(tuple(steps), SYNC50_ROUNDS),
                                 counters=lambda: {"tx_frames": bus.tx_frames})
        sync.result({label: pooled([s for s in slots if s[0] == label]) for label in steps})
    finally:
        bus.close()
    return 0


def sync50_reader(a: argparse.Namespace, sync: Sync) -> int:
    """Subscribed to s50w.*, doing nothing else: records when each frame became readable."""
    bus = RecordingBus(a.session, "s50r", zenoh_settings=peer_settings(a), inputs=["s50w.*"],
                       source="s50w", state="s50w.x00")
    tune_timing()
    bus.open()
    # the baseline window's frames must go somewhere, as dsim's do: zenoh sends only to matching subscribers
    plain = bus.z.declare_subscriber(f"bench/{a.session}/s50z",
                                     zenoh.handlers.Callback(lambda s: s.payload.to_bytes(), indirect=False))
    freeze_setup()
    try:
        t0 = start_after(sync, lambda: bus.rx.frames > 0)
        sleep_until(t0)
        bus.recording = True
        w0, c0 = time.perf_counter(), time.process_time()
        sleep_until(t0 + 1.5 * a.seconds)  # the writer's three steps, in turn
        cpu = 100.0 * (time.process_time() - c0) / (time.perf_counter() - w0)
        time.sleep(DRAIN)
        bus.recording = False
        plain.undeclare()
        _, frames = bus.frames()
        sync.result({"cpu_pct": round(cpu, 2), "frames": len(frames["lat"]),
                     "rx_rejected": bus.rx.rejected},
                    lat=frames["lat"], sent=frames["sent"])
    finally:
        bus.close()
    return 0


class IdleSource(Process):
    """A 10 Hz process whose step writes nothing (its one variable is written once, at setup)."""

    rate = 10.0
    outputs = (Var("idle10.x"),)

    def setup(self) -> None:
        self.write("idle10.x", 0.0)


class IdleSink(Process):
    """An event-driven process (rate None) whose one input, idle10.x, never changes."""

    inputs = ("idle10.x",)


def idle_worker(a: argparse.Namespace, sync: Sync) -> int:
    """Process.serve() in the main thread; a thread measures the CPU % of the whole process, then stops it."""
    cls, name = (IdleSource, "idle10") if a.worker == "idle-source" else (IdleSink, "idleev")
    bus = Bus(a.session, name, zenoh_settings=peer_settings(a), outputs=cls.variables(name, {}),
              inputs=cls.inputs)
    proc = cls(name, bus)

    def ready() -> bool:
        return proc.state == "running" and (cls is IdleSource or bus.read("idle10.x") is not None)

    def measure() -> None:
        try:
            sleep_until(start_after(sync, ready))
            steps, rx, tx = proc.health(0.0)["steps"], bus.rx.frames, bus.tx_frames
            w0, c0 = time.perf_counter(), time.process_time()
            time.sleep(a.seconds)
            cpu = 100.0 * (time.process_time() - c0) / (time.perf_counter() - w0)
            sync.result({"cpu_pct": round(cpu, 3), "steps": proc.health(0.0)["steps"] - steps,
                         "rx_frames": bus.rx.frames - rx, "tx_frames": bus.tx_frames - tx})
        except Exception:  # noqa: BLE001 - reported on stderr; the missing result fails the phase
            traceback.print_exc()
        finally:
            proc.stop()

    threading.Thread(target=measure, name="bench-measure", daemon=True).start()
    return proc.serve()


ROLES: dict[str, Callable[[argparse.Namespace, Sync], int]] = {
    "ring": ring_worker, "sync50-writer": sync50_writer,
    "sync50-reader": sync50_reader, "idle-source": idle_worker, "idle-sink": idle_worker,
}


def worker_main(a: argparse.Namespace) -> int:
    """Run one worker role; its exit code tells the parent whether its result can be trusted."""
    signal.alarm(int(READY_TIMEOUT + 2 * a.seconds + EXIT_TIMEOUT + 30))  # last resort: the kernel ends us
    try:
        return ROLES[a.worker](a, Sync(Path(a.dir), f"{a.worker}-{a.index}"))
    except KeyboardInterrupt:  # Ctrl-C reaches the whole process group: the parent reports it
        return 130
    except Exception:  # noqa: BLE001 - the parent sees the exit code and the traceback on stderr
        traceback.print_exc()
        return 1


# ---------------------------------------------------------------------------------------------- parent
def progress(msg: str) -> None:
    """A progress line on stderr (stdout holds only the report)."""
    print(f"[bench] {msg}", file=sys.stderr, flush=True)


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stop_all(procs: list[subprocess.Popen]) -> None:
    """Terminate the workers still running, then kill those that do not exit within 3 s."""
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout=3)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def run_phase(label: str, roles: list[tuple[str, int]], common: list[str], window: float
              ) -> tuple[float, list[tuple[dict[str, Any], Arrays]]]:
    """Start the workers, wait until all are ready, write the start time, collect the results (roles order)."""
    folder = Path(tempfile.mkdtemp(prefix=f"bench-{label}-"))
    names = [f"{role}-{i}" for role, i in roles]
    procs: list[subprocess.Popen] = []
    try:
        for role, i in roles:
            procs.append(subprocess.Popen([sys.executable, __file__, "--worker", role, "--index", str(i),
                                           "--dir", str(folder), *common], stdout=sys.stderr))
        deadline = time.monotonic() + READY_TIMEOUT + 10.0
        while not all((folder / f"ready-{n}").exists() for n in names):
            if any(p.poll() is not None for p in procs):
                raise RuntimeError(f"{label}: a worker exited before it was ready")
            if time.monotonic() > deadline:
                raise TimeoutError(f"{label}: workers not ready within {READY_TIMEOUT + 10:.0f} s")
            time.sleep(PRE_PERIOD)
        t0 = time.time() + START_LEAD
        (folder / "start.tmp").write_text(repr(t0))
        (folder / "start.tmp").rename(folder / "start")
        progress(f"{label}: {len(procs)} workers ready, measuring {window:g} s")
        for p in procs:
            p.wait(timeout=max(1.0, t0 + window + EXIT_TIMEOUT - time.time()))
        failed = [n for n, p in zip(names, procs) if p.returncode != 0 or not (folder / f"{n}.json").exists()]
        if failed:
            raise RuntimeError(f"{label}: {', '.join(failed)} failed")
        return t0, [(json.loads((folder / f"{n}.json").read_text()), dict(np.load(folder / f"{n}.npz")))
                    for n in names]
    finally:
        stop_all(procs)
        shutil.rmtree(folder, ignore_errors=True)


def ring_summary(results: list[tuple[dict[str, Any], Arrays]]) -> dict[str, Any]:
    """One mode of the ring, pooled over its workers: worker I read the stream of worker (I+1) % N."""
    sent = received = 0
    for i, (d, _) in enumerate(results):
        first, last = results[(i + 1) % len(results)][0]["sent"]
        sent += last - first + 1
        received += overlap(d["runs"], first, last)
    cpus = [d["cpu_pct"] for d, _ in results]
    per_tick = [d["cpu_us_per_tick"] for d, _ in results]
    out: dict[str, Any] = {
        "latency_us": dist_us(np.concatenate([a["lat"] for _, a in results])),
        "tick_lateness_us": dist_us(np.concatenate([a["late"] for _, a in results])),
        "cpu_pct": {"median": round(float(np.median(cpus)), 2), "max": round(max(cpus), 2)},
        "cpu_us_per_tick": {"median": round(float(np.median(per_tick)), 1), "max": max(per_tick)},
        "stream": {"sent": sent, "received": received, "lost": sent - received,
                   "seq_gaps_whole_run": sum(gaps(d["runs"]) for d, _ in results),
                   "out_of_order": sum(d["out_of_order"] for d, _ in results)},
        "ticks": sum(d["ticks"] for d, _ in results), "overruns": sum(d["overruns"] for d, _ in results),
        "skipped_ticks": sum(d["skipped"] for d, _ in results), "cpu_main_pct_median":
        round(float(np.median([d["cpu_main_pct"] for d, _ in results])), 2),
        "per_worker": [{"cpu_pct": d["cpu_pct"], **{f"latency_{k}_us": v for k, v in dist_us(a["lat"]).items()
                                                     if k in ("p50", "p99")},
                        "lateness_p99_us": dist_us(a["late"])["p99"]} for d, a in results],
    }
    if "lat_write" in results[0][1]:
        out["write_to_readable_latency_us"] = dist_us(np.concatenate([a["lat_write"] for _, a in results]))
        out["receive_path_us"] = dist_us(np.concatenate([a["rx_path"] for _, a in results]))
        for key in ("tx_frames", "deferred", "bus_rx_lost", "bus_rx_repairs", "rx_rejected"):
            values = [d[key] for d, _ in results]
            out[key] = None if None in values else sum(values)
        out["state"] = {k: sum(d[k] for d, _ in results) for k in ("state_skips", "state_skipped", "stale_gaps")}
    return out


def machine() -> dict[str, Any]:
    """CPU count and model, load average, platform, versions of python, zenoh, numpy, msgpack; dsim's hot paths."""
    cpuinfo = Path("/proc/cpuinfo")
    lines = cpuinfo.read_text().splitlines() if cpuinfo.exists() else []
    model = next((line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")), "")
    return {"nproc": os.cpu_count(), "cpus_usable": len(os.sched_getaffinity(0)), "cpu": model,
            "loadavg_at_start": [round(x, 2) for x in os.getloadavg()], "platform": platform.platform(),
            "python": platform.python_version(),
            "dsim_hot_paths": "C (dsim/_wire.c)" if codec.native is not None else "Python (DSIM_PURE_PYTHON or not built)",
            "zenoh_runtime": os.environ.get("ZENOH_RUNTIME"),  # zenoh's threads, if set (docs/performance.md)
            **{pkg: importlib.metadata.version(pkg) for pkg in ("eclipse-zenoh", "numpy", "msgpack")}}


NOTES = [
    "All processes on 127.0.0.1: one zenoh router started by the bench; workers are zenoh peers connected to it "
    "(listen tcp/127.0.0.1:0, multicast scouting off). Every worker applies what Process.serve() does (1 ns "
    "timer slack, sys.setswitchinterval(1 ms), and after opening gc.collect() and gc.freeze()) and runs a dsim "
    "RateLoop (sleep only, no spin). Every process inherits the bench's environment, ZENOH_RUNTIME included "
    "(machine.zenoh_runtime).",
    "Ring: each worker process has one dsim Bus and, on that Bus's own zenoh session, the baseline's plain "
    "publisher and subscriber: the comparison is of the same processes, sessions and zenoh threads. The two "
    "modes take turns in ring_rounds mirrored rounds (zenoh, dsim | dsim, zenoh | ...), each slot ring_slot_s "
    "long, on one RateLoop whose grid index picks the slot, so all workers switch together; a mode's figures "
    "pool its slots. ratio_p50_by_round: each round's dsim p50 over its zenoh p50, of the frames sent in the "
    "round's two slots (by the sender's slot windows), the slots of a round being side by side in time. Workers "
    "start together from a common wall-clock time, worker I offset by I/(N*rate) so that the ticks are spread "
    "over the period.",
    "Ring, dsim: worker I owns wI.state (float64 (12,), state) and wI.stream (float64 (3,), stream) and reads "
    "those of worker (I+1)%N. Each tick of a dsim slot: one bus.write_many of both, bus.end_step(), bus.read of "
    "the neighbour's state, bus.take of its stream.",
    "dsim latency = time.time_ns() just after the neighbour's frame callback returned (Bus._frame_callback's, "
    "wrapped by a subclass: the frame is stored, the lock released) minus the frame header t_ns set in the "
    "writer's Bus.end_step (RxStats.live keeps the last one); every live frame of the neighbour during the dsim "
    "slots is kept. The wrapper only appends a tuple of those times and the state's table row (the figures are "
    "made after the window), about the Python the baseline's callback runs. write_to_readable_latency_us uses "
    "the state entry's t_ns (set in write_many) instead, so it also includes validation and any deferral by the "
    "rate limit. receive_path_us is the part spent in dsim on the receiving side: from entering the frame "
    "callback (zenoh's callback) to the same readable moment (decode, checks against the specs, store).",
    "Baseline (the ring's zenoh slots): per tick, codec.wire of both arrays, then t=time.time_ns(), "
    "codec.encode_frame of the same entries dsim would send (same byte length), put(16-byte prefix (t, seq) + "
    "frame) on a publisher with DATA_HIGH/DROP; latency = time.time_ns() in the subscriber callback after "
    "payload.to_bytes() and unpacking the prefix (no frame decode); the callback runs on zenoh's receiving "
    "thread (indirect=False), as dsim's do.",
    "Stream loss: seq runs of everything bus.take() returned over the worker's whole life (pre-phase, window, "
    f"{DRAIN} s drain). stream.lost = samples of the writer's window never taken; seq_gaps_whole_run = gaps between "
    "the runs. bus_rx_lost is Bus.rx.lost.",
    "State: state is latest-value, so a skipped seq is not an error by itself. state_skips = received frames "
    "whose state seq was more than previous+1 (state_skipped = seqs skipped); stale_gaps = arrivals more than "
    "10 ms after the previous state arrival beyond the writer's own pause between the two writes, i.e. a "
    "reader's state went without any newer value for >10 ms while the writer was writing. deferred = end_step "
    "calls that did not send at once (tx_frames did not grow), so the flusher thread sent them later.",
    "bus_rx_repairs is Bus.rx.repairs (None if this Bus has no such counter): stream gap repairs, each a meta "
    "and a snapshot query to the owner during which its live frames are held, then merged with the snapshot in "
    "seq order.",
    "Tick lateness: RateLoop.lateness of every tick (read after each wait, so the 4096 ring buffer never wraps "
    "unread). CPU %: time.process_time() delta / wall delta over a step's slots, all threads of the process; "
    "cpu_us_per_tick = that CPU time / ticks run, which stays meaningful when the machine is saturated (then "
    "CPU % is capped by what the scheduler gives and ticks get skipped).",
    "sync50: one writer process owning 50 float64 scalars (state), all changed every tick at --rate, in three "
    "steps of --seconds/2 each (on one RateLoop, as the ring's modes): 50 bus.write calls + end_step; one "
    "bus.write_many of 50 + end_step; and, as the baseline, building the same 50 values and putting the frame "
    "write_many would send (codec.encode_frame of the same entries) with a plain zenoh publisher "
    "(DATA_HIGH/DROP) to a plain subscriber in the reader. The steps take turns in SYNC50_ROUNDS rounds "
    "(cpu_pct over all of a step's rounds, cpu_pct_rounds each; cpu_main_pct the loop's own thread, by "
    "time.thread_time(): the rest is zenoh's threads and the bus's); one reader process subscribed to s50w.* "
    "does nothing else (its cpu_pct is over all three steps).",
    "idle: two dsim.runtime.Process subclasses run through Process.serve() (health thread included, it writes "
    "<name>.health every 0.5 s): idle10 at 10 Hz whose step writes nothing, and idleev, event-driven (rate "
    "None), whose input idle10.x never changes; CPU % of each whole process over the window.",
]


def round_ratios(ring: list[tuple[dict[str, Any], Arrays]]) -> list[float | None]:
    """Each round's p50 ratio, dsim over plain zenoh: of each mode, the latencies of the frames sent within
    that round's slot of the mode, by every worker's neighbour (whose slot windows the sent times are put in)."""
    slots: dict[int, tuple[str, list[np.ndarray]]] = {}
    for i, (_, arr) in enumerate(ring):
        for j, name, t0, t1 in ring[(i + 1) % len(ring)][0]["windows_ns"]:
            sent = arr[f"{name}_sent"]
            slots.setdefault(j, (name, []))[1].append(arr[f"{name}_lat"][(sent >= t0) & (sent < t1)])
    p50 = {j: (name, float(np.median(x)) if len(x := np.concatenate(parts)) else None)
           for j, (name, parts) in slots.items()}
    ratios = []
    for k in range(RING_ROUNDS):
        by = dict(p50[j] for j in (2 * k, 2 * k + 1) if j in p50)
        ratios.append(round(by["dsim"] / by["zenoh"], 3) if by.get("dsim") and by.get("zenoh") else None)
    return ratios


def summarise(a: argparse.Namespace, info: dict[str, Any], ring: list[tuple[dict[str, Any], Arrays]],
              s50: tuple[float, list], idle: list, wall: float) -> dict[str, Any]:
    """The report: every phase summarised, the issue's targets and whether they are met, and the notes."""
    mode = {m: ring_summary([(d[m], {k[len(m) + 1:]: v for k, v in arr.items() if k.startswith(f"{m}_")})
                             for d, arr in ring]) for m in RING_MODES}
    dsim, baseline = mode["dsim"], mode["zenoh"]
    ratio = (round(dsim["latency_us"]["p50"] / baseline["latency_us"]["p50"], 3)
             if dsim["latency_us"]["p50"] and baseline["latency_us"]["p50"] else None)
    by_round = round_ratios(ring)

    _, ((writer, _), (reader, arr)) = s50

    def within(windows: list[list[int]]) -> np.ndarray:
        return np.logical_or.reduce([(arr["sent"] >= w0) & (arr["sent"] < w1) for w0, w1 in windows])

    sync50 = {label: {**writer[label], "reader_latency_us": dist_us(arr["lat"][within(writer[label]["windows_ns"])])}
              for label in ("write", "write_many")}
    sync50["plain_zenoh"] = writer["plain_zenoh"]
    sync50["reader"] = reader
    idle_out = {"idle10_10hz": idle[0][0], "idleev_event_driven": idle[1][0]}

    targets = {"latency_p50_vs_baseline_max": 1.3, "latency_p99_us_max": 1000, "lost_stream_samples": 0,
               "tick_lateness_p99_us_max": 300, "sync50_cpu_pct_max": 12, "idle_cpu_pct_max": 1}
    passed = {
        "latency_p50": ratio is not None and ratio <= targets["latency_p50_vs_baseline_max"],
        "latency_p99": dsim["latency_us"]["p99"] is not None and dsim["latency_us"]["p99"] <= 1000,
        "no_lost_stream": dsim["stream"]["lost"] == 0 and dsim["stream"]["seq_gaps_whole_run"] == 0
        and dsim["bus_rx_lost"] == 0,
        "tick_lateness_p99": dsim["tick_lateness_us"]["p99"] <= 300,
        "sync50_cpu_write": sync50["write"]["cpu_pct"] <= 12,
        "sync50_cpu_write_many": sync50["write_many"]["cpu_pct"] <= 12,
        "idle_cpu": max(v["cpu_pct"] for v in idle_out.values()) <= 1,
    }
    passed["all"] = all(passed.values())
    return {"machine": {**info, "loadavg_at_end": [round(x, 2) for x in os.getloadavg()]},
            "config": {"n": a.n, "seconds": a.seconds, "rate_hz": a.rate, "zenoh_extra": zenoh_extra(a),
                       "wall_s": round(wall, 1),
                       "order": ["ring: dsim and plain zenoh in turn", "sync50", "idle"],
                       "ring_rounds": RING_ROUNDS, "ring_slot_s": a.seconds / RING_ROUNDS},
            "ring": {"dsim": dsim, "baseline": baseline, "ratio_p50_dsim_over_baseline": ratio,
                     "ratio_p50_by_round": by_round},
            "sync50": sync50, "idle": idle_out, "targets": targets, "pass": passed, "notes": NOTES}


def headline(r: dict[str, Any]) -> dict[str, Any]:
    """One run's figures that the issue's targets are about, flat."""
    d, b, s = r["ring"]["dsim"], r["ring"]["baseline"], r["sync50"]
    rounds = [x for x in r["ring"]["ratio_p50_by_round"] if x is not None]
    return {"ring_ratio_p50": r["ring"]["ratio_p50_dsim_over_baseline"],
            "ring_ratio_p50_rounds_median": float(np.median(rounds)) if rounds else None,
            "ring_dsim_p50_us": d["latency_us"]["p50"], "ring_dsim_p99_us": d["latency_us"]["p99"],
            "ring_baseline_p50_us": b["latency_us"]["p50"], "ring_baseline_p99_us": b["latency_us"]["p99"],
            "ring_dsim_lateness_p99_us": d["tick_lateness_us"]["p99"],
            "ring_baseline_lateness_p99_us": b["tick_lateness_us"]["p99"],
            "ring_dsim_cpu_us_per_tick": d["cpu_us_per_tick"]["median"],
            "ring_baseline_cpu_us_per_tick": b["cpu_us_per_tick"]["median"],
            "stream_lost": d["stream"]["lost"] + d["stream"]["seq_gaps_whole_run"] + d["bus_rx_lost"],
            "sync50_write_cpu_pct": s["write"]["cpu_pct"], "sync50_write_many_cpu_pct": s["write_many"]["cpu_pct"],
            "sync50_plain_zenoh_cpu_pct": s["plain_zenoh"]["cpu_pct"],
            "idle_cpu_pct": max(v["cpu_pct"] for v in r["idle"].values()),
            "loadavg_at_start": r["machine"]["loadavg_at_start"][0]}


def repeated(runs: list[dict[str, Any]], pause: float = 0.0) -> dict[str, Any]:
    """--repeat: every run's headline, their medians and ranges, and in how many runs each target was met.
    Each run is whole (its own rings, baselines and sync50 rounds), so a run's ratios stay within one run."""
    heads = [headline(r) for r in runs]
    spread = {k: {"median": float(np.median(v)), "min": min(v), "max": max(v)}
              for k in heads[0] if None not in (v := [h[k] for h in heads])}
    return {"machine": {**runs[0]["machine"], "loadavg_at_end": runs[-1]["machine"]["loadavg_at_end"]},
            "config": {**runs[0]["config"], "repeat": len(runs), "pause_s": pause,
                       "wall_s": round(sum(r["config"]["wall_s"] for r in runs), 1)},
            "runs": heads, "summary": spread, "targets": runs[0]["targets"],
            "passed_in": {k: sum(r["pass"][k] for r in runs) for k in runs[0]["pass"]},
            "pass": {k: [r["pass"][k] for r in runs] for k in runs[0]["pass"]}, "notes": NOTES}


def print_text(r: dict[str, Any]) -> None:
    """A few lines of headline figures, without --json."""
    d, b = r["ring"]["dsim"], r["ring"]["baseline"]
    print(f"ring latency µs  dsim {d['latency_us']}\n                 zenoh {b['latency_us']}")
    print(f"ratio p50 {r['ring']['ratio_p50_dsim_over_baseline']} (by round {r['ring']['ratio_p50_by_round']})  "
          f"tick lateness µs {d['tick_lateness_us']}")
    print(f"cpu % dsim {d['cpu_pct']} zenoh {b['cpu_pct']}  cpu µs/tick dsim {d['cpu_us_per_tick']} "
          f"zenoh {b['cpu_us_per_tick']}  stream {d['stream']}")
    print(f"sync50 cpu % write {r['sync50']['write']['cpu_pct']} write_many {r['sync50']['write_many']['cpu_pct']} "
          f"plain zenoh {r['sync50']['plain_zenoh']['cpu_pct']}  "
          f"idle cpu % {[v['cpu_pct'] for v in r['idle'].values()]}")
    print(f"pass {r['pass']}")


def one_run(a: argparse.Namespace, router_ep: str, tag: str) -> dict[str, Any]:
    """Every phase once, on sessions named after `tag`: summarise's report."""
    start, info = time.monotonic(), machine()

    def common(session: str, seconds: float) -> list[str]:
        return ["--n", str(a.n), "--router", router_ep, "--session", f"b{os.getpid()}{tag}{session}",
                "--seconds", repr(seconds), "--rate", repr(a.rate), "--zenoh-extra", a.zenoh_extra]

    ring = run_phase("ring", [("ring", i) for i in range(a.n)], common("r", a.seconds), 2 * a.seconds + DRAIN)[1]
    s50 = run_phase("sync50", [("sync50-writer", 0), ("sync50-reader", 0)], common("s", a.seconds),
                    1.5 * a.seconds + DRAIN)
    idle_s = max(2.0, a.seconds / 2)
    idle = run_phase("idle", [("idle-source", 0), ("idle-sink", 0)], common("i", idle_s), idle_s)[1]
    return summarise(a, info, ring, s50, idle, time.monotonic() - start)


def main(argv: list[str] | None = None) -> int:
    """The parent (no --worker): router, phases, report; or one worker (--worker ROLE)."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    ap.add_argument("--n", type=int, default=8, help="ring workers (>= 2)")
    ap.add_argument("--seconds", type=float, default=5.0, help="measured seconds of each ring and sync50 phase")
    ap.add_argument("--rate", type=float, default=1000.0, help="tick rate (Hz) of the ring and sync50 writers")
    ap.add_argument("--zenoh-extra", default="{}", metavar="JSON",
                    help="zenoh config paths and values for the router and every worker, dsim's and the baseline's "
                         "alike (hosts.yaml's zenoh.extra), e.g. "
                         "'{\"transport/unicast/lowlatency\": true, \"transport/unicast/qos/enabled\": false}'")
    ap.add_argument("--repeat", type=int, default=1, metavar="K",
                    help="run every phase K times, one whole run after another, and report each run's headline "
                         "figures, their medians and in how many runs each target was met (default 1: one full report)")
    ap.add_argument("--pause", type=float, default=0.0, metavar="S",
                    help="with --repeat, seconds to idle before each run after the first (default 0)")
    ap.add_argument("--worker", choices=sorted(ROLES), help=argparse.SUPPRESS)
    ap.add_argument("--index", type=int, default=0, help=argparse.SUPPRESS)
    for hidden in ("--router", "--session", "--dir"):
        ap.add_argument(hidden, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.worker:
        return worker_main(a)
    if a.n < 2 or a.seconds <= 0 or a.rate <= 0 or a.repeat < 1 or a.pause < 0:
        ap.error("--n must be >= 2, --seconds and --rate > 0, --repeat >= 1, --pause >= 0")

    router_ep = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(zenoh_config({"mode": "router", "listen": [router_ep], "extra": zenoh_extra(a)}))
    progress(f"router on {router_ep}")
    runs = []
    try:
        for rep in range(a.repeat):
            if rep and a.pause:
                progress(f"idle {a.pause:g} s (loadavg {os.getloadavg()[0]:.2f})")
                time.sleep(a.pause)
            if a.repeat > 1:
                progress(f"run {rep + 1} of {a.repeat}")
            runs.append(one_run(a, router_ep, f"k{rep}"))
    except KeyboardInterrupt:
        progress("interrupted")
        return 130
    finally:
        router.close()
    result = runs[0] if a.repeat == 1 else repeated(runs, a.pause)
    if a.repeat > 1 and not a.json:
        for k, v in result["summary"].items():
            print(f"{k:32} median {v['median']:>9g}  [{v['min']:g} .. {v['max']:g}]")
        print(f"targets met in runs of {a.repeat}: {result['passed_in']}")
        return 0
    if a.json:
        print(json.dumps(result, indent=1))
    else:
        print_text(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
