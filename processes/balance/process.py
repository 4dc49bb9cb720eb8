"""The balance process: one force sample per tick, as a stream (every sample reaches the optimiser)."""

from __future__ import annotations

from dsim import Process, Var

from .noise import ChannelNoise

CHANNELS = ("Fx", "Fy", "Mz")


class Balance(Process):
    rate = 1000.0
    drivers = ("sim",)
    params = {
        # per channel [Fx N, Fy N, Mz N m]; see noise.py for what each part is and why these values
        "white": [0.5, 1.5, 0.1],
        "vibration": [0.6, 2.0, 0.2],
        "slow": [0.106, 0.53, 0.03],
        "slow_tau_s": 8.0,
        "drift_per_s": [1e-4, 1e-4, 0.0],
        "mode_hz": 14.0,
        "mode_zeta": 0.04,
        "seed": 3,
    }
    outputs = (
        Var("balance.F", shape=(3,), unit="N, N, N m", kind="stream",
            description="[Fx, Fy, Mz] in the balance frame: x along the chord, y normal, z spanwise"),
    )
    sim_inputs = ("truth.lift", "truth.drag", "truth.moment", "truth.alpha")

    @classmethod
    def channels(cls, p) -> list[ChannelNoise]:
        return [ChannelNoise(white=float(p["white"][k]), vibration=float(p["vibration"][k]),
                             slow=float(p["slow"][k]), slow_tau_s=float(p["slow_tau_s"]),
                             drift_per_s=float(p["drift_per_s"][k]), mode_hz=float(p["mode_hz"]),
                             mode_zeta=float(p["mode_zeta"])) for k in range(3)]

    @classmethod
    def check_params(cls, p):
        for key in ("white", "vibration", "slow", "drift_per_s"):
            v = p[key]
            if not (isinstance(v, list) and len(v) == 3 and all(isinstance(x, (int, float)) for x in v)):
                raise ValueError(f"{key} = {v!r} must be a list of 3 numbers [Fx, Fy, Mz]")
        for name, ch in zip(CHANNELS, cls.channels(p)):
            ch.check(name)

    def setup(self):
        from .sim import SimBalance

        self.dev = SimBalance(self, self.channels(self.p), self.rate_hz, self.p["seed"])

    def step(self):
        self.write("balance.F", self.dev.sample())
