"""dsim record / replay: the MCAP layout, every dtype, pattern filtering, replay onto a bus, cut and killed files."""

from __future__ import annotations

import json
import math
import shutil
import signal
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import NonSeekingReader, make_reader

from dsim.bus import Bus
from dsim.recording import read_recording, record, replay
from dsim.spec import Var

from .conftest import ROOT, peer, wait_for

WAVE = [
    Var("wave.y", unit="m", description="height"),
    Var("wave.s", kind="stream", unit="V"),
    Var("wave.n", dtype="int64", limits=(0, 2**60)),
    Var("wave.b", dtype="bool"),
    Var("wave.t", dtype="str"),
    Var("wave.v", shape=(3,), unit="rad"),
    Var("wave.raw", dtype="bytes", kind="blob"),
    Var("wave.f", nonfinite=True),
]
FINAL = {"wave.y": 5.0, "wave.n": 2**53 + 1, "wave.b": True, "wave.t": "héllo ✓", "wave.v": [1.5, -2.0, 3.25],
         "wave.raw": b"\x00\x01\xfe\xff", "wave.f": math.nan}
STREAM = 500


class Recorder(threading.Thread):
    """record() on a thread of the test process; `duration` bounds it, result() stops it."""

    def __init__(self, bus: Bus, path: Path, duration: float = 10.0) -> None:
        super().__init__(daemon=True)
        self.bus, self.path, self.duration = bus, path, duration
        self.stop = threading.Event()
        self.count: int | None = None
        self.error: BaseException | None = None
        bus.queue_all()  # as record() does first: from here on no update can pass unrecorded
        self.start()

    def run(self) -> None:
        try:
            self.count = record(self.bus, str(self.path), self.duration, self.stop)
        except BaseException as exc:  # noqa: BLE001 - re-raised in the test by result()
            self.error = exc

    def result(self, stop: bool = True) -> int:
        """Stop the recording (else wait for its duration) and return its count."""
        if stop:
            self.stop.set()
        self.join(5 if stop else self.duration + 5)
        assert not self.is_alive(), "record() did not return"
        if self.error is not None:
            raise self.error
        return self.count


def observer(make_bus, patterns: tuple[str, ...], wanted: list[str]) -> Bus:
    """An observer bus that has the current value of every `wanted` variable (so it is subscribed)."""
    bus = make_bus("rec", inputs=patterns, observer=True)
    wait_for(lambda: all(bus.read(n) is not None for n in wanted), 5, what=f"{wanted} seen by the recorder")
    return bus


def same(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def record_wave(make_bus, path: Path) -> int:
    """Record every WAVE variable while it is updated: states to FINAL, STREAM stream samples 0..STREAM-1."""
    wave = make_bus("wave", outputs=WAVE)
    wave.write_many({v.name: v.zero() for v in WAVE} | {"wave.s": -1.0, "wave.f": 1.0})
    wave.end_step()
    obs = observer(make_bus, ("*",), [v.name for v in WAVE])
    rec = Recorder(obs, path)
    for i in range(STREAM):
        wave.write("wave.s", float(i))
        wave.end_step()
    for y in (1.0, 2.0, 3.0, 4.0, 5.0):
        wave.write("wave.y", y)
        wave.end_step()
        wait_for(lambda: obs.read("wave.y").value == y, 5, what=f"wave.y = {y}")
    wave.write("wave.f", math.inf)
    wave.end_step()
    wave.write_many({k: np.array(v) if isinstance(v, list) else v for k, v in FINAL.items()})
    wave.end_step()
    wait_for(lambda: obs.read("wave.s").value == STREAM - 1 and obs.read("wave.raw").value == FINAL["wave.raw"]
             and obs.read("wave.t").value == FINAL["wave.t"], 5, what="the last values")
    return rec.result()


def test_record_every_dtype_and_the_mcap_layout(make_bus, tmp_path):
    path = tmp_path / "wave.mcap"
    n = record_wave(make_bus, path)

    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary.statistics.message_count == n
        channels = {c.topic: c for c in summary.channels.values()}
        assert set(channels) == {v.name for v in WAVE}
        names = {"wave.y": "dsim.float64", "wave.s": "dsim.float64", "wave.n": "dsim.int64", "wave.b": "dsim.bool",
                 "wave.t": "dsim.str", "wave.v": "dsim.float64[3]", "wave.raw": "dsim.bytes", "wave.f": "dsim.float64"}
        for spec in WAVE:
            c = channels[spec.name]
            assert c.message_encoding == "json"
            assert c.metadata["dsim.spec"] == json.dumps(spec.to_dict())
            assert Var.from_dict(json.loads(c.metadata["dsim.spec"])) == spec
            assert c.metadata["dsim.owner"] == "wave"
            schema = summary.schemas[c.schema_id]
            assert schema.encoding == "jsonschema"
            assert schema.name == names[spec.name]
            js = json.loads(schema.data)
            assert js["type"] == "object" and {"value", "seq", "t_ns", "unit"} <= set(js["required"])
        value_schema = json.loads(summary.schemas[channels["wave.v"].schema_id].data)["properties"]["value"]
        assert value_schema == {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3}
        assert "hex" in json.loads(summary.schemas[channels["wave.raw"].schema_id].data)["properties"]["value"][
            "description"]
        bodies: dict[str, list[dict]] = {}
        last_log_time = 0
        for schema, channel, message in reader.iter_messages():
            body = json.loads(message.data)
            assert message.log_time == message.publish_time == body["t_ns"] >= last_log_time
            last_log_time = message.log_time
            assert body["unit"] == Var.from_dict(json.loads(channel.metadata["dsim.spec"])).unit
            bodies.setdefault(channel.topic, []).append(body)
    assert [b["value"] for b in bodies["wave.s"]][-STREAM:] == list(range(STREAM))
    assert bodies["wave.f"][-1]["value"] is None  # NaN
    assert bodies["wave.raw"][-1]["value"] == "0001feff"

    got = read_recording(str(path))
    assert sum(map(len, got.values())) == n
    stream = [v for _, v in got["wave.s"]]
    assert stream in ([-1.0] + list(range(STREAM)), list(range(STREAM)))  # the value from before may be seen
    for name, final in FINAL.items():
        assert same(got[name][-1][1], final), name
    assert isinstance(got["wave.v"][-1][1], np.ndarray) and got["wave.v"][-1][1].dtype == np.float64
    assert type(got["wave.n"][-1][1]) is int and type(got["wave.b"][-1][1]) is bool
    assert [v for _, v in got["wave.y"]] == [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 5.0]  # every update (FINAL's too)
    assert all(t1 <= t2 for (t1, _), (t2, _) in zip(got["wave.s"], got["wave.s"][1:]))


def test_every_update_of_a_state_is_recorded_however_seldom_the_recorder_looks(make_bus, tmp_path):
    wave = make_bus("wave", outputs=[Var("wave.y"), Var("wave.s", kind="stream")])
    wave.write_many({"wave.y": -1.0, "wave.s": -1.0})
    wave.end_step()
    obs = observer(make_bus, ("wave.*",), ["wave.y"])
    rec = Recorder(obs, tmp_path / "states.mcap")
    for i in range(300):  # far faster than the recorder's POLL_S: most are overwritten before it looks
        wave.write_many({"wave.y": float(i), "wave.s": float(i)})
        wave.flush(force=True)
    wait_for(lambda: obs.read("wave.y").value == 299.0, 5, what="the last state")
    rec.result()
    got = read_recording(str(tmp_path / "states.mcap"))
    assert [v for _, v in got["wave.y"]] == [-1.0] + [float(i) for i in range(300)]
    assert [v for _, v in got["wave.s"]][-300:] == [float(i) for i in range(300)]


def test_only_matching_variables_are_recorded(make_bus, tmp_path):
    wave = make_bus("wave", outputs=[Var("wave.y"), Var("wave.z")])
    other = make_bus("other", outputs=[Var("other.x"), Var("other.hidden")])
    noise = make_bus("noise", outputs=[Var("noise.a")])
    for bus in (wave, other, noise):
        bus.write_many({name: 0.0 for name in bus.outputs})
        bus.end_step()
    obs = observer(make_bus, ("wave.*", "other.x"), ["wave.y", "wave.z", "other.x"])
    rec = Recorder(obs, tmp_path / "some.mcap", duration=1.0)
    for bus in (wave, other, noise):
        bus.write_many({name: 1.0 for name in bus.outputs})
        bus.end_step()
    assert rec.result(stop=False) >= 3  # ran for its duration
    got = read_recording(str(tmp_path / "some.mcap"))
    assert set(got) == {"wave.y", "wave.z", "other.x"}


def test_replay_publishes_the_recording_onto_a_fresh_session(make_bus, router, session_name, tmp_path):
    path = tmp_path / "wave.mcap"
    specs = [Var("wave.y", unit="m"), Var("wave.s", kind="stream"), Var("wave.v", shape=(3,)), Var("wave.t", "str")]
    wave = make_bus("wave", outputs=specs)
    t0 = 1_700_000_000_000_000_000
    wave.write_many({"wave.y": 0.0, "wave.s": -1.0, "wave.v": np.zeros(3), "wave.t": "start"}, t_ns=t0)
    wave.end_step()
    obs = observer(make_bus, ("wave.*",), [s.name for s in specs])
    rec = Recorder(obs, path)
    for i in range(100):  # 10 ms apart in recorded time, whatever the time of writing
        wave.write("wave.s", float(i), t_ns=t0 + (i + 1) * 10_000_000)
        wave.end_step()
    wave.write_many({"wave.y": 7.5, "wave.v": np.array([1.0, 2.0, 3.0]), "wave.t": "end"}, t_ns=t0 + 10**9)
    wave.end_step()
    wait_for(lambda: obs.read("wave.t").value == "end" and obs.read("wave.s").value == 99.0, 5, what="the writes")
    n = rec.result()
    recorded = read_recording(str(path))
    recorded_stream = [v for _, v in recorded["wave.s"]]
    assert recorded_stream[-100:] == [float(i) for i in range(100)]

    fresh = session_name + "r"
    reader = Bus(fresh, "reader", zenoh_settings=peer(router), inputs=("wave.*",)).open()
    try:
        assert replay(str(path), fresh, peer(router), rate=4.0) == n
        wait_for(lambda: reader.read("wave.t") is not None and reader.read("wave.t").value == "end", 5,
                 what="the replayed wave.t")
        assert reader.read("wave.y").value == 7.5
        assert np.array_equal(reader.read("wave.v").value, [1.0, 2.0, 3.0])
        assert reader.spec("wave.y") == specs[0]
        taken = reader.take("wave.s")
        assert [s.value for s in taken] == recorded_stream
        # paced: 1 s of recorded time at rate 4 is about 0.25 s of replay (the stamps are the replay's own)
        span = (taken[-1].t_ns - taken[0].t_ns) * 1e-9
        assert 0.99 * (recorded["wave.s"][-1][0] - recorded["wave.s"][0][0]) * 1e-9 / 4 <= span < 0.75
        assert reader.peers()["wave"].host == "replay"
    finally:
        reader.close()


@pytest.mark.parametrize("rate", [0.0, -1.0, math.nan])
def test_replay_refuses_a_rate_that_is_not_positive(rate, tmp_path):
    with pytest.raises(ValueError, match="rate must be > 0"):
        replay(str(tmp_path / "any.mcap"), "s", {}, rate=rate)


def test_a_file_cut_after_its_chunks_still_reads(make_bus, tmp_path):
    path, cut = tmp_path / "wave.mcap", tmp_path / "cut.mcap"
    n = record_wave(make_bus, path)
    cut.write_bytes(path.read_bytes()[:-300])  # the summary is lost, as when the recorder dies in finish()

    messages = 0
    with open(cut, "rb") as f:
        try:
            for _schema, _channel, _message in NonSeekingReader(f, validate_crcs=False).iter_messages(
                    log_time_order=False):
                messages += 1
        except Exception:  # noqa: BLE001 - the cut record at the end
            pass
    assert messages == n
    full, partial = read_recording(str(path)), read_recording(str(cut))
    assert set(partial) == set(full)
    for name in full:
        assert len(partial[name]) == len(full[name])
        assert all(t1 == t2 and same(v1, v2) for (t1, v1), (t2, v2) in zip(partial[name], full[name]))


def test_a_killed_recorder_leaves_its_flushed_chunks(make_bus, tmp_path):
    wave = make_bus("wave", outputs=[Var("wave.s", kind="stream")])
    wave.write("wave.s", -1.0)
    wave.end_step()
    path, crashed = tmp_path / "wave.mcap", tmp_path / "crashed.mcap"
    obs = observer(make_bus, ("*",), ["wave.s"])
    rec = Recorder(obs, path)
    for i in range(200):
        wave.write("wave.s", float(i))
        wave.end_step()

    def crash() -> bool:
        """Copy what is on disk, as a kill of the recorder now would leave it; True once it holds samples."""
        if not (path.exists() and path.stat().st_size > 0):
            return False
        shutil.copy(path, crashed)
        return bool(read_recording(str(crashed))["wave.s"])

    wait_for(crash, 3, what="a flushed chunk")  # after about FLUSH_S
    for i in range(200, 400):
        wave.write("wave.s", float(i))
        wave.end_step()
    wait_for(lambda: obs.read("wave.s").value == 399.0, 5, what="the last sample")
    rec.result()
    full = [v for _, v in read_recording(str(path))["wave.s"]]
    partial = [v for _, v in read_recording(str(crashed))["wave.s"]]
    assert full[-400:] == [float(i) for i in range(400)]
    assert 0 < len(partial) < len(full) and partial == full[:len(partial)]


def test_sigint_finishes_the_file(make_bus, router, session_name, tmp_path):
    wave = make_bus("wave", outputs=[Var("wave.s", kind="stream")])
    path, out = tmp_path / "wave.mcap", tmp_path / "out.txt"
    script = textwrap.dedent(f"""
        from dsim.bus import Bus
        from dsim.recording import record
        bus = Bus({session_name!r}, "rec", zenoh_settings={peer(router)!r}, inputs=("*",), observer=True).open()
        print("recording", flush=True)
        n = record(bus, {str(path)!r})
        bus.close()
        print("recorded", n, flush=True)
        """)
    with open(out, "w") as stdout:
        proc = subprocess.Popen([sys.executable, "-c", script], cwd=ROOT, stdout=stdout, stderr=subprocess.STDOUT)
    try:
        wait_for(lambda: "recording" in out.read_text(), 5, what="the recorder to start")

        def written() -> bool:
            wave.write("wave.s", 1.0)
            wave.end_step()
            return path.exists() and path.stat().st_size > 0

        wait_for(written, 4, interval=0.01, what="a flushed chunk")
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=5) == 0, out.read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    n = int(out.read_text().split("recorded")[-1])
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()  # present: the file was finished
    assert n > 0 and summary.statistics.message_count == n
