"""The servos process (DESIGN §3): `control.theta_cmd` [12] deg in, `servos.theta` [12] deg out.

The device is picked by `driver` (a module of this package with a `Device(params, write)` class:
`command(theta_cmd)`, `step(dt) -> theta`): `sim`, the actuator twin (the only one that knows the
ground truth `truth.z`), or `dynamixel`, the real servos on an RS-485 bus. A device error (a servo that
does not answer, garbage, an error status) puts the process in the `fault` state with the message in
its health, `servos.theta` is not written while it lasts, and every tick tries again; a servo that
rebooted (its torque off) stays a fault until the process is restarted, which holds it where it stands.

Safe state (`servos.safe` says why, '' when none): when `control.theta_cmd` has not been sent or
confirmed for `cmd_timeout_s`, the servos have not answered for `feedback_timeout_s`, or the e-stop is
pressed (or its process lost), the servos hold the position they last reported and ignore commands
until every reason is gone.
"""

from __future__ import annotations

import math

from dsim import Process, Var
from dsim.runtime import ACTUATOR_PARAMS, check_actuator_params
from processes.wing.geometry import N_ACTUATORS

from .dynamixel import PARAMS as DYNAMIXEL_PARAMS
from .dynamixel import ServoError
from .dynamixel import check_params as check_dynamixel


class Servos(Process):
    rate = 200.0  # resolves the 15 ms command delay in 5 ms ticks; the controller runs at 60 Hz
    drivers = ("sim", "dynamixel")
    inputs = ("control.theta_cmd", "estop.active")
    params = {
        **ACTUATOR_PARAMS,  # the safe state: hold position (what a servo does by itself without the bus)
        "delay_s": 0.015,  # paper §V-A: fixed 15 ms USB delay (an FTDI latency timer, DESIGN §5)
        "theta_max_deg": 25.0,  # paper §V-A: servo angles held to ±25°
        "slew_dps": 300.0,  # loaded speed of a high-performance RS-485 servo (~0.2 s/60°)
        "tau_s": 0.01,  # small-signal position response of the servo's own loop (~16 Hz)
        "backlash_deg": 1.0,  # play of the ball-joint linkage (paper §IV-B: backlash hysteresis)
        # linkage arm: at theta = 25° the linkage (phi = 24.5°, half the play behind) puts the TE at
        # 26·sin 24.5° = 10.8 mm with the whole TE in unison, 10.2 mm for one module alone: just past
        # the optimiser's 10 mm TE limit (paper §V-C)
        "r_mm": 26.0,
        "kappa": 0.15,  # skin coupling of the two stations of a module: in opposition ±25° they reach ±7 mm
        "kappa_skin": 0.05,  # weaker coupling to the next module through the elastomer segment
        "theta0_deg": [0.0] * N_ACTUATORS,  # servo angles at power-up
        **DYNAMIXEL_PARAMS,  # the dynamixel driver's: port, ids, offsets, register map (dynamixel.py)
    }
    outputs = (
        Var("servos.theta", shape=(N_ACTUATORS,), unit="deg", description="servo output angles as reported"),
        Var("servos.safe", "str", description="why the servos hold position (safe state); '' when they follow "
            "control.theta_cmd"),
    )
    sim_outputs = (
        Var("truth.z", shape=(N_ACTUATORS,), unit="mm",
            description="true TE displacement at the actuator stations, + = TE down"),
    )

    @classmethod
    def check_params(cls, p):
        check_actuator_params(p)
        check_dynamixel(p, N_ACTUATORS)
        for key in ("delay_s", "tau_s", "backlash_deg", "kappa", "kappa_skin"):
            if not p[key] >= 0:
                raise ValueError(f"{key} = {p[key]} must be >= 0")
        for key in ("slew_dps", "r_mm"):
            if not p[key] > 0:
                raise ValueError(f"{key} = {p[key]} must be > 0")
        if not 0 < p["theta_max_deg"] <= 90:
            raise ValueError(f"theta_max_deg = {p['theta_max_deg']} must be in (0, 90] (z = r·sin(phi) is "
                             "monotone there)")
        if not p["kappa"] + p["kappa_skin"] < 0.5:
            raise ValueError(f"kappa + kappa_skin = {p['kappa'] + p['kappa_skin']} must be < 0.5 (else a "
                             "station follows its neighbours more than its own servo)")
        theta0 = p["theta0_deg"]
        if not (len(theta0) == N_ACTUATORS and all(isinstance(v, (int, float)) and math.isfinite(v)
                                                     and abs(v) <= p["theta_max_deg"] for v in theta0)):
            raise ValueError(f"theta0_deg = {theta0} must be {N_ACTUATORS} angles within ±theta_max_deg")

    def setup(self):
        self.dev = self.driver_module(self.driver).Device(self.p, self.write)
        self.theta = self.dev.step(0.0)
        self.write("servos.theta", self.theta)
        self.dev.command(self.theta)
        self.start_guarded("servos.safe")

    def step(self):
        why, entered = self.guard_actuator("servos.safe", "control.theta_cmd", "no answer from the servos")
        if entered:
            self.dev.command(self.theta)  # hold where they are
        elif not why:
            try:
                self.dev.command(self.value("control.theta_cmd"))
            except ValueError as exc:  # a malformed command from upstream: keep the last one, say why
                self.last_error = str(exc)
        # one period of simulated time per tick, as the tunnel does: a skipped tick (an overrun,
        # counted in the health) delays the twin by a period rather than making it jump
        theta = self.from_device(lambda: self.dev.step(1.0 / self.rate_hz), ServoError)
        if theta is not None:
            self.theta = theta
            self.write("servos.theta", theta)
