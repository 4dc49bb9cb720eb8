"""A Gaussian-process model of CL and CD that knows the balance's slow wander (pure numpy/scipy).

Each output is y = φ(x)·w + f(x) + g(t) + ε, a GP whose covariance is the sum of
- a polynomial trend φ(x)·w with a Gaussian prior on w, one variance per group of terms (the onboard
  model's trend: `rbf.trend_features` for CL; `rbf.drag_features` in (CL, u) for CD, CL taken from the
  lift GP);
- f(x), what the trend misses: a Matérn-5/2 GP over the normalised cube;
- g(t), the balance's slow wander: an Ornstein–Uhlenbeck process in time (covariance s² exp(−|Δt|/τ)),
  τ the balance's (`TAU_S`, processes/balance/noise.py): left free, τ grows until g explains the
  optimisation samples' common misfit (they come last, close together in time and in x), which is the
  trend's error there that the model must learn, not the balance's;
- ε, white scatter.
The zero's linear drift is left to the wind-off zeros (reduction.ZeroDrift) for the same reason. The
hyperparameters (group variances, the scales and the length) maximise the marginal likelihood (L-BFGS-B,
analytic gradient). Predictions are of the wing alone, φ(x)·w + f(x): the wander is no property of the
shape, and a sample's neighbours in time tell the wander it shares with them, so samples taken seconds
apart no longer carry it as error.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.linalg import cho_factor, cho_solve, solve_triangular
from scipy.optimize import minimize

from processes.trainer.rbf import drag_features, drag_groups, trend_features

from .domain import Domain

SQRT5 = np.sqrt(5.0)
# log-bounds of the hyperparameters besides the group variances, on standardised targets
BOUNDS = {"s_f": (1e-3, 3.0), "ell": (0.15, 6.0), "s_g": (1e-3, 3.0), "noise": (1e-3, 3.0)}
TAU_S = 8.0  # s: the balance's slow wander (processes/balance/noise.py, the rig's slow_tau_s)
V_BOUNDS = (1e-6, 1e2)  # a trend group's prior variance, per standardised coefficient
V_CONST = 1e2  # a vague prior on the constant


def matern52(r: np.ndarray) -> np.ndarray:
    return (1.0 + SQRT5 * r + 5.0 / 3.0 * r * r) * np.exp(-SQRT5 * r)


def _matern52_and_slope(r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """matern52(r / ell) and its derivative in log ell, from r = distance / ell."""
    e = np.exp(-SQRT5 * r)
    return (1.0 + SQRT5 * r + 5.0 / 3.0 * r * r) * e, 5.0 / 3.0 * r * r * (1.0 + SQRT5 * r) * e


def _distances(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    d2 = np.sum(A * A, 1)[:, None] + np.sum(B * B, 1)[None, :] - 2.0 * A @ B.T
    return np.sqrt(np.maximum(d2, 0.0))


@dataclass
class _Fit:
    """One output's fitted GP: what prediction needs."""
    mu: np.ndarray  # feature standardisation
    sd: np.ndarray
    var: np.ndarray  # prior variance of each standardised feature
    s_f: float
    ell: float
    X: np.ndarray  # (n, dim) cube points
    Z: np.ndarray  # (n, p) standardised features
    L: np.ndarray  # the covariance's Cholesky factor (lower)
    alpha: np.ndarray  # K⁻¹ y (standardised)
    y_mean: float
    y_scale: float
    theta: np.ndarray  # log hyperparameters, for the next fit's start


class Output:
    """The GP of one output over its trend's features, fitted by maximum marginal likelihood."""

    def __init__(self, groups: np.ndarray, tau_s: float = TAU_S) -> None:
        if not tau_s > 0:
            raise ValueError(f"tau_s = {tau_s} must be > 0")
        self.groups, self.tau = groups, float(tau_s)  # per feature column: -1 the constant, else its group
        self.n_groups = int(groups.max()) + 1
        self.fit_: _Fit | None = None

    def _theta0(self) -> np.ndarray:
        return np.log(np.r_[np.full(self.n_groups, 0.1), 0.3, 1.0, 0.5, 0.3])

    def _bounds(self) -> list[tuple[float, float]]:
        return ([tuple(np.log(V_BOUNDS))] * self.n_groups + [tuple(np.log(BOUNDS[k])) for k in BOUNDS])

    def fit(self, X: np.ndarray, F: np.ndarray, t: np.ndarray, y: np.ndarray, theta: np.ndarray | None = None) -> None:
        """X (n, dim) cube points, F (n, p) their trend features, t (n,) s, y (n,) the measured output; theta:
        log hyperparameters to start from besides the default (default: the previous fit's)."""
        mu = np.where(self.groups < 0, 0.0, F.mean(0))
        sd = F.std(0)
        sd = np.where((self.groups < 0) | (sd == 0), 1.0, sd)
        Z = (F - mu) / sd
        y_mean, y_scale = float(y.mean()), float(y.std()) or 1.0
        ys = (y - y_mean) / y_scale
        R = _distances(X, X)
        E = np.exp(-np.abs(t[:, None] - t[None, :]) / self.tau)
        g = self.groups
        ZZ = [Z[:, g == k] @ Z[:, g == k].T for k in range(self.n_groups)]
        const = Z[:, g < 0].sum(1)
        fixed = V_CONST * np.outer(const, const)
        n = len(y)
        I = np.eye(n)

        def covariance(theta: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
            """K at the log hyperparameters theta, and dK / d theta_i for each."""
            v = np.exp(theta[:self.n_groups])
            s_f, ell, s_g, noise = np.exp(theta[self.n_groups:])
            M, dM = _matern52_and_slope(R / ell)
            parts = [vk * Zk for vk, Zk in zip(v, ZZ)] + [s_f**2 * M, s_g**2 * E, noise**2 * I]
            K = fixed + sum(parts) + 1e-8 * I
            return K, parts[:-3] + [2 * parts[-3], s_f**2 * dM, 2 * parts[-2], 2 * parts[-1]]

        def nll(theta: np.ndarray) -> tuple[float, np.ndarray]:
            K, grads = covariance(theta)
            try:
                c = cho_factor(K, lower=True)
            except np.linalg.LinAlgError:
                return 1e10, np.zeros_like(theta)
            a = cho_solve(c, ys)
            W = np.outer(a, a) - cho_solve(c, I)  # d nll = -0.5 tr(W dK)
            value = 0.5 * ys @ a + np.sum(np.log(np.diag(c[0]))) + 0.5 * n * np.log(2 * np.pi)
            return value, np.array([-0.5 * np.sum(W * G) for G in grads])

        # from the default start and from the previous fit's: a warm start alone can stay in a basin that
        # new samples (a local misfit of the trend) have left
        if theta is None and self.fit_ is not None:
            theta = self.fit_.theta
        starts = [self._theta0()] + ([np.asarray(theta, float)] if theta is not None else [])
        lo_hi = np.array(self._bounds()).T
        fits = [minimize(nll, np.clip(s, *lo_hi), jac=True, method="L-BFGS-B", bounds=self._bounds(),
                         options={"maxiter": 200}) for s in starts]
        theta = min(fits, key=lambda r: r.fun).x
        v = np.exp(theta[:self.n_groups])
        s_f, ell = np.exp(theta[self.n_groups:self.n_groups + 2])
        L = np.linalg.cholesky(covariance(theta)[0])
        self.fit_ = _Fit(mu, sd, np.where(g < 0, V_CONST, v[np.maximum(g, 0)]), s_f, ell, X, Z, L,
                         cho_solve((L, True), ys), y_mean, y_scale, theta)

    def predict(self, Xs: np.ndarray, Fs: np.ndarray, std: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
        """The wing's part φ·w + f at cube points Xs (m, dim) with features Fs: mean (m,) and, with std, its std."""
        f = self.fit_
        Zs = (Fs - f.mu) / f.sd
        Ks = (Zs * f.var) @ f.Z.T + f.s_f**2 * matern52(_distances(Xs, f.X) / f.ell)
        mean = f.y_mean + f.y_scale * (Ks @ f.alpha)
        if not std:
            return mean, None
        prior = np.sum(Zs * Zs * f.var, 1) + f.s_f**2
        w = solve_triangular(f.L, Ks.T, lower=True)
        return mean, f.y_scale * np.sqrt(np.maximum(prior - np.sum(w * w, 0), 0.0))


class LiftDragGP:
    """CL and CD of physical points (alpha deg, u mm), learnt from timed samples (`fit`)."""

    def __init__(self, domain: Domain, tau_s: float = TAU_S) -> None:
        self.domain = domain
        q = domain.q
        # CL's trend_features are the first columns of CD's drag_features, with the same groups
        self.lift = Output(drag_groups(q)[:trend_features(np.zeros((1, q + 1))).shape[1]], tau_s)
        self.drag = Output(drag_groups(q), tau_s)

    def fit(self, x: np.ndarray, y: np.ndarray, t: np.ndarray, hyper: dict | None = None) -> None:
        """x (n, dim) physical, y (n, 2) measured [CL, CD], t (n,) s (any clock the samples share); hyper: a
        `hyper` to start from besides the default (default: the previous fit's)."""
        X = self.domain.normalise(np.asarray(x, float))
        y, t = np.asarray(y, float), np.asarray(t, float)
        hyper = hyper or {}
        F = trend_features(X)
        self.lift.fit(X, F, t, y[:, 0], hyper.get("lift"))
        CL, _ = self.lift.predict(X, F)
        self.drag.fit(X, drag_features(F, CL), t, y[:, 1], hyper.get("drag"))

    @property
    def hyper(self) -> dict[str, list[float]]:
        """The fitted log hyperparameters of each output (a later fit to the same samples starting from them
        finds the same model)."""
        return {name: o.fit_.theta.tolist() for name, o in (("lift", self.lift), ("drag", self.drag))
                if o.fit_ is not None}

    def predict(self, x: np.ndarray, std: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
        """(n, 2) [CL, CD] of physical points x (n, dim) and, with std, their (n, 2) standard deviations."""
        X = self.domain.normalise(np.atleast_2d(np.asarray(x, float)))
        F = trend_features(X)
        CL, s_CL = self.lift.predict(X, F, std)
        CD, s_CD = self.drag.predict(X, drag_features(F, CL), std)
        mean = np.column_stack([CL, CD])
        return mean, (np.column_stack([s_CL, s_CD]) if std else None)

    def lower_bound(self, kappa: float) -> Callable[[np.ndarray], np.ndarray]:
        """A predict for the search: [CL mean, CD mean − kappa std] (kappa 0: the mean)."""
        def predict(x: np.ndarray) -> np.ndarray:
            mean, s = self.predict(x, std=kappa > 0)
            if kappa > 0:
                mean[:, 1] -= kappa * s[:, 1]
            return mean
        return predict

