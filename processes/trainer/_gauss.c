/* processes.trainer._gauss: the Gaussian RBF networks' hot loops in C (processes/trainer/kernels.py holds the
 * numpy reference of each, and the choice between them).
 *
 * exp(a) is np.exp(a, out=a) of a C-contiguous float64 array.
 * gauss_sum(xa, coef, wt, out) is out = np.exp(xa @ coef) @ wt.T, for xa (n, k), coef (k, N), wt (m, N),
 * out (n, m), all C-contiguous float64, without the (n, N) intermediate: per point, its N exponents, their
 * exp and their weighted sums, in a row that stays in L1.
 *
 * Why C: numpy vectorises float64 exp only with AVX-512; on an AVX2 machine (this VM, on some days) it calls
 * libm once per value, ~5-10 ns, and the exp of 150 points x 1440 neurons was 80 % of a prediction. Here, on
 * a CPU with AVX2 and FMA (checked at run time), exp is evaluated four values at a time: x = k ln2 + r with
 * |r| <= ln2/2 (Cody-Waite, ln2 in two parts), exp(r) by a polynomial (C below), times 2^k: added to the
 * exponent bits where the result is a normal number, else built in two halves so that results that
 * overflow or are subnormal come out as libm's (inf, subnormal, 0). Accuracy: within 1 ulp of libm's exp
 * (tests/test_kernels.py); NaN gives NaN. Without AVX2 (or after simd(False)) both functions use libm's exp.
 * Neither touches a Python object between its checks and its return, so both release the GIL.
 *
 * polynomial(a, u, P, M, out) is rbf.polynomial, the trend: out[i] = sum_k P[k] a_i^k + sum_r a_i^r Z_i M[:, r]
 * with Z_i = [u_i, u_i u_i^T flattened], for a (n,), u (n, q) (rows may be strided, as x[:, 1:] is), P (K, m),
 * M (q + q^2, 3, m), out (n, m); Horner's scheme in a, per point. numpy spent ~100 us on the ~30 small array
 * operations of one prediction's trend; this is a few us.
 */
#define PY_SSIZE_T_CLEAN
#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#include <Python.h>
#include <numpy/arrayobject.h>
#include <math.h>
#include <string.h>

#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
#define HAVE_AVX2_PATH 1
#include <immintrin.h>
#endif

static int use_avx2;

#ifdef HAVE_AVX2_PATH
#define AVX2 __attribute__((target("avx2,fma")))

static inline AVX2 __m256d pow2(__m128i k) { /* 2^k for k in [-1022, 1023], four lanes */
    __m256i biased = _mm256_cvtepi32_epi64(_mm_add_epi32(k, _mm_set1_epi32(1023)));
    return _mm256_castsi256_pd(_mm256_slli_epi64(biased, 52));
}

/* exp(r) - 1 - r = r^2 (C[0] + C[1] r + ... + C[10] r^10) on |r| <= ln2/2: the interpolating polynomial of
 * (e^r - 1 - r) / r^2 at the 11 Chebyshev nodes of that interval, worked out in 60-digit arithmetic
 * (mpmath) and rounded to double; its own error is 0.003 ulp of exp (Taylor's 1/(k+2)! to the same degree
 * would be 1.5 ulp) */
static const double C[11] = {0.5, 0.1666666666666667, 0.04166666666666667, 0.008333333333326141,
                             0.0013888888888883752, 0.00019841269874800493, 2.4801587325533363e-05,
                             2.7557255425746435e-06, 2.7557273661348637e-07, 2.510520637395701e-08,
                             2.0914679376583935e-09};

/* x = k ln2 + r, |r| <= ln2/2, and p = exp(r) */
static inline AVX2 void reduce(__m256d x, __m256d *p, __m128i *k) {
    __m256d kd = _mm256_round_pd(_mm256_mul_pd(x, _mm256_set1_pd(1.4426950408889634)),
                                 _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
    __m256d r = _mm256_fnmadd_pd(kd, _mm256_set1_pd(6.93147180369123816490e-01), x); /* ln2's high part */
    r = _mm256_fnmadd_pd(kd, _mm256_set1_pd(1.90821492927058770002e-10), r);         /* and its low part */
    /* C's polynomial by Estrin's scheme (four levels of independent FMAs, not Horner's chain of ten, each
     * waiting for the last), then p = 1 + (r + r^2 u): the 1 added last, in one rounding */
    __m256d r2 = _mm256_mul_pd(r, r), r4 = _mm256_mul_pd(r2, r2), r8 = _mm256_mul_pd(r4, r4);
#define PAIR(i) _mm256_fmadd_pd(_mm256_set1_pd(C[i + 1]), r, _mm256_set1_pd(C[i])) /* C[i] + C[i+1] r */
    __m256d q0 = _mm256_fmadd_pd(PAIR(2), r2, PAIR(0));                             /* r^0..3 */
    __m256d q1 = _mm256_fmadd_pd(PAIR(6), r2, PAIR(4));                             /* r^4..7 / r^4 */
    __m256d q2 = _mm256_fmadd_pd(_mm256_set1_pd(C[10]), r2, PAIR(8));               /* r^8..10 / r^8 */
#undef PAIR
    __m256d u = _mm256_fmadd_pd(q2, r8, _mm256_fmadd_pd(q1, r4, q0));
    *p = _mm256_add_pd(_mm256_fmadd_pd(r2, u, r), _mm256_set1_pd(1.0));
    *k = _mm256_cvtpd_epi32(kd);
}

static inline AVX2 __m256d exp4(__m256d x) {
    __m256d p;
    __m128i k;
    /* where every lane's result is a normal number (and x not NaN), 2^k goes into p's exponent bits by an
     * integer add; else the slow way below, which no Gaussian of the networks takes */
    __m256d normal = _mm256_and_pd(_mm256_cmp_pd(x, _mm256_set1_pd(-707.0), _CMP_GE_OQ),
                                   _mm256_cmp_pd(x, _mm256_set1_pd(709.0), _CMP_LE_OQ));
    if (_mm256_movemask_pd(normal) == 0xF) {
        reduce(x, &p, &k);
        return _mm256_castsi256_pd(_mm256_add_epi64(_mm256_castpd_si256(p),
                                                    _mm256_slli_epi64(_mm256_cvtepi32_epi64(k), 52)));
    }
    /* clamp: exp(-746) is below half the least subnormal, exp(710) overflows; max(lo, x) returns x if x is
     * NaN (its second operand), so NaN goes through; then 2^k as 2^(k>>1) 2^(k - (k>>1)), each half a
     * normal number over the whole clamped range */
    reduce(_mm256_min_pd(_mm256_set1_pd(710.0), _mm256_max_pd(_mm256_set1_pd(-746.0), x)), &p, &k);
    __m128i k1 = _mm_srai_epi32(k, 1);
    return _mm256_mul_pd(_mm256_mul_pd(p, pow2(k1)), pow2(_mm_sub_epi32(k, k1)));
}

static AVX2 void exp_avx2(double *a, npy_intp n) {
    npy_intp i = 0;
    for (; i + 4 <= n; i += 4) _mm256_storeu_pd(a + i, exp4(_mm256_loadu_pd(a + i)));
    if (i < n) { /* the last 1..3 values through the same lanes, so that every value gets the same exp */
        double tail[4] = {0.0, 0.0, 0.0, 0.0};
        memcpy(tail, a + i, (size_t)(n - i) * sizeof(double));
        _mm256_storeu_pd(tail, exp4(_mm256_loadu_pd(tail)));
        memcpy(a + i, tail, (size_t)(n - i) * sizeof(double));
    }
}

static inline AVX2 double hsum(__m256d v) {
    __m128d s = _mm_add_pd(_mm256_castpd256_pd128(v), _mm256_extractf128_pd(v, 1));
    return _mm_cvtsd_f64(_mm_add_sd(s, _mm_unpackhi_pd(s, s)));
}

/* row[0..full) = exponents of the neurons at point x (k coordinates): always inlined, so that a call with a
 * constant k unrolls the inner loop and (row not aliasing x) broadcasts x into registers once, not once per
 * four neurons */
static inline __attribute__((always_inline)) AVX2 void row_exponents(const double *restrict x,
                                                                     const double *restrict coef,
                                                                     double *restrict row, npy_intp full,
                                                                     npy_intp k, npy_intp N) {
    for (npy_intp j = 0; j < full; j += 4) {
        __m256d e = _mm256_mul_pd(_mm256_set1_pd(x[0]), _mm256_loadu_pd(coef + j));
        for (npy_intp d = 1; d < k; d++) e = _mm256_fmadd_pd(_mm256_set1_pd(x[d]), _mm256_loadu_pd(coef + d * N + j), e);
        _mm256_storeu_pd(row + j, e);
    }
}

/* out = exp(xa @ coef) @ wt.T in three short loops per point over a row of N exponents (row: N doubles, in
 * L1): the exponents, their exp, the weighted sums. Each loop's iterations are independent and small, so the
 * CPU overlaps many of them and hides the latency of their FMA chains, which one fused loop body of ~100
 * instructions could not (it ran 1.5x slower) */
static AVX2 void gauss_sum_avx2(const double *xa, const double *coef, const double *wt, double *out,
                                npy_intp n, npy_intp k, npy_intp N, npy_intp m, double *row) {
    npy_intp full = N - N % 4;
    for (npy_intp i = 0; i < n; i++) {
        const double *x = xa + i * k;
        if (k == 8) /* the networks' [alpha, u1..u5, |x|^2, 1]: a copy of the loop for k = 8 keeps x in registers */
            row_exponents(x, coef, row, full, 8, N);
        else
            row_exponents(x, coef, row, full, k, N);
        for (npy_intp j = full; j < N; j++) {
            double e = 0.0;
            for (npy_intp d = 0; d < k; d++) e = fma(x[d], coef[d * N + j], e);
            row[j] = e;
        }
        exp_avx2(row, N);
        for (npy_intp o = 0; o < m; o++) {
            const double *w = wt + o * N;
            __m256d a0 = _mm256_setzero_pd(), a1 = _mm256_setzero_pd();  /* two chains of FMAs, not one */
            npy_intp j = 0;
            for (; j + 8 <= N; j += 8) {
                a0 = _mm256_fmadd_pd(_mm256_loadu_pd(row + j), _mm256_loadu_pd(w + j), a0);
                a1 = _mm256_fmadd_pd(_mm256_loadu_pd(row + j + 4), _mm256_loadu_pd(w + j + 4), a1);
            }
            double s = hsum(_mm256_add_pd(a0, a1));
            for (; j < N; j++) s = fma(row[j], w[j], s);
            out[i * m + o] = s;
        }
    }
}
#endif

static void exp_libm(double *a, npy_intp n) {
    for (npy_intp i = 0; i < n; i++) a[i] = exp(a[i]);
}

static void gauss_sum_libm(const double *xa, const double *coef, const double *wt, double *out,
                           npy_intp n, npy_intp k, npy_intp N, npy_intp m) {
    for (npy_intp i = 0; i < n; i++) {
        const double *x = xa + i * k;
        for (npy_intp o = 0; o < m; o++) out[i * m + o] = 0.0;
        for (npy_intp j = 0; j < N; j++) {
            double e = 0.0;
            for (npy_intp d = 0; d < k; d++) e += x[d] * coef[d * N + j];
            double phi = exp(e);
            for (npy_intp o = 0; o < m; o++) out[i * m + o] += phi * wt[o * N + j];
        }
    }
}

static void polynomial_rows(const double *a, npy_intp sa, const double *u, npy_intp su, npy_intp q, const double *P,
                            npy_intp K, const double *M, npy_intp m, double *out, npy_intp n, double *Z) {
    npy_intp nz = q + q * q;
    for (npy_intp i = 0; i < n; i++) {
        const double x = a[i * sa], *ui = u + i * su;
        for (npy_intp d = 0; d < q; d++) {
            Z[d] = ui[d];
            for (npy_intp e = 0; e < q; e++) Z[q + d * q + e] = ui[d] * ui[e];
        }
        for (npy_intp o = 0; o < m; o++) {
            double y = 0.0, r0 = 0.0, r1 = 0.0, r2 = 0.0;
            /* plain products and sums: fma() is a call into libm where the build does not target FMA */
            for (npy_intp k = K - 1; k >= 0; k--) y = y * x + P[k * m + o];
            for (npy_intp z = 0; z < nz; z++) {
                const double *mz = M + z * 3 * m + o;
                r0 += Z[z] * mz[0];
                r1 += Z[z] * mz[m];
                r2 += Z[z] * mz[2 * m];
            }
            out[i * m + o] = y + r0 + x * (r1 + x * r2);
        }
    }
}

/* a C-contiguous float64 ndarray of ndim dimensions (any if ndim < 0), writable if asked; else a TypeError
 * naming the argument */
static PyArrayObject *as_array(PyObject *obj, const char *name, int ndim, int writable) {
    if (!PyArray_Check(obj)) {
        PyErr_Format(PyExc_TypeError, "%s must be a numpy array, got %.100s", name, Py_TYPE(obj)->tp_name);
        return NULL;
    }
    PyArrayObject *a = (PyArrayObject *)obj;
    if (PyArray_TYPE(a) != NPY_FLOAT64 || !PyArray_IS_C_CONTIGUOUS(a) || (ndim >= 0 && PyArray_NDIM(a) != ndim) ||
        (writable && !PyArray_ISWRITEABLE(a))) {
        char dims[32] = "";
        if (ndim >= 0) snprintf(dims, sizeof dims, " of %d dimension%s", ndim, ndim == 1 ? "" : "s");
        PyErr_Format(PyExc_TypeError, "%s must be a C-contiguous%s float64 array%s", name,
                     writable ? ", writable" : "", dims);
        return NULL;
    }
    return a;
}

static PyObject *py_exp(PyObject *self, PyObject *arg) {
    (void)self;
    PyArrayObject *a = as_array(arg, "a", -1, 1);
    if (a == NULL) return NULL;
    double *data = (double *)PyArray_DATA(a);
    npy_intp n = PyArray_SIZE(a);
    Py_BEGIN_ALLOW_THREADS
#ifdef HAVE_AVX2_PATH
    if (use_avx2) exp_avx2(data, n);
    else
#endif
        exp_libm(data, n);
    Py_END_ALLOW_THREADS
    Py_RETURN_NONE;
}

static PyObject *py_gauss_sum(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "gauss_sum(xa, coef, wt, out) takes 4 arguments");
        return NULL;
    }
    PyArrayObject *xa = as_array(args[0], "xa", 2, 0), *coef = xa ? as_array(args[1], "coef", 2, 0) : NULL;
    PyArrayObject *wt = coef ? as_array(args[2], "wt", 2, 0) : NULL, *out = wt ? as_array(args[3], "out", 2, 1) : NULL;
    if (out == NULL) return NULL;
    npy_intp n = PyArray_DIM(xa, 0), k = PyArray_DIM(xa, 1), N = PyArray_DIM(coef, 1), m = PyArray_DIM(wt, 0);
    if (PyArray_DIM(coef, 0) != k || PyArray_DIM(wt, 1) != N || PyArray_DIM(out, 0) != n || PyArray_DIM(out, 1) != m ||
        k < 1) {
        PyErr_Format(PyExc_ValueError, "gauss_sum: xa (%zd, %zd), coef (%zd, %zd), wt (%zd, %zd), out (%zd, %zd) do "
                     "not fit xa (n, k), coef (k, N), wt (m, N), out (n, m) with k >= 1",
                     (Py_ssize_t)n, (Py_ssize_t)k, (Py_ssize_t)PyArray_DIM(coef, 0), (Py_ssize_t)N,
                     (Py_ssize_t)m, (Py_ssize_t)PyArray_DIM(wt, 1), (Py_ssize_t)PyArray_DIM(out, 0),
                     (Py_ssize_t)PyArray_DIM(out, 1));
        return NULL;
    }
    const double *px = PyArray_DATA(xa), *pc = PyArray_DATA(coef), *pw = PyArray_DATA(wt);
    double *po = PyArray_DATA(out);
    double *row = PyMem_RawMalloc((size_t)(N > 0 ? N : 1) * sizeof(double)); /* one point's exponents */
    if (row == NULL) return PyErr_NoMemory();
    Py_BEGIN_ALLOW_THREADS
#ifdef HAVE_AVX2_PATH
    if (use_avx2) gauss_sum_avx2(px, pc, pw, po, n, k, N, m, row);
    else
#endif
        gauss_sum_libm(px, pc, pw, po, n, k, N, m);
    Py_END_ALLOW_THREADS
    PyMem_RawFree(row);
    Py_RETURN_NONE;
}

/* a float64 ndarray of ndim dimensions whose last axis is contiguous (a 1-D one may have any stride); else a
 * TypeError naming the argument */
static PyArrayObject *as_rows(PyObject *obj, const char *name, int ndim) {
    PyArrayObject *a = (PyArrayObject *)obj;
    if (!PyArray_Check(obj) || PyArray_TYPE(a) != NPY_FLOAT64 || PyArray_NDIM(a) != ndim || !PyArray_ISALIGNED(a) ||
        PyArray_STRIDE(a, 0) % 8 != 0 || (ndim == 2 && PyArray_DIM(a, 1) > 1 && PyArray_STRIDE(a, 1) != 8)) {
        PyErr_Format(PyExc_TypeError, "%s must be a float64 array of %d dimension%s%s", name, ndim, ndim > 1 ? "s" : "",
                     ndim > 1 ? ", its rows contiguous" : "");
        return NULL;
    }
    return a;
}

static PyObject *py_polynomial(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "polynomial(a, u, P, M, out) takes 5 arguments");
        return NULL;
    }
    PyArrayObject *a = as_rows(args[0], "a", 1), *u = a ? as_rows(args[1], "u", 2) : NULL;
    PyArrayObject *P = u ? as_array(args[2], "P", 2, 0) : NULL, *M = P ? as_array(args[3], "M", 3, 0) : NULL;
    PyArrayObject *out = M ? as_array(args[4], "out", 2, 1) : NULL;
    if (out == NULL) return NULL;
    npy_intp n = PyArray_DIM(a, 0), q = PyArray_DIM(u, 1), K = PyArray_DIM(P, 0), m = PyArray_DIM(P, 1);
    if (PyArray_DIM(u, 0) != n || PyArray_DIM(M, 0) != q + q * q || PyArray_DIM(M, 1) != 3 || PyArray_DIM(M, 2) != m ||
        PyArray_DIM(out, 0) != n || PyArray_DIM(out, 1) != m) {
        PyErr_Format(PyExc_ValueError, "polynomial: a (%zd,), u (%zd, %zd), P (%zd, %zd), M (%zd, %zd, %zd), out (%zd, %zd) "
                     "do not fit a (n,), u (n, q), P (K, m), M (q + q^2, 3, m), out (n, m)", (Py_ssize_t)n,
                     (Py_ssize_t)PyArray_DIM(u, 0), (Py_ssize_t)q, (Py_ssize_t)K, (Py_ssize_t)m,
                     (Py_ssize_t)PyArray_DIM(M, 0), (Py_ssize_t)PyArray_DIM(M, 1), (Py_ssize_t)PyArray_DIM(M, 2),
                     (Py_ssize_t)PyArray_DIM(out, 0), (Py_ssize_t)PyArray_DIM(out, 1));
        return NULL;
    }
    double *Z = PyMem_RawMalloc((size_t)(q + q * q > 0 ? q + q * q : 1) * sizeof(double));
    if (Z == NULL) return PyErr_NoMemory();
    Py_BEGIN_ALLOW_THREADS
    polynomial_rows(PyArray_DATA(a), PyArray_STRIDE(a, 0) / 8, PyArray_DATA(u), PyArray_STRIDE(u, 0) / 8, q,
                    PyArray_DATA(P), K, PyArray_DATA(M), m, PyArray_DATA(out), n, Z);
    Py_END_ALLOW_THREADS
    PyMem_RawFree(Z);
    Py_RETURN_NONE;
}

static int cpu_has_avx2(void) {
#ifdef HAVE_AVX2_PATH
    __builtin_cpu_init();
    return __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
#else
    return 0;
#endif
}

static PyObject *py_simd(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs > 1) {
        PyErr_SetString(PyExc_TypeError, "simd([on]) takes at most 1 argument");
        return NULL;
    }
    if (nargs == 1) {
        int on = PyObject_IsTrue(args[0]);
        if (on < 0) return NULL;
        use_avx2 = on && cpu_has_avx2();
    }
    return PyUnicode_FromString(use_avx2 ? "avx2" : "libm");
}

static PyMethodDef methods[] = {
    {"exp", py_exp, METH_O, "exp(a): np.exp(a, out=a) of a C-contiguous float64 array"},
    {"gauss_sum", (PyCFunction)(void (*)(void))py_gauss_sum, METH_FASTCALL,
     "gauss_sum(xa, coef, wt, out): out = exp(xa @ coef) @ wt.T, without the intermediate"},
    {"polynomial", (PyCFunction)(void (*)(void))py_polynomial, METH_FASTCALL,
     "polynomial(a, u, P, M, out): rbf.polynomial of a (n,) and u (n, q), into out (n, m)"},
    {"simd", (PyCFunction)(void (*)(void))py_simd, METH_FASTCALL,
     "simd([on]) -> 'avx2' (four values at a time) or 'libm' (one); on: use AVX2 if the CPU has it, or not"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "processes.trainer._gauss", NULL, -1, methods,
                                    NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__gauss(void) {
    use_avx2 = cpu_has_avx2();
    import_array();
    return PyModule_Create(&module);
}
