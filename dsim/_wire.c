/* dsim._wire: the hot paths of the wire format in C, each standing in for a Python one that stays the reference.
 *
 * encode(plan, array) is Var.encode of an array (dsim/spec.py): the array checked against the spec's rules,
 * its wire bytes (the spec's prefix and the raw data) and, as a read-only view of those, the table's copy.
 * It returns None for anything but a C-contiguous numpy array of the spec's dtype and shape that obeys the
 * rules; Python then converts or refuses it with its message.
 *
 * apply(payload, sender, incarnation, plans, table, queues, queue_all, live, names) decodes a frame (README, "Wire format"),
 * checks every entry against its plan (dsim/spec.py, Var.wire_plan) and stores the values in the table, as
 * Bus._apply does. It only ever takes the common case, all or nothing: a frame it cannot vouch for in full
 * (any msgpack form but the canonical one, a value a rule may refuse, an unknown variable, a stream gap, a
 * queue not made yet, another incarnation) is left untouched and it returns None, and the Python path,
 * which is the reference, handles the frame and says what was wrong. Otherwise it notes the frame in live
 * (RxStats.live: frames, latencies, changes, last header time, ring) as RxStats.note does and returns
 * whether the table changed. names is the sender's list of entry names by position, which apply keeps: a
 * sender's frames name the same variables in the same order, so an entry's name is mostly the str already
 * there (its hash known, the table's and the plans' key itself: interned), not a new one to decode and hash.
 *
 * writer(plans, incarnation, table, pending_state, pending_stream, histories, lock, condition, python)
 * makes a bus's write path, whose write(name, value, t_ns=None) and write_many(values, t_ns=None) are
 * Bus.write and Bus.write_many: every value checked and encoded as Var.encode does (arrays as above; a float,
 * int or bool scalar of its spec's exact Python type), then stored, with the bus's lock held, with the next
 * seqs (each one past its table row's) in the table and the next frame. They too are all or nothing: a value
 * of any other type, a blob, a str, a value a rule refuses, a name that is not an output, and nothing is
 * written; they call `python` (Bus's Python write_many) with the values instead, which writes them or
 * refuses with its message. Bound to the bus as its write, it is one call from the process's step to the
 * stored value: at 50 writes a ms, the Python frames, lock statements and argument passing saved are a third
 * of the writer's CPU. Its lock is a Lock, threading.Lock's API in C, which the bus's threading.Condition
 * and Python code take as theirs.
 *
 * frame(process, incarnation, frame_seq, t_ns, flags, state, stream) is codec.encode_frame of the pending
 * entries (state's values, then the stream list): the bytes msgpack-python packs, or None for a value it
 * does not know (msgpack-python then packs the frame or says why not).
 *
 * Why C: at 1 kHz on a loaded machine every Python step of the receive path runs on cold caches (5-10x its
 * warm cost); this is one call in its place. The caller holds the bus's lock, and nothing here releases
 * the GIL, so no other thread sees a frame half stored.
 */
#define PY_SSIZE_T_CLEAN
#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#include <Python.h>
#include <structmember.h>
#include <numpy/arrayobject.h>
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <string.h>
#include <time.h>

#define MAX_ENTRIES 512 /* a bigger frame takes the Python path */

/* a small function of a hot path, inlined whatever gcc's size limits say */
#if defined(__GNUC__)
#define SMALL static inline __attribute__((always_inline))
#else
#define SMALL static inline
#endif

/* a plan: (vtype, prefix, wire_len, dtype, nonfinite, lo, hi, queued, shape); see Var.wire_plan */
enum { A_F8, A_I8, A_B1, S_F8, S_I8, S_B1 };
#define PLAN_LEN 9

typedef struct {
    const unsigned char *p, *end;
} Rd;

static int need(Rd *r, Py_ssize_t n) { return r->end - r->p >= n; }

static uint64_t be(const unsigned char *p, int n) {
    uint64_t v = 0;
    for (int i = 0; i < n; i++) v = (v << 8) | p[i];
    return v;
}

/* msgpack int (not bool) into *v; 0 if the next object is no int or out of int64 */
static int rd_int(Rd *r, int64_t *v) {
    if (!need(r, 1)) return 0;
    unsigned c = *r->p;
    if (c <= 0x7f) { *v = c; r->p++; return 1; }
    if (c >= 0xe0) { *v = (int8_t)c; r->p++; return 1; }
    int n;
    int sig;
    switch (c) {
    case 0xcc: n = 1; sig = 0; break;
    case 0xcd: n = 2; sig = 0; break;
    case 0xce: n = 4; sig = 0; break;
    case 0xcf: n = 8; sig = 0; break;
    case 0xd0: n = 1; sig = 1; break;
    case 0xd1: n = 2; sig = 1; break;
    case 0xd2: n = 4; sig = 1; break;
    case 0xd3: n = 8; sig = 1; break;
    default: return 0;
    }
    if (!need(r, 1 + n)) return 0;
    uint64_t u = be(r->p + 1, n);
    if (sig) {
        if (n < 8) {
            uint64_t sign = (uint64_t)1 << (8 * n - 1);
            *v = (int64_t)((u ^ sign) - sign);
        } else {
            *v = (int64_t)u;
        }
    } else {
        if (u > (uint64_t)INT64_MAX) return 0;
        *v = (int64_t)u;
    }
    r->p += 1 + n;
    return 1;
}

static int rd_array(Rd *r, Py_ssize_t *n) {
    if (!need(r, 1)) return 0;
    unsigned c = *r->p;
    if ((c & 0xf0) == 0x90) { *n = c & 0x0f; r->p++; return 1; }
    if (c == 0xdc && need(r, 3)) { *n = (Py_ssize_t)be(r->p + 1, 2); r->p += 3; return 1; }
    if (c == 0xdd && need(r, 5)) { *n = (Py_ssize_t)be(r->p + 1, 4); r->p += 5; return 1; }
    return 0;
}

static int rd_str(Rd *r, const char **s, Py_ssize_t *n) {
    if (!need(r, 1)) return 0;
    unsigned c = *r->p;
    int h;
    if ((c & 0xe0) == 0xa0) { *n = c & 0x1f; h = 1; }
    else if (c == 0xd9 && need(r, 2)) { *n = (Py_ssize_t)be(r->p + 1, 1); h = 2; }
    else if (c == 0xda && need(r, 3)) { *n = (Py_ssize_t)be(r->p + 1, 2); h = 3; }
    else if (c == 0xdb && need(r, 5)) { *n = (Py_ssize_t)be(r->p + 1, 4); h = 5; }
    else return 0;
    if (!need(r, h + *n)) return 0;
    *s = (const char *)r->p + h;
    r->p += h + *n;
    return 1;
}

/* msgpack ext: its type code, data and length */
static int rd_ext(Rd *r, int *code, const unsigned char **data, Py_ssize_t *n) {
    if (!need(r, 2)) return 0;
    unsigned c = *r->p;
    int h;
    switch (c) {
    case 0xd4: *n = 1; h = 1; break;
    case 0xd5: *n = 2; h = 1; break;
    case 0xd6: *n = 4; h = 1; break;
    case 0xd7: *n = 8; h = 1; break;
    case 0xd8: *n = 16; h = 1; break;
    case 0xc7: *n = (Py_ssize_t)be(r->p + 1, 1); h = 2; break;
    case 0xc8: if (!need(r, 4)) return 0; *n = (Py_ssize_t)be(r->p + 1, 2); h = 3; break;
    case 0xc9: if (!need(r, 6)) return 0; *n = (Py_ssize_t)be(r->p + 1, 4); h = 5; break;
    default: return 0;
    }
    if (!need(r, 1 + h + *n)) return 0;
    *code = (int8_t)r->p[h];
    *data = r->p + 1 + h;
    r->p += 1 + h + *n;
    return 1;
}

static double f8(const unsigned char *p) { /* little-endian float64, as numpy's '<f8' */
    double d;
    uint64_t u = 0;
    for (int i = 7; i >= 0; i--) u = (u << 8) | p[i];
    memcpy(&d, &u, 8);
    return d;
}

static int64_t i8(const unsigned char *p) {
    uint64_t u = 0;
    for (int i = 7; i >= 0; i--) u = (u << 8) | p[i];
    return (int64_t)u;
}

#define EXACT 9007199254740992LL /* 2^53: int64s up to this compare with a float limit exactly as doubles */
static int exact(int64_t v) { return -EXACT <= v && v <= EXACT; }

/* does a number obey the plan's rules: finite unless nonfinite, within [lo, hi] when there are limits;
 * a NaN under limits is left to Python, whose min()/max() treat it by position */
static int obeys(double v, int nonfinite, int limited, double lo, double hi) {
    if (isnan(v)) return nonfinite && !limited;
    if (isinf(v) && !nonfinite) return 0;
    return !limited || (lo <= v && v <= hi);
}

static PyObject *ext_type; /* msgpack.ExtType: init() */
static PyObject *s_append, *s_put; /* interned in PyInit__wire, as the receiver's names */

typedef struct {
    PyObject *name;  /* new reference */
    PyObject *value; /* new reference, NULL for an entry the process does not read */
    PyObject *queue; /* borrowed, NULL unless queued */
    int64_t seq, t_ns;
    int64_t old_seq; /* the seq of the table's row of this incarnation before the frame, if known */
    int stream, known;
} Entry;

/* the name of entry k as a new reference: names[k] if it is that name, else the name decoded, interned and
 * put at names[k] (NULL with an exception: a name that is not UTF-8, or no memory) */
static PyObject *entry_name(PyObject *names, Py_ssize_t k, const char *s, Py_ssize_t n) {
    Py_ssize_t have = PyList_GET_SIZE(names);
    if (k < have) {
        PyObject *c = PyList_GET_ITEM(names, k);
        Py_ssize_t cn;
        const char *cs = PyUnicode_CheckExact(c) ? PyUnicode_AsUTF8AndSize(c, &cn) : NULL;
        if (cs != NULL && cn == n && memcmp(cs, s, (size_t)n) == 0) return Py_NewRef(c);
        PyErr_Clear();
    }
    PyObject *name = PyUnicode_DecodeUTF8(s, n, "strict");
    if (name == NULL) return NULL;
    PyUnicode_InternInPlace(&name);
    /* k <= have: apply names its entries in order and stops at the first it cannot name */
    if (k < have ? PyList_SetItem(names, k, Py_NewRef(name)) : PyList_Append(names, name)) {
        Py_DECREF(name);
        return NULL;
    }
    return name;
}

/* an exact int's value into *v: 1, or 0 if o is no exact int or past int64 (no exception set). CPython < 3.12's
 * positive ints of up to three 30-bit digits (a time in ns is three) read directly: PyLong_AsLongLongAndOverflow
 * costs ~50 instructions, and a frame reads two ints an entry */
static int int_of(PyObject *o, int64_t *v) {
    if (!PyLong_CheckExact(o)) return 0;
#if PY_VERSION_HEX < 0x030C0000 && PyLong_SHIFT == 30
    const digit *d = ((PyLongObject *)o)->ob_digit;
    switch (Py_SIZE(o)) {
    case 0: *v = 0; return 1;
    case 1: *v = (int64_t)d[0]; return 1;
    case 2: *v = (int64_t)d[0] | (int64_t)d[1] << 30; return 1;
    case 3: if (d[2] < 8) { *v = (int64_t)d[0] | (int64_t)d[1] << 30 | (int64_t)d[2] << 60; return 1; } break;
    }
#endif
    int overflow;
    *v = PyLong_AsLongLongAndOverflow(o, &overflow);
    if (overflow || (*v == -1 && PyErr_Occurred())) { PyErr_Clear(); return 0; }
    return 1;
}

static int64_t clock_ns(clockid_t clock) {
    struct timespec ts;
    clock_gettime(clock, &ts);
    return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

static int64_t mono_ns(void) { return clock_ns(CLOCK_MONOTONIC); } /* time.monotonic_ns() */
static int64_t wall_ns(void) { return clock_ns(CLOCK_REALTIME); }  /* time.time_ns() */

/* a plan's value type and rules (Var.wire_plan: vtype, nonfinite, low, high) */
typedef struct {
    long vtype;
    int nonfinite, limited;
    double lo, hi;
} Rules;

static Rules rules_of(PyObject *plan) {
    PyObject *plo = PyTuple_GET_ITEM(plan, 5);
    Rules r = {PyLong_AsLong(PyTuple_GET_ITEM(plan, 0)), PyObject_IsTrue(PyTuple_GET_ITEM(plan, 4)) == 1,
               plo != Py_None, 0.0, 0.0};
    if (r.limited) {
        r.lo = PyFloat_AsDouble(plo);
        r.hi = PyFloat_AsDouble(PyTuple_GET_ITEM(plan, 6));
    }
    return r;
}

/* does a float64 obey the rules; an int64 (which may not be NaN or infinite) */
static int f8_obeys(double v, const Rules *r) { return obeys(v, r->nonfinite, r->limited, r->lo, r->hi); }
static int i8_obeys(int64_t v, const Rules *r) { return !r->limited || (exact(v) && obeys((double)v, 1, 1, r->lo, r->hi)); }

/* do count numbers of an array's raw data obey the rules */
static int array_obeys(const Rules *r, const unsigned char *raw, Py_ssize_t count) {
    if (r->vtype == A_F8) {
        for (Py_ssize_t i = 0; i < count; i++)
            if (!f8_obeys(f8(raw + 8 * i), r)) return 0;
    } else if (r->vtype == A_I8 && r->limited) {
        for (Py_ssize_t i = 0; i < count; i++)
            if (!i8_obeys(i8(raw + 8 * i), r)) return 0;
    }
    return 1;
}

/* the read-only array of the plan (its dtype and shape) over the bytes of `owner` from offset, which it keeps
 * alive (NULL: an exception); numpy's C API, at a fifth of the cost of calling numpy.frombuffer */
static PyObject *view(PyObject *owner, Py_ssize_t offset, PyObject *plan) {
    PyObject *shape = PyTuple_GET_ITEM(plan, 8);
    npy_intp dims[NPY_MAXDIMS];
    int ndim = (int)PyTuple_GET_SIZE(shape);
    if (ndim > NPY_MAXDIMS) { PyErr_SetString(PyExc_ValueError, "too many dimensions"); return NULL; }
    for (int i = 0; i < ndim; i++) dims[i] = PyLong_AsSsize_t(PyTuple_GET_ITEM(shape, i));
    PyArray_Descr *descr = (PyArray_Descr *)PyTuple_GET_ITEM(plan, 3);
    Py_INCREF(descr); /* stolen by PyArray_NewFromDescr */
    PyObject *arr = PyArray_NewFromDescr(&PyArray_Type, descr, ndim, dims, NULL, PyBytes_AS_STRING(owner) + offset,
                                         0 /* flags: read-only; numpy works out contiguity and alignment */, NULL);
    if (arr == NULL) return NULL;
    Py_INCREF(owner);
    if (PyArray_SetBaseObject((PyArrayObject *)arr, owner) < 0) { Py_DECREF(arr); return NULL; }
    return arr;
}

/* the checked value of one entry, or NULL (no exception set) when Python must look at it */
static PyObject *value_of(Rd *r, PyObject *payload, PyObject *plan) {
    Rules rules = rules_of(plan);
    long vtype = rules.vtype;
    if (vtype <= A_B1) {
        int code;
        const unsigned char *data;
        Py_ssize_t n;
        PyObject *prefix = PyTuple_GET_ITEM(plan, 1);
        Py_ssize_t np = PyBytes_GET_SIZE(prefix);
        if (!rd_ext(r, &code, &data, &n) || code != 1 || n != PyLong_AsSsize_t(PyTuple_GET_ITEM(plan, 2))
            || memcmp(data, PyBytes_AS_STRING(prefix), np) != 0)
            return NULL;
        const unsigned char *raw = data + np;
        Py_ssize_t count = vtype == A_B1 ? n - np : (n - np) / 8;
        if (!array_obeys(&rules, raw, count)) return NULL;
        return view(payload, (const char *)raw - PyBytes_AS_STRING(payload), plan);
    }
    if (!need(r, 1)) return NULL;
    unsigned c = *r->p;
    if (vtype == S_F8) {
        if (c != 0xcb || !need(r, 9)) return NULL;
        uint64_t u = be(r->p + 1, 8);
        double d;
        memcpy(&d, &u, 8);
        if (!f8_obeys(d, &rules)) return NULL;
        r->p += 9;
        return PyFloat_FromDouble(d);
    }
    if (vtype == S_I8) {
        int64_t v;
        if (!rd_int(r, &v)) return NULL;
        if (!i8_obeys(v, &rules)) return NULL;
        return PyLong_FromLongLong(v);
    }
    if (vtype == S_B1 && (c == 0xc2 || c == 0xc3)) {
        r->p++;
        return PyBool_FromLong(c == 0xc3);
    }
    return NULL;
}

/* a table row (value, t_ns, seq, incarnation, mono_ns) of borrowed objects: the rows of one frame or commit
 * share their time, incarnation and arrival objects instead of each allocating its own */
static PyObject *row(PyObject *value, PyObject *t, PyObject *seq, PyObject *inc, PyObject *mono) {
    PyObject *items[5] = {value, t, seq, inc, mono};
    PyObject *r = PyTuple_New(5);
    if (r == NULL) return NULL;
    for (int i = 0; i < 5; i++)
        PyTuple_SET_ITEM(r, i, Py_NewRef(items[i]));
    return r;
}

/* `old` if it is a row that only the table and the caller's `refs` references hold, which store_row may change
 * in place; else NULL */
SMALL PyObject *row_alone(PyObject *old, Py_ssize_t refs) {
    return old != NULL && Py_REFCNT(old) == 1 + refs && PyTuple_CheckExact(old) && PyTuple_GET_SIZE(old) == 5 ? old
                                                                                                            : NULL;
}

/* v written into the int o in place, when only one holder (a row that row_alone found) has o, so no one
 * can see it change, as for the row itself; o is an exact int of as many digits as v needs, and v is not one
 * of CPython's shared small ints (-5..256). 1 if done, 0 if v needs a new int. It saves an int's allocation
 * and release, ~200 instructions, and a write's row holds three (seq, time, arrival). CPython < 3.12's layout */
SMALL int int_reuse(PyObject *o, int64_t v) {
#if PY_VERSION_HEX < 0x030C0000
    if (v <= 256 || Py_REFCNT(o) != 1 || !PyLong_CheckExact(o)) return 0;
    Py_ssize_t nd = 0;
    for (uint64_t u = (uint64_t)v; u; u >>= PyLong_SHIFT) nd++;
    if (Py_SIZE(o) != nd) return 0;
    digit *d = ((PyLongObject *)o)->ob_digit; /* in place, not by a memcpy of a length known only here */
    for (uint64_t u = (uint64_t)v; u; u >>= PyLong_SHIFT) *d++ = (digit)(u & PyLong_MASK);
    return 1;
#else
    (void)o;
    (void)v;
    return 0;
#endif
}

/* item i of the row `alone` (one row_alone found, or NULL) set to v in place, as a new reference, or a new int
 * of v */
SMALL PyObject *int_at(PyObject *alone, int i, int64_t v) {
    PyObject *o = alone != NULL ? PyTuple_GET_ITEM(alone, i) : NULL;
    return o != NULL && int_reuse(o, v) ? Py_NewRef(o) : PyLong_FromLongLong(v);
}

/* the table's row of name set to (value, t, seq, inc, mono), borrowed in *stored. In place when the row before
 * is `alone` (row_alone: no one but the table and the caller holds it): no reader has it, and under the GIL none
 * can take it meanwhile, so no one sees a tuple change; CPython's own zip and dict iterators reuse their result
 * tuples so. It saves a tuple, its release and a dict store for most writes, whose rows nobody read. Else a
 * new row */
SMALL int store_row(PyObject *table, PyObject *name, PyObject *alone, PyObject *value, PyObject *t, PyObject *seq,
                    PyObject *inc, PyObject *mono, PyObject **stored) {
    if (alone != NULL) {
        PyObject *items[5] = {value, t, seq, inc, mono};
        for (int i = 0; i < 5; i++) {
            PyObject *before = PyTuple_GET_ITEM(alone, i);
            PyTuple_SET_ITEM(alone, i, Py_NewRef(items[i]));
            Py_DECREF(before); /* after the new item is in: the row is whole whatever its release does */
        }
        if (!PyObject_GC_IsTracked(alone)) PyObject_GC_Track(alone); /* the collector untracks rows of plain numbers */
        *stored = alone;
        return 0;
    }
    PyObject *r = row(value, t, seq, inc, mono);
    int bad = r == NULL || PyDict_SetItem(table, name, r);
    Py_XDECREF(r); /* the table holds it */
    *stored = r;
    return bad ? -1 : 0;
}

/* is the table row of this incarnation (inc, an int of that value, or NULL): 1 with its seq in *seq, 0 if not
 * (or no row), -1 if its seq is past int64 (stored by the Python path, which takes any msgpack int): then
 * Python must decide */
static int row_seq(PyObject *old, PyObject *inc, int64_t incarnation, int64_t *seq) {
    if (old == NULL || !PyTuple_Check(old) || PyTuple_GET_SIZE(old) != 5) return 0;
    int64_t row_inc;
    PyObject *o = PyTuple_GET_ITEM(old, 3); /* most rows hold the writer's own incarnation object */
    if (o != inc && (!int_of(o, &row_inc) || row_inc != incarnation)) return 0;
    return int_of(PyTuple_GET_ITEM(old, 2), seq) ? 1 : -1;
}

/* METH_FASTCALL arguments by type letter: d dict, l list, i int, b bytes, u str, t tuple, o any; a TypeError
 * naming the function and the argument otherwise (PyArg_ParseTuple costs a thousand instructions a call) */
static int take_args(const char *fn, PyObject *const *args, Py_ssize_t nargs, const char *types, ...) {
    Py_ssize_t n = (Py_ssize_t)strlen(types);
    if (nargs != n) {
        PyErr_Format(PyExc_TypeError, "%s() takes %zd arguments (%zd given)", fn, n, nargs);
        return 0;
    }
    va_list ap;
    va_start(ap, types);
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *a = args[i];
        char c = types[i];
        int ok = c == 'd' ? PyDict_Check(a) : c == 'l' ? PyList_Check(a) : c == 'i' ? PyLong_Check(a)
               : c == 'b' ? PyBytes_Check(a) : c == 'u' ? PyUnicode_Check(a) : c == 't' ? PyTuple_Check(a) : 1;
        if (!ok) {
            va_end(ap);
            static const char *names[] = {"a dict", "a list", "an int", "bytes", "a str", "a tuple"};
            const char *want = names[strchr("dlibut", c) - "dlibut"];
            PyErr_Format(PyExc_TypeError, "%s() argument %zd must be %s, not %.50s", fn, i + 1, want, Py_TYPE(a)->tp_name);
            return 0;
        }
        *va_arg(ap, PyObject **) = a;
    }
    va_end(ap);
    return 1;
}

static PyObject *apply(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    PyObject *payload, *sender, *inc_arg, *plans, *table, *queues, *queue_all_arg, *live, *names;
    if (!take_args("apply", args, nargs, "buidddool", &payload, &sender, &inc_arg, &plans, &table, &queues,
                   &queue_all_arg, &live, &names))
        return NULL;
    if (!PyArray_Check(live) || PyArray_TYPE((PyArrayObject *)live) != NPY_INT64 || PyArray_NDIM((PyArrayObject *)live) != 1
        || !PyArray_IS_C_CONTIGUOUS((PyArrayObject *)live) || !PyArray_ISWRITEABLE((PyArrayObject *)live)
        || PyArray_SIZE((PyArrayObject *)live) < 5) {
        PyErr_SetString(PyExc_TypeError, "apply() argument 8 must be RxStats.live, a writable int64 array of 5 or more");
        return NULL;
    }
    long long incarnation = PyLong_AsLongLong(inc_arg);
    int queue_all = PyObject_IsTrue(queue_all_arg);
    if ((incarnation == -1 || queue_all < 0) && PyErr_Occurred()) return NULL;
    Rd r = {(const unsigned char *)PyBytes_AS_STRING(payload),
            (const unsigned char *)PyBytes_AS_STRING(payload) + PyBytes_GET_SIZE(payload)};
    Py_ssize_t n, sn, ne;
    const char *s;
    int64_t version, inc, frame_seq, t_ns, flags;
    Py_ssize_t sender_n;
    const char *sender_s = PyUnicode_AsUTF8AndSize(sender, &sender_n);
    if (sender_s == NULL) return NULL;
    if (!rd_array(&r, &n) || n != 7 || !rd_int(&r, &version) || version != 1 || !rd_str(&r, &s, &sn)
        || sn != sender_n || memcmp(s, sender_s, sn) != 0 || !rd_int(&r, &inc) || inc != incarnation
        || !rd_int(&r, &frame_seq) || !rd_int(&r, &t_ns) || !rd_int(&r, &flags) || !rd_array(&r, &ne)
        || ne > MAX_ENTRIES)
        Py_RETURN_NONE;

    Entry entries[MAX_ENTRIES];
    Py_ssize_t got = 0;
    PyObject *result = Py_None; /* borrowed None: the Python path takes the frame */
    PyObject *inc_obj = NULL, *mono = NULL, *t_obj = NULL;
    /* pass 1: decode and check every entry; nothing is stored unless all of them pass */
    for (; got < ne; got++) {
        Entry *e = &entries[got];
        e->name = e->value = e->queue = NULL;
        e->stream = e->known = 0;
        e->old_seq = 0;
        Py_ssize_t four;
        if (!rd_array(&r, &four) || four != 4 || !rd_str(&r, &s, &sn)) goto done;
        e->name = entry_name(names, got, s, sn);
        if (e->name == NULL) { PyErr_Clear(); goto done; }  /* not UTF-8: Python says so */
        if (!rd_int(&r, &e->seq) || !rd_int(&r, &e->t_ns)) goto done;
        PyObject *plan = PyDict_GetItemWithError(plans, e->name);
        if (plan == NULL) { PyErr_Clear(); goto done; }  /* unknown: Python says so */
        if (plan == Py_None) {  /* declared, not read here: skip its value */
            int code; const unsigned char *d; Py_ssize_t dn; int64_t iv;
            if (rd_ext(&r, &code, &d, &dn) || rd_int(&r, &iv) || rd_str(&r, &s, &sn)) continue;
            if (need(&r, 1) && (*r.p == 0xc2 || *r.p == 0xc3)) { r.p++; continue; }
            if (need(&r, 9) && *r.p == 0xcb) { r.p += 9; continue; }
            goto done;  /* some other form: the Python path skips it */
        }
        if (!PyTuple_Check(plan) || PyTuple_GET_SIZE(plan) != PLAN_LEN) goto done;
        e->value = value_of(&r, payload, plan);
        if (e->value == NULL) {
            if (PyErr_Occurred()) result = NULL;
            goto done;
        }
        {  /* a row whose seq is past int64 (the Python path stored it): Python compares with it */
            PyObject *old = PyDict_GetItemWithError(table, e->name);
            if (old == NULL && PyErr_Occurred()) { PyErr_Clear(); goto done; }
            e->known = row_seq(old, NULL, incarnation, &e->old_seq);
            if (e->known < 0) goto done;
        }
        e->stream = PyObject_IsTrue(PyTuple_GET_ITEM(plan, 7)) == 1;
        if (e->stream || queue_all) {
            e->queue = PyDict_GetItemWithError(queues, e->name);
            if (e->queue == NULL) { PyErr_Clear(); goto done; }  /* Python makes the queue */
        }
        if (e->stream) {  /* a skipped seq since the last sample (in this frame, else the table) means a repair */
            int64_t prev = 0;
            int known = 0;
            for (Py_ssize_t k = got - 1; k >= 0 && !known; k--)
                if (entries[k].stream && (entries[k].name == e->name || PyUnicode_Compare(entries[k].name, e->name) == 0)) {
                    prev = entries[k].seq;
                    known = 1;
                }
            if (!known) {  /* the table's, as it was before this frame */
                known = e->known;
                prev = e->old_seq;
            }
            if (known && e->seq > prev + 1) goto done;
        }
    }
    if (r.p != r.end) goto done; /* trailing bytes: msgpack refuses the frame */

    /* pass 2: store, oldest first, as Bus._apply */
    /* the caller's int, unless it is a subclass of int: a row's incarnation is an exact int */
    inc_obj = PyLong_CheckExact(inc_arg) ? Py_NewRef(inc_arg) : PyLong_FromLongLong(incarnation);
    if (inc_obj == NULL) { result = NULL; goto done; }
    mono = PyLong_FromLongLong(mono_ns());
    if (mono == NULL) { result = NULL; goto done; }
    int64_t t_last = 0;
    int changed = 0;
    for (Py_ssize_t k = 0; k < got; k++) {
        Entry *e = &entries[k];
        if (e->value == NULL) continue;
        PyObject *old = PyDict_GetItemWithError(table, e->name);
        if (old == NULL && PyErr_Occurred()) { result = NULL; goto done; }
        int64_t old_seq = 0;
        int known = row_seq(old, NULL, incarnation, &old_seq);
        PyObject *t;
        if (known && e->seq <= old_seq) {
            if (e->seq != old_seq) continue;
            /* the owner confirms the value it holds: only its age is new */
            t = PyTuple_New(5);
            if (t == NULL) { result = NULL; goto done; }
            for (int i = 0; i < 4; i++) {
                PyObject *item = PyTuple_GET_ITEM(old, i);
                Py_INCREF(item);
                PyTuple_SET_ITEM(t, i, item);
            }
            PyTuple_SET_ITEM(t, 4, Py_NewRef(mono));
            int bad = PyDict_SetItem(table, e->name, t);
            Py_DECREF(t);
            if (bad) { result = NULL; goto done; }
            continue;
        }
        if (t_obj == NULL || e->t_ns != t_last) {  /* a frame's entries mostly share one time */
            Py_XSETREF(t_obj, PyLong_FromLongLong(e->t_ns));
            t_last = e->t_ns;
        }
        PyObject *alone = row_alone(old, 0), *stored = NULL;
        PyObject *seq = t_obj == NULL ? NULL : int_at(alone, 2, e->seq);
        int bad = seq == NULL || store_row(table, e->name, alone, e->value, t_obj, seq, inc_obj, mono, &stored) < 0;
        Py_XDECREF(seq);
        if (!bad && e->queue != NULL) {
            PyObject *ok = PyObject_CallMethodOneArg(e->queue, s_append, stored);
            bad = ok == NULL;
            Py_XDECREF(ok);
        }
        if (bad) { result = NULL; goto done; }
        changed = 1;
    }
    {  /* RxStats.note */
        int64_t *stats = (int64_t *)PyArray_DATA((PyArrayObject *)live);
        Py_ssize_t window = PyArray_SIZE((PyArrayObject *)live) - 4;
        stats[0]++;
        stats[4 + stats[1] % window] = wall_ns() - t_ns;
        stats[1]++;
        stats[2] += changed;
        stats[3] = t_ns;
    }
    result = changed ? Py_True : Py_False;
    Py_INCREF(result);

done:
    for (Py_ssize_t k = 0; k < got + (got < ne ? 1 : 0) && k < MAX_ENTRIES; k++) {
        Py_XDECREF(entries[k].name);
        Py_XDECREF(entries[k].value);
    }
    Py_XDECREF(inc_obj);
    Py_XDECREF(mono);
    Py_XDECREF(t_obj);
    if (result == Py_None) Py_RETURN_NONE;
    return result;
}

/* Var.encode of an array: 1 with new references to the table's read-only array and (unless ext is NULL) the
 * wire form (msgpack.ExtType) in *arr and *ext, 0 when Python must look at the value, -1 on an exception */
static int encode_array(PyObject *plan, PyObject *value, PyObject **arr, PyObject **ext) {
    long vtype = PyLong_AsLong(PyTuple_GET_ITEM(plan, 0));
    PyObject *shape = PyTuple_GET_ITEM(plan, 8);
    if (Py_TYPE(value) != &PyArray_Type || PY_BIG_ENDIAN || vtype > A_B1 || !PyTuple_Check(shape)) return 0;
    PyArrayObject *a = (PyArrayObject *)value;
    int type = PyArray_TYPE(a);
    int dtype_ok = vtype == A_F8 ? type == NPY_DOUBLE
                 : vtype == A_I8 ? (type == NPY_LONG || type == NPY_LONGLONG) && PyArray_ITEMSIZE(a) == 8
                 : type == NPY_BOOL;
    if (!dtype_ok || !PyArray_ISNOTSWAPPED(a) || !PyArray_IS_C_CONTIGUOUS(a) || PyArray_NDIM(a) != PyTuple_GET_SIZE(shape))
        return 0;
    for (int i = 0; i < PyArray_NDIM(a); i++)
        if (PyArray_DIM(a, i) != PyLong_AsSsize_t(PyTuple_GET_ITEM(shape, i))) return 0;
    Py_ssize_t len = PyArray_NBYTES(a);
    Rules rules = rules_of(plan);
    if (!array_obeys(&rules, PyArray_DATA(a), PyArray_SIZE(a))) return 0;
    PyObject *prefix = PyTuple_GET_ITEM(plan, 1);
    Py_ssize_t np = PyBytes_GET_SIZE(prefix);
    PyObject *wire = PyBytes_FromStringAndSize(NULL, np + len);
    if (wire == NULL) return -1;
    memcpy(PyBytes_AS_STRING(wire), PyBytes_AS_STRING(prefix), np);
    memcpy(PyBytes_AS_STRING(wire) + np, PyArray_DATA(a), len);
    *arr = view(wire, np, plan);
    if (ext == NULL) {
        Py_DECREF(wire); /* the array holds it */
        return *arr == NULL ? -1 : 1;
    }
    /* msgpack.ExtType(1, wire) as tuple.__new__ makes it, without ExtType's argument checks */
    *ext = *arr == NULL ? NULL : ((PyTypeObject *)ext_type)->tp_alloc((PyTypeObject *)ext_type, 2);
    if (*ext == NULL) {
        Py_XDECREF(*arr);
        Py_DECREF(wire);
        return -1;
    }
    PyTuple_SET_ITEM(*ext, 0, PyLong_FromLong(1)); /* a small int: cached, cannot fail */
    PyTuple_SET_ITEM(*ext, 1, wire);
    /* an int, bytes and no __dict__ yet (none is ever set): it can be in no cycle. A stream's history keeps its
     * last 2000 samples' wire forms for seconds, and every collection until they die would walk them */
    PyObject_GC_UnTrack(*ext);
    return 1;
}

/* untrack a tuple none of whose items the collector tracks (a stream's history entry: name, ints and an untracked
 * wire form), as the collector itself untracks such tuples, but before the first collection has to walk it */
SMALL void untrack_atomic(PyObject *t) {
    for (Py_ssize_t i = 0; i < PyTuple_GET_SIZE(t); i++) {
        PyObject *o = PyTuple_GET_ITEM(t, i);
        if (PyObject_IS_GC(o) && PyObject_GC_IsTracked(o)) return;
    }
    PyObject_GC_UnTrack(t);
}

static PyObject *encode(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    PyObject *plan, *value, *arr, *ext;
    (void)self;
    if (!take_args("encode", args, nargs, "to", &plan, &value)) return NULL;
    if (PyTuple_GET_SIZE(plan) != PLAN_LEN) Py_RETURN_NONE;
    int done = encode_array(plan, value, &arr, &ext);
    if (done < 0) return NULL;
    if (done == 0) Py_RETURN_NONE;
    PyObject *result = PyTuple_Pack(2, arr, ext);
    Py_DECREF(arr);
    Py_DECREF(ext);
    return result;
}

/* Var.encode of a scalar, for the exact Python types whose canonical value is the object itself (a float
 * for float64, an int for int64, a bool for bool): 1 with a new reference in *v, 0 for Python */
static int encode_scalar(const Rules *rules, PyObject *value, PyObject **v) {
    if (rules->vtype == S_F8) {
        if (!PyFloat_CheckExact(value) || !f8_obeys(PyFloat_AS_DOUBLE(value), rules)) return 0;
    } else if (rules->vtype == S_I8) {
        int64_t i;
        if (!int_of(value, &i) || !i8_obeys(i, rules)) return 0;
    } else if (rules->vtype != S_B1 || !PyBool_Check(value)) {
        return 0;
    }
    *v = Py_NewRef(value);
    return 1;
}

typedef struct {
    PyObject *value; /* new reference: the table's value */
    PyObject *wired; /* new reference (or NULL): a stream's entry value; a state's row is its frame entry */
    PyObject *old;   /* new reference (or NULL): the table's row before */
    struct Compiled *slot; /* the output's kept plan (plan_of), or NULL for one compiled for this write only */
    int64_t seq;
    int stream;
} Write;

/* the arguments of a Python signature of n parameters, by position or keyword, into out[]: the first
 * `required` must be given, any other not given is `dflt`; a TypeError as Python's when they do not fit */
static int take_params(const char *fn, PyObject *const *args, Py_ssize_t nargs, PyObject *kwnames,
                       const char *const *params, Py_ssize_t n, Py_ssize_t required, PyObject *dflt,
                       PyObject **out) {
    if (nargs > n) {
        PyErr_Format(PyExc_TypeError, "%s() takes at most %zd arguments (%zd given)", fn, n, nargs);
        return 0;
    }
    for (Py_ssize_t i = 0; i < n; i++) out[i] = i < nargs ? args[i] : NULL;
    Py_ssize_t nkw = kwnames == NULL ? 0 : PyTuple_GET_SIZE(kwnames);
    for (Py_ssize_t k = 0; k < nkw; k++) {
        PyObject *key = PyTuple_GET_ITEM(kwnames, k);
        Py_ssize_t i = 0;
        while (i < n && PyUnicode_CompareWithASCIIString(key, params[i]) != 0) i++;
        if (i == n || out[i] != NULL) {
            PyErr_Format(PyExc_TypeError, i == n ? "%s() got an unexpected keyword argument '%U'"
                                                 : "%s() got multiple values for argument '%U'", fn, key);
            return 0;
        }
        out[i] = args[nargs + k];
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        if (out[i] != NULL) continue;
        if (i < required) {
            PyErr_Format(PyExc_TypeError, "%s() missing required argument '%s'", fn, params[i]);
            return 0;
        }
        out[i] = dflt;
    }
    return 1;
}

/* the lock under a Lock: on Linux a POSIX semaphore of its own, which a try takes with one atomic instruction,
 * where PyThread_acquire_lock_timed reads the monotonic clock even to try (a write's lock took 159 instructions,
 * now 33); elsewhere CPython's own lock */
#ifdef __linux__
#include <errno.h>
#include <semaphore.h>
typedef sem_t RawLock;
static int raw_init(RawLock *s) { return sem_init(s, 0, 1) == 0; }
static void raw_free(RawLock *s) { sem_destroy(s); }
static int raw_try(RawLock *s) { return sem_trywait(s) == 0; }
static void raw_give(RawLock *s) { sem_post(s); }
/* wait up to us (> 0) or for ever (-1), as PyThread_acquire_lock_timed with intr_flag: PY_LOCK_INTR on a signal */
static PyLockStatus raw_wait(RawLock *s, PY_TIMEOUT_T us) {
    int r;
    if (us < 0) {
        r = sem_wait(s);
    } else {
        struct timespec ts;
        clock_gettime(CLOCK_MONOTONIC, &ts);
        int64_t ns = (int64_t)ts.tv_nsec + (int64_t)(us % 1000000) * 1000;
        ts.tv_sec += (time_t)(us / 1000000 + ns / 1000000000);
        ts.tv_nsec = (long)(ns % 1000000000);
        r = sem_clockwait(s, CLOCK_MONOTONIC, &ts);
    }
    if (r == 0) return PY_LOCK_ACQUIRED;
    return errno == EINTR ? PY_LOCK_INTR : PY_LOCK_FAILURE;
}
#else
typedef PyThread_type_lock RawLock;
static int raw_init(RawLock *s) { return (*s = PyThread_allocate_lock()) != NULL; }
static void raw_free(RawLock *s) { PyThread_free_lock(*s); }
static int raw_try(RawLock *s) { return PyThread_acquire_lock_timed(*s, 0, 0) == PY_LOCK_ACQUIRED; }
static void raw_give(RawLock *s) { PyThread_release_lock(*s); }
static PyLockStatus raw_wait(RawLock *s, PY_TIMEOUT_T us) { return PyThread_acquire_lock_timed(*s, us, 1); }
#endif

/* Lock: threading.Lock's API in C (acquire(blocking=True, timeout=-1), release(), locked(), with), which
 * threading.Condition takes as its lock, and which a Writer takes and gives back without a Python-level call:
 * threading.Lock's acquire parses its arguments by keyword, two calls a write were a tenth of its work */
typedef struct {
    PyObject_HEAD
    RawLock lock;
    char made, held;
} Lock;

/* take the lock, waiting up to timeout_us (-1: for ever) with the GIL released: 1 taken, 0 timed out,
 * -1 with an exception (a signal handler's, while waiting) */
static int lock_take(Lock *l, PY_TIMEOUT_T timeout_us) {
    if (!raw_try(&l->lock)) {
        if (timeout_us == 0) return 0;
        int64_t deadline = timeout_us > 0 ? mono_ns() + (int64_t)timeout_us * 1000 : 0;
        for (;;) {
            PyLockStatus r;
            Py_BEGIN_ALLOW_THREADS
            r = raw_wait(&l->lock, timeout_us);
            Py_END_ALLOW_THREADS
            if (r == PY_LOCK_ACQUIRED) break;
            if (r == PY_LOCK_FAILURE) return 0;
            if (Py_MakePendingCalls() < 0) return -1; /* a handler raised: as threading.Lock, give up */
            if (timeout_us > 0) {
                timeout_us = (PY_TIMEOUT_T)((deadline - mono_ns()) / 1000);
                if (timeout_us <= 0) {
                    if (raw_try(&l->lock)) break;
                    return 0;
                }
            }
        }
    }
    l->held = 1;
    return 1;
}

static void lock_give(Lock *l) {
    l->held = 0;
    raw_give(&l->lock);
}

static PyObject *lock_new(PyTypeObject *type, PyObject *args, PyObject *kwargs) {
    if (PyTuple_GET_SIZE(args) || (kwargs && PyDict_GET_SIZE(kwargs))) {
        PyErr_SetString(PyExc_TypeError, "Lock() takes no arguments");
        return NULL;
    }
    Lock *l = (Lock *)type->tp_alloc(type, 0);
    if (l == NULL) return NULL;
    l->made = (char)raw_init(&l->lock);
    l->held = 0;
    if (!l->made) {
        Py_DECREF(l);
        PyErr_SetString(PyExc_MemoryError, "cannot allocate a lock");
        return NULL;
    }
    return (PyObject *)l;
}

static void lock_dealloc(Lock *l) {
    if (l->made) {
        if (l->held) raw_give(&l->lock);
        raw_free(&l->lock);
    }
    Py_TYPE(l)->tp_free((PyObject *)l);
}

/* acquire(blocking=True, timeout=-1) -> bool, with threading.Lock's argument rules */
static PyObject *lock_acquire(Lock *l, PyObject *const *args, Py_ssize_t nargs, PyObject *kwnames) {
    static const char *const params[] = {"blocking", "timeout"};
    PyObject *a[2];
    if (!take_params("acquire", args, nargs, kwnames, params, 2, 0, NULL, a)) return NULL;
    int blocking = a[0] == NULL ? 1 : PyObject_IsTrue(a[0]);
    if (blocking < 0) return NULL;
    double timeout = -1.0;
    if (a[1] != NULL) {
        timeout = PyFloat_AsDouble(a[1]);
        if (timeout == -1.0 && PyErr_Occurred()) return NULL;
    }
    if (!blocking && timeout != -1.0) {
        PyErr_SetString(PyExc_ValueError, "can't specify a timeout for a non-blocking call");
        return NULL;
    }
    if (timeout < 0 && timeout != -1.0) {
        PyErr_SetString(PyExc_ValueError, "timeout value must be a non-negative number");
        return NULL;
    }
    if (timeout * 1e6 > (double)PY_TIMEOUT_MAX) {
        PyErr_SetString(PyExc_OverflowError, "timeout value is too large");
        return NULL;
    }
    PY_TIMEOUT_T us = !blocking ? 0 : timeout < 0 ? -1 : (PY_TIMEOUT_T)(timeout * 1e6);
    int r = lock_take(l, us);
    if (r < 0) return NULL;
    return PyBool_FromLong(r);
}

static PyObject *lock_enter(Lock *l, PyObject *unused) {
    (void)unused;
    int r = lock_take(l, -1);
    if (r < 0) return NULL;
    return PyBool_FromLong(r);
}

static PyObject *lock_release(Lock *l, PyObject *unused) {
    (void)unused;
    if (!l->held) {
        PyErr_SetString(PyExc_RuntimeError, "release unlocked lock");
        return NULL;
    }
    lock_give(l);
    Py_RETURN_NONE;
}

static PyObject *lock_exit(Lock *l, PyObject *const *args, Py_ssize_t nargs) {
    (void)args;
    (void)nargs;
    return lock_release(l, NULL);
}

static PyObject *lock_locked(Lock *l, PyObject *unused) {
    (void)unused;
    return PyBool_FromLong(l->held);
}

static PyMethodDef lock_methods[] = {
    {"acquire", (PyCFunction)(void (*)(void))lock_acquire, METH_FASTCALL | METH_KEYWORDS,
     "acquire(blocking=True, timeout=-1) -> bool, as threading.Lock's"},
    {"release", (PyCFunction)lock_release, METH_NOARGS, "release(), as threading.Lock's"},
    {"locked", (PyCFunction)lock_locked, METH_NOARGS, "locked() -> bool"},
    {"__enter__", (PyCFunction)lock_enter, METH_NOARGS, "acquire()"},
    {"__exit__", (PyCFunction)(void (*)(void))lock_exit, METH_FASTCALL, "release()"},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject LockType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "dsim._wire.Lock",
    .tp_basicsize = sizeof(Lock),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Lock(): threading.Lock's API in C, for a bus's Writer",
    .tp_new = lock_new,
    .tp_dealloc = (destructor)lock_dealloc,
    .tp_methods = lock_methods,
};

/* Bus's write and send state: the objects Bus.write_many's Python path stores into, the lock and condition it
 * holds while it does, and the send state Bus keeps here (its _pending_state, _pending_stream, _pending_blob,
 * _budget, _budget_t, _flush_at, _frame_seq, tx_frames and _pub are this Writer's fields; see writer()) */
typedef struct {
    PyObject_HEAD
    PyObject *plans, *inc, *table, *histories;
    PyObject *slots, *held;                  /* compiled plans (plan_of): a bytearray of Compiled, their objects */
    size_t mask, kept;                       /* slots - 1 (a power of two less one), slots taken */
    PyObject *pending, *stream_list, *blobs; /* the next frame's entries */
    /* the next frame's state entries of kept outputs, in the order first written: their slots, each with its row
     * (queue_state). While any is queued `pending` is empty, and whatever reads or fills `pending` merges them
     * into it first (merge_queued), so each output has one entry. end_step moves them to `sending` (under the
     * send lock) and sends them from there */
    struct Compiled **queued;
    Py_ssize_t n_queued, n_sending;
    PyObject **sending; /* n_sending (name, row) pairs, names borrowed from their slots */
    int64_t incarnation;                     /* inc's value */
    PyObject *lock, *send_lock, *notify_all; /* the bus's Locks, and its condition's notify_all */
    PyObject *python;                        /* Bus._write_python: for any write C leaves to it */
    PyObject *python_end_step, *python_frame; /* Bus._end_step_python and Bus._frame */
    PyObject *process;                       /* str */
    PyObject *pub, *flush_at;                /* the frame publisher (None until the bus opens); None or a time */
    double budget, budget_t;                 /* the rate limit's token bucket (Bus._tokens) */
    double period, headroom, burst;
    long long frame_seq, tx_frames;
    Py_ssize_t waiting;                      /* threads in wait(): notify only when someone listens */
} Writer;

/* an output's plan compiled: its rules and kind read once, not at every write */
typedef struct Compiled {
    PyObject *name, *plan; /* borrowed: the writer's `held` list holds them */
    Rules rules;
    int stream;
    PyObject *row; /* a kept state output's row queued for the next frame (a new reference; then the slot is in
                    * the writer's `queued`), or NULL */
    PyObject *last;    /* borrowed: the table's row of this output (NULL: none) when the table's version was */
    uint64_t at;       /* this, 0 when unknown; see last_row */
} Compiled;

/* the compiled plan of the output `name`, or NULL (not an output, or Python's to judge). An open-addressed table
 * of name objects by their hash: a process writes its outputs by the same str objects tick after tick, so most
 * writes find theirs by one pointer comparison, without the plans dict's lookup (~120 instructions) and the
 * plan's parsing. A slot keeps its name (in `held`), so no other object can take that address while it is
 * there; only exact strs are kept, whose hash and equality cannot change, and slots are never reused: a table
 * half full compiles other names into `once`, for one write */
static Compiled *plan_of(Writer *w, PyObject *name, Compiled *once) {
    Compiled *slots = (Compiled *)PyByteArray_AS_STRING(w->slots), *c = NULL;
    int keep = PyUnicode_CheckExact(name);
    if (keep) {
        Py_hash_t h = ((PyASCIIObject *)name)->hash; /* a str's, once hashed */
        if (h == -1 && (h = PyObject_Hash(name)) == -1) { PyErr_Clear(); return NULL; }
        for (size_t i = (size_t)h & w->mask;; i = (i + 1) & w->mask) {
            c = &slots[i];
            if (c->name == name) return c;
            if (c->name == NULL) break;
        }
    }
    PyObject *plan = PyDict_GetItemWithError(w->plans, name);
    if (plan == NULL || !PyTuple_Check(plan) || PyTuple_GET_SIZE(plan) != PLAN_LEN) {
        PyErr_Clear();
        return NULL;
    }
    Py_ssize_t k = keep ? c - slots : 0;
    if (!keep || w->kept >= (w->mask + 1) / 2) {
        c = once;
    } else {
        for (int j = 0; j < 2; j++) {
            PyObject *before = PyList_GET_ITEM(w->held, 2 * k + j); /* None */
            PyList_SET_ITEM(w->held, 2 * k + j, Py_NewRef(j ? plan : name));
            Py_DECREF(before);
        }
        w->kept++;
    }
    c->plan = plan;
    c->rules = rules_of(plan);
    c->stream = PyObject_IsTrue(PyTuple_GET_ITEM(plan, 7)) == 1;
    c->name = c == once ? NULL : name;
    c->row = NULL;
    c->at = 0;
    return c;
}

/* the table's row of a kept output, or NULL (none, or an exception set), found without the dict's lookup
 * (~120 instructions) while the table is as it was when the slot last looked: a dict's version changes with
 * every store into it and is never that of another state of any dict, and a row leaves the table only by a
 * store, so a row seen at this version is still there. Writes change their rows in place when only the table
 * holds them, so in a loop whose rows nobody else holds the version stays, and so does every slot's row */
static PyObject *last_row(Writer *w, Compiled *c, PyObject *name) {
#if PY_VERSION_HEX < 0x030C0000 /* ma_version_tag is deprecated from 3.12 */
    uint64_t now = ((PyDictObject *)w->table)->ma_version_tag;
    if (c->name != NULL && c->at == now) return c->last;
    PyObject *row = PyDict_GetItemWithError(w->table, name);
    if (c->name != NULL && !PyErr_Occurred()) {
        c->last = row;
        c->at = now;
    }
    return row;
#else
    (void)c;
    return PyDict_GetItemWithError(w->table, name);
#endif
}

/* the queued state entries into `pending`, in order, their slots emptied: before anything reads or fills it.
 * 0, or -1 on an exception, with the entries it did not merge still queued. It runs no Python code (the dict
 * is empty while anything is queued, the names are exact strs, a row holds plain values), so under the GIL it
 * is whole for every other thread even where the bus's lock is not held: Bus.end_step reads `pending` without
 * it, and the lock's holders (confirm, _send) read it with it, so this cannot take it */
static int merge_queued(Writer *w) {
    Py_ssize_t k = 0, n = w->n_queued;
    for (; k < n; k++) {
        Compiled *c = w->queued[k];
        if (PyDict_SetItem(w->pending, c->name, c->row) < 0) break;
        Py_CLEAR(c->row);
    }
    w->n_queued = n - k;
    memmove(w->queued, w->queued + k, (size_t)(n - k) * sizeof(Compiled *));
    return k < n ? -1 : 0;
}

/* a state output's row into the next frame: queued in its slot, without a dict store (~150 instructions a
 * write, and end_step's new dict and walk of it), when `pending` is empty; else into `pending` */
static int queue_state(Writer *w, Compiled *c, PyObject *name, PyObject *row) {
    if (c == NULL || PyDict_GET_SIZE(w->pending) > 0)
        return merge_queued(w) < 0 ? -1 : PyDict_SetItem(w->pending, name, row);
    if (c->row == NULL) w->queued[w->n_queued++] = c;
    Py_XSETREF(c->row, Py_NewRef(row));
    return 0;
}

/* Bus.write_many's checks and Bus._commit in one, for n (name, value) pairs under the bus's lock: every value
 * encoded, then stored with the next seqs (new references in seq_out). 1 when stored, 0 when Python must take
 * the writes (nothing stored), -1 on an exception */
static int commit_pairs(Writer *w, PyObject *const *names, PyObject *const *values, Py_ssize_t n, PyObject *t_obj,
                        PyObject **seq_out) {
    int64_t t_ns;
    if (t_obj == Py_None) {
        t_ns = wall_ns();
    } else if (!int_of(t_obj, &t_ns)) {
        return 0;
    }
    Write wr[MAX_ENTRIES];
    Py_ssize_t got = 0, stored = 0;
    int result = 0;
    PyObject *t = NULL, *mono = NULL;
    /* pass 1: check and encode all; nothing is stored unless every value passes */
    for (; got < n; got++) {
        Write *e = &wr[got];
        Compiled once;
        Compiled *c = plan_of(w, names[got], &once);
        PyObject *last = c == NULL ? NULL : last_row(w, c, names[got]);
        if (c == NULL || PyErr_Occurred()) {
            PyErr_Clear();
            goto done;
        }
        /* the seq after the row's: none yet is seq 0; a row of another incarnation, or a seq at int64's end, is
         * for Python to judge */
        e->seq = 0;
        if (last != NULL && (row_seq(last, w->inc, w->incarnation, &e->seq) != 1 || e->seq == INT64_MAX)) goto done;
        e->seq++;
        int ok;
        e->slot = c == &once ? NULL : c;
        e->stream = c->stream;
        e->wired = NULL;
        if (c->rules.vtype <= A_B1) {
            ok = encode_array(c->plan, values[got], &e->value, e->stream ? &e->wired : NULL);
        } else {
            ok = encode_scalar(&c->rules, values[got], &e->value);
            if (ok == 1 && e->stream) e->wired = Py_NewRef(e->value);
        }
        if (ok < 0) result = -1;
        if (ok != 1) goto done;
        e->old = Py_XNewRef(last);
    }
    /* pass 2: the table row, the frame entry (and a stream's history), the seqs; one time and one arrival
     * object for all, a lone write's the ints of its row before (int_at) */
    result = -1;
    PyObject *lone = n == 1 ? row_alone(wr[0].old, 1) : NULL;
    t = t_obj != Py_None ? Py_NewRef(t_obj) : int_at(lone, 1, t_ns);
    mono = t == NULL ? NULL : int_at(lone, 4, mono_ns());
    if (mono == NULL) goto done;
    for (; stored < n; stored++) {
        Write *e = &wr[stored];
        PyObject *name = names[stored], *r = NULL;
        PyObject *alone = row_alone(e->old, 1);
        PyObject *seq = int_at(alone, 2, e->seq);
        int bad = seq == NULL || store_row(w->table, name, alone, e->value, t, seq, w->inc, mono, &r) < 0;
        if (!bad && e->stream) {
            PyObject *entry = PyTuple_Pack(4, name, seq, t, e->wired);
            if (entry != NULL) untrack_atomic(entry);
            PyObject *history = entry == NULL ? NULL : PyDict_GetItemWithError(w->histories, name);
            bad = history == NULL || PyList_Append(w->stream_list, entry);
            if (!bad) {
                PyObject *ok = PyObject_CallMethodOneArg(history, s_append, entry);
                bad = ok == NULL;
                Py_XDECREF(ok);
            }
            Py_XDECREF(entry);
        } else if (!bad) {
            /* the row itself, not an entry: frame() reads its seq, time and value (an array's wire form is the
             * bytes under it), and a write saves a tuple and its release */
            bad = queue_state(w, e->slot, name, r);
        }
        if (bad) {
            Py_XDECREF(seq);
            if (!PyErr_Occurred()) PyErr_Format(PyExc_KeyError, "no stream history for %U", name);
            goto done;
        }
        seq_out[stored] = seq;
    }
    result = 1;

done:
    if (result != 1)
        for (Py_ssize_t k = 0; k < stored; k++) Py_DECREF(seq_out[k]);
    for (Py_ssize_t k = 0; k < got; k++) {
        Py_DECREF(wr[k].value);
        Py_XDECREF(wr[k].wired);
        Py_XDECREF(wr[k].old);
    }
    Py_XDECREF(t);
    Py_XDECREF(mono);
    return result;
}

/* commit_pairs with the bus's lock held, and its waiters woken after a write */
static int commit_locked(Writer *w, PyObject *const *names, PyObject *const *values, Py_ssize_t n, PyObject *t_obj,
                         PyObject **seq_out) {
    if (lock_take((Lock *)w->lock, -1) < 0) return -1;
    int ok = commit_pairs(w, names, values, n, t_obj, seq_out);
    if (ok == 1 && w->waiting > 0) {
        PyObject *r = PyObject_CallNoArgs(w->notify_all);
        if (r == NULL) { /* stored, but the caller learns of the error */
            for (Py_ssize_t k = 0; k < n; k++) Py_DECREF(seq_out[k]);
            ok = -1;
        }
        Py_XDECREF(r);
    }
    lock_give((Lock *)w->lock);
    return ok;
}

/* Bus.write(name, value, t_ns=None): one value; its seq */
static PyObject *writer_write(Writer *w, PyObject *const *args, Py_ssize_t nargs, PyObject *kwnames) {
    static const char *const params[] = {"name", "value", "t_ns"};
    PyObject *a[3], *seq;
    if (!take_params("write", args, nargs, kwnames, params, 3, 2, Py_None, a)) return NULL;
    int ok = commit_locked(w, a, a + 1, 1, a[2], &seq);
    if (ok == 1) return seq;
    if (ok < 0) return NULL;
    PyObject *one = PyDict_New();
    if (one == NULL || PyDict_SetItem(one, a[0], a[1])) { Py_XDECREF(one); return NULL; }
    PyObject *call[2] = {one, a[2]};
    PyObject *seqs = PyObject_Vectorcall(w->python, call, 2, NULL);
    Py_DECREF(one);
    if (seqs == NULL) return NULL;
    seq = PyList_Check(seqs) && PyList_GET_SIZE(seqs) == 1 ? Py_NewRef(PyList_GET_ITEM(seqs, 0)) : NULL;
    if (seq == NULL) PyErr_SetString(PyExc_RuntimeError, "the Python write_many must give a list of one seq");
    Py_DECREF(seqs);
    return seq;
}

/* Bus.write_many(values, t_ns=None): several values with one timestamp; their seqs */
static PyObject *writer_write_many(Writer *w, PyObject *const *args, Py_ssize_t nargs, PyObject *kwnames) {
    static const char *const params[] = {"values", "t_ns"};
    PyObject *a[2];
    if (!take_params("write_many", args, nargs, kwnames, params, 2, 1, Py_None, a)) return NULL;
    if (!PyDict_Check(a[0])) return PyObject_Vectorcall(w->python, a, 2, NULL);
    Py_ssize_t n = PyDict_GET_SIZE(a[0]), pos = 0, k = 0;
    PyObject *names[MAX_ENTRIES], *values[MAX_ENTRIES], *seqs[MAX_ENTRIES];
    int ok = 0;
    if (n <= MAX_ENTRIES) {
        /* held: the lock's acquire may let another thread change the dict meanwhile */
        while (k < n && PyDict_Next(a[0], &pos, &names[k], &values[k])) {
            Py_INCREF(names[k]);
            Py_INCREF(values[k]);
            k++;
        }
        ok = commit_locked(w, names, values, k, a[1], seqs);
        for (Py_ssize_t i = 0; i < k; i++) {
            Py_DECREF(names[i]);
            Py_DECREF(values[i]);
        }
        n = k;
    }
    if (ok < 0) return NULL;
    if (ok == 0) return PyObject_Vectorcall(w->python, a, 2, NULL);
    PyObject *out = PyList_New(n);
    if (out == NULL) {
        for (k = 0; k < n; k++) Py_DECREF(seqs[k]);
        return NULL;
    }
    for (k = 0; k < n; k++) PyList_SET_ITEM(out, k, seqs[k]);
    return out;
}

static PyObject *writer_end_step(Writer *w, PyObject *unused); /* after frame() */

#define WRITER_REFS(X) X(plans) X(inc) X(table) X(histories) X(slots) X(held) X(pending) X(stream_list) X(blobs) X(lock) \
    X(send_lock) X(notify_all) X(python) X(python_end_step) X(python_frame) X(process) X(pub) X(flush_at)

/* a GC type's traverse, clear and dealloc, over the object fields its REFS(X) lists; REFS(NULLED) on `o`
 * sets them all to NULL, for a constructor that may fail half way */
#define VISITED(f) Py_VISIT(o->f);
#define CLEARED(f) Py_CLEAR(o->f);
#define NULLED(f) o->f = NULL;
#define GC_HOOKS(name, Type, REFS)                                                                         \
    static int name##_traverse(Type *o, visitproc visit, void *arg) { REFS(VISITED) return 0; }           \
    static int name##_clear(Type *o) { REFS(CLEARED) return 0; }                                            \
    static void name##_dealloc(Type *o) {                                                                   \
        PyObject_GC_UnTrack(o);                                                                             \
        name##_clear(o);                                                                                    \
        Py_TYPE(o)->tp_free((PyObject *)o);                                                                 \
    }

/* the writer's: its object fields and the rows it has queued or is sending, and its arrays of them */
static int writer_traverse(Writer *o, visitproc visit, void *arg) {
    for (Py_ssize_t k = 0; k < o->n_queued; k++) Py_VISIT(o->queued[k]->row);
    for (Py_ssize_t k = 0; k < o->n_sending; k++) Py_VISIT(o->sending[2 * k + 1]);
    WRITER_REFS(VISITED)
    return 0;
}

static void drop_sending(Writer *w) {
    for (Py_ssize_t k = 0; k < w->n_sending; k++) Py_CLEAR(w->sending[2 * k + 1]);
    w->n_sending = 0;
}

static int writer_clear(Writer *o) {
    for (Py_ssize_t k = 0; k < o->n_queued; k++) Py_CLEAR(o->queued[k]->row); /* before the slots they are in */
    o->n_queued = 0;
    drop_sending(o);
    WRITER_REFS(CLEARED)
    return 0;
}

static void writer_dealloc(Writer *o) {
    PyObject_GC_UnTrack(o);
    writer_clear(o);
    PyMem_Free(o->queued);
    PyMem_Free(o->sending);
    Py_TYPE(o)->tp_free((PyObject *)o);
}

static PyMethodDef writer_methods[] = {
    {"write", (PyCFunction)(void (*)(void))writer_write, METH_FASTCALL | METH_KEYWORDS, "write(name, value, t_ns=None) -> seq"},
    {"write_many", (PyCFunction)(void (*)(void))writer_write_many, METH_FASTCALL | METH_KEYWORDS,
     "write_many(values, t_ns=None) -> seqs"},
    {"end_step", (PyCFunction)writer_end_step, METH_NOARGS, "end_step(): Bus.end_step"},
    {NULL, NULL, 0, NULL},
};

static PyMemberDef writer_members[] = {
    {"waiting", T_PYSSIZET, offsetof(Writer, waiting), 0, "threads waiting on the bus's condition"},
    {"budget", T_DOUBLE, offsetof(Writer, budget), 0, "frames the rate limit allows at budget_t"},
    {"budget_t", T_DOUBLE, offsetof(Writer, budget_t), 0, "time.monotonic() of budget"},
    {"frame_seq", T_LONGLONG, offsetof(Writer, frame_seq), 0, "the last frame's seq"},
    {"tx_frames", T_LONGLONG, offsetof(Writer, tx_frames), 0, "state and stream frames sent"},
    {NULL, 0, 0, 0, NULL},
};

/* the object fields Python may set, each of a given type (NULL: any) or None when `none` */
typedef struct {
    size_t offset;
    PyTypeObject *type;
    int none;
} Field;

static Field f_pending = {offsetof(Writer, pending), &PyDict_Type, 0};
static Field f_stream_list = {offsetof(Writer, stream_list), &PyList_Type, 0};
static Field f_blobs = {offsetof(Writer, blobs), &PyDict_Type, 0};
static Field f_flush_at = {offsetof(Writer, flush_at), &PyFloat_Type, 1};
static Field f_pub = {offsetof(Writer, pub), NULL, 1};

static PyObject *field_get(Writer *w, Field *f) { return Py_NewRef(*(PyObject **)((char *)w + f->offset)); }

/* `pending` for Python: with the queued entries merged into it first; set, the queued entries go into the dict
 * it replaces (whoever swaps it out sends them) */
static PyObject *pending_get(Writer *w, void *unused) {
    (void)unused;
    return merge_queued(w) < 0 ? NULL : Py_NewRef(w->pending);
}

static int field_set(Writer *w, PyObject *v, Field *f) {
    if (f == &f_pending && merge_queued(w) < 0) return -1;
    if (v == NULL || (f->type != NULL && !(f->none && v == Py_None) && !Py_IS_TYPE(v, f->type))) {
        PyErr_Format(PyExc_TypeError, "a Writer's field must be %s%s, not %.50s", f->type ? f->type->tp_name : "an object",
                     f->none ? " or None" : "", v == NULL ? "deleted" : Py_TYPE(v)->tp_name);
        return -1;
    }
    Py_SETREF(*(PyObject **)((char *)w + f->offset), Py_NewRef(v));
    return 0;
}

#define FIELD(name, doc) {#name, (getter)field_get, (setter)field_set, doc, &f_##name}
static PyGetSetDef writer_getset[] = {
    {"pending", (getter)pending_get, (setter)field_set,
     "the next frame's state entries: name -> entry, or the table row a C write filed", &f_pending},
    FIELD(stream_list, "the next frame's stream entries"),
    FIELD(blobs, "the next blob frame's entries"),
    FIELD(flush_at, "when the flusher sends a deferred frame (time.monotonic()), or None"),
    FIELD(pub, "the frame publisher (its put(bytes)), None until the bus opens"),
    {NULL, NULL, NULL, NULL, NULL},
};

static PyTypeObject WriterType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "dsim._wire.Writer",
    .tp_basicsize = sizeof(Writer),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_HAVE_GC,
    .tp_doc = "A bus's write path: writer() makes one",
    .tp_traverse = (traverseproc)writer_traverse,
    .tp_clear = (inquiry)writer_clear,
    .tp_dealloc = (destructor)writer_dealloc,
    .tp_methods = writer_methods,
    .tp_members = writer_members,
    .tp_getset = writer_getset,
};

static PyObject *writer_type_check(PyObject *w) {
    if (Py_IS_TYPE(w, &WriterType)) return w;
    PyErr_Format(PyExc_TypeError, "a dsim._wire.Writer was expected, not %.50s", Py_TYPE(w)->tp_name);
    return NULL;
}

/* writer(bus, plans, table, histories, lock, send_lock, condition, (period, headroom, burst)): the Writer of a
 * Bus, of its incarnation and process, whose _write_python, _end_step_python and _frame it calls for what it
 * leaves to Python, with empty pending entries and a full rate budget */
static PyObject *writer(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    PyObject *bus, *plans, *table, *histories, *lock, *send_lock, *cond, *rate;
    if (!take_args("writer", args, nargs, "odddooot", &bus, &plans, &table, &histories, &lock, &send_lock, &cond, &rate))
        return NULL;
    if (!Py_IS_TYPE(lock, &LockType) || !Py_IS_TYPE(send_lock, &LockType)) {
        PyErr_SetString(PyExc_TypeError, "writer() arguments 5 and 6 must be dsim._wire.Locks");
        return NULL;
    }
    double limits[3];
    for (int i = 0; i < 3; i++) {
        limits[i] = PyTuple_GET_SIZE(rate) == 3 ? PyFloat_AsDouble(PyTuple_GET_ITEM(rate, i)) : -1.0;
        if (!(limits[i] > 0)) {
            if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "writer() argument 8 must be (period, headroom, burst), all > 0");
            return NULL;
        }
    }
    Writer *w = PyObject_GC_New(Writer, &WriterType), *o = w;
    if (w == NULL) return NULL;
    WRITER_REFS(NULLED)
    w->period = limits[0];
    w->headroom = limits[1];
    w->burst = w->budget = limits[2];
    w->budget_t = 0.0;
    w->frame_seq = w->tx_frames = 0;
    w->waiting = 0;
    w->queued = NULL;
    w->sending = NULL;
    w->n_queued = w->n_sending = 0;
    PyObject_GC_Track(w);
    PyObject *objs[] = {plans, table, histories, lock, send_lock, Py_None, Py_None};
    PyObject **fields[] = {&w->plans, &w->table, &w->histories, &w->lock, &w->send_lock, &w->pub, &w->flush_at};
    for (int i = 0; i < 7; i++) *fields[i] = Py_NewRef(objs[i]);
    if ((w->inc = PyObject_GetAttrString(bus, "incarnation")) == NULL
        || (w->process = PyObject_GetAttrString(bus, "process")) == NULL
        || (w->python = PyObject_GetAttrString(bus, "_write_python")) == NULL
        || (w->python_end_step = PyObject_GetAttrString(bus, "_end_step_python")) == NULL
        || (w->python_frame = PyObject_GetAttrString(bus, "_frame")) == NULL
        || (w->notify_all = PyObject_GetAttrString(cond, "notify_all")) == NULL
        || (w->pending = PyDict_New()) == NULL || (w->stream_list = PyList_New(0)) == NULL
        || (w->blobs = PyDict_New()) == NULL) {
        Py_DECREF(w);
        return NULL;
    }
    size_t n = 8;
    while (n < 2 * (size_t)PyDict_GET_SIZE(plans)) n *= 2; /* at most half full */
    w->mask = n - 1;
    w->kept = 0;
    if ((w->slots = PyByteArray_FromStringAndSize(NULL, (Py_ssize_t)(n * sizeof(Compiled)))) == NULL
        || (w->held = PyList_New((Py_ssize_t)(2 * n))) == NULL) {
        Py_DECREF(w);
        return NULL;
    }
    memset(PyByteArray_AS_STRING(w->slots), 0, n * sizeof(Compiled));
    if ((w->queued = PyMem_Calloc(n, sizeof(Compiled *))) == NULL
        || (w->sending = PyMem_Calloc(2 * n, sizeof(PyObject *))) == NULL) {
        Py_DECREF(w);
        return PyErr_NoMemory();
    }
    for (size_t i = 0; i < 2 * n; i++) PyList_SET_ITEM(w->held, (Py_ssize_t)i, Py_NewRef(Py_None));
    if (!int_of(w->inc, &w->incarnation) || !PyUnicode_CheckExact(w->process)) {
        PyErr_SetString(PyExc_TypeError, "writer(): the bus's incarnation must be an int of int64, its process a str");
        Py_DECREF(w);
        return NULL;
    }
    return (PyObject *)w;
}

/* zenoh's threads are not Python's. zenoh-python runs each callback between PyGILState_Ensure and Release, and
 * on a thread that keeps no thread state of its own that pair makes one and frees it again every time: its
 * frame stack mmap'd and munmap'd, and the munmap a TLB shootdown of every CPU the process runs on (a VM exit
 * each). One Ensure left unreleased keeps this thread's state for the thread's life, so every later callback on
 * it only takes the GIL: 25-35 us less a received frame on the 2-core VM. Called with the GIL held. */
static _Thread_local int state_kept;

static void keep_state(void) {
    if (!state_kept) {
        state_kept = 1;
        (void)PyGILState_Ensure();
    }
}

static PyObject *keep_thread_state(PyObject *self, PyObject *unused) {
    (void)self, (void)unused;
    int before = state_kept;
    keep_state();
    return PyBool_FromLong(!before);
}

/* receiver(bus, peer, writer, fallback): the frame subscription's callback for one peer, zenoh sample -> None.
 * Bus._on_frame's fast path in C: the payload's bytes, the bus's lock, the peer's plans, apply() and a wake-up
 * of the bus's waiters; whatever that path does not take (a frame too big, a peer without plans or being
 * synced, a frame apply() leaves to Python) goes whole to `fallback`, Bus._on_frame for that sender */
typedef struct {
    PyObject_HEAD
    vectorcallfunc vectorcall;
    PyObject *bus, *peer, *writer, *fallback, *sender;
    PyObject *lock, *table, *queues, *live; /* the bus's */
    Py_ssize_t max_bytes;
} Receiver;

static PyObject *s_payload, *s_to_bytes, *s_plans, *s_syncing, *s_incarnation, *s_names, *s_queue_all;

static PyObject *receiver_call(Receiver *r, PyObject *const *args, size_t nargsf, PyObject *kwnames) {
    if (PyVectorcall_NARGS(nargsf) != 1 || kwnames != NULL) {
        PyErr_SetString(PyExc_TypeError, "a receiver takes one zenoh sample");
        return NULL;
    }
    keep_state();
    PyObject *sample = args[0];
    PyObject *zbytes = PyObject_GetAttr(sample, s_payload);
    PyObject *payload = zbytes == NULL ? NULL : PyObject_CallMethodNoArgs(zbytes, s_to_bytes);
    Py_XDECREF(zbytes);
    if (payload == NULL) return NULL;
    PyObject *result = NULL;
    if (PyBytes_CheckExact(payload) && PyBytes_GET_SIZE(payload) <= r->max_bytes) {
        if (lock_take((Lock *)r->lock, -1) < 0) {
            Py_DECREF(payload);
            return NULL;
        }
        PyObject *plans = PyObject_GetAttr(r->peer, s_plans);
        PyObject *syncing = plans == NULL ? NULL : PyObject_GetAttr(r->peer, s_syncing);
        PyObject *inc = syncing == NULL ? NULL : PyObject_GetAttr(r->peer, s_incarnation);
        PyObject *names = inc == NULL ? NULL : PyObject_GetAttr(r->peer, s_names);
        PyObject *queue_all = names == NULL ? NULL : PyObject_GetAttr(r->bus, s_queue_all);
        if (queue_all != NULL && PyDict_Check(plans) && syncing == Py_False && PyLong_Check(inc) && PyList_Check(names)) {
            PyObject *a[9] = {payload, r->sender, inc, plans, r->table, r->queues, queue_all, r->live, names};
            result = apply(NULL, a, 9);
            if (result == Py_True && ((Writer *)r->writer)->waiting > 0) {
                PyObject *ok = PyObject_CallNoArgs(((Writer *)r->writer)->notify_all);
                Py_XDECREF(ok);
                if (ok == NULL) Py_CLEAR(result);
            }
        } else if (queue_all != NULL) {
            result = Py_NewRef(Py_None); /* not ours to take: the fallback's */
        }
        Py_XDECREF(plans);
        Py_XDECREF(syncing);
        Py_XDECREF(inc);
        Py_XDECREF(names);
        Py_XDECREF(queue_all);
        lock_give((Lock *)r->lock);
    } else {
        result = Py_NewRef(Py_None);
    }
    Py_DECREF(payload);
    if (result == NULL) return NULL;
    if (result == Py_None) { /* all of Bus._on_frame, from the sample */
        Py_DECREF(result);
        return PyObject_CallOneArg(r->fallback, sample);
    }
    Py_DECREF(result);
    Py_RETURN_NONE;
}

#define RECEIVER_REFS(X) X(bus) X(peer) X(writer) X(fallback) X(sender) X(lock) X(table) X(queues) X(live)

GC_HOOKS(receiver, Receiver, RECEIVER_REFS)

static PyTypeObject ReceiverType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "dsim._wire.Receiver",
    .tp_basicsize = sizeof(Receiver),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_HAVE_GC | Py_TPFLAGS_HAVE_VECTORCALL,
    .tp_doc = "A peer's frame callback: receiver() makes one",
    .tp_vectorcall_offset = offsetof(Receiver, vectorcall),
    .tp_call = PyVectorcall_Call,
    .tp_traverse = (traverseproc)receiver_traverse,
    .tp_clear = (inquiry)receiver_clear,
    .tp_dealloc = (destructor)receiver_dealloc,
};

static PyObject *receiver(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    PyObject *bus, *peer, *writer, *fallback;
    if (!take_args("receiver", args, nargs, "oooo", &bus, &peer, &writer, &fallback)) return NULL;
    if (writer_type_check(writer) == NULL) return NULL;
    if (!PyCallable_Check(fallback)) {
        PyErr_SetString(PyExc_TypeError, "receiver() argument 4 must be callable");
        return NULL;
    }
    Receiver *r = PyObject_GC_New(Receiver, &ReceiverType), *o = r;
    if (r == NULL) return NULL;
    RECEIVER_REFS(NULLED)
    r->vectorcall = (vectorcallfunc)receiver_call;
    r->bus = Py_NewRef(bus);
    r->peer = Py_NewRef(peer);
    r->writer = Py_NewRef(writer);
    r->fallback = Py_NewRef(fallback);
    r->lock = Py_NewRef(((Writer *)writer)->lock);
    r->table = Py_NewRef(((Writer *)writer)->table);
    PyObject_GC_Track(r);
    PyObject *rx = NULL, *max_bytes = NULL;
    if ((r->sender = PyObject_GetAttrString(peer, "process")) == NULL
        || (r->queues = PyObject_GetAttrString(bus, "_queues")) == NULL
        || (rx = PyObject_GetAttrString(bus, "rx")) == NULL || (r->live = PyObject_GetAttrString(rx, "live")) == NULL
        || (max_bytes = PyObject_GetAttrString(bus, "max_frame_bytes")) == NULL
        || (r->max_bytes = PyLong_AsSsize_t(max_bytes)) == -1) {
        Py_XDECREF(rx);
        Py_XDECREF(max_bytes);
        Py_DECREF(r);
        return NULL;
    }
    Py_DECREF(rx);
    Py_DECREF(max_bytes);
    if (!PyUnicode_CheckExact(r->sender) || !PyDict_Check(r->queues) || !PyArray_Check(r->live)) {
        PyErr_SetString(PyExc_TypeError, "receiver(): the peer's process must be a str, the bus's _queues a dict and rx.live an array");
        Py_DECREF(r);
        return NULL;
    }
    return (PyObject *)r;
}

/* msgpack of a frame, in the canonical form msgpack-python's Packer(use_bin_type=True) gives, packed in one pass:
 * into `stack` while it fits, then into a heap buffer that doubles; `failed` once memory ran out */
#define WR_STACK 16384
typedef struct {
    unsigned char *buf;
    Py_ssize_t n, cap;
    int failed;
    unsigned char stack[WR_STACK];
} Wr;

static void wr_init(Wr *w) {
    w->buf = w->stack;
    w->n = 0;
    w->cap = WR_STACK;
    w->failed = 0;
}

static void wr_free(Wr *w) {
    if (w->buf != w->stack) PyMem_Free(w->buf);
}

/* a buffer with room for n more bytes (not inline: the rare case) */
static void grow(Wr *w, Py_ssize_t n) {
    Py_ssize_t cap = w->cap;
    while (n > cap - w->n) {
        if (cap > PY_SSIZE_T_MAX / 2) { w->failed = 1; return; }
        cap *= 2;
    }
    unsigned char *buf = PyMem_Malloc((size_t)cap);
    if (buf == NULL) { w->failed = 1; return; }
    memcpy(buf, w->buf, (size_t)w->n);
    wr_free(w);
    w->buf = buf;
    w->cap = cap;
}

/* The msgpack heads at p, which has room for them (9 bytes; a str's or an array's 5), each returning the end of
 * what it wrote; the puts below reserve that room and write there. Inline: a frame is a few heads of a few bytes
 * for each entry, where calls and checks cost more than the bytes (gcc left put_int and put_str out of line, 40
 * and 60 instructions a call) */
SMALL unsigned char *be_to(unsigned char *p, unsigned char head, uint64_t v, int n) {
    *p++ = head;
    for (int i = 0; i < n; i++) *p++ = (unsigned char)(v >> (8 * (n - 1 - i)));
    return p;
}

SMALL unsigned char *int_to(unsigned char *p, int64_t v) {
    if (v >= 0) {
        if (v <= 0x7f) { *p = (unsigned char)v; return p + 1; }
        if (v <= 0xff) return be_to(p, 0xcc, v, 1);
        if (v <= 0xffff) return be_to(p, 0xcd, v, 2);
        if (v <= 0xffffffffLL) return be_to(p, 0xce, v, 4);
        return be_to(p, 0xcf, v, 8);
    }
    if (v >= -32) { *p = (unsigned char)(int8_t)v; return p + 1; }
    if (v >= -128) return be_to(p, 0xd0, (uint8_t)v, 1);
    if (v >= -32768) return be_to(p, 0xd1, (uint16_t)v, 2);
    if (v >= -2147483648LL) return be_to(p, 0xd2, (uint32_t)v, 4);
    return be_to(p, 0xd3, (uint64_t)v, 8);
}

SMALL unsigned char *array_to(unsigned char *p, Py_ssize_t n) {
    if (n < 16) { *p = (unsigned char)(0x90 | n); return p + 1; }
    return n <= 0xffff ? be_to(p, 0xdc, n, 2) : be_to(p, 0xdd, n, 4);
}

SMALL unsigned char *str_to(unsigned char *p, const char *s, Py_ssize_t n) {
    if (n < 32) *p++ = (unsigned char)(0xa0 | n);
    else p = n <= 0xff ? be_to(p, 0xd9, n, 1) : n <= 0xffff ? be_to(p, 0xda, n, 2) : be_to(p, 0xdb, n, 4);
    memcpy(p, s, (size_t)n);
    return p + n;
}

/* where n more bytes go: the buffer's end, grown to hold them, or NULL once memory ran out (w->failed) */
SMALL unsigned char *room(Wr *w, Py_ssize_t n) {
    if (n > w->cap - w->n) grow(w, n);
    return w->failed ? NULL : w->buf + w->n;
}

/* the buffer ends at `end`, which room() gave or a head written there returned */
SMALL void upto(Wr *w, unsigned char *end) { w->n = end - w->buf; }

SMALL void put(Wr *w, const void *s, Py_ssize_t n) {
    unsigned char *p = room(w, n);
    if (p != NULL) {
        memcpy(p, s, (size_t)n);
        upto(w, p + n);
    }
}

SMALL void put_be(Wr *w, unsigned char head, uint64_t v, int n) {
    unsigned char *p = room(w, 9);
    if (p != NULL) upto(w, be_to(p, head, v, n));
}

SMALL void put_int(Wr *w, int64_t v) {
    unsigned char *p = room(w, 9);
    if (p != NULL) upto(w, int_to(p, v));
}

SMALL void put_array(Wr *w, Py_ssize_t n) {
    unsigned char *p = room(w, 5);
    if (p != NULL) upto(w, array_to(p, n));
}

SMALL void put_str(Wr *w, const char *s, Py_ssize_t n) {
    unsigned char *p = room(w, 5 + n);
    if (p != NULL) upto(w, str_to(p, s, n));
}

/* msgpack ext `code` of n (< 2**32) bytes */
SMALL void put_ext(Wr *w, int8_t code, const char *data, Py_ssize_t n) {
    static const unsigned char fixed[17] = {[1] = 0xd4, [2] = 0xd5, [4] = 0xd6, [8] = 0xd7, [16] = 0xd8};
    unsigned char *p = room(w, 6 + n);
    if (p == NULL) return;
    if (n <= 16 && fixed[n]) *p++ = fixed[n];
    else p = n <= 0xff ? be_to(p, 0xc7, n, 1) : n <= 0xffff ? be_to(p, 0xc8, n, 2) : be_to(p, 0xc9, n, 4);
    *p++ = (unsigned char)code;
    memcpy(p, data, (size_t)n);
    upto(w, p + n);
}

/* one value of an entry; 0 for a type (or size) left to msgpack-python */
static int put_value(Wr *w, PyObject *v) {
    if (PyFloat_CheckExact(v)) {
        double d = PyFloat_AS_DOUBLE(v);
        uint64_t u;
        memcpy(&u, &d, 8);
        put_be(w, 0xcb, u, 8);
    } else if (PyBool_Check(v)) {
        unsigned char c = v == Py_True ? 0xc3 : 0xc2;
        put(w, &c, 1);
    } else if (PyLong_CheckExact(v)) {
        int64_t i;
        if (!int_of(v, &i)) return 0;
        put_int(w, i);
    } else if (PyUnicode_CheckExact(v)) {
        Py_ssize_t n;
        const char *s = PyUnicode_AsUTF8AndSize(v, &n);
        if (s == NULL || n > 0xffffffffLL) { PyErr_Clear(); return 0; }
        put_str(w, s, n);
    } else if (PyBytes_CheckExact(v) || (Py_TYPE(v) == (PyTypeObject *)ext_type && PyTuple_GET_SIZE(v) == 2)) {
        int ext = !PyBytes_CheckExact(v);
        PyObject *data = ext ? PyTuple_GET_ITEM(v, 1) : v;
        if (!PyBytes_CheckExact(data)) return 0;
        Py_ssize_t n = PyBytes_GET_SIZE(data);
        if (n > 0xffffffffLL) return 0;
        if (ext) {
            PyObject *code = PyTuple_GET_ITEM(v, 0);
            long c = PyLong_CheckExact(code) ? PyLong_AsLong(code) : 1000;
            if (c < -128 || c > 127) { PyErr_Clear(); return 0; }
            put_ext(w, (int8_t)c, PyBytes_AS_STRING(data), n);
        } else {
            if (n <= 0xff) put_be(w, 0xc4, n, 1);
            else if (n <= 0xffff) put_be(w, 0xc5, n, 2);
            else put_be(w, 0xc6, n, 4);
            put(w, PyBytes_AS_STRING(data), n);
        }
    } else {
        return 0;
    }
    return 1;
}

/* an entry's array head and its name, seq and t_ns; its value is the caller's to put */
static int put_head(Wr *w, PyObject *name, PyObject *seq, PyObject *t) {
    int64_t s, ns;
    if (!PyUnicode_CheckExact(name) || !int_of(seq, &s) || !int_of(t, &ns)) return 0;
    if (PyUnicode_IS_COMPACT_ASCII(name)) { /* most names: their UTF-8 is their data; all the head in one room */
        Py_ssize_t n = PyUnicode_GET_LENGTH(name);
        unsigned char *p = room(w, 1 + 5 + n + 9 + 9);
        if (p != NULL) {
            *p = 0x94; /* an array of 4 */
            upto(w, int_to(int_to(str_to(p + 1, (const char *)PyUnicode_1BYTE_DATA(name), n), s), ns));
        }
        return 1;
    }
    put_array(w, 4);
    if (!put_value(w, name)) return 0;
    put_int(w, s);
    put_int(w, ns);
    return 1;
}

/* an entry (name, seq, t_ns, value) */
static int put_entry(Wr *w, PyObject *e) {
    if (!PyTuple_CheckExact(e) || PyTuple_GET_SIZE(e) != 4) return 0;
    return put_head(w, PyTuple_GET_ITEM(e, 0), PyTuple_GET_ITEM(e, 1), PyTuple_GET_ITEM(e, 2))
           && put_value(w, PyTuple_GET_ITEM(e, 3));
}

/* a pending state's entry: an entry, or the table row (value, t_ns, seq, incarnation, mono_ns) the writer filed
 * under the name; a row's array is a view of its wire form, msgpack.ExtType(1, the bytes under it) */
static int put_pending(Wr *w, PyObject *name, PyObject *e) {
    if (!PyTuple_CheckExact(e) || PyTuple_GET_SIZE(e) != 5) return put_entry(w, e);
    PyObject *v = PyTuple_GET_ITEM(e, 0);
    if (!put_head(w, name, PyTuple_GET_ITEM(e, 2), PyTuple_GET_ITEM(e, 1))) return 0;
    if (!PyArray_CheckExact(v)) return put_value(w, v);
    PyObject *wire = PyArray_BASE((PyArrayObject *)v);
    if (wire == NULL || !PyBytes_CheckExact(wire)) return 0;
    if (PyBytes_GET_SIZE(wire) > 0xffffffffLL) return 0;
    put_ext(w, 1, PyBytes_AS_STRING(wire), PyBytes_GET_SIZE(wire));
    return 1;
}

/* a frame of the state entries in `state` (a dict, or NULL) and in the n (name, row) pairs of `rows`, then the
 * stream's */
static int put_frame(Wr *w, PyObject *head[5], PyObject *state, PyObject *const *rows, Py_ssize_t n,
                     PyObject *stream) {
    put_array(w, 7);
    put_int(w, 1); /* codec.VERSION */
    for (int i = 0; i < 5; i++)
        if (!put_value(w, head[i])) return 0;
    put_array(w, (state != NULL ? PyDict_GET_SIZE(state) : 0) + n + PyList_GET_SIZE(stream));
    Py_ssize_t pos = 0;
    PyObject *key, *e;
    while (state != NULL && PyDict_Next(state, &pos, &key, &e))
        if (!put_pending(w, key, e)) return 0;
    for (Py_ssize_t k = 0; k < n; k++)
        if (!put_pending(w, rows[2 * k], rows[2 * k + 1])) return 0;
    for (Py_ssize_t k = 0; k < PyList_GET_SIZE(stream); k++)
        if (!put_entry(w, PyList_GET_ITEM(stream, k))) return 0;
    return 1;
}

/* codec.encode_frame(process, incarnation, frame_seq, t_ns, flags, [*state.values(), *stream]) */
static PyObject *frame(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    PyObject *head[5], *state, *stream;
    if (!take_args("frame", args, nargs, "uiiiidl", &head[0], &head[1], &head[2], &head[3], &head[4], &state, &stream))
        return NULL;
    Wr w;
    wr_init(&w);
    PyObject *out;
    if (!put_frame(&w, head, state, NULL, 0, stream)) out = Py_NewRef(Py_None);
    else out = w.failed ? PyErr_NoMemory() : PyBytes_FromStringAndSize((const char *)w.buf, w.n);
    wr_free(&w);
    return out;
}

/* a new dict of the entries of `state` (or none) and of the n (name, row) pairs of `rows`: Bus._frame's */
static PyObject *state_dict(PyObject *state, PyObject *const *rows, Py_ssize_t n) {
    PyObject *d = state != NULL ? PyDict_Copy(state) : PyDict_New();
    for (Py_ssize_t k = 0; d != NULL && k < n; k++)
        if (PyDict_SetItem(d, rows[2 * k], rows[2 * k + 1]) < 0) Py_CLEAR(d);
    return d;
}

/* Bus._tokens */
static double writer_tokens(Writer *w, double now) {
    double t = w->budget + (now - w->budget_t) * w->headroom / w->period;
    return t < w->burst ? t : w->burst;
}

/* Bus.end_step. A frame of state and stream entries that the rate budget lets go now is sent here, as
 * Bus._send sends it, without its Python-level calls; the rest (a deferral, blobs, no publisher yet, another
 * thread sending) is Bus._end_step_python's */
static PyObject *writer_end_step(Writer *w, PyObject *unused) {
    (void)unused;
    int blobs = PyDict_GET_SIZE(w->blobs) > 0;
    if (!blobs && PyDict_GET_SIZE(w->pending) == 0 && w->n_queued == 0 && PyList_GET_SIZE(w->stream_list) == 0)
        Py_RETURN_NONE;
    double now = (double)mono_ns() * 1e-9; /* time.monotonic() */
    int took = blobs || w->pub == Py_None || writer_tokens(w, now) < 1.0 ? 0 : lock_take((Lock *)w->send_lock, 0);
    if (took <= 0) return took < 0 ? NULL : PyObject_CallNoArgs(w->python_end_step);
    if (lock_take((Lock *)w->lock, -1) < 0) {
        lock_give((Lock *)w->send_lock);
        return NULL;
    }
    PyObject *state = NULL, *stream = w->stream_list; /* stay ours when swapped out */
    Py_ssize_t n_state = PyDict_GET_SIZE(w->pending);
    int empty = n_state == 0 && w->n_queued == 0 && PyList_GET_SIZE(stream) == 0;
    PyObject *fresh = NULL, *fresh_list = NULL;
    if (!empty && PyDict_GET_SIZE(w->blobs) == 0) {
        fresh_list = PyList_New(0);
        /* as many entries as this frame's: one frame after another has the same outputs, and a dict grown from
         * empty resizes four times on the way to 50. An empty one stays: no one else iterates it */
        if (fresh_list != NULL && n_state > 0 && (fresh = _PyDict_NewPresized(n_state)) == NULL) Py_CLEAR(fresh_list);
    }
    if (fresh_list == NULL) { /* nothing left to send, a blob came meanwhile, or no memory */
        lock_give((Lock *)w->lock);
        lock_give((Lock *)w->send_lock);
        if (PyErr_Occurred()) return NULL;
        if (empty) Py_RETURN_NONE;
        return PyObject_CallNoArgs(w->python_end_step);
    }
    if (fresh != NULL) {
        state = w->pending;
        w->pending = fresh;
    }
    /* the queued entries are the send lock's holder's from here: the next writes queue their slots anew */
    for (Py_ssize_t k = 0; k < w->n_queued; k++) {
        Compiled *c = w->queued[k];
        w->sending[2 * k] = c->name;
        w->sending[2 * k + 1] = c->row;
        c->row = NULL;
    }
    w->n_sending = w->n_queued;
    w->n_queued = 0;
    w->stream_list = fresh_list;
    Py_SETREF(w->flush_at, Py_NewRef(Py_None));
    w->budget = writer_tokens(w, now) - 1.0;
    w->budget_t = now;
    lock_give((Lock *)w->lock);

    w->frame_seq++;
    PyObject *seq = PyLong_FromLongLong(w->frame_seq);
    PyObject *t = seq == NULL ? NULL : PyLong_FromLongLong(wall_ns());
    PyObject *zero = PyLong_FromLong(0); /* a small int: cached */
    PyObject *frame = NULL, *pub = Py_NewRef(w->pub), *ok = NULL;
    if (t != NULL) {
        PyObject *head[5] = {w->process, w->inc, seq, t, zero};
        Wr wr;
        wr_init(&wr);
        if (put_frame(&wr, head, state, w->sending, w->n_sending, stream)) {
            frame = wr.failed ? PyErr_NoMemory() : PyBytes_FromStringAndSize((const char *)wr.buf, wr.n);
        } else { /* a value msgpack-python packs */
            PyObject *all = state_dict(state, w->sending, w->n_sending);
            frame = all == NULL ? NULL : PyObject_CallFunctionObjArgs(w->python_frame, seq, t, all, stream, NULL);
            Py_XDECREF(all);
        }
        wr_free(&wr);
    }
    if (frame != NULL) ok = PyObject_CallMethodOneArg(pub, s_put, frame);
    if (ok != NULL) w->tx_frames++;
    drop_sending(w);
    lock_give((Lock *)w->send_lock);
    Py_XDECREF(ok);
    Py_XDECREF(frame);
    Py_DECREF(pub);
    Py_XDECREF(zero);
    Py_XDECREF(t);
    Py_XDECREF(seq);
    Py_XDECREF(state);
    Py_DECREF(stream);
    if (ok == NULL) return NULL;
    Py_RETURN_NONE;
}

/* tuple_of(cls): the callable t -> cls of t's items, for a tuple subclass without fields of its own (a
 * NamedTuple): what tuple.__new__(cls, t) makes, without its argument tuple and the plain tuple it copies from.
 * Bus.read and Bus.take make their Samples so */
typedef struct {
    PyObject_HEAD
    vectorcallfunc vectorcall;
    PyTypeObject *cls;
} TupleOf;

static PyObject *tuple_of_call(TupleOf *f, PyObject *const *args, size_t nargsf, PyObject *kwnames) {
    if (PyVectorcall_NARGS(nargsf) != 1 || (kwnames != NULL && PyTuple_GET_SIZE(kwnames)) || !PyTuple_Check(args[0])) {
        PyErr_Format(PyExc_TypeError, "tuple_of(%.50s) takes one tuple", f->cls->tp_name);
        return NULL;
    }
    PyObject *t = args[0];
    Py_ssize_t n = PyTuple_GET_SIZE(t);
    PyObject *out = f->cls->tp_alloc(f->cls, n);
    if (out == NULL) return NULL;
    for (Py_ssize_t i = 0; i < n; i++) PyTuple_SET_ITEM(out, i, Py_NewRef(PyTuple_GET_ITEM(t, i)));
    if (!PyObject_GC_IsTracked(out)) PyObject_GC_Track(out);
    return out;
}

static void tuple_of_dealloc(TupleOf *f) {
    Py_DECREF(f->cls);
    PyObject_Free(f);
}

static PyTypeObject TupleOfType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "dsim._wire.TupleOf",
    .tp_basicsize = sizeof(TupleOf),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_HAVE_VECTORCALL,
    .tp_doc = "t -> cls of t's items: tuple_of() makes one",
    .tp_vectorcall_offset = offsetof(TupleOf, vectorcall),
    .tp_call = PyVectorcall_Call,
    .tp_dealloc = (destructor)tuple_of_dealloc,
};

static PyObject *tuple_of(PyObject *self, PyObject *cls) {
    (void)self;
    if (!PyType_Check(cls) || !PyType_IsSubtype((PyTypeObject *)cls, &PyTuple_Type) || cls == (PyObject *)&PyTuple_Type
        || ((PyTypeObject *)cls)->tp_basicsize != PyTuple_Type.tp_basicsize
        || ((PyTypeObject *)cls)->tp_itemsize != PyTuple_Type.tp_itemsize) {
        PyErr_SetString(PyExc_TypeError, "tuple_of() takes a tuple subclass without fields of its own (a NamedTuple)");
        return NULL;
    }
    TupleOf *f = PyObject_New(TupleOf, &TupleOfType);
    if (f == NULL) return NULL;
    f->vectorcall = (vectorcallfunc)tuple_of_call;
    f->cls = (PyTypeObject *)Py_NewRef(cls);
    return (PyObject *)f;
}

static PyObject *init(PyObject *self, PyObject *ext) {
    (void)self;
    if (!PyType_Check(ext)) { PyErr_SetString(PyExc_TypeError, "init(msgpack.ExtType)"); return NULL; }
    Py_XSETREF(ext_type, Py_NewRef(ext));
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"apply", (PyCFunction)(void (*)(void))apply, METH_FASTCALL, "apply(payload, sender, incarnation, plans, table, queues, queue_all,"
     " live, names) -> changed, or None for the Python path"},
    {"encode", (PyCFunction)(void (*)(void))encode, METH_FASTCALL, "encode(plan, array) -> (table's array, msgpack.ExtType), or None for Python"},
    {"writer", (PyCFunction)(void (*)(void))writer, METH_FASTCALL, "writer(bus, plans, table, histories, lock, send_lock,"
     " condition, (period, headroom, burst)) -> Writer"},
    {"frame", (PyCFunction)(void (*)(void))frame, METH_FASTCALL, "frame(process, incarnation, frame_seq, t_ns, flags, state, stream) -> the frame's"
     " bytes, or None for msgpack-python"},
    {"init", init, METH_O, "init(msgpack.ExtType)"},
    {"tuple_of", tuple_of, METH_O, "tuple_of(cls) -> the callable t -> cls of t's items (cls: a NamedTuple)"},
    {"receiver", (PyCFunction)(void (*)(void))receiver, METH_FASTCALL, "receiver(bus, peer, writer, fallback) -> a peer's"
     " frame callback (zenoh sample -> None)"},
    {"keep_thread_state", keep_thread_state, METH_NOARGS, "keep_thread_state() -> whether this call kept this"
     " thread's Python state (True once per thread): zenoh's callbacks on it then stop making and freeing one each"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "dsim._wire", NULL, -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__wire(void) {
    import_array();
    if (PyType_Ready(&WriterType) < 0 || PyType_Ready(&LockType) < 0 || PyType_Ready(&TupleOfType) < 0
        || PyType_Ready(&ReceiverType) < 0)
        return NULL;
    const char *interned[] = {"append", "put", "payload", "to_bytes", "plans", "syncing", "incarnation", "names",
                              "_queue_all"};
    PyObject **to[] = {&s_append, &s_put, &s_payload, &s_to_bytes, &s_plans, &s_syncing, &s_incarnation, &s_names,
                       &s_queue_all};
    for (size_t i = 0; i < sizeof to / sizeof to[0]; i++)
        if ((*to[i] = PyUnicode_InternFromString(interned[i])) == NULL) return NULL;
    PyObject *m = PyModule_Create(&module);
    if (m != NULL && PyModule_AddObjectRef(m, "Lock", (PyObject *)&LockType) < 0) Py_CLEAR(m);
    return m;
}
