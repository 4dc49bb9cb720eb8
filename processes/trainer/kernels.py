"""The RBF networks' two hot loops: C (processes/trainer/_gauss.c) where it was built, numpy otherwise.

numpy vectorises float64 exp only with AVX-512; on an AVX2-only CPU it calls libm once per value (~10 ns
here), and the 216k exps of 150 points x 1440 neurons were 80 % of a prediction and half of a training
iteration. The C versions evaluate four values at a time with AVX2 and FMA (within 1 ulp of libm's exp,
tests/test_kernels.py). np.exp and numpy_gauss_sum are the references the C ones are tested against.
DSIM_PURE_PYTHON=1 (as for dsim's wire) or a build without a C compiler uses them.
"""

from __future__ import annotations

import os

import numpy as np


def numpy_gauss_sum(xa: np.ndarray, coef: np.ndarray, wt: np.ndarray) -> np.ndarray:
    """(n, m) exp(xa @ coef) @ wt.T for xa (n, k), coef (k, N), wt (m, N)."""
    phi = xa @ coef
    np.exp(phi, out=phi)
    return phi @ wt.T


def _c_exp(a: np.ndarray) -> np.ndarray:
    out = np.array(a, dtype=float, order="C")  # a copy: np.exp's contract
    _gauss.exp(out)
    return out


def _c_gauss_sum(xa: np.ndarray, coef: np.ndarray, wt: np.ndarray) -> np.ndarray:
    xa, coef, wt = (np.ascontiguousarray(a, dtype=float) for a in (xa, coef, wt))
    out = np.empty((len(xa), len(wt)))
    _gauss.gauss_sum(xa, coef, wt, out)
    return out


try:
    if os.environ.get("DSIM_PURE_PYTHON"):
        raise ImportError("DSIM_PURE_PYTHON is set")
    from processes.trainer import _gauss
except ImportError:
    _gauss = None

SIMD = "numpy" if _gauss is None else _gauss.simd()  # which exp runs: "avx2", "libm" (C, one at a time) or "numpy"
exp = np.exp if _gauss is None else _c_exp  # np.exp of a float64 array, as a new array
gauss_sum = numpy_gauss_sum if _gauss is None else _c_gauss_sum
