"""The tunnel process: tunnel.V and tunnel.rho at 10 Hz from its driver (`Device(params)` with
`step(dt, V_set, ...) -> (V, rho)`, or None while it has no reading yet; after dt, step takes the values of
the process's settable variables in their declared order): `sim`, the free-stream twin; `manual`, V and rho
as an operator enters them (`tunnel.V_set`, `tunnel.rho_set`); `pitot`, a pitot-static transducer and
thermometer on a serial line, its refused lines said in the health. A driver error puts the process in its
`fault` state (message in its health) until the next good reading.
"""

from __future__ import annotations

from typing import Any

from dsim import Process, Var

from .pitot import PARAMS as PITOT_PARAMS
from .pitot import V_MAX, TunnelError

RHO_LIMITS = (0.5, 1.5)  # kg/m^3


class Tunnel(Process):
    rate = 10.0
    drivers = ("sim", "manual", "pitot")
    params = {"V": 15.0, "tau_s": 2.0, "turbulence": 0.005, "p_pa": 101325.0, "T_k": 288.15,
              "T_std_k": 0.2, "seed": 1, **PITOT_PARAMS}
    outputs = (
        Var("tunnel.V", unit="m/s", limits=(0.0, V_MAX), description="free-stream airspeed"),
        Var("tunnel.rho", unit="kg/m^3", limits=RHO_LIMITS, description="air density"),
        Var("tunnel.V_set", unit="m/s", limits=(0.0, 40.0), settable=True, description="airspeed set point"),
    )
    # the manual driver's own: the others measure or model rho
    manual_outputs = (
        Var("tunnel.rho_set", unit="kg/m^3", limits=RHO_LIMITS, settable=True,
            description="air density as entered (manual driver)"),
    )

    @classmethod
    def variables(cls, name: str, params: dict[str, Any], driver: str = "sim") -> list[Var]:
        """Its outputs and health, and with the manual driver tunnel.rho_set."""
        return [*super().variables(name, params, driver), *(cls.manual_outputs if driver == "manual" else ())]

    @classmethod
    def check_params(cls, p):
        if not 0 <= p["V"] <= 40:
            raise ValueError(f"V = {p['V']} m/s is outside 0..40")
        for key in ("tau_s", "turbulence", "T_std_k"):
            if p[key] < 0:
                raise ValueError(f"{key} = {p[key]} must be >= 0")
        if not (p["p_pa"] > 0 and p["T_k"] > 0):
            raise ValueError(f"p_pa = {p['p_pa']} and T_k = {p['T_k']} must be > 0")
        if not (p["pitot_timeout_s"] > 0 and isinstance(p["pitot_baud"], int) and p["pitot_baud"] > 0):
            raise ValueError(f"pitot_timeout_s = {p['pitot_timeout_s']} must be > 0 and pitot_baud a positive integer")

    def setup(self):
        self.dev = self.driver_module(self.driver).Device(self.p)
        self.entered = [v.name for v in self.variables(self.name, self.p, self.driver) if v.settable]
        self.write("tunnel.V_set", self.p["V"])
        if self.driver == "manual":
            self.write("tunnel.rho_set", self.dev.rho0)  # the p_pa and T_k params' until one is entered

    def step(self):
        got = self.from_device(lambda: self.dev.step(1.0 / self.rate_hz, *map(self.value, self.entered)), TunnelError)
        problems = getattr(self.dev, "problems", None)  # the pitot's refused lines, while it runs on
        if problems is not None and (said := problems()):
            self.last_error = said
        if got is None:
            return
        V, rho = got
        self.write("tunnel.V", V)
        self.write("tunnel.rho", rho)
