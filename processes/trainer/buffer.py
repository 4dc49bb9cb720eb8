"""The replay buffer of the onboard model's training data (paper §III-D, §VI-B).

While there is room every sample is kept. Once full, the stored sample with the lowest mean Euclidean
distance to its 10 nearest neighbours (the densest place; after coverage maximisation, ref. [44]) is
replaced with the newest one, so that the data keep covering the domain. Choices:
- Distances are taken in the normalised cube when a Domain is given (alpha in deg and u in mm are not
  comparable otherwise), else in the coordinates the caller passes. Samples are stored as passed.
- The newcomer always enters (the paper: the densest point "is replaced with the latest available data
  point"; the latest measurement also reflects the rig as it is now). It is no candidate for removal,
  but it counts as a neighbour: a newcomer landing on a stored point makes that point the densest, so
  the newer measurement of a place supersedes the older.
- A sample keeps its slot for as long as it stays (a newcomer takes the dropped sample's slot), and its
  fold is fixed on arrival by a key in [0, 1): `split(f)` validates on keys < f, so folds never change
  as samples arrive, and splits at smaller f are nested. Keys are stratified over blocks of 20 arrivals
  ((i + U_i) / 20 in shuffled order), so each block holds exactly 20 f validation samples when f is a
  multiple of 0.05: the validation set is right-sized from the first iterations on.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

if TYPE_CHECKING:
    from processes.optimiser.domain import Domain

KEY_BLOCK = 20  # arrivals per stratified block of fold keys


class ReplayBuffer:
    """Training samples (x (dim,), y (n_out,)) up to `capacity`, replaced by the coverage rule when full."""

    def __init__(self, capacity: int, dim: int = 6, n_out: int = 2, *, domain: Domain | None = None,
                 neighbours: int = 10, seed: int = 0) -> None:
        if not (1 <= neighbours <= capacity and dim >= 1 and n_out >= 1):
            raise ValueError(f"bad buffer: capacity {capacity} (needs >= neighbours {neighbours} >= 1), "
                             f"dim {dim}, n_out {n_out}")
        if domain is not None and domain.dim != dim:
            raise ValueError(f"domain has dim {domain.dim}, buffer {dim}")
        self.capacity, self.domain, self.neighbours = capacity, domain, neighbours
        self.arrivals = 0  # samples added so far, kept or not
        self._x = np.empty((capacity, dim))
        self._y = np.empty((capacity, n_out))
        self._key = np.empty(capacity)
        self._n = 0
        self._rng = np.random.default_rng(seed)
        self._pending_keys: list[float] = []

    def __len__(self) -> int:
        return self._n

    @property
    def x(self) -> np.ndarray:
        """(len, dim) stored inputs, as passed (read-only view)."""
        return self._view(self._x)

    @property
    def y(self) -> np.ndarray:
        """(len, n_out) stored targets (read-only view)."""
        return self._view(self._y)

    def add(self, x: np.ndarray, y: np.ndarray) -> int:
        """Store one sample; returns its slot (when full, the slot of the sample it replaced)."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        if x.shape != self._x.shape[1:] or y.shape != self._y.shape[1:]:
            raise ValueError(f"sample {self.arrivals}: x {x.shape}, y {y.shape}, expected "
                             f"{self._x.shape[1:]}, {self._y.shape[1:]}")
        if not (np.isfinite(x).all() and np.isfinite(y).all()):
            raise ValueError(f"sample {self.arrivals} has NaN/inf: x {x.tolist()}, y {y.tolist()}")
        slot = self._n if self._n < self.capacity else self._densest(x)
        self._x[slot], self._y[slot], self._key[slot] = x, y, self._next_key()
        self._n = max(self._n, slot + 1)
        self.arrivals += 1
        return slot

    def split(self, validation_fraction: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
        """(train, validation) slot indices: a sample's fold is fixed when it arrives (see the module doc)."""
        if not 0.0 <= validation_fraction <= 1.0:
            raise ValueError(f"validation_fraction {validation_fraction} is not in [0, 1]")
        val = self._key[:self._n] < validation_fraction
        return np.flatnonzero(~val), np.flatnonzero(val)

    def _densest(self, x_new: np.ndarray) -> int:
        """The stored sample with the lowest mean distance to its nearest neighbours, the newcomer among them."""
        pts = np.vstack((self._x, x_new))
        if self.domain is not None:
            pts = self.domain.normalise(pts)
        # k + 1: the first neighbour is the point itself (or its duplicate: the same distances)
        dist, _ = cKDTree(pts).query(pts[:-1], k=self.neighbours + 1)
        return int(np.argmin(dist[:, 1:].mean(axis=1)))

    def _next_key(self) -> float:
        if not self._pending_keys:
            strata = self._rng.permutation(KEY_BLOCK) + self._rng.random(KEY_BLOCK)
            self._pending_keys = (strata / KEY_BLOCK).tolist()
        return self._pending_keys.pop()

    def _view(self, a: np.ndarray) -> np.ndarray:
        v = a[:self._n]
        v.flags.writeable = False
        return v
