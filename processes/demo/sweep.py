"""Demo job: a jig-shape angle sweep through the simulated rig (an early form of the baseline phase).

For each table angle: command `opt.psi_ref`, wait until `table.psi` is there and the flow has settled,
average `balance.F` over a window, turn the mean into CL and CD with the table angle and q∞S. It has no
estimate of the misalignment eps yet (the optimiser's Algorithm 2, issue 6), so alpha is taken as psi:
its drag carries the bias that eps leaves (lift leaks into drag as L·sin eps). Prints one JSON summary.
"""

from __future__ import annotations

import json
import time

import numpy as np

from dsim import Process, Var
from processes.balance.frame import to_wind


class Sweep(Process):
    rate = None
    inputs = ("balance.F", "table.psi", "table.target", "table.settled", "tunnel.V", "tunnel.rho")
    params = {"angles": [-6.0, -3.0, 0.0, 3.0, 6.0], "settle_s": 1.5, "average_s": 3.0, "area_m2": 0.54,
              "tolerance_deg": 1e-6, "timeout_s": 30.0}
    outputs = (
        Var("opt.psi_ref", unit="deg", limits=(-20.0, 20.0), description="table angle reference"),
        Var("sweep.CL", description="measured lift coefficient of the last point"),
        Var("sweep.CD", description="measured drag coefficient of the last point"),
        Var("sweep.progress", unit="%", limits=(0.0, 100.0), description="how far the sweep is"),
    )

    @classmethod
    def check_params(cls, p):
        if not p["angles"] or not all(isinstance(a, (int, float)) and -20 <= a <= 20 for a in p["angles"]):
            raise ValueError(f"angles = {p['angles']} must be a non-empty list of degrees within ±20")
        for key in ("settle_s", "average_s", "area_m2", "tolerance_deg", "timeout_s"):
            if not p[key] > 0:
                raise ValueError(f"{key} = {p[key]} must be > 0")

    def run(self):
        points = []
        for i, psi_ref in enumerate(self.p["angles"]):
            self.write("opt.psi_ref", float(psi_ref))
            self.bus.end_step()
            if not (self._reach(psi_ref) and self.sleep(self.p["settle_s"])):
                break
            self.take("balance.F")  # drop what came before the window
            if not self.sleep(self.p["average_s"]):
                break
            F = np.array([s.value for s in self.take("balance.F")])
            psi, V, rho = self.value("table.psi"), self.value("tunnel.V"), self.value("tunnel.rho")
            lift, drag = to_wind(F[:, 0].mean(), F[:, 1].mean(), psi)
            qS = 0.5 * rho * V * V * self.p["area_m2"]
            point = {"psi": round(psi, 3), "CL": round(lift / qS, 4), "CD": round(drag / qS, 4),
                     "samples": len(F), "V": round(V, 2)}
            points.append(point)
            self.write("sweep.CL", point["CL"])
            self.write("sweep.CD", point["CD"])
            self.write("sweep.progress", 100.0 * (i + 1) / len(self.p["angles"]))
            self.bus.end_step()
            print(f"sweep: psi {psi:+6.2f} deg  CL {point['CL']:+.4f}  CD {point['CD']:+.4f}  "
                  f"({len(F)} balance samples)", flush=True)
        print("sweep: summary " + json.dumps({"points": points, "alpha_is_psi": True}), flush=True)

    def _reach(self, psi_ref: float) -> bool:
        """Wait until the table has taken psi_ref as its target and settled there, and the tunnel runs."""
        end = time.monotonic() + self.p["timeout_s"]
        while self.running and time.monotonic() < end:
            target, V = self.value("table.target"), self.value("tunnel.V")
            if (target is not None and V and abs(target - psi_ref) <= self.p["tolerance_deg"]
                    and self.value("table.settled")):
                return True
            self.sleep(0.05)
        if self.running:
            raise TimeoutError(f"table.psi did not reach {psi_ref} deg within {self.p['timeout_s']} s "
                               f"(last {self.value('table.psi')}); is the turntable running?")
        return False


PROCESS = Sweep
