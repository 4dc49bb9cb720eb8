"""The balance frame: it turns with the table, so wind-axis lift and drag appear rotated by alpha.

x_B along the chord (aft), y_B normal to it (toward the suction side: lift at alpha = 0). With alpha
the angle from the flow to the chord, Fx = D cos a - L sin a and Fy = L cos a + D sin a. The inverse is
the paper's alpha-dependent mapping (§III-E); a reader uses its estimate alpha = psi + eps_hat.
"""

from __future__ import annotations

import numpy as np


def to_balance(lift, drag, alpha_deg):
    """(Fx, Fy) in the balance frame from wind-axis lift and drag (N) at angle alpha (deg)."""
    a = np.radians(alpha_deg)
    c, s = np.cos(a), np.sin(a)
    return drag * c - lift * s, lift * c + drag * s


def to_wind(fx, fy, alpha_deg):
    """(lift, drag) in wind axes from balance-frame (Fx, Fy) at angle alpha (deg)."""
    a = np.radians(alpha_deg)
    c, s = np.cos(a), np.sin(a)
    return fy * c - fx * s, fx * c + fy * s
