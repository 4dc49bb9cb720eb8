"""The reference optimum: the true best shape and alpha for a target CL, found on the noiseless plant.

min CD(alpha, z(u)) subject to CL = CLt and |z_i| <= z_max, with z = z_of_u(u) the virtual shape
(paper eq. 2) — the space the online optimiser searches, so this is the limit it can reach. Alpha is
eliminated by trimming (CL = CLt exactly); the TE limit is 24 linear half-spaces in u. Two different
optimisers must agree: SLSQP (gradient, exact linear constraints, multi-start) and CMA-ES (the `cmaes`
library, derivative-free, with a quadratic penalty outside the TE limit and the feasible best kept).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from cmaes import CMA
from scipy.optimize import minimize

from processes.wing.shape import z_of_u

from .plant import Plant, TrimError


@dataclass
class Optimum:
    method: str
    CLt: float
    CD: float
    alpha: float
    u: np.ndarray
    z: np.ndarray
    evaluations: int
    seconds: float

    def as_dict(self) -> dict:
        return {"method": self.method, "CD": self.CD, "alpha": self.alpha, "u": self.u.round(4).tolist(),
                "z": self.z.round(3).tolist(), "evaluations": self.evaluations, "seconds": round(self.seconds, 2)}


class _Objective:
    """CD at the trimmed alpha; counts evaluations and remembers the last alpha as the next start."""

    def __init__(self, plant: Plant, CLt: float, q: int, V: float, rho: float) -> None:
        self.plant, self.CLt, self.V, self.rho = plant, CLt, V, rho
        self.B = z_of_u(np.eye(q), plant.y_act, plant.p.span)  # (q, 12): z = u @ B
        self.n = 0
        self.alpha = 0.0

    def z(self, u: np.ndarray) -> np.ndarray:
        return np.asarray(u) @ self.B

    def __call__(self, u: np.ndarray) -> float:
        self.n += 1
        try:
            r = self.plant.trim(self.CLt, self.z(u), self.V, self.rho, alpha0=self.alpha)
        except TrimError:
            return 1.0  # an unreachable CL: far worse than any real drag
        self.alpha = r.alpha
        return r.CD


def slsqp(plant: Plant, CLt: float, z_max: float = 10.0, q: int = 5, starts: int = 4, seed: int = 0,
          V: float = 15.0, rho: float = 1.225) -> Optimum:
    """SLSQP from the jig shape and `starts - 1` random feasible starts; the best result."""
    t0 = time.perf_counter()
    f = _Objective(plant, CLt, q, V, rho)
    A = np.vstack([f.B.T, -f.B.T])  # A u <= z_max: the 24 half-spaces
    cons = {"type": "ineq", "fun": lambda u: z_max - A @ u, "jac": lambda u: -A}
    rng = np.random.default_rng(seed)
    x0s = [np.zeros(q)] + [_feasible(rng, f.B, z_max) for _ in range(starts - 1)]
    best = None
    for x0 in x0s:
        res = minimize(f, x0, method="SLSQP", constraints=[cons],
                       options={"ftol": 1e-10, "maxiter": 100, "eps": 1e-3})  # eps ≫ trim noise
        u = np.clip(res.x, -1e3, 1e3)
        if np.max(np.abs(f.z(u))) <= z_max + 1e-6 and (best is None or f(u) < best[0]):
            best = (f(u), u)
    return _result("SLSQP", plant, f, best[1], t0)


def cma_es(plant: Plant, CLt: float, z_max: float = 10.0, q: int = 5, seed: int = 0, popsize: int = 16,
           V: float = 15.0, rho: float = 1.225, max_generations: int = 200) -> Optimum:
    """CMA-ES over u with a quadratic penalty past the TE limit; stops on a 1e-8 spread of CD."""
    t0 = time.perf_counter()
    f = _Objective(plant, CLt, q, V, rho)
    sigma = z_max / 2.0  # x0 ± 2σ spans the feasible range of the constant term
    es = CMA(mean=np.zeros(q), sigma=sigma, population_size=popsize, seed=seed)
    best = (np.inf, np.zeros(q))
    for _ in range(max_generations):
        sols = []
        for _ in range(es.population_size):
            u = es.ask()
            excess = np.max(np.abs(f.z(u))) - z_max
            cd = f(u)
            if excess <= 0 and cd < best[0]:
                best = (cd, u)
            sols.append((u, cd + (1.0 + excess) ** 2 - 1.0 + 1e-3 if excess > 0 else cd))
        es.tell(sols)
        values = [s[1] for s in sols]
        if max(values) - min(values) < 1e-8:
            break
    return _result("CMA-ES", plant, f, best[1], t0)


def _feasible(rng: np.random.Generator, B: np.ndarray, z_max: float) -> np.ndarray:
    u = rng.uniform(-z_max, z_max, B.shape[0]) / np.arange(1, B.shape[0] + 1)
    return u * min(1.0, 0.9 * z_max / np.max(np.abs(u @ B)))


def _result(method: str, plant: Plant, f: _Objective, u: np.ndarray, t0: float) -> Optimum:
    z = f.z(u)
    r = plant.trim(f.CLt, z, f.V, f.rho, alpha0=f.alpha)
    return Optimum(method, f.CLt, r.CD, r.alpha, np.asarray(u, float), z, f.n, time.perf_counter() - t0)


def reference(plant: Plant, CLt: float, z_max: float = 10.0, V: float = 15.0, rho: float = 1.225) -> dict:
    """Both optimisers, the jig drag at CLt and the drag reduction of the better optimum."""
    jig = plant.trim(CLt, np.zeros(len(plant.y_act)), V, rho)
    runs = [slsqp(plant, CLt, z_max, V=V, rho=rho), cma_es(plant, CLt, z_max, V=V, rho=rho)]
    best = min(runs, key=lambda o: o.CD)
    return {"CLt": CLt, "CD_jig": jig.CD, "alpha_jig": jig.alpha, "CD_opt": best.CD,
            "reduction_pct": 100.0 * (1.0 - best.CD / jig.CD), "alpha": best.alpha,
            "z": best.z.round(3).tolist(), "u": best.u.round(4).tolist(),
            "agreement_pct": 100.0 * abs(runs[0].CD - runs[1].CD) / best.CD,
            "runs": [o.as_dict() for o in runs]}
