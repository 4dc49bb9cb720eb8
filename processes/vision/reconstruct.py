"""One camera frame → the trailing-edge shape in F_B (paper §IV-A, Fig. 8): undistort, label, triangulate,
gate, refine, fit F_B, displacements z at the actuator stations, hold what is not measured.

Pure core: numpy, scipy and OpenCV, no zenoh or dsim. Lengths are in mm throughout (z, markers_B, t_mm,
the F_B residual), reprojection errors in px, times in s.

z_i is the F_B z coordinate of TE marker i minus its zero, the same coordinate in the jig shape (the
layout's, until `set_zero` or `zero_from` calibrates it); +z = TE down = +z_B (markers.py).

Robustness (issue 4): a marker seen by fewer than `min_views` cameras, or rejected by a gate, leaves its
station invalid and the station's last value held, with its age; a camera that sees nothing only takes
its views away; a view whose reprojection residual exceeds `residual_gate_px` is dropped while enough
views remain (a mislabelled blob, an outlier ray); a marker more than `layout_gate_mm` from its layout
position in F_B is rejected (a label swapped in every view); garbage input never raises out of `frame`:
it gives an all-invalid Result with a reason.

Speed: after a sleep, the first call of each numpy function in a frame costs 10–50 µs here (cold
caches), later ones 1–3 µs; so the frame uses few kinds of calls, few calls, and no loop over markers.
Internally the markers are in station order, TE then reference, so that both are slices.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import cv2
import numpy as np

from processes.cameras.calibration import Calibration
from processes.cameras.markers import PIVOT_X_M, tunnel_positions

from .body_frame import BodyFrame, to_body
from .labelling import assign, bootstrap, jig_hypotheses, relabel
from .triangulate import Triangulator, reproject

# cv2.undistortPointsIter's fixed-point iteration: 12 steps reach 1e-11 px anywhere in these images
_UNDISTORT = (cv2.TERM_CRITERIA_COUNT, 12, 0.0)
_EDGE_PX = 1.0  # a centroid this far outside the image is not a blob: garbage, treated as not seen
_sum, _max, _all = np.add.reduce, np.maximum.reduce, np.logical_and.reduce  # without the methods' wrappers


@dataclass(frozen=True, slots=True)
class Result:
    """One reconstructed frame (lengths in mm)."""

    t_s: float
    z: np.ndarray  # (12,) TE displacement at the stations, held where invalid (NaN if never measured)
    valid: np.ndarray  # (12,) bool: z_i measured in this frame
    age_s: np.ndarray  # (12,) time since z_i was measured (0 if valid, inf if never)
    markers_B: np.ndarray  # (15, 3) markers in F_B, NaN where not reconstructed (in F_T: R·markers_B + t_mm)
    views: np.ndarray  # (15,) int: cameras used per marker
    residual_px: np.ndarray  # (15,) reprojection error of each marker's worst view used, NaN if none
    reproj_px: float  # mean reprojection error over all views of the reconstructed markers
    R: np.ndarray  # (3, 3) F_B directions → F_T, NaN if F_B was not found
    t_mm: np.ndarray  # (3,) the F_B origin in F_T
    fb_residual_mm: float  # rms residual of the reference markers in this frame's rigid fit
    labels: np.ndarray  # (5, 15) int: the input row of each marker per camera, -1 where none
    reason: str = ""  # why nothing is valid ("" when something is)


@dataclass(frozen=True, slots=True)
class _Solution:
    """A frame in the internal marker order, mm."""

    X: np.ndarray  # (m, 3) tunnel frame
    e: np.ndarray  # (n, m) px, 0 where unused
    worst: np.ndarray  # (m,) px, the largest of e
    views: np.ndarray  # (m,) float
    ok: np.ndarray  # (m,) reconstructed and through every gate
    B: np.ndarray  # (m, 3) F_B; NaN without F_B
    R: np.ndarray
    t: np.ndarray
    fb_rms: float
    labels: np.ndarray
    reason: str


class Reconstructor:
    """The vision pipeline of one rig: `frame(centroids, t_s)` per camera frame.

    labelled: rows of the input are marker ids (the sim's default), else blobs in any order per camera;
    gate_px: tracking gate of the labelling; min_views: views a marker needs; residual_gate_px: the largest
    reprojection residual a view may keep; refine: Gauss–Newton after the DLT (1.5% lower 3-D error for
    ~40 µs, so off by default); layout_gate_mm: how far a marker may sit from its layout position in F_B;
    fb_gate_mm: the largest rms residual of the F_B fit; tilt_frames, tilt_every, axis_T: the F_B model
    (body_frame.py); bootstrap_alpha_deg, bootstrap_gate_px, pivot_x_m: the search of the first
    labelling; lost_frames: frames without F_B before the labelling starts over."""

    def __init__(self, calibration: Calibration, *, labelled: bool = True, gate_px: float = 15.0,
                 min_views: int = 2, residual_gate_px: float = 2.0, refine: bool = False,
                 layout_gate_mm: float = 25.0, fb_gate_mm: float = 2.0, tilt_frames: int = 200, tilt_every: int = 4,
                 axis_T: tuple[float, float, float] = (0.0, 1.0, 0.0), bootstrap_alpha_deg: float = 25.0,
                 bootstrap_gate_px: float = 40.0, pivot_x_m: float = PIVOT_X_M, lost_frames: int = 25) -> None:
        if min_views < 2:
            raise ValueError(f"min_views = {min_views!r}: triangulation needs at least 2 views")
        rig, layout = calibration.rig, calibration.layout
        self.labelled, self.refine = bool(labelled), bool(refine)
        self.gate_px, self.min_views, self.residual_gate_px = float(gate_px), int(min_views), float(residual_gate_px)
        self.layout_gate_mm, self.fb_gate_mm = float(layout_gate_mm), float(fb_gate_mm)
        self.bootstrap_gate_px, self.lost_frames = float(bootstrap_gate_px), int(lost_frames)
        self.shape = (len(rig), len(layout), 2)
        order = np.concatenate([layout.te, layout.reference])  # internal row → marker id
        self._order = None if (order == np.arange(len(order))).all() else order
        self._unorder = np.argsort(order)
        self.names = tuple(layout.names[i] for i in order)  # internal order
        self._k = len(layout.te)  # TE rows 0..k-1, reference rows k..m-1
        buffer = np.empty((len(rig), len(layout), 1, 2))  # cv2 writes each camera's undistorted points here
        self._xy = buffer.reshape(self.shape)
        self._cams = [(c.K, c.dist, buffer[i]) for i, c in enumerate(rig.cameras)]
        self._per_px = 1.0 / rig.f.mean(axis=2, keepdims=True)  # (n, 1, 1): a pixel in normalised units
        self._rows = order  # the input row of each marker, when the input is labelled
        self._lo, self._hi = -0.5 - _EDGE_PX, rig.size - 0.5 + _EDGE_PX
        self._mid = 0.5 * (rig.size - 1.0)
        self._layout = 1e3 * layout.positions[order]
        # the DLT's prior point, where a marker it cannot triangulate goes: the jig at alpha = 0
        self._tri = Triangulator(rig.R, 1e3 * rig.t, rig.f, 1e3 * tunnel_positions(layout.positions[order], 0.0,
                                                                                    pivot_x_m))
        self._body_frame = BodyFrame(self._layout[self._k:], axis_T, tilt_frames, tilt_every)
        alphas = np.arange(-bootstrap_alpha_deg, bootstrap_alpha_deg + 0.5, 1.0)
        self._hypotheses = 1e3 * jig_hypotheses(layout.positions[order], alphas, pivot_x_m)
        self._zero = self._layout[:self._k, 2].copy()
        self.reset()

    # --- state

    def reset(self) -> None:
        """Forget the tracking, the held values and the running F_B tilt (the zero stays)."""
        self._z_B = np.full(self._k, np.nan)  # F_B z of each TE marker when last measured
        self._t_meas = np.full(self._k, -np.inf)
        self._pred: np.ndarray | None = None  # (m, 3) tunnel frame: where each marker is expected next
        self._body = self._layout.copy()  # (m, 3) last known F_B position of each marker
        self._lost = 0
        self._body_frame.reset()

    @property
    def zero(self) -> np.ndarray:
        """The jig-shape F_B z (mm) of each TE marker that z is measured from, by station."""
        return self._zero.copy()

    def set_zero(self, z_zero: np.ndarray) -> None:
        z = np.array(z_zero, np.float64)
        if z.shape != self._zero.shape or not np.isfinite(z).all():
            raise ValueError(f"the zero must be {self._k} finite values (mm), got {z_zero!r:.80}")
        self._zero = z

    def zero_from(self, frames: Iterable[np.ndarray]) -> np.ndarray:
        """Zero on the jig shape: the mean F_B z of each TE marker over the frames (centroids, the wing in
        its jig shape), set and returned. Raises ValueError if a station is never measured."""
        total, count = np.zeros(self._k), np.zeros(self._k)
        for centroids in frames:
            s = self._measure(centroids)
            if isinstance(s, _Solution):
                ok = s.ok[:self._k]
                total += np.where(ok, s.B[:self._k, 2], 0.0)
                count += ok
        if not count.all():
            raise ValueError(f"zeroing: never measured {', '.join(np.array(self.names)[:self._k][count == 0])}")
        self.set_zero(total / count)
        return self.zero

    # --- one frame

    def frame(self, centroids: np.ndarray, t_s: float) -> Result:
        """Reconstruct one frame of blob centroids (5, 15, 2) px (NaN where no blob) taken at t_s."""
        try:
            t = float(t_s)
        except (TypeError, ValueError):
            t = math.nan
        try:
            return self._result(t, self._measure(centroids) if math.isfinite(t) else f"t_s = {t_s!r:.40} is not a time")
        except Exception as exc:  # noqa: BLE001 - the last guard of a 250 Hz loop: report, never raise
            return self._result(t, f"internal error: {type(exc).__name__}: {exc}")

    def points(self, markers_T: np.ndarray, t_s: float) -> Result:
        """Reconstruct one frame of 3-D markers (15, 3) mm in F_T, rows = marker ids, NaN where not seen:
        a source that triangulates itself (NatNet). F_B, the gates and the holding are those of frame()."""
        try:
            t = float(t_s)
            X = np.asarray(markers_T, dtype=np.float64)
            if X.shape != (self.shape[1], 3):
                return self._result(t, f"markers of shape {X.shape}, expected {(self.shape[1], 3)}")
            if self._order is not None:
                X = X[self._order]
            seen = _all(np.abs(X) < 1e6, axis=1)  # False for NaN, inf and absurd values
            X = np.where(seen[:, None], X, 0.0)
            n, m = self.shape[0], len(X)
            zeros = np.zeros((n, m))  # no views and no residuals: the source does not report them
            return self._result(t, self._fit_body(X, zeros, zeros[0], zeros[0], seen, np.full((n, m), -1)))
        except Exception as exc:  # noqa: BLE001 - as in frame(): report, never raise
            return self._result(math.nan, f"internal error: {type(exc).__name__}: {exc}")

    def _measure(self, centroids: np.ndarray) -> _Solution | str:
        """Everything that does not depend on the time: a solution, or why there is none."""
        c = np.asarray(centroids)
        if c.shape != self.shape:
            return f"centroids of shape {c.shape}, expected {self.shape}"
        if c.dtype.kind not in "fiu":
            return f"centroids of dtype {c.dtype}, expected real numbers"
        c = c.astype(np.float64, copy=False)
        if self.labelled and self._order is not None:
            c = c[:, self._order]
        seen = _all((c >= self._lo) & (c <= self._hi), axis=-1)  # False for NaN, inf and huge values
        if not np.logical_or.reduce(seen, axis=None):
            self._lose()
            return "no blobs"
        uv = np.where(seen[..., None], c, self._mid)[:, :, None, :]
        for (K, dist, out), src in zip(self._cams, uv):
            cv2.undistortPointsIter(src, K, dist, None, None, _UNDISTORT, dst=out)
        xy = self._xy  # valid until the next frame
        if self.labelled:
            return self._solve(xy, seen, np.where(seen, self._rows, -1))
        return self._track(xy, seen)

    def _track(self, xy: np.ndarray, seen: np.ndarray) -> _Solution | str:
        """Label unlabelled blobs: from the prediction, or first from the bootstrap search."""
        if self._pred is None:
            tri = self._tri
            best = bootstrap(xy, seen, self._hypotheses, tri.R, tri.t, self.bootstrap_gate_px * self._per_px)
            s = self._follow(self._label(xy, seen, self._hypotheses[best], self.bootstrap_gate_px))
            if self._pred is None:
                return f"bootstrap: {s.reason}"
        return self._follow(self._label(xy, seen, self._pred, self.gate_px))

    def _label(self, xy: np.ndarray, seen: np.ndarray, pred_T: np.ndarray, gate_px: float) -> _Solution:
        index = assign(reproject(pred_T, self._tri.R, self._tri.t)[0], xy, seen, gate_px * self._per_px)
        return self._solve(*relabel(xy, index), index)

    def _follow(self, s: _Solution) -> _Solution:
        """Update the prediction for the next frame: every marker where F_B puts its last known F_B
        position (this frame's where measured). Without F_B the prediction stays for lost_frames frames
        (the wing moves well under a pixel a frame), then the labelling starts over."""
        if s.fb_rms == s.fb_rms:  # not NaN: F_B was found
            self._body = np.where(s.ok[:, None], s.B, self._body)
            self._pred = self._body @ s.R.T + s.t
            self._lost = 0
        else:
            self._lose()
        return s

    def _lose(self) -> None:
        """A frame without F_B: after lost_frames of them the tracking starts over."""
        self._lost += 1
        if self._lost > self.lost_frames:
            self._pred = None

    def _solve(self, xy: np.ndarray, seen: np.ndarray, labels: np.ndarray) -> _Solution:
        """Triangulate labelled observations, gate, refine, fit F_B."""
        tri, gate = self._tri, self.residual_gate_px
        w = seen * 1.0
        X = tri.dlt(xy, w)
        e = tri.residuals(X, xy, w)
        worst = _max(e, axis=0)
        if _max(worst) > gate:
            X, e, w = tri.reject_outliers(X, e, xy, w, gate, self.min_views)
            worst = _max(e, axis=0)
        if self.refine:
            X = tri.refine(X, xy, w)
            e = tri.residuals(X, xy, w)
            worst = _max(e, axis=0)
        views = _sum(w, axis=0)
        return self._fit_body(X, e, worst, views, (views >= self.min_views) & (worst <= gate), labels)

    def _fit_body(self, X: np.ndarray, e: np.ndarray, worst: np.ndarray, views: np.ndarray, ok: np.ndarray,
                  labels: np.ndarray) -> _Solution:
        """F_B from the reference markers, the markers in F_B, and the layout gate."""
        k = self._k
        if not _all(ok[k:]):
            missing = ", ".join(n for n, good in zip(self.names[k:], ok[k:]) if not good)
            return self._without_fb(X, e, worst, views, labels, f"F_B: {missing} not reconstructed")
        R, t, rms = self._body_frame.fit(X[k:], self.fb_gate_mm)
        if rms > self.fb_gate_mm:
            return self._without_fb(X, e, worst, views, labels, f"F_B: reference residual {rms:.2f} mm")
        B = to_body(X, R, t)
        d = B - self._layout
        ok &= _sum(d * d, axis=1) <= self.layout_gate_mm ** 2
        return _Solution(X, e, worst, views, ok, B, R, t, rms, labels, "" if _max(ok[:k]) else "no TE marker")

    @staticmethod
    def _without_fb(X: np.ndarray, e: np.ndarray, worst: np.ndarray, views: np.ndarray, labels: np.ndarray,
                    reason: str) -> _Solution:
        """Without F_B nothing is valid: no marker has F_B coordinates to check or report."""
        nan = np.full((3, 3), np.nan)
        return _Solution(X, e, worst, views, np.zeros(len(X), bool), np.full_like(X, np.nan), nan, nan[0],
                         math.nan, labels, reason)

    def _result(self, t_s: float, s: _Solution | str) -> Result:
        """Hold and age the stations, and package the frame in marker-id order."""
        n, m, _ = self.shape
        if isinstance(s, str):
            return Result(t_s, self._z_B - self._zero, np.zeros(self._k, bool), t_s - self._t_meas,
                          np.full((m, 3), np.nan), np.zeros(m, np.int64),
                          np.full(m, np.nan), math.nan, np.full((3, 3), np.nan), np.full(3, np.nan), math.nan,
                          np.full((n, m), -1), s)
        ok = s.ok
        valid = ok[:self._k]
        self._z_B = np.where(valid, s.B[:self._k, 2], self._z_B)
        self._t_meas = np.where(valid, t_s, self._t_meas)
        used = _sum(np.where(ok, s.views, 0.0))
        reproj = float(_sum(np.where(ok, s.e, 0.0), axis=None) / used) if used else math.nan
        B = np.where(ok[:, None], s.B, np.nan)
        views, worst, labels = s.views.astype(np.int64), np.where(ok, s.worst, np.nan), s.labels
        if self._order is not None:
            u = self._unorder
            B, views, worst, labels = B[u], views[u], worst[u], labels[:, u]
        return Result(t_s, self._z_B - self._zero, valid, t_s - self._t_meas, B, views, worst, reproj, s.R, s.t,
                      s.fb_rms, labels, s.reason)
