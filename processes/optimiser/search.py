"""The inner loop of Algorithm 1 (paper §III-C, §III-E): CMA-ES over (alpha, u) on the onboard model.

`search` minimises gamma = J(predict(x), CLt) (eq. 3) over the `Domain` from its middle, with lambda = 150
and x0 ± 2σ0 spanning the domain, until max(gamma) − min(gamma) < 1e-6 in a generation (Algorithm 1).

The TE limit is linear in u (24 half-spaces, DESIGN §4), so it is handled exactly instead of by the
paper's penalty (kept as `constraint="penalty"`): every candidate is repaired onto the feasible set
before it is scored (`repair`), CMA-ES is told the repaired point, and the CMA-ES best is polished by
SLSQP with the 24 linear constraints and the box. With the optimum on the limit, the penalty keeps a
share of every population on the wrong side, so max − min stays ~1e6 and the 1e-6 rule never fires
(DESIGN §6); the exact handling meets the rule, and the polish puts the optimum on the limit.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.optimize import minimize

from .cost import J, penalised
from .domain import Domain
from .wander import wander

Predict = Callable[[np.ndarray], np.ndarray]  # (n, 6) physical (alpha deg, u mm) -> (n, 2) [CL, CD]
Stop = Literal["tol", "step", "condition", "generations"]


class CMAES:
    """Vectorised (mu/mu_w, lambda)-CMA-ES, one whole population per `ask`: the paper's eqs. 4–9 with the
    default parameters and the active (negative-weight) covariance update of Hansen's 2016 tutorial.

    `tell(X, f)` takes the points as scored. Rows that differ from the ones asked (repaired or injected)
    have their steps shortened to at most sqrt(n) + 2n/(n + 2) in the Mahalanobis norm (Hansen 2011,
    "Injecting external solutions into CMA-ES"), so that a long repair cannot blow up the adaptation."""

    def __init__(self, mean: np.ndarray, sigma: float, popsize: int,
                 seed: int | np.random.Generator | None = None) -> None:
        mean = np.array(mean, float)
        if mean.ndim != 1 or mean.size < 1 or not np.all(np.isfinite(mean)):
            raise ValueError(f"mean must be a finite 1-D vector, got shape {mean.shape}")
        if not (math.isfinite(sigma) and sigma > 0):
            raise ValueError(f"sigma must be positive and finite, got {sigma}")
        if int(popsize) != popsize or popsize < 2:
            raise ValueError(f"popsize must be an integer >= 2, got {popsize}")
        n, lam = mean.size, int(popsize)
        self.n, self.popsize = n, lam
        self.rng = np.random.default_rng(seed)
        # Weights, learning rates and damping: the tutorial's Table 1.
        w = math.log((lam + 1) / 2) - np.log(np.arange(1, lam + 1))
        self.mu = lam // 2
        self.mu_eff = w[: self.mu].sum() ** 2 / (w[: self.mu] ** 2).sum()
        mu_eff_neg = w[self.mu:].sum() ** 2 / (w[self.mu:] ** 2).sum()
        self.c1 = 2 / ((n + 1.3) ** 2 + self.mu_eff)
        self.cmu = min(1 - self.c1, 2 * (self.mu_eff - 2 + 1 / self.mu_eff) / ((n + 2) ** 2 + self.mu_eff))
        neg_scale = min(1 + self.c1 / self.cmu if self.cmu > 0 else math.inf,
                        1 + 2 * mu_eff_neg / (self.mu_eff + 2),
                        (1 - self.c1 - self.cmu) / (n * self.cmu) if self.cmu > 0 else math.inf)
        self.w = np.where(w >= 0, w / w[w > 0].sum(), neg_scale * w / -w[w < 0].sum())
        self.cs = (self.mu_eff + 2) / (n + self.mu_eff + 5)
        self.ds = 1 + 2 * max(0.0, math.sqrt((self.mu_eff - 1) / (n + 1)) - 1) + self.cs
        self.cc = (4 + self.mu_eff / n) / (n + 4 + 2 * self.mu_eff / n)
        self.chi_n = math.sqrt(n) * (1 - 1 / (4 * n) + 1 / (21 * n * n))  # E||N(0, I)||
        self.max_step = math.sqrt(n) + 2 * n / (n + 2)
        # State.
        self.mean, self.sigma, self.generation = mean, float(sigma), 0
        self.C, self.eig_B, self.eig_D = np.eye(n), np.eye(n), np.ones(n)
        self.ps, self.pc = np.zeros(n), np.zeros(n)
        self._asked: np.ndarray | None = None

    @property
    def max_std(self) -> float:
        """The largest standard deviation of the search distribution (its longest axis)."""
        return self.sigma * float(self.eig_D.max())

    @property
    def condition(self) -> float:
        """The condition number of C."""
        return float(self.eig_D.max() / self.eig_D.min()) ** 2

    def ask(self) -> np.ndarray:
        """(popsize, n) candidates x_k ~ m + σ N(0, C) (eq. 4)."""
        Z = self.rng.standard_normal((self.popsize, self.n))
        self._asked = self.mean + self.sigma * (Z * self.eig_D) @ self.eig_B.T
        return self._asked.copy()

    def tell(self, X: np.ndarray, f: np.ndarray) -> None:
        """Update mean, step size and covariance (eqs. 5–9) from the points X (popsize, n) and costs f."""
        X, f = np.asarray(X, float), np.asarray(f, float)
        if X.shape != (self.popsize, self.n) or f.shape != (self.popsize,):
            raise ValueError(f"tell needs X ({self.popsize}, {self.n}) and f ({self.popsize},), "
                             f"got {X.shape} and {f.shape}")
        if np.any(np.isnan(f)) or not np.all(np.isfinite(X)):
            raise ValueError("tell needs finite points and costs that are not NaN")
        invsqrtC = (self.eig_B / self.eig_D) @ self.eig_B.T
        Y = (X - self.mean) / self.sigma
        # Rounding (e.g. a trip through physical units) does not make a point external.
        moved = (np.ones(self.popsize, bool) if self._asked is None
                 else ~np.all(np.isclose(X, self._asked, rtol=1e-12, atol=1e-12), axis=1))
        length = np.linalg.norm(Y[moved] @ invsqrtC, axis=1)
        Y[moved] *= np.minimum(1.0, self.max_step / np.maximum(length, 1e-300))[:, None]
        Y = Y[np.argsort(f, kind="stable")]
        yw = self.w[: self.mu] @ Y[: self.mu]
        self.mean = self.mean + self.sigma * yw
        self.ps = (1 - self.cs) * self.ps + math.sqrt(self.cs * (2 - self.cs) * self.mu_eff) * (invsqrtC @ yw)
        ps_norm = float(np.linalg.norm(self.ps))
        # Stall the rank-one path while p_sigma is long (a fast step-size increase is under way).
        ps_unbiased = ps_norm / math.sqrt(1 - (1 - self.cs) ** (2 * (self.generation + 1)))
        hs = ps_unbiased < (1.4 + 2 / (self.n + 1)) * self.chi_n
        self.pc = (1 - self.cc) * self.pc + hs * math.sqrt(self.cc * (2 - self.cc) * self.mu_eff) * yw
        # Negative weights act on steps normalised to the expected length n (keeps C positive definite).
        w_o = self.w * np.where(self.w >= 0, 1.0, self.n / np.maximum(np.sum((Y @ invsqrtC) ** 2, 1), 1e-300))
        decay = 1 + self.c1 * (1 - hs) * self.cc * (2 - self.cc) - self.c1 - self.cmu * self.w.sum()
        self.C = decay * self.C + self.c1 * np.outer(self.pc, self.pc) + self.cmu * (w_o * Y.T) @ Y
        # At most a factor e per generation (as Hansen's purecma): a degenerate C can make p_sigma huge.
        self.sigma *= math.exp(min(1.0, self.cs / self.ds * (ps_norm / self.chi_n - 1)))
        self.generation += 1
        D2, self.eig_B = np.linalg.eigh((self.C + self.C.T) / 2)
        self.eig_D = np.sqrt(np.maximum(D2, 1e-300))
        self._asked = None


def repair(x: np.ndarray, domain: Domain, te: bool = True) -> np.ndarray:
    """The feasible point (…, dim) for a candidate x (physical): clipped to the box, then u scaled toward 0.

    Scaling u by min(1, z_max/max|u @ B|) is exact and one matrix product for a whole population: z = 0
    (the jig shape) is strictly feasible and the feasible set convex, so the scaled point lies on the TE
    limit and stays in the box (which holds u = 0). Feasible points are returned unchanged, so repair
    is idempotent. te=False clips to the box only."""
    if not domain.u[0] <= 0.0 <= domain.u[1]:
        raise ValueError(f"the repair scales u toward 0, which must be inside the box {domain.u}")
    x = np.clip(np.asarray(x, float), domain.lo, domain.hi)
    if not te:
        return x
    worst = np.max(np.abs(domain.z(x)), axis=-1, keepdims=True)
    # A hair (1e-14, a few times the rounding of u @ B) inside, so a repaired point is never outside.
    scale = np.where(worst > domain.z_max, domain.z_max / np.maximum(worst, 1e-300) * (1 - 1e-14), 1.0)
    return np.concatenate([x[..., :1], x[..., 1:] * scale], axis=-1)


@dataclass(frozen=True)
class SearchResult:
    x: np.ndarray  # physical (alpha deg, u1..uq mm)
    CL: float  # predicted at x
    CD: float
    J: float  # eq. 3 at x (the penalised cost if x is infeasible)
    generations: int
    evaluations: int  # points passed to predict, polish included
    seconds: float
    stop: Stop
    polished: bool  # the SLSQP polish improved on the CMA-ES best
    feasible: bool

    @property
    def alpha(self) -> float:
        return float(self.x[0])

    @property
    def u(self) -> np.ndarray:
        return self.x[1:]


class _Scorer:
    """gamma for physical points in one predict call; counts the points evaluated."""

    def __init__(self, predict: Predict, CLt: float, domain: Domain, penalty: bool) -> None:
        self.predict, self.CLt, self.domain, self.penalty = predict, CLt, domain, penalty
        self.evaluations = 0

    def model(self, X: np.ndarray) -> np.ndarray:
        """[CL, CD] (n, 2) of X (n, dim), shape-checked."""
        Y = np.asarray(self.predict(X), float)
        if Y.shape != (len(X), 2):
            raise ValueError(f"predict must return ({len(X)}, 2) [CL, CD], got shape {Y.shape}")
        self.evaluations += len(X)
        return Y

    def __call__(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(costs (n,), predictions (n, 2)) of X (n, dim)."""
        Y = self.model(X)
        cost = J(Y[:, 0], Y[:, 1], self.CLt)
        if self.penalty:
            cost = penalised(cost, self.domain.z(X), self.domain.z_max)
        return cost, Y


def search(predict: Predict, CLt: float, domain: Domain | None = None, *, popsize: int = 150,
           sigma0: float = 0.5, tol: float = 1e-6, max_generations: int = 1000, tolx: float = 1e-9,
           max_condition: float = 1e14,
           constraint: Literal["exact", "penalty"] = "exact", polish: bool = True, polish_starts: int = 4,
           seed: int | np.random.Generator | None = None) -> SearchResult:
    """Minimise J(predict(x), CLt) (eq. 3) over the domain: CMA-ES (Algorithm 1's inner loop), then polish.

    CMA-ES runs in the normalised cube from its middle with step size sigma0 (0.5: x0 ± 2σ0 spans the
    cube) and stops when max(gamma) − min(gamma) < tol in a generation ("tol", the paper's 1e-6 rule),
    when its longest axis is below tolx in the cube ("step"), when the condition number of C exceeds
    max_condition ("condition": the distribution has collapsed onto a face, as the penalty variant's does
    on the TE limit while the 1e-6 rule never fires) or after max_generations ("generations").
    constraint "exact" repairs every candidate onto the TE limit and the box (`repair`) and tells CMA-ES
    the repaired point; "penalty" is the paper's: the box is repaired, TE violations are penalised
    (`penalised`). polish runs SLSQP with the exact constraints from the best point and from polish_starts
    space-filling feasible points (wander.py): a network of 1440 Gaussians has several basins, and a
    converged CMA-ES population sits in one of them (a polish costs ~20 ms); the best is kept if it
    beats the CMA-ES best."""
    domain = Domain() if domain is None else domain
    if not callable(predict):
        raise TypeError("predict must be callable: (n, dim) physical points -> (n, 2) [CL, CD]")
    if not (isinstance(CLt, (int, float, np.number)) and math.isfinite(CLt)):
        raise ValueError(f"CLt must be a finite number, got {CLt!r}")
    if int(max_generations) != max_generations or max_generations < 1:
        raise ValueError(f"max_generations must be an integer >= 1, got {max_generations}")
    if not (tol >= 0 and tolx >= 0 and max_condition > 1):
        raise ValueError(f"need tol >= 0, tolx >= 0 and max_condition > 1, got {tol}, {tolx}, {max_condition}")
    if int(polish_starts) != polish_starts or polish_starts < 0:
        raise ValueError(f"polish_starts must be an integer >= 0, got {polish_starts}")
    if constraint not in ("exact", "penalty"):
        raise ValueError(f"constraint must be 'exact' or 'penalty', got {constraint!r}")
    t0 = time.perf_counter()
    es = CMAES(np.zeros(domain.dim), sigma0, popsize, seed)
    score = _Scorer(predict, float(CLt), domain, penalty=constraint == "penalty")
    best_cost, best_x, best_y = math.inf, np.zeros(domain.dim), np.zeros(2)
    stop: Stop = "generations"
    for _ in range(int(max_generations)):
        X = repair(domain.physical(es.ask()), domain, te=constraint == "exact")
        cost, Y = score(X)
        es.tell(domain.normalise(X), cost)
        k = int(np.argmin(cost))
        if cost[k] < best_cost:
            best_cost, best_x, best_y = float(cost[k]), X[k], Y[k]
        if np.ptp(cost) < tol:
            stop = "tol"
            break
        if es.max_std < tolx:
            stop = "step"
            break
        if es.condition > max_condition:
            stop = "condition"
            break
    polished = False
    if polish:
        starts = [best_x, *(wander(domain, polish_starts, 0, order="spread") if polish_starts else ())]
        for x, c, y in (_polish(x0, score, domain) for x0 in starts):
            if c < best_cost:
                best_cost, best_x, best_y, polished = c, x, y, True
    return SearchResult(best_x, float(best_y[0]), float(best_y[1]), best_cost, es.generation, score.evaluations,
                        time.perf_counter() - t0, stop, polished, bool(domain.feasible(best_x)))


def _polish(x0: np.ndarray, score: _Scorer, domain: Domain, h: float = 1e-5
            ) -> tuple[np.ndarray, float, np.ndarray]:
    """SLSQP from x0 on eq. 3 with the box and the 24 TE half-spaces; (x, cost, [CL, CD]) of its end.

    Works in the normalised cube. The central-difference gradient (step h) and the value come from one
    predict call of 2·dim + 1 points, cached for the jac call at the same x."""
    n, s = domain.dim, 0.5 * (domain.hi - domain.lo)
    zc = domain.z(0.5 * (domain.hi + domain.lo))  # z at the cube's centre
    Bn = s[1:, None] * domain.B  # dz / d(normalised u), (q, 12)
    A = np.vstack([np.zeros((1, Bn.shape[1])), Bn]).T  # (12, dim): z = zc + A xn
    cons = {"type": "ineq", "fun": lambda xn: np.r_[domain.z_max - zc - A @ xn, domain.z_max + zc + A @ xn],
            "jac": lambda xn: np.vstack([-A, A])}
    steps = np.vstack([np.zeros(n), h * np.eye(n), -h * np.eye(n)])
    cache: dict[bytes, tuple[float, np.ndarray]] = {}

    def value_and_grad(xn: np.ndarray) -> tuple[float, np.ndarray]:
        key = xn.tobytes()
        if key not in cache:
            Y = score.model(domain.physical(xn + steps))
            j = J(Y[:, 0], Y[:, 1], score.CLt)
            cache.clear()  # SLSQP asks for the jac at the last point only
            cache[key] = (float(j[0]), (j[1: n + 1] - j[n + 1:]) / (2 * h))
        return cache[key]

    res = minimize(lambda xn: value_and_grad(xn)[0], domain.normalise(x0), jac=lambda xn: value_and_grad(xn)[1],
                   method="SLSQP", bounds=[(-1.0, 1.0)] * n, constraints=[cons],
                   options={"ftol": 1e-12, "maxiter": 100})
    x = repair(domain.physical(res.x), domain)  # clears SLSQP's ~1e-10 constraint slack
    cost, Y = score(x[None])
    return x, float(cost[0]), Y[0]
