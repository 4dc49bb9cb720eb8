"""The cost the optimiser minimises (paper §III-B): eq. 3 and the paper's TE-limit penalty, over arrays.

Both are plain vectorised functions of whole populations. Costs of valid points are bounded well below
`PENALTY`, so anything scored from `PENALTY` up (a non-physical prediction, a TE violation) ranks worse
than every valid point while keeping a gradient toward validity.
"""

from __future__ import annotations

import numpy as np

K1 = 1e-4  # keeps eq. 3 finite at CL = CLt (paper §III-B)
K2 = 2e-5  # scales eq. 3 (paper §III-B)
CD_MIN = 1e-3  # below any real wing's drag: a model predicting less is wrong, not efficient
PENALTY = 1e6  # > |eq. 3| = |CL|/CD · k2/(k1 + …) <= 200 |CL| for CD >= CD_MIN: any |CL| < 5000


def J(CL: np.ndarray, CD: np.ndarray, CLt: float, k1: float = K1, k2: float = K2) -> np.ndarray:
    """Eq. 3: −(CL/CD) · k2/(k1 + (CL − CLt)²), elementwise; for given CL/CD lowest, −(CL/CD)·k2/k1, at CLt.

    A non-physical prediction (CD < CD_MIN, including CD <= 0, or anything non-finite) would make eq. 3
    unbounded below or flip its sign, so it is scored PENALTY + min(CD_MIN − CD, 1): worse than every
    valid point, graded toward physical drag, and still better than any TE violation (`penalised`)."""
    if not (k1 > 0 and k2 > 0):
        raise ValueError(f"k1 and k2 must be positive, got {k1}, {k2}")
    CL, CD = np.asarray(CL, float), np.asarray(CD, float)
    valid = np.isfinite(CL) & np.isfinite(CD) & (CD >= CD_MIN)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        cost = -(CL / CD) * k2 / (k1 + (CL - CLt) ** 2)
        grade = np.where(np.isfinite(CD), np.clip(CD_MIN - CD, 0.0, 1.0), 1.0)
    return np.where(valid, cost, PENALTY + grade)


def penalised(cost: np.ndarray, z: np.ndarray, z_max: float) -> np.ndarray:
    """The paper's TE-limit penalty (§III-B): where any |z_i| > z_max, cost = max|z_i|² + PENALTY.

    cost (...), z (..., 12) mm. The square of the worst displacement grades violations toward the limit;
    it exceeds z_max² >= 1 (for z_max >= 1 mm), so violations rank worse than non-physical predictions too."""
    worst = np.max(np.abs(np.asarray(z, float)), axis=-1)
    return np.where(worst > z_max, worst**2 + PENALTY, cost)
