"""`dsim monitor`: the rate estimator, value formatting, and collect/render against real zenoh on loopback."""

from __future__ import annotations

import io
import json
import os
import pty
import signal
import threading
import time

import numpy as np
import pytest
from rich.console import Console

from dsim import Var
from dsim.monitor import (ProcRow, RateEstimator, Rows, VarRow, collect, compact, header, render, run_monitor,
                          state_text)
from dsim.runtime import health_var
from tests.conftest import wait_for

S = 1_000_000_000  # ns


# ---------------------------------------------------------------- the rate estimator, on synthetic seqs
def feed(est: RateEstimator, seqs, period_s: float, every: int = 1, t0: float = 100.0, inc: int = 7) -> float:
    """Writes seq k at t0 + k * period; the estimator sees one in `every` of them. Returns the last time."""
    t = t0
    for k in seqs:
        t = t0 + k * period_s
        if k % every == 0:
            est.update(k, int(t * S), inc, now=t)
    return t


def test_rate_of_a_steady_writer_seen_sparsely():
    est = RateEstimator(window=2.0)
    assert est.rate(now=0.0) is None
    t = feed(est, range(1, 1001), 0.01, every=25)  # 100 Hz seen at 4 Hz: the seq gaps carry the count
    assert est.rate(now=t) == pytest.approx(100.0)


def test_rate_counts_skipped_seqs_of_a_stream():
    est = RateEstimator()
    t = feed(est, range(0, 5000, 5), 0.001)  # 1 kHz, every 5th sample seen
    assert est.rate(now=t) == pytest.approx(1000.0)


def test_rate_uses_only_the_window():
    est = RateEstimator(window=2.0)
    t = feed(est, range(1, 301), 0.1)  # 10 Hz for 30 s
    t = feed(est, range(301, 1301), 0.001, t0=t - 0.301)  # then 1 kHz for 1 s
    assert est.rate(now=t) > 300  # the slow past is mostly forgotten
    t = feed(est, range(1301, 3301), 0.001, t0=t - 1.301)  # 2 s more at 1 kHz
    assert est.rate(now=t) == pytest.approx(1000.0, rel=0.01)


def test_rate_drops_to_zero_when_the_writer_stops():
    est = RateEstimator(window=2.0)
    t = feed(est, range(1, 201), 0.01)
    assert est.rate(now=t + 1.0) == pytest.approx(100.0)
    assert est.rate(now=t + 2.5) == 0.0


def test_rate_of_a_writer_slower_than_the_window():
    est = RateEstimator(window=2.0)
    t = feed(est, range(1, 5), 3.0)  # one write every 3 s
    assert est.rate(now=t + 1.0) == pytest.approx(1 / 3)
    assert est.rate(now=t + 9.5) == 0.0  # three intervals without a write: stopped


def test_rate_restarts_with_a_new_incarnation_or_a_clock_going_back():
    est = RateEstimator()
    t = feed(est, range(1, 201), 0.01, inc=1)
    est.update(1, int(t * S), incarnation=2, now=t)  # the writer restarted: seqs begin again
    assert est.rate(now=t) is None
    t2 = feed(est, range(2, 102), 0.02, t0=t - 0.02, inc=2)
    assert est.rate(now=t2) == pytest.approx(50.0)
    est.update(500, int((t2 - 10) * S), incarnation=2, now=t2)  # same writer, time went back
    assert est.rate(now=t2) is None
    assert est.rate(now=t2 + 2.0) == 0.0  # one point, watched for a whole window: not updating


# ---------------------------------------------------------------- formatting
def test_compact_arrays_strings_and_numbers():
    assert compact(np.array([0.12, -0.5, 0.866])) == "[0.12, -0.5, 0.866]"
    long = compact(np.linspace(-1.0, 1.0, 12), 30)
    assert long == "[-1, -0.8182, … ] (12)" and len(long) <= 30
    huge = compact(np.arange(1_000_000.0), 40)
    assert huge.startswith("[0, 1, 2, ") and huge.endswith(", … ] (1000000)") and len(huge) <= 40
    assert compact(np.ones((2, 2), np.int64)) == "[1, 1, 1, 1] (2×2)"
    assert compact(np.ones((30, 4)), 30).endswith("… ] (30×4)")
    assert compact(np.array([True, False])) == "[true, false]"
    assert compact("x" * 100, 20) == "x" * 19 + "…"
    assert compact("two\nlines") == "two⏎lines"
    assert compact(b"\x00" * 9) == "<9 bytes>"
    assert compact(3.14159265) == "3.142" and compact(-1.23456e-7) == "-1.235e-07"
    assert compact(123456789) == "123456789"  # counters in full
    assert compact(True) == "true"


def lines(renderable, width: int, color: bool = False) -> list[str]:
    console = Console(file=io.StringIO(), width=width, force_terminal=color, color_system="standard" if color else None)
    console.print(renderable)
    return console.file.getvalue().rstrip("\n").split("\n")


def synthetic(n_procs: int, n_vars: int) -> Rows:
    procs = [ProcRow(f"p{i}", "localhost", 100 + i, True, {"state": "running"}, 0.1, 10.0) for i in range(n_procs)]
    vars_ = [VarRow(f"p0.v{i:02d}", "state", float(i), "m", 0.01, 10.0) for i in range(n_vars)]
    return Rows("s", procs, vars_, wall=time.time())


def test_render_fits_the_terminal_height():
    rows = synthetic(3, 40)
    for height in (12, 20, 30):
        out = lines(render(rows, 120, height), 120)
        assert len(out) <= height
        assert any(line.startswith("… ") and line.endswith(" more") for line in out)
        assert sum(line.startswith("p0.v") for line in out) + int(out[-1].split()[1]) == 40  # shown + "N more"
        if height >= 20:
            assert all(f"p{i} " in "\n".join(out) for i in range(3))  # a few processes all stay
    out = lines(render(rows, 120, None), 120)  # no height: everything
    assert sum(line.startswith("p0.v") for line in out) == 40 and "more" not in "\n".join(out)
    assert len(lines(render(synthetic(3, 4), 120, 30), 120)) <= 30


def test_render_narrow_screen_keeps_one_line_per_row():
    rows = synthetic(2, 2)
    rows.procs[0].health = {"state": "fault", "last_error": "ValueError: " + "a long story " * 20}
    for width in (60, 80, 100):
        out = lines(render(rows, width, 40), width)
        assert all(len(line) <= width for line in out)
        assert len(out) == 2 + 2 + 2 + 1 + 2 + 2  # header, blank, panel, blank, panel: nothing wrapped


def test_header_without_processes():
    rows = Rows("demo", wall=time.time(), discovering=True)
    assert "discovering" in header(rows).plain
    rows.discovering = False
    assert "no processes in session demo (is `dsim up` running?)" in header(rows).plain


def test_state_colours():
    def row(alive: bool, state: str, age: float = 0.1) -> ProcRow:
        return ProcRow("p", "h", 1, alive, {"state": state}, age, 1.0)

    assert str(state_text(row(True, "running")).style) == "green"
    assert "red" in str(state_text(row(True, "fault")).style)
    assert state_text(row(False, "running")).plain == "not alive"
    assert str(state_text(row(False, "running")).style) == "grey50"
    assert "silent" in state_text(row(True, "running", age=5.0)).plain


# ---------------------------------------------------------------- against a live session
@pytest.fixture
def session(make_bus):
    """alpha: a state var at 100 Hz and a stream at 500 Hz from a thread, plus a health like runtime's; beta: an
    int and a stale float. Yields (alpha, beta, observer) once the observer has every variable."""
    alpha = make_bus("alpha", outputs=[Var("alpha.x", unit="m"), Var("alpha.s", unit="V", kind="stream"),
                                       Var("alpha.arr", shape=(12,), unit="N"), health_var("alpha")],
                     meta={"rate": 100.0})
    beta = make_bus("beta", outputs=[Var("beta.n", "int64", unit="samples"), Var("beta.old", unit="s")])
    health = {"state": "running", "target_hz": 100.0, "rate_hz": 99.5, "cpu_pct": 2.5, "overruns": 3,
              "step_p99_us": 42.0, "rx_latency_p99_us": 1500.0, "rx_rejected": 1, "rx_lost": 2,
              "last_error": "x refused: [bold]no[/bold]"}
    alpha.write("alpha.arr", np.linspace(-1.0, 1.0, 12))
    beta.write("beta.n", 1234567)
    beta.write("beta.old", 2.5, t_ns=time.time_ns() - 5 * S)  # written 5 s ago
    beta.end_step()
    stop = threading.Event()

    def writer() -> None:
        tick, k = time.monotonic(), 0
        while not stop.is_set():
            k += 1
            alpha.write("alpha.x", 0.5 * k)
            for i in range(5):
                alpha.write("alpha.s", float(i))
            if k % 50 == 1:
                alpha.write("alpha.health", json.dumps(health))
            alpha.end_step()
            tick += 0.01  # a drift-free 100 Hz grid
            time.sleep(max(0.0, tick - time.monotonic()))

    thread = threading.Thread(target=writer, daemon=True)
    thread.start()
    obs = make_bus("mon", inputs=("*",), observer=True)
    names = {"alpha.x", "alpha.s", "alpha.arr", "alpha.health", "beta.n", "beta.old"}
    wait_for(lambda: names <= set(obs.names()), 10, what="every variable at the observer")
    yield alpha, beta, obs
    stop.set()
    thread.join(timeout=2)


def test_collect_values_units_rates_and_health(session):
    alpha, _, obs = session
    rates: dict[str, RateEstimator] = {}
    first = obs.read("alpha.x")
    # collect while at least a second of alpha's writes goes by (the rate window is in the writer's time)
    wait_for(lambda: collect(obs, rates) and obs.read("alpha.x").t_ns - first.t_ns > 1.2 * S, 5,
             what="1.2 s of alpha.x")
    rows = collect(obs, rates)
    by_name = {v.name: v for v in rows.vars}
    assert set(by_name) == {"alpha.x", "alpha.s", "alpha.arr", "beta.n", "beta.old"}  # no health vars
    x, s = by_name["alpha.x"], by_name["alpha.s"]
    assert (x.kind, x.unit, s.kind, s.unit) == ("state", "m", "stream", "V")
    assert x.value > first.value and x.value % 0.5 == 0
    assert x.rate == pytest.approx(100.0, rel=0.3)
    assert s.rate == pytest.approx(500.0, rel=0.3)  # stream samples, counted by seq
    assert by_name["beta.n"].value == 1234567 and by_name["beta.n"].unit == "samples"
    assert not x.stale and not s.stale
    assert len(obs.take("alpha.s")) < 100  # collect keeps the stream queue drained

    procs = {p.name: p for p in rows.procs}
    assert set(procs) == {"alpha", "beta"}
    a, b = procs["alpha"], procs["beta"]
    assert (a.host, a.pid, a.alive, a.target_hz) == ("localhost", os.getpid(), True, 100.0)
    assert a.health["state"] == "running" and a.health["overruns"] == 3
    assert b.health == {} and b.target_hz is None

    text = "\n".join(lines(render(rows, 160, 40), 160))
    for needle in ("alpha.x", "alpha.s", "beta.n", "running", "100 Hz", "99.5", "42 µs", "1.5 ms", "1/2",
                   "x refused: [bold]no[/bold]", "[-1, -0.8182", "(12)", "1234567", "samples"):
        assert needle in text, needle


def test_stale_variable_is_flagged(session):
    _, beta, obs = session
    rows = collect(obs, {})
    old = next(v for v in rows.vars if v.name == "beta.old")
    assert old.stale and 4.5 < old.age < 10
    assert not next(v for v in rows.vars if v.name == "alpha.x").stale
    colored = next(line for line in lines(render(rows, 160, 40), 160, color=True) if "beta.old" in line)
    assert "\x1b[1;33m" in colored and "5." in colored  # the age in bold yellow
    beta.write("beta.old", 3.0)  # updated again: fresh
    beta.end_step()
    wait_for(lambda: not next(v for v in collect(obs, {}).vars if v.name == "beta.old").stale, 5,
             what="beta.old fresh")


def test_process_that_ends_is_shown_not_alive(session):
    _, beta, obs = session
    beta.close()
    wait_for(lambda: not next(p for p in collect(obs, {}).procs if p.name == "beta").alive, 5, what="beta gone")
    text = "\n".join(lines(render(collect(obs, {}), 160, 40), 160))
    assert "not alive" in text


def test_plain_snapshots_when_not_a_terminal(session):
    _, _, obs = session
    out = io.StringIO()
    t = time.monotonic()
    assert run_monitor(obs, duration=1.5, out=out) == 0
    assert time.monotonic() - t < 3.0
    text = out.getvalue()
    assert "\x1b" not in text  # no escape codes in a pipe
    assert text.count("dsim monitor  session") == 2  # at 1 s and at the end
    for needle in ("alpha", "beta", "alpha.x", "alpha.s", "beta.n", "running"):
        assert needle in text, needle


def test_ctrl_c_ends_the_monitor(make_bus):
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler, "SIGINT is not Ctrl-C's here"
    obs = make_bus("mon", inputs=("*",), observer=True)
    out = io.StringIO()
    sent = []

    def interrupt() -> None:
        wait_for(lambda: "dsim monitor" in out.getvalue(), 5, what="a first snapshot")
        sent.append(time.monotonic())
        signal.pthread_kill(threading.main_thread().ident, signal.SIGINT)

    threading.Thread(target=interrupt, daemon=True).start()
    t = time.monotonic()
    assert run_monitor(obs, duration=10.0, out=out) == 0
    ran = time.monotonic() - t
    assert sent, f"no first snapshot within 5 s (the monitor ran {ran:.2f} s)"
    assert ran < 5.0, f"SIGINT sent {sent[0] - t:.2f} s in, the monitor ran {ran:.2f} s"


def test_full_screen_on_a_terminal(make_bus):
    obs = make_bus("mon", inputs=("*",), observer=True)
    master, slave = pty.openpty()
    got = bytearray()

    def drain() -> None:  # a pty holds little: read it while the monitor writes
        while chunk := _read(master):
            got.extend(chunk)

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    with os.fdopen(slave, "w", encoding="utf-8") as tty:
        assert run_monitor(obs, duration=0.6, out=tty) == 0
    reader.join(timeout=2)
    os.close(master)
    screen = got.decode(errors="replace")
    assert "\x1b[?1049h" in screen and "\x1b[?1049l" in screen  # the alternate screen, entered and left
    assert screen.count("dsim monitor  session") >= 2  # redrawn at 4 Hz
    assert "\x1b[2J" not in screen  # redraws go home and overwrite, never clear: no flicker


def _read(fd: int) -> bytes:
    try:
        return os.read(fd, 65536)
    except OSError:  # EIO once the slave side is closed
        return b""
