"""The shape control cores (processes/control): identification of eq. 13, the inversion law, baselines."""

from __future__ import annotations

import numpy as np
import pytest

from processes.control.incremental import IncrementalModel
from processes.control.shape import PID, THETA_MAX_DEG, Adaptive, Feedforward
from processes.servos.actuator import ActuatorArray, coupling_matrix
from processes.servos.process import Servos

N = 12
DT = 1.0 / 60.0
GAIN = 0.45  # mm/deg: 26 mm arm, d(r·sin θ)/dθ at 0


class LinearPlant:
    """z = C·g·θ with a one-sample delay: the servo twin without its lag, play and sine."""

    def __init__(self, gain: float = GAIN) -> None:
        self.B = gain * coupling_matrix(N // 2, 0.15, 0.05)
        self.theta_prev = np.zeros(N)
        self.z = np.zeros(N)

    def step(self, theta: np.ndarray) -> np.ndarray:
        self.z = self.B @ self.theta_prev
        self.theta_prev = np.asarray(theta, float).copy()
        return self.z


def twin(**over: float) -> ActuatorArray:
    p = {**Servos.params, **over}
    return ActuatorArray(np.zeros(N), delay_s=p["delay_s"], theta_max=p["theta_max_deg"], slew_dps=p["slew_dps"],
                         tau_s=p["tau_s"], backlash=p["backlash_deg"], r_mm=p["r_mm"], kappa=p["kappa"],
                         kappa_skin=p["kappa_skin"])


def close_loop(ctrl, plant: ActuatorArray, z_ref: np.ndarray, seconds: float) -> np.ndarray:
    """Run the controller at 60 Hz on the servo twin (1 kHz substeps, noise-free vision); the last error."""
    for _ in range(round(seconds / DT)):
        plant.command(ctrl.update(z_ref, plant.z, np.ones(N, bool), DT))
        for _ in range(17):
            plant.step(DT / 17)
    return plant.z - z_ref


def wind_off_map(plant: ActuatorArray) -> Feedforward:
    def measure(theta):
        plant.command(theta)
        for _ in range(200):
            plant.step(0.001)
        return plant.z.copy()
    return Feedforward.identify(measure)


def test_identification_recovers_known_incremental_model():
    rng = np.random.default_rng(0)
    n, f = 4, 0.2
    G0 = np.diag([0.5, 0.4, 0.45, 0.3]) + np.diag([0.05, -0.04, 0.03], 1) + np.diag([0.02, 0.06, -0.05], -1)
    G1 = np.diag([0.1, 0.08, 0.12, 0.05])
    model = IncrementalModel(n, 0.4, na=1, nb=2, delay=1, forgetting=1.0, p0_g=1e4, p0_f=1e4, trace_max=1e9,
                             min_excitation=0.0)
    du = np.zeros((4, n))  # [0] = Δu[t-1]
    y, dy = np.zeros(n), np.zeros(n)
    for _ in range(400):
        dy = f * dy + G0 @ du[1] + G1 @ du[2]  # Δy[t] from Δu[t-2], Δu[t-3]: delay 1
        y = y + dy
        model.observe(y, np.ones(n, bool))
        step = rng.normal(0.0, 2.0, n)
        model.commit(step)
        du = np.vstack([step, du[:-1]])
    np.testing.assert_allclose(model.F[0], f, atol=1e-6)
    np.testing.assert_allclose(model.G[0], G0, atol=1e-6)
    np.testing.assert_allclose(model.G[1], G1, atol=1e-6)
    assert model.rejected == 0


def test_identification_needs_excitation_and_rejects_blow_up():
    model = IncrementalModel(N, GAIN)
    trace = model.covariance_trace()
    for k in range(50):  # the loop sits still: nothing to learn, and P must not grow
        model.observe(np.full(N, 0.01 * (k % 2)), np.ones(N, bool))
        model.commit(np.zeros(N))
    assert model.updates == 0 and model.covariance_trace() == trace
    rng = np.random.default_rng(1)
    for _ in range(200):  # inputs with outputs that make no sense: a sign flip and huge jumps
        model.observe(rng.normal(0.0, 1e3, N), np.ones(N, bool))
        model.commit(rng.normal(0.0, 3.0, N))
    static = model.G.sum(axis=0)
    assert np.all(np.diag(static) >= 0.5 * GAIN - 1e-12) and np.all(np.diag(static) <= 2.0 * GAIN + 1e-12)
    assert np.linalg.cond(static) < 100
    assert np.all(np.isfinite(model.G)) and model.covariance_trace() <= 1.0 + 1e-9


def test_forecast_over_the_horizon_is_free_response_plus_static_gain():
    n, G0, G1 = 3, np.diag([0.3, 0.2, 0.25]), np.diag([0.1, 0.15, 0.05])
    model = IncrementalModel(n, 0.4, na=0, nb=2, delay=1)
    model.G = np.stack([G0, G1])
    past = np.array([1.0, -2.0, 0.5])  # Δu[t-1], still on its way
    model.commit(past)
    s, B = model.forecast(1 + 2)
    np.testing.assert_allclose(B, G0 + G1)  # Δu[t] has acted in full by t + d + nb
    np.testing.assert_allclose(s, (G0 + G1) @ past)
    s1, B1 = model.forecast()
    np.testing.assert_allclose(B1, G0)  # one sample past the delay: the first tap only
    np.testing.assert_allclose(s1, (G0 + G1) @ past)  # Δu[t-1] acts at t+1 and t+2: both inside
    with pytest.raises(ValueError, match="horizon"):
        model.forecast(1)


def test_inversion_drives_error_to_zero_on_known_plant():
    rng = np.random.default_rng(2)
    plant, ctrl = LinearPlant(), Adaptive(GAIN)
    ctrl.reset(np.zeros(N))
    z_ref = rng.uniform(-5.0, 5.0, N)
    for _ in range(90):
        plant.step(ctrl.update(z_ref, plant.z, np.ones(N, bool), DT))
    assert np.max(np.abs(plant.z - z_ref)) < 1e-3


def test_saturation_and_anti_windup():
    plant, ctrl = LinearPlant(), Adaptive(GAIN)
    ctrl.reset(np.zeros(N))
    out_of_reach = np.full(N, 40.0)  # 40 mm: beyond 25° on every station
    for _ in range(120):
        theta = plant.step(ctrl.update(out_of_reach, plant.z, np.ones(N, bool), DT))
        assert np.all(np.abs(theta) <= THETA_MAX_DEG)
    assert np.allclose(ctrl.theta, THETA_MAX_DEG)
    z_ref = np.full(N, 3.0)
    first = ctrl.update(z_ref, plant.z, np.ones(N, bool), DT)
    assert np.all(first < THETA_MAX_DEG)  # leaves the limit at the first sample: nothing wound up
    plant.step(first)
    for _ in range(30):
        plant.step(ctrl.update(z_ref, plant.z, np.ones(N, bool), DT))
    assert np.max(np.abs(plant.z - z_ref)) < 0.01


def test_pid_anti_windup_and_convergence():
    plant, ctrl = LinearPlant(), PID()
    ctrl.reset(np.zeros(N))
    for _ in range(300):
        plant.step(ctrl.update(np.full(N, 40.0), plant.z, np.ones(N, bool), DT))
    assert np.allclose(ctrl.theta, THETA_MAX_DEG)
    z_ref = np.linspace(-4.0, 4.0, N)
    assert np.all(ctrl.update(z_ref, plant.z, np.ones(N, bool), DT) < THETA_MAX_DEG)
    for _ in range(120):
        plant.step(ctrl.update(z_ref, plant.z, np.ones(N, bool), DT))
    assert np.max(np.abs(plant.z - z_ref)) < 0.01


def test_pid_is_proportional_then_integrates():
    ctrl = PID(kp=2.0, ki=10.0)
    ctrl.reset(np.zeros(N))
    valid = np.ones(N, bool)
    # bumpless from the held command: the first sample adds only ki·e·dt, then it integrates ...
    np.testing.assert_allclose(ctrl.update(np.ones(N), np.zeros(N), valid, 0.1), 1.0)
    np.testing.assert_allclose(ctrl.update(np.ones(N), np.zeros(N), valid, 0.1), 2.0)
    # ... and a reference step goes through kp at once
    np.testing.assert_allclose(ctrl.update(np.full(N, 2.0), np.zeros(N), valid, 0.1), 2.0 + 2.0 * 1.0 + 2.0)


@pytest.mark.parametrize("make", [lambda: Adaptive(GAIN), PID], ids=["adaptive", "pid"])
def test_invalid_stations_hold_their_command(make):
    plant, ctrl = LinearPlant(), make()
    ctrl.reset(np.zeros(N))
    z_ref = np.full(N, 2.0)
    for _ in range(60):
        plant.step(ctrl.update(z_ref, plant.z, np.ones(N, bool), DT))
    held = ctrl.theta.copy()
    valid = np.ones(N, bool)
    valid[[3, 7]] = False
    for k in range(60):
        z = plant.z.copy()
        z[3] = np.nan  # what vision gives for a lost marker
        plant.step(ctrl.update(np.full(N, 4.0), z, valid, DT))
        assert ctrl.theta[3] == held[3] and ctrl.theta[7] == held[7]
    assert np.all(np.delete(ctrl.theta, [3, 7]) > np.delete(held, [3, 7]))
    for _ in range(90):  # back: they track again, without a bump
        plant.step(ctrl.update(np.full(N, 4.0), plant.z, np.ones(N, bool), DT))
    assert np.max(np.abs(plant.z - 4.0)) < 0.05


def test_all_invalid_is_a_hold():
    ctrl = Adaptive(GAIN)
    ctrl.reset(np.full(N, 5.0))
    theta = ctrl.update(np.ones(N), np.zeros(N), np.zeros(N, bool), DT)
    assert ctrl.mode == "hold" and np.all(theta == 5.0)


@pytest.mark.parametrize("name", ["adaptive", "pid", "feedforward"])
def test_garbage_inputs_never_leave_the_limits(name):
    rng = np.random.default_rng(3)
    grid = np.linspace(-25.0, 25.0, 11)
    ctrl = {"adaptive": lambda: Adaptive(GAIN), "pid": PID,
            "feedforward": lambda: Feedforward(grid, np.outer(GAIN * grid, np.ones(N)))}[name]()
    ctrl.reset(np.full(N, np.nan))
    assert np.all(ctrl.theta == 0.0)
    junk = np.array([np.nan, np.inf, -np.inf, 1e308, -1e308, 1e9, 0.0, 3.0])
    for _ in range(300):
        z_ref = np.where(rng.random(N) < 0.3, rng.choice(junk, N), rng.normal(0.0, 20.0, N))
        z_meas = np.where(rng.random(N) < 0.3, rng.choice(junk, N), rng.normal(0.0, 20.0, N))
        dt = rng.choice([DT, 0.0, -1.0, np.nan, 1e6])
        theta = ctrl.update(z_ref, z_meas, rng.random(N) < 0.8, dt)
        assert theta.shape == (N,) and np.all(np.isfinite(theta)) and np.all(np.abs(theta) <= THETA_MAX_DEG)


def test_feedforward_inverts_its_map():
    plant = twin(delay_s=0.0, backlash_deg=0.0)
    ff = wind_off_map(plant)
    ff.reset(np.zeros(N))
    z_ref = np.linspace(-8.0, 8.0, N)
    theta = ff.update(np.full(N, 6.0), None, None, DT)
    plant.command(theta)
    for _ in range(200):
        plant.step(0.001)
    np.testing.assert_allclose(plant.z, 6.0, atol=0.02)  # uniform: the map's own case
    assert np.all(np.abs(ff.update(np.full(N, 50.0), z_ref, None, DT)) <= THETA_MAX_DEG)
    np.testing.assert_allclose(ff.slope(), 26.0 * np.pi / 180.0, rtol=0.02)


@pytest.mark.parametrize("change", [{"r_mm": 0.7 * 26.0}, {"backlash": 2.0}], ids=["weaker", "backlash"])
def test_adaptive_recovers_after_plant_change_feedforward_does_not(change):
    ff = wind_off_map(twin())
    errs = {}
    for name, ctrl in {"adaptive": Adaptive(ff.slope()), "feedforward": ff}.items():
        plant = twin()
        ctrl.reset(np.zeros(N))
        close_loop(ctrl, plant, np.full(N, 2.0), 1.0)
        for key, value in change.items():
            setattr(plant, key, value)
        worst = 0.0
        for level in (6.0, -4.0, 5.0):  # steps after the change: excitation for the identification
            worst = max(worst, np.max(np.abs(close_loop(ctrl, plant, np.full(N, level), 1.5))))
        errs[name] = worst
    assert errs["adaptive"] < 0.1
    assert errs["feedforward"] > 0.2


@pytest.mark.parametrize("play", [1.0, 2.0])
def test_feedforward_sweep_measures_the_play(play):
    ff = wind_off_map(twin(backlash_deg=play))
    assert abs(ff.backlash - play) < 0.1


def test_backlash_inverse_crosses_the_play_at_once():
    """Reversing steps on a twin with a 2° play: inverting the play measured wind-off tracks better than
    leaving it to the feedback, and never rattles the linkage where the reference holds still."""
    ff = wind_off_map(twin(backlash_deg=2.0))
    rms = {}
    for b in (0.0, ff.backlash):
        ctrl, plant, errs = Adaptive(ff.slope(), backlash_deg=b), twin(backlash_deg=2.0), []
        ctrl.reset(np.zeros(N))
        for level in (3.0, -3.0, 2.0, -2.0, 3.0):
            errs.append(close_loop(ctrl, plant, np.full(N, level), 0.4))
        rms[b] = float(np.sqrt(np.mean(np.square(errs))))
        flips = ctrl.side.copy()
        close_loop(ctrl, plant, np.full(N, 3.0), 0.5)
        assert np.all(ctrl.side == flips)  # held still: the side of the play stays
    assert rms[ff.backlash] < 0.5 * rms[0.0]


def test_feedforward_map_file_round_trip_and_refusals(tmp_path):
    from processes.control.process import Control

    ff = wind_off_map(twin())
    path = tmp_path / "map.npz"
    ff.save(str(path))
    back = Feedforward.load(str(path))
    np.testing.assert_array_equal(back.table, ff.table)
    assert back.backlash == ff.backlash
    params = dict(Control.params, mode="feedforward", feedforward_map=str(path))
    Control.check_params(params)  # a good map is taken
    assert isinstance(Control.params["backlash_deg"], float)
    np.savez(tmp_path / "bad.npz", theta_grid=np.linspace(-25, 25, 5), z_table=np.zeros((5, 7)))
    with pytest.raises(ValueError, match=r"z_table be \(k, 12\)"):
        Control.check_params(dict(params, feedforward_map=str(tmp_path / "bad.npz")))
    np.savez(tmp_path / "empty.npz", z_table=np.zeros((5, 12)))
    with pytest.raises(ValueError, match="theta_grid"):
        Control.check_params(dict(params, mode="adaptive", feedforward_map=str(tmp_path / "empty.npz")))
