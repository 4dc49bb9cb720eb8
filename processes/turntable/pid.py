"""A plain discrete PID (paper §V-A: the turntable's PID, tuned for smooth tracking within its limits).

u = kp·(beta·ref - meas) + ki·∫(ref - meas)dt - kd·d(meas)/dt, clamped to [u_min, u_max].
- setpoint weight beta (1: the textbook PID; 0: I-PD, whose reference response has no zero and so
  no overshoot) changes how the reference is followed, not the loop's poles;
- derivative on the measurement, so that a reference step kicks nothing; low-passed with tf;
- anti-windup by conditional integration: the integrator runs toward an output limit only until the
  output meets it, so it never holds more than the limit calls for. (No fixed clamp of the integral:
  with beta < 1 it also carries kp·(1 - beta)·ref, which may exceed the output limits.)
"""

from __future__ import annotations


class Derivative:
    """The rate of a sampled measurement: its difference quotient low-passed with time constant tf."""

    def __init__(self, tf: float = 0.0) -> None:
        self.tf = tf
        self.rate = 0.0
        self._last: float | None = None

    def start(self, meas: float) -> None:
        self._last, self.rate = meas, 0.0

    def update(self, meas: float, dt: float) -> float:
        if self._last is not None and dt > 0:
            self.rate += dt / (self.tf + dt) * ((meas - self._last) / dt - self.rate)
        self._last = meas
        return self.rate


class PID:
    def __init__(self, kp: float, ki: float, kd: float, *, beta: float = 1.0, tf: float = 0.0,
                 u_min: float = -1.0, u_max: float = 1.0) -> None:
        self.kp, self.ki, self.kd, self.beta = kp, ki, kd, beta
        self.u_min, self.u_max = u_min, u_max
        self.integral = 0.0
        self.d = Derivative(tf)  # of the measurement

    @property
    def rate(self) -> float:
        return self.d.rate

    def start(self, ref: float, meas: float, u: float = 0.0) -> None:
        """Bumpless start (or transfer): the next update outputs u if ref and meas are unchanged."""
        self.d.start(meas)
        self.integral = u - self.kp * (self.beta * ref - meas)

    def update(self, ref: float, meas: float, dt: float) -> float:
        """The output for this sample; dt (s) since the last one."""
        self.d.update(meas, dt)
        e = ref - meas
        free = self.kp * (self.beta * ref - meas) - self.kd * self.rate
        integral = self.integral + self.ki * e * dt
        if e > 0:  # toward u_max: no further than where the output meets it, never back
            integral = min(integral, max(self.integral, self.u_max - free))
        elif e < 0:
            integral = max(integral, min(self.integral, self.u_min - free))
        self.integral = integral
        return min(self.u_max, max(self.u_min, free + integral))
