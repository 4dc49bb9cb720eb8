"""The RBF networks' C loops (processes/trainer/_gauss.c) against their numpy references (kernels.py)."""

from __future__ import annotations

import os
import threading

import numpy as np
import pytest

from processes.trainer import kernels

_gauss = pytest.importorskip("processes.trainer._gauss", reason="the C extension was not built")


@pytest.fixture(params=["avx2", "libm"])
def simd(request):
    """Each C path in turn; avx2 only where the CPU has it."""
    if _gauss.simd(request.param == "avx2") != request.param:
        pytest.skip("this CPU has no AVX2 and FMA")
    yield request.param
    _gauss.simd(True)


def ulps(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance in units in the last place between float64 arrays of one sign (exp's results: >= 0)."""
    return np.abs(a.view(np.int64) - b.view(np.int64))


def test_exp_is_within_one_ulp_of_libm_over_its_whole_range(simd):
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.uniform(-0.4, 0.4, 100_001), rng.uniform(-30.0, 0.0, 100_001),
                        rng.uniform(-708.0, 709.78, 100_001),
                        rng.uniform(-745.2, -708.0, 10_001)])  # results below DBL_MIN: subnormal, then 0
    assert ulps(kernels.exp(x), np.exp(x)).max() <= 1


def test_exp_of_special_values_is_libms():
    x = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 1e-300, -1e-300, 709.782712893384, 709.79,
                  -745.1332191019411, -745.14, -746.0, -1e4, 1e4])  # the last 1..3 go through the padded lanes
    with np.errstate(over="ignore"):
        want = np.exp(x)
    for n in range(1, len(x) + 1):  # every length: whole lanes and the tail
        np.testing.assert_array_equal(kernels.exp(x[:n]), want[:n])


def test_exp_returns_a_new_array_like_np_exp():
    x = np.linspace(-2.0, 1.0, 12).reshape(3, 4)[:, ::2]  # not contiguous
    y = kernels.exp(x)
    assert y.shape == (3, 2) and y.dtype == np.float64 and not np.shares_memory(x, y)
    np.testing.assert_allclose(y, np.exp(x), rtol=3e-16)
    assert x[0, 0] == -2.0


@pytest.mark.parametrize(("n", "N", "m"), [(1, 1, 1), (3, 5, 2), (150, 1440, 2), (7, 1443, 3), (2, 4, 9)])
def test_gauss_sum_is_the_product_of_the_exps_with_the_weights(simd, n, N, m):
    rng = np.random.default_rng(n * N + m)
    k = 8
    xa, coef = rng.uniform(-1, 1, (n, k)), rng.normal(0.0, 1.0, (k, N))
    wt = rng.normal(0.0, 1.0, (m, N))
    got = kernels.gauss_sum(xa, coef, wt)
    want = kernels.numpy_gauss_sum(xa, coef, wt)
    assert got.shape == (n, m)
    scale = np.exp(xa @ coef) @ np.abs(wt).T  # the sum of the terms' sizes: what rounding is relative to
    assert np.all(np.abs(got - want) <= 1e-14 * scale)


def test_gauss_sum_refuses_what_does_not_fit_naming_it():
    xa, coef, wt, out = np.zeros((3, 8)), np.zeros((8, 10)), np.zeros((2, 10)), np.zeros((3, 2))
    _gauss.gauss_sum(xa, coef, wt, out)
    with pytest.raises(TypeError, match="coef must be a C-contiguous float64 array of 2 dimensions"):
        _gauss.gauss_sum(xa, coef.astype(np.float32), wt, out)
    with pytest.raises(TypeError, match="out must be a C-contiguous, writable float64 array"):
        _gauss.gauss_sum(xa, coef, wt, out.T)
    with pytest.raises(TypeError, match="wt must be a numpy array, got list"):
        _gauss.gauss_sum(xa, coef, [[0.0] * 10] * 2, out)
    with pytest.raises(ValueError, match=r"xa \(3, 8\), coef \(8, 10\), wt \(2, 11\), out \(3, 2\) do not fit"):
        _gauss.gauss_sum(xa, coef, np.zeros((2, 11)), out)
    with pytest.raises(ValueError, match="k >= 1"):
        _gauss.gauss_sum(np.zeros((3, 0)), np.zeros((0, 10)), wt, out)
    with pytest.raises(TypeError, match="a must be a C-contiguous, writable float64 array"):
        _gauss.exp(np.zeros(3, dtype=np.int64))
    with pytest.raises(TypeError, match="takes 4 arguments"):
        _gauss.gauss_sum(xa, coef, wt)


@pytest.mark.parametrize(("threads", "n"), [(2, 150), (3, 200), (2, 127), (8, 130)])
def test_gauss_sum_split_between_threads_gives_what_one_thread_does(monkeypatch, threads, n):
    if kernels._gauss is None:
        pytest.skip("DSIM_PURE_PYTHON is set: numpy's gauss_sum, in one thread")
    rng = np.random.default_rng(n)
    xa, coef, wt = rng.uniform(-1, 1, (n, 8)), rng.normal(0.0, 1.0, (8, 1441)), rng.normal(0.0, 1.0, (2, 1441))
    monkeypatch.setattr(kernels, "THREADS", 1)
    alone = kernels.gauss_sum(xa, coef, wt)
    monkeypatch.setattr(kernels, "THREADS", threads)
    monkeypatch.setattr(kernels, "_pools", {})
    parts, c_gauss_sum = [], _gauss.gauss_sum

    def recorded(xa, *args):
        parts.append((threading.current_thread().name, len(xa)))
        c_gauss_sum(xa, *args)

    monkeypatch.setattr(_gauss, "gauss_sum", recorded)
    split = kernels.gauss_sum(xa, coef, wt)
    np.testing.assert_array_equal(split, alone)  # every point's sums are computed as they were, by whichever thread
    want = min(threads, n // kernels.SPLIT_ROWS)
    assert len(parts) == want and sum(k for _, k in parts) == n and min(k for _, k in parts) >= kernels.SPLIT_ROWS
    assert sum(name.startswith("gauss_sum") for name, _ in parts) == want - 1  # the others ran on the helpers


def polynomial_cases():
    """(a, u, F, c): random points, trend_features or drag_features F of them, coefficients c (p, m)."""
    from processes.trainer.rbf import drag_features, trend_features
    rng = np.random.default_rng(4)
    for dim in (6, 3, 1):
        x = rng.uniform(-1, 1, (11, dim))
        F = trend_features(x)
        lift = rng.uniform(-1, 1.2, 11)
        G = drag_features(F, lift)
        yield x[:, 0], x[:, 1:], F, rng.normal(0.0, 1.0, (F.shape[1], 2))
        yield lift, x[:, 1:], G, rng.normal(0.0, 1.0, (G.shape[1], 1))


@pytest.mark.parametrize("case", list(polynomial_cases()), ids=lambda c: f"q{c[1].shape[1]}-p{c[2].shape[1]}")
def test_polynomial_is_the_trend_features_product_without_building_them(case):
    from processes.trainer.rbf import polynomial_factors
    a, u, F, c = case
    P, M = polynomial_factors(c, u.shape[1])
    want = F @ c
    scale = np.abs(F) @ np.abs(c)
    for fn in (kernels.polynomial, kernels.numpy_polynomial):
        got = fn(a, u, P, M)
        assert got.shape == want.shape
        assert np.all(np.abs(got - want) <= 1e-14 * scale)


def test_polynomial_takes_strided_rows_and_refuses_what_does_not_fit_naming_it():
    rng = np.random.default_rng(5)
    x, P, M = rng.uniform(-1, 1, (6, 4)), rng.normal(0.0, 1.0, (8, 2)), rng.normal(0.0, 1.0, (12, 3, 2))
    out = np.empty((6, 2))
    _gauss.polynomial(x[:, 0], x[:, 1:], P, M, out)  # a column and the rows' tails, as the trend passes them
    np.testing.assert_allclose(out, kernels.numpy_polynomial(x[:, 0].copy(), x[:, 1:].copy(), P, M), rtol=1e-13)
    with pytest.raises(TypeError, match="u must be a float64 array of 2 dimensions, its rows contiguous"):
        _gauss.polynomial(x[:, 0], x[:, ::-1][:, :3].T.copy().T, P, M, out)
    with pytest.raises(TypeError, match="a must be a float64 array of 1 dimension"):
        _gauss.polynomial(x[:, :1], x[:, 1:], P, M, out)
    with pytest.raises(TypeError, match="M must be a C-contiguous float64 array of 3 dimensions"):
        _gauss.polynomial(x[:, 0], x[:, 1:], P, M[:, :, :1], out)
    with pytest.raises(ValueError, match=r"M \(12, 3, 1\), out \(6, 2\) do not fit"):
        _gauss.polynomial(x[:, 0], x[:, 1:], P, np.zeros((12, 3, 1)), out)
    with pytest.raises(TypeError, match="takes 5 arguments"):
        _gauss.polynomial(x[:, 0], x[:, 1:], P, M)


def test_the_kernel_threads_come_from_the_environment_or_the_cores(monkeypatch):
    monkeypatch.setenv("DSIM_KERNEL_THREADS", "3")
    assert kernels._threads() == 3
    monkeypatch.delenv("DSIM_KERNEL_THREADS")
    assert kernels._threads() == len(os.sched_getaffinity(0))
    for bad in ("0", "two", "-1"):
        monkeypatch.setenv("DSIM_KERNEL_THREADS", bad)
        with pytest.raises(ValueError, match=f"DSIM_KERNEL_THREADS='{bad}': must be a whole number >= 1"):
            kernels._threads()


def test_a_model_predicts_the_same_from_points_in_any_memory_order():
    from processes.trainer.rbf import OnboardModel
    rng = np.random.default_rng(6)
    model = OnboardModel((20, 30), seed=2, trend=True)
    x = rng.uniform(-1, 1, (40, 6))
    model.train(np.asfortranarray(x), np.column_stack([x[:, 0], x[:, 1] ** 2]))  # the trend's targets too
    xq = rng.uniform(-1, 1, (9, 6))
    np.testing.assert_array_equal(model.predict(np.asfortranarray(xq)), model.predict(xq))
    np.testing.assert_array_equal(model.predict(xq.astype(np.float32)), model.predict(xq.astype(np.float32).astype(float)))
