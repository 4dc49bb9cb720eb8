"""The cameras process: five hardware-synchronised IR cameras at 250 Hz emitting 2-D blob centroids.

Outputs (what a camera system delivers, never the truth):
- `cameras.centroids` stream (5, 15, 2) px: per camera and marker row the blob centroid (u, v), NaN where
  no blob is reported; rows labelled by marker id unless `labelled: false` (see sim.py);
- `cameras.frame` stream: the frame number of the exposure, on the cameras' own 250 Hz clock (a gap
  means frames the process did not deliver);
- `cameras.calibration` state: the calibration file's text, so a consumer on another host has exactly
  the calibration these centroids belong to (`calibration.loads(text)`).

Both streams of one frame are written together with the bus timestamp set to the exposure instant (the
tick of the cameras' clock, as wall-clock ns), not the time of writing: the sample time is what a
consumer needs to stamp its 3-D result and to measure its latency, and the bus already carries one per
sample, so a separate `exposure_t` variable would only duplicate it.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

from dsim import Process, Var

from .calibration import DEFAULT_PATH, CalibrationError, load
from .sim import TRUTH_INPUTS, CameraTwin, SimSource

N_CAMERAS, N_MARKERS = 5, 15


def _calibration_path(p: dict) -> Path:
    return Path(p["calibration"]).expanduser()


class Cameras(Process):
    rate = 250.0
    drivers = ("sim",)
    params = {
        "calibration": str(DEFAULT_PATH),  # the calibration file (relative paths: from the working directory)
        "noise_px": 0.05,  # rms centroid noise per coordinate, white
        "dropout": 0.005,  # probability that a camera misses a marker in one frame
        "vibration_mm": 0.05,  # rms tip displacement of the first bending mode (sim)
        "vibration_hz": 8.0,  # its frequency (sim)
        "led_half_angle_deg": 60.0,  # an LED seen further off its axis than this gives no blob (sim)
        "labelled": True,  # rows are marker ids; false: each camera's blobs in a random order
        "seed": 1,
    }
    outputs = (
        Var("cameras.centroids", shape=(N_CAMERAS, N_MARKERS, 2), unit="px", kind="stream", nonfinite=True,
            description="blob centroids (u, v) per camera and marker, NaN where not seen"),
        Var("cameras.frame", "int64", unit="frames", kind="stream",
            description="frame number on the cameras' clock; the sample time is the exposure"),
        Var("cameras.calibration", "str", description="the calibration file (YAML) the centroids belong to"),
    )
    sim_inputs = TRUTH_INPUTS

    @classmethod
    def check_params(cls, p):
        for key in ("noise_px", "vibration_mm"):
            if not (math.isfinite(p[key]) and p[key] >= 0):
                raise ValueError(f"{key} = {p[key]!r} must be a finite number >= 0")
        if not 0 <= p["dropout"] < 1:
            raise ValueError(f"dropout = {p['dropout']!r} must be a probability in [0, 1)")
        if not (math.isfinite(p["vibration_hz"]) and p["vibration_hz"] > 0):
            raise ValueError(f"vibration_hz = {p['vibration_hz']!r} must be > 0")
        if not 0 < p["led_half_angle_deg"] <= 90:
            raise ValueError(f"led_half_angle_deg = {p['led_half_angle_deg']!r} must be in (0, 90]")
        if not (isinstance(p["seed"], int) and p["seed"] >= 0):
            raise ValueError(f"seed = {p['seed']!r} must be an integer >= 0")
        cls._calibration(p)

    @staticmethod
    def _calibration(p):
        try:
            cal = load(_calibration_path(p))
        except CalibrationError as exc:
            raise ValueError(f"calibration: {exc}") from None
        te, ref = len(cal.layout.te), len(cal.layout.reference)
        if len(cal.cameras) != N_CAMERAS or (te, ref) != (N_MARKERS - 3, 3):
            raise ValueError(f"calibration: {cal.source}: the rig has {N_CAMERAS} cameras, {N_MARKERS - 3} TE and "
                             f"3 reference markers; the file has {len(cal.cameras)} cameras, {te} TE and {ref}")
        return cal

    def setup(self):
        cal = self._calibration(self.p)
        self.write("cameras.calibration", _calibration_path(self.p).read_text())
        twin = CameraTwin(cal, noise_px=self.p["noise_px"], dropout=self.p["dropout"],
                          vibration_mm=self.p["vibration_mm"], vibration_hz=self.p["vibration_hz"],
                          led_half_angle_deg=self.p["led_half_angle_deg"], labelled=self.p["labelled"],
                          seed=self.p["seed"])
        self.source = SimSource(twin, self.value)
        # the cameras' clock: exposure k at perf_counter t0 + k/rate, mapped to wall-clock ns
        self._wall_minus_perf_ns = time.time_ns() - time.perf_counter_ns()
        self._k = 0

    def _exposure(self) -> tuple[int, int]:
        if self.loop is None:  # stepped by hand (tests): the camera clock is the wall clock
            self._k += 1
            return self._k, time.time_ns()
        k = self.loop.k
        return k, self._wall_minus_perf_ns + round((self.loop.t0 + k * self.loop.period) * 1e9)

    def step(self):
        k, t_ns = self._exposure()
        centroids = self.source.grab(k / self.rate_hz)
        self.bus.write_many({"cameras.centroids": centroids, "cameras.frame": k}, t_ns)


PROCESS = Cameras
