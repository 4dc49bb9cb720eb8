"""Nonlinear lifting line over a half span with an image at the root (pure numpy).

Prandtl's lifting line in its discrete horseshoe form: N horseshoe vortices on cosine-spaced panels
of the half span [0, b]; the induced angle at control point j is alpha_i = (A @ G)_j with G = Gamma / V.
The root is a wall (the turntable floor): the mirror image of the half wing, at -y, with strength
`leak`·Gamma (1 = a perfect wall, the wing behaves as half of a 2b wing; 0 = a free root end).

The nonlinear section law closes it: G_j = ½ c_j cl_j(alpha_j - alpha_i,j), solved by damped Newton
with the section slope; cl comes from a callback so any section model (a 2π line, a NeuralFoil table)
plugs in.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

RAD = np.pi / 180.0

# cl, dcl/dalpha (per degree) of each station at effective angles alpha_eff (deg)
SectionLaw = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


class LiftingLineError(RuntimeError):
    """The nonlinear lifting line did not converge."""


@dataclass(frozen=True)
class Solution:
    G: np.ndarray  # Gamma / V at the stations (m)
    alpha_i: np.ndarray  # induced angle (deg), positive = downwash
    alpha_eff: np.ndarray  # effective section angle (deg)
    cl: np.ndarray
    iterations: int
    offset: float = 0.0  # the angle (deg) added to alpha_geo by a trim


class LiftingLine:
    """Geometry and influence matrix of one half wing; `solve` runs the nonlinear iteration."""

    def __init__(self, span: float, chord: np.ndarray | Callable[[np.ndarray], np.ndarray], n: int = 40,
                 leak: float = 1.0) -> None:
        if n < 4:
            raise ValueError(f"n = {n} stations: at least 4 are needed")
        if not 0.0 <= leak <= 1.0:
            raise ValueError(f"root leak = {leak} must be in 0..1 (1 = a perfect wall)")
        if span <= 0:
            raise ValueError(f"span = {span} m must be > 0")
        theta = np.linspace(0.0, np.pi, n + 1)
        self.edges = 0.5 * span * (1.0 - np.cos(theta))  # cosine spacing: fine at the tip and at the root
        self.y = 0.5 * span * (1.0 - np.cos(0.5 * (theta[1:] + theta[:-1])))  # control points
        self.dy = np.diff(self.edges)
        self.span, self.n, self.leak = float(span), n, float(leak)
        self.c = np.asarray(chord(self.y) if callable(chord) else np.broadcast_to(chord, (n,)), float)
        if np.any(self.c <= 0):
            raise ValueError("the chord must be > 0 at every station")
        self.area = float(self.c @ self.dy)  # half-wing area S
        ya, yb, yc = self.edges[None, :-1], self.edges[None, 1:], self.y[:, None]
        # alpha_i (rad) = A_rad @ G: trailing legs of each horseshoe, then of its image at -y
        a = (1.0 / (yc - ya) - 1.0 / (yc - yb) + leak * (1.0 / (yc + yb) - 1.0 / (yc + ya))) / (4.0 * np.pi)
        self.A = a / RAD  # deg per metre of G
        self._half_c = 0.5 * self.c

    def solve(self, alpha_geo: np.ndarray, law: SectionLaw, G0: np.ndarray | None = None,
              tol: float = 1e-10, max_iter: int = 50, CL_target: float | None = None) -> Solution:
        """Solve G = ½ c cl(alpha_geo + d - A G) for G; alpha_geo (deg) per station (alpha + twist).

        With CL_target, the common angle offset d is an unknown too and CL = CL_target closes the
        system (trim in the same Newton iteration); otherwise d = 0. Solution.alpha_eff includes d."""
        n = self.n
        G = np.zeros(n) if G0 is None else np.array(G0, float)
        trim = CL_target is not None
        d = 0.0
        scale = float(np.max(self.c))
        w = 2.0 * self.dy / self.area  # CL = w @ G
        J = np.zeros((n + 1, n + 1)) if trim else np.zeros((n, n))
        if trim:
            J[n, :n] = w
        def residual(G: np.ndarray, d: float) -> tuple[np.ndarray, float, np.ndarray, np.ndarray, np.ndarray]:
            ai = self.A @ G
            cl, slope = law(alpha_geo + d - ai)
            return G - self._half_c * cl, (w @ G - CL_target) if trim else 0.0, ai, cl, slope

        r, rc, ai, cl, slope = residual(G, d)
        for it in range(1, max_iter + 1):
            if np.max(np.abs(r)) < tol * scale and abs(rc) < tol:
                return Solution(G, ai, alpha_geo + d - ai, cl, it, d)
            # Newton on the exact Jacobian (the slope turns negative past stall; the Newton step is still a
            # descent direction of |r|², which the backtracking below needs)
            k = self._half_c * slope
            J[:n, :n] = self.A * k[:, None]
            J[np.arange(n), np.arange(n)] += 1.0
            if trim:
                J[:n, n] = -k
                step = np.linalg.solve(J, np.append(r, rc))
                dG, dd = step[:n], float(step[n])
            else:
                dG, dd = np.linalg.solve(J, r), 0.0
            # backtracking: near stall the floored slope makes full steps overshoot and cycle
            norm = np.linalg.norm(np.append(r, rc))
            for t in (1.0, 0.5, 0.25, 0.125, 0.0625):
                trial = residual(G - t * dG, d - t * dd)
                if np.linalg.norm(np.append(trial[0], trial[1])) < norm:
                    break
            else:  # no descent along Newton's direction (a fold past stall): give up rather than wander off
                raise LiftingLineError(f"Newton stalled after {it} iterations (residual {np.max(np.abs(r)):.2e} m)")
            G, d = G - t * dG, d - t * dd
            r, rc, ai, cl, slope = trial
        raise LiftingLineError(f"no convergence in {max_iter} iterations (residual {np.max(np.abs(r)):.2e} m)")

    def coefficients(self, sol: Solution) -> tuple[float, float]:
        """CL and induced-drag CDi of the half wing (on its area S) from a solution."""
        CL = 2.0 * float(sol.G @ self.dy) / self.area
        CDi = 2.0 * float((sol.G * sol.alpha_i * RAD) @ self.dy) / self.area
        return CL, CDi
