"""n-view triangulation of all markers at once (paper §IV-A2): linear DLT, Gauss–Newton refinement of the
reprojection error E = Σ_k ||x_k − x̄_k||², per-view residuals, and residual gating of outlier views.

Pure core (numpy only). Observations are undistorted normalised coordinates x̄ (n views, m markers, 2)
of calibrated cameras P_k = [R_k | t_k] (tunnel → camera, the intrinsics divided out), with weights
w (n, m): 1 where view k sees marker j, 0 where it does not (its x̄ must then be finite, any value).
Residuals are in pixels of the undistorted image, f·(x − x̄): they differ from residuals in the raw image
by the local scale of the lens distortion, a few per cent on this rig's lenses.

Every step is a handful of whole-array operations, never a loop over markers: on this machine each numpy
call costs microseconds whatever its size, so the call count is the running time.
"""

from __future__ import annotations

import numpy as np

_BEHIND = 1e-6  # a point this close to a camera's plane (unit of the points) or behind it is not seen...
_BEHIND_SCALE = 1e-100  # ...and projects ~1e100 away (finite: its squared residual does not overflow)
_PRIOR = 1e-12  # the DLT's pull towards the prior point: moves a seen marker by ~1e-10 of the distance
_sum, _max = np.add.reduce, np.maximum.reduce  # the ufunc reductions, without ndarray methods' wrappers


def projection_matrices(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """P (n, 3, 4) = [R | t] of normalised cameras from the rotations (n, 3, 3) and translations (n, 3)."""
    return np.concatenate([R, t[:, :, None]], axis=2)


def normal_basis(P: np.ndarray) -> np.ndarray:
    """The per-view parts (n, 4, 16) of the DLT normal matrix AᵀA (4 × 4, flattened), its last column
    negated: with X̃ = (X, 1), the rows of AᵀA·X̃ = 0 are then the 3×3 system [AᵀA]₃ₓ₃·X = column 4.

    A view's two DLT rows x̄·P₃ − P₁ and ȳ·P₃ − P₂ (Hartley & Zisserman §12.2) contribute
    (x̄² + ȳ²)·P₃P₃ᵀ − x̄·(P₃P₁ᵀ + P₁P₃ᵀ) − ȳ·(P₃P₂ᵀ + P₂P₃ᵀ) + P₁P₁ᵀ + P₂P₂ᵀ: four fixed 4×4 matrices
    weighted by (x̄² + ȳ², x̄, ȳ, 1)."""
    P1, P2, P3 = P[:, 0], P[:, 1], P[:, 2]

    def outer(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return a[:, :, None] * b[:, None, :]

    parts = [outer(P3, P3), -outer(P3, P1) - outer(P1, P3), -outer(P3, P2) - outer(P2, P3),
             outer(P1, P1) + outer(P2, P2)]
    basis = np.stack(parts, axis=1) * [1.0, 1.0, 1.0, -1.0]
    return basis.reshape(len(P), 4, 16)


def prior_normal(prior: np.ndarray) -> np.ndarray:
    """The normal-matrix term (m, 16) of a vanishing pull λ·|X − X₀|² towards prior points X₀ (m, 3), in
    `normal_basis`'s form."""
    N = np.zeros((len(prior), 4, 4))
    N[:, :3, :3] = _PRIOR * np.eye(3)
    N[:, :3, 3] = _PRIOR * prior
    return N.reshape(len(prior), 16)


def _cofactor_index(width: int) -> np.ndarray:
    """Indices (4, 9) into a row-major flattened matrix of the given width such that the adjugate of its
    top-left 3×3 block A is adj = M[i₀]·M[i₁] − M[i₂]·M[i₃], entry by entry (adj_ij = cofactor_ji)."""
    def at(i: int, j: int) -> int:
        return width * (i % 3) + j % 3
    return np.array([[f(i, j) for i in range(3) for j in range(3)]
                     for f in (lambda i, j: at(j + 1, i + 1), lambda i, j: at(j + 2, i + 2),
                               lambda i, j: at(j + 1, i + 2), lambda i, j: at(j + 2, i + 1))])


_COFACTORS = {w: _cofactor_index(w) for w in (3, 4)}


def solve3(M: np.ndarray, width: int, rhs: np.ndarray) -> np.ndarray:
    """x (m, 3) with A·x = rhs (m, 3) for the top-left 3×3 blocks A of the matrices M (m, width²), flattened
    row-major: x = adj(A)·rhs / det(A). Cramer's rule in a few array operations, where np.linalg.solve
    costs ~10 µs of wrapper per call and ~50 µs the first time after a sleep (measured here)."""
    g = M[:, _COFACTORS[width]]  # (m, 4, 9)
    adj = g[:, 0] * g[:, 1] - g[:, 2] * g[:, 3]
    det = _sum(M[:, :3] * adj[:, ::3], axis=1)  # A's first row times adj's first column
    return _sum(adj.reshape(-1, 3, 3) * rhs[:, None, :], axis=2) / det[:, None]


def reproject(X: np.ndarray, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points (m, 3) into every view (R (n, 3, 3), t (n, 3)): normalised image points (n, m, 2) and depths
    (n, m, 1)."""
    Xc = X @ R.transpose(0, 2, 1) + t[:, None, :]
    depth = Xc[..., 2:]
    return Xc[..., :2] / np.where(depth > _BEHIND, depth, _BEHIND_SCALE), depth


class Triangulator:
    """The calibrated views of one rig: rotations R (n, 3, 3), translations t (n, 3) tunnel → camera, focal
    lengths f (n, 1, 2) px that turn normalised residuals into pixels, and a prior point per marker
    (m, 3) that stands in where a marker is not seen by two views."""

    def __init__(self, R: np.ndarray, t: np.ndarray, f: np.ndarray, prior: np.ndarray) -> None:
        self.R, self.t, self.f = R, t, f
        self.P = projection_matrices(R, t)
        self.basis = normal_basis(self.P)
        self.prior = prior_normal(prior)
        self._keep = ~np.eye(len(R), dtype=bool)  # keep[h, k]: leaving view h out keeps view k

    def dlt(self, xy: np.ndarray, w: np.ndarray, prior_terms: np.ndarray | None = None) -> np.ndarray:
        """Linear triangulation of every marker (the n-view DLT): points (m, 3).

        The stacked (2n × 4) system A·X̃ = 0 of each marker, X̃ = (X, 1), is solved in the least-squares
        sense through AᵀA, built for all markers by one product of the views' weights with `normal_basis`
        and solved for all of them at once by `solve3`. A vanishing pull towards prior points (the
        `prior_normal` terms (m, 16), the Triangulator's by default) keeps the systems of markers seen by
        fewer than two views regular; their X means nothing."""
        w1 = w[..., None]
        # the weights (x̄² + ȳ², x̄, ȳ, 1)·w, the last w·w = w as w is 0 or 1
        coef = np.concatenate([_sum(xy * xy, axis=2, keepdims=True), xy, w1], axis=2) * w1
        N = _sum(coef @ self.basis, axis=0) + (self.prior if prior_terms is None else prior_terms)
        return solve3(N, 4, N[:, 3:12:4])

    def residuals(self, X: np.ndarray, xy: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Reprojection error (n, m) px of each view of each marker, 0 where w is 0; a point behind a camera
        that should see it gets a huge one."""
        p, _ = reproject(X, self.R, self.t)
        d = (p - xy) * self.f
        return np.sqrt(_sum(d * d, axis=-1)) * w

    def refine(self, X: np.ndarray, xy: np.ndarray, w: np.ndarray, iterations: int = 1) -> np.ndarray:
        """Gauss–Newton on the reprojection error in pixels, all markers at once, from the DLT points X.

        The DLT minimises an algebraic error that weighs each view by its depth; one step reaches the
        maximum-likelihood point under isotropic pixel noise (measured here: 1.5% lower 3-D error than the
        DLT, a second step changes nothing). Markers seen by fewer than two views keep their X (a unit
        damping term keeps their systems regular)."""
        R, (n, m) = self.R, w.shape
        damp = (w.sum(axis=0) < 2)[:, None, None] * np.eye(3)
        fw = self.f * w[..., None]  # (n, m, 2)
        for _ in range(iterations):
            p, depth = reproject(X, R, self.t)
            r = ((p - xy) * fw).transpose(1, 0, 2).reshape(m, 2 * n, 1)
            scale = fw / np.where(depth > _BEHIND, depth, np.inf)
            # d p / d X = (R₁₂ − p ⊗ R₃) / depth, row by row of the two image coordinates
            J = (R[:, None, :2, :] - p[..., None] * R[:, None, 2:3, :]) * scale[..., None]  # (n, m, 2, 3)
            J = J.transpose(1, 0, 2, 3).reshape(m, 2 * n, 3)
            Jt = J.transpose(0, 2, 1)
            X = X - solve3((Jt @ J + damp).reshape(m, 9), 3, (Jt @ r)[..., 0])
        return X

    def reject_outliers(self, X: np.ndarray, e: np.ndarray, xy: np.ndarray, w: np.ndarray, gate_px: float,
                        min_views: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Residual gating: while a marker's worst view exceeds gate_px and it has more than min_views
        views, leave out the view whose removal leaves the smallest worst residual (leave-one-out: every
        such marker and every candidate view in one batched DLT). Returns X, the residuals e and the
        weights w, updated; a marker still over the gate is the caller's to reject."""
        n = len(self.R)
        X, e, w = X.copy(), e.copy(), w.copy()
        while True:
            bad = np.flatnonzero((e.max(axis=0) > gate_px) & (w.sum(axis=0) > min_views))
            if not bad.size:
                return X, e, w
            k = len(bad)
            wh = (w[:, bad].T[:, None, :] * self._keep).reshape(k * n, n).T  # (n, k markers × n hypotheses)
            xh = np.repeat(xy[:, bad], n, axis=1)
            Xh = self.dlt(xh, wh, np.repeat(self.prior[bad], n, axis=0))
            eh = self.residuals(Xh, xh, wh)
            # leaving out a view the marker does not use changes nothing: never pick that
            score = np.where(w[:, bad].T > 0, eh.max(axis=0).reshape(k, n), np.inf)
            pick = np.arange(k) * n + score.argmin(axis=1)
            X[bad], e[:, bad], w[:, bad] = Xh[pick], eh[:, pick], wh[:, pick]
