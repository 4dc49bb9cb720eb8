"""The vision process's `sim` source: the cameras twin's centroid frames, as they arrive on the bus.

Not ground truth: `cameras.centroids` is what a real object-mode camera system delivers (2-D blob
centroids per camera), so this source is the same code path a real OptiTrack rig in object mode uses.
"""

from __future__ import annotations

import numpy as np

FRAMES = "cameras.centroids"


class Source:
    """`frames(timeout)` -> the frames (t_ns, centroids (5, 15, 2)) that arrived since the last call,
    waiting up to `timeout` s for one if none has."""

    inputs = (FRAMES,)
    kind = "centroids"

    def __init__(self, proc) -> None:
        self.proc = proc
        self.seq = None

    def frames(self, timeout: float) -> list[tuple[int, np.ndarray]]:
        got = self.proc.take(FRAMES)
        if not got and self.proc.wait(FRAMES, newer_than=self.seq, timeout=timeout) is not None:
            got = self.proc.take(FRAMES)
        if got:
            self.seq = got[-1].seq
        return [(s.t_ns, s.value) for s in got]
