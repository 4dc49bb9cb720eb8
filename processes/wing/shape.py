"""The virtual shape (paper eq. 2): z(y) = sum_i u_i T_{i-1}(x), x = 2y/span - 1."""

from __future__ import annotations

import numpy as np
from numpy.polynomial import chebyshev

from .geometry import SPAN_M, actuator_y


def z_of_u(u: np.ndarray, y: np.ndarray | None = None, span: float = SPAN_M) -> np.ndarray:
    """TE displacement (mm) at stations y (default: the 12 actuators) for virtual inputs u (..., q).

    Chebyshev polynomials of the first kind of degree 0..q-1 (DESIGN §4: a constant term is needed for
    uniform camber); u may be a batch (n, q) and gives (n, len(y))."""
    y = actuator_y(span) if y is None else np.asarray(y, float)
    basis = chebyshev.chebvander(2.0 * y / span - 1.0, np.shape(u)[-1] - 1)  # (len(y), q)
    return np.asarray(u, float) @ basis.T


def u_of_z(z: np.ndarray, y: np.ndarray | None = None, span: float = SPAN_M, q: int = 5) -> np.ndarray:
    """Virtual inputs u (..., q) whose shape (eq. 2) fits TE displacements z (..., len(y)) best in least squares.

    The inverse of `z_of_u` on its range (exact for z = z_of_u(u)); otherwise the projection of z onto the
    q Chebyshev shapes. z may be a batch (n, len(y)) and gives (n, q)."""
    if q < 1:
        raise ValueError(f"q must be >= 1, got {q}")
    z = np.asarray(z, float)
    basis = z_of_u(np.eye(q), y, span)  # (q, len(y)): z = u @ basis
    if q > basis.shape[1]:
        raise ValueError(f"q = {q} virtual inputs are not identifiable from {basis.shape[1]} stations")
    if z.shape[-1:] != basis.shape[1:]:
        raise ValueError(f"z has {z.shape[-1:]} stations, expected {basis.shape[1]}")
    return z @ np.linalg.pinv(basis)
