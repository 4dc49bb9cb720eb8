"""The camera twin (the `sim` driver): the wing's true shape and angle imaged by the calibrated cameras.

The only module of processes/cameras that touches the ground truth (`truth.z`, `truth.alpha`); it reads
them through the `value` function the process hands it, so it imports neither zenoh nor dsim.

What a Prime camera in object mode delivers per frame is a list of 2-D blob centroids. The twin gives,
per camera, the centroids of the markers it sees, with white Gaussian noise on each coordinate, random
dropouts (a marker lost in one camera for one frame), nothing for markers outside the image, behind the
camera or whose LED faces away from the camera by more than its half angle; the wing vibrates in its
first bending mode.

Rows are labelled by default (row j = marker j, NaN where not seen): the real cameras do not label
blobs, but the vision issue can add a labelling step and test it with `labelled=False`, where each
camera's blobs come in a random order, seen blobs first, NaN rows after.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from .calibration import Calibration
from .markers import Vibration, bending_mode, body_positions, rotation, tunnel_positions

TRUTH_INPUTS = ("truth.z", "truth.alpha")  # TE displacements [12] mm, aerodynamic angle deg
MARGIN_PX = 2.0  # a blob this close to the image edge is cut and not reported
TIP_STEP_M = 1e-4  # finite step for the vibration's pixel derivative
Z_STEP_MM = 0.01  # finite step for the TE displacements' pixel derivative
Z_LINEAR_MM = 0.5  # how far the shape may move from the linearisation point before it is renewed


class CameraTwin:
    """Images the markers for a given shape z (mm) and alpha (deg): `frame()` with noise, dropouts and
    vibration; `ideal()` without them."""

    def __init__(self, calibration: Calibration, *, noise_px: float = 0.05, dropout: float = 0.005,
                 vibration_mm: float = 0.0, vibration_hz: float = 8.0, led_half_angle_deg: float = 60.0,
                 labelled: bool = True, seed: int = 1) -> None:
        self.cal = calibration
        self.rig = calibration.rig
        self.layout = calibration.layout
        self.noise = float(noise_px)
        self.dropout = float(dropout)
        self.cos_half = float(np.cos(np.radians(led_half_angle_deg)))
        self.labelled = bool(labelled)
        seeds = np.random.SeedSequence(seed).spawn(2)
        self.rng = np.random.default_rng(seeds[0])
        self.vibration = Vibration(1e-3 * vibration_mm, vibration_hz, seed=seeds[1])
        self.mode = bending_mode(self.layout.positions[:, 1])
        self.n_z = int(self.layout.stations.max()) + 1
        self._cache = None
        self._moves = self.layout.stations >= 0  # markers that move with a station's z (the TE ones)
        self._station = np.where(self._moves, self.layout.stations, 0)  # each marker's station

    @property
    def shape(self) -> tuple[int, int, int]:
        return len(self.rig), len(self.layout), 2

    def points(self, z_mm: np.ndarray, alpha_deg: float, tip_m: float = 0.0) -> np.ndarray:
        """The markers (m, 3) in the tunnel frame."""
        z = np.asarray(z_mm, float)
        if z.shape != (self.n_z,):
            raise ValueError(f"truth.z has shape {z.shape}, expected ({self.n_z},)")
        return tunnel_positions(body_positions(self.layout, z, tip_m * self.mode), alpha_deg)

    def seen(self, points: np.ndarray, alpha_deg: float) -> tuple[np.ndarray, np.ndarray]:
        """Noise-free pixels (n, m, 2) and the mask (n, m) of the markers each camera images."""
        uv, mask = self.rig.project(points, MARGIN_PX)
        normal = rotation(alpha_deg)[:, 2]  # z_B in F_T: the LEDs face the pressure side
        to_cam = self.rig.centres[:, None, :] - points[None, :, :]
        facing = to_cam @ normal >= self.cos_half * np.sqrt((to_cam * to_cam).sum(axis=-1))
        return uv, mask & facing

    def ideal(self, z_mm: np.ndarray, alpha_deg: float) -> np.ndarray:
        """Centroids (n, m, 2) without noise, dropouts or vibration, labelled; NaN where not imaged."""
        uv, mask = self.seen(self.points(z_mm, alpha_deg), alpha_deg)
        return np.where(mask[..., None], uv, np.nan)

    def frame(self, z_mm: np.ndarray, alpha_deg: float, t_s: float) -> np.ndarray:
        """One exposure at camera time t_s: centroids (n, m, 2) px, NaN where a marker is not reported."""
        z = np.asarray(z_mm, float)
        uv0, mask, dtip, dz, z0 = self._geometry(z, alpha_deg)
        uv = uv0 + dtip * self.vibration.tip(t_s) + dz * (z - z0)[self._station][None, :, None]
        if self.noise:
            uv = uv + self.noise * self.rng.standard_normal(uv.shape)
        if self.dropout:
            mask = mask & (self.rng.random(mask.shape) >= self.dropout)
        out = np.where(mask[..., None], uv, np.nan)
        if self.labelled:
            return out
        order = np.argsort(np.where(mask, self.rng.random(mask.shape), 2.0), axis=1)
        return np.take_along_axis(out, order[..., None], axis=1)

    def _geometry(self, z: np.ndarray, alpha_deg: float):
        """Pixels and mask of the still wing at a linearisation point, with their derivatives by the
        vibration's tip displacement and by each TE displacement.

        Recomputed only when the angle moves or the shape leaves a ±Z_LINEAR_MM box around the point
        (most frames neither happens, even with the shape under control); both enter linearly, exact to
        ~1e-5 px (the markers move along straight lines in F_B)."""
        c = self._cache
        if c is None or c[1] != alpha_deg or np.max(np.abs(z - c[0])) > Z_LINEAR_MM:
            p0 = self.points(z, alpha_deg)
            uv0, mask = self.seen(p0, alpha_deg)
            uv_tip, _ = self.rig.project(self.points(z, alpha_deg, TIP_STEP_M), MARGIN_PX)
            uv_z, _ = self.rig.project(self.points(z + Z_STEP_MM, alpha_deg), MARGIN_PX)
            # each TE marker moves with its own station only; the reference markers do not move with z
            dz = np.where(self._moves[None, :, None], (uv_z - uv0) / Z_STEP_MM, 0.0)
            c = self._cache = (z.copy(), alpha_deg, (uv0, mask, (uv_tip - uv0) / TIP_STEP_M, dz, z.copy()))
        return c[2]


class SimSource:
    """The sim driver's frame source: reads the ground truth through `value(name, default)` and images it.

    Before the twins of the servos and the turntable write anything, the wing is in its jig shape
    (z = 0) at alpha = 0."""

    def __init__(self, twin: CameraTwin, value: Callable[[str, Any], Any]) -> None:
        self.twin = twin
        self.value = value
        self.z0 = np.zeros(twin.n_z)

    def grab(self, t_s: float) -> np.ndarray:
        z_name, alpha_name = TRUTH_INPUTS
        return self.twin.frame(self.value(z_name, self.z0), float(self.value(alpha_name, 0.0)), t_s)
