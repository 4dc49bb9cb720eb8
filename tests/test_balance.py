"""The balance twin's cores: frame rotation and the noise model (averages honestly noisier when short)."""

from __future__ import annotations

import re

import numpy as np
import pytest

from processes.balance import PROCESS as Balance
from processes.balance.frame import to_balance, to_wind
from processes.balance.noise import BalanceNoise, ChannelNoise, average_std
from processes.balance.sim import SimBalance


def test_frame_rotation_round_trip_and_signs():
    fx, fy = to_balance(10.0, 1.0, 0.0)
    assert (fx, fy) == pytest.approx((1.0, 10.0))
    fx, fy = to_balance(10.0, 1.0, 90.0)  # chord across the flow: lift is along -x_B, drag along y_B
    assert (fx, fy) == pytest.approx((-10.0, 1.0))
    L, D = to_wind(*to_balance(37.0, 2.5, 7.3), 7.3)
    assert (L, D) == pytest.approx((37.0, 2.5))
    # an angle 1.6° too low in the inverse leaks lift into drag: why eps must be estimated
    L, D = to_wind(*to_balance(37.0, 2.5, 7.3), 7.3 - 1.6)
    assert D == pytest.approx(2.5 * np.cos(np.radians(1.6)) - 37.0 * np.sin(np.radians(1.6)))


def test_noise_averages_as_predicted_and_shorter_is_noisier():
    ch = ChannelNoise(white=1.5, vibration=2.0, slow=0.5, slow_tau_s=4.0, mode_hz=14.0, mode_zeta=0.04)
    x = BalanceNoise([ch], 1000.0, seed=7).sample(1_200_000)[:, 0]
    assert x.std() == pytest.approx(np.sqrt(1.5**2 + 2.0**2 + 0.5**2), rel=0.05)
    stds = []
    for T in (2, 10, 40):
        n = int(T * 1000)
        means = x[: len(x) // n * n].reshape(-1, n).mean(axis=1)
        stds.append(means.std())
        assert means.std() == pytest.approx(average_std(ch, T), rel=0.35)  # few 40 s windows: loose
    assert stds[0] > stds[1] > stds[2]
    assert average_std(ch, 2) > average_std(ch, 10) > average_std(ch, 40)


def test_noise_blocks_continue_the_same_process():
    ch = [ChannelNoise(white=0.0, vibration=0.0, slow=1.0, slow_tau_s=1.0)]
    a = BalanceNoise(ch, 1000.0, seed=1).sample(2000)[:, 0]
    b = BalanceNoise(ch, 1000.0, seed=1)
    b.sample(1000)
    # an OU process is continuous: no jump at a block boundary
    assert np.max(np.abs(np.diff(np.r_[a[:1000], b.sample(1000)[:, 0]]))) < 0.2


def test_the_default_noise_gives_the_assumed_40s_scatter():
    qS = 0.5 * 1.225 * 15.0**2 * 0.54
    chans = Balance.channels(Balance.params)
    assert average_std(chans[1], 40.0) / qS == pytest.approx(0.004, rel=0.1)  # sigma_CL
    assert average_std(chans[0], 40.0) / qS == pytest.approx(0.0008, rel=0.1)  # sigma_CD


class _Rig:
    """What SimBalance reads from the bus: a still wing and the tunnel at speed V."""

    def __init__(self, V: float) -> None:
        self.vars = {"truth.lift": 0.0, "truth.drag": 0.0, "truth.moment": 0.0, "truth.alpha": 0.0,
                     "tunnel.V": V, "tunnel.rho": 1.225}

    def value(self, name, default=None):
        return self.vars.get(name, default)


@pytest.mark.parametrize("V, scale", [(0.0, 0.0), (15.0, 1.0), (7.5, 0.25)])
def test_the_flow_part_of_the_noise_goes_with_the_dynamic_pressure(V, scale):
    chans = [ChannelNoise(white=0.1, vibration=0.5, slow=0.3, drift_per_s=1e-3)] * 3
    electrical, flow = BalanceNoise(chans, 1000.0, seed=2).parts(5000)
    got = SimBalance(_Rig(V), chans, 1000.0, seed=2, q_ref=0.5 * 1.225 * 15.0**2).samples(5000)
    assert got == pytest.approx(electrical + scale * flow)  # wind off (V 0): white noise and drift only
    assert np.std(got[:, 0] - electrical[:, 0]) == pytest.approx(scale * np.std(flow[:, 0]))


@pytest.mark.parametrize("change, words", [
    ({"white": [0.5, -1.0, 0.1]}, "Fy.white = -1.0 must be >= 0"),
    ({"slow": [1, 2]}, "slow = [1, 2] must be a list of 3 numbers"),
    ({"mode_zeta": 1.5}, "mode_zeta in (0, 1)"),
    ({"q_ref_pa": 0}, "q_ref_pa = 0 must be > 0"),
])
def test_bad_balance_parameters_are_named(change, words):
    with pytest.raises(ValueError, match=re.escape(words)):
        Balance.check_params({**Balance.params, **change})
