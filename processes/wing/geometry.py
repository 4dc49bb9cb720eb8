"""SmartX-Alpha geometry (paper §II-A, DESIGN §4): half span, modules, actuator stations.

Frame F_B: origin at the wing root leading edge, x aft along the chord, y spanwise root to tip,
z normal to the chord plane pointing to the pressure side, so that a positive trailing-edge
displacement z (TE down, more camber) is a positive z coordinate.
"""

from __future__ import annotations

import numpy as np

SPAN_M = 1.8  # half span (paper §III-A)
MODULES = 6  # TRIC modules, two servos each (paper §II-A)
CHORD_M = 0.3  # not published; DESIGN §5 assumes 0.3 m
N_ACTUATORS = 2 * MODULES


def actuator_y(span: float = SPAN_M, modules: int = MODULES) -> np.ndarray:
    """Spanwise stations (m) of the 2·modules actuators: at 1/4 and 3/4 of each module."""
    width = span / modules
    left = np.arange(modules) * width
    return np.column_stack([left + 0.25 * width, left + 0.75 * width]).ravel()
