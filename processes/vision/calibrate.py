"""Extrinsic calibration of the cameras from a wand sequence (bundle adjustment), and the jig zero.

Pure core: numpy, scipy and OpenCV (no zenoh, no dsim). What OptiTrack's "wanding" does (paper §IV-A:
"Multicamera calibration was performed by a wanding process, resulting in an average calibration error
of 0.25 mm for all cameras"): a rigid wand with 2 or 3 markers at known spacings along a line is waved
through the measurement volume; every camera records the markers' centroids. A bundle adjustment
(`scipy.optimize.least_squares`, Triggs et al., "Bundle Adjustment — A Modern Synthesis", 2000) then
solves for all camera poses and, per frame, the wand's pose, minimising the reprojection error.

- Unknowns: per camera the pose (a rotation increment on the starting rotation, and tvec), optionally
  fx, fy, cx, cy, k1, k2 (the rest of the lens model stays as in the file); per frame the wand's first
  marker position and its direction (5 dof: the wand is rigid and straight, so its markers' spacing is
  built in, not a soft penalty).
- Gauge (7 dof of a similarity): the scale is the wand's length; the held camera (camera 0 by default)
  keeps its pose, which fixes the rest. A ground step (`place_frame`) then moves every pose rigidly so
  that known points (an L-frame, or the wing's markers in their jig shape at alpha = 0, where F_B = F_T)
  triangulate onto their tunnel-frame positions, as Motive's ground-plane step does after wanding.
- Start: the current calibration's poses, or (init="essential") pairwise essential matrices
  (`cv2.findEssentialMat` + `cv2.recoverPose`, Nistér's five-point algorithm) chained from the held camera,
  scaled by the wand.
- Speed: each residual depends on one camera and one frame, so the Jacobian is sparse; `jac_sparsity`
  lets scipy difference it in 6 evaluations per free camera + 5 (29 for five cameras) instead of one per
  unknown, and LSMR solves the steps.
- Outliers (a mislabelled or merged blob): see `calibrate`.

Measured (tools/calibrate_cameras.py --simulate: 600 frames, 0.05 px noise, every camera started 5 mm
and 1 deg off): poses within ~0.15 mm and ~0.004 deg, mean 3-D error ~0.055 mm, reprojection RMS
~0.045 px, ~0.3-0.6 s on this 2-core machine.

Report (`Report`): the reprojection RMS (px) of the adjustment; the mean 3-D error in mm, as Motive
reports it: each wand marker triangulated freely (without the wand constraint) by least squares over its
rays, and the mean distance of the rays from that point; the wand length error of those free points.

Also the jig zeroing's data side, `jig_zero`: the per-station mean and spread of the TE markers' z_B over
frames of the wing held in its jig shape.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import cv2
import numpy as np
import scipy.sparse
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from processes.cameras.calibration import Calibration
from processes.cameras.projection import Camera, distort, undistort
from processes.cameras.sim import MARGIN_PX, CameraTwin

WAND_M = (0.0, 0.15, 0.5)  # like OptiTrack's CW-500: 500 mm, the middle marker off-centre
# The volume the wing sweeps (F_T, m), with a margin: where the wand is waved in `simulate_wand`.
VOLUME_M = ((-0.2, 0.5), (0.0, 1.8), (-0.2, 0.3))
INTRINSICS = ("fx", "fy", "cx", "cy", "k1", "k2")  # refined with refine_intrinsics=True
MIN_FRAMES_PER_CAMERA = 20  # fewer wand frames seen by a camera leave its pose poorly determined
MIN_PAIR_POINTS = 15  # common points for an essential matrix (the five-point RANSAC wants many more than 5)


class WandError(ValueError):
    """The wand sequence cannot be used; the message names the file and the field."""


@dataclass(frozen=True, eq=False)
class Wand:
    """A recorded wand sequence, and optionally a ground reference that places the tunnel frame.

    uv: (frames, cameras, markers, 2) px, labelled (row k is wand marker k), NaN where not seen;
    offsets_m: (markers,) the markers' positions along the wand (m), e.g. (0, 0.15, 0.5);
    ground_uv: (cameras, points, 2) px of static points at known tunnel-frame positions ground_m (points, 3)."""

    uv: np.ndarray
    offsets_m: np.ndarray
    ground_uv: np.ndarray | None = None
    ground_m: np.ndarray | None = None
    source: str = "<wand>"

    @property
    def length_m(self) -> float:
        return float(self.offsets_m[-1] - self.offsets_m[0])


@dataclass(frozen=True)
class Report:
    """What a calibration achieved (lengths in mm)."""

    rms_px: float  # reprojection RMS per coordinate of the adjustment, over the observations kept
    camera_rms_px: tuple[float, ...]
    mean_3d_error_mm: float  # mean distance of the rays from their freely triangulated marker
    wand_error_mm: dict  # free-triangulation wand length minus the true length: mean, std, rms, max_abs
    frames: int  # wand frames used
    observations: int  # marker centroids used
    outliers: int  # centroids dropped as further than outlier_px from their reprojection
    ground_rms_mm: float | None  # residual of the ground step, None without one
    gauge: str
    nfev: int
    time_s: float

    def as_dict(self) -> dict:
        return asdict(self)


# --- wand files

def _field(data, key: str, source: str, ndim: int, last: int | None) -> np.ndarray:
    if key not in data:
        raise WandError(f"{source}: {key}: missing")
    try:
        arr = data[key]
    except (OSError, ValueError, EOFError) as exc:  # a pickled member, a damaged archive
        raise WandError(f"{source}: {key}: cannot be read: {exc}") from None
    if arr.dtype.kind not in "fiu" or arr.ndim != ndim or (last is not None and arr.shape[-1] != last):
        want = f"{ndim}-d numbers" + (f" with a last axis of {last}" if last else "")
        raise WandError(f"{source}: {key}: expected {want}, got shape {arr.shape} of {arr.dtype}")
    return np.asarray(arr, np.float64)


def check_wand(wand: Wand, n_cameras: int) -> Wand:
    """Validate shapes and values against a rig of n_cameras; WandError names the field."""
    src, uv, off = wand.source, wand.uv, wand.offsets_m
    if uv.ndim != 4 or uv.shape[1] != n_cameras or uv.shape[3] != 2:
        raise WandError(f"{src}: centroids: expected (frames, {n_cameras} cameras, markers, 2), got {uv.shape}")
    if off.shape != (uv.shape[2],) or not 2 <= len(off) <= 3:
        raise WandError(f"{src}: wand_m: expected 2 or 3 marker positions along the wand, one per centroid "
                        f"row ({uv.shape[2]}), got {off.tolist()}")
    if not np.all(np.isfinite(off)) or np.any(np.diff(off) <= 0) or off[-1] - off[0] < 0.05:
        raise WandError(f"{src}: wand_m: expected increasing positions (m) spanning at least 5 cm, "
                        f"got {off.tolist()}")
    if np.isinf(uv).any():
        raise WandError(f"{src}: centroids: infinite values (use NaN for a marker not seen)")
    if (wand.ground_uv is None) != (wand.ground_m is None):
        raise WandError(f"{src}: ground_centroids and ground_m come together (one is missing)")
    if wand.ground_uv is not None:
        g, gm = wand.ground_uv, wand.ground_m
        if g.shape[0] != n_cameras or gm.shape != (g.shape[1], 3) or g.shape[1] < 3 or not np.isfinite(gm).all():
            raise WandError(f"{src}: ground_centroids {g.shape} / ground_m {gm.shape}: expected ({n_cameras}, "
                            "m, 2) and finite (m, 3) with m >= 3 points")
    return wand


def load_wand(path: str | Path, n_cameras: int) -> Wand:
    """Read a wand sequence (.npz: centroids, wand_m; optional ground_centroids, ground_m)."""
    src = str(path)
    try:
        data = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:  # missing, not numpy's, truncated, pickled
        raise WandError(f"{src}: not a readable .npz wand file: {exc}") from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise WandError(f"{src}: a single .npy array, not an .npz archive of named arrays")
    with data:
        uv = _field(data, "centroids", src, 4, 2)
        off = _field(data, "wand_m", src, 1, None)
        g_uv = _field(data, "ground_centroids", src, 3, 2) if "ground_centroids" in data else None
        g_m = _field(data, "ground_m", src, 2, 3) if "ground_m" in data else None
    return check_wand(Wand(uv, off, g_uv, g_m, src), n_cameras)


def save_wand(wand: Wand, path: str | Path) -> None:
    extra = {} if wand.ground_uv is None else {"ground_centroids": wand.ground_uv, "ground_m": wand.ground_m}
    with open(path, "wb") as f:  # a file object: np.savez would append .npz to a name without it
        np.savez_compressed(f, centroids=wand.uv, wand_m=wand.offsets_m, **extra)


# --- simulation

def simulate_wand(cal: Calibration, frames: int, *, noise_px: float, seed: int, offsets_m=WAND_M,
                  ground_exposures: int = 50) -> tuple[Wand, np.ndarray]:
    """A wand waved through VOLUME_M, imaged by the calibration's cameras (the twin's projection and edge
    margin) with white centroid noise; the ground reference is the wing at alpha = 0 in its jig shape
    (F_B = F_T there) as the camera twin images it, averaged over ground_exposures frames.
    Returns the sequence and the true marker positions (frames, markers, 3)."""
    rng = np.random.default_rng(seed)
    off = np.asarray(offsets_m, float)
    lo, hi = np.array(VOLUME_M).T
    centre = rng.uniform(lo, hi, (frames, 3))
    d = rng.standard_normal((frames, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    pts = centre[:, None, :] + (off - off.mean())[None, :, None] * d[:, None, :]  # (F, K, 3)
    uv, seen = cal.rig.project(pts.reshape(-1, 3), MARGIN_PX)
    uv = uv + noise_px * rng.standard_normal(uv.shape)
    uv = np.where(seen[..., None], uv, np.nan).reshape(len(cal.cameras), frames, len(off), 2).transpose(1, 0, 2, 3)
    twin = CameraTwin(cal, noise_px=noise_px, dropout=0.0, seed=seed)
    z0 = np.zeros(twin.n_z)
    # without dropouts every exposure sees the same markers: NaN (unseen) stays NaN in the plain mean
    ground = np.mean([twin.frame(z0, 0.0, i / 250.0) for i in range(ground_exposures)], axis=0)
    return Wand(uv, off, ground, cal.layout.positions.copy(), "<simulated>"), pts


def perturb(cameras: tuple[Camera, ...], mm: float, deg: float, seed: int) -> tuple[Camera, ...]:
    """Each camera's centre moved by `mm` and its orientation turned by `deg`, in random directions."""
    rng = np.random.default_rng(seed)
    out = []
    for cam in cameras:
        axis, shift = rng.standard_normal(3), rng.standard_normal(3)
        dR = Rotation.from_rotvec(np.radians(deg) * axis / np.linalg.norm(axis)).as_matrix()
        R = dR @ cam.R
        centre = cam.centre + 1e-3 * mm * shift / np.linalg.norm(shift)
        out.append(_posed(cam, R, -R @ centre))
    return tuple(out)


def pose_errors(cameras, truth) -> tuple[np.ndarray, np.ndarray]:
    """Per camera: the centre's distance from the true centre (mm) and the rotation angle between them (deg)."""
    centre = np.array([1e3 * np.linalg.norm(a.centre - b.centre) for a, b in zip(cameras, truth)])
    angle = np.array([np.degrees(Rotation.from_matrix(a.R @ b.R.T).magnitude()) for a, b in zip(cameras, truth)])
    return centre, angle


# --- geometry helpers

def _posed(cam: Camera, R: np.ndarray, t: np.ndarray) -> Camera:
    return replace(cam, rvec=cv2.Rodrigues(np.asarray(R, float))[0].ravel(), tvec=np.asarray(t, float))


def intersect_rays(cameras, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares intersection of the rays of uv (cameras, points, 2) (NaN = not seen): points (points, 3),
    NaN where fewer than 2 cameras see a point, and each ray's distance from its point (cameras, points), m."""
    n_cam, n_pts = uv.shape[:2]
    seen = np.isfinite(uv).all(axis=-1)
    origins = np.stack([c.centre for c in cameras])  # (C, 3)
    dirs = np.zeros((n_cam, n_pts, 3))
    for i, cam in enumerate(cameras):
        if seen[i].any():
            xy = undistort(cam, uv[i, seen[i]])
            d = np.column_stack([xy, np.ones(len(xy))]) @ cam.R
            dirs[i, seen[i]] = d / np.linalg.norm(d, axis=1, keepdims=True)
    proj = np.eye(3) - dirs[..., :, None] * dirs[..., None, :]  # (C, P, 3, 3): onto each ray's normal plane
    proj[~seen] = 0.0  # a ray not seen adds nothing
    A = proj.sum(axis=0)
    b = np.einsum("cpij,cj->pi", proj, origins)
    ok = seen.sum(axis=0) >= 2
    pts = np.full((n_pts, 3), np.nan)
    pts[ok] = np.linalg.solve(A[ok], b[ok][..., None])[..., 0]
    off = pts[None, :, :] - origins[:, None, :]
    dist = np.linalg.norm(np.einsum("cpij,cpj->cpi", proj, off), axis=-1)
    return pts, np.where(seen & ok, dist, np.nan)


def intersect_wand(cameras, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """intersect_rays for a wand sequence uv (frames, cameras, markers, 2): points (frames, markers, 3) and
    ray distances (frames, cameras, markers)."""
    F, C, K, _ = uv.shape
    pts, dist = intersect_rays(cameras, uv.transpose(1, 0, 2, 3).reshape(C, F * K, 2))
    return pts.reshape(F, K, 3), dist.reshape(C, F, K).transpose(1, 0, 2)


def place_frame(cameras, ground_uv: np.ndarray, ground_m: np.ndarray) -> tuple[tuple[Camera, ...], float]:
    """Move all poses rigidly (no scale: the wand gave it) so that the ground points triangulate onto their
    known tunnel-frame positions (Kabsch/Umeyama); returns the cameras and the fit's RMS residual (m)."""
    pts, _ = intersect_rays(cameras, ground_uv)
    ok = np.isfinite(pts).all(axis=1)
    if ok.sum() < 3:
        raise WandError(f"ground reference: only {ok.sum()} of {len(pts)} points seen by two cameras (need 3)")
    P, Q = pts[ok], np.asarray(ground_m, float)[ok]
    pc, qc = P.mean(axis=0), Q.mean(axis=0)
    U, _, Vt = np.linalg.svd((Q - qc).T @ (P - pc))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt  # X_T = R X + t
    t = qc - R @ pc
    rms = float(np.sqrt(np.mean(np.sum((P @ R.T + t - Q) ** 2, axis=1))))
    moved = []
    for cam in cameras:  # X_c = R_c X + t_c = R_c R^T (X_T - t) + t_c
        Rc = cam.R @ R.T
        moved.append(_posed(cam, Rc, cam.tvec - Rc @ t))
    return tuple(moved), rms


def _orthonormal(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (n, 3) completing each row of d to an orthonormal basis."""
    helper = np.where(np.abs(d[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    e1 = np.cross(d, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return e1, np.cross(d, e1)


# --- initial poses from essential matrices

def _relative_pose(ca: Camera, cb: Camera, uv_a: np.ndarray, uv_b: np.ndarray, pairs: np.ndarray,
                   length: float) -> tuple[np.ndarray, np.ndarray]:
    """R, t with X_b = R X_a + t (camera frames) from common points; pairs (n, 2) index the wand's end
    markers among them for the scale."""
    xa, xb = undistort(ca, uv_a), undistort(cb, uv_b)
    # threshold in normalised units: ~1 px at f ~ 2000 px
    E, mask = cv2.findEssentialMat(xa, xb, np.eye(3), cv2.RANSAC, 0.9999, 5e-4)
    if E is None:
        raise WandError(f"essential matrix {ca.name}-{cb.name}: no solution from {len(xa)} common points")
    _, R, t, _ = cv2.recoverPose(E[:3], xa, xb, np.eye(3), mask=mask)  # the best of stacked solutions
    X = cv2.triangulatePoints(np.hstack([np.eye(3), np.zeros((3, 1))]), np.hstack([R, t]), xa.T, xb.T)
    X = (X[:3] / X[3]).T
    lengths = np.linalg.norm(X[pairs[:, 1]] - X[pairs[:, 0]], axis=1)
    return R, length / np.median(lengths) * t.ravel()


def essential_init(cameras, wand: Wand, hold: int) -> tuple[Camera, ...]:
    """Poses chained from the held camera along the pairs with the most common points (a greedy spanning
    tree), each relative pose from its essential matrix and scaled by the wand's length."""
    seen = np.isfinite(wand.uv).all(axis=-1)  # (F, C, K)
    ends = seen[:, :, [0, -1]].all(axis=-1)  # (F, C): both end markers seen
    R = {hold: cameras[hold].R}
    t = {hold: cameras[hold].tvec}
    while len(R) < len(cameras):
        a, b = max(((a, b) for a in R for b in range(len(cameras)) if b not in R),
                   key=lambda ab: (seen[:, ab[0]] & seen[:, ab[1]]).sum())
        common = seen[:, a] & seen[:, b]
        if common.sum() < MIN_PAIR_POINTS:
            raise WandError(f"{wand.source}: cameras {cameras[a].name} and {cameras[b].name} share only "
                            f"{common.sum()} wand points (need {MIN_PAIR_POINTS}) for the essential-matrix start")
        index = np.cumsum(common.ravel()).reshape(common.shape) - 1  # position of (f, k) among the common points
        both = ends[:, a] & ends[:, b]
        pairs = np.column_stack([index[both, 0], index[both, -1]])
        if not len(pairs):
            raise WandError(f"{wand.source}: no frame with the whole wand in {cameras[a].name} and "
                            f"{cameras[b].name}: the essential-matrix start cannot be scaled")
        Rr, tr = _relative_pose(cameras[a], cameras[b], wand.uv[:, a][common], wand.uv[:, b][common],
                                pairs, wand.length_m)
        R[b], t[b] = Rr @ R[a], Rr @ t[a] + tr
    return tuple(_posed(c, R[i], t[i]) for i, c in enumerate(cameras))


# --- the bundle adjustment

class _Problem:
    """Observations and parameter layout: [free cameras (rotation increment, t) | intrinsics per camera
    (if refined) | per frame (first marker position, 2 direction increments)]."""

    def __init__(self, cameras, wand: Wand, free: list[int], refine_intrinsics: bool) -> None:
        self.cameras = tuple(cameras)
        n_cam = len(cameras)
        seen = np.isfinite(wand.uv).all(axis=-1)  # (F, C, K)
        usable = (seen.sum(axis=1) >= 2).all(axis=1)  # every marker triangulable
        self.frames = np.flatnonzero(usable)
        per_cam = seen[usable].any(axis=2).sum(axis=0)
        weak = [f"{c.name} ({n})" for c, n in zip(cameras, per_cam) if n < MIN_FRAMES_PER_CAMERA]
        if weak:
            raise WandError(f"{wand.source}: too few usable wand frames (each marker seen by two cameras) in "
                            f"{', '.join(weak)}: need {MIN_FRAMES_PER_CAMERA} per camera")
        f, c, k = np.nonzero(seen[usable])
        self.fi, self.ci, self.ki = f, c, k
        self.uv = wand.uv[self.frames][f, c, k]
        self.offsets = wand.offsets_m
        self.free = np.array(free, int)
        self.n_intr = len(INTRINSICS) if refine_intrinsics else 0
        self.n_cam_par = 6 * len(self.free) + self.n_intr * n_cam
        self.R0 = np.stack([cam.R for cam in cameras])
        self.t0 = np.stack([cam.tvec for cam in cameras])
        self.intr0 = np.array([[cam.fx, cam.fy, cam.cx, cam.cy, cam.dist[0], cam.dist[1]] for cam in cameras])
        self.dist = np.stack([cam.dist for cam in cameras])
        self.nfev = 0  # of the last solve
        self._init_frames(wand)

    def _init_frames(self, wand: Wand) -> None:
        """Each frame's wand from its freely triangulated markers: a line fit through them."""
        pts, _ = intersect_wand(self.cameras, wand.uv[self.frames])
        d = pts[:, -1] - pts[:, 0]
        self.d0 = d / np.linalg.norm(d, axis=1, keepdims=True)
        self.e1, self.e2 = _orthonormal(self.d0)
        p0 = (pts - self.offsets[None, :, None] * self.d0[:, None, :]).mean(axis=1)
        self.x0 = np.concatenate([np.zeros(6 * len(self.free)), self.intr0.ravel() if self.n_intr else [],
                                  np.column_stack([p0, np.zeros((len(p0), 2))]).ravel()])

    def unpack(self, x: np.ndarray):
        """Rotations (C, 3, 3), translations (C, 3), intrinsics (C, 6), wand marker positions (F, K, 3)."""
        R, t = self.R0.copy(), self.t0.copy()
        cam = x[:6 * len(self.free)].reshape(-1, 6)
        R[self.free] = Rotation.from_rotvec(cam[:, :3]).as_matrix() @ self.R0[self.free]
        t[self.free] = cam[:, 3:] + self.t0[self.free]
        intr = x[6 * len(self.free):self.n_cam_par].reshape(-1, 6) if self.n_intr else self.intr0
        fr = x[self.n_cam_par:].reshape(-1, 5)
        d = self.d0 + fr[:, 3:4] * self.e1 + fr[:, 4:5] * self.e2
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        marks = fr[:, None, :3] + self.offsets[None, :, None] * d[:, None, :]
        return R, t, intr, marks

    def errors(self, x: np.ndarray) -> np.ndarray:
        """Reprojected minus observed centroids (n, 2) px."""
        R, t, intr, marks = self.unpack(x)
        X = marks[self.fi, self.ki]
        ci = self.ci
        Xc = np.einsum("nij,nj->ni", R[ci], X) + t[ci]
        xy = Xc[:, :2] / Xc[:, 2:3]
        dist = self.dist[ci].copy()
        dist[:, :2] = intr[ci, 4:6]
        uv = distort(xy, dist) * intr[ci, 0:2] + intr[ci, 2:4]
        return uv - self.uv

    def residuals(self, x: np.ndarray) -> np.ndarray:
        return self.errors(x).ravel()

    def solve(self, loss: str = "linear", f_scale: float = 1.0) -> np.ndarray:
        """The least-squares parameters; ftol 1e-7 because past the noise floor the finite-differenced,
        LSMR-solved steps only creep."""
        sol = least_squares(self.residuals, self.x0, jac_sparsity=self.sparsity(), method="trf", tr_solver="lsmr",
                            x_scale="jac", loss=loss, f_scale=f_scale, ftol=1e-7, xtol=1e-9, max_nfev=100)
        self.nfev = sol.nfev
        return sol.x

    def sparsity(self) -> scipy.sparse.csr_matrix:
        """Which parameters each residual depends on: its camera's pose and intrinsics, its frame."""
        n = len(self.ci)
        slot = np.full(len(self.cameras), -1)
        slot[self.free] = np.arange(len(self.free))
        cols = [self.n_cam_par + 5 * self.fi[:, None] + np.arange(5)]
        if self.n_intr:
            cols.append(6 * len(self.free) + self.n_intr * self.ci[:, None] + np.arange(self.n_intr))
        cols = np.hstack(cols)
        rows = np.repeat(np.arange(n), cols.shape[1])
        free = np.flatnonzero(slot[self.ci] >= 0)
        rows = np.concatenate([rows, np.repeat(free, 6)])
        cols = np.concatenate([cols.ravel(), (6 * slot[self.ci[free]][:, None] + np.arange(6)).ravel()])
        rows = np.concatenate([2 * rows, 2 * rows + 1])  # residuals are u0 v0 u1 v1 ...
        cols = np.concatenate([cols, cols])
        return scipy.sparse.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(2 * n, len(self.x0)))

    def cameras_at(self, x: np.ndarray) -> tuple[Camera, ...]:
        R, t, intr, _ = self.unpack(x)
        out = []
        for i, cam in enumerate(self.cameras):
            fx, fy, cx, cy, k1, k2 = intr[i]
            dist = np.array([k1, k2, *cam.dist[2:]])
            out.append(_posed(replace(cam, fx=fx, fy=fy, cx=cx, cy=cy, dist=dist), R[i], t[i]))
        return tuple(out)


def wand_errors(cameras, wand: Wand) -> tuple[float, dict]:
    """Mean ray-to-point distance (mm) of the freely triangulated wand markers, and the statistics (mm) of
    their end-to-end length minus the wand's."""
    pts, dist = intersect_wand(cameras, wand.uv)
    err = 1e3 * (np.linalg.norm(pts[:, -1] - pts[:, 0], axis=1) - wand.length_m)
    err = err[np.isfinite(err)]
    stats = {"mean": float(err.mean()), "std": float(err.std()), "rms": float(np.sqrt(np.mean(err ** 2))),
             "max_abs": float(np.abs(err).max()), "frames": len(err)}
    return float(1e3 * np.nanmean(dist)), stats


def calibrate(cameras, wand: Wand, *, hold: int = 0, init: str = "calibration", refine_intrinsics: bool = False,
              outlier_px: float = 2.0) -> tuple[tuple[Camera, ...], Report]:
    """Bundle-adjust the cameras' extrinsics (and optionally INTRINSICS) to a wand sequence; with a ground
    reference in the wand, place the tunnel frame. Returns the new cameras and the report.

    init: "calibration" starts from the given poses, "essential" from essential matrices (only the held
    camera's pose and the intrinsics are used). Outliers (a mislabelled or merged blob): when a centroid
    lies further than outlier_px from its reprojection after the adjustment, the wands alone are re-fitted
    to the adjusted cameras with a robust loss (one outlier drags its whole frame in the plain fit), the
    centroids still further than outlier_px are dropped and the adjustment is repeated. Plain least
    squares converges in a few iterations where a robust loss over everything from a far start crawls."""
    t_start = time.perf_counter()
    cameras = tuple(cameras)
    check_wand(wand, len(cameras))
    if init == "essential":
        cameras = essential_init(cameras, wand, hold)
    elif init != "calibration":
        raise ValueError(f"init: expected 'calibration' or 'essential', got {init!r}")
    free = [i for i in range(len(cameras)) if i != hold]
    prob = _Problem(cameras, wand, free, refine_intrinsics)
    x = prob.solve()
    nfev, outliers = prob.nfev, 0
    if np.hypot(*prob.errors(x).T).max() > outlier_px:
        wands = _Problem(prob.cameras_at(x), wand, [], False)
        bad = np.hypot(*wands.errors(wands.solve("soft_l1", outlier_px / 4)).T) > outlier_px
        uv = wand.uv.copy()
        uv[wands.frames[wands.fi[bad]], wands.ci[bad], wands.ki[bad]] = np.nan
        wand, outliers = replace(wand, uv=uv), int(bad.sum())
        prob = _Problem(wands.cameras, wand, free, refine_intrinsics)
        x = prob.solve()
        nfev += wands.nfev + prob.nfev
    out = prob.cameras_at(x)
    sq = (prob.errors(x) ** 2).sum(axis=1)
    cam_rms = tuple(float(np.sqrt(sq[prob.ci == i].mean() / 2)) for i in range(len(out)))
    gauge, ground_rms = f"{out[hold].name} held, scale from the wand", None
    if wand.ground_uv is not None:
        out, rms_m = place_frame(out, wand.ground_uv, wand.ground_m)
        gauge, ground_rms = f"scale from the wand, tunnel frame from {len(wand.ground_m)} ground points", 1e3 * rms_m
    mean_3d, wand_stats = wand_errors(out, wand)
    report = Report(float(np.sqrt(sq.mean() / 2)), cam_rms, mean_3d, wand_stats, len(prob.frames), len(sq),
                    outliers, ground_rms, gauge, int(nfev), time.perf_counter() - t_start)
    return out, report


# --- jig zeroing

def jig_zero(te_z_frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The jig shape's zero per TE station: te_z_frames (N, stations) z_B values, or (N, stations, 3) F_B
    positions whose z is taken, over N frames of the wing held in its jig shape, NaN where a marker was
    not reconstructed. Returns the mean (the zero) and the sample standard deviation per station, in the
    input's unit; the zero's own uncertainty is std / sqrt(N valid). ValueError if a station has fewer
    than two valid frames (a zero that cannot be checked is no zero)."""
    z = np.asarray(te_z_frames, float)
    if z.ndim == 3 and z.shape[2] == 3:
        z = z[..., 2]
    if z.ndim != 2:
        raise ValueError(f"jig zero: expected (frames, stations) or (frames, stations, 3), got {np.shape(te_z_frames)}")
    valid = np.isfinite(z).sum(axis=0)
    short = np.flatnonzero(valid < 2)
    if short.size:
        raise ValueError(f"jig zero: station(s) {', '.join(map(str, short))} have fewer than 2 valid frames "
                         f"of {len(z)}")
    return np.nanmean(z, axis=0), np.nanstd(z, axis=0, ddof=1)
