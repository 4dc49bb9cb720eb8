"""tools/bench_bus.py's bookkeeping: the slot order, the interleaved rate loop's slots, and the figures made
from a ring reader's frame notes (no zenoh: the loop runs plain steps, the notes are given)."""

from __future__ import annotations

import numpy as np

from tools.bench_bus import STALE_NS, RecordingBus, interleaved_loop, turns

MS = 1_000_000


def test_turns_mirror_every_other_round():
    assert turns(("a", "b"), 3) == ["a", "b", "a", "b", "a", "b"]
    assert turns(("a", "b"), 3, mirrored=True) == ["a", "b", "b", "a", "a", "b"]
    assert turns(("x", "y", "z"), 2) == ["x", "y", "z", "x", "y", "z"]


def test_each_slot_runs_its_step_for_the_ticks_it_reports():
    ran: list[str] = []
    steps = {name: (lambda name=name: ran.append(name)) for name in ("a", "b")}
    order = ["a", "b", "b", "a"]
    count = [0]

    def counters() -> dict[str, int]:
        count[0] += 1
        return {"marks": count[0]}

    slots = interleaved_loop(500.0, 0.02, steps, order, counters=counters)
    indices = [s["slot"] for _, s, _, _ in slots]
    assert indices and indices == sorted(set(indices))  # in order; a slot that a stall skipped whole is missing
    assert all(name == order[s["slot"]] for name, s, _, _ in slots)
    assert [name for name, s, _, _ in slots for _ in range(s["ticks"])] == ran  # every tick ran its slot's step
    assert all(s["ticks"] == len(late) and s["counts"]["marks"] == 1 for _, s, late, _ in slots)  # a mark each
    windows = [w for _, _, _, w in slots]
    assert all(t0 < t1 for t0, t1 in windows)
    assert all(a[1] == b[0] for a, b in zip(windows, windows[1:]))  # one slot ends where the next begins
    assert all(s["cpu_s"] >= 0 and s["wall_s"] > 0 for _, s, _, _ in slots)


def test_frame_notes_give_latencies_skips_and_stale_gaps_beyond_the_writers_pauses():
    bus = RecordingBus("bench", "w0", source="w1", state="w1.state", inputs=["w1.state"])
    t = 1_000 * MS  # header times; each frame readable 0.2 ms after it left, entered 0.05 ms before that
    writes = [(0, 1), (1, 2), (2, 2), (3, 4), (4, 5), (20, 6), (520, 7), (521, 8)]  # ms of the write, its seq
    arrivals = {20: 35}  # the frame written at 20 ms arrives at 35 ms: a reader 15 ms without a newer value
    for ms, seq in writes:
        readable = t + arrivals.get(ms, ms) * MS + MS // 5
        bus.marks.append((readable - MS // 20, readable, t + ms * MS, t + ms * MS, seq))
    figures, arrays = bus.frames()
    assert figures == {"state_skips": 1, "state_skipped": 1, "stale_gaps": 1}  # seq 2 -> 4; 5 -> 6 at 35 ms;
    # 6 -> 7 came 500 ms later, but so was it written (the writer paused): not a stale gap
    assert np.array_equal(arrays["sent"], [t + ms * MS for ms, _ in writes])
    assert np.array_equal(arrays["rx_path"], [MS // 20] * len(writes))
    assert arrays["lat"][0] == MS // 5 and arrays["lat"][5] == 15 * MS + MS // 5
    assert len(arrays["lat_write"]) == len(writes) - 1  # the frame that repeated seq 2 brought no new value
    assert STALE_NS == 10 * MS
