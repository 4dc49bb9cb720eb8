"""The turntable process (DESIGN §3, paper §V-A): a PID steers the table to `opt.psi_ref` at 200 Hz.

psi_ref is clamped to the table's range and rate limited before the PID; the device is picked by
`driver` (a module of this package with a `Device(params, write)` class: `command(u)`, `step(dt) -> psi`).
A device with `positioning = True` closes its own loop (rs232: a positioning drive): it is sent the
slewed reference itself, the PID does not run and table.cmd is not written. A device error puts the
process in its `fault` state (message in its health), the drive is told to stop, and the next tick
tries again. The table angle psi is all the rig knows: the misalignment eps (alpha = psi + eps) lives
in the sim driver.

Safe state (`table.safe` says why, '' when none): when `opt.psi_ref` has not been sent or confirmed for
`cmd_timeout_s`, the encoder has not been read for `feedback_timeout_s`, or the e-stop is pressed (or
its process lost), the table stops: the reference is held where the table is (a positioning drive is
told STOP) until every reason is gone; then it slews to psi_ref again.
"""

from __future__ import annotations

import math

from dsim import Process, Var
from dsim.runtime import ACTUATOR_PARAMS, check_actuator_params

from .pid import PID
from .rs232 import PARAMS as RS232_PARAMS
from .rs232 import TableError, protocol_class
from .table import Reference, Settled


class Turntable(Process):
    rate = 200.0  # paper §V-A: the turntable interface runs at 200 Hz
    drivers = ("sim", "rs232")
    inputs = ("opt.psi_ref", "estop.active")
    params = {
        **ACTUATOR_PARAMS,  # the safe state: stop
        "psi_min_deg": -20.0, "psi_max_deg": 20.0,  # covers the baseline sweep -18..10° (paper Table I)
        "psi_rate_max_dps": 10.0,  # reference slew: a 2° sweep step in 0.2 s, smooth for the balance
        # Gains: closed-loop poles at a triple -15 rad/s for the default plant (psi'' = K·u - a·psi',
        # K = 1432 deg/s², a = 10 /s): kp = 3w²/K, ki = w³/K, kd = (3w - a)/K. beta = 0 (I-PD): no
        # overshoot from the reference, settled to one encoder count ~0.6 s after the ramp ends.
        "kp": 0.47, "ki": 2.36, "kd": 0.0244, "beta": 0.0, "tf_s": 0.005,
        # plant, at the table: table + balance + wing inertia, gearbox and bearing friction, motor torque
        "inertia_kgm2": 2.0, "friction_Nms": 20.0, "torque_max_Nm": 50.0,
        "encoder_count_deg": 0.001,  # an MSR-40 class modular angle encoder, interpolated
        "eps_true_deg": 1.6,  # hidden misalignment alpha - psi (paper §VI-C); sim driver only
        "psi0_deg": 0.0,  # table angle at power-up
        # table.settled: within settle_tol_deg of the target, slower than settle_rate_dps, for settle_hold_s
        "settle_tol_deg": 0.05, "settle_rate_dps": 0.1, "settle_hold_s": 0.25,
        **RS232_PARAMS,  # the rs232 driver's: port, baud, reply timeout, command set (rs232.py)
    }
    outputs = (
        Var("table.psi", unit="deg", description="table angle, encoder reading"),
        Var("table.rate", unit="deg/s", description="table rate, filtered difference of the encoder"),
        Var("table.cmd", limits=(-1.0, 1.0), description="motor command, a fraction of the torque limit"),
        Var("table.target", unit="deg", description="the reference in force: opt.psi_ref clamped to the range"),
        Var("table.settled", "bool", description="at the target and still: the experiment may average"),
        Var("table.safe", "str", description="why the table is stopped (safe state); '' when it follows opt.psi_ref"),
    )
    sim_outputs = (Var("truth.alpha", unit="deg", description="true angle of attack = psi + eps_true"),)
    sim_params = ("eps_true_deg",)  # what Algorithm 2 must estimate: not shown by `dsim ls`

    @classmethod
    def check_params(cls, p):
        check_actuator_params(p)
        for key in ("psi_rate_max_dps", "inertia_kgm2", "friction_Nms", "torque_max_Nm", "encoder_count_deg",
                    "settle_tol_deg", "settle_rate_dps"):
            if not p[key] > 0:
                raise ValueError(f"{key} = {p[key]} must be > 0")
        for key in ("kp", "ki", "kd", "tf_s", "settle_hold_s"):
            if not p[key] >= 0:
                raise ValueError(f"{key} = {p[key]} must be >= 0")
        if not 0 <= p["beta"] <= 1:
            raise ValueError(f"beta = {p['beta']} must be in [0, 1]")
        if not p["psi_min_deg"] < p["psi_max_deg"]:
            raise ValueError(f"psi_min_deg = {p['psi_min_deg']} must be < psi_max_deg = {p['psi_max_deg']}")
        if not (p["table_timeout_s"] > 0 and isinstance(p["table_status_every"], int) and p["table_status_every"] >= 1
                and isinstance(p["table_baud"], int) and p["table_baud"] > 0 and isinstance(p["table_port"], str)):
            raise ValueError("table_timeout_s must be > 0, table_status_every an integer >= 1, table_baud an "
                             "integer > 0 and table_port a path")
        protocol_class(p["table_protocol"])  # the drive's command set: a bad module:Class is named on load
        for key in ("eps_true_deg", "psi0_deg"):
            if not math.isfinite(p[key]):
                raise ValueError(f"{key} = {p[key]} must be finite")

    def setup(self):
        p = self.p
        self.dev = self.driver_module(self.driver).Device(p, self.write)
        psi = self.dev.step(0.0)
        self.ref = Reference(psi, psi_min=p["psi_min_deg"], psi_max=p["psi_max_deg"], rate_max=p["psi_rate_max_dps"])
        self.pid = PID(p["kp"], p["ki"], p["kd"], beta=p["beta"], tf=p["tf_s"])
        self.pid.start(self.ref.value, psi)
        self.positioning = bool(getattr(self.dev, "positioning", False))
        self.settled = Settled(p["settle_tol_deg"], p["settle_rate_dps"], p["settle_hold_s"])
        self.psi = psi
        self.start_guarded("table.safe")

    def step(self):
        dt = 1.0 / self.rate_hz  # one period of simulated time per tick, as the tunnel does
        why, entered = self.guard_actuator("table.safe", "opt.psi_ref", "no encoder reading")
        if entered:
            self.ref.hold(self.psi)
            if self.positioning:
                self.dev.stop()
        psi = self.from_device(lambda: self.dev.step(dt), TableError)  # the table ran a period under the last command
        if psi is None:
            self.dev.stop()
            return
        self.psi = psi
        ref = self.ref.step(None if why else self._psi_ref(), dt)
        out = {}
        if self.positioning:
            self.dev.command(ref)
            rate = self.pid.d.update(psi, dt)  # the PID's own rate filter: the PID itself does not run
        else:
            out["table.cmd"] = u = self.pid.update(ref, psi, dt)
            self.dev.command(u)
            rate = self.pid.rate
        settled = self.settled.update(self.ref, psi, rate, dt)
        self.bus.write_many({"table.psi": psi, "table.rate": rate, **out, "table.target": self.ref.target,
                             "table.settled": settled})

    def _psi_ref(self) -> float | None:
        """opt.psi_ref as a number; anything else is reported and the last reference kept."""
        ref = self.value("opt.psi_ref")
        try:
            return None if ref is None else float(ref)
        except (TypeError, ValueError):
            self.last_error = f"opt.psi_ref = {ref!r} ignored: not a number of degrees"
            return None
