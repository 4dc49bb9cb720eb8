"""The body frame F_B from the reference markers (paper §IV-A3): a rigid fit, no scale, and the transform
of tunnel-frame points into F_B.

Pure core (numpy + OpenCV's small SVD). R takes F_B directions to F_T, as
processes.cameras.markers.rotation does: X_T = R·X_B + t.

The paper composes F_C → F_B from a translation and three rotations (θ, φ, ψ) every frame. Fitted from
three markers alone (`kabsch`), that is too noisy here: the reference markers span 0.17 m near the root,
so a 0.1 mm depth error tilts F_B by ~0.6 mrad about x_B, 1 mm of z at the 1.7 m tip (measured: 1.0 mm
rms over the stations at 0.1 px). Of the three rotations only the yaw ψ about the turntable axis a moves
in a run; the other two are the wing's mounting. `fit` therefore takes R = R_a(ψ)·T̄: ψ fitted in this
frame, T̄ the running mean of the mounting tilt over `tilt_frames` Kabsch fits, one every `tilt_every`
frames (0.2 mm rms; the fits in between need no SVD). An axis a set off from the real one shows up as a
tilt that changes with ψ, followed within tilt_frames·tilt_every frames; tilt_frames = tilt_every = 1 is
the plain per-frame fit.
"""

from __future__ import annotations

import math

import cv2
import numpy as np


def _det3(M: np.ndarray) -> float:
    """det of a 3×3 matrix in plain floats (a tenth of np.linalg.det's call overhead)."""
    (a, b, c), (d, e, f), (g, h, i) = M.tolist()
    return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)


def polar(M: np.ndarray) -> np.ndarray:
    """The rotation nearest to M (3, 3) in the Frobenius norm: U·Vᵀ of its SVD, with det +1."""
    _, U, Vt = cv2.SVDecomp(M)
    R = U @ Vt
    return R if _det3(R) > 0 else (U * [1.0, 1.0, -1.0]) @ Vt


class BodyFrame:
    """Fits F_B to the triangulated reference markers; the layout's part of the fit is computed once."""

    def __init__(self, reference_B: np.ndarray, axis_T: tuple[float, float, float] = (0.0, 1.0, 0.0),
                 tilt_frames: int = 200, tilt_every: int = 4) -> None:
        ref = np.asarray(reference_B, np.float64)
        if ref.ndim != 2 or ref.shape[1] != 3 or len(ref) < 3:
            raise ValueError(f"F_B needs at least 3 reference markers (k, 3), got shape {ref.shape}")
        for name, v in (("tilt_frames", tilt_frames), ("tilt_every", tilt_every)):
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"{name} = {v!r} must be an integer >= 1")
        a = np.asarray(axis_T, np.float64)
        self._a = a = a / np.linalg.norm(a)
        self._mean = np.full(len(ref), 1.0 / len(ref))  # the centroid as a product: one call
        self.centroid_B = self._mean @ ref
        self.centred_B = ref - self.centroid_B
        self._centred_Bt = np.ascontiguousarray(self.centred_B.T)
        self._norm2_B = float((self.centred_B ** 2).sum())
        self.tilt_frames, self.tilt_every = tilt_frames, tilt_every
        K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])  # [a]×
        # Rodrigues: R_a(ψ) = I + sin ψ·K + (1 − cos ψ)·K², a fixed combination of three matrices
        self._yaw_basis = np.stack([np.eye(3) + K @ K, K, -K @ K]).reshape(3, 9)
        self._yaw_coef = np.ones(3)  # (1, sin ψ, cos ψ), filled in place
        e0 = np.eye(3)[np.argmin(np.abs(a))]  # ψ is measured from the F_T axis most across a
        e0 = e0 - (e0 @ a) * a
        e0 /= np.linalg.norm(e0)
        self._azimuth = np.stack([np.cross(a, e0), e0])  # (sin, cos) components of a direction about a
        self.reset()

    def reset(self) -> None:
        """Forget the running mean of the mounting tilt."""
        self._tilt_mean = np.zeros((3, 3))
        self._set_tilt(np.eye(3))
        self._n = self._since = 0

    def _set_tilt(self, T: np.ndarray) -> None:
        """Take T as the tilt, and precompute the yaw fit for it: with q the tilted reference markers,
        R_a(ψ)·q = q∥ + cos ψ·q⊥ + sin ψ·(a × q), so Σ d·R_a(ψ)·q is linear in (sin ψ, cos ψ, 1)."""
        self._tilt = T
        q = self.centred_B @ T.T
        par = np.outer(q @ self._a, self._a)
        self._yaw_fit = np.stack([np.cross(self._a, q), q - par, par]).reshape(3, -1)

    def yaw(self, psi: float) -> np.ndarray:
        """R_a(ψ): the turn by ψ (rad) about the turntable axis."""
        self._yaw_coef[1:] = math.sin(psi), math.cos(psi)
        return (self._yaw_coef @ self._yaw_basis).reshape(3, 3)

    def _kabsch(self, centred_T: np.ndarray) -> tuple[np.ndarray, float]:
        """The rotation of the least-squares rigid fit to the centred points, and its rms residual."""
        _, U, Vt = cv2.SVDecomp(self._centred_Bt @ centred_T)  # H = U·diag(s)·Vᵀ, R = V·Uᵀ
        R = Vt.T @ U.T
        if _det3(R) < 0:  # a reflection fits coplanar points as well: take the rotation
            R = Vt.T @ (U * [1.0, 1.0, -1.0]).T
        r = centred_T - self.centred_B @ R.T
        return R, math.sqrt(float(np.add.reduce(r * r, axis=None)) / len(r))

    def kabsch(self, reference_T: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """This frame's least-squares rigid fit (Kabsch/Umeyama, no scale): R (3, 3), t (3,) with
        reference_T ≈ R·reference_B + t, and the rms fit residual (in the unit of the points)."""
        centroid_T = self._mean @ reference_T
        R, rms = self._kabsch(reference_T - centroid_T)
        return R, centroid_T - R @ self.centroid_B, rms

    def fit(self, reference_T: np.ndarray, max_rms: float = math.inf) -> tuple[np.ndarray, np.ndarray, float]:
        """The turntable model R = R_a(ψ)·T̄, t and its rms residual; ψ the least-squares yaw given T̄, in
        closed form. Every `tilt_every` frames (and until there is a tilt) a `kabsch` fit R_k whose
        residual is at most max_rms updates T̄, the running mean of the tilt R_a(ψ_k)ᵀ·R_k (ψ_k the azimuth
        about a of R_k's image of x_B): a mean of the fits so far, exponential once there are
        `tilt_frames`. Without a tilt yet, and over max_rms, it returns the Kabsch fit."""
        centroid_T = self._mean @ reference_T
        d = reference_T - centroid_T
        self._since += 1
        if self._n == 0 or self._since >= self.tilt_every:
            R_k, rms = self._kabsch(d)
            if rms > max_rms and self._n == 0:
                return R_k, centroid_T - R_k @ self.centroid_B, rms
            if rms <= max_rms:
                yaw = self.yaw(math.atan2(*(self._azimuth @ R_k[:, 0])))
                self._n, self._since = min(self._n + 1, self.tilt_frames), 0
                self._tilt_mean += (yaw.T @ R_k - self._tilt_mean) / self._n
                self._set_tilt(polar(self._tilt_mean))
        dv = d.ravel()
        s, c, par = (self._yaw_fit @ dv).tolist()
        R = self.yaw(math.atan2(s, c)) @ self._tilt
        # Σ|d − R·q|² = Σ|d|² + Σ|q|² − 2·Σ d·R·q, the last at its maximum par + hypot(s, c); the
        # difference loses digits: the rms is good to ~1e-5 of the markers' spread (~1e-6 mm here)
        sq = float(dv @ dv) + self._norm2_B - 2.0 * (par + math.hypot(s, c))
        return R, centroid_T - R @ self.centroid_B, math.sqrt(max(sq, 0.0) / len(d))


def to_body(points_T: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Tunnel-frame points (m, 3) into F_B: X_B = Rᵀ·(X_T − t)."""
    return (points_T - t) @ R
