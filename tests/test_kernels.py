"""The RBF networks' C loops (processes/trainer/_gauss.c) against their numpy references (kernels.py)."""

from __future__ import annotations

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
