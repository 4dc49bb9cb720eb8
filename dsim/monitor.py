"""`dsim monitor`: a live full-screen table of the processes and variables of a session.

Collecting (`collect`) and drawing (`render`) are plain functions so that they can be tested without a
terminal; `run_monitor` only paces them, into a `rich.live.Live` screen on a terminal, else into plain
text snapshots once a second.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from typing import IO, Any, Iterator

import numpy as np
from rich import box
from rich.console import Console, Group, RenderableType
from rich.live import Live
from rich.table import Table
from rich.text import Text

from .bus import Bus

REFRESH_S = 0.25  # a terminal redraws at 4 Hz
PLAIN_S = 1.0  # one text snapshot a second when not a terminal
WINDOW_S = 2.0  # the update rate is averaged over this much of the writer's time
STALE_S = 1.0  # a variable older than this is highlighted
HEALTH_STALE_S = 2.0  # health arrives at 2 Hz: a process silent this long is suspect
DISCOVERY_S = 2.0  # before this, an empty session is still "discovering"
PLAIN_WIDTH = 160  # width of piped snapshots when $COLUMNS does not say


class RateEstimator:
    """The update rate of one variable from its seq numbers, which count every write (stream samples too)."""

    def __init__(self, window: float = WINDOW_S) -> None:
        self.window = window
        self._points: deque[tuple[float, int]] = deque()  # (writer time s, seq) at each change seen
        self._incarnation: int | None = None
        self._since = 0.0  # monotonic time of the first observation
        self._changed = 0.0  # monotonic time of the last observed change

    def update(self, seq: int, t_ns: int, incarnation: int = 0, now: float | None = None) -> None:
        """Feed the latest sample; calls may be as sparse as the caller likes, since gaps are in the seqs."""
        now = time.monotonic() if now is None else now
        t = t_ns * 1e-9
        if self._points:
            last_t, last_seq = self._points[-1]
            if seq == last_seq and incarnation == self._incarnation:
                return
            # a restarted writer (seqs anew) or a clock that went back: the old points mean nothing now
            if incarnation != self._incarnation or seq < last_seq or t <= last_t:
                self._points.clear()
        if not self._points:
            self._incarnation, self._since = incarnation, now
        else:
            self._changed = now
        self._points.append((t, seq))
        # keep the points of the last window, but always two, so that a writer slower than the window still has a rate
        while len(self._points) > 2 and self._points[0][0] < t - self.window:
            self._points.popleft()

    def rate(self, now: float | None = None) -> float | None:
        """Updates per second; 0.0 once the writer has gone quiet, None while there is too little to tell."""
        now = time.monotonic() if now is None else now
        if len(self._points) >= 2:
            (t0, s0), (t1, s1) = self._points[0], self._points[-1]
            interval = (t1 - t0) / (s1 - s0)
            if now - self._changed <= max(self.window, 3 * interval):
                return (s1 - s0) / (t1 - t0)
            return 0.0
        return 0.0 if self._points and now - self._since >= self.window else None


@dataclass
class ProcRow:
    """One line of the process panel; `health` is the process's last health JSON ({} if none)."""

    name: str
    host: str
    pid: Any
    alive: bool
    health: dict[str, Any]
    health_age: float | None
    target_hz: float | None


@dataclass
class VarRow:
    """One line of the variable panel, with the raw value (`compact` formats it)."""

    name: str
    kind: str
    value: Any
    unit: str
    age: float
    rate: float | None

    @property
    def stale(self) -> bool:
        return self.age > STALE_S


@dataclass
class Rows:
    """Everything one screen shows."""

    session: str
    procs: list[ProcRow] = field(default_factory=list)
    vars: list[VarRow] = field(default_factory=list)
    discovering: bool = False
    wall: float = 0.0


def is_health(name: str) -> bool:
    """`<process>.health`, the runtime's health JSON (process names have no dots)."""
    return name.count(".") == 1 and name.endswith(".health")


def collect(bus: Bus, rates: dict[str, RateEstimator], elapsed: float = math.inf) -> Rows:
    """Read the bus's view of the session; `rates` keeps one estimator per variable between calls."""
    now = time.monotonic()
    rows = Rows(bus.session_name, wall=time.time())
    for name, peer in sorted(bus.peers().items()):
        sample = bus.read(f"{name}.health")
        health: dict[str, Any] = {}
        if sample is not None:
            try:
                loaded = json.loads(sample.value)
                health = loaded if isinstance(loaded, dict) else {}
            except (TypeError, ValueError):
                health = {"last_error": f"unreadable health: {sample.value!r:.60}"}
        target = health.get("target_hz", peer.meta.get("rate"))
        rows.procs.append(ProcRow(name, peer.host, peer.meta.get("pid", "?"), peer.alive, health,
                                  None if sample is None else sample.age,
                                  float(target) if isinstance(target, (int, float)) else None))
    rows.discovering = not rows.procs and elapsed < DISCOVERY_S
    for name in bus.names():
        sample, spec = bus.read(name), bus.spec(name)
        if sample is None or spec is None or is_health(name):
            continue
        if spec.kind == "stream":
            bus.take(name)  # the monitor counts samples by seq; unread, the bus would queue every one of them
        est = rates.setdefault(name, RateEstimator())
        est.update(sample.seq, sample.t_ns, sample.incarnation, now)
        rows.vars.append(VarRow(name, spec.kind, sample.value, spec.unit, sample.age, est.rate(now)))
    return rows


# ---------------------------------------------------------------- formatting
def number(x: Any) -> str:
    """A number to 4 significant digits; integers in full (they are counters and ids)."""
    if isinstance(x, (bool, np.bool_)):
        return "true" if x else "false"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    return f"{float(x):.4g}"


def compact(value: Any, limit: int = 40) -> str:
    """A value in at most about `limit` characters: long arrays keep their head and their size."""
    if isinstance(value, np.ndarray):
        return _array(value, limit)
    if isinstance(value, (bytes, bytearray)):
        return f"<{len(value)} bytes>"
    if isinstance(value, str):
        text = value.replace("\n", "⏎")
        return text if len(text) <= limit else text[: max(1, limit - 1)] + "…"
    return number(value)


def _array(value: np.ndarray, limit: int) -> str:
    flat = value.ravel()
    items = [number(x) for x in flat[: limit // 3 + 1]]  # each item takes 3 characters or more: no more can fit
    whole = "[" + ", ".join(items) + "]"
    shape = "×".join(map(str, value.shape))
    if len(items) == flat.size:
        if value.ndim == 1 and len(whole) <= limit:
            return whole
        if value.ndim > 1 and len(whole) + len(shape) + 3 <= limit:
            return f"{whole} ({shape})"
    tail = f", … ] ({shape})"
    head = items[0]
    for item in items[1:]:
        if len(f"[{head}, {item}{tail}") > limit:
            break
        head += ", " + item
    return f"[{head}{tail}"


def age_text(seconds: float | None) -> str:
    if seconds is None:
        return "–"
    if seconds < 1.0:
        return f"{max(seconds, 0.0) * 1e3:.0f} ms"
    if seconds < 100.0:
        return f"{seconds:.1f} s"
    if seconds < 6000.0:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def hz_text(rate: float | None) -> str:
    if rate is None:
        return "–"
    return f"{rate:.4g} Hz" if rate < 1e4 else f"{rate / 1e3:.4g} kHz"


def us_text(us: Any) -> str:
    if not isinstance(us, (int, float)) or isinstance(us, bool) or not math.isfinite(us):
        return "–"
    return f"{us:.0f} µs" if us < 1e3 else f"{us / 1e3:.3g} ms"


def _num(x: Any, fmt: str = "{:g}") -> str:
    return fmt.format(x) if isinstance(x, (int, float)) and not isinstance(x, bool) else "–"


def state_text(p: ProcRow) -> Text:
    if not p.alive:
        return Text("not alive", style="grey50")
    state = str(p.health.get("state", "?"))
    style = {"running": "green", "fault": "bold red"}.get(state, "yellow")
    if p.health_age is not None and p.health_age > HEALTH_STALE_S:
        return Text(f"{state} (silent {age_text(p.health_age)})", style="yellow")
    return Text(state, style=style)


# ---------------------------------------------------------------- drawing
LEFT = {"process", "host", "state", "last error", "variable", "kind", "value", "unit"}
SHRINK = {"last error", "value"}  # on a narrow screen these give up their width first


def _table(*columns: str) -> Table:
    t = Table(box=box.SIMPLE_HEAD, show_edge=False, pad_edge=False, collapse_padding=True, header_style="bold")
    for c in columns:
        # rich only narrows wrapping columns before cutting every column alike; the cells themselves never wrap
        t.add_column(Text(c, no_wrap=True, overflow="ellipsis"), no_wrap=c not in SHRINK, overflow="ellipsis",
                     justify="left" if c in LEFT else "right")
    return t


def _row(table: Table, cells: list[str | Text], style: str | None) -> None:
    # plain Text, never markup: a value or an error message may well contain "[...]"; one line per row, always
    texts = [Text(c) if isinstance(c, str) else c for c in cells]
    for t in texts:
        t.no_wrap, t.overflow = True, "ellipsis"
    table.add_row(*texts, style=style)


def _split(n_procs: int, n_vars: int, budget: int) -> tuple[int, int]:
    """Rows for each panel: every process if it leaves the variables half the space, else half each."""
    procs = min(n_procs, max(budget - n_vars, budget // 2))
    return procs, max(budget - procs, 0)


def _shown(n: int, room: int) -> tuple[int, int]:
    """(rows shown, rows hidden): when some must go, one line says how many."""
    if n <= room:
        return n, 0
    shown = max(room - 1, 0)
    return shown, n - shown


def header(rows: Rows) -> Text:
    clock = time.strftime("%H:%M:%S", time.localtime(rows.wall))
    text = Text(f"dsim monitor  session {rows.session}  ", style="bold", no_wrap=True, overflow="ellipsis")
    if rows.procs:
        alive = sum(p.alive for p in rows.procs)
        text.append(f"{len(rows.procs)} processes ({alive} alive), {len(rows.vars)} variables", style="bold")
    elif rows.discovering:
        text.append("discovering…", style="yellow")
    else:
        text.append(f"no processes in session {rows.session} (is `dsim up` running?)", style="bold yellow")
    text.append(f"  {clock}")
    return text


PROCESS_COLUMNS = ("process", "host", "pid", "alive", "target", "rate", "cpu%", "overruns", "step p99", "rx p99",
                   "rx rej/lost", "state", "last error")
DROP_FIRST = ("alive", "pid", "rx rej/lost", "step p99", "host")  # what a narrow screen gives up, in this order
MIN_ERROR = 12  # the last error keeps at least this much before other columns go


def _process_cells(p: ProcRow) -> dict[str, str | Text]:
    h = p.health
    return {
        "process": p.name, "host": p.host, "pid": str(p.pid), "alive": "yes" if p.alive else "no",
        "target": "event" if p.target_hz == 0 else hz_text(p.target_hz),
        "rate": _num(h.get("rate_hz"), "{:.1f}"), "cpu%": _num(h.get("cpu_pct"), "{:.1f}"),
        "overruns": _num(h.get("overruns")), "step p99": us_text(h.get("step_p99_us")),
        "rx p99": us_text(h.get("rx_latency_p99_us")),
        "rx rej/lost": f"{_num(h.get('rx_rejected'))}/{_num(h.get('rx_lost'))}" if h else "–",
        "state": state_text(p),
        "last error": Text(compact(str(h.get("last_error") or ""), 200), style="red"),
    }


def process_table(procs: list[ProcRow], width: int) -> Table:
    """The process panel, without its least useful columns when `width` cannot hold them all."""
    cells = [_process_cells(p) for p in procs]

    def need(c: str) -> int:
        n = max([len(c)] + [len(r[c]) if isinstance(r[c], str) else r[c].cell_len for r in cells])
        return min(n, MIN_ERROR) if c == "last error" else n

    columns = list(PROCESS_COLUMNS)
    for c in DROP_FIRST:
        if sum(need(c) for c in columns) + 2 * (len(columns) - 1) <= width:
            break
        columns.remove(c)
    table = _table(*columns)
    for p, row in zip(procs, cells):
        _row(table, [row[c] for c in columns], None if p.alive else "grey50")
    return table


def variable_table(variables: list[VarRow], width: int) -> Table:
    table = _table("variable", "kind", "value", "unit", "age", "rate")
    limit = max(16, min(60, width - 60))  # about what the other columns leave
    for v in variables:
        age = Text(age_text(v.age), style="bold yellow" if v.stale else "")
        _row(table, [v.name, v.kind, compact(v.value, limit), v.unit, age, hz_text(v.rate)], None)
    return table


def _more(n: int) -> list[Text]:
    return [Text(f"… {n} more", style="italic grey50")] if n else []


# the lines that are not rows: the header and a blank line, per panel its column titles and a rule, a blank between
FIXED_LINES = 2 + 2 * 2 + 1


def render(rows: Rows, width: int, height: int | None = None) -> RenderableType:
    """The whole screen; with a height, long panels end with a "… N more" line so that it fits."""
    if height is None:
        room_p, room_v = len(rows.procs), len(rows.vars)
    else:
        room_p, room_v = _split(len(rows.procs), len(rows.vars), max(height - FIXED_LINES, 2))
    show_p, more_p = _shown(len(rows.procs), room_p)
    show_v, more_v = _shown(len(rows.vars), room_v)
    return Group(header(rows), Text(""),
                 process_table(rows.procs[:show_p], width), *_more(more_p), Text(""),
                 variable_table(rows.vars[:show_v], width), *_more(more_v))


# ---------------------------------------------------------------- the loop
def _ticks(bus: Bus, period: float, first: float, duration: float | None) -> Iterator[Rows]:
    """Rows on a drift-free grid from `first` seconds on, and a last one when `duration` is up."""
    rates: dict[str, RateEstimator] = {}
    start = time.monotonic()
    end = math.inf if duration is None else start + duration
    due = start + min(first, end - start)
    while True:
        time.sleep(max(0.0, due - time.monotonic()))
        yield collect(bus, rates, time.monotonic() - start)
        if due >= end:
            return
        due = min(max(due + period, time.monotonic()), end)  # a slow screen skips ticks, never bunches them


def run_monitor(bus: Bus, duration: float | None = None, out: IO[str] | None = None) -> int:
    """Show the session until Ctrl-C or `duration` seconds; full screen on a terminal, text snapshots otherwise."""
    console = Console(file=out or sys.stdout)
    try:
        if console.is_terminal:
            with Live(console=console, screen=True, auto_refresh=False) as live:
                for rows in _ticks(bus, REFRESH_S, 0.0, duration):
                    live.update(render(rows, console.width, console.height), refresh=True)
        else:
            if "COLUMNS" not in os.environ:
                console.width = PLAIN_WIDTH  # a pipe has no width; rich's default of 80 would cut most columns
            for rows in _ticks(bus, PLAIN_S, PLAIN_S, duration):
                console.print(render(rows, console.width))
                console.print()
                console.file.flush()
    except KeyboardInterrupt:
        pass
    return 0
