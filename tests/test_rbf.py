"""The onboard model's RBF networks (paper eq. 10) and their Adagrad training (eq. 11)."""

from __future__ import annotations

import io

import numpy as np
import pytest

from processes.optimiser.domain import Domain
from processes.trainer.rbf import (
    GROUPS,
    OnboardModel,
    drag_features,
    drag_groups,
    evidence_ridge,
    lift_features,
    trend_features,
)


def perturbed(sizes=(3, 4), dim=3, seed=1, trend=False) -> OnboardModel:
    """A small model with random (nonzero) weights, bias and standardisation, so every gradient is alive."""
    rng = np.random.default_rng(seed)
    d = OnboardModel(sizes, dim, seed=seed, trend=trend).to_arrays()
    if trend:
        d["trend"] = rng.normal(0.0, 0.3, d["trend"].shape)
    d["log_sigma"] += rng.normal(0.0, 0.2, d["log_sigma"].shape)
    d["weights"] = rng.normal(0.0, 1.0, d["weights"].shape)
    d["bias"] = rng.normal(0.0, 1.0, d["bias"].shape)
    d["y_mean"], d["y_scale"] = rng.normal(0.0, 1.0, len(sizes)), rng.uniform(0.05, 2.0, len(sizes))
    return OnboardModel.from_arrays(d)


def eq10(model: OnboardModel, x: np.ndarray) -> np.ndarray:
    """Each network by itself, neuron by neuron, straight from eq. 10 (and the standardisation)."""
    p = model.parameters()
    sigma = np.exp(p["log_sigma"])
    y = np.tile(p["bias"], (len(x), 1))
    for j, m in enumerate(model.owner):
        y[:, m] += p["weights"][j] * np.exp(-np.sum((x - p["centres"][j]) ** 2, axis=1) / (2 * sigma[j] ** 2))
    return y * model.y_scale + model.y_mean


def polar(xn: np.ndarray) -> np.ndarray:
    """A smooth wing-like (CL, CD) of physical (alpha, u): CL ~0…1 linear in alpha, CD ~0.02…0.1 quadratic."""
    x = Domain().physical(xn)
    a, u = x[:, 0], x[:, 1:]
    cl = 0.06 * (a + 6.0) + 0.006 * (u[:, 0] + 0.5 * u[:, 1])
    cd = 0.02 + 0.07 * cl**2 + 1e-4 * (u[:, 2] ** 2 + u[:, 3] * u[:, 4])
    return np.column_stack((cl, cd))


@pytest.mark.parametrize("trend", [False, True])
def test_gradients_match_central_differences(trend):
    model = perturbed(trend=trend)
    rng = np.random.default_rng(2)
    x, y = rng.uniform(-1, 1, (9, model.dim)), rng.normal(0.0, 1.0, (9, model.n_out))
    _, grad = model.loss_and_gradient(x, y)
    h = 1e-6
    for name in GROUPS:
        assert np.any(grad[name] != 0.0), name
        fd = np.zeros_like(grad[name])
        for i in np.ndindex(fd.shape):
            loss = []
            for step in (h, -h):
                d = model.to_arrays()
                d[name][i] += step
                loss.append(OnboardModel.from_arrays(d).loss_and_gradient(x, y)[0])
            fd[i] = (loss[0] - loss[1]) / (2 * h)
        np.testing.assert_allclose(grad[name], fd, rtol=1e-6, atol=1e-8, err_msg=name)


def test_fused_evaluation_equals_the_networks_apart():
    rng = np.random.default_rng(3)
    small = perturbed(sizes=(5, 8), dim=6)
    x = rng.uniform(-1, 1, (20, 6))
    np.testing.assert_allclose(small.predict(x), eq10(small, x), rtol=1e-12, atol=1e-12)
    big = perturbed(sizes=(500, 940), dim=6)
    x = rng.uniform(-1, 1, (150, 6))
    fused = big.predict(x)
    assert fused.shape == (150, 2) and fused.dtype == np.float64
    for m in range(2):
        alone = big.network(m)
        assert alone.sizes == (big.sizes[m],)
        np.testing.assert_allclose(alone.predict(x)[:, 0], fused[:, m], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(big.predict(x[7]), fused[7], rtol=1e-12, atol=1e-12)  # one point: (n_out,)


def test_training_both_at_once_equals_training_each():
    rng = np.random.default_rng(4)
    x = rng.uniform(-1, 1, (45, 6))
    y = polar(x)
    pair = OnboardModel((20, 30), seed=5)
    alone = [pair.network(0), pair.network(1)]
    for _ in range(2):
        pair.train(x, y)
        for m, net in enumerate(alone):
            net.train(x, y[:, m:m + 1])
    for m, net in enumerate(alone):
        split = pair.network(m).to_arrays()
        for key, a in net.to_arrays().items():
            np.testing.assert_allclose(split[key], a, rtol=1e-10, atol=1e-13, err_msg=key)


def test_training_learns_a_smooth_function_and_generalises():
    rng = np.random.default_rng(6)
    x, x_val = rng.uniform(-1, 1, (165, 6)), rng.uniform(-1, 1, (400, 6))
    y, y_val = polar(x), polar(x_val)
    width = np.ptp(y_val, axis=0)  # NRMSE as the paper's Table II
    model = OnboardModel(seed=0)
    before = model.rmse(x_val, y_val) / width
    for _ in range(10):
        model.train(x, y)
    train, val = model.rmse(x, y) / width, model.rmse(x_val, y_val) / width
    assert np.all(train < 0.06), train
    assert np.all(val < 0.12), val
    assert np.all(val < 0.25 * before), (val, before)


def test_adagrad_state_accumulates_across_calls():
    rng = np.random.default_rng(7)
    x = rng.uniform(-1, 1, (40, 6))
    y = polar(x)
    model = OnboardModel((10, 15))
    model.train(x, y, epochs=3)
    first = model.to_arrays()
    model.train(x, y, epochs=3)
    second = model.to_arrays()
    assert model.calls == 2
    for name in GROUPS:
        g1, g2 = first["G_" + name], second["G_" + name]
        assert np.all(g1 > 0) and np.all(g2 >= g1) and np.sum(g2) > np.sum(g1), name
    forgetful = dict(first, **{"G_" + name: np.zeros_like(first["G_" + name]) for name in GROUPS})
    restarted = OnboardModel.from_arrays(forgetful)
    restarted.train(x, y, epochs=3)  # the same call with a fresh accumulator moves further
    step_kept = np.abs(second["weights"] - first["weights"]).sum()
    step_fresh = np.abs(restarted.to_arrays()["weights"] - first["weights"]).sum()
    assert step_fresh > 1.5 * step_kept


@pytest.mark.parametrize("trend", [False, True])
def test_serialisation_round_trips_exactly(trend):
    rng = np.random.default_rng(8)
    x, xq = rng.uniform(-1, 1, (50, 6)), rng.uniform(-1, 1, (30, 6))
    y = polar(x)
    model = OnboardModel((12, 18), seed=3, trend=trend)
    model.predict(xq)  # fill the evaluation cache, which training must refresh
    model.train(x, y, epochs=4)
    blob = io.BytesIO()
    np.savez(blob, **model.to_arrays())  # as a trainer would publish it
    blob.seek(0)
    with np.load(blob) as f:
        copy = OnboardModel.from_arrays(dict(f))
    np.testing.assert_array_equal(copy.predict(xq), model.predict(xq))
    for m in (model, copy):
        m.train(x, y, epochs=4)
    np.testing.assert_array_equal(copy.predict(xq), model.predict(xq))
    a, b = model.to_arrays(), copy.to_arrays()
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    a["weights"][:] = 0.0  # to_arrays hands out copies
    assert np.any(model.parameters()["weights"] != 0.0)


def test_bad_inputs_raise_naming_the_problem():
    model = OnboardModel((4, 5))
    x, y = np.zeros((6, 6)), np.zeros((6, 2))
    with pytest.raises(ValueError, match=r"x must have shape \(\.\.\., 6\), got \(6, 5\)"):
        model.predict(np.zeros((6, 5)))
    with pytest.raises(ValueError, match=r"x must have shape \(n, 6\), got \(6,\)"):
        model.train(np.zeros(6), y)
    with pytest.raises(ValueError, match=r"y must have shape \(n, 2\), got \(6,\)"):
        model.train(x, np.zeros(6))
    with pytest.raises(ValueError, match="x has 6 samples but y has 5"):
        model.train(x, np.zeros((5, 2)))
    with pytest.raises(ValueError, match="no samples"):
        model.rmse(np.zeros((0, 6)), np.zeros((0, 2)))
    bad = x.copy()
    bad[4, 2] = np.nan
    with pytest.raises(ValueError, match=r"x has NaN/inf in sample\(s\) \[4\]"):
        model.train(bad, y)
    bad = y.copy()
    bad[[1, 3], 0] = np.inf
    with pytest.raises(ValueError, match=r"y has NaN/inf in sample\(s\) \[1, 3\]"):
        model.train(x, bad)
    with pytest.raises(ValueError, match="epochs 0"):
        model.train(x, y, epochs=0)
    assert model.calls == 0  # nothing was trained by the rejected calls
    with pytest.raises(ValueError, match="bad model"):
        OnboardModel((4, 0))
    d = model.to_arrays()
    d["bias"] = np.zeros(3)
    with pytest.raises(ValueError, match=r"bias has shape \(3,\), expected \(2,\)"):
        OnboardModel.from_arrays(d)
    with pytest.raises(ValueError, match="read-only"):
        model.parameters()["centres"][0, 0] = 1.0


def test_the_model_blob_round_trips_with_its_count_and_domain():
    from processes.trainer.blob import pack_model, unpack_model

    model = OnboardModel((5, 7), seed=3)
    blob = unpack_model(pack_model(model, 42, (-6.0, 8.0), (-10.0, 10.0)))
    assert (blob.trained_on, blob.alpha, blob.u) == (42, (-6.0, 8.0), (-10.0, 10.0))
    x = np.random.default_rng(0).uniform(-1, 1, (9, 6))
    np.testing.assert_array_equal(blob.model.predict(x), model.predict(x))


def test_the_trend_is_a_polynomial_fit_that_the_networks_learn_on_top_of():
    """polar() is a polynomial inside the trend's span: the trend alone fits it, the networks learn ~0."""
    rng = np.random.default_rng(9)
    x, xq = rng.uniform(-1, 1, (120, 6)), rng.uniform(-1, 1, (200, 6))
    model = OnboardModel((12, 18), seed=3, trend=True)
    model.train(x, polar(x))
    F = trend_features(x)
    assert model.trend.shape == (drag_features(F[:1], F[:1, 0]).shape[1], 2) and np.all(model.y_mean == 0.0)
    np.testing.assert_allclose(model.predict(xq), polar(xq), atol=2e-4)
    lift = np.linalg.lstsq(F, polar(x)[:, 0], rcond=None)[0]  # the lift's ridge is barely felt
    np.testing.assert_allclose(model.trend[:F.shape[1], 0], lift, atol=1e-3)
    assert np.all(model.trend[F.shape[1]:, 0] == 0.0)  # the lift's trend has trend_features' terms only
    # CD's trend is a polynomial in (CL, u): its first input is the CL trend (over twice CL's scale)
    G = drag_features(F, F @ lift / (2.0 * model.y_scale[0]))
    np.testing.assert_allclose(G @ model.trend[:, 1], polar(x)[:, 1], atol=2e-5)
    for m in range(2):  # each output alone keeps its own trend column
        np.testing.assert_allclose(model.network(m).predict(xq)[:, 0], model.predict(xq)[:, m], rtol=1e-12)


def test_drag_features_add_the_high_powers_and_the_lift_times_the_shape_products():
    rng = np.random.default_rng(13)
    x, lift = rng.uniform(-1, 1, (7, 6)), rng.uniform(0, 1, 7)
    F = trend_features(x)
    G = drag_features(F, lift)
    i, j = np.triu_indices(5)
    uu = x[:, 1:][:, i] * x[:, 1:][:, j]
    expected = np.column_stack([lift_features(F, lift), lift[:, None] ** [5, 6, 7], lift[:, None] * uu])
    np.testing.assert_allclose(G, expected, rtol=1e-14)
    assert len(drag_groups(5)) == G.shape[1] and drag_groups(5)[0] == -1 and np.all(drag_groups(5)[1:] >= 0)


def log_evidence(Z: np.ndarray, y: np.ndarray, groups: np.ndarray, log_lam: np.ndarray, log_beta: float) -> float:
    """ln p(y | precisions) of Bayesian linear regression (Bishop eq. 3.86), one prior precision per group,
    none (a flat prior) on the columns of group -1."""
    lam, beta = np.exp(log_lam), np.exp(log_beta)
    prior = np.where(groups < 0, 0.0, lam[np.maximum(groups, 0)])
    A = beta * Z.T @ Z + np.diag(prior)
    m = beta * np.linalg.solve(A, Z.T @ y)
    E = 0.5 * beta * np.sum((y - Z @ m) ** 2) + 0.5 * np.sum(prior * m * m)
    return (0.5 * np.sum(np.log(prior[groups >= 0])) + 0.5 * len(y) * log_beta - E
            - 0.5 * np.linalg.slogdet(A)[1] - 0.5 * len(y) * np.log(2 * np.pi))


def test_evidence_ridge_is_the_posterior_mean_at_the_evidence_maximum():
    """Against a direct maximisation of the log evidence over the precisions and the noise (scipy)."""
    from scipy.optimize import minimize

    rng = np.random.default_rng(14)
    n = 80
    X = rng.normal(size=(n, 5))
    Z = np.column_stack([np.ones(n), (X - X.mean(0)) / X.std(0)])  # already standardised: evidence_ridge's own
    groups = np.array([-1, 0, 0, 1, 1, 1])
    y = Z @ np.array([0.7, 1.0, -0.5, 0.2, -0.1, 0.05]) + rng.normal(0.0, 0.3, n)
    b = evidence_ridge(Z, y, groups)
    best = minimize(lambda p: -log_evidence(Z, y, groups, p[:2], p[2]), np.zeros(3), method="Nelder-Mead",
                    options={"xatol": 1e-9, "fatol": 1e-12, "maxiter": 20000})
    lam, beta = np.exp(best.x[:2]), np.exp(best.x[2])
    prior = np.where(groups < 0, 0.0, lam[np.maximum(groups, 0)])
    m = beta * np.linalg.solve(beta * Z.T @ Z + np.diag(prior), Z.T @ y)
    np.testing.assert_allclose(b, m, rtol=1e-4, atol=1e-6)


def test_evidence_ridge_shrinks_the_group_the_data_do_not_need():
    """Terms that only fit the scatter get shrunk towards 0, where least squares fits them: off the samples,
    the fit is nearer the truth than least squares'; with no scatter it is least squares."""
    rng = np.random.default_rng(15)
    n = 60
    X, Xq = rng.uniform(-1, 1, (n, 12)), rng.uniform(-1, 1, (500, 12))
    groups = np.repeat([-1, 0, 1], [1, 2, 10])
    with_one = lambda a: np.column_stack([np.ones(len(a)), a])  # noqa: E731
    truth = lambda a: 0.5 + a[:, 0] - 2.0 * a[:, 1]  # noqa: E731 - the second group's 10 terms are not in it
    y = truth(X) + rng.normal(0.0, 0.5, n)
    b = evidence_ridge(with_one(X), y, groups)
    ls = np.linalg.lstsq(with_one(X), y, rcond=None)[0]
    assert np.max(np.abs(b[3:])) < 0.2 * np.max(np.abs(ls[3:]))
    err = lambda c: np.sqrt(np.mean((with_one(Xq) @ c - truth(Xq)) ** 2))  # noqa: E731
    assert err(b) < 0.8 * err(ls)
    np.testing.assert_allclose(evidence_ridge(with_one(X), truth(X), groups)[:3], [0.5, 1.0, -2.0], atol=1e-6)
    constant = evidence_ridge(with_one(X), np.full(n, 0.03), groups)  # no scatter to infer a noise from
    np.testing.assert_allclose(constant, np.r_[0.03, np.zeros(12)], rtol=1e-14, atol=0.0)


def test_lift_features_are_the_trend_features_of_the_points_with_the_lift_as_first_input():
    rng = np.random.default_rng(11)
    for dim in (2, 3, 6):
        x, lift = rng.uniform(-1, 1, (7, dim)), rng.uniform(0, 1, 7)
        with_lift = np.column_stack([lift, x[:, 1:]])
        np.testing.assert_allclose(lift_features(trend_features(x), lift), trend_features(with_lift), rtol=1e-14)


def test_the_drag_trend_fits_a_polar_in_lift_that_alpha_cannot():
    """CD = k CL(alpha, u)², CL nonlinear in alpha: a polynomial in (CL, u) exactly, not one in (alpha, u)."""
    rng = np.random.default_rng(12)
    x, xq = rng.uniform(-1, 1, (120, 6)), rng.uniform(-1, 1, (300, 6))

    def f(x):
        cl = 0.6 + 0.5 * x[:, 0] + 0.2 * x[:, 0] ** 3 + 0.1 * x[:, 1]
        return np.column_stack([cl, 0.02 + 0.07 * cl**2 + 0.003 * x[:, 2] ** 2])

    model = OnboardModel((12, 18), seed=3, trend=True)
    model.train(x, f(x))
    F = trend_features(x)
    in_alpha = F @ np.linalg.lstsq(F, f(x)[:, 1], rcond=None)[0] - f(x)[:, 1]
    err = model.predict(xq)[:, 1] - f(xq)[:, 1]
    assert np.sqrt(np.mean(err**2)) < 0.1 * np.sqrt(np.mean(in_alpha**2))


def test_the_trend_generalises_where_the_networks_alone_do_not():
    """Few samples in six dimensions (the experiment's situation): the trend's error off the samples is a
    fraction of the networks' alone, on a smooth wing-like function."""
    rng = np.random.default_rng(10)
    x, x_val = rng.uniform(-1, 1, (80, 6)), rng.uniform(-1, 1, (400, 6))
    y, y_val = polar(x), polar(x_val)
    alone, trended = OnboardModel(seed=0), OnboardModel(seed=0, trend=True, width=2.0)
    for _ in range(5):
        alone.train(x, y)
        trended.train(x, y)
    assert np.all(trended.rmse(x_val, y_val) < 0.2 * alone.rmse(x_val, y_val))
