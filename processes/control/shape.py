"""Shape controllers of the 12 TE actuators (paper §IV-B), one small API for the method and its baselines.

Every controller is a `ShapeController`: `reset(theta0)`, then `update(z_ref, z_meas, valid, dt)` once per
control sample returns the servo commands theta_cmd (12,) deg; `mode` names what it is doing and
`diagnostics()` gives a few numbers to log. Whatever the inputs (NaN, inf, huge references), a command
never leaves ±theta_max and a station without a usable measurement or reference holds its command.

- `Adaptive`: the incremental model of eq. 13 identified on line (incremental.py) and its discrete
  nonlinear dynamic inversion, the paper's method;
- `Feedforward`: the static θ→z map identified once without wind, inverted as a lookup: the baseline the
  paper's ≥ 62 % error reduction is measured against;
- `PID`: an independent PID per actuator on its own station's error.
"""

from __future__ import annotations

from typing import Callable, Protocol

import numpy as np
from numpy.typing import ArrayLike

from processes.turntable.pid import PID as ScalarPID
from processes.wing.geometry import N_ACTUATORS

from .incremental import IncrementalModel

THETA_MAX_DEG = 25.0  # paper §V-A: servo angles held to ±25°
Z_CLIP_MM = 15.0  # references are clipped here: past the TE's reach at ±25° (≈ 11 mm), so it changes nothing
Y_SANE_MM = 100.0  # a measured displacement beyond this is no wing's: the station is treated as invalid


class ShapeController(Protocol):
    mode: str

    def reset(self, theta0: ArrayLike) -> None: ...

    def update(self, z_ref: ArrayLike, z_meas: ArrayLike, valid: ArrayLike, dt: float) -> np.ndarray: ...

    def diagnostics(self) -> dict[str, float]: ...


class _Limited:
    """The command state and the limits every controller obeys: hold, rate limit, ±theta_max."""

    def __init__(self, n: int, theta_max: float, rate_max_dps: float) -> None:
        self.n, self.theta_max, self.rate_max = n, float(theta_max), float(rate_max_dps)
        self.theta = np.zeros(n)

    def reset(self, theta0: ArrayLike) -> None:
        theta0 = np.broadcast_to(np.asarray(theta0, float), (self.n,))
        self.theta = np.clip(np.nan_to_num(theta0), -self.theta_max, self.theta_max)

    def _inputs(self, z_ref: ArrayLike, z_meas: ArrayLike, valid: ArrayLike,
                dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(r, y, ok) as float arrays. ok: the station is valid, its numbers finite, its measurement one a
        wing can give, and dt a real sample time. r is clipped to ±Z_CLIP_MM: beyond the wing's reach
        that changes no command, and it keeps every product finite."""
        r = np.clip(np.broadcast_to(np.asarray(z_ref, float), (self.n,)), -Z_CLIP_MM, Z_CLIP_MM)
        y = np.broadcast_to(np.asarray(z_meas, float), (self.n,))
        ok = (np.broadcast_to(np.asarray(valid, bool), (self.n,)) & np.isfinite(z_ref) & (np.abs(y) <= Y_SANE_MM)
              & bool(0.0 < dt < 1.0))
        return r, y, ok

    def _bounds(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """The reachable range of this sample's command increment: rate and position limits together."""
        step = self.rate_max * dt if dt > 0 and np.isfinite(dt) else 0.0
        return np.maximum(-self.theta_max - self.theta, -step), np.minimum(self.theta_max - self.theta, step)

    def _apply(self, theta: np.ndarray, hold: np.ndarray, dt: float) -> np.ndarray:
        """Set the new command: held stations and non-finite values keep the last one, then the limits."""
        lo, hi = self._bounds(dt)
        du = np.where(hold | ~np.isfinite(theta), 0.0, theta - self.theta)
        # the final clip: theta + (limit - theta) can round past the limit
        self.theta = np.clip(self.theta + np.clip(du, lo, hi), -self.theta_max, self.theta_max)
        return self.theta.copy()


class Feedforward(_Limited):
    """theta = map⁻¹(z_ref) per station, the static map measured once wind-off: the paper's baseline.

    The map is the mean of an up and a down sweep (the centre line of the backlash loop); it is measured
    with all servos in unison, so the skin coupling (rows of C sum to 1) does not show in it, as on the rig.
    It never looks at the measurement."""

    mode = "feedforward"

    def __init__(self, theta_grid: ArrayLike, z_table: ArrayLike, *, backlash_deg: float = 0.0,
                 theta_max: float = THETA_MAX_DEG) -> None:
        """z_table (k, n) mm at theta_grid (k,) deg; backlash_deg: the width of the up/down loop, if known."""
        self.grid = np.asarray(theta_grid, float)
        z = np.asarray(z_table, float)
        super().__init__(z.shape[1], theta_max, np.inf)
        # np.interp needs increasing abscissae: a noisy measured map is made monotone
        self.table = np.maximum.accumulate(z, axis=0)
        self.backlash = float(backlash_deg)

    @classmethod
    def identify(cls, measure: Callable[[np.ndarray], np.ndarray], grid: ArrayLike | None = None,
                 n: int = N_ACTUATORS, theta_max: float = THETA_MAX_DEG) -> "Feedforward":
        """Sweep all servos slowly up then down over `grid` (deg); measure(theta) -> settled z (n,) mm."""
        grid = np.linspace(-theta_max, theta_max, 26) if grid is None else np.asarray(grid, float)
        up = np.array([measure(np.full(n, t)) for t in grid])
        down = np.array([measure(np.full(n, t)) for t in grid[::-1]])[::-1]
        return cls(grid, 0.5 * (up + down), backlash_deg=loop_width(grid, up, down), theta_max=theta_max)

    def save(self, path: str) -> None:
        """The map as an .npz: theta_grid (k,) deg, z_table (k, n) mm, backlash_deg ()."""
        np.savez(path, theta_grid=self.grid, z_table=self.table, backlash_deg=self.backlash)

    @classmethod
    def load(cls, path: str, theta_max: float = THETA_MAX_DEG) -> "Feedforward":
        """A map saved by `save` (backlash_deg optional); a clear error names what is missing or wrong."""
        with np.load(path) as m:
            missing = {"theta_grid", "z_table"} - set(m.files)
            if missing:
                raise ValueError(f"{path}: the map needs {sorted(missing)}")
            grid, table = np.asarray(m["theta_grid"], float), np.asarray(m["z_table"], float)
            backlash = float(m["backlash_deg"]) if "backlash_deg" in m.files else 0.0
        if grid.ndim != 1 or table.shape != (len(grid), N_ACTUATORS) or not np.all(np.diff(grid) > 0):
            raise ValueError(f"{path}: theta_grid must increase, shape (k,), and z_table be (k, {N_ACTUATORS}); "
                             f"got {grid.shape} and {table.shape}")
        if not (np.all(np.isfinite(table)) and 0.0 <= backlash <= 5.0):
            raise ValueError(f"{path}: z_table must be finite and backlash_deg in 0..5 (got {backlash})")
        return cls(grid, table, backlash_deg=backlash, theta_max=theta_max)

    def slope(self, theta: float = 0.0) -> np.ndarray:
        """dz/dθ (mm/deg) of the map at theta, per station: a prior for the adaptive controller's gains."""
        i = int(np.clip(np.searchsorted(self.grid, theta), 1, len(self.grid) - 1))
        return (self.table[i] - self.table[i - 1]) / (self.grid[i] - self.grid[i - 1])

    def update(self, z_ref: ArrayLike, z_meas: ArrayLike, valid: ArrayLike, dt: float) -> np.ndarray:
        r, _, ok = self._inputs(z_ref, 0.0, True, dt)  # it never looks at the measurement
        theta = np.array([np.interp(r[i], self.table[:, i], self.grid) if ok[i] else np.nan
                          for i in range(self.n)])
        return self._apply(theta, ~ok, dt)

    def diagnostics(self) -> dict[str, float]:
        return {"theta_max_abs": float(np.max(np.abs(self.theta)))}


def loop_width(grid: np.ndarray, up: np.ndarray, down: np.ndarray) -> float:
    """The play (deg) from an up and a down sweep: the command gap between them at the same z, the median
    over the stations and the inner half of the range (a play b makes z_up(θ) = z_down(θ - b))."""
    inner = slice(len(grid) // 4, len(grid) - len(grid) // 4)
    gaps = [np.interp(down[inner, i], np.maximum.accumulate(up[:, i]), grid) - grid[inner]
            for i in range(up.shape[1])]
    return float(max(0.0, np.median(gaps)))


class PID(_Limited):
    """An independent PID per actuator on e_i = z_ref_i - z_i (deg of command per mm), with the turntable's
    PID: derivative on the measurement, conditional-integration anti-windup at ±theta_max."""

    mode = "pid"

    def __init__(self, n: int = N_ACTUATORS, *, kp: float = 1.0, ki: float = 25.0, kd: float = 0.0,
                 tf: float = 0.02, theta_max: float = THETA_MAX_DEG, rate_max_dps: float = np.inf) -> None:
        super().__init__(n, theta_max, rate_max_dps)
        self.loops = [ScalarPID(kp, ki, kd, tf=tf, u_min=-theta_max, u_max=theta_max) for _ in range(n)]
        self._running = np.zeros(n, bool)

    def reset(self, theta0: ArrayLike) -> None:
        super().reset(theta0)
        self._running[:] = False

    def update(self, z_ref: ArrayLike, z_meas: ArrayLike, valid: ArrayLike, dt: float) -> np.ndarray:
        r, y, ok = self._inputs(z_ref, z_meas, valid, dt)
        theta = self.theta.copy()
        for i in np.flatnonzero(ok):
            if not self._running[i]:  # first sample, or back from a hold: bumpless from the held command
                self.loops[i].start(r[i], y[i], self.theta[i])
            theta[i] = self.loops[i].update(r[i], y[i], dt)
        self._running = ok.copy()
        out = self._apply(theta, ~ok, dt)
        for i in np.flatnonzero(ok & (out != theta)):  # the rate limit cut it: the integrator follows
            self.loops[i].start(r[i], y[i], out[i])
        return out

    def diagnostics(self) -> dict[str, float]:
        return {"theta_max_abs": float(np.max(np.abs(self.theta)))}


class Adaptive(_Limited):
    """Discrete nonlinear dynamic inversion on the on-line incremental model (paper §IV-B, eq. 13).

    With (s, B) from `IncrementalModel.forecast(h)` the output h samples ahead is ŷ[t+h] = y[t] + s + B Δu[t].
    As eq. 13 splits Δe = Δy - Δy_ref, the law asks for the reference increment at once and for the error
    predicted at the horizon under the previous reference to shrink by lam each sample:
    B Δu = Δr + (1 - lam)(r_prev - y - s). The horizon h = d + nb spans the whole input response, so B is
    the static gain: a step is asked for once, with the gain it finally has (at h = d + 1, B = G_0 is only
    the first tap's share, and the inversion overshoots while the later taps arrive). The law is solved as
    a damped least squares (Tikhonov, μ = (damping · median diag B)²: a small gain estimate cannot ask for
    a huge Δu) within the rate and position limits: a station that would leave them is pinned at the limit
    and the others are solved again for it (so the coupled stations do their share). The integrator of
    this law is the command itself, clipped, and the model is told the increment actually applied:
    nothing winds up.

    Hysteresis (the paper's reason for this method over INDI): the model lives on the output side of the
    linkage's play b, u_out = θ_cmd - side·b/2, and a reversal of more than flip_deg crosses the play at
    once (the backlash inverse), so the linear model sees no dead band. b is the width of the wind-off
    map's up/down loop (`Feedforward.backlash`), identified once like the map; a changed play is then
    left to the on-line model and the error feedback (estimating b on line from the residuals after
    reversals reads the servo's lag through the play as extra play, and was dropped)."""

    def __init__(self, g0: ArrayLike, *, n: int = N_ACTUATORS, lam: float = 0.8, damping: float = 0.1,
                 horizon: int | None = None, backlash_deg: float = 0.0, flip_deg: float = 0.05,
                 rate_max_dps: float = 900.0, theta_max: float = THETA_MAX_DEG, **model: float) -> None:
        """g0: prior own gains dz/dθ (mm/deg), e.g. `Feedforward.slope()`; horizon: h in samples (default
        d + nb); backlash_deg: the play b to invert (e.g. `Feedforward.backlash`; 0: off); flip_deg: a
        smaller reversal stays inside the play (noise must not rattle the linkage across it);
        rate_max_dps: the command's rate limit (the servos slew 300°/s: a command ramped at their own
        rate lags them by their time constant, so the limit sits well above it); `model`: keyword
        arguments of `IncrementalModel`."""
        super().__init__(n, theta_max, rate_max_dps)
        if not (0 < lam < 1 and damping >= 0 and 0 <= backlash_deg <= 5 and flip_deg >= 0):
            raise ValueError(f"need 0 < lam < 1, damping >= 0, 0 <= backlash_deg <= 5, flip_deg >= 0; got lam "
                             f"{lam}, damping {damping}, backlash_deg {backlash_deg}, flip_deg {flip_deg}")
        self.lam, self.damping = lam, damping
        self.model = IncrementalModel(n, g0, **model)
        self.horizon = self.model.delay + self.model.nb if horizon is None else int(horizon)
        self.backlash, self.flip = float(backlash_deg), float(flip_deg)
        self.mode = "adaptive"
        self.err = np.zeros(n)
        self._r_prev, self._had_ref = np.zeros(n), np.zeros(n, bool)
        self.reset(np.zeros(n))

    def reset(self, theta0: ArrayLike) -> None:
        """New command state, the linkage taken as centred in its play; the identified model and play are
        kept (they are the wing's, not the run's)."""
        super().reset(theta0)
        self.model.du_hist[:] = 0.0
        self._had_ref[:] = False
        self.side = np.zeros(self.n)  # the side of the play the linkage is pushed on: -1, 0 (centred), +1

    def update(self, z_ref: ArrayLike, z_meas: ArrayLike, valid: ArrayLike, dt: float) -> np.ndarray:
        r, y, ok = self._inputs(z_ref, z_meas, valid, dt)
        m = self.model
        m.observe(y, ok)
        if not ok.any():
            self.mode = "hold"
            m.commit(np.zeros(self.n))
            return self.theta.copy()
        self.mode = "adaptive"
        shift, B = m.forecast(self.horizon)
        r = np.where(ok, r, 0.0)
        # a station back from a hold (or at the start) takes its reference as the old one: no jump
        r_prev = np.where(ok & self._had_ref, self._r_prev, r)
        self.err = np.where(ok, r - y, 0.0)
        # eq. 13's Δe = Δy - Δy_ref: the reference increment is asked for at once, the error predicted
        # under the old reference decays as lam per sample
        dr = r - r_prev
        target = np.where(ok, dr + (1.0 - self.lam) * (r_prev - y - shift), 0.0)
        du = self._solve(B, target, ok, dt)
        out = self.theta - 0.5 * self.backlash * self.side  # the output side of the play
        side = np.where(ok & (du > self.flip), 1.0, np.where(ok & (du < -self.flip), -1.0, self.side))
        theta = self._apply(out + du + 0.5 * self.backlash * side, ~ok, dt)
        self.side = side
        du_out = theta - 0.5 * self.backlash * side - out
        m.commit(du_out)
        # what the limits cut from the reference increment stays pending, asked for at once next sample,
        # rather than falling to the slower error dynamics
        pending = np.clip(target - B @ du_out, np.minimum(dr, 0.0), np.maximum(dr, 0.0))
        self._r_prev, self._had_ref = np.where(ok, r - pending, self._r_prev), ok.copy()
        return theta

    def _solve(self, B: np.ndarray, target: np.ndarray, ok: np.ndarray, dt: float) -> np.ndarray:
        """argmin ||B Δu - target||² + μ||Δu||² over the ok stations, limits by one active-set pass."""
        lo, hi = self._bounds(dt)
        mu = (self.damping * np.median(np.diag(B))) ** 2
        du = np.zeros(self.n)
        free = ok.copy()
        for _ in range(2):
            rows, cols = np.flatnonzero(ok), np.flatnonzero(free)
            Bf = B[np.ix_(rows, cols)]
            rhs = target[rows] - B[np.ix_(rows, np.flatnonzero(~free))] @ du[~free]
            du[cols] = np.linalg.solve(Bf.T @ Bf + mu * np.eye(len(cols)), Bf.T @ rhs)
            pinned = free & ((du < lo) | (du > hi))
            if not pinned.any():
                break
            du[pinned] = np.clip(du[pinned], lo[pinned], hi[pinned])
            free &= ~pinned
            if not free.any():
                break
        return np.clip(du, lo, hi)

    def diagnostics(self) -> dict[str, float]:
        m = self.model
        return {"updates": m.updates, "rejected": m.rejected, "gain_mean": float(np.mean(np.diag(m.G.sum(axis=0)))),
                "covariance_trace": m.covariance_trace(), "theta_max_abs": float(np.max(np.abs(self.theta)))}
