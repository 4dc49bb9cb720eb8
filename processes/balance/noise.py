"""What a strain-gauge balance adds to the true forces, sample by sample at 1 kHz (pure numpy/scipy).

Four parts per channel, each a parameter:
- white electrical noise (std `white`);
- vibration: the wing–balance structural mode (`mode_hz`, damping `mode_zeta`) rung by turbulence,
  i.e. white noise through a second-order resonator, scaled to std `vibration`;
- a slow component (tunnel unsteadiness, thermal and flow-quality wander): an Ornstein–Uhlenbeck
  process of std `slow` and correlation time `slow_tau_s`;
- a linear zero drift `drift_per_s`.

Vibration and the slow part are the flow's (`parts`): their std is given at a reference dynamic
pressure, and the sim driver scales them by q∞ / q_ref, so that wind off only the white noise and the
drift remain, as in a wind-off zero.

Averaging removes the white and vibration parts quickly and the slow part only as sqrt(2 tau / T), so
a shorter average is always noisier, never quieter. The defaults are chosen so that a 40 s average of
the lift and drag of the jig shape at 15 m/s scatters by about sigma_CL ≈ 0.004 and sigma_CD ≈ 0.0008
(assumed: the spread of the paper's repeated jig points in its Fig. 12 looks like a few thousandths in
CL and under a thousandth in CD); see `average_std` and tools/validate_plant.py.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter


@dataclass(frozen=True)
class ChannelNoise:
    white: float  # std of white noise (channel units)
    vibration: float  # std of the resonant part
    slow: float  # std of the slow (OU) part
    slow_tau_s: float = 8.0
    drift_per_s: float = 0.0
    mode_hz: float = 14.0
    mode_zeta: float = 0.04

    def check(self, name: str) -> None:
        for key in ("white", "vibration", "slow"):
            if not getattr(self, key) >= 0:
                raise ValueError(f"{name}.{key} = {getattr(self, key)} must be >= 0")
        if not self.slow_tau_s > 0 or not self.mode_hz > 0 or not 0 < self.mode_zeta < 1:
            raise ValueError(f"{name}: slow_tau_s and mode_hz must be > 0 and mode_zeta in (0, 1)")


def average_std(ch: ChannelNoise, T: float, fs: float = 1000.0) -> float:
    """Std of the T-second mean of one channel (drift excluded): the slow part and what white noise leaves
    (the band-pass vibration averages out)."""
    r = ch.slow_tau_s / T
    slow_var = ch.slow**2 * 2 * r * (1 - r * (1 - np.exp(-1 / r)))
    return float(np.sqrt(slow_var + ch.white**2 / (T * fs)))


class BalanceNoise:
    """Generates the additive noise of several channels in blocks; state carries across calls."""

    def __init__(self, channels: list[ChannelNoise], fs: float, seed: int) -> None:
        self.ch, self.fs = channels, float(fs)
        self.rng = np.random.default_rng(seed)
        dt = 1.0 / fs
        self.t = 0.0
        self._ou = []
        self._res = []
        for c in channels:
            a = np.exp(-dt / c.slow_tau_s)
            self._ou.append(([1.0], [1.0, -a], c.slow * np.sqrt(1 - a * a), [c.slow * self.rng.standard_normal() * a]))
            # the mode as a band-pass resonator (zeros at DC and Nyquist: vibration has no mean),
            # normalised to unit output variance
            w = 2 * np.pi * c.mode_hz * dt
            r = np.exp(-c.mode_zeta * w)
            b, den = np.array([1.0, 0.0, -1.0]), [1.0, -2 * r * np.cos(w * np.sqrt(1 - c.mode_zeta**2)), r * r]
            impulse = lfilter(b, den, np.r_[1.0, np.zeros(int(20 * fs / c.mode_hz / c.mode_zeta))])
            b = b / np.sqrt(np.sum(impulse**2))
            self._res.append((b, den, np.zeros(2)))

    def sample(self, n: int) -> np.ndarray:
        """The next n samples, shape (n, channels): the electrical and the flow parts at the reference flow."""
        electrical, flow = self.parts(n)
        return electrical + flow

    def parts(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The next n samples as two (n, channels) parts: electrical (white noise and drift), and flow
        (vibration and the slow wander), which the flow drives: its std is given at the reference flow."""
        electrical, flow = np.empty((n, len(self.ch))), np.empty((n, len(self.ch)))
        t = self.t + np.arange(1, n + 1) / self.fs
        for k, c in enumerate(self.ch):
            b, a, scale, zi = self._ou[k]
            slow, zi = lfilter(b, a, scale * self.rng.standard_normal(n), zi=zi)
            self._ou[k] = (b, a, scale, zi)
            bv, av, zv = self._res[k]
            vib, zv = lfilter(bv, av, self.rng.standard_normal(n), zi=zv)
            self._res[k] = (bv, av, zv)
            electrical[:, k] = c.white * self.rng.standard_normal(n) + c.drift_per_s * t
            flow[:, k] = c.vibration * vib + slow
        self.t = float(t[-1])
        return electrical, flow
