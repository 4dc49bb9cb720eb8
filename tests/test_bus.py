"""The bus between OS processes and against hostile frames: real zenoh sessions on loopback."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import msgpack
import numpy as np
import pytest
import zenoh

from dsim import Var, VarError, codec, keys
from dsim.bus import zenoh_config
from tests.conftest import ROOT, peer, wait_for, write_hosts
from tests.procs.allkinds import expected

N = 300


@pytest.fixture(params=["C", "Python"])
def hot_paths(request, monkeypatch):
    """Both builds of the hot paths (dsim/_wire.c, and the pure Python one of a machine without a compiler)."""
    if request.param == "C" and codec.native is None:
        pytest.skip("dsim._wire is not built")
    env = dict(os.environ)
    if request.param == "Python":
        monkeypatch.setattr(codec, "native", None)
        env["DSIM_PURE_PYTHON"] = "1"
    return env


@pytest.fixture
def writer(router, session_name, tmp_path, hot_paths):
    """The allkinds test process in its own OS process, on the test's router (with the same hot paths as the
    test's own buses)."""
    port = router.rsplit(":", 1)[1]
    hosts = write_hosts(tmp_path / "hosts.yaml", f"""\
        rt:
          module: tests.procs.allkinds
          params: {{samples: {N}}}
        """, session=session_name, port=int(port))
    proc = subprocess.Popen([sys.executable, "-m", "dsim.run", str(hosts), "rt"], cwd=ROOT, env=hot_paths,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    yield proc
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    out = proc.communicate(timeout=10)[0].decode()
    assert proc.returncode == 0, out


def _same(a, b) -> bool:
    if isinstance(b, np.ndarray):
        return isinstance(a, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b)
    return type(a) is type(b) and a == b


def test_every_dtype_shape_and_kind_between_processes(make_bus, writer):
    reader = make_bus("reader", inputs=["rt.*"])
    got = []
    wait_for(lambda: got.extend(reader.take("rt.stream")) or len(got) >= N, 15, what="all stream samples")
    assert [s.seq for s in got] == list(range(1, N + 1))  # complete and in order
    assert all(np.array_equal(s.value, [s.seq, -s.seq, 0.25 * s.seq]) for s in got)
    assert all(a.t_ns <= b.t_ns for a, b in zip(got, got[1:]))
    final = expected(N)
    wait_for(lambda: (s := reader.read("rt.f64")) is not None and s.seq == N, 5, what="final state")
    for name, value in final.items():
        s = reader.read(name)
        assert _same(s.value, value), (name, s.value, value)
        assert s.seq == N
    assert reader.read("rt.inf").value == float("inf")  # nonfinite allowed where declared
    model = wait_for(lambda: (s := reader.read("rt.model")) is not None and s.seq == 3 and s, 5, what="blob v3")
    assert model.value == bytes(range(256)) * (N % 7 + 1)
    assert reader.rx.rejected == 0 and reader.rx.lost == 0


def test_late_joiner_gets_the_current_state(make_bus, writer):
    first = make_bus("first", inputs=["rt.f64"])
    wait_for(lambda: (s := first.read("rt.f64")) is not None and s.seq == N, 15, what="writer done")
    late = make_bus("late", inputs=["rt.*"])  # nothing new is written from now on
    s = wait_for(lambda: late.read("rt.f64_arr"), 5, what="snapshot")
    assert _same(s.value, expected(N)["rt.f64_arr"]) and s.seq == N
    assert wait_for(lambda: late.read("rt.model"), 5, what="blob in snapshot").seq == 3
    assert [s.seq for s in late.take("rt.stream")] == list(range(1, N + 1))  # the stream's recent history


def test_set_through_the_owner(make_bus, writer, session_name):
    reader = make_bus("reader", inputs=["rt.count"])
    wait_for(lambda: reader.read("rt.count"), 10, what="rt.count")
    ok = reader.query(keys.setter(session_name, "rt"), {"var": "rt.count", "value": 42})
    assert ok[0][0] and ok[0][1]["value"] == 42
    assert wait_for(lambda: (s := reader.read("rt.count")) is not None and s.value == 42, 5, what="set value")
    for request, words in [({"var": "rt.count", "value": 101}, ["rt.count", "101", "limits"]),
                           ({"var": "rt.count", "value": 1.5}, ["rt.count", "int64"]),
                           ({"var": "rt.f64", "value": 1.0}, ["rt.f64", "not settable"]),
                           ({"var": "rt.nope", "value": 1}, ["rt.nope", "not a variable"]),
                           ({"value": 1}, ["set request"])]:
        ok, answer = reader.query(keys.setter(session_name, "rt"), request)[0]
        assert not ok and all(w in answer for w in words), answer
    assert reader.read("rt.count").value == 42  # refusals changed nothing


def test_malformed_frames_are_rejected_and_the_receiver_keeps_serving(make_bus, router, session_name):
    w = make_bus("w", outputs=[Var("w.x", limits=(0.0, 10.0)), Var("w.arr", shape=(3,))])
    reader = make_bus("reader", inputs=["w.*"], max_frame_bytes=1 << 20)
    w.write("w.x", 1.0)
    w.end_step()
    wait_for(lambda: reader.read("w.x"), 5, what="first value")
    z = zenoh.open(zenoh_config(peer(router)))
    key = keys.frame(session_name, "w")
    pub = z.declare_publisher(key)
    wait_for(lambda: pub.matching_status.matching, 5, what="the reader's subscription to reach the intruder")
    inc = w.incarnation

    def frame(*entries, process="w"):
        return codec.encode_frame(process, inc, 99, 0, 0, list(entries))

    arr = codec.wire(np.zeros(2))
    cases = [
        (frame(["w.x", 50, 0, 2.0])[:-3], "not valid msgpack"),
        (msgpack.packb({"a": 1}), "7-element array"),
        (msgpack.packb([2, "w", inc, 1, 0, 0, []]), "version"),
        (frame(("w.x", 50, 0, "abc")), "w.x = 'abc' refused: dtype float64"),
        (frame(("w.x", 50, 0, 11.0)), "outside the limits"),
        (frame(("w.x", 50, 0, float("nan"))), "must be finite"),
        (frame(("w.arr", 50, 0, arr)), "shape (2,) is not the declared (3,)"),
        (frame(("w.nope", 50, 0, 1.0)), "w.nope from w refused: unknown variable"),
        (frame(("w.x", 50, 0, 1.0), process="q"), "names process 'q'"),
        (frame(("w.x", "one", 0, 1.0)), "malformed entry"),
        (codec.encode_frame("w", inc, 1, 0, 0, [("w.arr", 50, 0, msgpack.ExtType(1, b"\x93"))]), "malformed array"),
        (codec.encode_frame("w", inc, 1, 0, 0, [("w.arr", 50, 0, msgpack.ExtType(7, b""))]), "ext type 7"),
        (b"\x00" * (2 << 20), "over the 1048576-byte limit"),
    ]
    try:
        for payload, words in cases:
            before = reader.rx.rejected
            pub.put(payload)
            wait_for(lambda: reader.rx.rejected > before, 5, what=f"rejection of {words!r}")
            assert words in reader.rx.last_error, (words, reader.rx.last_error)
        assert reader.read("w.x").value == 1.0 and reader.read("w.arr") is None  # nothing bad was stored
        w.write("w.x", 3.0)
        w.end_step()
        assert wait_for(lambda: reader.read("w.x").value == 3.0, 5, what="a good frame after the bad ones")
    finally:
        z.close()


def test_a_second_owner_is_refused(make_bus):
    a = make_bus("a", outputs=[Var("shared.x")])
    a.write("shared.x", 1.0)
    a.end_step()
    reader = make_bus("reader", inputs=["shared.x"])
    wait_for(lambda: reader.read("shared.x"), 5, what="a's value")
    b = make_bus("b", outputs=[Var("shared.x")])
    wait_for(lambda: "second owner" in reader.rx.last_error, 5, what="second-owner error")
    b.write("shared.x", 2.0)
    b.end_step()
    a.write("shared.x", 5.0)
    a.end_step()
    wait_for(lambda: reader.read("shared.x").value == 5.0, 5, what="a's next value")
    assert "owned by a" in reader.rx.last_error or "second owner" in reader.rx.last_error


def test_local_rules(make_bus):
    bus = make_bus("p", outputs=[Var("p.x"), Var("p.s", kind="stream")], inputs=["q.*"])
    with pytest.raises(VarError, match="q.y = 1 refused: not an output of p"):
        bus.write("q.y", 1)
    with pytest.raises(VarError, match="p.x = 'a' refused"):
        bus.write_many({"p.s": 1.0, "p.x": "a"})
    assert bus.read("p.s") is None  # all or nothing
    with pytest.raises(VarError, match="neither an output nor an input"):
        bus.read("r.z")
    assert bus.wait("q.z", timeout=0.05) is None


def test_frames_are_coalesced_at_the_sync_rate(make_bus):
    w = make_bus("w", outputs=[Var("w.x"), Var("w.s", kind="stream")], period=0.05)
    reader = make_bus("reader", inputs=["w.*"])
    w.write("w.x", 0.0)
    w.end_step()
    wait_for(lambda: reader.read("w.x"), 5, what="first value")
    frames = reader.rx.frames
    for i in range(1, 101):  # far faster than one frame per 50 ms
        w.write("w.x", float(i))
        w.write("w.s", float(i))
        w.end_step()
    assert wait_for(lambda: (s := reader.read("w.x")) is not None and s.value == 100.0, 5, what="last value")
    got = reader.take("w.s")
    assert [s.value for s in got] == [float(i) for i in range(1, 101)]  # every stream sample, in order
    assert reader.rx.frames - frames <= 4  # bursts of 2, then about one frame per period
    assert reader.rx.repairs == 0  # several samples in one frame are not a gap
    assert w.tx_frames - 1 == reader.rx.frames - frames


def test_nothing_is_sent_when_nothing_changed(make_bus):
    w = make_bus("w", outputs=[Var("w.x")])
    w.end_step()
    w.flush()
    assert w.tx_frames == 0


def test_a_dropped_stream_frame_is_repaired_from_the_owner_history(make_bus):
    w = make_bus("w", outputs=[Var("w.s", kind="stream")])
    reader = make_bus("reader", inputs=["w.s"])
    w.write("w.s", 1.0)
    w.end_step()
    wait_for(lambda: reader.read("w.s"), 5, what="first sample")
    w.write("w.s", 2.0)
    w._pending_stream.clear()  # the frame carrying sample 2 is lost on the way (as zenoh's DROP would)
    w.write("w.s", 3.0)
    w.end_step()
    got = []
    wait_for(lambda: got.extend(reader.take("w.s")) or len(got) >= 3, 5, what="samples after the gap")
    assert [s.value for s in got] == [1.0, 2.0, 3.0]
    assert reader.rx.repairs == 1 and reader.rx.lost == 0


def test_a_burst_while_the_reader_discovers_the_writer_loses_nothing(make_bus):
    reader = make_bus("reader", inputs=["*"])
    w = make_bus("w", outputs=[Var("w.s", "int64", kind="stream")])
    # the reader's subscriber, declared before its token, has a route from the writer once the token is there:
    # frames sent before would be dropped at the writer, and the snapshot holds only the last 2000 samples
    wait_for(lambda: (p := w.peers().get("reader")) is not None and p.alive, 10, what="the reader's token")
    for i in range(1, 3001):  # faster than discovery: held frames and the snapshot must merge in order
        w.write("w.s", i)
        w.end_step()
    got = []
    wait_for(lambda: got.extend(reader.take("w.s")) or len(got) >= 3000, 10, what="3000 samples")
    assert [s.value for s in got] == list(range(1, 3001)) and reader.rx.lost == 0


def test_a_polling_observer_samples_snapshots_instead_of_frames(make_bus):
    w = make_bus("w", outputs=[Var("w.x"), Var("w.s", kind="stream")])
    for i in range(1, 51):
        w.write("w.s", float(i))
        w.end_step()
    w.write("w.x", 1.0)
    w.end_step()
    light = make_bus("light", inputs=["*"], observer=True, poll=0.05)
    wait_for(lambda: (s := light.read("w.x")) is not None and s.value == 1.0, 5, what="first poll")
    w.write("w.x", 2.0)
    w.end_step()
    wait_for(lambda: light.read("w.x").value == 2.0, 5, what="a later poll")
    assert light.read("w.s").seq == 50 and light.rx.frames == 0  # sampled, never subscribed to the frames


THREADS_OF_A_SESSION = """
import os, sys
from dsim.bus import zenoh_config
import zenoh
z = zenoh.open(zenoh_config({"mode": "peer", "listen": ["tcp/127.0.0.1:0"], "connect": [sys.argv[1]]}))
names = {open(f"/proc/self/task/{t}/comm").read().strip().rstrip("0123456789") for t in os.listdir("/proc/self/task")}
print(os.environ["ZENOH_RUNTIME"], sorted(names), sep="|")
z.close()
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="thread names from /proc")
@pytest.mark.parametrize("preset", [None, "(rx: (worker_threads: 1))"])
def test_dsims_sessions_hand_zenohs_acceptor_and_network_runtimes_to_its_receiving_one(router, preset):
    """Without ZENOH_RUNTIME in the environment, dsim's first session hands zenoh's acc and net runtimes over to
    rx (no thread of theirs runs); a ZENOH_RUNTIME of the user's is left as it is."""
    env = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"} | ({"ZENOH_RUNTIME": preset} if preset else {})
    out = subprocess.run([sys.executable, "-c", THREADS_OF_A_SESSION, router], capture_output=True, text=True,
                         timeout=30, env=env, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    runtime, names = out.stdout.strip().split("|")
    assert "rx-" in names and "tx-" in names
    if preset is None:
        assert runtime == "(acc: (handover: rx), net: (handover: rx))"
        assert "acc-" not in names and "net-" not in names
    else:
        assert runtime == preset and "net-" in names
