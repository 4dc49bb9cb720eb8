"""The process runtime: a Process base class, its rate loop, health, and clean shutdown."""

from __future__ import annotations

import fnmatch
import gc
import importlib
import json
import logging
import signal
import sys
import threading
import time
import traceback
from typing import Any, Callable, ClassVar

import numpy as np

from .bus import Bus, Sample
from .rate import RateLoop, lower_timer_slack, p50_p99
from .spec import NoAnswer, Var

log = logging.getLogger("dsim.runtime")
HEALTH_PERIOD = 1.0  # s; at 0.5 s the readings doubled the rig cameras' late p99 (1.2 -> 3 ms at 250 Hz) and overruns
TRUTH = "truth."  # the simulation's ground truth: only sim drivers touch it
CONFIRM_S = 0.02  # a command not written for this long is confirmed (sent again unchanged)
ESTOP = "estop.active"  # the emergency stop (processes/estop): every actuator watches it
# an actuator's safe-state parameters (`guard_actuator`), spread into its class's `params`
ACTUATOR_PARAMS = {
    "cmd_timeout_s": 0.1,  # its command silent this long: the safe state
    "feedback_timeout_s": 0.1,  # its device silent this long: the safe state
    "estop_required": False,  # true: in the safe state until the e-stop process (processes/estop) is heard
}


class GcPauses:
    """The pauses of Python's cyclic garbage collector in this process (gc.callbacks): how many, the longest.

    A full collection walks every live object: ~20 ms with numpy, scipy, OpenCV and zenoh loaded, twenty
    ticks of a 1 kHz loop. `Process.serve` freezes what setup made (gc.freeze), so later collections walk
    only what the loop itself keeps (a steady loop frees what it allocates and rarely triggers one); these
    figures, from the freeze on, show in each process's health."""

    def __init__(self) -> None:
        self.count, self.max_ms, self._t0 = 0, 0.0, 0.0
        # counted once: gc.get_freeze_count() walks the whole frozen list, 5-10 ms holding the GIL in a rig process
        # (it was read with every health reading, and each one held the timed loop up as long)
        self.frozen = gc.get_freeze_count()
        gc.callbacks.append(self._on_gc)

    def _on_gc(self, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
        else:
            self.count += 1
            self.max_ms = max(self.max_ms, (time.perf_counter() - self._t0) * 1e3)

    def close(self) -> None:
        if self._on_gc in gc.callbacks:
            gc.callbacks.remove(self._on_gc)


def check_actuator_params(p: dict[str, Any]) -> None:
    """Raise ValueError naming a bad ACTUATOR_PARAMS value."""
    if not isinstance(p["estop_required"], bool):
        raise ValueError(f"estop_required = {p['estop_required']!r} must be true or false")
    for key in ("cmd_timeout_s", "feedback_timeout_s"):
        if not p[key] > 0:
            raise ValueError(f"{key} = {p[key]} must be > 0")


def health_var(process: str) -> Var:
    return Var(f"{process}.health", "str", description="JSON: achieved rate, overruns, step time, rx, last error")


def tune_timing() -> None:
    """Before a process opens its bus: 1 ns timer slack, and a 1 ms GIL switch interval (a receiving zenoh
    thread waits at most ~1 ms for the GIL)."""
    lower_timer_slack()
    sys.setswitchinterval(0.001)


def freeze_setup() -> None:
    """After a process's setup: what imports and setup made lives as long as the process, so collect once and
    freeze the rest: no later collection walks it again."""
    gc.collect()
    gc.freeze()


class Process:
    """A dsim process: declare `rate`, `outputs`, `inputs`, `params`, `drivers`; override setup/step/teardown.

    With a rate, `step()` runs on a drift-free grid. With `rate = None`, `step()` runs whenever a value
    arrives from another process (event-driven); override `run()` for a procedural flow that uses
    `wait()` and checks `self.running`.
    """

    rate: ClassVar[float | None] = None
    # how much lower its CPU priority is than the timed loops' (hosts.yaml `nice` overrides): heavy
    # event-driven work (training, recording) sets 10, so it never makes a loop miss ticks. Not a process
    # with `commands`: its silence would put the actuators in their safe state
    nice: ClassVar[int] = 0
    outputs: ClassVar[tuple[Var, ...]] = ()
    inputs: ClassVar[tuple[str, ...]] = ()
    # Outputs that actuators obey: while the process runs they are confirmed every CONFIRM_S even when
    # unchanged (from the rate loop itself, so a hung step falls silent too), and an actuator whose
    # command falls silent goes to its safe state (`guard`).
    commands: ClassVar[tuple[str, ...]] = ()
    # What only the `sim` driver (the physical twin) writes and reads: the simulation's ground truth
    # (`truth.*`). No other driver sees them, and no variable outside these may be named truth.*.
    sim_outputs: ClassVar[tuple[Var, ...]] = ()
    sim_inputs: ClassVar[tuple[str, ...]] = ()
    sim_params: ClassVar[tuple[str, ...]] = ()  # hidden truths (e.g. a misalignment): never in the meta

    @classmethod
    def public_params(cls, params: dict[str, Any]) -> dict[str, Any]:
        """The parameters the meta queryable shows: all but the sim's hidden truths."""
        return {k: v for k, v in params.items() if k not in cls.sim_params}
    params: ClassVar[dict[str, Any]] = {}
    drivers: ClassVar[tuple[str, ...]] = ("sim",)

    def __init__(self, name: str, bus: Bus, *, params: dict[str, Any] | None = None, driver: str = "sim",
                 rate: float | None = None, spin_us: float = 0.0) -> None:
        self.name = name
        self.bus = bus
        # write(name, value, t_ns=None) -> seq is the bus's own (in C: no Python frame between a step and the table)
        self.write: Callable[..., int] = bus.write
        self.p = {**self.params, **(params or {})}
        self.driver = driver
        self.rate_hz = rate if rate is not None else self.rate
        self.spin_s = spin_us * 1e-6
        self.loop: RateLoop | None = None
        self.state = "starting"
        self.last_error = ""
        self._stop = threading.Event()
        self._step_s = np.zeros(4096)
        self._steps = 0
        self._gc: GcPauses | None = None  # from serve() on
        self._confirm_at = 0.0
        self.safe = ""  # why this actuator is in its safe state; "" when it is not (`guard`)
        self.fault = ""  # the device's last error while it lasts (`from_device`)
        self.heard = time.monotonic()  # the device's last good answer (`from_device`)

    # --- declared interface
    @classmethod
    def variables(cls, name: str, params: dict[str, Any], driver: str = "sim") -> list[Var]:
        """Every variable this process owns with `driver`, its health included."""
        return [*cls.outputs, *(cls.sim_outputs if driver == "sim" else ()), health_var(name)]

    @classmethod
    def input_patterns(cls, driver: str = "sim") -> tuple[str, ...]:
        """What this process subscribes to with `driver`."""
        return (*cls.inputs, *(cls.sim_inputs if driver == "sim" else ()))

    @classmethod
    def driver_module_name(cls, driver: str) -> str:
        """The module of `driver` beside the process's own module: processes/<p>/<driver>.py."""
        return f"{cls.__module__.rsplit('.', 1)[0]}.{driver}"

    @classmethod
    def driver_module(cls, driver: str):
        return importlib.import_module(cls.driver_module_name(driver))

    @classmethod
    def check_truth(cls) -> None:
        """Raise ValueError if ground truth (`truth.*`) leaks outside the sim driver's declarations."""
        leaks = [v.name for v in cls.outputs if v.name.startswith(TRUTH)]
        leaks += [p for p in cls.inputs if p.startswith(TRUTH) or fnmatch.fnmatchcase(TRUTH + "x", p)]
        leaks += [v.name for v in cls.sim_outputs if not v.name.startswith(TRUTH)]
        if leaks:
            raise ValueError(f"{cls.__name__}: {', '.join(leaks)}: truth.* belongs in sim_outputs/sim_inputs "
                             "only, and sim_outputs hold only truth.*")

    @classmethod
    def check_params(cls, params: dict[str, Any]) -> None:
        """Raise ValueError naming a bad parameter; called when hosts.yaml is loaded."""

    # --- the parts a process overrides
    def setup(self) -> None: ...

    def step(self) -> None: ...

    def teardown(self) -> None: ...

    def run(self) -> None:
        if self.rate_hz:
            self.loop = RateLoop(self.rate_hz, self.spin_s)
            while self.running:
                self.loop.wait()
                self._timed_step()
                self.loop.step_done()
        else:
            while self.running:
                if self.bus.wait_change(timeout=0.1):
                    self._timed_step()

    # --- helpers for subclasses
    @property
    def running(self) -> bool:
        return not self._stop.is_set()

    def stop(self) -> None:
        self._stop.set()

    def read(self, name: str) -> Sample | None:
        return self.bus.read(name)

    def value(self, name: str, default: Any = None) -> Any:
        return self.bus.value(name, default)

    def take(self, name: str) -> list[Sample]:
        return self.bus.take(name)

    def wait(self, name: str, newer_than: int | None = None, timeout: float | None = None) -> Sample | None:
        return self.bus.wait(name, newer_than, timeout)

    def request_set(self, name: str, value: Any) -> dict[str, Any]:
        """Set another process's settable variable through its owner (as `dsim set` does); the owner's answer.
        VarError when the owner refuses; NoAnswer (a VarError) when it is unknown (not discovered yet) or silent."""
        owner = self.bus.owner(name)
        if owner is None:
            raise NoAnswer(f"cannot set {name}: its owner is not known to {self.name} (no frame of it seen yet)")
        return self.bus.request_set(owner, name, value)

    def from_device(self, call: Callable[[], Any], errors: type[Exception] | tuple[type[Exception], ...]) -> Any:
        """call() on a device: on one of `errors` the process shows the `fault` state with the error's
        message in its health, until a later call succeeds, and None is returned."""
        try:
            value = call()
        except errors as exc:
            self.fault = str(exc)
            return None
        self.fault, self.heard = "", time.monotonic()
        return value

    def silent(self, name: str, limit: float) -> str:
        """'' while the owner of `name` has sent or confirmed it within `limit` s, else what is wrong."""
        s = self.read(name)
        if s is None:
            return f"no {name} yet"
        return f"{name} silent for over {limit * 1e3:.0f} ms" if s.silence > limit else ""

    def estop(self, limit: float, required: bool) -> str:
        """'' unless the emergency stop is pressed, or its process, once heard, fell silent for `limit` s
        (a lost e-stop stops the rig). Required: none heard yet is a reason too; else a session without
        an e-stop process has none."""
        s = self.read(ESTOP)
        if s is None:
            return f"no {ESTOP} yet" if required else ""
        return "e-stop pressed" if s.value else self.silent(ESTOP, limit)

    def guard(self, var: str, *reasons: str) -> str:
        """An actuator's safe-state bookkeeping: the first non-empty reason (or '') becomes `self.safe`; a change
        is written to `var`, logged, and shown in the health (state `safe`, the reason as its last error,
        unless a device fault outranks it). Reasons are fixed texts (a limit, not a running count), so that
        a change means a new reason."""
        why = next((r for r in reasons if r), "")
        if why != self.safe:
            if why:  # a warning when it leaves normal operation; start-up's reasons are no news
                log.log(logging.INFO if self.safe else logging.WARNING, "%s: safe state: %s", self.name, why)
            else:
                log.info("%s: safe state left (was: %s)", self.name, self.safe)
            self.safe = why
            self.write(var, why)
        return why

    def start_guarded(self, var: str) -> None:
        """An actuator's start (end of its setup): in its safe state ('starting') until the first
        `guard_actuator`, its device just heard."""
        self.safe, self.heard = "starting", time.monotonic()
        self.write(var, self.safe)

    def guard_actuator(self, var: str, command: str, lost: str) -> tuple[str, bool]:
        """`guard` with an actuator's reasons (ACTUATOR_PARAMS): the e-stop, `command` silent, the device silent
        since its last good `from_device` (said as `lost` ... for over N ms). (why, whether it was just entered)."""
        p, was = self.p, self.safe
        quiet = time.monotonic() - self.heard
        why = self.guard(var, self.estop(p["cmd_timeout_s"], p["estop_required"]), self.silent(command, p["cmd_timeout_s"]),
                         f"{lost} for over {p['feedback_timeout_s'] * 1e3:.0f} ms" if quiet > p["feedback_timeout_s"] else "")
        return why, bool(why) and not was

    def sleep(self, seconds: float) -> bool:
        """Sleep unless asked to stop; False when stopping."""
        return not self._stop.wait(seconds)

    # --- machinery
    def _timed_step(self) -> None:
        t = time.perf_counter()
        self.step()
        if self.commands and t >= self._confirm_at:
            self._confirm_at = t + CONFIRM_S
            self.bus.confirm(self.commands, CONFIRM_S)
        self.bus.end_step()
        self._step_s[self._steps % len(self._step_s)] = time.perf_counter() - t
        self._steps += 1

    def health(self, cpu_pct: float) -> dict[str, Any]:
        n = min(self._steps, len(self._step_s))
        p50, p99 = (1e6 * t for t in p50_p99(self._step_s[:n])) if n else (0.0, 0.0)
        loop = self.loop.stats() if self.loop else {"rate_hz": 0.0, "late_p50_us": 0.0, "late_p99_us": 0.0}
        lat50, lat99 = self.bus.rx.latency_us()
        rx = self.bus.rx
        state = self.state
        if state == "running":  # a device fault, then a safe state, show over plain running
            state = "fault" if self.fault else "safe" if self.safe else state
        return {
            "state": state, "target_hz": self.rate_hz or 0.0, **loop,
            "overruns": self.loop.overruns if self.loop else 0, "skipped": self.loop.skipped if self.loop else 0,
            "steps": self._steps, "step_p50_us": float(p50), "step_p99_us": float(p99), "cpu_pct": cpu_pct,
            "tx_frames": self.bus.tx_frames, "rx_frames": rx.frames, "rx_rejected": rx.rejected, "rx_lost": rx.lost,
            "rx_repairs": rx.repairs,
            "rx_latency_p50_us": lat50, "rx_latency_p99_us": lat99,
            "gc_frozen": self._gc.frozen if self._gc else 0, "gc_collections": self._gc.count if self._gc else 0,
            "gc_pause_max_ms": round(self._gc.max_ms, 3) if self._gc else 0.0,
            "last_error": self.last_error if self.state == "fault" else (  # a crash's cause first
                self.fault or self.safe or self.last_error or rx.last_error),
        }

    def _confirm_loop(self) -> None:
        """The commands of an event-driven process, confirmed from a thread of their own."""
        while not self._stop.wait(CONFIRM_S):
            self.bus.confirm(self.commands, CONFIRM_S)
            self.bus.end_step()

    def _health_loop(self) -> None:
        """Health from a thread of its own: written from the rate loop between steps instead, a reading that
        took longer than a period made the loop skip ticks; from here it only delays a tick (the GIL is
        handed over within the 1 ms switch interval)."""
        while not self._stop.wait(HEALTH_PERIOD):
            self._write_health()

    def _write_health(self) -> None:
        w, c = time.perf_counter(), time.process_time()
        wall, cpu = self._cpu_mark
        self._cpu_mark = (w, c)
        pct = 100.0 * (c - cpu) / (w - wall) if w > wall else 0.0
        self.bus.write(f"{self.name}.health", json.dumps(_finite(self.health(round(pct, 2)))))
        self.bus.end_step()

    def serve(self) -> int:
        """Run the whole life of the process; returns the exit code."""
        tune_timing()
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: self._stop.set())
        self.bus.open()
        self._cpu_mark = (time.perf_counter(), time.process_time())
        health = threading.Thread(target=self._health_loop, name=f"dsim-health-{self.name}", daemon=True)
        health.start()
        threads = [health]
        if self.commands and not self.rate_hz:
            threads.append(threading.Thread(target=self._confirm_loop, name=f"dsim-confirm-{self.name}", daemon=True))
            threads[-1].start()
        code = 0
        try:
            self.setup()
            freeze_setup()
            self._gc = GcPauses()  # from here on: the pauses the running loop sees
            self.state = "running"
            self._write_health()  # at once: `dsim ls`, the monitor and the launcher's restarts see it up
            self.run()
        except Exception as exc:  # noqa: BLE001 - report, then exit non-zero so the launcher restarts us
            self.state = "fault"
            self.last_error = f"{type(exc).__name__}: {exc}"
            log.error("%s crashed:\n%s", self.name, traceback.format_exc())
            code = 1
        finally:
            self._stop.set()
            try:
                self.teardown()
            except Exception:  # noqa: BLE001
                log.error("%s teardown failed:\n%s", self.name, traceback.format_exc())
                code = code or 1
            for t in threads:
                t.join()
            if code == 0:
                self.state = "stopped"
            self._write_health()  # the last word: `dsim ls` and the monitor show a fault and its cause
            self.bus.close()
            if self._gc:
                self._gc.close()
        return code


def _finite(h: dict[str, Any]) -> dict[str, Any]:
    return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in h.items()}
