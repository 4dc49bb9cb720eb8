"""The balance's sim driver: the true wind-tunnel forces rotated into the balance frame plus its noise."""

from __future__ import annotations

import numpy as np

from .frame import to_balance
from .noise import BalanceNoise, ChannelNoise

BLOCK = 1000  # noise samples generated at once: a block costs about what one sample does


class SimBalance:
    def __init__(self, proc, channels: list[ChannelNoise], fs: float, seed: int) -> None:
        self.proc = proc
        self.noise = BalanceNoise(channels, fs, seed)
        self._block = np.empty((0, 3))
        self._i = 0

    def samples(self, n: int) -> np.ndarray:
        """The next n samples (n, 3) [Fx, Fy, Mz]; zero load until the wind tunnel twin reports forces."""
        v = self.proc.value
        lift, drag, alpha = v("truth.lift", 0.0), v("truth.drag", 0.0), v("truth.alpha", 0.0)
        fx, fy = to_balance(lift, drag, alpha)
        mz = v("truth.moment", 0.0)  # the wind tunnel twin gives it about the balance axis
        if self._i + n > len(self._block):
            # a whole number of blocks of n, so that no generated sample is skipped
            self._block, self._i = self.noise.sample(n * -(-BLOCK // n)), 0
        noise = self._block[self._i:self._i + n]
        self._i += n
        return noise + np.array([fx, fy, mz])
