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
