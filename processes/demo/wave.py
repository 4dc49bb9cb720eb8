"""Demo generator: a 1 kHz stream of a 3-axis sine (`wave.y`) and its phase as state."""

from __future__ import annotations

import math
import time

import numpy as np

from dsim import Process, Var


class Wave(Process):
    rate = 1000.0
    params = {"freq_hz": 2.0, "amplitude": 1.0}
    outputs = (
        Var("wave.y", shape=(3,), unit="N", kind="stream", description="three phase-shifted sines"),
        Var("wave.phase", unit="rad", description="phase of the first sine"),
        Var("wave.amplitude", unit="N", limits=(0.0, 10.0), settable=True, description="amplitude"),
    )

    def setup(self):
        self.t0 = time.perf_counter()
        self.write("wave.amplitude", self.p["amplitude"])
        self.shift = np.array([0.0, 2 * math.pi / 3, 4 * math.pi / 3])

    def step(self):
        phase = 2 * math.pi * self.p["freq_hz"] * (time.perf_counter() - self.t0)
        self.write("wave.y", self.value("wave.amplitude") * np.sin(phase + self.shift))
        self.write("wave.phase", math.fmod(phase, 2 * math.pi))


PROCESS = Wave
