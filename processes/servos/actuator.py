"""Servo + linkage + skin twin of the 12 TRIC actuators (paper §II-A, §V-A, §V-C; DESIGN §5).

Chain per actuator: command theta_cmd -> transport delay -> clamp to ±theta_max -> servo (first-order
position response, slew-rate limited) -> servo angle theta -> backlash (play of width `backlash`) ->
linkage angle phi -> z_lin = r·sin(phi) -> skin coupling z = C @ z_lin (TE displacement, mm, + = TE down).
"""

from __future__ import annotations

from collections import deque

import numpy as np


def play(phi: np.ndarray, theta: np.ndarray, band: float) -> np.ndarray:
    """Play (backlash) operator: phi stays until |theta - phi| exceeds band/2, then is dragged along."""
    return np.clip(phi, theta - band / 2, theta + band / 2)


def coupling_matrix(modules: int, kappa: float, kappa_skin: float) -> np.ndarray:
    """C = I - L, L the weighted Laplacian of the chain of 2·modules stations.

    Weight kappa joins the two stations of a module (their common skin panel), kappa_skin the outer
    station of a module to the inner one of the next (through the elastomer segment). Rows sum to 1:
    stations deflecting in unison keep their linkage displacement, stations deflecting in opposite
    directions fight the skin and fall short of it (paper §V-C).
    """
    n = 2 * modules
    w = np.zeros((n, n))
    for i in range(n - 1):
        w[i, i + 1] = w[i + 1, i] = kappa if i % 2 == 0 else kappa_skin
    return np.eye(n) - (np.diag(w.sum(axis=1)) - w)


def displacement(phi: np.ndarray, r_mm: float, coupling: np.ndarray) -> np.ndarray:
    """TE displacement z (mm) of linkage angles phi (deg): the ball-joint linkage, then the skin."""
    return coupling @ (r_mm * np.sin(np.radians(phi)))


class ActuatorArray:
    """The 12 actuators of the wing; `command()` whenever a command arrives, `step(dt)` on every tick."""

    def __init__(self, theta0: np.ndarray, *, delay_s: float, theta_max: float, slew_dps: float, tau_s: float,
                 backlash: float, r_mm: float, kappa: float, kappa_skin: float) -> None:
        self.theta_max = float(theta_max)
        self.theta = np.clip(np.asarray(theta0, float), -self.theta_max, self.theta_max)
        self.phi = self.theta.copy()  # the linkage starts centred in its play
        self.target = self.theta.copy()  # what the servos are driving to (the last delayed command)
        self.last_cmd = self.theta.copy()  # the last valid command received, to fill in NaNs
        self.delay_s, self.slew_dps, self.tau_s, self.backlash, self.r_mm = delay_s, slew_dps, tau_s, backlash, r_mm
        self.coupling = coupling_matrix(len(self.theta) // 2, kappa, kappa_skin)
        self.z = displacement(self.phi, r_mm, self.coupling)
        self.t = 0.0
        self._queue: deque[tuple[float, np.ndarray]] = deque()

    def command(self, theta_cmd: np.ndarray) -> None:
        """Queue a command (deg); it reaches the servos delay_s later. NaN keeps that servo's last command,
        anything else (±inf, 1e9) is clamped to ±theta_max."""
        cmd = np.asarray(theta_cmd, float)
        if cmd.shape != self.theta.shape:
            raise ValueError(f"theta_cmd has shape {cmd.shape}, expected {self.theta.shape}")
        cmd = np.clip(np.where(np.isnan(cmd), self.last_cmd, cmd), -self.theta_max, self.theta_max)
        self.last_cmd = cmd
        self._queue.append((self.t + self.delay_s, cmd))

    def step(self, dt: float) -> np.ndarray:
        """Advance by dt (s); returns the servo angles theta (deg). A command drives the servos from the
        instant it is due, so it shows in the first reading after delay_s (within one tick)."""
        end = self.t + dt
        while self._queue and self._queue[0][0] < end - 1e-12:  # 1e-12: sums of float ticks
            due, cmd = self._queue.popleft()
            self._move(max(0.0, due - self.t))
            self.target = cmd
        self._move(end - self.t)
        self.z = displacement(self.phi, self.r_mm, self.coupling)
        return self.theta.copy()

    def _move(self, h: float) -> None:
        """Drive theta toward the target for h seconds; the linkage follows through its play."""
        decay = np.exp(-h / self.tau_s) if self.tau_s > 0 else 0.0
        limit = self.slew_dps * h
        self.theta = self.theta + np.clip((self.target - self.theta) * (1.0 - decay), -limit, limit)
        self.phi = play(self.phi, self.theta, self.backlash)
        self.t += h
