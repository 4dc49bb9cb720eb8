"""The tunnel's manual driver: V and rho as an operator enters them, for a tunnel without a data link.

`tunnel.V` is `tunnel.V_set` as set (`dsim set tunnel.V_set 15.1`: the speed the tunnel's own display
shows), and rho comes from the `p_pa` and `T_k` parameters (the lab's barometer and thermometer). Nothing
here knows whether the wind really is at V: leave the test matrix's wind-off `zero` out, or take the
zeros by hand, with this driver.
"""

from __future__ import annotations

from typing import Any

from .freestream import density


class Device:
    def __init__(self, p: dict[str, Any]) -> None:
        self.rho = density(p["p_pa"], p["T_k"])

    def step(self, dt: float, V_set: float) -> tuple[float, float]:
        return V_set, self.rho
