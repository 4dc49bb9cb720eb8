"""Recording variables to MCAP (`dsim record`) and publishing a recording back onto a bus (`dsim replay`).

The file opens in Foxglove and with the official `mcap` reader:

- one channel per variable: topic = variable name, message encoding "json", and channel metadata
  "dsim.spec" (the spec, `json.dumps(Var.to_dict())`), "dsim.owner" (the owning process) and "dsim.host";
- one jsonschema schema per variable, named `dsim.<dtype>` plus the shape (`dsim.float64[3]`);
- each message is `{"value": ..., "seq": ..., "incarnation": ..., "t_ns": ..., "unit": ...}` with
  log_time = publish_time = t_ns, the owner's write time (ns since the Unix epoch);
- arrays are nested lists, bytes are hex strings, and non-finite floats (allowed only by specs with
  nonfinite=True) are written as null, since JSON has no NaN: they read back as NaN, so ±inf comes back as NaN;
- a metadata record "dsim" holds the session, the patterns and the start time of the recording.

Chunks are zstd-compressed (zstandard is a dependency of mcap) and finished at least every FLUSH_S, so the
file of a recorder that crashed is readable up to its last finished chunk: `read_recording` and `replay` scan
such a file linearly, as its summary section is missing.
"""

from __future__ import annotations

import io
import json
import logging
import math
import os
import signal
import threading
import time
from typing import Any, BinaryIO, Iterator

import numpy as np
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Channel, Message
from mcap.writer import MCAP0_MAGIC, CompressionType, Writer

from . import __version__
from .bus import Bus, Sample
from .spec import Var, VarError

log = logging.getLogger("dsim.recording")

FLUSH_S = 1.0  # longest time a sample stays in an unfinished chunk: what a crash can lose
CHUNK_BYTES = 1 << 20
POLL_S = 0.1  # time between two looks at the bus: every update waits in its queue (Bus.queue_all) meanwhile
DISCOVERY_S = 1.0  # replay: time given to subscribers to discover the replayed processes


# ---------------------------------------------------------------- values and schemas
def to_json(spec: Var, value: Any) -> Any:
    """A canonical value as JSON-ready python: lists for arrays, hex for bytes, None for non-finite floats."""
    if spec.dtype == "bytes":
        return value.hex()
    if isinstance(value, np.ndarray):
        if spec.nonfinite:
            plain = value.astype(object)
            plain[~np.isfinite(value)] = None
            return plain.tolist()
        return value.tolist()
    if spec.nonfinite and not math.isfinite(value):
        return None
    return value


def from_json(spec: Var, value: Any) -> Any:
    """The inverse of to_json (null -> NaN), not yet validated against the spec."""
    if spec.dtype == "bytes":
        return bytes.fromhex(value)
    if spec.shape:
        return np.array(value, dtype=spec.numpy_dtype)  # numpy turns None into NaN in a float64 array
    if value is None and spec.dtype == "float64":
        return math.nan
    return value


def schema_name(spec: Var) -> str:
    return f"dsim.{spec.dtype}" + (f"[{','.join(map(str, spec.shape))}]" if spec.shape else "")


def json_schema(spec: Var) -> dict[str, Any]:
    """The jsonschema of the messages of one variable."""
    value: dict[str, Any] = {"float64": {"type": "number"}, "int64": {"type": "integer"},
                             "bool": {"type": "boolean"}, "str": {"type": "string"},
                             "bytes": {"type": "string", "contentEncoding": "base16",
                                       "description": "the bytes as a hex string"}}[spec.dtype]
    if spec.limits is not None:
        value.update(minimum=spec.limits[0], maximum=spec.limits[1])
    if spec.nonfinite:
        # "number" rather than ["number", "null"]: viewers such as Foxglove expect one type per field
        value["description"] = "null where the value is not finite (NaN or ±inf: JSON has no NaN)"
    for n in reversed(spec.shape):
        value = {"type": "array", "items": value, "minItems": n, "maxItems": n}
    return {
        "title": spec.name,
        "description": spec.description or f"dsim variable {spec.name}",
        "type": "object",
        "properties": {
            "value": value,
            "seq": {"type": "integer", "description": "the owner's write count of this variable"},
            "incarnation": {"type": "integer",
                            "description": "the owner's start time (ns since the Unix epoch): a new one means a restart"},
            "t_ns": {"type": "integer", "description": "write time, ns since the Unix epoch (= log_time)"},
            "unit": {"type": "string", "const": spec.unit},
        },
        "required": ["value", "seq", "incarnation", "t_ns", "unit"],
    }


# ---------------------------------------------------------------- recording
class _Recorder:
    """The MCAP writer of one recording and what it has written so far."""

    def __init__(self, bus: Bus, path: str) -> None:
        self.bus = bus
        self.file = open(path, "wb")
        self.writer = Writer(self.file, chunk_size=CHUNK_BYTES, compression=CompressionType.ZSTD)
        self.writer.start(library=f"dsim {__version__}")
        self.writer.add_metadata("dsim", {"session": bus.session_name, "patterns": json.dumps(list(bus.inputs)),
                                          "start_ns": str(time.time_ns())})
        self.channels: dict[str, tuple[Var, int]] = {}  # name -> (spec, channel id) of its current channel
        self.last: dict[str, tuple[int, int]] = {}  # name -> (incarnation, seq) of the last sample written
        self.count = 0
        self.unflushed = False
        self.flushed_at = time.monotonic()

    def poll(self) -> None:
        """Write every update since the last poll (the bus holds only the patterns' variables)."""
        for name in self.bus.names():
            spec = self.bus.spec(name)
            if spec is None:
                continue  # its owner is not known (any more): its samples wait in the bus
            if name in self.bus.outputs:  # the recording process's own health: its latest value
                latest = self.bus.read(name)
                samples = [] if latest is None else [latest]
            else:  # every update since the last poll, the value held at queue_all() first
                samples = self.bus.take(name)
            for s in sorted(samples, key=lambda s: (s.incarnation, s.seq)):
                key = (s.incarnation, s.seq)
                if key > self.last.get(name, (-1, -1)):  # drops duplicates too
                    self._write(name, spec, s)
                    self.last[name] = key
        if self.unflushed and time.monotonic() - self.flushed_at >= FLUSH_S:
            self.writer.flush()  # finishes the chunk: a crash loses at most FLUSH_S
            self.unflushed, self.flushed_at = False, time.monotonic()

    def close(self) -> None:
        self.writer.finish()
        self.file.close()

    def _channel(self, name: str, spec: Var) -> int:
        """The channel of `name`; a new one when its spec changed (its owner restarted with another spec)."""
        current = self.channels.get(name)
        if current is not None and current[0] == spec:
            return current[1]
        # None only if a rediscovery replaced the spec meanwhile: the name's prefix is then the best guess
        owner = next((p for p in self.bus.peers().values() if p.specs.get(name) == spec), None)
        schema_id = self.writer.register_schema(schema_name(spec), "jsonschema",
                                                json.dumps(json_schema(spec), indent=1).encode())
        channel_id = self.writer.register_channel(name, "json", schema_id, {
            "dsim.spec": json.dumps(spec.to_dict()), "dsim.owner": owner.process if owner else spec.owner_prefix,
            "dsim.host": owner.host if owner else ""})
        self.channels[name] = (spec, channel_id)
        return channel_id

    def _write(self, name: str, spec: Var, s: Sample) -> None:
        data = json.dumps({"value": to_json(spec, s.value), "seq": s.seq, "incarnation": s.incarnation,
                           "t_ns": s.t_ns, "unit": spec.unit}, separators=(",", ":"), allow_nan=False)
        # MCAP's sequence is a uint32: it wraps, the full seq is in the message
        self.writer.add_message(self._channel(name, spec), log_time=s.t_ns, data=data.encode(),
                                publish_time=s.t_ns, sequence=s.seq & 0xFFFF_FFFF)
        self.count += 1
        self.unflushed = True


def _stop_on_signals(stop: threading.Event) -> dict[int, Any]:
    """Make SIGINT and SIGTERM set `stop` instead of interrupting a write; returns the handlers to restore.

    Only the main thread receives signals, so elsewhere nothing is installed."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    return {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}


def record(bus: Bus, path: str, duration: float | None = None, stop: threading.Event | None = None) -> int:
    """Record every update of the variables matching `bus.inputs` to an MCAP file at `path`.

    Runs for `duration` seconds, or until SIGINT/SIGTERM (Ctrl-C) or `stop` is set; the file is finished
    cleanly either way. Every update of every variable is recorded: the bus queues them all (queue_all) and
    the recorder takes them every POLL_S, instead of waking on each of the session's frames (a thousand or
    more a second on the rig). Returns the number of messages written."""
    bus.queue_all()
    recorder = _Recorder(bus, path)
    stop = stop if stop is not None else threading.Event()
    previous = _stop_on_signals(stop)
    deadline = None if duration is None else time.monotonic() + duration
    try:
        while not stop.is_set():
            remaining = POLL_S if deadline is None else min(POLL_S, deadline - time.monotonic())
            if remaining <= 0:
                break
            stop.wait(remaining)
            recorder.poll()
        recorder.poll()  # what arrived during the last one
    finally:
        recorder.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
    return recorder.count


# ---------------------------------------------------------------- reading
class Recording:
    """A file written by `record`: the specs of its channels and its messages in log_time order."""

    def __init__(self, path: str) -> None:
        self.path = path
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary() if _ends_with_magic(f) else None
        # a file without its summary (recorder killed) is read linearly, up to the last readable chunk
        self._scanned = None if summary is not None else _scan(path)
        channels = summary.channels if summary is not None else {c.id: c for c, _ in self._scanned}
        self.specs: dict[int, Var] = {}
        self.owners: dict[int, str] = {}
        for cid, channel in sorted(channels.items()):
            try:
                self.specs[cid] = Var.from_dict(json.loads(channel.metadata["dsim.spec"]))
                self.owners[cid] = channel.metadata["dsim.owner"]
            except (KeyError, ValueError) as exc:
                raise ValueError(f"{path}: channel {channel.topic!r} has no valid dsim.spec/dsim.owner metadata "
                                 f"(not written by dsim record?): {exc}") from None

    def messages(self) -> Iterator[tuple[Channel, Message]]:
        """(channel, message) in log_time order."""
        if self._scanned is not None:
            yield from self._scanned
            return
        with open(self.path, "rb") as f:
            for _, channel, message in make_reader(f).iter_messages(log_time_order=True):
                yield channel, message

    def value(self, channel: Channel, message: Message) -> Any:
        """The value of a message, converted back to its spec's dtype and shape (not validated)."""
        return from_json(self.specs[channel.id], json.loads(message.data)["value"])


def _ends_with_magic(f: BinaryIO) -> bool:
    """A finished MCAP file ends with the magic; one cut by a crash does not."""
    size = f.seek(0, io.SEEK_END)
    if size < len(MCAP0_MAGIC):
        return False
    f.seek(-len(MCAP0_MAGIC), io.SEEK_END)
    ok = f.read() == MCAP0_MAGIC
    f.seek(0)
    return ok


def _scan(path: str) -> list[tuple[Channel, Message]]:
    """Every message of an unfinished file up to where it was cut, sorted by log_time."""
    found: list[tuple[Channel, Message]] = []
    with open(path, "rb") as f:
        try:
            for _, channel, message in NonSeekingReader(f, validate_crcs=True).iter_messages(log_time_order=False):
                found.append((channel, message))
        except Exception as exc:  # noqa: BLE001 - a cut record fails in many ways (short read, CRC, zstd)
            log.warning("%s ends in an incomplete record (%s: %s): read %d messages before it",
                        path, type(exc).__name__, exc, len(found))
    found.sort(key=lambda cm: cm[1].log_time)
    return found


def read_recording(path: str) -> dict[str, list[tuple[int, Any]]]:
    """variable -> [(t_ns, value), ...] in time order, values in their spec's dtype and shape."""
    rec = Recording(path)
    out: dict[str, list[tuple[int, Any]]] = {spec.name: [] for spec in rec.specs.values()}
    for channel, message in rec.messages():
        out[channel.topic].append((message.log_time, rec.value(channel, message)))
    return out


# ---------------------------------------------------------------- replay
def replay(path: str, session: str, zenoh_settings: dict, rate: float = 1.0) -> int:
    """Publish a recording onto `session` as the processes that owned its variables did.

    Each owner becomes a normal Bus (host "replay", a liveliness token, meta and snapshot queries), so other
    processes see it like the original: the original processes must not be running in that session. Messages
    go out in log_time order, paced by `rate` (2.0 = twice as fast). The replayed samples carry the replay's
    own timestamps and seqs (wall clock now); the original t_ns are in the file. Subscribers get DISCOVERY_S
    to discover the replayed processes before the first message. Returns the number of messages published."""
    if not rate > 0:  # `not >` also refuses NaN
        raise ValueError(f"replay rate must be > 0 (1.0 = real time, 2.0 = twice as fast), got {rate!r}")
    rec = Recording(path)
    # the last channel of a variable wins: after a restart with another spec, it is the one in force
    latest = {rec.specs[cid].name: cid for cid in sorted(rec.specs)}
    owner_of = {name: rec.owners[cid] for name, cid in latest.items()}
    outputs: dict[str, list[Var]] = {}
    for cid in latest.values():
        outputs.setdefault(rec.owners[cid], []).append(rec.specs[cid])
    buses: dict[str, Bus] = {}
    try:
        for owner, specs in outputs.items():
            buses[owner] = Bus(session, owner, host="replay", zenoh_settings=zenoh_settings,
                               outputs=specs, meta={"replay": os.path.abspath(path)}).open()
        if buses:
            # a subscriber with a name or pattern subscribes only once it has discovered the process (token,
            # then meta query): earlier frames would pass it by
            time.sleep(DISCOVERY_S)
        count, start, t0 = 0, 0.0, None
        refused: set[str] = set()
        for channel, message in rec.messages():
            if t0 is None:
                start, t0 = time.monotonic(), message.log_time
            delay = start + (message.log_time - t0) * 1e-9 / rate - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            bus = buses[owner_of[channel.topic]]
            try:
                bus.write(channel.topic, rec.value(channel, message))
            except VarError as exc:  # a message of an older spec of the variable
                if channel.topic not in refused:
                    refused.add(channel.topic)
                    log.warning("replay of %s: %s (further refusals not logged)", channel.topic, exc)
                continue
            bus.end_step()
            count += 1
        return count
    finally:
        for bus in buses.values():
            bus.close()
