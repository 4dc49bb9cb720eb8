"""Gaussian RBF networks (paper eq. 10) trained on-line by Adagrad (eq. 11): the onboard model of §III-D.

y_m(x) = b_m + Σ_{j in net m} w_j exp(-||x - μ_j||² / (2 σ_j²)), one network per output (CL: 500
neurons, CD: 940, paper §VI-B). Choices:
- Inputs are cube coordinates x ∈ [-1, 1]^dim (`Domain.normalise`): the caller normalises, because the
  optimiser's CMA-ES already works in the cube and so evaluates without a round trip.
- Targets are standardised per output, ((y - mean) / scale), with mean and scale fixed from the first
  `train` call's data and frozen afterwards (re-fitting them would change what the weights mean): one
  lr = 0.01 then suits CL (~0…1) and CD (~0.02…0.1) alike. The training loss is the sum over outputs
  of the MSE of standardised targets, so the networks still train independently.
- Radii are trained as s = log σ: σ > 0 always, and Adagrad's steps (~lr at first) are relative.
- Initialisation (seeded): centres a Latin hypercube over the cube per network, σ `width` times the
  neuron spacing (2^dim / n)^(1/dim), weights and biases zero (the first prediction is the first data's
  mean). On lifting-line data (165 samples, 40 iterations) width 1 gave validation NRMSE 2.7% (CL),
  2.4% (CD) of the output range, near the paper's Table II; 3× wider helps CL (1.8%) but hurts CD (4.9%).
- `trend` (not the paper's, which is the networks alone): each `train` call first fits a global
  polynomial by ridge least squares (`trend_features`: quartic in the first input; quadratic in the
  others, with their products with the first and its square), and the networks learn what it leaves.
  The first output's (CL's) trend is a polynomial in x = (alpha, u); every other output's (CD's) in
  (CL, u), its first input replaced by the CL trend at x (`lift_features`): at a given lift the drag
  depends on the shape, and the drag polar is nearer a polynomial in CL than in alpha. On 1491
  plant points the best polynomial in (alpha, u) misses CD by 0.00096 RMS where CL is 0.5…0.8, as
  much as the balance's scatter at 8 s; in (CL, u) by 0.00034. The networks alone are 4–8%
  optimistic in CD at the optimum they predict, more than the whole morphing benefit, so CMA-ES finds
  the holes between ~170 samples in six dimensions (tools/bench_loop.py). CD's polynomial
  (`drag_features`) also has CL⁵…CL⁷ (the polar's bend towards stall) and CL u_i u_j (the best camber
  changes with the lift: a section polar's cl δ² term): 53 coefficients from ~140 noisy samples, so it
  is fitted by `evidence_ridge`, one ridge per group of terms, each set by the data. On bench_loop's
  samples of 12 seeds (trend alone, the 75 % training fold) this took offline prediction at CLt 0.50
  from 2.4 % to 0.5 % above the true optimum's CD (medians). The networks then start 4 neuron
  spacings wide (offline.WIDTH): narrower ones learn the balance's scatter as bumps, which CMA-ES
  finds (at CLt 0.50, 6 of 12 seeds within 1 % at width 2, 10 of 12 at width 4).
- Both networks are stored stacked (neurons of output m contiguous, `owner` maps neuron → output),
  so prediction and training take one fused pass: one matrix product for all squared distances,
  one exp, one product with the block weight matrix (n_neurons, n_out). A prediction does all three
  per point in C, without the (n, n_neurons) intermediate, its points split between the cores
  (kernels.gauss_sum), and evaluates the trend from its coefficients regrouped by the powers of the
  first input (polynomial_factors, kernels.polynomial) instead of building its features.
- Adagrad's accumulator G is kept across `train` calls, so the effective lr diminishes over the
  experiment as in the paper. Each call shuffles with a Generator seeded by (seed, call index): the
  whole state is arrays plus two integers, which `to_arrays` / `from_arrays` round-trip exactly.
float64 throughout: float32 breaks the optimiser's 1e-6 stop rule (DESIGN §6).
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cache
from itertools import pairwise
from math import isqrt

import numpy as np

from . import kernels

GROUPS = ("centres", "log_sigma", "weights", "bias")  # the parameter groups, in the flat vector's order
RIDGE = 1e-6  # the lift trend's ridge, per sample, on features of order 1 in the cube
EVIDENCE_ITERATIONS = 100  # at most, of evidence_ridge's fixed point
LAMBDA_MIN, LAMBDA_MAX = 1e-12, 1e12  # evidence_ridge's prior precisions are kept within these
BETA_MAX = 1e12  # evidence_ridge's noise precision, times the targets' variance, at most
SETTLED = 1e-6  # evidence_ridge stops when no coefficient moves by more than this times the largest


def trend_features(x: np.ndarray) -> np.ndarray:
    """(n, 5 + 3 (dim − 1) + (dim − 1) dim / 2) polynomial features of cube points x (n, dim): 1, a .. a⁴ of
    the first input a (alpha), and of the others u: u_i, a u_i, a² u_i and u_i u_j (i <= j)."""
    a, u = x[:, :1], x[:, 1:]
    i, j = _pairs(u.shape[1])
    return np.hstack([a ** _POWERS, u, a * u, a * a * u, u[:, i] * u[:, j]])


_POWERS = np.arange(5)


def lift_features(F: np.ndarray, lift: np.ndarray) -> np.ndarray:
    """trend_features of the same points with their first input replaced by `lift` (n,), from their
    trend_features F: only the columns of the first input's powers and products change."""
    q = _shape_inputs(F)
    G = F.copy()
    lift = lift[:, None]
    u = F[:, 5:5 + q]
    G[:, :5] = lift ** _POWERS
    G[:, 5 + q:5 + 2 * q] = lift * u
    G[:, 5 + 2 * q:5 + 3 * q] = lift * lift * u
    return G


def drag_features(F: np.ndarray, lift: np.ndarray) -> np.ndarray:
    """(n, 5 + 3 q + q (q + 1) + 3) features of CD's trend, from trend_features F of the points and their
    `lift` (n,): lift_features, then lift⁵ … lift⁷ and lift u_i u_j."""
    G = lift_features(F, lift)
    lift = lift[:, None]
    return np.hstack([G, lift ** _HIGH_POWERS, lift * G[:, 5 + 3 * _shape_inputs(F):]])


def _shape_inputs(F: np.ndarray) -> int:
    """q, the inputs but the first, of trend_features F: it has 5 + 3 q + q (q + 1) / 2 columns."""
    return (isqrt(9 + 8 * F.shape[1]) - 7) // 2


_HIGH_POWERS = np.arange(5, 8)


def polynomial_factors(c: np.ndarray, q: int) -> tuple[np.ndarray, np.ndarray]:
    """(P, M) for kernels.polynomial from coefficients c (p, m) on trend_features (p = 5 + 3 q + q (q + 1) / 2)
    or drag_features (p = 5 + 3 q + q (q + 1) + 3) of q shape inputs, so that it gives F @ c without building
    F: P (K, m) weighs a⁰ … a^(K-1); M (q + q², 3, m) weighs [u, u_i u_j for all i, j] times a⁰, a¹, a²,
    each pair i <= j at row q + i q + j."""
    i, j = _pairs(q)
    pairs, high = len(i), c.shape[0] > 5 + 3 * q + len(i)
    P = np.vstack([c[:5], c[5 + 3 * q + pairs:5 + 3 * q + pairs + len(_HIGH_POWERS)]]) if high else c[:5]
    M = np.zeros((q + q * q, 3, c.shape[1]))
    M[:q] = c[5:5 + 3 * q].reshape(3, q, c.shape[1]).transpose(1, 0, 2)  # u, a u, a² u
    M[q + i * q + j, 0] = c[5 + 3 * q:5 + 3 * q + pairs]  # u_i u_j
    if high:
        M[q + i * q + j, 1] = c[len(c) - pairs:]  # a u_i u_j
    return np.ascontiguousarray(P), M


@cache
def drag_groups(q: int) -> np.ndarray:
    """The group of each drag_features column, for evidence_ridge: -1 (the constant, not shrunk), then
    lift¹…⁴, u, lift u, lift² u, u_i u_j, lift⁵…⁷, lift u_i u_j."""
    sizes = (1, 4, q, q, q, q * (q + 1) // 2, len(_HIGH_POWERS), q * (q + 1) // 2)
    return np.repeat(np.arange(-1, len(sizes) - 1), sizes)


def evidence_ridge(F: np.ndarray, y: np.ndarray, groups: np.ndarray) -> np.ndarray:
    """Least squares y ≈ F b with a zero-mean Gaussian prior on b, one precision per group of columns
    (`groups[k]`; -1: the one column of ones, with no prior), the precisions and the noise chosen to maximise the evidence (MacKay's
    fixed point; Bishop, Pattern Recognition and Machine Learning, §3.5.2). Columns are standardised
    first, so a precision weighs terms of one group alike. F (n, p), y (n,) or (n, k): b (p,) or (p, k)."""
    if y.ndim == 2:
        return np.column_stack([evidence_ridge(F, y[:, k], groups) for k in range(y.shape[1])])
    free = groups < 0
    one = np.flatnonzero(free)[0]
    if np.ptp(y) <= 1e-12 * np.max(np.abs(y)):  # constant targets (to rounding): the constant alone
        out = np.zeros(F.shape[1])
        out[one] = np.mean(y)
        return out
    mu = np.where(free, 0.0, F.mean(axis=0))
    sd = F.std(axis=0)
    sd = np.where(free | (sd == 0), 1.0, sd)
    Z = (F - mu) / sd
    ZZ, Zy = Z.T @ Z, Z.T @ y
    shrunk = np.flatnonzero(~free)
    g = groups[shrunk]
    lam = np.ones(g.max() + 1)  # prior precisions on standardised coefficients
    var = float(np.var(y))
    beta = 1.0 / var  # noise precision: start at the data's variance
    b = np.zeros(len(ZZ))
    for _ in range(EVIDENCE_ITERATIONS):
        A = beta * ZZ
        A[shrunk, shrunk] += lam[g]
        S = np.linalg.inv(A)
        b, previous = beta * S @ Zy, b
        gamma = np.ones(len(ZZ))
        gamma[shrunk] -= lam[g] * S[shrunk, shrunk]  # how well the data fix each coefficient (its diagonal)
        new = np.bincount(g, gamma[shrunk]) / np.maximum(np.bincount(g, b[shrunk] ** 2), 1e-300)
        lam = np.clip(new, LAMBDA_MIN, LAMBDA_MAX)
        r = y - Z @ b
        # kept below BETA_MAX / var: with more terms than samples the fit can go through every sample, and
        # the noise it then infers would go to 0
        beta = min(max(len(y) - float(gamma.sum()), 1.0) / max(float(r @ r), 1e-300), BETA_MAX / var)
        # settled when the fit no longer moves (the precision of a group the data do not want keeps growing,
        # but its terms are ~0 by then)
        if np.max(np.abs(b - previous)) <= SETTLED * np.max(np.abs(b)):
            break
    out = b / sd  # back on F's columns: Z b = F (b / sd) - mu · (b / sd), the last term into the constant
    out[one] -= mu @ out
    return out


@cache
def _pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(i, j) with i <= j < n: computing them costs as much as the rest of trend_features."""
    return np.triu_indices(n)


class OnboardModel:
    """One Gaussian RBF network per output (eq. 10), evaluated and trained by Adagrad (eq. 11) as one."""

    def __init__(self, sizes: Sequence[int] = (500, 940), dim: int = 6, *, lr: float = 0.01,
                 eps: float = 1e-8, seed: int = 0, trend: bool = False, width: float = 1.0) -> None:
        self.sizes = tuple(int(n) for n in sizes)
        if not self.sizes or min(self.sizes) < 1 or dim < 1 or lr <= 0 or eps <= 0 or not width > 0:
            raise ValueError(f"bad model: sizes {sizes}, dim {dim}, lr {lr}, eps {eps}, width {width}")
        self.dim, self.lr, self.eps, self.seed = dim, float(lr), float(eps), int(seed)
        # (n_drag_features, n_out) coefficients of the polynomial trend, None without one: the lift's on
        # trend_features (its first rows; the others stay 0), every other output's on drag_features
        F = trend_features(np.zeros((1, dim)))
        self._n_lift = F.shape[1]
        self.trend = np.zeros((drag_features(F, F[:, 0]).shape[1], self.n_out)) if trend else None
        # the CL trend that a model of CD alone (`network(1)`) takes its lift from; None: its own first output
        self.lift_trend: np.ndarray | None = None
        self.calls = 0  # train calls so far: fixes the standardisation and seeds each call's shuffling
        self.owner = np.repeat(np.arange(self.n_out), self.sizes)  # neuron j belongs to output owner[j]
        n = self.n_neurons
        self._theta = np.zeros(n * dim + 2 * n + self.n_out)  # [centres, log σ, w, b], see `_split`
        self._G = np.zeros_like(self._theta)  # Adagrad's running sum of squared gradients (eq. 11)
        self.y_mean = np.zeros(self.n_out)
        self.y_scale = np.ones(self.n_out)
        self._cache: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # see `_evaluator`
        self._trend_cache: tuple | None = None  # see `_trend_factors`
        rng = np.random.default_rng(self.seed)
        mu, s, _, _ = self._split(self._theta)
        for start, stop in self._blocks():
            k = stop - start
            strata = rng.permuted(np.tile(np.arange(k), (dim, 1)), axis=1).T  # one stratum per coordinate
            mu[start:stop] = 2.0 * (strata + rng.random((k, dim))) / k - 1.0
            s[start:stop] = np.log(width * 2.0 / k ** (1.0 / dim))  # spacing of k points in the volume 2^dim

    @property
    def n_out(self) -> int:
        return len(self.sizes)

    @property
    def n_neurons(self) -> int:
        return sum(self.sizes)

    def parameters(self) -> dict[str, np.ndarray]:
        """The parameter groups of eq. 10 as read-only views: centres (N, dim), log_sigma, weights (N,), bias."""
        views = {name: a.view() for name, a in zip(GROUPS, self._split(self._theta))}
        for a in views.values():
            a.flags.writeable = False  # changes go through train / from_arrays, which refresh `_evaluator`
        return views

    def predict(self, x: np.ndarray) -> np.ndarray:
        """(…, n_out) outputs (eq. 10) at cube points x (…, dim), both networks in one fused pass."""
        x = np.asarray(x, float)
        if x.ndim == 0 or x.shape[-1] != self.dim:
            raise ValueError(f"x must have shape (..., {self.dim}), got {x.shape}")
        coef, wt, b_out = self._evaluator()
        flat = x.reshape(-1, self.dim)
        y = kernels.gauss_sum(self._augment(flat), coef, wt) + b_out
        if self.trend is not None:
            y += self._trend(flat)
        return y.reshape(x.shape[:-1] + (self.n_out,))

    def _trend(self, x: np.ndarray) -> np.ndarray:
        """(n, n_out) trend at x (n, dim): the first output's on x, the others' on (its value, u)."""
        by_lift, by_x = self._trend_factors()
        u, on_x = x[:, 1:], self._on_x
        y = np.empty((len(x), self.n_out))
        first = kernels.polynomial(x[:, 0], u, *by_x)  # the outputs on x, then the others' lift input
        y[:, :on_x] = first[:, :on_x]
        if by_lift is not None:
            y[:, on_x:] = kernels.polynomial(first[:, -1], u, *by_lift)
        return y

    def _trend_factors(self) -> tuple[tuple[np.ndarray, np.ndarray] | None, tuple[np.ndarray, np.ndarray]]:
        """`polynomial_factors` of the outputs on the lift (None if none) and of those on x (the lift's,
        then the lift input of the others): parameters only, so cached until train / from_arrays."""
        if self._trend_cache is None:
            q, on_x = self.dim - 1, self._on_x
            c = self.trend[:self._n_lift, :on_x]
            if self.n_out > on_x:
                c = np.column_stack([c, self._lift_coef()])
            by_lift = polynomial_factors(self.trend[:, on_x:], q) if self.n_out > on_x else None
            self._trend_cache = (by_lift, polynomial_factors(c, q))
        return self._trend_cache

    @property
    def _on_x(self) -> int:
        """How many leading outputs have their trend on x: the lift (1), unless a given `lift_trend` stands for it."""
        return 1 if self.lift_trend is None else 0

    def _lift_coef(self) -> np.ndarray:
        """Coefficients on trend_features of the lift input of the outputs after the first: the CL trend over
        twice CL's scale (so that its powers stay of order 1 and the ridge weighs on them as on the others)."""
        return self.trend[:self._n_lift, 0] / (2.0 * self.y_scale[0]) if self.lift_trend is None else self.lift_trend

    def rmse(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(n_out,) root mean square error of the predictions at x against targets y (n, n_out)."""
        x, y = self._check_data(x, y)
        return np.sqrt(np.mean((self.predict(x) - y) ** 2, axis=0))

    def train(self, x: np.ndarray, y: np.ndarray, *, epochs: int = 25, batch_size: int = 32) -> None:
        """Adagrad (eq. 11) on the MSE over mini-batches of x (n, dim), y (n, n_out): one experiment iteration.

        Each epoch is one shuffled pass; the last mini-batch holds the remainder (paper §VI-B).
        """
        x, y = self._check_data(x, y)
        if epochs < 1 or batch_size < 1:
            raise ValueError(f"epochs {epochs} and batch_size {batch_size} must be >= 1")
        if self.calls == 0:
            self.y_mean = y.mean(axis=0) if self.trend is None else np.zeros(self.n_out)  # the trend has a constant
            std = y.std(axis=0)
            self.y_scale = np.where(std > 0, std, 1.0)  # one sample (or constant targets): unit scale
        if self.trend is not None:
            F = trend_features(x)
            on_x = self._on_x
            if on_x:
                # ridge: well-posed while there are fewer samples than features, and barely felt after
                ridge = RIDGE * len(F) * np.eye(F.shape[1])
                self.trend[:self._n_lift, :on_x] = np.linalg.solve(F.T @ F + ridge, F.T @ y[:, :on_x])
            if self.n_out > on_x:
                G = drag_features(F, F @ self._lift_coef())
                self.trend[:, on_x:] = evidence_ridge(G, y[:, on_x:], drag_groups(self.dim - 1))
            self._trend_cache = None  # `_targets` below evaluates the new trend
        t = self._targets(x, y)
        rng = np.random.default_rng((self.seed, self.calls))
        for _ in range(epochs):
            order = rng.permutation(len(x))
            for start in range(0, len(x), batch_size):
                batch = order[start:start + batch_size]
                _, g = self._loss_grad(x[batch], t[batch])
                self._G += g * g
                self._theta -= self.lr * g / np.sqrt(self._G + self.eps)
        self.calls += 1
        self._cache = None

    def loss_and_gradient(self, x: np.ndarray, y: np.ndarray) -> tuple[float, dict[str, np.ndarray]]:
        """The training loss at x, y (sum over outputs of the standardised MSE) and its gradient per group."""
        x, y = self._check_data(x, y)
        loss, g = self._loss_grad(x, self._targets(x, y))
        return loss, {name: a.copy() for name, a in zip(GROUPS, self._split(g))}

    def network(self, m: int) -> OnboardModel:
        """Output m's network alone, as a one-output model (a copy, training state included)."""
        start, stop = self._blocks()[m]
        d = self.to_arrays()
        for name in GROUPS[:3]:
            d[name], d["G_" + name] = d[name][start:stop], d["G_" + name][start:stop]
        for name in ("bias", "G_bias", "y_mean", "y_scale"):
            d[name] = d[name][m:m + 1]
        if "trend" in d:
            if m > 0 and "lift_trend" not in d:
                d["lift_trend"] = self._lift_coef().copy()
            d["trend"] = d["trend"][:, m:m + 1]
        d["sizes"] = d["sizes"][m:m + 1]
        return self.from_arrays(d)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The whole state as named arrays (copies), for publishing; `from_arrays` rebuilds it exactly."""
        d = {name: a.copy() for name, a in zip(GROUPS, self._split(self._theta))}
        d |= {"G_" + name: a.copy() for name, a in zip(GROUPS, self._split(self._G))}
        d |= {} if self.trend is None else {"trend": self.trend.copy()}
        d |= {} if self.lift_trend is None else {"lift_trend": self.lift_trend.copy()}
        return d | {"sizes": np.array(self.sizes), "y_mean": self.y_mean.copy(), "y_scale": self.y_scale.copy(),
                    "lr_eps": np.array([self.lr, self.eps]), "seed_calls": np.array([self.seed, self.calls])}

    @classmethod
    def from_arrays(cls, d: dict[str, np.ndarray]) -> OnboardModel:
        """The model `to_arrays` described: same predictions, same continued training."""
        (lr, eps), (seed, calls) = d["lr_eps"], d["seed_calls"]
        model = cls(d["sizes"].tolist(), np.shape(d["centres"])[1], lr=lr, eps=eps, seed=seed, trend="trend" in d)
        state = dict(zip(GROUPS, model._split(model._theta)))
        state |= {"G_" + name: a for name, a in zip(GROUPS, model._split(model._G))}
        state |= {"y_mean": model.y_mean, "y_scale": model.y_scale}
        state |= {} if model.trend is None else {"trend": model.trend}
        for key, dst in state.items():
            if np.shape(d[key]) != dst.shape:
                raise ValueError(f"{key} has shape {np.shape(d[key])}, expected {dst.shape}")
            dst[...] = d[key]
        if "lift_trend" in d:
            if model.trend is None or np.shape(d["lift_trend"]) != (model._n_lift,):
                raise ValueError(f"lift_trend has shape {np.shape(d['lift_trend'])}, expected a trend's "
                                 f"{None if model.trend is None else (model._n_lift,)}")
            model.lift_trend = np.array(d["lift_trend"], float)
        model.calls = int(calls)
        return model

    def _targets(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """What the networks learn: y less the trend (if any), standardised."""
        r = y if self.trend is None else y - self._trend(x)
        return (r - self.y_mean) / self.y_scale

    def _blocks(self) -> list[tuple[int, int]]:
        ends = np.cumsum((0,) + self.sizes).tolist()
        return list(pairwise(ends))

    def _split(self, flat: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Views (centres (N, dim), log σ (N,), w (N,), b (n_out,)) into a flat parameter-shaped vector."""
        n, nd = self.n_neurons, self.n_neurons * self.dim
        return flat[:nd].reshape(n, self.dim), flat[nd:nd + n], flat[nd + n:nd + 2 * n], flat[nd + 2 * n:]

    def _block_weights(self) -> np.ndarray:
        """(N, n_out): w_j in column owner[j], zero elsewhere, so one product sums each network apart."""
        wb = np.zeros((self.n_neurons, self.n_out))
        wb[np.arange(self.n_neurons), self.owner] = self._split(self._theta)[2]
        return wb

    def _coefficients(self) -> np.ndarray:
        """(dim + 2, N) [μ/σ², -1/(2σ²), -||μ||²/(2σ²)]ᵀ: `_exponent`'s right-hand factor."""
        mu, s, _, _ = self._split(self._theta)
        half_inv = 0.5 * np.exp(-2.0 * s)  # 1 / (2σ²)
        return np.vstack((mu.T * (2.0 * half_inv), -half_inv, -half_inv * np.einsum("ij,ij->i", mu, mu)))

    def _evaluator(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`predict`'s coefficients, output weights (n_out, N) and offsets with the standardisation folded in.

        They depend on the parameters only, so they are cached until train / from_arrays change those.
        """
        if self._cache is None:
            bias = self._split(self._theta)[3]
            # C-contiguous, as gauss_sum takes them: a copy per prediction otherwise
            self._cache = (np.ascontiguousarray(self._coefficients()),
                           np.ascontiguousarray((self._block_weights() * self.y_scale).T),
                           bias * self.y_scale + self.y_mean)
        return self._cache

    @staticmethod
    def _augment(x: np.ndarray) -> np.ndarray:
        """(n, dim + 2) [x, ||x||², 1]: times `_coefficients()`, the exponents of eq. 10 (`_exponent`)."""
        return np.column_stack((x, np.einsum("ij,ij->i", x, x), np.ones(len(x))))

    @classmethod
    def _exponent(cls, x: np.ndarray, coef: np.ndarray) -> np.ndarray:
        """(n, N) -||x_i - μ_j||² / (2 σ_j²) of eq. 10 by one matrix product.

        ||x||² + ||μ||² - 2 x·μ with the 1/(2σ²) folded in: [x, ||x||², 1] @ `_coefficients()`.
        """
        return cls._augment(x) @ coef

    def _loss_grad(self, x: np.ndarray, t: np.ndarray) -> tuple[float, np.ndarray]:
        """Loss Σ_m mean_i (ŷ_im - t_im)² on standardised targets t, and its flat gradient (analytic)."""
        mu, s, _, b = self._split(self._theta)
        e = self._exponent(x, self._coefficients())
        phi = kernels.exp(e)
        wb = self._block_weights()
        r = phi @ wb + b - t  # (B, n_out) residuals
        dy = (2.0 / len(x)) * r  # dL/dŷ
        c = phi * (dy @ wb.T)  # dL/de_ij: through w_j φ_ij into output owner[j]
        g_mu = np.exp(-2.0 * s)[:, None] * (c.T @ x - mu * c.sum(axis=0)[:, None])  # de/dμ = (x - μ)/σ²
        g_s = -2.0 * np.einsum("ij,ij->j", c, e)  # de/ds = ||x - μ||²/σ² = -2e
        g_w = (dy.T @ phi)[self.owner, np.arange(self.n_neurons)]
        return float(np.sum(np.mean(r * r, axis=0))), np.concatenate((g_mu.ravel(), g_s, g_w, dy.sum(axis=0)))

    def _check_data(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x, y = np.asarray(x, float), np.asarray(y, float)
        if x.ndim != 2 or x.shape[1] != self.dim:
            raise ValueError(f"x must have shape (n, {self.dim}), got {x.shape}")
        if y.ndim != 2 or y.shape[1] != self.n_out:
            raise ValueError(f"y must have shape (n, {self.n_out}), got {y.shape}")
        if len(x) != len(y):
            raise ValueError(f"x has {len(x)} samples but y has {len(y)}")
        if len(x) == 0:
            raise ValueError("no samples")
        for name, a in (("x", x), ("y", y)):
            bad = np.flatnonzero(~np.isfinite(a).all(axis=1))
            if bad.size:
                raise ValueError(f"{name} has NaN/inf in sample(s) {bad[:10].tolist()}")
        return x, y
