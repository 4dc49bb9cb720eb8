"""From balance samples to aerodynamic coefficients, and the jig baseline (paper §III-E, §VI-A).

- `RunningMean`: the running averages F̄x, F̄y (and Mz) of Algorithm 1, with an honest standard error.
- `ZeroDrift`: the balance's zero over the run, from wind-off zeros (its drift, subtracted before reduction).
- `coefficients`: Algorithm 1's "transform F̄x, F̄y to CL, CD", the alpha-dependent mapping of §III-E:
  the balance turns with the table, so its frame is rotated back to wind axes by alpha = psi + eps.
- `JigPolar`, `drag_reduction`: the baseline of §VI-A (the jig polar CD(CL) fitted with a 16th-degree
  polynomial) and DESIGN §4's drag reduction 1 − CD/CD_jig(CL) at the same CL.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.polynomial import Chebyshev

from processes.balance.frame import to_wind
from processes.wing.geometry import CHORD_M, SPAN_M

AREA_M2 = SPAN_M * CHORD_M  # the half-wing reference area S (0.54 m²)
RHO_MAX = 0.9  # cap on the batch-mean correlation in RunningMean: beyond it the inflation is mostly noise


def dynamic_pressure(V, rho=1.225):
    """q∞ = ½ρV² (Pa) from the tunnel speed V (m/s) and density rho (kg/m³)."""
    return 0.5 * np.asarray(rho, float) * np.asarray(V, float) ** 2


def coefficients(Fx, Fy, alpha_deg, q_inf, S: float = AREA_M2):
    """(CL, CD) from balance-frame forces Fx, Fy (N) at angle of attack alpha (deg) (§III-E, Alg. 1).

    Lift and drag come from the inverse rotation of processes/balance/frame.py, then divide by q∞·S.
    Everything broadcasts: a whole sweep converts in one call. A wrong alpha by δ leaks drag into lift
    and lift into drag: CL' = CL cos δ + CD sin δ, CD' = CD cos δ − CL sin δ (δ = alpha_true − alpha).
    """
    lift, drag = to_wind(np.asarray(Fx, float), np.asarray(Fy, float), alpha_deg)
    qS = np.asarray(q_inf, float) * S
    return lift / qS, drag / qS


class RunningMean:
    """Running mean of multichannel samples (rows) and its standard error by batch means.

    Balance samples at 1 kHz are strongly autocorrelated (structural mode, tunnel unsteadiness), so the
    i.i.d. s/√n is far too small. The samples are kept as sums over batches of m consecutive samples;
    whenever there are 2·min_batches of them, neighbours merge and m doubles, so memory stays small and
    there are always min_batches…2·min_batches−1 batches (once n >= 2·min_batches). The long-run
    variance is m·var(batch means)·(1+ρ)/(1−ρ), ρ the lag-1 correlation of the batch means clipped to
    0…RHO_MAX: the AR(1) correction for the correlation that outlasts a batch. Correlation much slower
    than the record itself (the balance's 8 s tunnel wander in a 40 s average) cannot be seen from within
    the record by any method: there stderr runs low (by ~1.4× in that case) and only repeats tell.
    """

    def __init__(self, channels: int = 3, min_batches: int = 16) -> None:
        if channels < 1 or min_batches < 2:
            raise ValueError(f"channels = {channels} must be >= 1 and min_batches = {min_batches} >= 2")
        self.channels, self.min_batches = channels, min_batches
        self.n = 0
        self.batch_length = 1
        self._sums = np.empty((0, channels))  # sums over the complete batches, in time order
        self._part = np.zeros(channels)  # the incomplete batch after them
        self._part_n = 0
        self._total = np.zeros(channels)

    def add(self, samples) -> None:
        """Add a block of samples, shape (k, channels) or (channels,), in time order."""
        x = np.asarray(samples, float).reshape(-1, self.channels)
        self.n += len(x)
        self._total += x.sum(axis=0)
        m = self.batch_length
        head = m - self._part_n
        if len(x) < head:
            self._part += x.sum(axis=0)
            self._part_n += len(x)
            return
        # close the incomplete batch, cut the rest into whole batches; the tail starts the next one
        rest = x[head:]
        whole = len(rest) // m * m
        self._sums = np.concatenate([self._sums, (self._part + x[:head].sum(axis=0))[None],
                                     rest[:whole].reshape(-1, m, self.channels).sum(axis=1)])
        self._part, self._part_n = rest[whole:].sum(axis=0), len(rest) - whole
        while len(self._sums) >= 2 * self.min_batches:
            if len(self._sums) % 2:  # an odd last batch joins the incomplete one, its neighbour in time
                self._part += self._sums[-1]
                self._part_n += self.batch_length
                self._sums = self._sums[:-1]
            self._sums = self._sums.reshape(-1, 2, self.channels).sum(axis=1)
            self.batch_length *= 2

    @property
    def mean(self) -> np.ndarray:
        """(channels,) mean of all samples so far (NaN before the first)."""
        return self._total / self.n if self.n else np.full(self.channels, np.nan)

    @property
    def stderr(self) -> np.ndarray:
        """(channels,) standard error of `mean` (NaN before two complete batches)."""
        nb = len(self._sums)
        if nb < 2:
            return np.full(self.channels, np.nan)
        d = self._sums / self.batch_length
        d = d - d.mean(axis=0)
        ss = np.sum(d * d, axis=0)
        rho = np.divide(np.sum(d[1:] * d[:-1], axis=0), ss, out=np.zeros_like(ss), where=ss > 0)
        rho = np.clip(rho, 0.0, RHO_MAX)  # negative ρ (vibration) is not allowed to shrink the error
        long_run = self.batch_length * ss / (nb - 1) * (1 + rho) / (1 - rho)
        return np.sqrt(long_run / self.n)


class ZeroDrift:
    """The balance's zero (its offsets, which drift) at any time, from wind-off zeros taken during the run.

    Wind off, the aerodynamic forces are nil, so an averaged reading is the zero itself plus the average's
    scatter. Per channel, `offset(t)` is the least-squares line through the zeros when its slope is
    significant (|slope| > `t_min` standard errors, which needs 3 zeros or more), else their mean: a
    slope that the zeros' scatter could have made, extrapolated to the samples after the last zero, would
    add more error than the drift it corrects. `restart()` begins a new segment, for a balance whose zero
    may have jumped (started afresh): from then on only the zeros after it count, once there is one.
    """

    def __init__(self, channels: int = 3, t_min: float = 2.0) -> None:
        if channels < 1 or not t_min >= 0:
            raise ValueError(f"channels = {channels} must be >= 1 and t_min = {t_min} >= 0")
        self.channels, self.t_min = channels, t_min
        self.t: list[float] = []  # every zero, of every segment
        self.F: list[np.ndarray] = []
        self.starts: list[int] = [0]  # the index of each segment's first zero

    def add(self, t: float, F) -> None:
        """A wind-off zero: time t (s, any clock the samples share) and the averaged reading (channels,)."""
        F = np.asarray(F, float).reshape(self.channels)
        if not (np.isfinite(t) and np.all(np.isfinite(F))):
            raise ValueError(f"a zero needs a finite time and reading, got t = {t}, F = {F}")
        self.t.append(float(t))
        self.F.append(F)

    def restart(self) -> None:
        """A new segment: the zeros so far no longer count once a zero follows."""
        if self.starts[-1] < len(self.t):
            self.starts.append(len(self.t))

    def _in_use(self) -> tuple[np.ndarray, np.ndarray]:
        """The zeros that count: the last segment's, or the one's before it until it has a zero."""
        k = self.starts[-1] if self.starts[-1] < len(self.t) or len(self.starts) == 1 else self.starts[-2]
        return np.array(self.t[k:]), np.array(self.F[k:])

    def rate(self) -> np.ndarray:
        """(channels,) the drift per second in use: the line's slope where it is significant, else 0."""
        T, F = self._in_use()
        if len(T) < 3:
            return np.zeros(self.channels)
        dt = T - T.mean()
        sxx = float(dt @ dt)
        if sxx == 0:
            return np.zeros(self.channels)
        slope = dt @ (F - F.mean(axis=0)) / sxx
        resid = F - F.mean(axis=0) - np.outer(dt, slope)
        se = np.sqrt(np.sum(resid**2, axis=0) / (len(T) - 2) / sxx)
        return np.where(np.abs(slope) > self.t_min * se, slope, 0.0)

    def offset(self, t: float) -> np.ndarray:
        """(channels,) the zero at time t: zeros before any zero is taken."""
        T, F = self._in_use()
        if not len(T):
            return np.zeros(self.channels)
        return F.mean(axis=0) + self.rate() * (float(t) - T.mean())


@dataclass(frozen=True)
class JigPolar:
    """The jig shape's drag polar CD_jig(CL), the performance baseline (paper §VI-A, Fig. 12).

    A least-squares polynomial in the Chebyshev basis on the fitted CL range (numpy maps that range to
    [-1, 1]), which keeps a 16th-degree fit well conditioned where monomials in CL would not be.
    Evaluation outside the fitted CL range returns NaN rather than extrapolating: the paper's region of
    interest lies well inside the sweep's range, and outside it a nearly interpolating polynomial means
    nothing (Runge); NaN lets a batch of samples carry on with only those undefined.
    """

    series: Chebyshev
    degree: int
    rms: float  # rms residual of the fit at the fitted points

    @classmethod
    def fit(cls, CL, CD, degree: int = 16, cl_window: tuple[float, float] = (-0.2, 1.2)) -> JigPolar:
        """Fit CD(CL) to the jig sweep's points with CL in cl_window.

        degree = min(degree, distinct CL values − 2): with the paper's 18 sweep points this is its 16
        (§VI-A); fewer points lower it so one residual degree of freedom is always left, instead of
        interpolating exactly (or failing). cl_window drops the negative-stall branch: there CD rises
        steeply while CL bunches up (−0.36, −0.34, −0.32 at alpha −16…−12° in the plant), a near-vertical
        stretch that a polynomial in CL follows only by oscillating, through the region of interest too
        (on the simulated plant's −18…10° sweep, CD at CL 0.35…0.9 errs by 4–50% with that branch and by
        0.3–3% without it). (-inf, inf) fits every point, as the paper did."""
        CL, CD = np.asarray(CL, float).ravel(), np.asarray(CD, float).ravel()
        if CL.shape != CD.shape or not (np.all(np.isfinite(CL)) and np.all(np.isfinite(CD))):
            raise ValueError(f"CL {CL.shape} and CD {CD.shape} must be finite and of one length")
        keep = (CL >= cl_window[0]) & (CL <= cl_window[1])
        CL, CD = CL[keep], CD[keep]
        distinct = np.unique(CL).size
        if distinct < 3:
            raise ValueError(f"a jig polar needs at least 3 distinct CL values in {cl_window}, got {distinct}")
        deg = min(int(degree), distinct - 2)
        series = Chebyshev.fit(CL, CD, deg)
        return cls(series, deg, float(np.sqrt(np.mean((series(CL) - CD) ** 2))))

    @property
    def CL_range(self) -> tuple[float, float]:
        lo, hi = self.series.domain
        return float(lo), float(hi)

    def __call__(self, CL):
        """CD_jig at CL (any shape); NaN outside `CL_range`."""
        CL = np.asarray(CL, float)
        lo, hi = self.CL_range
        return np.where((CL >= lo) & (CL <= hi), self.series(CL), np.nan)


def drag_reduction(CL, CD, polar: JigPolar):
    """1 − CD / CD_jig(CL) at the same CL (DESIGN §4): > 0 is a saving; NaN outside the polar's range."""
    return 1.0 - np.asarray(CD, float) / polar(CL)
