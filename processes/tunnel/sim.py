"""The tunnel's sim driver: the free-stream twin (freestream.py)."""

from __future__ import annotations

from typing import Any

from .freestream import FreeStream, density


class Device:
    """`step(dt, V_set) -> (V, rho)`: V follows its set point with turbulence; rho wanders with T."""

    def __init__(self, p: dict[str, Any]) -> None:
        self.p = p
        self.stream = FreeStream(p["V"], p["tau_s"], p["turbulence"], p["seed"], p["T_std_k"])

    def step(self, dt: float, V_set: float) -> tuple[float, float]:
        v = self.stream.step(V_set, dt)
        return max(0.0, v), density(self.p["p_pa"], self.p["T_k"] + self.stream.temperature_offset(dt))
