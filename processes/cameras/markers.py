"""The 15 IR markers on the wing: their layout in F_B and where they are in the tunnel frame F_T.

Pure core (numpy only). Frames (processes/wing/geometry.py):
- F_B, the body frame: origin at the root leading edge, x aft along the chord, y spanwise (up, the
  wing stands on the turntable), z normal to the chord towards the pressure side; a positive TE
  displacement z_i moves a TE marker along +z_B.
- F_T, the tunnel frame: x along the flow, y up, z = x × y (towards the pressure side at alpha = 0,
  where the cameras stand). At alpha = 0, F_B = F_T.

The wing turns with the turntable about the vertical axis through the pivot (x_B = PIVOT_X_M, z_B = 0;
the turntable centre, taken at the quarter chord), by the aerodynamic angle alpha: a positive alpha
turns the trailing edge towards +z_T (the flow then meets the pressure side). The vision code never
needs the pivot: it fits F_B to the three reference markers.

Marker ids: 0..11 are the TE markers at the actuator stations (marker i measures z_i), 12..14 the
reference markers on the rigid wing box near the root that define F_B.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from processes.wing.geometry import CHORD_M, N_ACTUATORS, SPAN_M, actuator_y

TE_X_M = 0.95 * CHORD_M  # TE markers sit on the pressure side just ahead of the trailing edge
REFERENCE_B = ((0.05, 0.03, 0.0), (0.25, 0.03, 0.0), (0.05, 0.20, 0.0))  # m, in F_B
PIVOT_X_M = 0.25 * CHORD_M


@dataclass(frozen=True, eq=False)
class Layout:
    """Marker names, jig-shape positions in F_B (m) and, for TE markers, the actuator station (else -1)."""

    names: tuple[str, ...]
    positions: np.ndarray = field(repr=False)  # (m, 3)
    stations: np.ndarray = field(repr=False)  # (m,) int

    def __post_init__(self) -> None:
        pos = np.array(self.positions, np.float64).reshape(len(self.names), 3)
        st = np.array(self.stations, np.int64).reshape(len(self.names))
        pos.flags.writeable = st.flags.writeable = False
        object.__setattr__(self, "positions", pos)
        object.__setattr__(self, "stations", st)

    def __len__(self) -> int:
        return len(self.names)

    @property
    def te(self) -> np.ndarray:
        """Indices of the TE markers, in the order of their stations."""
        idx = np.flatnonzero(self.stations >= 0)
        return idx[np.argsort(self.stations[idx])]

    @property
    def reference(self) -> np.ndarray:
        """Indices of the reference markers."""
        return np.flatnonzero(self.stations < 0)


def default_layout() -> Layout:
    """The rig's layout: 12 TE markers at x = 0.95c on the actuator stations, then 3 reference markers."""
    y = actuator_y()
    te = np.column_stack([np.full(N_ACTUATORS, TE_X_M), y, np.zeros(N_ACTUATORS)])
    names = tuple(f"te{i}" for i in range(N_ACTUATORS)) + tuple(f"ref{i}" for i in range(len(REFERENCE_B)))
    stations = list(range(N_ACTUATORS)) + [-1] * len(REFERENCE_B)
    return Layout(names, np.vstack([te, REFERENCE_B]).round(9), np.array(stations))


def rotation(alpha_deg: float) -> np.ndarray:
    """R (3, 3) taking F_B directions to F_T: x_B = (cos a, 0, sin a), z_B = (-sin a, 0, cos a) in F_T."""
    a = np.radians(alpha_deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def body_positions(layout: Layout, z_mm: np.ndarray, normal_m: np.ndarray | None = None) -> np.ndarray:
    """Marker positions (m, 3) in F_B: TE marker of station i moved by z_i (mm) along z_B, and every marker
    by normal_m (m,) metres more (vibration), if given."""
    pos = layout.positions.copy()
    te = layout.stations >= 0
    pos[te, 2] += 1e-3 * np.asarray(z_mm, float)[layout.stations[te]]
    if normal_m is not None:
        pos[:, 2] += normal_m
    return pos


def tunnel_positions(body: np.ndarray, alpha_deg: float, pivot_x: float = PIVOT_X_M) -> np.ndarray:
    """Positions (m, 3) in F_B -> F_T for the wing turned by alpha about the vertical axis through the pivot."""
    pivot = np.array([pivot_x, 0.0, 0.0])
    return (body - pivot) @ rotation(alpha_deg).T + pivot


def bending_mode(y: np.ndarray, span: float = SPAN_M) -> np.ndarray:
    """First bending mode shape of the cantilevered wing, 0 at the root, 1 at the tip (a (y/span)² fit)."""
    return (np.asarray(y, float) / span) ** 2


class Vibration:
    """Random vibration of the wing in its first bending mode, along z_B.

    The tip displacement is a narrow-band process q(t) = a(t) cos(wt) + b(t) sin(wt) whose quadrature
    amplitudes a, b are independent Ornstein–Uhlenbeck processes of rms `rms_m` and correlation time
    `tau_s` (a lightly damped mode: damping ratio ~ 1/(w tau)), so q has rms `rms_m` exactly."""

    def __init__(self, rms_m: float, freq_hz: float, seed: int, tau_s: float = 1.0) -> None:
        self.rms = float(rms_m)
        self.w = 2 * np.pi * float(freq_hz)
        self.tau = float(tau_s)
        self.rng = np.random.default_rng(seed)
        self.ab = self.rms * self.rng.standard_normal(2)  # start in the stationary distribution
        self.t: float | None = None

    def tip(self, t_s: float) -> float:
        """The tip displacement (m) at time t_s (non-decreasing between calls)."""
        if self.rms == 0.0:
            return 0.0
        if self.t is not None and t_s > self.t:
            rho = np.exp(-(t_s - self.t) / self.tau)
            self.ab = rho * self.ab + np.sqrt(1 - rho * rho) * self.rms * self.rng.standard_normal(2)
        self.t = t_s
        return float(self.ab[0] * np.cos(self.w * t_s) + self.ab[1] * np.sin(self.w * t_s))
