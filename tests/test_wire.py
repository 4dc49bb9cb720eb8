"""dsim/_wire.c, the C hot paths, against the Python paths they stand in for.

apply (Bus._apply after codec.decode_frame): whatever frame it takes, it must store exactly what the Python
path stores, and any frame the Python path would refuse, even in part, it must leave to it (None, table
untouched). encode (Var.encode of an array): the same table copy and wire bytes as Python's, or None."""

from __future__ import annotations

import gc
import math
import sys
import threading
import time
import weakref
from collections import deque

import msgpack
import numpy as np
import pytest
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dsim import codec
from dsim.bus import Bus, Peer, RxStats, _SendState, zenoh_config
from dsim.spec import Var
from tests.conftest import peer as peer_settings, wait_for

rx = codec.native
pytestmark = pytest.mark.skipif(rx is None, reason="dsim._wire is not built (no C compiler at install, or DSIM_PURE_PYTHON)")

INC = 1_700_000_000_000_000_000
SPECS = [
    Var("p.a", shape=(12,)),
    Var("p.s", shape=(3,), kind="stream"),
    Var("p.m", shape=(2, 3), limits=(-1.0, 1.0)),
    Var("p.n", shape=(4,), nonfinite=True),
    Var("p.i", dtype="int64", shape=(5,), limits=(-10, 10)),
    Var("p.b", dtype="bool", shape=(4,)),
    Var("p.x"),
    Var("p.y", limits=(0.0, 2.0)),
    Var("p.k", dtype="int64"),
    Var("p.f", dtype="bool"),
    Var("p.t", dtype="str"),
    Var("p.big", shape=(100,), limits=(-5.0, 5.0)),
    Var("p.skip", shape=(3,)),  # declared by the peer, not read here
]
READ = [s.name for s in SPECS if s.name != "p.skip"]


def make_bus(queue_all: bool = False) -> tuple[Bus, Peer]:
    b = Bus("s", "me", inputs=READ)
    specs = {s.name: s for s in SPECS}
    peer = Peer("p", incarnation=INC, specs=specs,
                streams=frozenset(n for n, v in specs.items() if v.kind == "stream"))
    peer.plans = b._plans(specs)
    b._peers["p"] = peer
    if queue_all:
        b.queue_all()
    b.rejected = []
    b._reject = b.rejected.append  # the Python path's messages, kept for the comparison
    return b, peer


def python_path(b: Bus, peer: Peer, payload: bytes) -> None:
    """What Bus._on_frame does with a frame when dsim._wire is not there."""
    try:
        frame = codec.decode_frame(payload, b.max_frame_bytes, arrays=False)
    except codec.FrameError as exc:
        b.rejected.append(str(exc))
        return
    if frame.process != "p" or frame.incarnation != peer.incarnation:
        b.rejected.append("other process or incarnation")
        return
    if b._stream_gap(peer, frame):
        b.rejected.append("stream gap")
        return
    with b._lock:
        b._apply(peer, frame.incarnation, frame.entries, frame.t_ns)


def c_path(b: Bus, peer: Peer, payload: bytes):
    with b._lock:
        return rx.apply(payload, "p", peer.incarnation, peer.plans, b._table, b._queues, b._queue_all, b.rx.live,
                        peer.names)


def same_value(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.dtype == b.dtype
                and a.shape == b.shape and not a.flags.writeable and not b.flags.writeable
                and np.array_equal(a, b, equal_nan=a.dtype.kind == "f"))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b


def same_rows(x: dict, y: dict) -> bool:
    """Tables equal but for the receive time (rx_ns)."""
    return x.keys() == y.keys() and all(same_value(x[k][0], y[k][0]) and x[k][1:4] == y[k][1:4] for k in x)


def compare(frames: list[bytes], queue_all: bool = False) -> list:
    """Feed the frames through both paths; the C one falls back to Python where it returns None."""
    bc, pc = make_bus(queue_all)
    bp, pp = make_bus(queue_all)
    taken = []
    for payload in frames:
        before = dict(bc._table)
        got = c_path(bc, pc, payload)
        taken.append(got)
        python_path(bp, pp, payload)
        if got is None:
            assert same_rows(bc._table, before), "a frame left to Python was partly stored"
            python_path(bc, pc, payload)
        else:
            assert not bp.rejected, f"the C path took a frame that Python refused in part: {bp.rejected}"
            assert bc.rx.live[RxStats.LAST_T] == codec.decode_frame(payload, arrays=False).t_ns
        bp.rejected.clear()
        bc.rejected.clear()
        assert same_rows(bc._table, bp._table)
        slots = [RxStats.FRAMES, RxStats.NOTED, RxStats.CHANGES, RxStats.LAST_T]
        assert list(bc.rx.live[slots]) == list(bp.rx.live[slots]), "apply notes frames as RxStats.note does"
        for name in set(bc._queues) | set(bp._queues):
            qc, qp = list(bc._queues.get(name, ())), list(bp._queues.get(name, ()))
            assert len(qc) == len(qp) and all(same_value(a[0], b[0]) and a[1:4] == b[1:4] for a, b in zip(qc, qp))
    return taken


def frame(entries: list, seq: int = 1, process: str = "p", incarnation: int = INC) -> bytes:
    return codec.encode_frame(process, incarnation, seq, 123_456, 0, entries)


def value(spec: Var, k: int):
    if spec.shape:
        n = int(np.prod(spec.shape))
        if spec.dtype == "bool":
            return np.arange(n).reshape(spec.shape) % 2 == k % 2
        arr = (np.arange(n) % 3 - 1) * (0.5 if spec.dtype == "float64" else 1) + 0 * k
        return arr.reshape(spec.shape).astype(spec.numpy_dtype)
    return {"float64": 0.25 * (k % 4), "int64": k, "bool": k % 2 == 0, "str": f"v{k}"}[spec.dtype]


def test_the_usual_frames_take_the_fast_path_and_store_what_python_stores():
    frames = []
    for k in range(1, 6):
        entries = [(s.name, k, 1000 + k, s.encode(value(s, k))[1]) for s in SPECS if s.dtype != "str"]
        frames.append(frame(entries, seq=k))
    taken = compare(frames)
    assert all(t is not None for t in taken[1:]), "the stream's queue is made by Python, then C takes over"
    assert taken[1] is True


def test_apply_keeps_a_senders_entry_names_by_position_and_reuses_them():
    b, peer = make_bus()
    a, x = SPECS[0], SPECS[6]

    def entries(specs: list[Var], k: int) -> list:
        return [(s.name, k, 5, s.encode(value(s, k))[1]) for s in specs]

    assert c_path(b, peer, frame(entries([a, x], 1), seq=1)) is True
    assert peer.names == ["p.a", "p.x"]
    assert next(k for k in b._table if k == "p.a") is peer.names[0], "the table's key is the kept name itself"
    kept = peer.names[1]
    assert c_path(b, peer, frame(entries([x, a], 2), seq=2)) is True  # another order: each position renamed
    assert peer.names == ["p.x", "p.a"] and peer.names[0] is kept
    peer.names[0] = 42  # whatever the list holds, the frame's own names decide
    assert c_path(b, peer, frame(entries([x], 3), seq=3)) is True and peer.names == ["p.x", "p.a"]
    assert b._table["p.x"][0] == value(x, 3) and b._table["p.x"][2] == 3 and b._table["p.a"][2] == 2
    raw = msgpack.packb([1, "p", INC, 4, 9, 0, [[b"\xff", 4, 5, 1.0]]], use_bin_type=False)
    assert c_path(b, peer, raw) is None, "a name that is not UTF-8 is the Python path's to refuse"


def test_apply_changes_a_row_nobody_holds_in_place_and_never_one_someone_holds():
    (bc, pc), (bp, pp) = make_bus(), make_bus()
    x, a = SPECS[6], SPECS[0]

    def both(k: int) -> None:
        payload = frame([(x.name, k, 1000 + k, 0.25 * (k % 4)), (a.name, k, 1000 + k, a.encode(value(a, k))[1])],
                        seq=k)
        assert c_path(bc, pc, payload) is True
        python_path(bp, pp, payload)
        assert same_rows(bc._table, bp._table)

    for k in range(1, 300):
        both(k)
    row = bc._table[x.name]
    ids = [id(row), id(row[2])]
    del row
    both(300)  # no one holds it: the same tuple, and (CPython < 3.12) the same seq int, their values new
    row = bc._table[x.name]
    assert row[:3] == (0.0, 1300, 300) and id(row) == ids[0]
    assert (id(row[2]) == ids[1]) == (sys.version_info < (3, 12))
    held, sample = row, bc.read(a.name)
    before, seen = tuple(held), tuple(sample)
    del row
    both(301)
    assert tuple(held) == before and bc._table[x.name] is not held and tuple(sample) == seen  # held: never changed
    assert bc._table[x.name][:3] == (0.25, 1301, 301) and bc.read(a.name).seq == 301


class FakeSample:
    """What a receiver reads of a zenoh sample: payload.to_bytes()."""

    def __init__(self, data: bytes) -> None:
        self.payload = type("ZBytes", (), {"to_bytes": lambda _: data})()


def receiving(max_frame_bytes: int = codec.MAX_FRAME_BYTES) -> tuple[Bus, Peer, list, object]:
    """A bus with peer p and its C receiver, whose fallback (Bus._on_frame's place) keeps the samples it gets."""
    b, peer = make_bus()
    b.max_frame_bytes = max_frame_bytes
    fell = []
    return b, peer, fell, rx.receiver(b, peer, b._writer, fell.append)


def test_the_receiver_stores_a_frame_as_apply_and_hands_the_rest_whole_to_python():
    x = SPECS[6]
    b, peer, fell, receive = receiving()
    assert receive(FakeSample(frame([(x.name, 1, 5, 0.5)]))) is None and not fell
    assert b._table["p.x"][:3] == (0.5, 5, 1) and b.rx.frames == 1
    for bad in (frame([("p.zz", 2, 5, 1.0)], seq=2), b"\x93junk"):  # unknown variable, not msgpack
        sample = FakeSample(bad)
        receive(sample)
        assert fell[-1] is sample and b._table["p.x"][2] == 1
    peer.syncing = True  # a snapshot in flight: Bus._on_frame holds the frame
    receive(sample := FakeSample(frame([(x.name, 2, 5, 0.25)], seq=2)))
    assert fell[-1] is sample and b._table["p.x"][2] == 1
    peer.syncing, peer.plans = False, None
    receive(sample)
    assert fell[-1] is sample and len(fell) == 4
    b, peer, fell, receive = receiving(max_frame_bytes=10)
    receive(sample)
    assert fell == [sample] and "p.x" not in b._table
    with pytest.raises(TypeError, match="one zenoh sample"):
        receive()
    with pytest.raises(TypeError, match="Writer was expected"):
        rx.receiver(b, peer, None, fell.append)


def test_the_receiver_wakes_a_waiter():
    b, peer, fell, receive = receiving()
    got = []
    t = threading.Thread(target=lambda: got.append(b.wait("p.x", newer_than=0, timeout=10)), daemon=True)
    t.start()
    wait_for(lambda: b._writer.waiting > 0, timeout=10)
    receive(FakeSample(frame([("p.x", 1, 5, 0.5)])))
    t.join(timeout=10)
    assert got and got[0].value == 0.5 and not fell


def test_the_table_keeps_arrays_of_the_spec_read_only_and_reshaped():
    b, p = make_bus()
    b._queues["p.s"] = deque(maxlen=10)
    m = np.array([[0.5, -0.5, 1.0], [0.0, -1.0, 0.25]])
    assert c_path(b, p, frame([("p.m", 1, 5, codec.wire(m))])) is not None
    got = b._table["p.m"][0]
    assert got.shape == (2, 3) and got.dtype == np.float64 and not got.flags.writeable and np.array_equal(got, m)


@pytest.mark.parametrize("name, bad", [
    ("p.a", np.full(12, np.nan)), ("p.a", np.r_[np.inf, np.zeros(11)]), ("p.m", np.full((2, 3), 1.5)),
    ("p.i", np.array([0, 0, 11, 0, 0])), ("p.y", 2.5), ("p.y", float("nan")), ("p.x", float("inf")),
    ("p.big", np.r_[np.zeros(99), 6.0]), ("p.a", np.zeros(11)), ("p.a", np.zeros(12, dtype=np.int64)),
    ("p.x", 1), ("p.k", 1.0), ("p.k", True), ("p.f", 1), ("p.t", "text"), ("p.zz", 1.0),
])
def test_a_value_a_rule_may_refuse_goes_to_python_and_nothing_of_its_frame_is_stored(name, bad):
    good = ("p.a", 1, 5, codec.wire(np.zeros(12)))
    taken = compare([frame([good, (name, 1, 5, bad if not isinstance(bad, np.ndarray) else codec.wire(bad))])])
    assert taken == [None]


def test_nonfinite_values_are_kept_where_the_spec_allows_them():
    taken = compare([frame([("p.n", 1, 5, codec.wire(np.array([np.nan, np.inf, -np.inf, 1.0])))])])
    assert taken[0] is not None


def test_other_forms_of_the_same_frame_go_to_python():
    arr = np.zeros(12)
    bin32 = msgpack.ExtType(1, b"\x93" + msgpack.packb("<f8") + msgpack.packb([12]) + b"\xc6\x00\x00\x00\x60"
                            + arr.tobytes())
    as_list = [1, "p", INC, 1, 5, 0, [["p.a", 1, 5, codec.wire(arr)]]]
    variants = [
        codec.pack([1, "p", INC, 1, 5, 0, [["p.a", 1, 5, bin32]]]),  # bin32 instead of bin8: valid, not canonical
        codec.pack(as_list) + b"\x00",  # trailing byte
        codec.pack([2, *as_list[1:]]),  # another version
        codec.pack([1, "q", *as_list[2:]]),  # another sender
        frame([("p.a", 1, 5, codec.wire(arr))], incarnation=INC + 1),
        codec.pack([1, "p", INC, 1, 5, 0, {"p.a": 1}]),
        codec.pack([1, "p", INC, 1, 5, 0, [["p.a", 1, 5]]]),
        codec.pack([1, "p", INC, True, 5, 0, []]),
    ]
    assert compare(variants) == [None] * len(variants)


def test_a_stream_gap_goes_to_python_which_repairs_it():
    s = SPECS[1]
    b, p = make_bus()
    b._queues["p.s"] = deque(maxlen=10)
    assert c_path(b, p, frame([("p.s", 1, 5, s.encode(np.zeros(3))[1]), ("p.s", 2, 6, s.encode(np.ones(3))[1])]))
    assert c_path(b, p, frame([("p.s", 4, 7, s.encode(np.ones(3))[1])], seq=2)) is None
    assert c_path(b, p, frame([("p.s", 3, 7, s.encode(np.ones(3))[1])], seq=2)) is not None
    assert [r[2] for r in b._queues["p.s"]] == [1, 2, 3]


def test_old_and_repeated_seqs_as_python_confirm_ages_and_skip_the_old():
    w = codec.wire(np.zeros(12))
    frames = [frame([("p.a", 5, 1, w)]), frame([("p.a", 5, 2, w)], 2), frame([("p.a", 3, 3, w)], 3),
              frame([("p.a", 6, 4, w), ("p.a", 6, 4, w)], 4)]
    assert all(t is not None for t in compare(frames))


def test_queue_all_keeps_every_state_update_too():
    w = codec.wire(np.zeros(12))
    taken = compare([frame([("p.a", k, k, w)], k) for k in range(1, 5)], queue_all=True)
    assert taken[0] is None and all(t is not None for t in taken[1:])


# ------------------------------------------------------------------------------------------------ fuzzing
entry_values = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True), st.integers(-2**63, 2**64 - 1), st.booleans(), st.text(max_size=5),
    st.binary(max_size=8), st.none(),
    st.builds(lambda xs: codec.wire(np.array(xs, dtype=np.float64)),
              st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=0, max_size=14)),
    st.builds(lambda xs: codec.wire(np.array(xs, dtype=np.int64)), st.lists(st.integers(-20, 20), max_size=6)),
    st.builds(lambda xs: codec.wire(np.array(xs, dtype=bool)), st.lists(st.booleans(), max_size=5)),
)
any_entry = st.tuples(st.sampled_from([s.name for s in SPECS] + ["p.zz", "q.a"]), st.integers(0, 6),
                      st.integers(-5, 2**64 - 1), entry_values)
valid_entry = st.builds(lambda s, seq, k: (s.name, seq, 5, s.encode(value(s, k))[1]),
                        st.sampled_from([s for s in SPECS if s.dtype != "str"]), st.integers(0, 6), st.integers(0, 3))
entries = st.lists(st.one_of(valid_entry, valid_entry, any_entry), max_size=6)  # ~40 % of frames take the C path


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(entries, min_size=1, max_size=4), st.booleans())
def test_any_frames_leave_both_paths_with_the_same_table(frames, queue_all):
    compare([frame(list(e), seq=k + 1) for k, e in enumerate(frames)], queue_all)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300), st.integers(0, 400), st.integers(0, 255))
def test_cut_or_altered_frames_never_crash_it(junk, cut, byte):
    good = frame([(s.name, 1, 5, s.encode(value(s, 1))[1]) for s in SPECS[:6]])
    altered = bytearray(good)
    altered[cut % len(altered)] = byte
    compare([junk, good[:cut], bytes(altered), good])


# ------------------------------------------------------------------------------------------------ encode
def python_encode(spec: Var, value):
    """Var.encode without dsim._wire."""
    native, codec.native = codec.native, None
    try:
        return spec.encode(value)
    finally:
        codec.native = native


def same_encoding(c, p) -> bool:
    return same_value(c[0], p[0]) and type(c[1]) is type(p[1]) is msgpack.ExtType and c[1] == p[1]


ARRAY_SPECS = [s for s in SPECS if s.shape]


@pytest.mark.parametrize("spec", ARRAY_SPECS, ids=lambda s: s.name)
def test_encode_gives_the_table_and_the_wire_what_python_gives(spec):
    v = value(spec, 1)
    got = rx.encode(spec.wire_plan, v)
    assert got is not None and same_encoding(got, python_encode(spec, v))
    assert same_encoding(spec.encode(v), got)
    before = got[0].copy()
    v.flat[0] = not v.flat[0] if spec.dtype == "bool" else v.flat[0] + 1
    assert np.array_equal(got[0], before), "the table holds a copy, not the caller's array"


@pytest.mark.parametrize("bad", [
    np.zeros(11), np.zeros((12, 1)), np.zeros(24)[::2], np.zeros(12, dtype=np.float32), np.zeros(12, dtype=np.int64),
    np.r_[np.nan, np.zeros(11)], np.r_[np.zeros(11), -np.inf], np.zeros(12).astype(">f8"), list(range(12)),
    np.zeros(12).view(np.ma.MaskedArray),
])
def test_encode_leaves_any_other_array_to_python(bad):
    assert rx.encode(SPECS[0].wire_plan, bad) is None


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(ARRAY_SPECS), st.data())
def test_encode_agrees_with_python_on_any_array(spec, data):
    n = int(np.prod(spec.shape))
    if spec.dtype == "float64":
        xs = data.draw(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=n, max_size=n))
    elif spec.dtype == "int64":
        xs = data.draw(st.lists(st.integers(-2**63, 2**63 - 1), min_size=n, max_size=n))
    else:
        xs = data.draw(st.lists(st.booleans(), min_size=n, max_size=n))
    v = np.array(xs, dtype=spec.numpy_dtype).reshape(spec.shape)
    got = rx.encode(spec.wire_plan, v)
    try:
        want = python_encode(spec, v)
    except Exception:  # noqa: BLE001 - refused: C must leave it to Python
        assert got is None
        return
    assert got is None or same_encoding(got, want)


def test_negative_and_huge_seqs_compare_as_in_python():
    w = codec.wire(np.zeros(3))
    frames = [frame([("p.s", -32, 5, w)]), frame([("p.s", 1, 5, w)], 2), frame([("p.a", 2**64 - 1, 5, codec.wire(np.zeros(12)))], 3),
              frame([("p.a", 7, 5, codec.wire(np.zeros(12)))], 4), frame([("p.s", -31, 5, w)], 5)]
    compare(frames)


# ------------------------------------------------------------------------------------------------ commit
OUT_SPECS = [Var("me." + s.name.split(".", 1)[1], dtype=s.dtype, shape=s.shape, kind=s.kind, limits=s.limits,
                 nonfinite=s.nonfinite) for s in SPECS] + [
    Var("me.j", dtype="int64", limits=(-10, 10)), Var("me.z", nonfinite=True), Var("me.blob", dtype="bytes", kind="blob")]
OUT = {s.name: s for s in OUT_SPECS}


def writer(python: bool = False, period: float = 1e-3) -> Bus:
    b = Bus("s", "me", outputs=OUT_SPECS, period=period)
    if python:  # the Python path, as without dsim._wire
        b._writer, b._tx = None, _SendState()
        del b.write, b.write_many, b.end_step
    return b


def writers() -> tuple[Bus, Bus]:
    """A bus on the C path and one on the Python path, of one incarnation."""
    bc, bp = writer(), writer(python=True)
    bp.incarnation = bc.incarnation
    return bc, bp


def same_entries(x, y) -> bool:
    return len(x) == len(y) and all(a[:3] == b[:3] and same_value(a[3], b[3]) for a, b in zip(x, y))


def same_writer(bc: Bus, bp: Bus) -> bool:
    return (same_rows(bc._table, bp._table)
            and bc._pending_state.keys() == bp._pending_state.keys()
            and same_entries(bc._entries(bc._pending_state), bp._entries(bp._pending_state))
            and same_entries(bc._pending_stream, bp._pending_stream) and same_entries(bc._pending_blob, bp._pending_blob)
            and all(same_entries(bc._history[n], bp._history[n]) for n in bc._history))


def write_both(bc: Bus, bp: Bus, values: dict, t_ns=5_000):
    """write_many on both buses: the same seqs, or the same refusal with nothing written."""
    try:
        want = bp.write_many(values, t_ns)
    except Exception as exc:  # noqa: BLE001 - the C bus must refuse it with the same words
        with pytest.raises(type(exc)) as got:
            bc.write_many(values, t_ns)
        assert str(got.value) == str(exc)
    else:
        assert bc.write_many(values, t_ns) == want
    assert same_writer(bc, bp)


def write_each_both(bc: Bus, bp: Bus, values: dict, t_ns=5_000):
    """bus.write of each value on both buses: the same seq, or the same refusal with nothing written."""
    for name, v in values.items():
        try:
            want = bp.write(name, v, t_ns)
        except Exception as exc:  # noqa: BLE001 - as in write_both
            with pytest.raises(type(exc)) as got:
                bc.write(name, v, t_ns)
            assert str(got.value) == str(exc)
        else:
            assert bc.write(name, v, t_ns) == want
        assert same_writer(bc, bp)


def test_the_usual_writes_take_the_c_path_and_store_what_python_stores():
    bc, bp = writers()
    bc._commit = None  # the Python path would call it
    for k in range(3):
        write_both(bc, bp, {s.name: value(s, k) for s in OUT_SPECS if s.wire_plan is not None})
    assert bc.write("me.x", 0.5, 7) == bp.write("me.x", 0.5, 7) == 4
    assert same_writer(bc, bp) and len(bc._history["me.s"]) == 3
    # a state's pending entry is its table row, whose array frame() sends as the bytes under it
    assert bc._pending_state["me.a"] is bc._table["me.a"] and isinstance(bp._pending_state["me.a"][3], msgpack.ExtType)


def test_a_streams_history_is_left_out_of_every_collection():
    """A stream's history holds its last samples for seconds: the C writer's entries (a name, ints and a wire form
    of an int and bytes, or a plain number) are untracked, so no collection walks them, and a snapshot packs
    them as the Python path's."""
    outputs = [Var("me.s", shape=(3,), kind="stream"), Var("me.q", kind="stream")]
    bc, bp = Bus("s", "me", outputs=outputs), Bus("s", "me", outputs=outputs)
    bp._writer, bp._tx = None, _SendState()
    del bp.write, bp.write_many, bp.end_step
    bp.incarnation = bc.incarnation

    def samples(b: Bus) -> None:
        for k in range(100):
            b.write_many({"me.s": np.full(3, float(k)), "me.q": float(k)}, 5_000 + k)

    gc.collect()
    tracked = len(gc.get_objects())
    samples(bc)
    assert len(gc.get_objects()) - tracked < 20  # of 200 samples, each an entry and most a wire form
    assert not any(gc.is_tracked(e) or gc.is_tracked(e[3]) for n in bc._history for e in bc._history[n])
    samples(bp)
    assert all(same_entries(bc._history[n], bp._history[n]) for n in bc._history) and len(bc._history["me.s"]) == 100
    assert msgpack.unpackb(bc.snapshot_frame())[6] == msgpack.unpackb(bp.snapshot_frame())[6]


def test_the_c_path_stamps_writes_with_the_wall_clock():
    b = writer()
    before = time.time_ns()
    b.write("me.x", 1.0)
    assert before <= b._table["me.x"][1] <= time.time_ns()


@pytest.mark.parametrize("values", [
    {"me.x": 1.0, "me.t": "text"},  # a str: Python's
    {"me.x": 1.0, "me.blob": b"123"},  # a blob: Python's
    {"me.x": 1.0, "me.y": 3.0},  # out of limits: refused
    {"me.x": float("nan")},  # not finite: refused
    {"me.x": 1},  # an int for a float64: Python converts it
    {"me.k": True}, {"me.k": 2**63}, {"me.k": np.int64(3)}, {"me.f": 1}, {"me.f": np.bool_(True)},
    {"me.a": np.zeros(12, dtype=np.float32)}, {"me.a": list(range(12))}, {"me.a": np.zeros(11)},
    {"me.x": 1.0, "me.nobody": 2.0},  # not an output
])
def test_any_other_write_goes_to_python_and_a_refusal_writes_nothing(values):
    bc, bp = writers()
    write_both(bc, bp, {"me.x": 0.5, "me.a": np.ones(12)})
    write_both(bc, bp, values)
    write_both(bc, bp, values, t_ns=1.5e12)  # a float time: Python makes it an int
    write_each_both(bc, bp, values)


def scalar_values(spec: Var):
    if spec.shape:
        return st.just(value(spec, 0))
    return st.one_of(st.floats(), st.integers(-2**64, 2**64), st.integers(-12, 12), st.booleans(), st.text(max_size=3),
                     st.binary(max_size=3), st.floats().map(np.float64), st.none())


@settings(max_examples=300, deadline=None)
@given(st.lists(st.dictionaries(st.sampled_from(sorted(OUT)), st.none(), min_size=1, max_size=5), min_size=1,
                max_size=4), st.data())
def test_any_writes_leave_both_paths_with_the_same_table_and_frame(writes, data):
    bc, bp = writers()
    for names in writes:
        values = {n: data.draw(scalar_values(OUT[n])) for n in names}
        write_both(bc, bp, values)
        write_each_both(bc, bp, values)


class Name(str):
    """A name the C writer keeps no slot for (not an exact str): its writes go into the pending dict."""


step_ops = st.one_of(
    st.tuples(st.just("write"), st.sampled_from(sorted(OUT))), st.tuples(st.just("odd_name"), st.sampled_from(sorted(OUT))),
    st.tuples(st.just("write_many"), st.lists(st.sampled_from(sorted(OUT)), min_size=1, max_size=4, unique=True)),
    st.tuples(st.just("confirm"), st.lists(st.sampled_from([n for n, s in OUT.items() if s.kind == "state"]),
                                           max_size=3)),
    st.tuples(st.just("peek")), st.tuples(st.just("end_step")))


@settings(max_examples=200, deadline=None)
@given(st.lists(step_ops, min_size=1, max_size=12), st.data())
def test_any_writes_peeks_and_end_steps_send_the_frames_python_sends(ops, data):
    """The C writer queues a state write in its output's slot while no entry is in the pending dict, merges them
    into it before anything reads or fills it, and end_step sends them from the queue: any mix of writes, looks
    at the pending entries, confirms and end_steps sends the frames, and leaves the table, that the Python path
    does."""
    bc, bp = writers()
    for b in (bc, bp):
        b._pub, b._blob_pub = Pub(), Pub()
    t = 100
    for op, *args in ops:
        t += 1
        for b in (bc, bp):
            b._budget, b._budget_t = 2.0, -1e9  # each end_step may send: no deferral to compare
        if op in ("write", "odd_name", "write_many"):
            names = args[0] if op == "write_many" else [Name(args[0]) if op == "odd_name" else args[0]]
            values = {n: data.draw(scalar_values(OUT[n])) for n in names}
            got = []
            for b in (bp, bc):  # as write_both and write_each_both, without their look at the pending entries
                try:
                    got.append(b.write_many(values, t) if op == "write_many" else b.write(names[0], values[names[0]], t))
                except Exception as exc:  # noqa: BLE001 - the same refusal on both paths
                    got.append((type(exc), str(exc)))
            assert got[0] == got[1]
        elif op == "confirm":
            for b in (bc, bp):
                b.confirm(args[0])
        elif op == "peek":
            assert same_writer(bc, bp)
        else:
            bc.end_step()
            bp.end_step()
    for b in (bc, bp):
        b._budget, b._budget_t = 2.0, -1e9
        b.end_step()
    assert same_frames(frames_of(bc._pub), frames_of(bp._pub))
    assert same_frames(frames_of(bc._blob_pub), frames_of(bp._blob_pub))
    assert same_rows(bc._table, bp._table) and not bc._pending_state and not bp._pending_state


def same_frames(x: list, y: list) -> bool:
    """frames_of two publishers equal, a NaN equal to a NaN."""
    def same(a, b) -> bool:
        if type(a) is not type(b):
            return False
        if isinstance(a, (float, list)):
            try:
                return np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)
            except TypeError:  # not floats: no NaN to allow for
                return a == b
        return a == b
    return len(x) == len(y) and all(fx[0] == fy[0] and len(fx[1]) == len(fy[1])
                                    and all(ex[:3] == ey[:3] and same(ex[3], ey[3]) for ex, ey in zip(fx[1], fy[1]))
                                    for fx, fy in zip(x, y))


def test_queued_writes_go_out_in_the_order_first_written_with_their_last_values():
    b = writer()
    b._pub = Pub()
    b.write("me.x", 0.5, 1)
    b.write_many({"me.k": 3, "me.x": 0.25}, 2)
    b.write("me.a", np.arange(12.0), 3)
    b.end_step()  # nothing read the pending dict: every entry went from the writer's queue
    b.write("me.k", 4, 4)
    b.end_step()
    assert frames_of(b._pub) == [(1, [("me.x", 2, 2, 0.25), ("me.k", 1, 2, 3), ("me.a", 1, 3, list(np.arange(12.0)))]),
                                 (2, [("me.k", 2, 4, 4)])]
    assert not b._pending_state


def test_a_row_someone_holds_is_never_changed_and_one_nobody_holds_is_reused():
    bc, _ = writers()
    bc.write("me.x", 0.5, t_ns=1)
    held = bc._table["me.x"]
    bc.write("me.x", 0.25, t_ns=2)
    assert held == (0.5, 1, 1, bc.incarnation, held[4])  # a reader's row stays as it read it
    row = bc._table["me.x"]
    assert row[:3] == (0.25, 2, 2) and bc._pending_state["me.x"] is row
    bc.write("me.x", 0.375, t_ns=3)  # the frame to come holds it: a new row
    assert row[:3] == (0.25, 2, 2) and bc._table["me.x"][:3] == (0.375, 3, 3)
    bc._pub = type("Pub", (), {"put": lambda self, payload: None})()
    bc.flush(force=True)
    row = bc._table["me.x"]
    address = id(row)
    del row, held
    bc.write_many({"me.x": 0.125, "me.k": 3}, t_ns=4)  # no one holds it: the same tuple, its items new
    row = bc._table["me.x"]
    assert id(row) == address and row[:4] == (0.125, 4, 4, bc.incarnation) and gc.is_tracked(row)
    assert bc.read("me.x").value == 0.125 and bc._pending_state["me.x"] is row


def test_a_c_write_follows_the_row_whatever_stored_it():
    """The C writer remembers each output's row while the table is unchanged: a row stored by anything else (the
    Python path, a confirm, a store into the table itself) is the one the next C write follows."""
    bc, bp = writers()
    stores = [lambda b: b.write("me.x", 2),  # an int for a float64: the Python path's
              lambda b: b.confirm(["me.x"]),
              lambda b: b._table.__setitem__("me.x", b._table["me.x"][:2] + (b._table["me.x"][2] + 5,)
                                             + b._table["me.x"][3:]),
              lambda b: b.write(Name("me.x"), 0.75, 9)]  # a name with no slot: C, by the dict
    for k, store in enumerate(stores):
        for b in (bc, bp):
            b.write("me.x", k / 8, 10 + k)
            b.write("me.k", k, 10 + k)  # another output's row in place meanwhile
            store(b)
        write_each_both(bc, bp, {"me.x": k / 4, "me.k": k + 1}, t_ns=20 + k)
    assert bc.read("me.x").seq == bp.read("me.x").seq == 15 and same_rows(bc._table, bp._table)


def test_an_int_someone_holds_is_never_changed_and_one_nobody_holds_is_reused():
    bc, _ = writers()
    bc._pub = type("Pub", (), {"put": lambda self, payload: None})()

    def write(v, t_ns=None):
        seq = bc.write("me.x", v, t_ns)
        bc.flush(force=True)  # the frame to come holds the row no more: the next write may reuse it
        return seq

    small = 256
    for k in range(small):
        write(k / 1024)
    assert bc._table["me.x"][2] is small  # CPython's shared small int, never one of its own
    seq, mine = write(0.5), 10**12 + 7
    sample, t_held = bc.read("me.x"), write(0.25, t_ns=mine)
    before = tuple(sample)
    for _ in range(3):
        write(0.125)
    assert tuple(sample) == before and seq == small + 1 and mine == 10**12 + 7  # held: never changed
    del sample, seq, t_held
    write(0.0625)
    row = bc._table["me.x"]
    ints = [id(x) for x in row[1:5]]
    del row
    t0 = time.time_ns()
    assert write(0.03125) == small + 7  # no one holds them: the same ints, their values new
    row = bc._table["me.x"]
    assert row[:3] == (0.03125, row[1], small + 7) and row[1] >= t0
    assert ([id(x) for x in row[1:5]] == ints) == (sys.version_info < (3, 12))  # in place: CPython < 3.12's ints
    assert row[4] >= time.monotonic_ns() - 10**9 and bc.read("me.x").seq == small + 7


def test_writes_by_any_objects_of_a_name_store_what_python_stores():
    bc, bp = writers()
    # 200 str objects of one name, more than the writer's compiled plans keep, and str subclasses of two names
    copies = ["".join(["me.", "x"]) for _ in range(200)] + [Name("me.x"), Name("me.k"), Name("me.s")]
    for k, name in enumerate(copies * 2):
        values = {name: k if name == "me.k" else value(OUT["me.s"], k) if name == "me.s" else k / 1024}
        write_each_both(bc, bp, values)
        write_both(bc, bp, values)
    held = next(r for r in gc.get_referents(bc._writer) if type(r) is list and len(r) >= 16)
    names = [n for n in held[::2] if n is not None]
    assert 0 < len(names) <= len(held) // 4 and all(type(n) is str for n in names)  # half the slots at most


def test_the_c_writes_take_their_arguments_as_the_python_ones():
    bc, bp = writers()
    for b in (bc, bp):
        assert b.write(name="me.x", value=0.5, t_ns=3) == 1 and b.write("me.x", 0.5, t_ns=4) == 2
        assert b.write_many(values={"me.x": 0.25}, t_ns=5) == [3] and b.write_many({"me.x": 0.5}, 6) == [4]
    assert same_rows(bc._table, bp._table)
    for call in (lambda b: b.write("me.x"), lambda b: b.write("me.x", 0.5, 1, 2), lambda b: b.write("me.x", 0.5, t=1),
                 lambda b: b.write("me.x", 0.5, name="me.x"), lambda b: b.write_many(), lambda b: b.write_many({}, 1, 2)):
        for b in (bc, bp):
            with pytest.raises(TypeError):
                call(b)
    assert bc._table["me.x"][2] == 4  # the seqs were stored by C


@pytest.mark.parametrize("make", [threading.Lock, lambda: rx.Lock()], ids=["threading", "C"])
def test_the_c_lock_behaves_as_threadings(make):
    lock = make()
    assert lock.acquire() and lock.locked() and not lock.acquire(False) and not lock.acquire(timeout=0.01)
    got = []
    t = threading.Thread(target=lambda: got.append(lock.acquire(timeout=10)))  # waits with the GIL released
    t.start()
    lock.release()
    t.join(timeout=10)
    assert got == [True] and lock.locked()
    lock.release()
    with lock:
        assert lock.locked()
    assert not lock.locked()
    for bad, exc in (({"blocking": False, "timeout": 1}, ValueError), ({"timeout": -2}, ValueError),
                     ({"timeout": "x"}, TypeError), ({"wait": 1}, TypeError)):
        with pytest.raises(exc):
            lock.acquire(**bad)
    with pytest.raises(RuntimeError):
        lock.release()


@pytest.mark.parametrize("timeout", [-1, 10])
def test_a_signal_handler_interrupts_a_wait_for_the_c_lock(timeout):
    import signal

    class Interrupted(Exception):
        pass

    def handler(signum, frame):
        raise Interrupted

    lock, before = rx.Lock(), signal.signal(signal.SIGUSR1, handler)
    main = threading.main_thread().ident
    sender = threading.Timer(0.2, lambda: signal.pthread_kill(main, signal.SIGUSR1))
    rescue = threading.Timer(5, lock.release)  # a wait the signal did not end ends here, and the test fails
    try:
        lock.acquire()
        sender.start()
        rescue.start()
        t0 = time.monotonic()
        with pytest.raises(Interrupted):
            lock.acquire(timeout=timeout)  # held: only the handler's exception ends the wait
        rescue.cancel()
        assert time.monotonic() - t0 < 4  # the handler ran in the wait, not after the rescue
    finally:
        sender.cancel()
        rescue.cancel()
        signal.signal(signal.SIGUSR1, before)
    assert lock.locked()
    lock.release()
    got = []
    t = threading.Thread(target=lambda: got.append(lock.acquire()))  # a wait for ever, woken by the release
    lock.acquire()
    t.start()
    lock.release()
    t.join(timeout=10)
    assert got == [True] and lock.locked()


def test_a_condition_waits_and_wakes_on_the_c_lock():
    cond = threading.Condition(rx.Lock())
    box = []
    def waiter():
        with cond:
            box.append(cond.wait_for(lambda: len(box) == 1, timeout=10))
    t = threading.Thread(target=waiter)
    t.start()
    with cond:
        box.append("set")
        cond.notify_all()
    t.join(timeout=10)
    assert box == ["set", True]
    with cond:
        assert not cond.wait(timeout=0.01)  # a timed-out wait gives the lock back taken
    with pytest.raises(RuntimeError):
        cond.notify()  # not held


def test_a_c_write_wakes_a_thread_waiting_for_it():
    b = writer()
    got = []
    waiter = threading.Thread(target=lambda: got.append(b.wait("me.x", newer_than=0, timeout=10)))
    waiter.start()
    wait_for(lambda: b._writer.waiting == 1, what="the waiter to wait")
    b.write("me.x", 0.25)
    waiter.join(timeout=10)
    assert got[0].value == 0.25 and b._writer.waiting == 0


def test_a_c_write_waits_for_the_bus_lock():
    b = writer()
    done = threading.Event()
    with b._lock:
        t = threading.Thread(target=lambda: (b.write("me.x", 0.5), done.set()))
        t.start()
        assert not done.wait(0.05) and "me.x" not in b._table  # held: nothing stored yet
    t.join(timeout=10)
    assert done.is_set() and b._table["me.x"][0] == 0.5


def test_writes_on_two_threads_while_a_third_sends_and_merges_lose_and_repeat_nothing():
    """Two threads write while the main one sends frames and reads the pending dict (a merge of the queue, as
    the Python paths make): each output's seqs go out in order, none twice, the last one its last write's."""
    b = writer(period=1e-6)  # the budget refills at once: every end_step sends
    b._pub = Pub()
    n = 3000

    def writes(name: str) -> None:
        for k in range(n):
            b.write(name, float(k))

    before = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # the GIL changes hands between most writes
    try:
        threads = [threading.Thread(target=writes, args=(name,)) for name in ("me.x", "me.z")]
        for t in threads:
            t.start()
        k = 0
        while any(t.is_alive() for t in threads):  # mostly merges: writes then find entries in the dict
            b.end_step() if k % 4 == 3 else len(b._pending_state)
            k += 1
        for t in threads:
            t.join(timeout=30)
    finally:
        sys.setswitchinterval(before)
    b.flush(force=True)
    for name in ("me.x", "me.z"):
        seqs = [e[1] for f in b._pub.frames for e in f.entries if e[0] == name]
        assert seqs == sorted(set(seqs)) and seqs[-1] == n
    assert all(len({e[0] for e in f.entries}) == len(f.entries) for f in b._pub.frames)


def test_writes_after_a_frame_went_out_go_into_the_next():
    b = writer()
    sent = []
    b._pub = type("Pub", (), {"put": lambda self, payload: sent.append(codec.decode_frame(payload))})()
    for k, v in enumerate((0.5, -0.5)):
        b.write("me.x", v, 9 + k)
        b.write_many({"me.s": np.full(3, v)}, 9 + k)
        b.flush(force=True)
    assert [[(e[0], e[1]) for e in f.entries] for f in sent] == [[("me.x", 1), ("me.s", 1)], [("me.x", 2), ("me.s", 2)]]
    assert not b._pending_state and not b._pending_stream


class Pub:
    """A frame publisher that keeps what it was given, decoded."""

    def __init__(self) -> None:
        self.frames: list[codec.Frame] = []

    def put(self, payload: bytes) -> None:
        self.frames.append(codec.decode_frame(payload))


def frames_of(pub: Pub) -> list:
    """(frame_seq, entries) of each frame, arrays as lists."""
    return [(f.frame_seq, [(*e[:3], e[3].tolist() if isinstance(e[3], np.ndarray) else e[3]) for e in f.entries])
            for f in pub.frames]


def test_the_c_end_step_sends_defers_and_leaves_blobs_as_the_python_one():
    bc, bp = writer(period=10.0), writer(python=True, period=10.0)  # the budget refills in seconds: no race
    bp.incarnation = bc.incarnation
    for b in (bc, bp):
        b._pub, b._blob_pub = Pub(), Pub()
        for k in range(3):  # the burst's two frames go at once, the third waits for the flusher
            b.write_many({"me.x": 0.5 + k, "me.s": np.full(3, float(k)), "me.a": np.arange(12.0) + k}, 10 + k)
            b.end_step()
        assert b.tx_frames == 2 and b._flush_at is not None and b._pending_state
        b.end_step()  # deferred already: nothing changes
        assert b.tx_frames == 2
        b.flush(force=True)
        b.write("me.blob", b"\x01", 20)
        b._budget = 2.0
        b.end_step()
        b.end_step()  # nothing left
    assert bc.end_step is not Bus.end_step and bc.end_step.__self__ is bc._writer  # the C path was taken
    assert frames_of(bc._pub) == frames_of(bp._pub) and len(bc._pub.frames) == 3
    assert frames_of(bc._blob_pub) == frames_of(bp._blob_pub) == [(4, [("me.blob", 1, 20, b"\x01")])]
    assert bc.tx_frames == bp.tx_frames == 3 and bc._frame_seq == bp._frame_seq == 4
    assert not (bc._pending_state or bc._pending_stream or bc._pending_blob)


def test_an_end_step_while_another_thread_sends_waits_for_it():
    b = writer()
    b._pub = Pub()
    b.write("me.x", 0.5, 1)
    done = threading.Event()

    def step() -> None:
        b.end_step()
        done.set()

    with b._send_lock:  # another sender holds it: the C path leaves the frame to Python's, which waits
        t = threading.Thread(target=step, daemon=True)
        t.start()
        assert not done.wait(0.05)
        assert b.tx_frames == 0
    t.join(timeout=10)
    assert done.is_set() and frames_of(b._pub) == [(1, [("me.x", 1, 1, 0.5)])]


def test_the_writers_send_fields_take_only_their_types():
    b = writer()
    for name, bad in (("pending", []), ("stream_list", {}), ("blobs", None), ("flush_at", "soon")):
        with pytest.raises(TypeError, match="a Writer's field must be"):
            setattr(b._writer, name, bad)
    b._flush_at, b._pub = 1.5, None
    assert b._writer.flush_at == 1.5 and b._writer.pub is None


def test_tuple_of_makes_the_namedtuple_tuple_new_makes():
    from dsim.bus import Sample
    make = rx.tuple_of(Sample)
    row = (np.ones(2), 5, 6, 7, 8)
    s = make(row)
    assert type(s) is Sample and s == tuple.__new__(Sample, row) and s.value is row[0] and s.seq == 6
    assert make(()) == () and type(make(())) is Sample
    del row
    gc.collect()
    assert s.value.tolist() == [1.0, 1.0]  # it holds its items
    for bad in ([1, 2], None):
        with pytest.raises(TypeError, match=r"tuple_of\(Sample\) takes one tuple"):
            make(bad)
    for cls in (int, tuple):
        with pytest.raises(TypeError, match="tuple subclass"):
            rx.tuple_of(cls)


def test_a_bus_and_its_c_writer_are_collected():
    b = writer()
    b.write("me.x", 0.5)
    gone = weakref.ref(b)
    del b
    gc.collect()
    assert gone() is None


# ------------------------------------------------------------------------------------------------ frame
wire_values = st.one_of(
    st.floats(allow_nan=True), st.booleans(), st.integers(-2**64, 2**64), st.text(max_size=40),
    st.binary(max_size=300), st.builds(lambda c, d: tuple.__new__(msgpack.ExtType, (c, d)), st.integers(-128, 127), st.binary(max_size=70000)),
    st.builds(codec.wire, st.sampled_from([np.zeros(3), np.arange(12.0), np.ones((2, 3), dtype=bool)])),
    st.none(), st.lists(st.integers(), max_size=2))
frame_entries = st.tuples(st.text(min_size=1, max_size=300), st.integers(-2**63, 2**64 - 1),
                          st.integers(-2**63, 2**63 - 1), wire_values)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.text(max_size=40), st.integers(-2**63, 2**64 - 1), st.integers(0, 2**64), st.integers(-2**63, 2**63 - 1),
       st.integers(0, 255), st.lists(frame_entries, max_size=5), st.lists(frame_entries, max_size=20))
def test_frame_packs_the_bytes_msgpack_packs_or_leaves_the_frame_to_it(process, inc, seq, t, flags, state, stream):
    state = {e[0]: e for e in state}
    got = rx.frame(process, inc, seq, t, flags, state, stream)
    try:
        want = codec.encode_frame(process, inc, seq, t, flags, list(state.values()) + stream)
    except Exception:  # noqa: BLE001 - msgpack refuses it: so must C
        assert got is None
        return
    assert got is None or got == want
    if all(type(v) is not list and v is not None for *_, v in [*state.values(), *stream]) and inc < 2**63 and seq < 2**63 \
            and all(e[1] < 2**63 and (type(e[3]) is not int or -2**63 <= e[3] < 2**63) for e in [*state.values(), *stream]):
        assert got == want, "a frame of the types dsim sends must take the C path"


@pytest.mark.parametrize("length", [0, 1, 31, 32, 255, 256, 65535, 65536])
def test_frame_packs_each_size_of_name_and_int_head_as_msgpack_does(length):
    """Every msgpack head the C heads write, at each edge of its sizes: an entry's name, seq and time."""
    edges = [0, 127, 128, 255, 256, 65535, 65536, 2**32 - 1, 2**32, 2**63 - 1,
             -1, -32, -33, -128, -129, -2**15, -2**15 - 1, -2**31, -2**31 - 1, -2**63]
    for name in ("n" * length, "é" * length):
        entries = [(name, k, k, 0.5) for k in edges]
        assert rx.frame("p", 1, 2, 3, 0, {}, entries) == codec.encode_frame("p", 1, 2, 3, 0, entries)


def test_the_bus_sends_the_frame_msgpack_would_have():
    b = writer()
    sent = []
    b._pub = type("Pub", (), {"put": lambda self, payload: sent.append(payload)})()
    b.write_many({"me.a": np.arange(12.0), "me.s": np.ones(3), "me.x": 0.5, "me.k": -7, "me.f": True, "me.t": "é"}, 9)
    entries = b._entries(b._pending_state) + b._pending_stream
    b.flush(force=True)
    assert sent == [codec.encode_frame("me", b.incarnation, 1, codec.decode_frame(sent[0]).t_ns, 0, entries)]


@pytest.mark.parametrize("call", [
    lambda: rx.frame("p", 1, 2, 3, 0, [], []), lambda: rx.frame("p", 1, 2, 3, 0, {}), lambda: rx.encode([], None),
    lambda: rx.writer(None, [], {}, {}, None, None, None, ()), lambda: rx.apply("x", "p", 1, {}, {}, {}, False, np.zeros(5, np.int64), []),
    lambda: rx.apply(b"x", "p", 1, {}, {}, {}, False, np.zeros(5), []),
    lambda: rx.apply(b"x", "p", 1, {}, {}, {}, False, np.zeros(5, np.int64), ()),
])
def test_wrong_arguments_are_a_type_error_that_names_them(call):
    with pytest.raises(TypeError, match=r"\(\) (argument \d must be|takes \d+ arguments)"):
        call()


EDGES = [0, 1, 2, 4, 8, 15, 16, 17, 31, 32, 255, 256, 65535, 65536]
INT_EDGES = [s * (2**k + d) for k in (5, 7, 8, 15, 16, 30, 31, 32, 60, 62, 63) for d in (-1, 0, 1) for s in (1, -1)
             if -2**63 <= s * (2**k + d) < 2**63]


@pytest.mark.parametrize("values", [
    INT_EDGES, [0.0, -0.0, math.inf, math.nan, 1e300, True, False],
    ["x" * n for n in EDGES] + ["é" * 20], [b"y" * n for n in EDGES],
    [tuple.__new__(msgpack.ExtType, (c, b"z" * n)) for n in EDGES for c in (1, -128, 127)],
], ids=["ints", "floats-bools", "str", "bin", "ext"])
def test_frame_packs_every_msgpack_form_as_msgpack_does(values):
    state = {f"p.v{k}": (f"p.v{k}" * (k % 40), k, -k, v) for k, v in enumerate(values)}
    stream = [("p.s", i, i, v) for i, v in enumerate(values)] * 3  # more than 65535 bytes, 16 entries
    for inc in INT_EDGES:
        got = rx.frame("p" * (len(values) % 40), inc, inc, inc, 0, state, stream)
        assert got == codec.encode_frame("p" * (len(values) % 40), inc, inc, inc, 0, list(state.values()) + stream)


def test_a_zenoh_thread_keeps_its_python_state_once_kept(router):
    """zenoh-python makes a Python thread state for each callback on its own threads and frees it after; once
    keep_thread_state ran on such a thread (the C receiver runs it), its later callbacks share one state: a
    threading.local set in one is there in the next (without the keep, every callback would see a new one)."""
    local, seen, kept = threading.local(), [], []

    def on_sample(sample: zenoh.Sample) -> None:
        kept.append((threading.get_native_id(), codec.native.keep_thread_state()))
        local.n = getattr(local, "n", 0) + 1
        seen.append(local.n)

    zs, zp = zenoh.open(zenoh_config(peer_settings(router))), zenoh.open(zenoh_config(peer_settings(router)))
    try:
        zs.declare_subscriber("keep/x", zenoh.handlers.Callback(on_sample, indirect=False))
        pub = zp.declare_publisher("keep/x")
        wait_for(lambda: pub.put(b"x") or bool(seen), what="the subscriber's first sample")
        for _ in range(20):
            pub.put(b"x")
        wait_for(lambda: len(seen) >= 21, what="21 samples")
    finally:
        zp.close()
        zs.close()
    threads = {tid for tid, _ in kept}
    assert all(sum(k for t, k in kept if t == tid) <= 1 for tid in threads)  # kept once per thread at most
    assert max(seen) >= 2  # a later callback found the local an earlier one set on its thread
