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


# Catmull–Rom weights of the points i-1, i, i+1, i+2 as polynomials in t: [t³, t², t, 1] @ _CR, and of
# their derivative: [t², t, 1] @ _DCR
_CR = 0.5 * np.array([[-1.0, 3.0, -3.0, 1.0], [2.0, -5.0, 4.0, -1.0], [-1.0, 0.0, 1.0, 0.0], [0.0, 2.0, 0.0, 0.0]])
_DCR = 0.5 * np.array([[-3.0, 9.0, -9.0, 3.0], [4.0, -10.0, 8.0, -2.0], [-1.0, 0.0, 1.0, 0.0]])
_POWERS = np.array([3.0, 2.0, 1.0, 0.0])
_FOUR = np.arange(4)


def _catmull_rom(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weights (…, 4) of the points i-1, i, i+1, i+2 and of their derivative, for t in [0, 1]."""
    T = np.asarray(t, float)[..., None] ** _POWERS
    return T @ _CR, T[..., 1:] @ _DCR


def _locate(grid0: float, step: float, n: int, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cell index i (into the grid padded by one node each side) and fraction t of uniform-grid queries."""
    s = np.minimum(np.maximum((np.asarray(x, float) - grid0) / step, 0.0), n - 1.0)  # np.clip costs twice this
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
    """cl, cd, cm of each station, at its own fixed z/c and Re, as functions of its effective angle.

    The z/c and Re neighbours and weights of every station are fixed here; each call gathers only the
    4 × 4 × 2 table nodes around each station's angle (the Newton loop calls it a few times per solve,
    far cheaper than contracting the whole alpha axis for every new shape)."""

    alpha0: float
    step: float
    n: int
    stride: int  # flat distance between neighbouring (padded) alpha nodes
    base: np.ndarray  # (N, 4, 2) flat offsets of each station's z/c (Catmull–Rom) and Re (linear) nodes
    weights: np.ndarray  # (N, 4, 2) their weights
    cl: np.ndarray  # the padded cl table, flat
    cdm: np.ndarray  # (2, flat) the padded cd and cm tables

    def _alpha(self, table: np.ndarray, alpha_eff: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Table values (…, N, 4) at the four alpha nodes around each station's angle, and their weights."""
        i, t = _locate(self.alpha0, self.step, self.n, alpha_eff)
        idx = (i[:, None] + _FOUR)[:, :, None, None] * self.stride + self.base[:, None]  # (N, 4, 4, 2)
        w, dw = _catmull_rom(t)
        return np.einsum("...nazr,nzr->...na", table[..., idx], self.weights), w, dw

    def lift(self, alpha_eff: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """cl and dcl/dalpha (per degree) at each station's effective angle."""
        p, w, dw = self._alpha(self.cl, alpha_eff)
        return np.einsum("na,na->n", w, p), np.einsum("na,na->n", dw, p) / self.step

    def drag_moment(self, alpha_eff: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Profile cd and cm (about c/4) at each station's effective angle."""
        p, w, _ = self._alpha(self.cdm, alpha_eff)
        cd, cm = np.einsum("na,kna->kn", w, p)
        return cd, cm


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
        # pad alpha (axis 0) and z (axis 1) for Catmull–Rom edge cells; flat, for the gathers of StationCurves
        padded = [_pad_linear(_pad_linear(v, 0), 1) for v in (cl, cd, cm)]
        self._shape = padded[0].shape
        self._cl, self._cdm = padded[0].ravel(), np.stack([padded[1].ravel(), padded[2].ravel()])

    @property
    def x_morph(self) -> float:
        return float(self.meta["x_morph"])

    def stations(self, z_over_c: np.ndarray, re: np.ndarray) -> StationCurves:
        """Each station's z/c and Re neighbours and weights: the curves over alpha that the Newton loop reads."""
        iz, tz = _locate(self.z[0], self.dz, len(self.z), z_over_c)
        wz, _ = _catmull_rom(tz)  # (N, 4)
        # the table's lowest Re below it (a wind-off zero has Re 0, and log 0 would warn)
        lr = np.log(np.maximum(np.asarray(re, float), self.re[0]))
        lr = np.minimum(lr, self.log_re[-1])
        ir = np.clip(np.searchsorted(self.log_re, lr) - 1, 0, len(self.re) - 2)
        tr = (lr - self.log_re[ir]) / (self.log_re[ir + 1] - self.log_re[ir])
        _, nz, nr = self._shape
        base = (iz[:, None] + _FOUR)[:, :, None] * nr + (ir[:, None] + np.arange(2))[:, None, :]
        weights = wz[:, :, None] * np.stack([1.0 - tr, tr], axis=-1)[:, None, :]
        return StationCurves(float(self.alpha[0]), self.da, len(self.alpha), nz * nr, base, weights,
                             self._cl, self._cdm)

    def section(self, alpha_eff, z_over_c, re):
        """cl, cd, cm at points (alpha_eff, z/c, Re) — broadcasting arrays; for tests and tools."""
        a, z, r = np.broadcast_arrays(*(np.atleast_1d(np.asarray(v, float)) for v in (alpha_eff, z_over_c, re)))
        curves = self.stations(z.ravel(), r.ravel())
        cl, _ = curves.lift(a.ravel())
        cd, cm = curves.drag_moment(a.ravel())
        return cl.reshape(a.shape), cd.reshape(a.shape), cm.reshape(a.shape)
