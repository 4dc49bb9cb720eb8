"""Online identification of the incremental model (paper §IV-B, eq. 13), output feedback only.

Per station i, with y the measured TE displacements (mm) and u the servo commands (deg), sampled at the
controller's rate:

    Δy_i[t] = Σ_{k=1..na} f_{i,k} Δy_i[t-k] + Σ_{j∈N(i)} Σ_{k=0..nb-1} g_{i,j,k} Δu_j[t-1-d-k]

This is eq. 13 written for the outputs: the tracking error increment is Δe = Δy - Δy_ref, and Δy_ref is
known, so identifying on Δy gives the same F_t, G_t without the reference jumps, which the inputs do not
cause and which would bias the fit. d is the known transport delay in samples (15 ms USB delay plus the
vision latency: one 60 Hz sample on the rig), so that G_0 = g_{·,·,0} is the first input matrix with an
effect, the one the inversion uses.

Structure, for identifiability with the little excitation a closed loop gives:
- F is diagonal (a station's own output history): the wing is quasi-static behind the servos, the output
  history only absorbs the servo lag and slow loads;
- G is banded, N(i) = {j : |i - j| <= band}: a station moves with its own servo, its module partner (the
  common skin panel) and the next module's inner station (the elastomer segment), as C = I - L of the
  servo twin. band = 1 gives 3·nb input parameters per station instead of 12·nb.
Each station is then an independent recursive least squares (RLS) with exponential forgetting, guarded:
- no update without excitation (input regressor norm below `min_excitation`) or with an outlier residual,
  so forgetting never inflates the covariance while the loop sits still;
- the covariance trace is capped (`trace_max`), so a long excited stretch cannot make it huge either;
- an update is rejected, keeping the last good row, unless the own static gain Σ_k g_{i,i,k} stays
  within `gain_range` of the prior (a servo does not halve or double in a run; a play the inversion does
  not cancel would otherwise be learnt as a collapsing gain), the own FIR g_{i,i,0} dominates its later
  taps (Rouché: no zero outside the unit circle, so inverting it is stable), the row of the static gain
  Σ_k G_k stays diagonally dominant (Gershgorin: the matrix the inversion solves is never singular) and
  Σ|f| <= f_max (a stable output history).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike


class IncrementalModel:
    """The incremental model of eq. 13, identified on line; `observe` each sample, then `commit` the input."""

    def __init__(self, n: int, g0: ArrayLike, *, na: int = 1, nb: int = 3, delay: int = 1, band: int = 1,
                 forgetting: float = 0.98, p0_g: float = 0.05, p0_f: float = 0.01, min_excitation: float = 1.0,
                 max_residual: float = 3.0, trace_max: float = 1.0, gain_range: tuple[float, float] = (0.5, 2.0),
                 f_max: float = 0.9) -> None:
        if not (n > 0 and na >= 0 and nb >= 1 and delay >= 0 and band >= 0 and 0 < forgetting <= 1):
            raise ValueError("need n > 0, na >= 0, nb >= 1, delay >= 0, band >= 0, 0 < forgetting <= 1")
        self.n, self.na, self.nb, self.delay = n, na, nb, delay
        self.forgetting, self.min_excitation, self.max_residual = forgetting, min_excitation, max_residual
        self.trace_max, self.f_max = trace_max, f_max
        self.g0 = np.broadcast_to(np.asarray(g0, float), (n,)).copy()
        if not np.all(self.g0 > 0):
            raise ValueError("the prior own gains g0 (mm/deg) must be > 0: a servo moves its own station down")
        self.gain_lo, self.gain_hi = gain_range[0] * self.g0, gain_range[1] * self.g0
        # per row: the stations whose inputs enter it, and where its own lag-0 gain sits in the parameters
        self.cols = [np.arange(max(0, i - band), min(n, i + band + 1)) for i in range(n)]
        self.params: list[np.ndarray] = []
        self.P: list[np.ndarray] = []
        for i, cols in enumerate(self.cols):
            g = np.zeros((nb, len(cols)))  # [lag, station]
            g[0, cols == i] = self.g0[i]  # prior: the own servo through a pure delay
            self.params.append(np.concatenate([np.zeros(na), g.ravel()]))
            self.P.append(np.diag(np.r_[np.full(na, p0_f), np.full(g.size, p0_g)]))
        self.updates = self.rejected = 0
        self._y_prev = np.full(n, np.nan)  # NaN: no valid previous sample, so no increment
        self._fresh = np.zeros(n, int)  # consecutive valid samples per station
        self.dy_hist = np.zeros((na, n))  # [0] = Δy[t]
        self.du_hist = np.zeros((delay + nb, n))  # [0] = Δu[t-1]
        self._build()

    def _build(self) -> None:
        """Dense F (na, n) and G (nb, n, n) from the row parameters."""
        self.F = np.zeros((self.na, self.n))
        self.G = np.zeros((self.nb, self.n, self.n))
        for i, (cols, th) in enumerate(zip(self.cols, self.params)):
            self.F[:, i] = th[:self.na]
            self.G[:, i, cols] = th[self.na:].reshape(self.nb, len(cols))

    def _regressor(self, i: int) -> np.ndarray:
        """φ_i for Δy_i[t]: own Δy[t-1..t-na], then Δu_j[t-1-d-k] of the band, lag-major like the parameters."""
        lagged = self.du_hist[self.delay:self.delay + self.nb]  # rows: Δu[t-1-d-k], k = 0..nb-1
        return np.concatenate([self.dy_hist[:, i], lagged[:, self.cols[i]].ravel()])

    def _acceptable(self, i: int, th: np.ndarray) -> bool:
        """The blow-up guard of the module docstring: stable F, bounded own gain, minimum-phase own FIR,
        diagonally dominant static row."""
        g = th[self.na:].reshape(self.nb, len(self.cols[i]))
        own = self.cols[i] == i
        static = g.sum(axis=0)
        return bool(np.sum(np.abs(th[:self.na])) <= self.f_max
                    and self.gain_lo[i] <= float(static[own][0]) <= self.gain_hi[i]
                    and float(g[0, own][0]) > np.sum(np.abs(g[1:, own]))
                    and float(static[own][0]) > np.sum(np.abs(static[~own])))

    def observe(self, y: ArrayLike, valid: ArrayLike) -> None:
        """Take the outputs y[t] (mm) with their validity: identify on Δy[t] where it is real, then shift it in.

        A station's row is fitted only once it has na + 2 consecutive valid samples, so that its Δy[t] and
        all of its regressed Δy are true one-sample increments."""
        y = np.asarray(y, float)
        ok = np.asarray(valid, bool) & np.isfinite(y)
        dy = np.where(ok & np.isfinite(self._y_prev), y - self._y_prev, 0.0)
        self._fresh = np.where(ok, self._fresh + 1, 0)
        self._y_prev = np.where(ok, y, np.nan)
        changed = False
        for i in np.flatnonzero(self._fresh >= self.na + 2):
            changed |= self._rls(i, dy[i])
        if changed:
            self._build()
        if self.na:
            self.dy_hist = np.vstack([dy, self.dy_hist[:-1]])

    def _rls(self, i: int, dy: float) -> bool:
        """One guarded RLS step with exponential forgetting on row i; True if the row changed."""
        phi, th, P = self._regressor(i), self.params[i], self.P[i]
        if np.linalg.norm(phi[self.na:]) < self.min_excitation:
            return False  # too little excitation: forgetting would only inflate P
        residual = dy - phi @ th
        if abs(residual) > self.max_residual:
            return False  # a vision glitch or a jump the model cannot explain: not data for it
        Pphi = P @ phi
        k = Pphi / (self.forgetting + phi @ Pphi)
        th_new = th + k * residual
        if not self._acceptable(i, th_new):
            self.rejected += 1
            return False
        P_new = (P - np.outer(k, Pphi)) / self.forgetting
        P_new = 0.5 * (P_new + P_new.T)
        trace = np.trace(P_new)
        if trace > self.trace_max:
            P_new *= self.trace_max / trace
        self.params[i], self.P[i] = th_new, P_new
        self.updates += 1
        return True

    def commit(self, du: ArrayLike) -> None:
        """Shift in the input increment Δu[t] (deg) actually applied at this sample (after any limits)."""
        self.du_hist = np.vstack([np.asarray(du, float), self.du_hist[:-1]])

    def forecast(self, horizon: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The model run h samples ahead from now (default h = d + 1), with Δu[t] still free and the
        inputs after it zero.

        Returns (s, B): ŷ[t+h] = y[t] + s + B Δu[t]; s is the free response (the output change already on
        its way from past inputs and the output history), B the input matrix of Δu[t] over the horizon:
        G_0 at h = d + 1, Σ_k G_k (the static gain) at h = d + nb when F = 0."""
        h = self.delay + 1 if horizon is None else int(horizon)
        if h < self.delay + 1:
            raise ValueError(f"horizon {h} is shorter than the delay + 1 ({self.delay + 1}): Δu[t] acts later")
        free, forced = self.dy_hist.copy(), np.zeros((self.na, self.n, self.n))
        s, B = np.zeros(self.n), np.zeros((self.n, self.n))
        for q in range(1, h + 1):
            # Δu[t+q-1-d-k] is du_hist[d+k-q]; lag -1 is Δu[t] itself (tap k = q-d-1), later inputs are zero
            dy, dB = np.zeros(self.n), np.zeros((self.n, self.n))
            for k in range(self.nb):
                lag = self.delay + k - q
                if lag >= 0:
                    dy += self.G[k] @ self.du_hist[lag]
                elif lag == -1:
                    dB += self.G[k]
            if self.na:
                dy += np.sum(self.F * free, axis=0)
                dB += np.einsum("ki,kij->ij", self.F, forced)
                free, forced = np.vstack([dy, free[:-1]]), np.concatenate([dB[None], forced[:-1]])
            s, B = s + dy, B + dB
        return s, B

    def covariance_trace(self) -> float:
        """The largest row covariance trace: how uncertain the least certain station is."""
        return max(float(np.trace(P)) for P in self.P)
