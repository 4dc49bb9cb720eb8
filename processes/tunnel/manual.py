"""The tunnel's manual driver: V and rho as an operator enters them, for a tunnel without a data link.

`tunnel.V` is `tunnel.V_set` as set (`dsim set tunnel.V_set 15.1`: the speed the tunnel's own display
shows) and `tunnel.rho` is `tunnel.rho_set` (`dsim set tunnel.rho_set 1.19`: from the lab's barometer
and thermometer as they are read during the run), which starts at the density of the `p_pa` and `T_k`
parameters. Nothing here knows whether the wind really is at V: leave the test matrix's wind-off `zero`
out, or take the zeros by hand, with this driver.
"""

from __future__ import annotations

from typing import Any

from .freestream import density


class Device:
    """`step(dt, V_set, rho_set) -> (V, rho)`: the entries as they stand; `rho0`: rho_set's first value."""

    def __init__(self, p: dict[str, Any]) -> None:
        self.rho0 = density(p["p_pa"], p["T_k"])

    def step(self, dt: float, V_set: float, rho_set: float) -> tuple[float, float]:
        return V_set, rho_set
