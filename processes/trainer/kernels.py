"""The RBF networks' hot loops: C (processes/trainer/_gauss.c) where it was built, numpy otherwise.

numpy vectorises float64 exp only with AVX-512; on an AVX2-only CPU it calls libm once per value (~10 ns
here), and the 216k exps of 150 points x 1440 neurons were 80 % of a prediction and half of a training
iteration. The C versions evaluate four values at a time with AVX2 and FMA (within 1 ulp of libm's exp,
tests/test_kernels.py). The trend's polynomial took numpy ~30 small array operations (~0.1 ms for 150
points), C a few µs. np.exp, numpy_gauss_sum and numpy_polynomial are the references the C ones are tested
against. DSIM_PURE_PYTHON=1 (as for dsim's wire) or a build without a C compiler uses them.

gauss_sum splits its points between THREADS threads (the C loop runs without the GIL), each taking at least
SPLIT_ROWS: a CMA-ES generation's 150 points then take half the time on two cores. DSIM_KERNEL_THREADS=N
sets THREADS (1: this thread alone); by default it is the number of cores this process may run on.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

SPLIT_ROWS = 64  # points per thread at least: handing a part to another thread costs ~20 µs


def numpy_gauss_sum(xa: np.ndarray, coef: np.ndarray, wt: np.ndarray) -> np.ndarray:
    """(n, m) exp(xa @ coef) @ wt.T for xa (n, k), coef (k, N), wt (m, N)."""
    phi = xa @ coef
    np.exp(phi, out=phi)
    return phi @ wt.T


def numpy_polynomial(a: np.ndarray, u: np.ndarray, P: np.ndarray, M: np.ndarray) -> np.ndarray:
    """(n, m) Σ_k P_k a^k + Σ_r a^r Z M_r at points a (n,), u (n, q), with Z = [u, u_i u_j for all i, j]
    (n, q + q²), P (K, m), M (q + q², 3, m): rbf's trend (rbf.polynomial_factors)."""
    n, q = u.shape
    Z = np.hstack([u, (u[:, :, None] * u[:, None, :]).reshape(n, q * q)])
    powers = np.empty((n, max(len(P), 3)))
    powers[:, 0] = 1.0
    powers[:, 1:] = a[:, None]
    np.cumprod(powers[:, 1:], axis=1, out=powers[:, 1:])
    m = M.shape[2]
    return powers[:, :len(P)] @ P + np.einsum("nr,nrm->nm", powers[:, :3], (Z @ M.reshape(len(M), 3 * m)).reshape(n, 3, m))


def _c_exp(a: np.ndarray) -> np.ndarray:
    out = np.array(a, dtype=float, order="C")  # a copy: np.exp's contract
    _gauss.exp(out)
    return out


def _c_gauss_sum(xa: np.ndarray, coef: np.ndarray, wt: np.ndarray) -> np.ndarray:
    xa, coef, wt = (np.ascontiguousarray(a, dtype=float) for a in (xa, coef, wt))
    out = np.empty((len(xa), len(wt)))
    parts = min(THREADS, len(xa) // SPLIT_ROWS)
    if parts < 2:
        _gauss.gauss_sum(xa, coef, wt, out)
        return out
    edges = [len(xa) * k // parts for k in range(parts + 1)]
    pool = _pool()
    others = [pool.submit(_gauss.gauss_sum, xa[a:b], coef, wt, out[a:b]) for a, b in zip(edges[1:-1], edges[2:])]
    _gauss.gauss_sum(xa[:edges[1]], coef, wt, out[:edges[1]])
    for f in others:
        f.result()
    return out


_pools: dict[int, ThreadPoolExecutor] = {}


def _pool() -> ThreadPoolExecutor:
    """THREADS - 1 helper threads of this process (a forked child gets its own: its parent's do not exist in it)."""
    pid = os.getpid()
    if pid not in _pools:
        _pools.clear()
        _pools[pid] = ThreadPoolExecutor(THREADS - 1, thread_name_prefix="gauss_sum")
    return _pools[pid]


def _c_polynomial(a: np.ndarray, u: np.ndarray, P: np.ndarray, M: np.ndarray) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    if u.dtype != np.float64 or (u.ndim == 2 and u.shape[1] > 1 and u.strides[1] != u.itemsize):
        u = np.ascontiguousarray(u, dtype=float)  # the C loop takes strided rows (x[:, 1:]), not strided columns
    out = np.empty((len(a), P.shape[1]))
    _gauss.polynomial(a, u, P, M, out)
    return out


try:
    if os.environ.get("DSIM_PURE_PYTHON"):
        raise ImportError("DSIM_PURE_PYTHON is set")
    from processes.trainer import _gauss
except ImportError:
    _gauss = None


def _threads() -> int:
    """DSIM_KERNEL_THREADS, else the cores this process may run on."""
    value = os.environ.get("DSIM_KERNEL_THREADS", "")
    if not value:
        return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    if not value.isdigit() or int(value) < 1:
        raise ValueError(f"DSIM_KERNEL_THREADS={value!r}: must be a whole number >= 1")
    return int(value)


THREADS = 1 if _gauss is None else _threads()  # gauss_sum's threads (numpy's runs in one)
SIMD = "numpy" if _gauss is None else _gauss.simd()  # which exp runs: "avx2", "libm" (C, one at a time) or "numpy"
exp = np.exp if _gauss is None else _c_exp  # np.exp of a float64 array, as a new array
gauss_sum = numpy_gauss_sum if _gauss is None else _c_gauss_sum
polynomial = numpy_polynomial if _gauss is None else _c_polynomial
