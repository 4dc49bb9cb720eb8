"""Correspondence of unlabelled blobs to marker ids, per camera (the labelling step of the paper's Fig. 8
pipeline, which OptiTrack's engine does internally).

Pure core (numpy + scipy). Everything works in undistorted normalised image coordinates, the pixel gates
divided by each camera's focal length.
- Tracking: each marker's image is predicted from its 3-D position (the previous frame's, or where F_B
  puts its last known F_B position) and blobs are assigned to predictions by minimum total squared
  distance under a pixel gate: each blob to its nearest marker, linear_sum_assignment where two blobs
  claim the same one.
- Bootstrap (no previous frame): the wing can only stand at some alpha on the turntable, so the jig-shape
  layout turned about the known pivot is a one-parameter family of marker sets. The alpha whose images
  best explain the blobs of all cameras together (each blob's distance to its nearest predicted marker,
  clipped at the gate) gives the predictions for a first, wide-gated assignment. The shape (|z| ≤ 12 mm,
  ≤ ~11 px) is left to that gate; triangulating and fitting F_B from it then seeds the tracking.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from processes.cameras.markers import tunnel_positions

from .triangulate import reproject

_FAR = 1e18  # the cost of a pair outside the gate: never chosen while any gated pair remains
_AWAY = 1e6  # where blobs that are not meaningful are put (normalised units: far outside every image)


def _distances(blobs: np.ndarray, blob_ok: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """Distances (n, k, m) between blobs (n, k, 2) and predictions (n, m, 2), normalised image points;
    blobs not blob_ok (n, k) are far from everything. As complex numbers, so that each step is one call
    over contiguous arrays (pairs along a last axis of length 2 are slow to broadcast)."""
    b = np.where(blob_ok[..., None], blobs, _AWAY).view(np.complex128)  # (n, k, 1)
    return np.abs(b - np.ascontiguousarray(pred).view(np.complex128)[:, None, :, 0])


def assign(pred: np.ndarray, blobs: np.ndarray, blob_ok: np.ndarray, gate: np.ndarray) -> np.ndarray:
    """The blob of each marker in each view: (n, m) indices into the blobs' rows, -1 where no blob lies
    within the gate of the marker's predicted image.

    pred (n, m, 2) and blobs (n, k, 2) are normalised image points (a prediction behind a camera is far
    away, as `reproject` puts it), blob_ok (n, k) the blobs that are meaningful, gate (n, 1, 1) the gate
    in normalised units of each camera. When the gated blobs' nearest predictions are all different
    markers, that is the minimum-cost assignment already (each blob at its least distance);
    linear_sum_assignment runs only for the cameras where it is not."""
    dist = _distances(blobs, blob_ok, pred)
    claims = (dist == dist.min(axis=2, keepdims=True)) & (dist <= gate)  # a gated blob wants its nearest marker
    count = claims.sum(axis=1)  # (n, m): blobs that want each marker
    index = np.where(count > 0, claims.argmax(axis=1), -1)
    if count.max() > 1:
        for c in np.flatnonzero(count.max(axis=1) > 1):
            gated = dist[c] <= gate[c]
            rows, cols = linear_sum_assignment(np.where(gated, dist[c] ** 2, _FAR))
            keep = gated[rows, cols]
            index[c] = -1
            index[c, cols[keep]] = rows[keep]
    return index


def relabel(xy: np.ndarray, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Blobs (n, k, 2) reordered into marker rows (n, m, 2) by `assign`'s index, and the mask (n, m) of
    the rows that got a blob (the others hold an arbitrary finite blob)."""
    found = index >= 0
    return xy[np.arange(len(xy))[:, None], index * found], found


def jig_hypotheses(layout_B: np.ndarray, alphas_deg: np.ndarray, pivot_x: float) -> np.ndarray:
    """The jig-shape markers (A, m, 3) in the tunnel frame for each candidate alpha (deg)."""
    return np.stack([tunnel_positions(layout_B, float(a), pivot_x) for a in alphas_deg])


def bootstrap(blobs: np.ndarray, blob_ok: np.ndarray, hypotheses: np.ndarray, R: np.ndarray, t: np.ndarray,
              gate: np.ndarray) -> int:
    """The index of the hypothesis (A, m, 3) (tunnel frame) whose images in the cameras (R, t: tunnel →
    camera, n views) best explain the blobs: the least sum over all blobs of the squared distance to the
    nearest predicted marker image, clipped at the gate (n, 1, 1) (a blob no hypothesis explains, or no
    blob, costs the same in all of them). Distances are in units of each camera's gate, so that every
    camera counts alike."""
    A, m, _ = hypotheses.shape
    p, _ = reproject(hypotheses.reshape(A * m, 3), R, t)
    nearest = _distances(blobs, blob_ok, p).reshape(*blob_ok.shape, A, m).min(axis=-1) / gate  # (n, k, A)
    return int((np.minimum(nearest, 1.0) ** 2).sum(axis=(0, 1)).argmin())
