"""The optimiser's input space (paper §III, DESIGN §4): x = (alpha, u_1..u_q), a box plus the TE limit.

alpha is the aerodynamic angle of attack (deg), u the virtual shape inputs (mm, eq. 2). The box bounds
each coordinate; the TE limit |z_i| <= z_max at the 12 actuator stations is linear in u (z = u @ B), so
the feasible set is the box cut by 2·12 half-spaces. Networks and CMA-ES work in the normalised cube
[-1, 1]^(q+1) of `normalise`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from processes.wing.shape import z_of_u


@dataclass(frozen=True)
class Domain:
    alpha: tuple[float, float] = (-6.0, 8.0)  # deg: CL 0 … 1.3 of the jig wing, short of stall
    u: tuple[float, float] = (-10.0, 10.0)  # mm per Chebyshev input: |T_k| <= 1, so any |z| <= 10 fits
    q: int = 5  # virtual inputs (paper §III-A)
    z_max: float = 10.0  # mm, the TE limit (paper §V-C)
    B: np.ndarray = field(init=False, repr=False, compare=False)  # (q, 12): z = u @ B
    lo: np.ndarray = field(init=False, repr=False, compare=False)  # (dim,) the box, physical
    hi: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (self.alpha[0] < self.alpha[1] and self.u[0] < self.u[1] and self.q >= 1 and self.z_max > 0):
            raise ValueError(f"bad domain: alpha {self.alpha}, u {self.u}, q {self.q}, z_max {self.z_max}")
        object.__setattr__(self, "B", z_of_u(np.eye(self.q)))
        # built once: the optimiser asks for them every generation
        for name, k in (("lo", 0), ("hi", 1)):
            bound = np.r_[self.alpha[k], np.full(self.q, self.u[k])]
            bound.setflags(write=False)
            object.__setattr__(self, name, bound)

    @property
    def dim(self) -> int:
        return self.q + 1

    def normalise(self, x: np.ndarray) -> np.ndarray:
        """(…, dim) physical → the cube [-1, 1]."""
        return (2.0 * np.asarray(x, float) - (self.hi + self.lo)) / (self.hi - self.lo)

    def physical(self, xn: np.ndarray) -> np.ndarray:
        """(…, dim) the cube [-1, 1] → physical."""
        return 0.5 * (np.asarray(xn, float) * (self.hi - self.lo) + (self.hi + self.lo))

    def z(self, x: np.ndarray) -> np.ndarray:
        """TE displacements (…, 12) mm of physical points x (…, dim)."""
        return np.asarray(x, float)[..., 1:] @ self.B

    def feasible(self, x: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """(…) bool: inside the box and the TE limit."""
        x = np.asarray(x, float)
        box = np.all((x >= self.lo - tol) & (x <= self.hi + tol), axis=-1)
        return box & np.all(np.abs(self.z(x)) <= self.z_max + tol, axis=-1)
