"""Turntable misalignment estimation (paper §III-E, Algorithm 2): eps in alpha = psi + eps (DESIGN §3).

From a jig-shape sweep (table angles psi, averaged balance forces Fx, Fy), eps is adjusted until the
zero-lift alpha of the measured lift curve matches the theoretical one. Two departures from the printed
algorithm, both needed for it to work:

- Sign. With err = alpha0_hat − alpha0_theory, a too large eps shifts every alpha, and so alpha0_hat, up
  by the same amount: err > 0. The printed update eps + 0.5·err then grows the error by 1.5× per step;
  eps − gain·err (gain 0.5) is the contraction that was meant.
- The linear part. Stall bends the lift curve at both ends of a −18…10° sweep, and a strongly cambered
  section (NACA 6510) stalls on its pressure side soon below zero lift, so a whole-sweep line is biased
  by degrees. The line is fitted to the points with CL in `cl_band`, by default −0.1…0.7: from just
  below zero lift (the simulated plant's lift slope already drops below CL ≈ −0.1) to half of CLmax
  (≈ 1.4), before the upper surface separates. With the paper's 2° steps that is 4–5 points.

The fixed point. eps also turns the balance frame: a point's CL moves by −CD·Δeps (rad) as well as
its alpha by Δeps, so d alpha0_hat / d eps = 1 + CD·(π/180)/slope ≈ 1.01 in the band, and each step
shrinks the error by |1 − gain·1.01| ≈ 0.5: ~30 iterations to 1e-8 from a 1° start. At the true eps
the rotation is exact, so it is still the fixed point when alpha0_theory is the curve's zero lift.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.polynomial import polynomial as P

from .reduction import AREA_M2, coefficients

ALPHA0_THEORY_DEG = -6.557  # the paper's zero-lift alpha of the jig wing from XFLR5 (§III-E)


@dataclass(frozen=True)
class Misalignment:
    eps: float  # deg: alpha = psi + eps
    iterations: int
    alpha0: float  # deg, the measured zero-lift alpha at eps
    slope: float  # dCL/dalpha (1/deg) of the linear part
    residual: float  # deg, alpha0 − alpha0_theory at the last iteration
    used: np.ndarray  # bool per sweep point: in the linear fit


def zero_lift_line(alpha_deg, CL) -> tuple[float, float]:
    """(alpha0 deg, dCL/dalpha 1/deg) of the least-squares line CL = slope·(alpha − alpha0) (Alg. 2)."""
    alpha_deg, CL = np.asarray(alpha_deg, float), np.asarray(CL, float)
    if alpha_deg.size < 3:
        raise ValueError(f"the linear part of the lift curve needs >= 3 points, got {alpha_deg.size}")
    c0, c1 = P.polyfit(alpha_deg, CL, 1)
    if not c1 > 0:
        raise ValueError(f"lift slope {c1:.4g} /deg is not positive: these points are no lift curve")
    return float(-c0 / c1), float(c1)


def estimate_misalignment(psi, Fx, Fy, q_inf, S: float = AREA_M2, alpha0_theory: float = ALPHA0_THEORY_DEG,
                          *, cl_band: tuple[float, float] = (-0.1, 0.7), eps0: float = 1.0,
                          gain: float = 0.5, tol: float = 1e-8, max_iter: int = 200) -> Misalignment:
    """Algorithm 2: eps (deg) from a jig sweep at table angles psi (deg) with mean forces Fx, Fy (N).

    q_inf (Pa) may be one value or one per point; alpha0_theory is the wing's zero-lift alpha (the
    paper's XFLR5 value by default; a simulated rig passes its plant's). Raises ValueError when the
    sweep has too few points in cl_band, RuntimeError when |err| < tol is not reached in max_iter
    iterations or the iteration runs off.
    """
    psi, Fx, Fy = (np.asarray(v, float) for v in (psi, Fx, Fy))
    if not psi.ndim == 1 or Fx.shape != psi.shape or Fy.shape != psi.shape:
        raise ValueError(f"psi {psi.shape}, Fx {Fx.shape}, Fy {Fy.shape} must be one-dimensional, of one length")
    lo, hi = cl_band
    eps, used, settled = float(eps0), None, False
    for it in range(1, max_iter + 1):
        alpha = psi + eps
        CL, _ = coefficients(Fx, Fy, alpha, q_inf, S)
        try:
            if not settled:
                # the points' CL depend on eps only through the small rotation coupling; once the band
                # holds the same points twice it is frozen, so a point on its edge cannot flip in and
                # out and make the iteration cycle between two fixed points
                now = (CL >= lo) & (CL <= hi)
                settled = used is not None and np.array_equal(now, used)
                used = now
                if used.sum() < 3:
                    raise ValueError(f"only {used.sum()} sweep points have CL in {cl_band} (CL "
                                     f"{np.round(CL, 3)} at eps {eps:+.3f}); widen cl_band or sweep in finer steps")
            alpha0, slope = zero_lift_line(alpha[used], CL[used])
        except ValueError as exc:
            if it == 1:
                raise  # the sweep itself does not fit
            raise RuntimeError(f"Algorithm 2 diverged at iteration {it}, eps {eps:+.3f} deg: {exc}") from exc
        err = alpha0 - alpha0_theory
        if abs(err) < tol:
            return Misalignment(eps, it, alpha0, slope, err, used.copy())
        eps -= gain * err
    raise RuntimeError(f"Algorithm 2 did not converge in {max_iter} iterations: eps {eps:+.6f} deg, "
                       f"|alpha0_hat − alpha0_theory| = {abs(err):.2e} deg > {tol:g} (gain {gain}); "
                       f"a gain outside 0…2 diverges")
