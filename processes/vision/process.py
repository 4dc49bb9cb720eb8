"""The vision process (paper §IV-A): TE shape of the wing in F_B from the five cameras, at their 250 Hz.

Event-driven on the camera frames: each frame is reconstructed as it arrives (undistort, label,
triangulate, fit F_B, displacements); if it falls behind, it reconstructs the newest frame and counts
the ones it skipped, so the shape it reports is never stale by more than a frame. Outputs:
`vision.z` [12] mm (TE displacement at the actuators, + = TE down, relative to the jig zero),
`vision.markers` [15, 3] mm in F_B, `vision.valid` [12], `vision.latency_ms` (exposure to result),
`vision.reproj_px` (mean reprojection error), `vision.zero` [12] mm (the jig zero in use).

Zeroing: `dsim set vision.rezero N` (any new value) averages the next `zero_frames` frames of the
current shape, which must be the jig shape, into the new zero.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from dsim import Process, Var
from processes.cameras.calibration import DEFAULT_PATH, CalibrationError, load
from processes.wing.geometry import N_ACTUATORS as N_STATIONS

from .reconstruct import Reconstructor
from .source import SourceError

N_MARKERS = 15


class Vision(Process):
    rate = None  # paced by the cameras' frames
    # sim: the cameras twin's centroids; natnet: OptiTrack Motive's 3-D markers; opencv: images of generic cameras
    drivers = ("sim", "natnet", "opencv")
    inputs = ()  # the source adds its own
    params = {
        "calibration": str(DEFAULT_PATH),
        "zero": [],  # jig zero: F_B z (mm) of the 12 TE markers in the jig shape; [] = the layout's
        "labelled": True,  # the source's rows are marker ids (the sim's default); false: label the blobs
        "zero_frames": 250,  # frames averaged by a zeroing (1 s)
        "gate_px": 15.0,  # labelling gate around the predicted blob
        "residual_gate_px": 2.0,  # a view whose reprojection residual exceeds this is dropped
        "refine": False,  # nonlinear refinement of the reprojection error after the DLT
        # natnet driver: Motive's full marker id of each layout marker, its data port and multicast group
        # ("" = unicast to this host), the stream's NatNet version, Motive's length unit in mm
        "natnet_ids": list(range(1, N_MARKERS + 1)),
        "natnet_port": 1511,
        "natnet_group": "239.255.42.99",
        "natnet_version": [4, 1],
        "natnet_scale": 1000.0,
        # opencv driver: one cv2.VideoCapture source per camera, in calibration order; blob threshold
        "opencv_sources": [],
        "opencv_threshold": 60.0,
        "source_timeout_s": 1.0,  # no frame from the source for this long: the fault state, until frames come
    }
    outputs = (
        Var("vision.z", shape=(N_STATIONS,), unit="mm", nonfinite=True,
            description="TE displacement at the actuators in F_B, + = TE down; held where invalid"),
        Var("vision.markers", shape=(N_MARKERS, 3), unit="mm", nonfinite=True,
            description="marker positions in F_B; NaN until first seen"),
        Var("vision.valid", "bool", shape=(N_STATIONS,), description="station seen by >= 2 cameras this frame"),
        Var("vision.latency_ms", unit="ms", description="from the exposure to the result"),
        Var("vision.reproj_px", unit="px", nonfinite=True, description="mean reprojection error of the frame"),
        Var("vision.skipped", "int64", unit="frames", description="frames skipped to stay current"),
        Var("vision.zero", shape=(N_STATIONS,), unit="mm", description="the jig zero in use (F_B z of the TE markers)"),
        Var("vision.rezero", "int64", settable=True, description="set to a new value to zero on the jig shape"),
    )

    @classmethod
    def input_patterns(cls, driver: str = "sim") -> tuple[str, ...]:
        return (*cls.inputs, *cls.driver_module(driver).Source.inputs)

    @classmethod
    def check_params(cls, p):
        try:
            load(Path(p["calibration"]).expanduser())
        except (CalibrationError, OSError) as exc:
            raise ValueError(f"calibration: {exc}") from None
        z = p["zero"]
        if z and not (len(z) == N_STATIONS and all(isinstance(v, (int, float)) and abs(v) < 50 for v in z)):
            raise ValueError(f"zero = {z} must be [] or {N_STATIONS} numbers (mm) within ±50")
        if not p["zero_frames"] >= 1:
            raise ValueError(f"zero_frames = {p['zero_frames']} must be >= 1")
        for key in ("gate_px", "residual_gate_px", "natnet_scale", "source_timeout_s"):
            if not p[key] > 0:
                raise ValueError(f"{key} = {p[key]} must be > 0")
        ids = p["natnet_ids"]
        if not (len(set(ids)) == len(ids) == N_MARKERS and all(isinstance(i, int) and i >= 0 for i in ids)):
            raise ValueError(f"natnet_ids = {ids} must be {N_MARKERS} distinct marker ids >= 0")
        if not 0 < p["natnet_port"] < 65536:
            raise ValueError(f"natnet_port = {p['natnet_port']} is not a UDP port")

    def setup(self):
        p = self.p
        self.rec = Reconstructor(load(Path(p["calibration"]).expanduser()), labelled=p["labelled"],
                                 gate_px=p["gate_px"], residual_gate_px=p["residual_gate_px"], refine=p["refine"])
        if p["zero"]:
            self.rec.set_zero(np.asarray(p["zero"], float))
        self.source = self.driver_module(self.driver).Source(self)  # a bad source raises here, named
        self.skipped = 0
        self.zeroing: list[np.ndarray] | None = None
        self.write("vision.zero", self.rec.zero)
        self.write("vision.rezero", 0)
        self._rezero_seq = self.read("vision.rezero").seq

    def run(self):
        heard = time.monotonic()
        while self.running:
            try:
                frames = self.source.frames(timeout=0.1)
            except SourceError as exc:
                self.fault = str(exc)
                self.sleep(0.1)  # tried again ten times a second, not spun on
                continue
            now = time.monotonic()
            if frames:
                self.frames, heard, self.fault = frames, now, ""
                self._timed_step()
            elif now - heard > self.p["source_timeout_s"]:
                self.fault = f"no frames from the {self.driver} source for {now - heard:.1f} s"

    def step(self):
        """Reconstruct the newest frame that arrived; older ones are counted as skipped."""
        self.skipped += len(self.frames) - 1
        t_ns, data = self.frames[-1]
        if self.source.kind == "points":
            r = self.rec.points(data, t_ns * 1e-9)
        else:
            r = self.rec.frame(data, t_ns * 1e-9)
        self._zeroing(r)
        self.bus.write_many({
            "vision.z": r.z, "vision.markers": r.markers_B, "vision.valid": r.valid,
            "vision.reproj_px": r.reproj_px, "vision.skipped": self.skipped,
            "vision.latency_ms": (time.time_ns() - t_ns) * 1e-6}, t_ns)

    def _zeroing(self, r) -> None:
        """Start a zeroing when vision.rezero was set; finish it after zero_frames valid frames."""
        s = self.read("vision.rezero")
        if s.seq != self._rezero_seq:
            self._rezero_seq, self.zeroing = s.seq, []
        if self.zeroing is None or not r.valid.all():
            return
        self.zeroing.append(r.z + self.rec.zero)  # the raw displacement, zero undone
        if len(self.zeroing) >= self.p["zero_frames"]:
            zero = np.mean(self.zeroing, axis=0)
            self.rec.set_zero(zero)
            self.write("vision.zero", zero)
            self.zeroing = None

    def teardown(self):
        if hasattr(self.source, "close"):
            self.source.close()
