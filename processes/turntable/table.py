"""Turntable twin (paper §V-A: Franke LTB 400, brushless motor, MSR-40 encoder; DESIGN §5).

A torque-limited motor drives the table inertia J (table, balance and wing) against viscous friction b:
J·psi'' = tau_max·u - b·psi', u the normalised motor command in [-1, 1]. Angles in degrees.
"""

from __future__ import annotations

import math


def quantise(psi: float, count: float) -> float:
    """An encoder reading: psi rounded to whole counts of `count` degrees."""
    return count * round(psi / count)


class Table:
    """The table's angle psi (deg) and rate (deg/s) under a motor command held over each step."""

    def __init__(self, psi0: float, *, inertia: float, friction: float, torque_max: float) -> None:
        self.psi = float(psi0)
        self.rate = 0.0
        self.a = friction / inertia  # 1/s
        self.k = math.degrees(torque_max / inertia)  # deg/s² at full command

    def step(self, u: float, dt: float) -> float:
        """Hold u (clamped to [-1, 1]) for dt seconds; returns psi. Exact for a held input, so any dt is stable."""
        u = min(1.0, max(-1.0, u))
        w_inf = self.k * u / self.a  # the rate this command settles to
        decay = -math.expm1(-self.a * dt)  # 1 - exp(-a dt)
        self.psi += w_inf * dt + (self.rate - w_inf) * decay / self.a
        self.rate = w_inf + (self.rate - w_inf) * (1.0 - decay)
        return self.psi


class Reference:
    """What the table is steered to: psi_ref clamped to [psi_min, psi_max], slewed at rate_max;
    a NaN or missing psi_ref keeps the last valid one."""

    def __init__(self, psi0: float, *, psi_min: float, psi_max: float, rate_max: float) -> None:
        self.psi_min, self.psi_max, self.rate_max = psi_min, psi_max, rate_max
        self.value = float(psi0)  # from where the table is: a table out of range slews back into it
        self.target = min(psi_max, max(psi_min, self.value))

    def hold(self, psi: float) -> None:
        """Stop the ramp where the table is (clamped to the range): the target until the next psi_ref."""
        self.value = self.target = min(self.psi_max, max(self.psi_min, float(psi)))

    def step(self, psi_ref: float | None, dt: float) -> float:
        if psi_ref is not None and not math.isnan(psi_ref):
            self.target = min(self.psi_max, max(self.psi_min, psi_ref))
        limit = self.rate_max * dt
        self.value += min(limit, max(-limit, self.target - self.value))
        return self.value


class Settled:
    """The table is settled when the reference ramp is done and psi has stayed within `tol` of the
    target for `hold_s`, moving on average slower than `rate_tol` over that hold: what the experiment
    waits for before it averages. At rest the encoder can flick by a count, and the filtered rate of
    one flick (a count over tf + dt) is about rate_tol itself, so the instantaneous rate only has to
    stay under FLICK × rate_tol; it is the hold's mean rate that must stay under rate_tol."""

    FLICK = 5.0

    def __init__(self, tol: float, rate_tol: float, hold_s: float) -> None:
        self.tol, self.rate_tol, self.hold_s = tol, rate_tol, hold_s
        self.since = 0.0
        self.start = 0.0  # psi when the hold began

    def update(self, ref: Reference, psi: float, rate: float, dt: float) -> bool:
        still = (ref.value == ref.target and abs(psi - ref.target) <= self.tol
                 and abs(rate) <= self.FLICK * self.rate_tol)
        if still and self.since > 0 and abs(psi - self.start) > self.rate_tol * max(self.since, self.hold_s):
            still = False  # creeping: faster than rate_tol on average since the hold began
        if not still:
            self.since = 0.0
        elif self.since == 0.0:
            self.start, self.since = psi, dt
        else:
            self.since += dt
        return self.since >= self.hold_s
