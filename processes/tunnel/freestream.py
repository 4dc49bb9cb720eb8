"""Free-stream twin: airspeed with first-order response to its set point and small turbulence."""

from __future__ import annotations

import numpy as np

R_AIR = 287.05  # J/(kg K)


def density(p_pa: float, t_k: float) -> float:
    """Ideal-gas air density."""
    return p_pa / (R_AIR * t_k)


class FreeStream:
    """V follows V_set with time constant tau; a first-order-filtered noise gives intensity `ti`."""

    def __init__(self, v0: float, tau_s: float, ti: float, seed: int) -> None:
        self.v = float(v0)
        self.tau = float(tau_s)
        self.ti = float(ti)
        self.gust = 0.0
        self.rng = np.random.default_rng(seed)

    def step(self, v_set: float, dt: float) -> float:
        a = np.exp(-dt / self.tau) if self.tau > 0 else 0.0
        self.v = a * self.v + (1 - a) * v_set
        b = np.exp(-dt / 0.5)  # turbulence correlation time 0.5 s
        self.gust = b * self.gust + np.sqrt(1 - b * b) * self.rng.standard_normal()
        return self.v * (1.0 + self.ti * self.gust)
