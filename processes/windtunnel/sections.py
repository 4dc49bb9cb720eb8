"""Section cl, cd, cm of the morphing NACA 6510 from the committed NeuralFoil table (pure numpy).

The table (tools/build_airfoil_table.py) spans effective alpha (deg) × TE displacement z/c × Re.
Interpolation is cubic (Catmull–Rom, C1) in alpha and z/c and linear in log Re, so that the plant is
smooth enough for gradient optimisers. Outside the table, values are held at its edge.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

TABLE = Path(__file__).with_name("data") / "naca6510_morph.npz"


class TableError(ValueError):
    """The section table is missing, malformed or does not match the plant's parameters."""


def _catmull_rom(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weights (…, 4) of the points i-1, i, i+1, i+2 and of their derivative, for t in [0, 1]."""
    t2, t3 = t * t, t * t * t
    w = np.stack([-t3 + 2 * t2 - t, 3 * t3 - 5 * t2 + 2, -3 * t3 + 4 * t2 + t, t3 - t2], axis=-1) * 0.5
    dw = np.stack([-3 * t2 + 4 * t - 1, 9 * t2 - 10 * t, -9 * t2 + 8 * t + 1, 3 * t2 - 2 * t], axis=-1) * 0.5
    return w, dw


def _locate(grid0: float, step: float, n: int, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cell index i (into the grid padded by one node each side) and fraction t of uniform-grid queries."""
    s = np.clip((np.asarray(x, float) - grid0) / step, 0.0, n - 1.0)
    i = np.minimum(s.astype(np.intp), n - 2)
    return i, s - i  # padded nodes i..i+3 hold the original nodes i-1..i+2


def _pad_linear(a: np.ndarray, axis: int) -> np.ndarray:
    """One linearly extrapolated node at each end of `axis`, so that edge cells have four points."""
    a = np.moveaxis(a, axis, 0)
    return np.moveaxis(np.concatenate([2 * a[:1] - a[1:2], a, 2 * a[-1:] - a[-2:-1]]), 0, axis)


def _uniform(name: str, g: np.ndarray) -> float:
    d = np.diff(g)
    if len(g) < 4 or not np.allclose(d, d[0], rtol=1e-6, atol=1e-9) or d[0] <= 0:
        raise TableError(f"the {name} axis must be uniform, increasing and have >= 4 nodes")
    return float(d[0])


def _jig_delta(alpha: np.ndarray, z: np.ndarray, cl: np.ndarray, cd: np.ndarray) -> np.ndarray:
    """cd minus the jig section's cd at the same cl: the morph-sensitive part of the profile drag.

    The jig polar is the z = 0 column over its attached, monotonic run around alpha = 0."""
    j = int(np.argmin(np.abs(z)))
    if abs(z[j]) > 1e-12:
        raise TableError("the z/c axis must contain 0 (the jig shape)")
    out = np.empty_like(cd)
    i0 = int(np.argmin(np.abs(alpha)))
    for k in range(cl.shape[2]):
        c = cl[:, j, k]
        lo, hi = i0, i0
        while lo > 0 and c[lo - 1] < c[lo]:
            lo -= 1
        while hi < len(c) - 1 and c[hi + 1] > c[hi]:
            hi += 1
        out[:, :, k] = cd[:, :, k] - np.interp(cl[:, :, k], c[lo:hi + 1], cd[lo:hi + 1, j, k])
    return out


@dataclass(frozen=True)
class StationCurves:
    """cl, cd, cm over the alpha grid for each station's fixed z/c and Re (the Newton loop's view)."""

    alpha0: float
    step: float
    n: int
    cl: np.ndarray  # (stations, n + 2), padded
    cd: np.ndarray
    cm: np.ndarray

    def _weights(self, alpha_eff: np.ndarray):
        i, t = _locate(self.alpha0, self.step, self.n, alpha_eff)
        w, dw = _catmull_rom(t)
        idx = i[:, None] + np.arange(4)
        rows = np.arange(len(i))[:, None]
        return rows, idx, w, dw

    def lift(self, alpha_eff: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """cl and dcl/dalpha (per degree) at each station's effective angle."""
        rows, idx, w, dw = self._weights(alpha_eff)
        p = self.cl[rows, idx]
        return np.sum(w * p, axis=1), np.sum(dw * p, axis=1) / self.step

    def drag_moment(self, alpha_eff: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Profile cd and cm (about c/4) at each station's effective angle."""
        rows, idx, w, _ = self._weights(alpha_eff)
        return np.sum(w * self.cd[rows, idx], axis=1), np.sum(w * self.cm[rows, idx], axis=1)


class SectionTable:
    """The committed table, with the morph-sensitive profile drag scaled by `morph_drag_scale`."""

    def __init__(self, path: str | Path = TABLE, x_morph: float | None = None, morph_drag_scale: float = 1.0):
        path = Path(path)
        try:
            with np.load(path) as f:
                data = {k: f[k] for k in f.files}
        except (OSError, ValueError) as exc:
            raise TableError(f"cannot read the section table {path}: {exc}") from exc
        missing = {"alpha_deg", "z_over_c", "Re", "cl", "cd", "cm", "meta"} - set(data)
        if missing:
            raise TableError(f"{path}: missing arrays {sorted(missing)}")
        self.meta = json.loads(str(data["meta"]))
        if x_morph is not None and abs(self.meta["x_morph"] - x_morph) > 1e-9:
            raise TableError(f"{path} was built for x_morph {self.meta['x_morph']}, the plant asks {x_morph}: "
                             f"build one with tools/build_airfoil_table.py --x-morph {x_morph} -o FILE")
        if morph_drag_scale < 0:
            raise TableError(f"morph_drag_scale = {morph_drag_scale} must be >= 0")
        self.alpha, self.z, self.re = data["alpha_deg"], data["z_over_c"], data["Re"]
        self.da, self.dz = _uniform("alpha_deg", self.alpha), _uniform("z_over_c", self.z)
        self.log_re = np.log(self.re)
        cl, cd, cm = data["cl"], data["cd"], data["cm"]
        if not cl.shape == cd.shape == cm.shape == (len(self.alpha), len(self.z), len(self.re)):
            raise TableError(f"{path}: cl, cd, cm must have shape (alpha, z/c, Re)")
        self.raw = {"cl": cl, "cd": cd, "cm": cm}
        cd = cd + (morph_drag_scale - 1.0) * _jig_delta(self.alpha, self.z, cl, cd)
        # pad alpha (axis 0) and z (axis 1) for Catmull–Rom edge cells
        self._t = {k: _pad_linear(_pad_linear(v, 0), 1) for k, v in (("cl", cl), ("cd", cd), ("cm", cm))}

    @property
    def x_morph(self) -> float:
        return float(self.meta["x_morph"])

    def stations(self, z_over_c: np.ndarray, re: np.ndarray) -> StationCurves:
        """Contract the z/c and Re axes for each station: curves over alpha only."""
        iz, tz = _locate(self.z[0], self.dz, len(self.z), z_over_c)
        wz, _ = _catmull_rom(tz)  # (N, 4)
        # the table's lowest Re below it (a wind-off zero has Re 0, and log 0 would warn)
        lr = np.log(np.maximum(np.asarray(re, float), self.re[0]))
        lr = np.minimum(lr, self.log_re[-1])
        ir = np.clip(np.searchsorted(self.log_re, lr) - 1, 0, len(self.re) - 2)
        tr = (lr - self.log_re[ir]) / (self.log_re[ir + 1] - self.log_re[ir])
        zi = iz[:, None] + np.arange(4)  # padded z nodes
        out = {}
        for k, t in self._t.items():
            lo = t[:, zi, ir[:, None]]  # (alpha+2, N, 4)
            hi = t[:, zi, ir[:, None] + 1]
            v = (1 - tr)[None, :, None] * lo + tr[None, :, None] * hi
            out[k] = np.einsum("anj,nj->na", v, wz)
        return StationCurves(float(self.alpha[0]), self.da, len(self.alpha), out["cl"], out["cd"], out["cm"])

    def section(self, alpha_eff, z_over_c, re):
        """cl, cd, cm at points (alpha_eff, z/c, Re) — broadcasting arrays; for tests and tools."""
        a, z, r = np.broadcast_arrays(*(np.atleast_1d(np.asarray(v, float)) for v in (alpha_eff, z_over_c, re)))
        curves = self.stations(z.ravel(), r.ravel())
        cl, _ = curves.lift(a.ravel())
        cd, cm = curves.drag_moment(a.ravel())
        return cl.reshape(a.shape), cd.reshape(a.shape), cm.reshape(a.shape)
