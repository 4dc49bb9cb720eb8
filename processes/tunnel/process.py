"""The tunnel process: the sim driver is the free-stream twin (real pitot drivers: issue 7)."""

from __future__ import annotations

from dsim import Process, Var

from .freestream import FreeStream, density


class Tunnel(Process):
    rate = 10.0
    drivers = ("sim",)
    params = {"V": 15.0, "tau_s": 2.0, "turbulence": 0.005, "p_pa": 101325.0, "T_k": 288.15,
              "T_std_k": 0.2, "seed": 1}
    outputs = (
        Var("tunnel.V", unit="m/s", limits=(0.0, 60.0), description="free-stream airspeed"),
        Var("tunnel.rho", unit="kg/m^3", limits=(0.5, 1.5), description="air density"),
        Var("tunnel.V_set", unit="m/s", limits=(0.0, 40.0), settable=True, description="airspeed set point"),
    )

    @classmethod
    def check_params(cls, p):
        if not 0 <= p["V"] <= 40:
            raise ValueError(f"V = {p['V']} m/s is outside 0..40")
        for key in ("tau_s", "turbulence", "T_std_k"):
            if p[key] < 0:
                raise ValueError(f"{key} = {p[key]} must be >= 0")
        if not (p["p_pa"] > 0 and p["T_k"] > 0):
            raise ValueError(f"p_pa = {p['p_pa']} and T_k = {p['T_k']} must be > 0")

    def setup(self):
        self.stream = FreeStream(self.p["V"], self.p["tau_s"], self.p["turbulence"], self.p["seed"],
                                 self.p["T_std_k"])
        self.write("tunnel.V_set", self.p["V"])

    def step(self):
        dt = 1.0 / self.rate_hz
        v = self.stream.step(self.value("tunnel.V_set"), dt)
        self.write("tunnel.V", max(0.0, v))
        self.write("tunnel.rho", density(self.p["p_pa"], self.p["T_k"] + self.stream.temperature_offset(dt)))
