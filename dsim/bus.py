"""The shared-variable bus of one process: local table, sync engine, discovery, set/meta/snapshot.

Writes go to the local table at once and are marked for the next frame. `end_step()` sends one
frame with every change since the last one, right away while the rate budget (a token bucket of
about one frame per sync period) allows, else from the flusher thread as soon as it does.
Receivers decode on zenoh's receiving thread (bounded work: decode, validate, store) and never
block readers; discovery, snapshot and repair queries run on a worker thread.
"""

from __future__ import annotations

import fnmatch
import json
import logging
import os
import queue
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from functools import partial
from math import isfinite
from typing import Any, Callable, Iterable, NamedTuple

import numpy as np
import zenoh

from . import codec, keys
from .codec import FULL, FrameError
from .rate import p50_p99
from .spec import INT64, NoAnswer, Var, VarError

log = logging.getLogger("dsim.bus")

QUERY_TIMEOUT = 2.0
PENDING_FRAMES = 2000  # frames held per peer while its spec is being fetched
DISCOVERY_RETRY_S, DISCOVERY_RETRIES = 0.2, 50  # a meta query nobody answered yet is asked again, for ~10 s
BURST = 2.0  # frames the sync engine may send back to back before the rate limit applies
HEADROOM = 1.25  # the limit is 1.25 frames per sync period on average


class Sample(NamedTuple):
    """A value in the local table with its write time (ns since the epoch) and sequence number, and when
    its owner last sent or confirmed it (`rx_ns`, this machine's monotonic clock)."""

    value: Any
    t_ns: int
    seq: int
    incarnation: int = 0
    rx_ns: int = 0

    @property
    def age(self) -> float:
        """Seconds since the owner wrote the value (the writer's clock)."""
        return (time.time_ns() - self.t_ns) * 1e-9

    @property
    def silence(self) -> float:
        """Seconds since the owner last sent or confirmed this value (`Bus.confirm`), by this machine's clock:
        what an actuator watches to know its command is still meant, whatever the clocks of other hosts say."""
        return (time.monotonic_ns() - self.rx_ns) * 1e-9


@dataclass
class Peer:
    """What this process knows about another process of the session."""

    process: str
    host: str = ""
    alive: bool = True
    incarnation: int = -1
    specs: dict[str, Var] = field(default_factory=dict)
    streams: frozenset[str] = frozenset()  # its stream variables that this process reads
    plans: dict[str, tuple | None] | None = None  # for dsim._wire.apply: name -> Var.wire_plan, None if not read here
    names: list[str] = field(default_factory=list)  # for dsim._wire.apply: its frames' entry names by position
    meta: dict[str, Any] = field(default_factory=dict)
    subscribed: bool = False
    syncing: bool = False  # snapshot in flight: hold live frames so that everything applies in order
    pending: deque = field(default_factory=lambda: deque(maxlen=PENDING_FRAMES))
    retries: int = 0  # meta queries in a row that nobody answered


# zenoh's acceptor and network runtimes handed over to its receiving one. By default each runtime has its own
# threads, and a link's socket is registered with the runtime that opened or accepted it: every frame read
# then wakes a thread of acc or net, which wakes an rx thread to read it. Handed over, the rx thread that
# polls the socket reads it (docs/performance.md, "zenoh's threads": 15-30 us of CPU less a received frame at 1 kHz).
ZENOH_RUNTIME = "(acc: (handover: rx), net: (handover: rx))"


def zenoh_config(settings: dict[str, Any]) -> zenoh.Config:
    """A zenoh.Config from dsim's settings: mode, connect, listen, multicast, extra (json5 paths). Before the
    process's first session, also zenoh's runtimes (ZENOH_RUNTIME, unless the environment sets its own)."""
    os.environ.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME)
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(settings.get("mode", "peer")))
    if settings.get("connect"):
        cfg.insert_json5("connect/endpoints", json.dumps(list(settings["connect"])))
    cfg.insert_json5("listen/endpoints", json.dumps(list(settings.get("listen") or [])))
    cfg.insert_json5("scouting/multicast/enabled", json.dumps(bool(settings.get("multicast", False))))
    for path, value in (settings.get("extra") or {}).items():
        cfg.insert_json5(path, json.dumps(value))
    return cfg


class RxStats:
    """Counters of what this process received, for its health variable."""

    FRAMES, NOTED, CHANGES, LAST_T, RING = range(5)  # the slots of `live`; its ring of latencies starts at RING

    def __init__(self, window: int = 4096) -> None:
        self.rejected = 0
        self.lost = 0  # stream samples missing even after a repair
        self.repairs = 0  # gaps repaired from the owner's stream history
        self.last_error = ""
        # live frames stored, latencies noted, stores that changed the table (Bus.wait_change), the header time
        # of the last live frame, then the ring of the last `window` transit latencies (ns): dsim._wire.apply
        # notes its frames here itself
        self.live = np.zeros(self.RING + window, np.int64)

    @property
    def frames(self) -> int:
        return int(self.live[self.FRAMES])

    def note(self, frame_t_ns: int | None, changed: bool) -> None:
        """What dsim._wire.apply notes of the frames it stores, for those of the Python path (frame_t_ns: the
        header time of a live frame; None for merged catch-ups, which carry no transit time)."""
        live = self.live
        if frame_t_ns is not None:
            live[self.FRAMES] += 1
            live[self.RING + live[self.NOTED] % (len(live) - self.RING)] = time.time_ns() - frame_t_ns
            live[self.NOTED] += 1
            live[self.LAST_T] = frame_t_ns
        live[self.CHANGES] += changed

    def latency_us(self) -> tuple[float, float]:
        n = min(int(self.live[self.NOTED]), len(self.live) - self.RING)
        if not n:
            return (float("nan"), float("nan"))
        p50, p99 = p50_p99(self.live[self.RING:self.RING + n])
        return p50 / 1e3, p99 / 1e3


# Sample(*row) without the Python-level __new__ of a NamedTuple (dsim._wire's, else tuple.__new__'s)
_sample = partial(tuple.__new__, Sample) if codec.native is None else codec.native.tuple_of(Sample)


def _merge(frames: list[codec.Frame]) -> list:
    """The entries of a snapshot and of the frames held meanwhile as one list: each seq of each
    variable once, oldest first, so that nothing is skipped as older than the snapshot."""
    samples: dict[str, dict[int, list]] = {}
    for f in frames:
        for e in f.entries:
            samples.setdefault(e[0], {})[e[1]] = e
    out = []
    for by_seq in samples.values():
        out += [by_seq[k] for k in sorted(by_seq)]
    return out


class _SendState:
    """A bus's send state without dsim._wire: the next frame's entries, the rate limit's token bucket, the
    frame counter and the publisher. With it built they are the fields of the bus's C writer, whose end_step
    reads and sets them without a Python-level call."""

    def __init__(self) -> None:
        self.pending: dict[str, tuple] = {}
        self.stream_list: list[tuple] = []
        self.blobs: dict[str, tuple] = {}
        self.budget, self.budget_t = BURST, 0.0
        self.flush_at: float | None = None
        self.frame_seq = self.tx_frames = 0
        self.pub: Any = None


def _send_field(name: str, doc: str) -> property:
    """A Bus attribute kept in its send state (Bus._tx)."""
    return property(lambda bus: getattr(bus._tx, name), lambda bus, value: setattr(bus._tx, name, value), doc=doc)


class Bus:
    """One process's view of a dsim session."""

    _pending_state = _send_field("pending", "the next frame's state entries (name -> entry, or a C write's row)")
    _pending_stream = _send_field("stream_list", "the next frame's stream entries")
    _pending_blob = _send_field("blobs", "the next blob frame's entries")
    _budget = _send_field("budget", "the sync rate limit's token bucket: frames allowed at _budget_t")
    _budget_t = _send_field("budget_t", "time.monotonic() of _budget")
    _flush_at = _send_field("flush_at", "when the flusher sends a deferred frame, or None")
    _frame_seq = _send_field("frame_seq", "the last frame's seq")
    _pub = _send_field("pub", "the frame publisher")
    tx_frames = _send_field("tx_frames", "state and stream frames sent")

    def __init__(self, session: str, process: str, *, host: str = "localhost", zenoh_settings: dict | None = None,
                 outputs: Iterable[Var] = (), inputs: Iterable[str] = (), period: float = 1e-3,
                 meta: dict[str, Any] | None = None, observer: bool = False, queue_len: int = 100_000,
                 max_frame_bytes: int = codec.MAX_FRAME_BYTES, history: int = 2000,
                 poll: float | None = None) -> None:
        self.session_name = session
        self.process = process
        self.host = host
        self.period = float(period)
        self.observer = observer
        self.poll = poll  # sample the owners' snapshots this often instead of subscribing (a light observer)
        self.outputs: dict[str, Var] = {}
        for spec in outputs:
            if spec.name in self.outputs:
                raise VarError(f"{spec.name} is declared twice by {process}")
            self.outputs[spec.name] = spec
        self.inputs = tuple(inputs)
        self.incarnation = time.time_ns()
        self.max_frame_bytes = max_frame_bytes
        self.queue_len = queue_len
        self.meta_extra = dict(meta or {})
        self.rx = RxStats()

        self._lock = threading.Lock() if codec.native is None else codec.native.Lock()  # C: see the writer below
        self._changed = threading.Condition(self._lock)
        self._send_lock = threading.Lock() if codec.native is None else codec.native.Lock()
        # name -> (value, t_ns, seq, incarnation, rx_ns), a Sample's fields: a plain tuple costs a third of a Sample to
        # build, and most stored values are overwritten unread
        self._table: dict[str, tuple] = {}
        self._owner: dict[str, str] = {}  # remote variable -> owning process
        self._queues: dict[str, deque] = {}
        # the last `history` samples of each stream output, served to late joiners with the snapshot
        self._history = {n: deque(maxlen=history) for n, v in self.outputs.items() if v.kind == "stream"}
        self._waiting = 0  # threads blocked in wait()/wait_change(): notify only when someone listens
        # dsim._wire's write and send path (Python takes any write it has no plan for, and any end_step that
        # does not send a frame of state and stream entries at once), bound as this bus's write, write_many and
        # end_step: one C call from the step to the stored value, one from the step's end to the frame put. It
        # holds the send state (see _SendState)
        self._writer = None if codec.native is None else codec.native.writer(
            self, {n: v.wire_plan for n, v in self.outputs.items() if v.wire_plan is not None}, self._table,
            self._history, self._lock, self._send_lock, self._changed, (self.period, HEADROOM, BURST))
        self._tx = _SendState() if self._writer is None else self._writer
        if self._writer is not None:
            self.write, self.write_many, self.end_step = self._writer.write, self._writer.write_many, self._writer.end_step
        self._peers: dict[str, Peer] = {}
        self._wake = threading.Event()
        self._tasks: queue.Queue = queue.Queue()
        self._closed = threading.Event()
        self._zenoh_settings = dict(zenoh_settings or {})
        self._log_times: dict[str, float] = {}
        self._want_cache: dict[str, bool] = {}
        self._queue_all = False  # queue_all(): every update of every input is kept for take()
        self.z: zenoh.Session | None = None
        self._threads: list[threading.Thread] = []
        self._decl: list[Any] = []

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> Bus:
        self.z = zenoh.open(zenoh_config(self._zenoh_settings))
        s, p = self.session_name, self.process
        if not self.observer:
            self._pub = self.z.declare_publisher(
                keys.frame(s, p), priority=zenoh.Priority.DATA_HIGH,
                congestion_control=zenoh.CongestionControl.DROP)
            self._blob_pub = self.z.declare_publisher(
                keys.blob(s, p), priority=zenoh.Priority.DATA_LOW,
                congestion_control=zenoh.CongestionControl.BLOCK)
            self._decl += [
                self.z.declare_queryable(keys.meta(s, p), self._on_meta_query),
                self.z.declare_queryable(keys.snapshot(s, p), self._on_snapshot_query),
                self.z.declare_queryable(keys.setter(s, p), self._on_set_query),
            ]
        if self._wildcard() and not self.poll:
            self._decl += [self.z.declare_subscriber(f"dsim/{s}/frame/*", self._direct(self._on_frame)),
                           self.z.declare_subscriber(f"dsim/{s}/blob/*", self._direct(self._on_frame))]
        self._threads = [threading.Thread(target=self._worker, name=f"dsim-discovery-{p}", daemon=True)]
        if not self.observer:
            self._threads.append(threading.Thread(target=self._flusher, name=f"dsim-flush-{p}", daemon=True))
        if self.poll:
            self._threads.append(threading.Thread(target=self._poller, name=f"dsim-poll-{p}", daemon=True))
        for t in self._threads:
            t.start()
        self._decl.append(self.z.liveliness().declare_subscriber(f"dsim/{s}/alive/**", self._on_alive, history=True))
        if not self.observer:
            self._token = self.z.liveliness().declare_token(keys.alive(s, self.host, p))
        return self

    def close(self) -> None:
        if self._closed.is_set():
            return
        try:
            self.flush(force=True)
        except Exception:  # noqa: BLE001 - closing must not fail on a last frame
            pass
        self._closed.set()
        self._wake.set()
        self._tasks.put(None)
        if self.z is not None:
            self.z.close()
        for t in self._threads:  # none may still be inside zenoh when the interpreter exits
            t.join(timeout=QUERY_TIMEOUT + 1.0)

    def __enter__(self) -> Bus:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ writing
    def write(self, name: str, value: Any, t_ns: int | None = None) -> int:
        """Validate and store one of this process's outputs; it leaves with the next frame. Returns its seq.
        (With dsim._wire built, an instance's write and write_many are its C writer's, to the same effect.)"""
        return self._write_python({name: value}, t_ns)[0]

    def write_many(self, values: dict[str, Any], t_ns: int | None = None) -> list[int]:
        """Write several outputs with one timestamp: all are validated first, so a refusal writes none."""
        return self._write_python(values, t_ns)

    def _write_python(self, values: dict[str, Any], t_ns: int | None) -> list[int]:
        """write_many without dsim._wire, and for every write its C path leaves to Python."""
        checked = []
        outputs = self.outputs
        for name, value in values.items():
            spec = outputs.get(name)
            if spec is not None and spec.plain and type(value) is float and isfinite(value):
                checked.append((name, spec.kind, value, value))  # spec.encode's first case, inline: 50 writes a ms
            else:
                checked.append(self._checked(name, value))
        return self._commit(checked, t_ns)

    def _checked(self, name: str, value: Any) -> tuple[str, str, Any, Any]:
        """(name, kind, canonical value, wire form) of a write, or VarError."""
        spec = self.outputs.get(name)
        if spec is None:
            raise VarError(f"{name} = {value!r:.60} refused: not an output of {self.process}"
                           + (f" (owned by {self._owner[name]})" if name in self._owner else ""))
        return (name, spec.kind, *spec.encode(value))

    def _commit(self, checked: list[tuple[str, str, Any, Any]], t_ns: int | None) -> list[int]:
        """Store checked writes in the table and in the next frame, with one timestamp; their seqs."""
        t = time.time_ns() if t_ns is None else int(t_ns)
        mono = time.monotonic_ns()
        seqs = []
        with self._lock:
            # locals: this loop runs for every variable written, often thousands of times a second; the pending
            # dict is taken under the lock, which _send() holds while it swaps in a new one. An output's seq is
            # one past its table row's (only this process stores its outputs' rows: _discover refuses a second
            # owner), 1 for its first write
            table, pending, inc = self._table, self._pending_state, self.incarnation
            for name, kind, v, wired in checked:
                row = table.get(name)
                seq = 1 if row is None else row[2] + 1
                seqs.append(seq)
                table[name] = (v, t, seq, inc, mono)
                if kind == "state":
                    pending[name] = (name, seq, t, wired)
                elif kind == "stream":
                    self._pending_stream.append((name, seq, t, wired))
                    self._history[name].append((name, seq, t, wired))
                else:
                    self._pending_blob[name] = (name, seq, t, wired)
            if self._waiting:
                self._changed.notify_all()
        return seqs

    def confirm(self, names: Iterable[str], older_than: float = 0.0) -> None:
        """Send again, with the next frame, the current value of each of these state outputs that was not sent
        in the last `older_than` seconds, with its seq and time unchanged: readers learn it still stands
        (their `Sample.silence` restarts) and nothing else changes for them."""
        now = time.monotonic_ns()
        limit = int(older_than * 1e9)
        with self._lock:
            for name in names:
                s = self._table.get(name)
                if s is None or name in self._pending_state or now - s[4] < limit:
                    continue
                spec = self.outputs[name]
                if spec.kind != "state":
                    raise VarError(f"{name} is a {spec.kind}: only state variables are confirmed")
                self._pending_state[name] = (name, s[2], s[1], spec.encode(s[0])[1])
                self._table[name] = (*s[:4], now)

    def end_step(self) -> None:
        """Send what changed: now if the rate budget allows, else from the flusher when it does. (With
        dsim._wire built, an instance's end_step is its C writer's, which sends a frame that may go now itself
        and leaves the rest to this.)"""
        if not (self._pending_state or self._pending_stream or self._pending_blob):
            return
        now = time.monotonic()
        if self._tokens(now) >= 1.0:
            self._send(now)
        elif self._flush_at is None:
            self._flush_at = now + (1.0 - self._tokens(now)) * self.period / HEADROOM
            self._wake.set()

    _end_step_python = end_step

    def _tokens(self, now: float) -> float:
        """A token bucket refilled HEADROOM times faster than one frame per period, bursts of BURST.

        A bucket refilled at exactly the rate of a writer that ticks at the sync rate never fills up
        again after one deferral (it would defer every frame from then on); the headroom lets it recover
        within a few ticks, and a faster writer is still held to HEADROOM frames per period."""
        return min(BURST, self._budget + (now - self._budget_t) * HEADROOM / self.period)

    def flush(self, force: bool = False) -> None:
        """An explicit flush: like end_step; with force, send now whatever the period."""
        if force:
            self._send(time.monotonic())
        else:
            self.end_step()

    def _send(self, now: float) -> None:
        with self._send_lock:
            with self._lock:
                state, stream, blobs = self._pending_state, self._pending_stream, self._pending_blob
                if not (state or stream or blobs):
                    return
                self._pending_state, self._pending_stream, self._pending_blob = {}, [], {}
                self._flush_at = None
                self._budget = self._tokens(now) - 1.0
                self._budget_t = now
            t = time.time_ns()
            if state or stream:
                self._frame_seq += 1
                self._pub.put(self._frame(self._frame_seq, t, state, stream))
                self.tx_frames += 1
            if blobs:
                self._frame_seq += 1
                self._blob_pub.put(codec.encode_frame(self.process, self.incarnation, self._frame_seq, t, 0,
                                                      list(blobs.values())))

    def _frame(self, frame_seq: int, t_ns: int, state: dict[str, tuple], stream: list[tuple]) -> bytes:
        """The frame of these pending entries: dsim._wire's, else msgpack-python's (not built, or a value that
        dsim._wire leaves to it)."""
        frame = codec.native and codec.native.frame(self.process, self.incarnation, frame_seq, t_ns, 0, state, stream)
        if frame is None:
            frame = codec.encode_frame(self.process, self.incarnation, frame_seq, t_ns, 0, self._entries(state) + stream)
        return frame

    def _entries(self, state: dict[str, tuple]) -> list[tuple]:
        """A pending state's frame entries (name, seq, t_ns, wire form). The C writer files the table row
        (value, t_ns, seq, incarnation, rx_ns) of each of its writes there instead, which dsim._wire.frame reads."""
        return [e if len(e) == 4 else (n, e[2], e[1], self.outputs[n].encode(e[0])[1]) for n, e in state.items()]

    def _flusher(self) -> None:
        while not self._closed.is_set():
            self._wake.wait()
            self._wake.clear()
            due = self._flush_at
            if due is None:
                continue
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            if self._flush_at is not None:
                self._send(time.monotonic())

    # ------------------------------------------------------------------ reading
    def read(self, name: str) -> Sample | None:
        """The latest value of a variable (None before the first one arrives). Never blocks."""
        if not self._want_cache.get(name):  # the cache first: a read of an input at every tick of a 1 kHz loop
            self._check_readable(name)
        s = self._table.get(name)
        return None if s is None else _sample(s)

    def _check_readable(self, name: str) -> None:
        if name not in self.outputs and not self._wants(name):
            raise VarError(f"{name} is neither an output nor an input of {self.process}")

    def value(self, name: str, default: Any = None) -> Any:
        sample = self.read(name)
        return default if sample is None else sample.value

    def queue_all(self) -> None:
        """From now on keep every update of every input for take(), states and blobs too, starting with the
        value each holds now (a recorder's view: it can look at the bus now and then and still see each
        update, rather than wake on every frame)."""
        with self._lock:
            self._queue_all = True
            for name, s in self._table.items():
                if name not in self._queues and name not in self.outputs:  # a stream's queue has its samples
                    self._queues[name] = deque([s], maxlen=self.queue_len)

    def take(self, name: str) -> list[Sample]:
        """Every sample of a stream input (of any input, after queue_all()) received since the last take,
        oldest first."""
        if not (self._want_cache.get(name) or self._wants(name)):
            raise VarError(f"{name} is not an input of {self.process}")
        with self._lock:
            q = self._queues.get(name)
            if q is None:  # not setdefault: that would build a deque on every call
                q = self._queues[name] = deque(maxlen=self.queue_len)
            out = list(map(_sample, q))
            q.clear()
        return out

    def wait(self, name: str, newer_than: int | None = None, timeout: float | None = None) -> Sample | None:
        """Block until `name` has a sample with seq > newer_than (default: newer than now); None on timeout."""
        self._check_readable(name)
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._changed:
            first = self._table.get(name)
            if newer_than is None:
                newer_than = first[2] if first is not None else 0
            while True:
                s = self._table.get(name)
                if s is not None and (s[2] > newer_than or (first is not None and s[3] != first[3])):
                    return _sample(s)
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0 or self._closed.is_set():
                    return None
                self._listening(1)
                try:
                    self._changed.wait(remaining)
                finally:
                    self._listening(-1)

    def wait_change(self, timeout: float | None = None) -> bool:
        """Block until a value arrives from another process; False on timeout."""
        with self._changed:
            live, k = self.rx.live, RxStats.CHANGES
            start = int(live[k])
            self._listening(1)
            try:
                return self._changed.wait_for(lambda: live[k] != start or self._closed.is_set(), timeout)
            finally:
                self._listening(-1)

    def _listening(self, change: int) -> None:
        """One thread more (or fewer) waiting on the condition, for every path that notifies; under the lock."""
        self._waiting += change
        if self._writer is not None:
            self._writer.waiting = self._waiting

    def names(self) -> list[str]:
        with self._lock:
            return sorted(self._table)

    def owner(self, name: str) -> str | None:
        """The process that owns `name`: this one, a discovered peer, or None (unknown so far)."""
        return self.process if name in self.outputs else self._owner.get(name)

    def spec(self, name: str) -> Var | None:
        if name in self.outputs:
            return self.outputs[name]
        owner = self._owner.get(name)
        return self._peers[owner].specs.get(name) if owner else None

    def request_set(self, process: str, name: str, value: Any, timeout: float = QUERY_TIMEOUT) -> dict[str, Any]:
        """Ask `process`, the owner of `name`, to set it (its set queryable, as `dsim set`): the owner's answer
        {ok, var, seq, value}. VarError carries a refusal, or says that the owner did not answer."""
        replies = self.query(keys.setter(self.session_name, process), {"var": name, "value": value}, timeout)
        if not replies:
            raise NoAnswer(f"{process} (owner of {name}) did not answer the set request within {timeout:g} s")
        ok, answer = replies[0]
        if not ok:
            raise VarError(f"{process} refused: {answer}")
        return answer

    def peers(self) -> dict[str, Peer]:
        with self._lock:
            return dict(self._peers)

    # ------------------------------------------------------------------ receiving
    @staticmethod
    def _direct(callback: Any) -> zenoh.handlers.Callback:
        """Run on zenoh's receiving thread itself, not handed to a Python thread per sample (zenoh-python's
        default): one thread wake-up less per frame. Fine because frame handling is short and bounded."""
        return zenoh.handlers.Callback(callback, indirect=False)

    def _wildcard(self) -> bool:
        return any(p in ("*", "**") for p in self.inputs)

    def _wants(self, name: str) -> bool:
        wanted = self._want_cache.get(name)
        if wanted is None:
            wanted = self._want_cache[name] = any(p == name or fnmatch.fnmatchcase(name, p) for p in self.inputs)
        return wanted

    def _reject(self, message: str) -> None:
        self.rx.rejected += 1
        self.rx.last_error = message
        now = time.monotonic()
        key = message[:40]
        if now - self._log_times.get(key, 0.0) > 1.0:  # one line a second per kind of error
            self._log_times[key] = now
            log.error("%s: %s", self.process, message)

    def _frame_callback(self, peer: Peer) -> Callable[[zenoh.Sample], None]:
        """The callback of a peer's frame subscription: dsim._wire's receiver, Bus._on_frame's fast path in C
        (the payload, the lock, the peer's plans, apply, the waiters woken: one C call from zenoh to the stored
        values), which hands anything else to Bus._on_frame; without dsim._wire, Bus._on_frame itself."""
        on_frame = partial(self._on_frame, sender=peer.process)
        return on_frame if self._writer is None else codec.native.receiver(self, peer, self._writer, on_frame)

    def _on_frame(self, sample: zenoh.Sample, sender: str | None = None) -> None:
        """A frame of `sender`, or of the process its key names (wildcard subscription): turning a key into
        a str costs ~10 µs at 1 kHz, so a subscription to one process passes its name instead."""
        if codec.native is not None:
            codec.native.keep_thread_state()  # zenoh's thread: see dsim/_wire.c keep_state
        if sender is None:
            sender = keys.last(sample.key_expr)
            if sender == self.process:
                return
        payload = sample.payload.to_bytes()
        if codec.native is not None and len(payload) <= self.max_frame_bytes:
            with self._lock:
                peer = self._peers.get(sender)
                if peer is not None and peer.plans is not None and not peer.syncing:
                    changed = codec.native.apply(payload, sender, peer.incarnation, peer.plans, self._table,
                                                 self._queues, self._queue_all, self.rx.live, peer.names)
                    if changed is not None:
                        if changed and self._waiting:
                            self._changed.notify_all()
                        return
        try:
            frame = codec.decode_frame(payload, self.max_frame_bytes, arrays=False)
            if frame.process != sender:
                raise FrameError(f"frame names process {frame.process!r} but came on {sample.key_expr}")
        except FrameError as exc:
            self._reject(f"frame on {sample.key_expr} rejected: {exc}")
            return
        except Exception as exc:  # noqa: BLE001 - nothing a peer sends may kill this process
            self._reject(f"frame on {sample.key_expr} rejected: {type(exc).__name__}: {exc}")
            return
        with self._lock:
            peer = self._peers.get(sender)
            if peer is None or peer.incarnation != frame.incarnation or peer.syncing:
                if peer is None:
                    peer = self._peers[sender] = Peer(sender, incarnation=-1)
                peer.pending.append(frame)
                if not peer.syncing and len(peer.pending) % 200 == 1:  # ask again now and then if a fetch failed
                    self._tasks.put(sender)
                return
            if self._stream_gap(peer, frame):
                # a dropped frame: hold this one and fetch the owner's stream history, then apply in order
                self.rx.repairs += 1
                peer.syncing = True
                peer.pending.append(frame)
                self._tasks.put(sender)
                return
            self._apply(peer, frame.incarnation, frame.entries, frame.t_ns)

    def _stream_gap(self, peer: Peer, frame: codec.Frame) -> bool:
        """Does a stream sample of this frame skip a seq after what the table (or this frame) has?"""
        last: dict[str, int] = {}
        streams = peer.streams
        if not streams:
            return False
        for name, seq, _t, _v in frame.entries:
            if name in streams:
                prev = last.get(name)
                if prev is None:
                    old = self._table.get(name)
                    prev = old[2] if old is not None and old[3] == frame.incarnation else None
                if prev is not None and seq > prev + 1:
                    return True
                last[name] = seq
        return False

    def _apply(self, peer: Peer, incarnation: int, entries: list, frame_t_ns: int | None = None) -> None:
        """Validate and store entries of one peer's incarnation, oldest first (caller holds the lock).

        frame_t_ns: the header time of a live frame, for the transit latency; None for merged catch-ups."""
        mono = time.monotonic_ns()
        changed = False
        wanted = self._want_cache
        for name, seq, t_ns, value in entries:
            if not (wanted.get(name) or self._wants(name)):
                continue
            spec = peer.specs.get(name)
            if spec is None:
                owner = self._owner.get(name)
                rule = f"owned by {owner}" if owner and owner != peer.process else f"not declared by {peer.process}"
                self._reject(f"{name} from {peer.process} refused: unknown variable ({rule})")
                continue
            try:
                v = spec.receive(value)
            except VarError as exc:
                self._reject(f"{exc} (from {peer.process})")
                continue
            old = self._table.get(name)
            if old is not None and old[3] == incarnation:
                if seq <= old[2]:
                    if seq == old[2]:  # the owner confirms the value it holds
                        self._table[name] = (*old[:4], mono)
                    continue
                if spec.kind == "stream" and seq > old[2] + 1:
                    self.rx.lost += seq - old[2] - 1
            s = (v, t_ns, seq, incarnation, mono)
            self._table[name] = s
            changed = True
            if spec.kind == "stream" or self._queue_all:
                q = self._queues.get(name)
                if q is None:
                    q = self._queues[name] = deque(maxlen=self.queue_len)
                q.append(s)
        self.rx.note(frame_t_ns, changed)
        if changed and self._waiting:
            self._changed.notify_all()

    def _on_alive(self, sample: zenoh.Sample) -> None:
        process = keys.last(sample.key_expr)
        if process == self.process:
            return
        host = str(sample.key_expr).split("/")[-2]
        with self._lock:
            peer = self._peers.setdefault(process, Peer(process))
            peer.host = host
            peer.alive = sample.kind == zenoh.SampleKind.PUT
        if peer.alive:
            self._tasks.put(process)

    # ------------------------------------------------------------------ discovery (worker thread)
    def _worker(self) -> None:
        while True:
            process = self._tasks.get()
            if process is None or self._closed.is_set():
                return
            try:
                self._discover(process)
            except Exception as exc:  # noqa: BLE001 - discovery is retried on the next token or frame
                self._reject(f"discovery of {process} failed: {type(exc).__name__}: {exc}")

    def _poller(self) -> None:
        """For a polling observer: every `poll` s, the latest values of every owner in one query."""
        while not self._closed.wait(self.poll):
            try:
                frames = self.snapshots(f"dsim/{self.session_name}/snapshot/*?latest", timeout=self.poll)
            except Exception as exc:  # noqa: BLE001 - a failed poll is retried at the next one
                self._reject(f"poll failed: {type(exc).__name__}: {exc}")
                continue
            with self._lock:
                for frame in frames:
                    peer = self._peers.get(frame.process)
                    if peer is not None and peer.incarnation == frame.incarnation:
                        self._apply(peer, frame.incarnation, frame.entries)

    def snapshots(self, key: str, timeout: float = QUERY_TIMEOUT, arrays: bool = False) -> list[codec.Frame]:
        """The decoded snapshot frames that answer a query on `key` (undecodable ones are reported).

        arrays: decode arrays (for a reader without specs); else they stay ext payloads for _apply."""
        frames = []
        for ok, raw in self.query(key, timeout=timeout):
            if ok and isinstance(raw, bytes):
                try:
                    frames.append(codec.decode_frame(raw, self.max_frame_bytes, arrays))
                except FrameError as exc:
                    self._reject(f"snapshot on {key} rejected: {exc}")
        return frames

    def query(self, key: str, payload: Any = None, timeout: float = QUERY_TIMEOUT) -> list[tuple[bool, Any]]:
        """(ok, decoded payload or error text) for each reply to a query."""
        replies = []
        kwargs = {"timeout": timeout, "target": zenoh.QueryTarget.ALL,
                  "consolidation": zenoh.ConsolidationMode.NONE}
        if payload is not None:
            kwargs["payload"] = codec.pack(payload)
        for reply in self.z.get(key, **kwargs):
            if reply.ok is not None:
                try:
                    replies.append((True, codec.unpack(reply.ok.payload.to_bytes())))
                except FrameError as exc:
                    replies.append((False, f"undecodable reply from {reply.ok.key_expr}: {exc}"))
            else:
                replies.append((False, reply.err.payload.to_string()))
        return replies

    def _discover(self, process: str) -> None:
        replies = []
        for ok, m in self.query(keys.meta(self.session_name, process)):
            if ok and isinstance(m, dict):
                replies.append(m)
            else:
                self._reject(f"meta of {process} unusable: {m!r:.200}")
        if not replies:
            # A frame or a liveliness token can arrive before the route to the owner's queryable does; without
            # a retry, a peer that then falls silent would stay undiscovered and its held frames unapplied.
            with self._lock:
                peer = self._peers.get(process)
                retry = peer is not None and peer.alive and peer.retries < DISCOVERY_RETRIES
                if retry:
                    peer.retries += 1
            if retry and not self._closed.is_set():
                timer = threading.Timer(DISCOVERY_RETRY_S, self._tasks.put, (process,))
                timer.daemon = True
                timer.start()
            return
        meta = replies[0]
        specs = {}
        for d in meta.get("variables", []):
            try:
                spec = Var.from_dict(d)
            except VarError as exc:
                self._reject(f"{process}: {exc}")
                continue
            specs[spec.name] = spec
        interested = self._wildcard() or any(self._wants(n) for n in specs)
        with self._lock:
            peer = self._peers.setdefault(process, Peer(process))
            for name in list(specs):
                owner = self._owner.get(name)
                if name in self.outputs or (owner and owner != process and self._peers[owner].alive):
                    self._reject(f"{name} declared by {process} refused: a second owner "
                                 f"({self.process if name in self.outputs else owner} owns it)")
                    del specs[name]
            for name in specs:
                self._owner[name] = process
            peer.specs, peer.meta, peer.retries = specs, meta, 0
            peer.streams = frozenset(n for n, v in specs.items() if v.kind == "stream" and self._wants(n))
            peer.host = str(meta.get("host", peer.host))
            peer.incarnation = int(meta.get("incarnation", -1))
            peer.plans = self._plans(specs) if INT64[0] <= peer.incarnation <= INT64[1] else None
            subscribe = interested and not peer.subscribed and not self._wildcard() and not self.poll
            peer.subscribed = peer.subscribed or interested
            peer.syncing = interested and not self.poll
        if subscribe:
            s = self.session_name
            self._decl += [
                self.z.declare_subscriber(keys.frame(s, process), self._direct(self._frame_callback(peer))),
                self.z.declare_subscriber(keys.blob(s, process), self._direct(partial(self._on_frame, sender=process)))]
        snapshots = self.snapshots(keys.snapshot(self.session_name, process)) if interested else []
        with self._lock:
            peer.syncing = False
            held, peer.pending = list(peer.pending), deque(maxlen=PENDING_FRAMES)
            current = [f for f in snapshots + held if f.incarnation == peer.incarnation]
            peer.pending.extend(f for f in held if f.incarnation != peer.incarnation)
            self._apply(peer, peer.incarnation, _merge(current))
            self.rx.live[RxStats.FRAMES] += sum(f.incarnation == peer.incarnation for f in held)

    def _plans(self, specs: dict[str, Var]) -> dict[str, tuple | None]:
        """dsim._wire.apply's plans for a peer's variables: those read here with a fast path, None for those not read."""
        plans: dict[str, tuple | None] = {}
        for name, spec in specs.items():
            name = sys.intern(name)  # the names dsim._wire.apply looks up with are interned: one object each
            if not self._wants(name):
                plans[name] = None
            elif (plan := spec.wire_plan) is not None:
                plans[name] = plan
        return plans

    # ------------------------------------------------------------------ queryables (zenoh threads: quick work only)
    def describe(self) -> dict[str, Any]:
        return {"process": self.process, "host": self.host, "pid": os.getpid(), "incarnation": self.incarnation,
                "period": self.period, "inputs": list(self.inputs),
                "variables": [v.to_dict() for v in self.outputs.values()], **self.meta_extra}

    def _on_meta_query(self, query: zenoh.Query) -> None:
        query.reply(keys.meta(self.session_name, self.process), codec.pack(self.describe()))

    def snapshot_frame(self, history: bool = True) -> bytes:
        """Every current value; with history, the recent samples of each stream, else its latest."""
        with self._lock:
            entries = [(n, s[2], s[1], s[0]) for n, s in self._table.items()
                       if n in self.outputs and (n not in self._history or not history)]
            if history:
                for samples in self._history.values():
                    entries += samples
        return codec.encode_frame(self.process, self.incarnation, self._frame_seq, time.time_ns(), FULL, entries)

    def _on_snapshot_query(self, query: zenoh.Query) -> None:
        history = "latest" not in query.parameters
        query.reply(keys.snapshot(self.session_name, self.process), codec.pack(self.snapshot_frame(history)))

    def _on_set_query(self, query: zenoh.Query) -> None:
        try:
            request = codec.unpack(query.payload.to_bytes() if query.payload is not None else b"")
            if not isinstance(request, dict) or set(request) != {"var", "value"}:
                raise VarError("a set request is a map {var, value}")
            name, value = request["var"], request["value"]
            spec = self.outputs.get(name)
            if spec is None:
                raise VarError(f"{name} is not a variable of {self.process}")
            if not spec.settable:
                raise VarError(f"{name} is not settable")
            if isinstance(value, list):
                value = np.asarray(value)
            seq = self.write(name, value)
            self.flush()
            answer = {"ok": True, "var": name, "seq": seq, "value": self._table[name][0]}
            query.reply(keys.setter(self.session_name, self.process), codec.pack(answer))
        except (VarError, FrameError) as exc:
            query.reply_err(str(exc))
        except Exception as exc:  # noqa: BLE001 - a bad request must not kill the owner
            query.reply_err(f"set refused: {type(exc).__name__}: {exc}")
