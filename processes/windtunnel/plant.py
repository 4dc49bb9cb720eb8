"""The aerodynamic plant: CL, CD, lift, drag of the morphing half wing for (alpha, z[12], V, rho).

Lifting line (liftingline.py) over the half span with the root image; sections from the NeuralFoil
table (sections.py); the TE displacement between the 12 actuators follows the elastomer skin, modelled
as a natural cubic spline (the curve of least bending energy through the actuator points), continued
linearly past the outer actuators. A lumped ΔCD0 + Δk·CL² (support, gaps, open-jet effects the clean
physics lacks) is fitted to the paper's jig polar (DESIGN §5); the `paper` preset also scales the
morph-sensitive profile drag. Pure numpy/scipy: no bus.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline

from processes.wing.geometry import CHORD_M, MODULES, SPAN_M, actuator_y

from .liftingline import LiftingLine, LiftingLineError, Solution
from .sections import TABLE, SectionTable

# The jig polar derived from the paper (DESIGN §5): CL -> CD
JIG_CL = np.array([0.35, 0.50, 0.65, 0.80])
JIG_CD = np.array([0.0344, 0.0507, 0.0707, 0.0965])
JIG_ALPHA0_DEG = -6.557  # the paper's theoretical zero-lift alpha (Algorithm 2)

# Named calibrations (DESIGN §5). Both fit ΔCD0 + Δk·CL² to the jig polar; `paper` also scales the part
# of the section drag that morphing changes (cd minus the jig section's cd at the same cl), which brings
# the achievable drag reductions near the paper's Table III (see tools/validate_plant.py).
PRESETS = {
    "physical": {"morph_drag_scale": 1.0},
    "paper": {"morph_drag_scale": 3.0},
}
DEFAULT_PRESET = "physical"
TRIM_RANGE = (-15.0, 15.0)  # deg: the attached range of the section table (with margin to its ±20°)


@dataclass(frozen=True)
class PlantParams:
    span: float = SPAN_M  # half span (m)
    chord: float = CHORD_M  # root chord (m)
    taper: float = 1.0  # tip chord / root chord
    modules: int = MODULES
    x_morph: float = 0.65  # morph start (fraction of chord); the table must match
    stations: int = 40  # lifting-line stations
    root_leak: float = 0.9  # strength of the root image: 1 = sealed wall, 0 = free root end
    preset: str = DEFAULT_PRESET
    mu: float = 1.79e-5  # dynamic viscosity of air (Pa s), for Re
    table: str = str(TABLE)
    calib_V: float = 15.0  # the jig polar's condition (paper §V-A)
    calib_rho: float = 1.225
    dCD0: float | None = None  # None: fitted to the jig polar
    dk: float | None = None

    def check(self) -> None:
        problems = []
        for name in ("span", "chord", "taper", "mu", "calib_V", "calib_rho"):
            if not getattr(self, name) > 0:
                problems.append(f"{name} = {getattr(self, name)} must be > 0")
        if not 0.3 <= self.x_morph <= 0.9:
            problems.append(f"x_morph = {self.x_morph} must be in 0.3..0.9 (fraction of the chord)")
        if not (isinstance(self.stations, int) and 12 <= self.stations <= 400):
            problems.append(f"stations = {self.stations} must be an integer in 12..400")
        if not 0.0 <= self.root_leak <= 1.0:
            problems.append(f"root_leak = {self.root_leak} must be in 0..1")
        if self.preset not in PRESETS:
            problems.append(f"preset {self.preset!r} is unknown (known: {', '.join(PRESETS)})")
        if not (isinstance(self.modules, int) and self.modules >= 2):
            problems.append(f"modules = {self.modules} must be an integer >= 2")
        if not Path(self.table).is_file():
            problems.append(f"table {self.table} does not exist (build it with tools/build_airfoil_table.py)")
        if problems:
            raise ValueError("; ".join(problems))


@dataclass(frozen=True)
class Aero:
    """One plant evaluation. Coefficients on the half-wing area S; forces in wind axes (N)."""

    alpha: float
    CL: float
    CD: float
    CDi: float
    CDp: float
    Cm: float  # pitching moment about the quarter-chord line, on S·c_mean, nose up positive
    lift: float
    drag: float
    moment: float  # N m about the quarter-chord line
    q: float
    sol: Solution = field(repr=False)


class TrimError(RuntimeError):
    """No angle of attack within the table reaches the asked lift coefficient."""


def skin_operator(y_act: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Matrix M with z(y) = M @ z_act: natural cubic spline through the actuators, linear beyond them."""
    eye = np.eye(len(y_act))
    s = CubicSpline(y_act, eye, bc_type="natural")
    M = s(np.clip(y, y_act[0], y_act[-1]))
    for end, side in ((y_act[0], y < y_act[0]), (y_act[-1], y > y_act[-1])):
        M[side] = s(end) + np.outer(y[side] - end, s(end, 1))
    return M


class Plant:
    """The noiseless aerodynamic plant; evaluate() keeps the last circulation as the next warm start."""

    def __init__(self, params: PlantParams | None = None, **overrides) -> None:
        p = replace(params or PlantParams(), **overrides)
        p.check()
        self.p = p
        preset = PRESETS[p.preset]
        self.table = SectionTable(p.table, x_morph=p.x_morph, morph_drag_scale=preset["morph_drag_scale"])
        self.ll = LiftingLine(p.span, lambda y: p.chord * (1.0 + (p.taper - 1.0) * y / p.span),
                              n=p.stations, leak=p.root_leak)
        self.y_act = actuator_y(p.span, p.modules)
        self.M = skin_operator(self.y_act, self.ll.y)
        self.c_mean = self.ll.area / p.span
        self._G: np.ndarray | None = None
        self._cache: tuple | None = None
        self.dCD0, self.dk = 0.0, 0.0
        if p.dCD0 is None or p.dk is None:
            fit = self.fit_jig_correction()
            self.dCD0 = fit[0] if p.dCD0 is None else p.dCD0
            self.dk = fit[1] if p.dk is None else p.dk
        else:
            self.dCD0, self.dk = p.dCD0, p.dk

    # --- evaluation
    def _curves(self, z: np.ndarray, V: float, rho: float):
        key = (z.tobytes(), V, rho)
        if self._cache is None or self._cache[0] != key:
            z_st = self.M @ z * 1e-3  # mm -> m at the lifting-line stations
            re = rho * V * self.ll.c / self.p.mu
            self._cache = (key, self.table.stations(z_st / self.ll.c, re))
        return self._cache[1]

    def evaluate(self, alpha: float, z: np.ndarray, V: float = 15.0, rho: float = 1.225) -> Aero:
        """Aerodynamics at angle of attack alpha (deg) and TE displacements z[12] (mm)."""
        return self._run(float(alpha), z, V, rho, None)

    def trim(self, CLt: float, z: np.ndarray, V: float = 15.0, rho: float = 1.225,
             alpha0: float | None = None) -> Aero:
        """The evaluation whose CL equals CLt: alpha is an unknown of the same Newton iteration."""
        r = self._run(0.0 if alpha0 is None else float(alpha0), z, V, rho, float(CLt))
        if not TRIM_RANGE[0] <= r.alpha <= TRIM_RANGE[1]:
            raise TrimError(f"CL {CLt} needs alpha {r.alpha:.2f} deg, outside {TRIM_RANGE[0]}..{TRIM_RANGE[1]}")
        return r

    def _continuation(self, alpha: float, curves) -> Solution:
        """Past stall Newton from rest can wander off: march alpha from the attached range (|alpha| <= 4°)
        to the asked one, each solution the warm start of the next, halving the step where one fails."""
        a = float(np.clip(alpha, -4.0, 4.0))
        sol = self.ll.solve(np.full(self.ll.n, a), curves.lift, None, max_iter=200)
        step = 0.5 * np.sign(alpha - a)
        while a != alpha:
            nxt = min(a + step, alpha) if step > 0 else max(a + step, alpha)
            try:
                sol, a = self.ll.solve(np.full(self.ll.n, nxt), curves.lift, sol.G, max_iter=100), nxt
                step *= 1.5 if abs(step) < 1.0 else 1.0
            except (LiftingLineError, np.linalg.LinAlgError):
                step *= 0.5
                if abs(step) < 1e-3:
                    raise LiftingLineError(f"no solution at alpha {alpha:.3f} deg: the continuation stalled "
                                           f"at {a:.3f} deg") from None
        return sol

    def _run(self, alpha: float, z, V, rho, CLt: float | None) -> Aero:
        z = np.asarray(z, float).reshape(len(self.y_act))
        curves = self._curves(z, float(V), float(rho))
        geo = np.full(self.ll.n, alpha)
        try:
            sol = self.ll.solve(geo, curves.lift, self._G, CL_target=CLt)
        except (LiftingLineError, np.linalg.LinAlgError):
            try:  # a far warm start: from rest
                sol = self.ll.solve(geo, curves.lift, None, max_iter=200, CL_target=CLt)
            except (LiftingLineError, np.linalg.LinAlgError) as exc:
                if CLt is not None:
                    raise TrimError(f"CL {CLt} not reached: {exc}") from exc
                sol = self._continuation(alpha, curves)
        self._G = sol.G
        alpha += sol.offset
        CL, CDi = self.ll.coefficients(sol)
        cd, cm = curves.drag_moment(sol.alpha_eff)
        dy, c, S = self.ll.dy, self.ll.c, self.ll.area
        CDp = float((c * cd) @ dy) / S
        Cm = float((c * c * cm) @ dy) / (S * self.c_mean)
        CD = CDi + CDp + self.dCD0 + self.dk * CL * CL
        q = 0.5 * rho * V * V
        return Aero(alpha, CL, CD, CDi, CDp, Cm, CL * q * S, CD * q * S, Cm * q * S * self.c_mean, q, sol)

    # --- calibration
    def fit_jig_correction(self) -> tuple[float, float]:
        """Least-squares ΔCD0, Δk so that the jig polar passes the paper points (JIG_CL, JIG_CD)."""
        self.dCD0 = self.dk = 0.0
        zero = np.zeros(len(self.y_act))
        clean = np.array([self.trim(cl, zero, self.p.calib_V, self.p.calib_rho).CD for cl in JIG_CL])
        X = np.column_stack([np.ones_like(JIG_CL), JIG_CL**2])
        (d0, dk), *_ = np.linalg.lstsq(X, JIG_CD - clean, rcond=None)
        return float(d0), float(dk)

    def zero_lift_alpha(self, V: float = 15.0, rho: float = 1.225) -> float:
        return self.trim(0.0, np.zeros(len(self.y_act)), V, rho, alpha0=-6.0).alpha

