#!/usr/bin/env python3
"""Benchmark the shape controllers (processes/control, paper §IV-B) and the turntable loop in one process.

    python tools/bench_control.py --json [--seed 1]

Closed loop on the rig's cores, without the bus: the servo twin (`ActuatorArray` with the servos process's
defaults: 15 ms delay, 1° backlash, ±25°) stepped at 3 kHz, a vision model (250 Hz frames, 0.1 mm RMS
noise per station, 1–3 ms latency, the controller takes the newest frame that has arrived) and an
aerodynamic load: a displacement disturbance d_i = -K_LOAD·(q/q0)·cl_i with the local lift coefficient
cl_i = 2π(alpha + alpha_gust) + CL_PER_MM·z_i (so it changes with alpha and with the shape), q and
alpha_gust Ornstein–Uhlenbeck gusts. The magnitude (≈1 mm of TE at cl = 1) is an assumption of this bench,
not a measured figure. The controllers run at 60 Hz:
- feedforward: the θ→z map swept once wind-off on the same twin, then inverted (the paper's baseline);
- PID: one per actuator (its gains tuned on seed 1 for the hold error, as the adaptive's lam was);
- adaptive: incremental model + dynamic inversion, its gains' prior and the play it inverts from that map.
Reference: 5 mm steps (uniform, and the inner half of the span alone) held 2 s, then optimiser-like
Chebyshev shapes (processes/wing/shape.py z_of_u, peaks 4–9 mm) held 2.5 s, alpha changing with each.
The tracking error is truth z - z_ref over every 3 kHz substep and station; settling is the time after a
step until every station stays within 0.5 mm. Turntable: a 2° step of psi_ref through the turntable
process's Reference, PID and Table at 200 Hz with its defaults.

Prints one JSON object on stdout (indented without --json); progress goes to stderr.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections import deque
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from processes.control.shape import PID, Adaptive, Feedforward, ShapeController  # noqa: E402
from processes.servos.actuator import ActuatorArray  # noqa: E402
from processes.servos.process import Servos  # noqa: E402
from processes.turntable.pid import PID as TablePID  # noqa: E402
from processes.turntable.process import Turntable  # noqa: E402
from processes.turntable.table import Reference, Table, quantise  # noqa: E402
from processes.wing.geometry import N_ACTUATORS, SPAN_M, actuator_y  # noqa: E402
from processes.wing.shape import z_of_u  # noqa: E402

CONTROL_HZ, FRAME_HZ, PLANT_HZ = 60, 250, 3000  # plant substeps divide both periods exactly
NOISE_MM, LATENCY_S = 0.1, (0.001, 0.003)  # processes/vision: ~0.1 mm RMS per station, 1–3 ms latency
K_LOAD, CL_PER_MM = 1.0, 0.04  # mm of TE pushed up per unit cl; cl per mm of TE down (≈ 0.4 per 10 mm)
GUST_ALPHA_DEG, GUST_Q, GUST_TAU_S = 0.5, 0.03, 0.3  # gust RMS in alpha and relative q, correlation time
SPAN_WEIGHT = np.sqrt(1.0 - (actuator_y() / (1.05 * SPAN_M)) ** 2)  # elliptic-like spanwise loading
STEP_HOLD_S, SHAPE_HOLD_S, SETTLE_MM = 2.0, 2.5, 0.5
HOLD_FROM_S = 0.5  # the measurement window of a hold starts here (DESIGN §4: command, settle, average)
TARGETS = {"reduction_min": 0.62, "reduction_aim": 0.80, "settle_s": 1.5, "theta_max_deg": 25.0,
           "table_settle_s": 2.0, "table_overshoot_pct": 10.0, "table_band_deg": 0.05}


def say(msg: str) -> None:
    print(f"[bench_control] {msg}", file=sys.stderr, flush=True)


class Rig:
    """Servo twin + aerodynamic load + vision, advanced in 3 kHz substeps."""

    def __init__(self, seed: int, wind: bool = True, changed: bool = False) -> None:
        p = Servos.params
        self.servos = ActuatorArray(np.zeros(N_ACTUATORS), delay_s=p["delay_s"], theta_max=p["theta_max_deg"],
                                    slew_dps=p["slew_dps"], tau_s=p["tau_s"], backlash=p["backlash_deg"],
                                    r_mm=p["r_mm"], kappa=p["kappa"], kappa_skin=p["kappa_skin"])
        if changed:  # the plant after a change: two modules' servos 30 % weaker, the play doubled
            self.servos.r_mm = np.where(np.arange(N_ACTUATORS) // 4 == 1, 0.7, 1.0) * p["r_mm"]
            self.servos.backlash = 2.0 * p["backlash_deg"]
        self.rng = np.random.default_rng(seed)
        self.wind, self.alpha = wind, 0.0
        self.gust = np.zeros(2)  # alpha (deg), relative q
        self.n = 0  # substeps so far
        self.frames: deque[tuple[float, np.ndarray]] = deque()  # (arrival time, z measured)
        self.z_meas = self.z()

    def z(self) -> np.ndarray:
        """True TE displacement: the servo chain, less the aerodynamic load."""
        z = self.servos.z
        if not self.wind:
            return z.copy()
        cl = 2 * math.pi * math.radians(self.alpha + self.gust[0]) + CL_PER_MM * z
        return z - K_LOAD * (1.0 + self.gust[1]) * cl * SPAN_WEIGHT

    def substep(self) -> np.ndarray:
        h = 1.0 / PLANT_HZ
        self.servos.step(h)
        self.gust += -self.gust * h / GUST_TAU_S + np.array([GUST_ALPHA_DEG, GUST_Q]) * math.sqrt(
            2 * h / GUST_TAU_S) * self.rng.standard_normal(2)
        self.n += 1
        t = self.n * h
        z = self.z()
        if self.n % (PLANT_HZ // FRAME_HZ) == 0:
            self.frames.append((t + self.rng.uniform(*LATENCY_S), z + NOISE_MM * self.rng.standard_normal(z.size)))
        while self.frames and self.frames[0][0] <= t:  # the newest frame that has arrived
            self.z_meas = self.frames.popleft()[1]
        return z


def references(seed: int) -> list[tuple[str, np.ndarray, float, float]]:
    """(kind, z_ref, alpha, hold) segments: 5 mm steps, then optimiser-like Chebyshev shapes."""
    rng = np.random.default_rng(seed)
    inner = np.where(np.arange(N_ACTUATORS) < N_ACTUATORS // 2, 5.0, 0.0)
    steps = [np.full(N_ACTUATORS, v) for v in (0.0, 5.0, 0.0, -5.0, 0.0)] + [inner, np.zeros(N_ACTUATORS)]
    segs = [("step", z, a, STEP_HOLD_S) for z, a in zip(steps, (2.0, 6.0, 6.0, 8.0, 0.0, 4.0, 4.0))]
    for _ in range(6):
        z = z_of_u(rng.standard_normal(5) / (1 + np.arange(5)))  # smoother with degree, as the optimum is
        segs.append(("shape", z * rng.uniform(4.0, 9.0) / np.max(np.abs(z)), rng.uniform(-2.0, 10.0),
                     SHAPE_HOLD_S))
    return segs


def feedforward_map(seed: int) -> Feedforward:
    """The θ→z map measured once wind-off: a slow sweep, each point held 0.3 s, the last 0.1 s averaged."""
    rig = Rig(seed, wind=False)

    def measure(theta: np.ndarray) -> np.ndarray:
        rig.servos.command(theta)
        samples = []
        for k in range(int(0.3 * PLANT_HZ)):
            rig.substep()
            if k >= int(0.2 * PLANT_HZ) and rig.n % (PLANT_HZ // FRAME_HZ) == 0:
                samples.append(rig.z_meas)
        return np.mean(samples, axis=0)

    return Feedforward.identify(measure)


def run(ctrl: ShapeController, segs: list, seed: int, changed: bool = False) -> dict:
    """One closed-loop run; RMS tracking error (whole run, and in the holds after HOLD_FROM_S), settling
    after each step, the largest command."""
    rig = Rig(seed, changed=changed)
    ctrl.reset(np.zeros(N_ACTUATORS))
    per_tick = PLANT_HZ // CONTROL_HZ
    errs: dict[str, list[np.ndarray]] = {"step": [], "shape": []}
    steady: list[np.ndarray] = []
    settle, theta_max = [], 0.0
    for i, (kind, z_ref, alpha, hold) in enumerate(segs):
        rig.alpha = alpha
        e = []
        for _ in range(round(hold * CONTROL_HZ)):
            theta = ctrl.update(z_ref, rig.z_meas, np.ones(N_ACTUATORS, bool), 1.0 / CONTROL_HZ)
            theta_max = max(theta_max, float(np.max(np.abs(theta))))
            rig.servos.command(theta)
            e.extend(rig.substep() - z_ref for _ in range(per_tick))
        e = np.array(e)
        errs[kind].append(e)
        steady.append(e[int(HOLD_FROM_S * PLANT_HZ):])
        if kind == "step" and i > 0:
            out = np.flatnonzero(np.max(np.abs(e), axis=1) > SETTLE_MM)
            settle.append(None if len(out) and out[-1] == len(e) - 1 else
                          float(out[-1] + 1) / PLANT_HZ if len(out) else 0.0)
    rms = {k: float(np.sqrt(np.mean(np.concatenate(v) ** 2))) for k, v in errs.items()}
    rms_all = float(np.sqrt(np.mean(np.concatenate(errs["step"] + errs["shape"]) ** 2)))
    finite = [s for s in settle if s is not None]
    return {"rms_mm": rms_all, "rms_steps_mm": rms["step"], "rms_shapes_mm": rms["shape"],
            "rms_hold_mm": float(np.sqrt(np.mean(np.concatenate(steady) ** 2))),
            "settle_s": settle, "settle_max_s": max(finite) if len(finite) == len(settle) else None,
            "theta_max_abs_deg": theta_max, "diagnostics": ctrl.diagnostics()}


def turntable_step(step_deg: float = 2.0, duration_s: float = 4.0) -> dict:
    """A psi_ref step through the turntable process's chain at 200 Hz, with its default parameters."""
    p, dt = Turntable.params, 1.0 / Turntable.rate
    table = Table(0.0, inertia=p["inertia_kgm2"], friction=p["friction_Nms"], torque_max=p["torque_max_Nm"])
    ref = Reference(0.0, psi_min=p["psi_min_deg"], psi_max=p["psi_max_deg"], rate_max=p["psi_rate_max_dps"])
    pid = TablePID(p["kp"], p["ki"], p["kd"], beta=p["beta"], tf=p["tf_s"])
    pid.start(0.0, 0.0)
    u, psi = 0.0, []
    for _ in range(round(duration_s / dt)):  # the process's order: the table ran a period, then the PID
        meas = quantise(table.step(u, dt), p["encoder_count_deg"])
        u = pid.update(ref.step(step_deg, dt), meas, dt)
        psi.append(table.psi)
    psi = np.array(psi)
    t = dt * np.arange(1, len(psi) + 1)
    out = np.flatnonzero(np.abs(psi - step_deg) > TARGETS["table_band_deg"])
    return {"rise_s": float(t[np.argmax(psi >= 0.9 * step_deg)] - t[np.argmax(psi >= 0.1 * step_deg)]),
            "overshoot_pct": float(max(0.0, 100.0 * (psi.max() - step_deg) / step_deg)),
            "settle_s": float(t[out[-1]]) if len(out) else 0.0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="one line of JSON")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--save-map", metavar="NPZ", help="also save the wind-off θ→z map of the servo twin here "
                    "(the control process's feedforward_map)")
    args = ap.parse_args()
    t0 = time.perf_counter()
    say("feedforward map: wind-off sweep")
    ff = feedforward_map(args.seed)
    if args.save_map:
        ff.save(args.save_map)
        say(f"map saved to {args.save_map} (play {ff.backlash:.2f}°)")
    segs = references(args.seed)
    controllers: dict[str, ShapeController] = {"feedforward": ff, "pid": PID(),
                                               "adaptive": Adaptive(ff.slope(), backlash_deg=ff.backlash)}
    results, changed = {}, {}
    for name, ctrl in controllers.items():
        say(f"closed loop: {name}")
        results[name] = run(ctrl, segs, args.seed)
    say("closed loop on the changed plant (weaker servos, doubled play), controllers as they were left")
    for name, ctrl in controllers.items():
        changed[name] = run(ctrl, segs, args.seed, changed=True)
    for res in (results, changed):
        for r in res.values():
            for key in ("rms_mm", "rms_hold_mm"):
                r[key.replace("rms", "reduction")] = 1.0 - r[key] / res["feedforward"][key]
    say("turntable step")
    table = turntable_step()
    ad, pid = results["adaptive"], results["pid"]
    passed = {
        "adaptive_reduction": ad["reduction_hold_mm"] >= TARGETS["reduction_min"],
        "adaptive_beats_pid": ad["rms_hold_mm"] < pid["rms_hold_mm"],
        "adaptive_settles": ad["settle_max_s"] is not None and ad["settle_max_s"] <= TARGETS["settle_s"],
        "theta_within_limits": all(r["theta_max_abs_deg"] <= TARGETS["theta_max_deg"] for r in results.values()),
        "table_settles": table["settle_s"] <= TARGETS["table_settle_s"],
        "table_overshoot": table["overshoot_pct"] <= TARGETS["table_overshoot_pct"],
    }
    report = {"seed": args.seed, "controllers": results, "changed_plant": changed, "turntable": table,
              "targets": TARGETS, "pass": {k: bool(v) for k, v in passed.items()}, "all_pass": all(passed.values()),
              "wall_s": round(time.perf_counter() - t0, 2)}
    print(json.dumps(report) if args.json else json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
