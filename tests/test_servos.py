"""The servo twin (processes/servos): backlash, slew, delay, limits, skin coupling, and the process on the bus."""

from __future__ import annotations

import re
from contextlib import contextmanager

import numpy as np
import pytest

from dsim import Bus, Var
from dsim.config import load
from processes.servos import PROCESS as Servos
from processes.servos.actuator import ActuatorArray, coupling_matrix, displacement, play
from processes.servos.sim import Device
from tests.conftest import Values, confirmed, peer, wait_for

P = Servos.params
DT = 1 / Servos.rate


def servos(**overrides) -> ActuatorArray:
    """The twin as the sim driver builds it from the process's parameters."""
    return Device({**P, **overrides}, lambda name, value: 0).twin


def hold(act: ActuatorArray, cmd, seconds: float) -> np.ndarray:
    """Command `cmd` (12 angles, or one for all) and run for `seconds`; returns theta at every tick."""
    act.command(np.broadcast_to(np.asarray(cmd, float), (12,)))
    return np.array([act.step(DT) for _ in range(round(seconds / DT))])


def test_a_reversal_within_the_dead_band_moves_nothing():
    phi = play(np.zeros(1), np.array([5.0]), 1.0)
    assert phi[0] == 4.5  # dragged along at half the band behind theta
    assert play(phi, np.array([4.2]), 1.0)[0] == 4.5  # back by 0.8 < 1.0: the linkage stays
    assert play(phi, np.array([3.9]), 1.0)[0] == pytest.approx(4.4)  # past the band: dragged the other way
    act = servos()
    hold(act, 5.0, 0.5)
    z = act.z.copy()
    hold(act, 4.2, 0.5)
    assert np.abs(act.theta - 4.2).max() < 1e-6 and np.array_equal(act.z, z)


@pytest.mark.parametrize("band", [0.5, 1.0, 2.5])
def test_the_hysteresis_loop_is_as_wide_as_the_dead_band(band):
    up, down = np.linspace(-10, 10, 2001), np.linspace(10, -10, 2001)
    phi = np.array([-10.0])
    phi_up = [(phi := play(phi, np.array([t]), band))[0] for t in up]
    phi_down = [(phi := play(phi, np.array([t]), band))[0] for t in down]
    # the theta at which each branch crosses phi = 0 (on a grid of 0.01°)
    width = up[np.argmax(np.array(phi_up) >= 0)] - down[np.argmax(np.array(phi_down) <= 0)]
    assert width == pytest.approx(band, abs=0.011)


def test_the_slew_rate_is_limited():
    theta = hold(servos(delay_s=0.0), 20.0, 0.3)
    rate = np.diff(np.concatenate([[0.0], theta[:, 0]])) / DT
    assert rate.max() == pytest.approx(P["slew_dps"])  # a 20° step saturates the slew
    assert np.sum(rate > 0.99 * P["slew_dps"]) >= 10  # for most of the move: 20° at 300°/s is 13 ticks
    assert theta[-1, 0] == pytest.approx(20.0, abs=1e-6)


@pytest.mark.parametrize("delay", [0.015, 0.012, 0.0])
def test_a_command_shows_after_the_delay_within_one_tick(delay):
    act = servos(delay_s=delay)
    act.command(np.full(12, 10.0))
    times = [act.t]
    while act.step(DT)[0] == 0.0:
        times.append(act.t)
    assert times[-1] <= delay + 1e-9 < act.t <= delay + DT + 1e-9


def test_limits_hold_whatever_is_commanded():
    act = servos()
    hold(act, 7.0, 0.3)
    for cmd in (np.nan, np.inf, -np.inf, 1e9, -1e9, 30.0, -25.0001):
        theta = hold(act, cmd, 0.3)
        assert np.abs(theta).max() <= P["theta_max_deg"]
    assert np.allclose(act.theta, -25.0)
    cmd = np.full(12, np.nan)
    cmd[3] = 12.0
    hold(act, cmd, 0.5)  # NaN keeps each servo's last valid command
    assert np.allclose(np.delete(act.theta, 3), -25.0) and act.theta[3] == pytest.approx(12.0)
    with pytest.raises(ValueError, match=r"shape \(6,\), expected \(12,\)"):
        act.command(np.zeros(6))


def test_a_module_deflecting_in_unison_reaches_further_than_in_opposition():
    unison, opposite = np.zeros(12), np.zeros(12)
    unison[4:6] = 25.0
    opposite[4:6] = 25.0, -25.0
    together, apart = servos(), servos()
    hold(together, unison, 0.5)
    hold(apart, opposite, 0.5)
    assert np.all(together.z[4:6] > 10.0)  # a bit more than the 10 mm TE limit (paper §V-C)
    assert np.all(np.abs(apart.z[4:6]) < 0.7 * together.z[4:6])
    c = coupling_matrix(6, P["kappa"], P["kappa_skin"])
    assert np.allclose(c.sum(axis=1), 1.0)  # the whole TE in unison keeps the linkage's displacement
    assert np.allclose(displacement(np.full(12, 25.0), P["r_mm"], c), P["r_mm"] * np.sin(np.radians(25.0)))


def test_the_kinematics_are_monotone():
    c = coupling_matrix(6, P["kappa"], P["kappa_skin"])
    phis = np.linspace(-25, 25, 501)
    z = np.array([displacement(np.full(12, phi), P["r_mm"], c) for phi in phis])
    assert np.all(np.diff(z, axis=0) > 0)
    assert np.all(np.diag(c) > 0) and np.all(np.diag(c) > np.abs(c - np.diag(np.diag(c))).sum(axis=1))


@pytest.mark.parametrize("key, value, words", [
    ("backlash_deg", -1.0, "backlash_deg = -1.0 must be >= 0"),
    ("slew_dps", 0.0, "slew_dps = 0.0 must be > 0"),
    ("theta_max_deg", 120.0, "theta_max_deg = 120.0 must be in (0, 90]"),
    ("kappa", 0.5, "kappa + kappa_skin = 0.55 must be < 0.5"),
    ("theta0_deg", [0.0] * 11, "must be 12 angles within ±theta_max_deg"),
])
def test_bad_parameters_are_named(key, value, words):
    with pytest.raises(ValueError, match=re.escape(words)):
        Servos.check_params({**P, key: value})


def test_a_malformed_command_is_refused_and_reported():
    bus = Values({"control.theta_cmd": np.zeros(6)})
    proc = Servos("servos", bus, params={"theta0_deg": [5.0] * 12})
    proc.setup()
    proc.step()
    assert "theta_cmd has shape (6,), expected (12,)" in proc.last_error
    assert np.all(bus["servos.theta"] == 5.0) and bus["truth.z"].shape == (12,)


def test_truth_is_declared_for_the_sim_driver_only():
    Servos.check_truth()
    assert [v.name for v in Servos.variables("servos", P, "sim")] == ["servos.theta", "servos.safe", "truth.z", "servos.health"]


@contextmanager
def alone_on_the_bus(up, process: str, client: str, outputs: list[Var], inputs: tuple[str, ...]):
    """`dsim up` running processes.<process> alone, and an open bus `client` on its router."""
    u = up(f"{process}:\n  module: processes.{process}\n")
    u.wait_alive([process])
    bus = Bus("test", client, zenoh_settings=peer(load(u.hosts).hosts["localhost"].router), outputs=outputs,
              inputs=inputs).open()
    try:
        yield bus
    finally:
        bus.close()


def test_the_process_follows_theta_cmd_on_the_bus(up):
    with alone_on_the_bus(up, "servos", "control", [Var("control.theta_cmd", shape=(12,), unit="deg")],
                          ("servos.theta", "truth.z")) as bus:
        cmd = np.array([10.0] * 6 + [-10.0] * 6)
        bus.write("control.theta_cmd", cmd)
        bus.end_step()
        theta = wait_for(lambda: confirmed(bus, "control.theta_cmd") and (s := bus.read("servos.theta")) is not None
                         and np.allclose(s.value, cmd, atol=1e-3) and s, 10, what="servos.theta at the command").value
        z = bus.read("truth.z").value
        assert theta.shape == z.shape == (12,)
        phi = cmd - np.sign(cmd) * P["backlash_deg"] / 2  # moved away from 0: the linkage trails by half the play
        expected = displacement(phi, P["r_mm"], coupling_matrix(6, P["kappa"], P["kappa_skin"]))
        assert np.allclose(z, expected, atol=0.01) and np.all(z[:6] > 0) and np.all(z[6:] < 0)
