"""The servos' sim driver: the actuator twin; the only servo code that writes ground truth (`truth.z`)."""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from .actuator import ActuatorArray


class Device:
    """Same interface as a real servo bus: `command(theta_cmd)`, `step(dt) -> theta` as the servos report it."""

    def __init__(self, p: dict[str, Any], write: Callable[[str, Any], int]) -> None:
        self.write = write
        self.twin = ActuatorArray(
            np.asarray(p["theta0_deg"], float), delay_s=p["delay_s"], theta_max=p["theta_max_deg"],
            slew_dps=p["slew_dps"], tau_s=p["tau_s"], backlash=p["backlash_deg"], r_mm=p["r_mm"],
            kappa=p["kappa"], kappa_skin=p["kappa_skin"])

    def command(self, theta_cmd: np.ndarray) -> None:
        self.twin.command(theta_cmd)

    def step(self, dt: float) -> np.ndarray:
        theta = self.twin.step(dt)
        self.write("truth.z", self.twin.z)
        return theta
