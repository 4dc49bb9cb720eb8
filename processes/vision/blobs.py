"""Blob centroids from IR camera images with sub-pixel accuracy: the `opencv` source for generic cameras.

Pure core: numpy and OpenCV (no zenoh, no dsim). A Prime camera in object mode finds its blobs on the
camera and sends only centroids; a generic IR camera sends images, and this does the camera's part:
threshold, `cv2.findContours` for the blobs, then in each blob's bounding box the centroid of the
intensity above the threshold, I - T (weights that fall continuously to zero at the blob's edge, so the
pixels the threshold happens to cut contribute almost nothing and the centroid stays unbiased; the
raw-intensity centroid jumps with every pixel crossing T). Pixel convention as processes/cameras/
projection.py: (0, 0) is the centre of the top-left pixel.

Lower-rate than the object-mode path: findContours alone scans every pixel, ~0.75-2 ms per 2048² image
on this 2-core machine (DESIGN §6; connectedComponentsWithStats ~13-20 ms), ~2-3 ms for this whole
function, so five 2048² images do not fit the 4 ms of a 250 Hz frame in one process; use it for fewer or
smaller images (a region of interest), or below 250 Hz.

Rejected: blobs touching the image border (cut, their centroid would be pulled inwards; the camera twin
reports none closer than 2 px either), blobs outside [min_area, max_area] pixels above the threshold
(hot pixels, noise; reflections, merged markers).
"""

from __future__ import annotations

import cv2
import numpy as np


def blobs(image: np.ndarray, threshold: float, *, min_area: int = 3,
          max_area: int = 5000) -> tuple[np.ndarray, np.ndarray]:
    """Centroids (n, 2) px (u, v) of the blobs of a single-channel 8- or 16-bit image above `threshold`
    (image units), and each blob's weight sum(I - T), sorted by v then u."""
    img = np.asarray(image)
    if img.ndim != 2 or img.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"expected a single-channel uint8 or uint16 image, got {img.dtype} {img.shape}")
    h, w = img.shape
    # a 0/1 mask for 8- and 16-bit alike (numpy's compare is ~2x cv2.compare's speed here)
    mask = (img > threshold).view(np.uint8)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    uv, weight = [], []
    for c in contours:
        x, y, bw, bh = cv2.boundingRect(c)
        if x == 0 or y == 0 or x + bw == w or y + bh == h:
            continue
        # this blob's own pixels: another blob may reach into its bounding box
        own = np.zeros((bh, bw), np.uint8)
        cv2.drawContours(own, [c], 0, 1, cv2.FILLED, offset=(-x, -y))
        wts = (img[y:y + bh, x:x + bw].astype(np.float32) - np.float32(threshold)) * own
        wts = np.maximum(wts, 0.0)
        area = int(np.count_nonzero(wts))
        if not min_area <= area <= max_area:
            continue
        total = float(wts.sum())
        uv.append((x + float(wts.sum(axis=0) @ np.arange(bw)) / total,
                   y + float(wts.sum(axis=1) @ np.arange(bh)) / total))
        weight.append(total)
    if not uv:
        return np.zeros((0, 2)), np.zeros(0)
    uv, weight = np.array(uv), np.array(weight)
    order = np.lexsort((uv[:, 0], uv[:, 1]))
    return uv[order], weight[order]


def centroids(image: np.ndarray, threshold: float, *, min_area: int = 3, max_area: int = 5000) -> np.ndarray:
    """Blob centroids (n, 2) px of one image (see `blobs`)."""
    return blobs(image, threshold, min_area=min_area, max_area=max_area)[0]


def frame_centroids(images, threshold: float, rows: int, *, min_area: int = 3, max_area: int = 5000) -> np.ndarray:
    """One frame of several cameras in the layout of `cameras.centroids` with unlabelled rows: (cameras,
    rows, 2) px, each camera's blobs first, NaN rows after; with more blobs than rows the `rows`
    brightest are kept (spurious reflections are usually the faint ones)."""
    out = np.full((len(images), rows, 2), np.nan)
    for i, img in enumerate(images):
        uv, weight = blobs(img, threshold, min_area=min_area, max_area=max_area)
        if len(uv) > rows:
            uv = uv[np.sort(np.argsort(-weight, kind="stable")[:rows])]
        out[i, :len(uv)] = uv
    return out
