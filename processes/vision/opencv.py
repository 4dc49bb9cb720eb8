"""The vision process's `opencv` driver: generic IR cameras read with OpenCV, blobs found in the images.

Each of `opencv_sources` is what cv2.VideoCapture opens: a device index ("0"), a stream URL, or an
image sequence ("cam0_%04d.png", replayed in a loop). Blob extraction (blobs.py) makes unlabelled
centroids, so the reconstructor labels them itself (`labelled: false`). Slower than the object-mode
path: five 2048² images take ~10–15 ms, so this source runs well below 250 Hz (blobs.py). A camera that
gives no image is opened again at each try; meanwhile the process shows its fault state. (A camera that
stops without an error blocks its read for the capture backend's own timeout, V4L2's 10 s.)
"""

from __future__ import annotations

import time

import cv2
import numpy as np

from .blobs import frame_centroids
from .source import SourceError


class Source:
    inputs = ()  # images come from the cameras, not the bus
    kind = "centroids"

    def __init__(self, proc) -> None:
        p = proc.p
        if p["labelled"]:
            raise ValueError("the opencv driver gives unlabelled blobs: set labelled: false")
        self.names = [str(s) for s in p["opencv_sources"]]
        if not self.names:
            raise ValueError("opencv_sources is empty: list one capture (device, URL or image pattern) per camera")
        self.threshold, self.rows = float(p["opencv_threshold"]), int(proc.rec.shape[1])
        self.caps = [self._open(name) for name in self.names]

    @staticmethod
    def _capture(name: str) -> cv2.VideoCapture:
        return cv2.VideoCapture(int(name) if name.isdigit() else name)

    @classmethod
    def _open(cls, name: str) -> cv2.VideoCapture:
        cap = cls._capture(name)
        if not cap.isOpened():
            raise ValueError(f"opencv_sources: cannot open {name!r}")
        return cap

    def _grab(self, k: int) -> np.ndarray:
        ok, img = self.caps[k].read()
        if not ok:  # an image sequence at its end, or a camera gone: open it again (a replay, or a replug)
            self.caps[k].release()
            self.caps[k] = self._capture(self.names[k])
            ok, img = self.caps[k].read()
            if not ok:
                raise SourceError(f"opencv source {self.names[k]!r} gives no images")
        return img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)

    def frames(self, timeout: float) -> list[tuple[int, np.ndarray]]:
        t_ns = time.time_ns()
        images = [self._grab(k) for k in range(len(self.caps))]
        return [(t_ns, frame_centroids(images, self.threshold, self.rows))]

    def close(self) -> None:
        for cap in self.caps:
            cap.release()
