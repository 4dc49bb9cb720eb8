"""Pinhole cameras with Brown–Conrady lens distortion (OpenCV's model): project, undistort, back-project.

Pure core: numpy and OpenCV only (no zenoh, no dsim). Shared by the camera twin and the vision code.

Conventions (OpenCV's):
- pose: the tunnel→camera transform X_c = R·X_T + t, with R = Rodrigues(rvec), t = tvec (m);
  camera x to the image right, y down the image, z along the optical axis;
- pixels: (0, 0) is the centre of the top-left pixel, u to the right, v down; an image of
  width W spans u in [-0.5, W - 0.5];
- distortion coefficients in OpenCV's order (k1, k2, p1, p2, k3):
  x'' = x'·(1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x'y' + p2 (r² + 2x'²)
  y'' = y'·(1 + k1 r² + k2 r⁴ + k3 r⁶) + p1 (r² + 2y'²) + 2 p2 x'y'
  u = fx x'' + cx, v = fy y'' + cy, where (x', y') = (X_c/Z_c, Y_c/Z_c) and r² = x'² + y'².

The polynomial folds back beyond some radius: a point far outside the field of view can land inside
the image. `Camera.r_max` is the largest undistorted radius the model maps monotonically onto the
image; `Rig.project` reports points beyond it as not imaged.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import cv2
import numpy as np

DIST_NAMES = ("k1", "k2", "p1", "p2", "k3")
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)


class FoldError(ValueError):
    """The distortion polynomial folds back inside the image: the model is not invertible there."""


@dataclass(frozen=True, eq=False)
class Camera:
    """One calibrated camera: intrinsics, distortion and the tunnel→camera pose."""

    name: str
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: np.ndarray = field(repr=False)  # (5,) k1 k2 p1 p2 k3
    rvec: np.ndarray = field(repr=False)  # (3,) Rodrigues vector of R
    tvec: np.ndarray = field(repr=False)  # (3,) m

    def __post_init__(self) -> None:
        for name, n in (("dist", 5), ("rvec", 3), ("tvec", 3)):
            arr = np.array(getattr(self, name), dtype=np.float64).reshape(n)
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)

    @cached_property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @cached_property
    def R(self) -> np.ndarray:
        return cv2.Rodrigues(self.rvec)[0]

    @cached_property
    def centre(self) -> np.ndarray:
        """The projection centre in the tunnel frame (m)."""
        return -self.R.T @ self.tvec

    @cached_property
    def axis(self) -> np.ndarray:
        """The optical axis (unit vector) in the tunnel frame."""
        return self.R[2].copy()

    @cached_property
    def r_max(self) -> float:
        """The largest undistorted radius whose image lies within the image's corner radius (FoldError if
        the radial polynomial turns back before it reaches the farthest corner)."""
        return radial_limit(self.dist, self.corner_radius())

    def corner_radius(self) -> float:
        """The distorted normalised radius of the image corner farthest from the principal point."""
        du = max(self.cx + 0.5, self.width - 0.5 - self.cx) / self.fx
        dv = max(self.cy + 0.5, self.height - 0.5 - self.cy) / self.fy
        return float(np.hypot(du, dv))


def radial_limit(dist: np.ndarray, rho_corner: float, steps: int = 4000) -> float:
    """The undistorted radius r at which the radial map rho(r) = r(1 + k1 r² + k2 r⁴ + k3 r⁶) reaches
    rho_corner (with 2% headroom), checking that rho rises monotonically up to there."""
    k1, k2, _, _, k3 = np.asarray(dist, float)
    target = 1.02 * rho_corner
    r = np.linspace(0.0, 4.0 * target + 1.0, steps)
    r2 = r * r
    rho = r * (1 + r2 * (k1 + r2 * (k2 + r2 * k3)))
    slope = 1 + r2 * (3 * k1 + r2 * (5 * k2 + r2 * 7 * k3))
    reached = np.flatnonzero(rho >= target)
    folded = np.flatnonzero(slope <= 0)
    if not reached.size or (folded.size and folded[0] <= reached[0]):
        where = f"at r = {r[folded[0]]:.3f}" if folded.size else "anywhere"
        raise FoldError(f"the radial distortion folds back {where} before it reaches the image corner "
                        f"(normalised radius {rho_corner:.3f}): k1, k2, k3 = {k1:g}, {k2:g}, {k3:g}")
    return float(r[reached[0]])


def distort(xy: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Brown–Conrady on normalised coordinates: xy (..., 2), dist (..., 5) broadcasting against xy[..., 0]."""
    x, y = xy[..., 0], xy[..., 1]
    k1, k2, p1, p2, k3 = np.moveaxis(np.asarray(dist, float), -1, 0)
    xx, yy, xy2 = x * x, y * y, 2 * x * y
    r2 = xx + yy
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    out = np.empty(np.broadcast_shapes(xy.shape, np.shape(radial) + (2,)))
    out[..., 0] = x * radial + p1 * xy2 + p2 * (r2 + 2 * xx)
    out[..., 1] = y * radial + p1 * (r2 + 2 * yy) + p2 * xy2
    return out


class Rig:
    """Several cameras stacked for vectorised projection of the same points into every view."""

    def __init__(self, cameras: tuple[Camera, ...] | list[Camera]) -> None:
        self.cameras = tuple(cameras)
        cams = self.cameras
        self.R = np.stack([c.R for c in cams])  # (n, 3, 3)
        self.Rt = self.R.transpose(0, 2, 1).copy()
        self.t = np.stack([c.tvec for c in cams])  # (n, 3)
        self.f = np.array([[c.fx, c.fy] for c in cams])[:, None, :]  # (n, 1, 2)
        self.c = np.array([[c.cx, c.cy] for c in cams])[:, None, :]
        self.dist = np.stack([c.dist for c in cams])[:, None, :]  # (n, 1, 5)
        self.size = np.array([[c.width, c.height] for c in cams], float)[:, None, :]
        self.r2_max = np.array([c.r_max for c in cams])[:, None] ** 2  # (n, 1)
        self.centres = np.stack([c.centre for c in cams])  # (n, 3)

    def __len__(self) -> int:
        return len(self.cameras)

    def project(self, points: np.ndarray, margin_px: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Points (m, 3) in the tunnel frame -> pixels (n, m, 2) and a mask (n, m) of those imaged: in
        front of the camera, within the monotonic part of the lens model and at least margin_px inside
        the image's edges. Pixels of points not imaged are finite but meaningless."""
        pc = points @ self.Rt + self.t[:, None, :]  # (n, m, 3)
        depth = pc[..., 2]
        front = depth > 1e-9
        xy = pc[..., :2] / np.where(front, depth, 1.0)[..., None]
        uv = distort(xy, self.dist) * self.f + self.c
        lo, hi = margin_px - 0.5, self.size - 0.5 - margin_px
        ok = (uv >= lo) & (uv <= hi)
        return uv, front & ok[..., 0] & ok[..., 1] & ((xy * xy).sum(axis=-1) <= self.r2_max)


def project_cv(camera: Camera, points: np.ndarray) -> np.ndarray:
    """OpenCV's cv2.projectPoints of points (m, 3) in the tunnel frame -> pixels (m, 2)."""
    uv, _ = cv2.projectPoints(np.asarray(points, np.float64).reshape(-1, 1, 3), camera.rvec, camera.tvec,
                              camera.K, camera.dist)
    return uv.reshape(-1, 2)


def undistort(camera: Camera, uv: np.ndarray) -> np.ndarray:
    """Pixels (m, 2) -> undistorted normalised coordinates (m, 2) (x', y' = X_c/Z_c, Y_c/Z_c), iterated to
    ~1e-14 so that the round trip is exact to far below a micrometre at the rig's distances."""
    pts = np.asarray(uv, np.float64).reshape(-1, 1, 2)
    out = cv2.undistortPointsIter(pts, camera.K, camera.dist, None, None, _UNDISTORT_CRITERIA)
    return out.reshape(-1, 2)


def rays(camera: Camera, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Back-project pixels (m, 2): the ray origin (the camera centre, (3,)) and unit directions (m, 3) in
    the tunnel frame."""
    xy = undistort(camera, uv)
    d = np.column_stack([xy, np.ones(len(xy))]) @ camera.R  # R.T @ d_c for each row
    return camera.centre, d / np.linalg.norm(d, axis=1, keepdims=True)


def look_at(centre: np.ndarray, target: np.ndarray, up: np.ndarray = (0.0, 1.0, 0.0),
            roll_deg: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """rvec, tvec of a camera at `centre` whose optical axis points at `target`, with `up` (tunnel frame)
    towards the top of the image, then rolled by roll_deg about the optical axis."""
    centre, target, up = (np.asarray(a, float) for a in (centre, target, up))
    z = target - centre
    z /= np.linalg.norm(z)
    x = np.cross(z, up)  # image right, so that image down (y = z × x) is as close to -up as the axis allows
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    a = np.radians(roll_deg)
    x, y = np.cos(a) * x + np.sin(a) * y, -np.sin(a) * x + np.cos(a) * y
    R = np.stack([x, y, z])
    return cv2.Rodrigues(R)[0].ravel(), -R @ centre
