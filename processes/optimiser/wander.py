"""Pseudo-random wandering inputs (paper §V-D, §VI-A; Table I "PR" and "PR, reduced bounds").

The wandering phase explores the input space x = (alpha, u) for the onboard model's identification.
Design, all in the domain's normalised cube (so a degree of alpha and a mm of u weigh by their ranges):

1. Pool: a seeded scrambled Sobol sequence in the sampling box, keeping the points that are feasible
   (box and TE limit, with no tolerance); about 8% of the full box is. Low discrepancy keeps the pool
   free of clumps; rejection keeps it uniform over the feasible set. POOL feasible points per input.
2. Choice: greedy farthest-point (maximin) selection from the pool, starting at the pool point nearest
   `start`. Every prefix is spread and the minimum distance is about 3 times that of plain uniform
   sampling. In six dimensions most of the feasible volume lies near its boundary, and so do most of
   these points, which includes the TE limit where constrained optima sit (DESIGN §6): a test surrogate
   fitted on them was more accurate, inside and near the boundary, than on uniform or centroidal
   designs of the same size (thin-plate-spline fits of smooth test functions, 150 points).
3. Order: `order="tour"` (default) visits them in greedy nearest-neighbour order from `start`, so the
   turntable and the wing make short moves between samples (each move costs settling time);
   `order="spread"` keeps the selection order, every prefix space-filling, for a phase that may stop early.

Every point returned is a pool point, so all are feasible whatever the seed.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import qmc

from .domain import Domain

POOL = 32  # feasible candidates per point asked for
MAX_DRAWS = 2**20  # Sobol points drawn at most before the feasible part is declared too small


def sampling_box(domain: Domain, bounds: tuple[np.ndarray, np.ndarray] | None = None,
                 fraction: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) to sample in: `bounds` (default the domain's box) shrunk by `fraction` about its middle
    (Table I's "reduced bounds"). Raises ValueError if it is not inside the domain's box."""
    lo, hi = (domain.lo, domain.hi) if bounds is None else (np.asarray(b, float).reshape(domain.dim)
                                                             for b in bounds)
    if not 0 < fraction <= 1:
        raise ValueError(f"fraction = {fraction} must be in (0, 1]")
    if not (np.all(lo <= hi) and np.all(lo >= domain.lo) and np.all(hi <= domain.hi)):
        raise ValueError(f"bounds lo {lo} hi {hi} must satisfy lo <= hi within the domain box "
                         f"{domain.lo} … {domain.hi}")
    mid, half = 0.5 * (lo + hi), 0.5 * fraction * (hi - lo)
    return mid - half, mid + half


def _pool(domain: Domain, lo: np.ndarray, hi: np.ndarray, size: int, rng: np.random.Generator) -> np.ndarray:
    """About `size` feasible points of a scrambled Sobol sequence in [lo, hi] (fewer if MAX_DRAWS ends it)."""
    sobol = qmc.Sobol(domain.dim, scramble=True, seed=rng)
    m = max(int(np.ceil(np.log2(size))), 8)
    kept, count, drawn = [], 0, 0
    while count < size and drawn < MAX_DRAWS:
        x = lo + (hi - lo) * sobol.random_base2(m)
        drawn += len(x)
        x = x[np.all((x >= lo) & (x <= hi), axis=1) & domain.feasible(x, tol=0.0)]
        kept.append(x)
        count += len(x)
        m = int(np.log2(drawn))  # the next draw doubles the sequence, as Sobol balance requires
    return np.concatenate(kept)


def _maximin(xn: np.ndarray, n: int, first: int) -> np.ndarray:
    """Indices of n rows of xn chosen greedily, each the farthest from those chosen before."""
    chosen = [first]
    dmin = np.linalg.norm(xn - xn[first], axis=1)
    for _ in range(n - 1):
        chosen.append(int(np.argmax(dmin)))
        dmin = np.minimum(dmin, np.linalg.norm(xn - xn[chosen[-1]], axis=1))
    return np.array(chosen)


def _tour(xn: np.ndarray, first: int) -> np.ndarray:
    """Greedy nearest-neighbour visiting order of the rows of xn from row `first`."""
    order, rest = [first], np.delete(np.arange(len(xn)), first)
    while rest.size:
        j = int(np.argmin(np.linalg.norm(xn[rest] - xn[order[-1]], axis=1)))
        order.append(int(rest[j]))
        rest = np.delete(rest, j)
    return np.array(order)


def wander(domain: Domain, n: int, seed: int, *, bounds: tuple[np.ndarray, np.ndarray] | None = None,
           fraction: float = 1.0, start: np.ndarray | None = None, order: str = "tour") -> np.ndarray:
    """(n, dim) feasible wandering inputs x = (alpha deg, u mm) in `sampling_box(domain, bounds, fraction)`.

    start: where the rig is (physical x; default the middle of the sampling box), for the first point.
    order: "tour" (short moves) or "spread" (every prefix spread). Seeded: one seed, one design.
    """
    if order not in ("tour", "spread"):
        raise ValueError(f"order {order!r} must be 'tour' or 'spread'")
    if n < 1:
        raise ValueError(f"n = {n} must be >= 1")
    lo, hi = sampling_box(domain, bounds, fraction)
    pool = _pool(domain, lo, hi, POOL * n, np.random.default_rng(seed))
    if len(pool) < n:
        raise ValueError(f"only {len(pool)} of {MAX_DRAWS} points in the box {lo} … {hi} meet the TE limit "
                         f"|z| <= {domain.z_max} mm, fewer than the {n} asked for: widen the bounds")
    xn = domain.normalise(pool)
    s = domain.normalise(0.5 * (lo + hi) if start is None else np.asarray(start, float))
    pick = _maximin(xn, n, int(np.argmin(np.linalg.norm(xn - s, axis=1))))
    if order == "tour":
        pick = pick[_tour(xn[pick], int(np.argmin(np.linalg.norm(xn[pick] - s, axis=1))))]
    return pool[pick]
