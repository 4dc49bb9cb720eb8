"""Optimiser data reduction: running means, coefficients, jig polar, Algorithm 2, wandering inputs."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import lfilter
from scipy.spatial.distance import cdist, pdist

from processes.balance.frame import to_balance
from processes.balance.noise import BalanceNoise, ChannelNoise, average_std
from processes.optimiser.domain import Domain
from processes.optimiser.misalignment import estimate_misalignment, zero_lift_line
from processes.optimiser.reduction import (AREA_M2, JigPolar, RunningMean, ZeroDrift, coefficients, drag_reduction,
                                          dynamic_pressure)
from processes.optimiser.wander import sampling_box, wander
from processes.windtunnel.plant import Plant

Q = float(dynamic_pressure(15.0))  # 137.8 Pa
QS = Q * AREA_M2  # 74.4 N
PSI = np.arange(-18.0, 10.1, 2.0)  # the paper's jig sweep (§VI-A)
# one 40 s balance average at the balance's default noise (processes/balance/process.py) scatters by
# average_std(...) = 0.060 N in Fx and 0.300 N in Fy: sigma_CL ≈ 0.004, sigma_CD ≈ 0.0008 at 15 m/s
SIGMA_FX, SIGMA_FY = 0.060, 0.300
ALPHA0, SLOPE = -6.557, 0.095


def synthetic_lift(alpha):
    """A jig-like lift curve, exactly linear for CL in -0.3…1.0 with soft stall beyond, and its polar
    (with stall drag beyond the linear part)."""
    lin = SLOPE * (np.asarray(alpha, float) - ALPHA0)
    over, under = np.maximum(lin - 1.0, 0.0), np.maximum(-0.3 - lin, 0.0)
    CL = lin - over + 0.4 * np.tanh(over / 0.4) + under - 0.15 * np.tanh(under / 0.15)
    return CL, synthetic_polar(CL) + 0.3 * (over + under) ** 2


def synthetic_polar(CL):
    return 0.025 + 0.065 * CL**2 + 0.002 * np.sin(4 * CL)


def synthetic_sweep(eps_true: float, psi=PSI):
    alpha = psi + eps_true
    CL, CD = synthetic_lift(alpha)
    return to_balance(CL * QS, CD * QS, alpha)


@pytest.fixture(scope="module")
def plant():
    return Plant()


def plant_sweep(plant, eps_true: float, psi=PSI[PSI <= 6.0]):
    """The plant's jig sweep; it stops at psi 6: the lifting line fails to converge at alpha 9.6 (stall)."""
    aero = [plant.evaluate(a, np.zeros(12)) for a in psi + eps_true]
    lift, drag = np.array([r.lift for r in aero]), np.array([r.drag for r in aero])
    return psi, *to_balance(lift, drag, psi + eps_true), aero[0].q


# --- coefficients


def test_coefficients_invert_the_balance_frame():
    rng = np.random.default_rng(0)
    lift, drag, alpha = rng.uniform(-40, 100, 50), rng.uniform(1, 20, 50), rng.uniform(-20, 20, 50)
    V = rng.uniform(10, 20, 50)
    q = dynamic_pressure(V, 1.2)
    CL, CD = coefficients(*to_balance(lift, drag, alpha), alpha, q, 0.5)
    assert np.allclose(CL, lift / (q * 0.5), rtol=1e-12) and np.allclose(CD, drag / (q * 0.5), rtol=1e-12)
    assert np.allclose(q, 0.6 * V**2)
    # a wrong alpha leaks drag into lift: CL' = CL cos d + CD sin d with d = alpha_true - alpha
    d = 1.6
    CLw, CDw = coefficients(*to_balance(lift, drag, alpha), alpha - d, q, 0.5)
    c, s = np.cos(np.radians(d)), np.sin(np.radians(d))
    assert np.allclose(CLw, CL * c + CD * s) and np.allclose(CDw, CD * c - CL * s)
    # broadcasting: one alpha, one q for a block of forces
    fx, fy = to_balance(lift, drag, 3.0)
    assert np.allclose(coefficients(fx, fy, 3.0, Q)[0], lift / QS)


# --- running mean


def test_running_mean_is_the_same_whatever_the_blocks():
    x = np.random.default_rng(1).standard_normal((10007, 3)) + [1.0, 40.0, -2.0]
    whole = RunningMean()
    whole.add(x)
    parts, rng, i = RunningMean(), np.random.default_rng(2), 0
    while i < len(x):
        k = int(rng.integers(0, 700))
        parts.add(x[i:i + k])
        i += k
    parts.add(np.empty((0, 3)))
    assert parts.n == whole.n == len(x) and parts.batch_length == whole.batch_length
    assert 16 <= whole.n // whole.batch_length < 32  # complete batches
    assert np.allclose(parts.mean, x.mean(axis=0), rtol=0, atol=1e-12)
    assert np.allclose(parts.stderr, whole.stderr, rtol=1e-12)
    one = RunningMean()
    one.add([1.0, 2.0, 3.0])  # a single sample as a row
    assert np.allclose(one.mean, [1, 2, 3]) and np.all(np.isnan(one.stderr))
    assert np.all(np.isnan(RunningMean().mean))
    flat = RunningMean(1)
    flat.add(np.full((500, 1), 2.5))
    assert flat.stderr[0] == 0.0


@pytest.mark.parametrize("phi", [0.0, 0.99, 0.999])
def test_running_mean_stderr_matches_ar1_truth(phi):
    """White and AR(1) noise of unit variance, 40 000 samples (40 s at 1 kHz; phi 0.999 is a 1 s
    correlation time): the batch-means error is within 20% of the exact one on average, and ±2 of it
    cover the mean ~90% of the time; the i.i.d. s/√n would be 20× too small at phi 0.999."""
    n, runs = 40_000, 150
    truth = np.sqrt(((1 + phi) / (1 - phi) - 2 * phi * (1 - phi**n) / (n * (1 - phi) ** 2)) / n)
    est, hits, naive = [], 0, []
    for seed in range(runs):
        y = lfilter([np.sqrt(1 - phi**2)], [1, -phi], np.random.default_rng(seed).standard_normal(n))
        rm = RunningMean(1)
        for block in np.array_split(y[:, None], 40):
            rm.add(block)
        est.append(rm.stderr[0])
        hits += abs(rm.mean[0]) < 2 * rm.stderr[0]
        naive.append(y.std() / np.sqrt(n))
    assert 0.8 < np.mean(est) / truth < 1.2
    assert hits / runs > 0.85
    if phi == 0.999:
        assert np.mean(naive) / truth < 0.1


def test_running_mean_on_the_balance_noise_runs_low_but_not_blind():
    """The balance's Fy noise (white, 14 Hz mode, 8 s tunnel wander) over 40 s: the wander's correlation
    time is a fifth of the record, so no within-record estimate can be exact; batch means with the AR(1)
    correction give ~0.7 of the truth (without it ~0.3)."""
    ch = ChannelNoise(white=1.5, vibration=2.0, slow=0.53)
    ratios = []
    for seed in range(40):
        noise, rm = BalanceNoise([ch], 1000.0, seed), RunningMean(1)
        for _ in range(40):
            rm.add(noise.sample(1000))
        ratios.append(rm.stderr[0] / average_std(ch, 40.0))
    assert 0.45 < np.median(ratios) < 1.1


# --- jig polar


def test_jig_polar_reproduces_a_smooth_polar_and_is_the_zero_of_drag_reduction():
    alpha = np.arange(-18.0, 16.1, 2.0)  # 18 points, with both stalls
    CL, CD = synthetic_lift(alpha)
    grid = np.linspace(0.3, 0.9, 61)
    # on the linear part alone CD is the smooth synthetic_polar: 6 points, degree 4, within 0.02%
    core = JigPolar.fit(CL, CD, cl_window=(-0.3, 1.0))
    kept = (CL >= -0.3) & (CL <= 1.0)
    assert core.degree == kept.sum() - 2 == 4 and core.CL_range == (CL[kept].min(), CL[kept].max())
    assert np.max(np.abs(core(grid[:51]) / synthetic_polar(grid[:51]) - 1)) < 2e-4  # its range ends at CL 0.81
    assert np.max(np.abs(drag_reduction(CL[kept], CD[kept], core))) < 2e-4
    assert np.isnan(core(-0.31)) and np.isnan(core(1.01)) and np.isnan(drag_reduction(1.2, 0.1, core))
    assert drag_reduction(0.6, 0.9 * core(0.6), core) == pytest.approx(0.1)
    # the default window (-0.2, 1.2) takes the stall onset too: 0.5% off in the region of interest
    polar = JigPolar.fit(CL, CD)
    assert polar.degree == np.sum((CL >= -0.2) & (CL <= 1.2)) - 2
    assert np.max(np.abs(polar(grid) / synthetic_polar(grid) - 1)) < 0.01
    # every point, as the paper: the 18 points give its 16th degree, but the stall stretches make it swing
    every = JigPolar.fit(CL, CD, cl_window=(-np.inf, np.inf))
    assert every.degree == 16 and np.max(np.abs(every(grid) / synthetic_polar(grid) - 1)) > 0.05
    assert JigPolar.fit(CL[6:11], CD[6:11]).degree == 3
    with pytest.raises(ValueError, match="at least 3"):
        JigPolar.fit(CL[6:8], CD[6:8])


def test_jig_polar_with_noise_and_on_the_plant(plant):
    """40 s noise on the synthetic sweep: the fit's error in CL 0.35…0.9 stays near the noise of one
    point. The plant's noiseless sweep: its fit matches the plant's own trimmed jig CD there."""
    CL, CD = synthetic_lift(np.arange(-18.0, 16.1, 2.0))
    grid = np.linspace(0.35, 0.9, 56)
    errs = []
    for seed in range(30):
        rng = np.random.default_rng(seed)
        polar = JigPolar.fit(CL + 0.004 * rng.standard_normal(CL.size), CD + 0.0008 * rng.standard_normal(CL.size))
        errs.append(np.max(np.abs(polar(grid) / synthetic_polar(grid) - 1)))
    assert np.median(errs) < 0.03
    psi, fx, fy, q = plant_sweep(plant, 1.6)
    polar = JigPolar.fit(*coefficients(fx, fy, psi + 1.6, q))
    grid = np.linspace(0.35, 0.9, 12)
    trimmed = np.array([plant.trim(c, np.zeros(12)).CD for c in grid])
    assert np.max(np.abs(polar(grid) / trimmed - 1)) < 0.03  # measured 2.7%, at CL 0.35 by the drag bucket


# --- Algorithm 2


@pytest.mark.parametrize("eps_true", [1.6, -1.2])
def test_misalignment_recovers_eps_from_a_synthetic_sweep(eps_true):
    fx, fy = synthetic_sweep(eps_true)
    r = estimate_misalignment(PSI, fx, fy, Q, alpha0_theory=ALPHA0)
    assert abs(r.eps - eps_true) < 1e-6 and r.iterations < 40
    assert abs(r.residual) < 1e-8 and r.alpha0 == pytest.approx(ALPHA0, abs=1e-8)
    assert r.slope == pytest.approx(SLOPE, rel=1e-6) and 4 <= r.used.sum() <= 5
    assert abs(estimate_misalignment(PSI, fx, fy, Q, alpha0_theory=ALPHA0, eps0=-4.0).eps - eps_true) < 1e-6
    # with 40 s balance noise on every point: rms ~0.03 deg over seeds
    errs = []
    for seed in range(20):
        rng = np.random.default_rng(seed)
        noisy = estimate_misalignment(PSI, fx + SIGMA_FX * rng.standard_normal(PSI.size),
                                      fy + SIGMA_FY * rng.standard_normal(PSI.size), Q, alpha0_theory=ALPHA0)
        errs.append(noisy.eps - eps_true)
    assert np.sqrt(np.mean(np.square(errs))) < 0.05 and np.max(np.abs(errs)) < 0.1


@pytest.mark.parametrize("eps_true", [1.6, -1.2])
def test_misalignment_on_the_plant(plant, eps_true):
    """With the plant's drag the rotation couples eps into CL, yet the true eps stays the fixed point:
    given the zero lift that the same linear fit sees at the true alphas, eps comes back exactly. Given
    the plant's exact zero lift, eps is off by the linear fit's bias (0.04–0.16°): the plant's lift
    slope rises from ~0.08 to ~0.11 /deg across zero lift, so no straight line through 2° steps meets it."""
    psi, fx, fy, q = plant_sweep(plant, eps_true)
    CL, _ = coefficients(fx, fy, psi + eps_true, q)
    band = (CL >= -0.1) & (CL <= 0.7)
    seen, _ = zero_lift_line((psi + eps_true)[band], CL[band])
    assert abs(estimate_misalignment(psi, fx, fy, q, alpha0_theory=seen).eps - eps_true) < 1e-6
    exact = estimate_misalignment(psi, fx, fy, q, alpha0_theory=plant.zero_lift_alpha())
    assert 0.0 < exact.eps - eps_true < 0.2


def test_misalignment_fails_loudly():
    fx, fy = synthetic_sweep(1.6)
    with pytest.raises(RuntimeError, match="did not converge in 5 iterations"):
        estimate_misalignment(PSI, fx, fy, Q, max_iter=5)
    with pytest.raises(RuntimeError, match="did not converge|diverged"):  # the update as printed: eps + 0.5 err
        estimate_misalignment(PSI, fx, fy, Q, gain=-0.5)
    with pytest.raises(RuntimeError, match="did not converge|diverged"):
        estimate_misalignment(PSI, fx, fy, Q, gain=2.5)
    with pytest.raises(ValueError, match="sweep points have CL in"):
        estimate_misalignment(PSI, fx, fy, Q, cl_band=(0.2, 0.3))
    with pytest.raises(ValueError, match="one length"):
        estimate_misalignment(PSI, fx[:-1], fy, Q)


# --- wandering inputs


def test_wander_is_always_feasible_and_inside_its_bounds():
    d = Domain(alpha=(-6.0, 10.0))
    for seed in range(60):
        x = wander(d, 20, seed, order="spread" if seed % 2 else "tour")
        assert x.shape == (20, 6) and np.all(d.feasible(x, tol=0.0))
    x = wander(d, 150, 7)
    assert np.all(d.feasible(x, tol=0.0)) and len(np.unique(x, axis=0)) == 150
    lo, hi = sampling_box(d, fraction=0.5)
    assert np.allclose(lo, [-2, -5, -5, -5, -5, -5]) and np.allclose(hi, [6, 5, 5, 5, 5, 5])
    for seed in range(10):
        x = wander(d, 57, seed, fraction=0.5)
        assert np.all((x >= lo) & (x <= hi)) and np.all(d.feasible(x, tol=0.0))
    box = (np.r_[2.0, np.full(5, -4.0)], np.r_[2.0, np.full(5, 8.0)])  # alpha held at 2 deg
    x = wander(d, 30, 3, bounds=box)
    assert np.all(x[:, 0] == 2.0) and np.all((x[:, 1:] >= -4) & (x[:, 1:] <= 8)) and np.all(d.feasible(x, tol=0.0))
    assert np.array_equal(wander(d, 30, 3, bounds=box), x) and not np.array_equal(wander(d, 30, 4, bounds=box), x)
    with pytest.raises(ValueError, match="meet the TE limit"):
        wander(d, 5, 0, bounds=(np.r_[-6.0, np.full(5, 9.5)], d.hi))
    with pytest.raises(ValueError, match="within the domain box"):
        wander(d, 5, 0, bounds=(d.lo - 1, d.hi))


def path_length(xn):
    return np.linalg.norm(np.diff(xn, axis=0), axis=1).sum()


def test_wander_spreads_better_than_uniform_sampling_and_tours_short():
    d = Domain()
    rng = np.random.default_rng(0)
    cand = d.lo + (d.hi - d.lo) * rng.random((400_000, 6))
    feasible = cand[d.feasible(cand, tol=0.0)]
    test_points = d.normalise(feasible[:20_000])
    uniform_min = np.median([pdist(d.normalise(feasible[20_000 + 150 * k:20_150 + 150 * k])).min()
                             for k in range(20)])
    for seed in range(3):
        x = wander(d, 150, seed, order="spread")
        xn, un = d.normalise(x), d.normalise(feasible[20_000 + 150 * seed:20_150 + 150 * seed])
        assert pdist(xn).min() > 2.5 * uniform_min  # measured ~0.67 against ~0.21
        assert cdist(test_points, xn).min(axis=1).max() < cdist(test_points, un).min(axis=1).max()
        tour = d.normalise(wander(d, 150, seed))
        assert np.allclose(np.sort(tour, axis=0), np.sort(xn, axis=0))  # the same points, reordered
        assert path_length(tour) < 0.6 * path_length(xn)


def test_zero_drift_is_nil_then_the_mean_then_the_line_through_the_zeros():
    drift = ZeroDrift(3)
    assert np.array_equal(drift.offset(5.0), np.zeros(3))  # no zero taken: nothing to correct
    truth = lambda t: np.array([0.2, -0.1, 0.0]) + np.array([1e-3, 2e-3, 0.0]) * t  # noqa: E731
    for t in (0.0, 100.0):
        drift.add(t, truth(t))
    assert drift.offset(1000.0) == pytest.approx(truth(50.0))  # two zeros: their mean, wherever t is
    drift.add(200.0, truth(200.0) + [0.01, -0.01, 0.0])
    # three: the line where its slope stands out of the scatter (Fx, Fy), the mean where it does not (Mz)
    assert drift.rate() == pytest.approx([1.05e-3, 1.95e-3, 0.0])
    assert drift.offset(400.0) == pytest.approx([0.91 / 3 + 1.05e-3 * 300, 0.29 / 3 + 1.95e-3 * 300, 0.0])


def test_zero_drift_keeps_the_mean_while_the_scatter_could_make_the_slope():
    rng = np.random.default_rng(4)
    drift = ZeroDrift(1)
    for t in np.arange(0.0, 1000.0, 200.0):
        drift.add(t, [0.05 + 0.06 * rng.standard_normal()])  # no drift, 20 s zeros' scatter
    assert drift.rate()[0] == 0.0


def test_zero_drift_line_averages_the_scatter_of_many_zeros():
    rng = np.random.default_rng(4)
    drift = ZeroDrift(1)
    T = np.arange(0.0, 4000.0, 200.0)
    for t in T:
        drift.add(t, [0.05 + 1e-4 * t + 0.06 * rng.standard_normal()])  # the default drift, 20 s zeros' scatter
    # twenty zeros: the line's error at the last one is well under one zero's scatter (0.06 N)
    assert drift.rate()[0] == pytest.approx(1e-4, rel=0.3)
    assert abs(drift.offset(T[-1])[0] - (0.05 + 1e-4 * T[-1])) < 0.04


def test_zero_drift_after_a_restart_counts_only_the_zeros_after_it_once_there_is_one():
    drift = ZeroDrift(1)
    for t in (0.0, 100.0, 200.0):
        drift.add(t, [1e-3 * t])
    drift.restart()
    drift.restart()  # twice before a zero: one new segment
    assert drift.offset(300.0) == pytest.approx([0.3])  # no zero since: the segment before
    drift.add(300.0, [-0.5])  # the balance started afresh
    assert drift.rate() == [0.0] and drift.offset(400.0) == pytest.approx([-0.5])
    for t in (350.0, 400.0):
        drift.add(t, [-0.5 + 2e-3 * (t - 300.0)])
    assert drift.rate() == pytest.approx([2e-3]) and drift.offset(500.0) == pytest.approx([-0.1])
    assert drift.starts == [0, 3] and len(drift.t) == 6


@pytest.mark.parametrize("t, F, message", [(np.nan, [0, 0, 0], "finite"), (1.0, [0, np.inf, 0], "finite"),
                                           (1.0, [0, 0], "size")])
def test_zero_drift_refuses_a_bad_zero(t, F, message):
    with pytest.raises(ValueError, match=message):
        ZeroDrift(3).add(t, F)
