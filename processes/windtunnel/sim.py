"""The wind tunnel twin: the plant at the true shape and angle, with a settling lag and unsteadiness.

Reads the servos' and the turntable's truth (`truth.z`, `truth.alpha`) and the free stream; writes the
true coefficients and forces (`truth.CL`, `truth.CD`, `truth.lift`, `truth.drag`, `truth.moment`) that
the balance twin measures. Simulation only: every variable it touches is ground truth.

The lifting line is solved on a thread of its own (`Solver`), never in the 100 Hz tick: a new shape's
solve takes 0.5-2 ms, more on a loaded machine, and the tick must not wait for it. Each tick asks for
the newest condition and lags towards the newest solution; that it is a few ms late does not matter
beside the flow's own 0.3 s settling.
"""

from __future__ import annotations

import dataclasses
import threading

import numpy as np

from dsim import Process, Var

from .liftingline import LiftingLineError
from .plant import DEFAULT_PRESET, Plant, PlantParams

ALPHA_TOL_DEG = 1e-3  # ΔCL ~ 1e-4: a hundredth of a 40 s average's scatter
Z_TOL_MM = 0.01  # ΔCL ~ 5e-4: an eighth of a 40 s average's scatter, and well above the jitter of a servo under control
_PLANT = {f.name: f.default for f in dataclasses.fields(PlantParams)
          if f.name not in ("table", "dCD0", "dk", "calib_V", "calib_rho")}


class Solver:
    """The plant's evaluations on a thread: `ask` the newest condition, read the newest `result`."""

    def __init__(self, plant: Plant) -> None:
        self.plant = plant
        self.result: np.ndarray | None = None  # [CL, CD, Cm] of the last condition solved
        self.error = ""  # why the last condition has no solution ('' when it had one)
        self._asked: tuple | None = None
        self._wake = threading.Condition()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="windtunnel-solver", daemon=True)
        self._thread.start()

    def ask(self, alpha: float, z: np.ndarray, V: float, rho: float) -> None:
        """Solve this condition next (replacing one not yet begun: only the newest matters)."""
        with self._wake:
            self._asked = (alpha, np.array(z, float), V, rho)
            self._wake.notify()

    def close(self) -> None:
        with self._wake:
            self._closed = True
            self._wake.notify()
        self._thread.join(timeout=5.0)

    def _run(self) -> None:
        while True:
            with self._wake:
                self._wake.wait_for(lambda: self._asked is not None or self._closed)
                if self._closed:
                    return
                asked, self._asked = self._asked, None
            try:
                r = self.plant.evaluate(*asked)
                self.result, self.error = np.array([r.CL, r.CD, r.Cm]), ""
            except LiftingLineError as exc:
                # deep in stall with a morphed shape the lifting line has no solution (a fold of its
                # branch): the forces keep their last value, and it is said, rather than the twin dying
                self.error = f"no aerodynamics at alpha {asked[0]:.2f} deg with this shape: {exc}"


class WindTunnel(Process):
    rate = 100.0
    drivers = ("sim",)
    params = {
        **{k: (float(v) if isinstance(v, float) else v) for k, v in _PLANT.items()},
        "preset": DEFAULT_PRESET,
        "tau_s": 0.3,  # flow settling after a change of shape or angle (first order)
        "unsteady": 0.004,  # std of the relative fluctuation of CL and CD
        "unsteady_tau_s": 0.2,
        "balance_axis": 0.25,  # the balance's moment axis, fraction of the chord from the leading edge
        "seed": 2,
    }
    inputs = ("tunnel.V", "tunnel.rho")
    sim_inputs = ("truth.z", "truth.alpha")
    sim_outputs = (
        Var("truth.CL", description="true lift coefficient (half-wing area)"),
        Var("truth.CD", description="true drag coefficient"),
        Var("truth.lift", unit="N", description="true lift, wind axes"),
        Var("truth.drag", unit="N", description="true drag, wind axes"),
        Var("truth.moment", unit="N m", description="true pitching moment about the balance axis, nose up"),
    )

    @classmethod
    def plant_params(cls, p) -> PlantParams:
        return PlantParams(**{k: p[k] for k in _PLANT})

    @classmethod
    def check_params(cls, p):
        cls.plant_params(p).check()
        for key in ("tau_s", "unsteady", "unsteady_tau_s"):
            if p[key] < 0:
                raise ValueError(f"{key} = {p[key]} must be >= 0")
        if not 0.0 <= p["balance_axis"] <= 1.0:
            raise ValueError(f"balance_axis = {p['balance_axis']} must be in 0..1 (fraction of the chord)")

    def setup(self):
        self.plant = Plant(self.plant_params(self.p))
        self.solver = Solver(self.plant)
        self.rng = np.random.default_rng(self.p["seed"])
        self.coef = None  # lagged [CL, CD, Cm]
        self.gust = np.zeros(2)
        self._key = None  # the condition last asked of the solver

    def teardown(self):
        self.solver.close()

    def step(self):
        dt = 1.0 / self.rate_hz
        z = self.value("truth.z")
        alpha = self.value("truth.alpha")
        V, rho = self.value("tunnel.V"), self.value("tunnel.rho")
        if z is None or alpha is None or V is None or rho is None:
            return  # waiting for the servos, the table and the tunnel
        if self._changed(z, alpha, V, rho):
            self._key = (np.array(z, float), alpha, V, rho)
            self.solver.ask(alpha, z, V, rho)
        if self.solver.error:
            self.last_error = self.solver.error
        target = self.solver.result
        if target is None:
            return  # the first solution is not there yet
        lag = 1.0 - np.exp(-dt / self.p["tau_s"]) if self.p["tau_s"] > 0 else 1.0
        self.coef = target.copy() if self.coef is None else self.coef + lag * (target - self.coef)
        a = np.exp(-dt / self.p["unsteady_tau_s"]) if self.p["unsteady_tau_s"] > 0 else 0.0
        self.gust = a * self.gust + np.sqrt(1 - a * a) * self.rng.standard_normal(2)
        CL, CD = self.coef[:2] * (1.0 + self.p["unsteady"] * self.gust)
        qS = 0.5 * rho * V * V * self.plant.ll.area
        lift, drag = CL * qS, CD * qS
        normal = lift * np.cos(np.radians(alpha)) + drag * np.sin(np.radians(alpha))
        moment = self.coef[2] * qS * self.plant.c_mean + normal * (self.p["balance_axis"] - 0.25) * self.plant.c_mean
        self.write("truth.CL", CL)
        self.write("truth.CD", CD)
        self.write("truth.lift", lift)
        self.write("truth.drag", drag)
        self.write("truth.moment", moment)

    def _changed(self, z, alpha, V, rho) -> bool:
        """Worth a new plant evaluation? Shape and angle to well below what the balance resolves;
        V and rho only change the Reynolds number here (the forces use the live q), so 1% is plenty."""
        if self._key is None:
            return True
        z0, a0, V0, r0 = self._key
        return (abs(alpha - a0) > ALPHA_TOL_DEG or np.max(np.abs(z - z0)) > Z_TOL_MM
                or abs(V - V0) > 0.01 * V0 or abs(rho - r0) > 0.01 * r0)
