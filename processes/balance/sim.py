"""The balance's sim driver: the true wind-tunnel forces rotated into the balance frame plus its noise.

The noise's flow part (vibration, slow wander) scales with the dynamic pressure q∞ = ½ρV² over the
reference `q_ref` at which its std is given (noise.py): wind off, only electrical noise and drift remain.
"""

from __future__ import annotations

import numpy as np

from .frame import to_balance
from .noise import BalanceNoise, ChannelNoise

BLOCK = 1000  # noise samples generated at once: a block costs about what one sample does


class SimBalance:
    def __init__(self, proc, channels: list[ChannelNoise], fs: float, seed: int, q_ref: float) -> None:
        if not q_ref > 0:
            raise ValueError(f"q_ref = {q_ref} Pa must be > 0")
        self.proc, self.q_ref = proc, float(q_ref)
        self.noise = BalanceNoise(channels, fs, seed)
        self._electrical = self._flow = np.empty((0, 3))
        self._i = 0

    def samples(self, n: int) -> np.ndarray:
        """The next n samples (n, 3) [Fx, Fy, Mz]; zero load until the wind tunnel twin reports forces."""
        v = self.proc.value
        lift, drag, alpha = v("truth.lift", 0.0), v("truth.drag", 0.0), v("truth.alpha", 0.0)
        fx, fy = to_balance(lift, drag, alpha)
        mz = v("truth.moment", 0.0)  # the wind tunnel twin gives it about the balance axis
        q = 0.5 * v("tunnel.rho", 1.225) * v("tunnel.V", 0.0) ** 2
        if self._i + n > len(self._electrical):
            # a whole number of blocks of n, so that no generated sample is skipped
            (self._electrical, self._flow), self._i = self.noise.parts(n * -(-BLOCK // n)), 0
        k = slice(self._i, self._i + n)
        self._i += n
        return self._electrical[k] + (q / self.q_ref) * self._flow[k] + np.array([fx, fy, mz])
