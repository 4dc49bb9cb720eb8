"""Free-stream twin: airspeed with first-order response to its set point and small turbulence; the
air temperature wanders slowly, so the density does too."""

from __future__ import annotations

import numpy as np

R_AIR = 287.05  # J/(kg K)


def density(p_pa: float, t_k: float) -> float:
    """Ideal-gas air density."""
    return p_pa / (R_AIR * t_k)


class FreeStream:
    """V follows V_set with time constant tau; a first-order-filtered noise gives intensity `ti`;
    the temperature is an Ornstein–Uhlenbeck wander of std `t_std_k` and correlation time 60 s."""

    T_TAU_S = 60.0

    def __init__(self, v0: float, tau_s: float, ti: float, seed: int, t_std_k: float = 0.0) -> None:
        self.v = float(v0)
        self.tau = float(tau_s)
        self.ti = float(ti)
        self.t_std = float(t_std_k)
        self.gust = 0.0
        self.dT = 0.0
        self.rng = np.random.default_rng(seed)

    def temperature_offset(self, dt: float) -> float:
        a = np.exp(-dt / self.T_TAU_S)
        self.dT = a * self.dT + np.sqrt(1 - a * a) * self.t_std * self.rng.standard_normal()
        return self.dT

    def step(self, v_set: float, dt: float) -> float:
        a = np.exp(-dt / self.tau) if self.tau > 0 else 0.0
        self.v = a * self.v + (1 - a) * v_set
        b = np.exp(-dt / 0.5)  # turbulence correlation time 0.5 s
        self.gust = b * self.gust + np.sqrt(1 - b * b) * self.rng.standard_normal()
        return self.v * (1.0 + self.ti * self.gust)
