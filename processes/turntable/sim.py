"""The turntable's sim driver: motor, table and encoder twin; the only turntable code that knows the hidden
misalignment eps_true and writes ground truth (`truth.alpha` = psi + eps_true, DESIGN §3)."""

from __future__ import annotations

from typing import Any, Callable

from .table import Table, quantise


class Device:
    """Same interface as the real drive: `command(u)` (normalised motor command), `step(dt) -> psi` (encoder)."""

    def __init__(self, p: dict[str, Any], write: Callable[[str, Any], int]) -> None:
        self.write = write
        self.table = Table(p["psi0_deg"], inertia=p["inertia_kgm2"], friction=p["friction_Nms"],
                           torque_max=p["torque_max_Nm"])
        self.count = p["encoder_count_deg"]
        self.eps_true = p["eps_true_deg"]
        self.u = 0.0

    def command(self, u: float) -> None:
        self.u = u

    def step(self, dt: float) -> float:
        psi = self.table.step(self.u, dt)
        self.write("truth.alpha", psi + self.eps_true)
        return quantise(psi, self.count)
