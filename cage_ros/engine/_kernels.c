/*
 * cage_ros.engine._kernels: the exact pose and translation tests of cage_ros.engine.clearance, compiled.
 *
 * The same mathematics as the numpy code in cage_ros/engine/clearance.py (which is the reference
 * and the fallback): for convex hand pieces P and convex object parts W at pose (x, R),
 *
 *   clearance(x, R) = min_{pairs} max_{axes n} max( min_w n.(Rw + x) - max_v n.v ,
 *                                                   min_v n.v - max_w n.(Rw + x) )
 *
 * over the candidate axes of each pair: the six coordinate directions, the piece's facet
 * normals, the rotated part's facet normals and the normalised cross products of their
 * edge directions (dropped when shorter than 1e-9).  Pairs are skipped, and a pair's axes
 * stop being visited, once the pair cannot lower the minimum found so far: that changes the
 * order of work, never the value.
 *
 * segment_hits is the Cyrus-Beck clip of PairTable.segment_hits: does the segment of
 * reference points [xa, xb] meet some pair's C-obstacle polytope {x : n.x <= h_n + grow}?
 *
 * Arrays are passed through the buffer protocol (C-contiguous float64 / int64); no numpy
 * headers are needed.  The GIL is released while computing.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#define CROSS_EPS 1e-9
#define PAR_EPS 1e-18

typedef struct {
    const double *v, *f, *e;      /* vertices, facet normals, edge directions (rows of 3) */
    const long long *vs, *fs, *es; /* starts of each polytope's rows (n + 1 entries) */
    Py_ssize_t n;                 /* number of polytopes */
} Polys;

static int get_buf(PyObject *obj, Py_buffer *view, const char *fmt, int writable) {
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, view, flags) < 0) return -1;
    if (strcmp(view->format, fmt) != 0 && !(fmt[0] == 'q' && strcmp(view->format, "l") == 0
                                           && view->itemsize == 8)) {
        PyErr_Format(PyExc_TypeError, "expected a contiguous array of format '%s', got '%s'",
                     fmt, view->format);
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

static inline double dot3(const double *a, const double *b) {
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

/* n = a x b normalised; 0 (n unusable) when |a x b| <= CROSS_EPS, as minkowski_halfspaces */
static inline int unit_cross(const double *a, const double *b, double *n) {
    n[0] = a[1] * b[2] - a[2] * b[1];
    n[1] = a[2] * b[0] - a[0] * b[2];
    n[2] = a[0] * b[1] - a[1] * b[0];
    double len = sqrt(dot3(n, n));
    if (!(len > CROSS_EPS)) return 0;
    n[0] /= len; n[1] /= len; n[2] /= len;
    return 1;
}

static inline void range_along(const double *pts, long long a, long long b, const double *n,
                               double *lo, double *hi) {
    double mn = INFINITY, mx = -INFINITY;
    for (long long i = a; i < b; i++) {
        double d = dot3(pts + 3 * i, n);
        if (d < mn) mn = d;
        if (d > mx) mx = d;
    }
    *lo = mn;
    *hi = mx;
}

/* gap between piece rows [pa, pb) of pv and part rows [wa, wb) of wv along n */
static inline double gap_along(const double *pv, long long pa, long long pb, const double *wv,
                               long long wa, long long wb, const double *n) {
    double plo, phi, wlo, whi;
    range_along(pv, pa, pb, n, &plo, &phi);
    range_along(wv, wa, wb, n, &wlo, &whi);
    double g1 = wlo - phi, g2 = plo - whi;
    return g1 > g2 ? g1 : g2;
}

/* R (row-major) of the unit quaternion q = (x, y, z, w) (normalised first) */
static void quat_matrix(const double *q, double *r) {
    double n = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
    double x = q[0] / n, y = q[1] / n, z = q[2] / n, w = q[3] / n;
    r[0] = 1 - 2 * (y * y + z * z); r[1] = 2 * (x * y - z * w); r[2] = 2 * (x * z + y * w);
    r[3] = 2 * (x * y + z * w); r[4] = 1 - 2 * (x * x + z * z); r[5] = 2 * (y * z - x * w);
    r[6] = 2 * (x * z - y * w); r[7] = 2 * (y * z + x * w); r[8] = 1 - 2 * (x * x + y * y);
}

static void quat_mul(const double *a, const double *b, double *o) {
    o[0] = a[3] * b[0] + a[0] * b[3] + a[1] * b[2] - a[2] * b[1];
    o[1] = a[3] * b[1] - a[0] * b[2] + a[1] * b[3] + a[2] * b[0];
    o[2] = a[3] * b[2] + a[0] * b[1] - a[1] * b[0] + a[2] * b[3];
    o[3] = a[3] * b[3] - a[0] * b[0] - a[1] * b[1] - a[2] * b[2];
}

/* slerp(qa, qb, t) on the shortest arc, as cage_ros.engine.escape.slerp */
static void slerp(const double *qa, const double *qb_in, double t, double *out) {
    double qb[4] = {qb_in[0], qb_in[1], qb_in[2], qb_in[3]};
    if (qa[0] * qb[0] + qa[1] * qb[1] + qa[2] * qb[2] + qa[3] * qb[3] < 0)
        for (int i = 0; i < 4; i++) qb[i] = -qb[i];
    double conj[4] = {-qa[0], -qa[1], -qa[2], qa[3]}, rel[4];
    quat_mul(conj, qb, rel);
    double s = sqrt(rel[0] * rel[0] + rel[1] * rel[1] + rel[2] * rel[2]);
    if (s < 1e-300) {
        for (int i = 0; i < 4; i++) out[i] = qa[i];
        return;
    }
    double half = atan2(s, rel[3]);
    double st = sin(t * half) / s;
    double step[4] = {rel[0] * st, rel[1] * st, rel[2] * st, cos(t * half)};
    quat_mul(qa, step, out);
    double n = sqrt(out[0] * out[0] + out[1] * out[1] + out[2] * out[2] + out[3] * out[3]);
    for (int i = 0; i < 4; i++) out[i] /= n;
}

static void rotate_rows(const double *src, Py_ssize_t rows, const double *r, const double *x,
                        double *dst) {
    for (Py_ssize_t i = 0; i < rows; i++) {
        const double *s = src + 3 * i;
        double *d = dst + 3 * i;
        for (int a = 0; a < 3; a++)
            d[a] = r[3 * a] * s[0] + r[3 * a + 1] * s[1] + r[3 * a + 2] * s[2] + (x ? x[a] : 0.0);
    }
}

/* the clearance bound of one pose; wv/wf/we: the parts' rows already posed (world) */
static double pose_clearance(const Polys *P, const Polys *W, const double *wv, const double *wf,
                             const double *we, const double *pbox, const double *wbox) {
    double cur = INFINITY;
    double n[3];
    for (Py_ssize_t i = 0; i < P->n; i++) {
        const double *pb = pbox + 6 * i;
        long long pa0 = P->vs[i], pa1 = P->vs[i + 1];
        for (Py_ssize_t j = 0; j < W->n; j++) {
            const double *wb = wbox + 6 * j;
            long long wa0 = W->vs[j], wa1 = W->vs[j + 1];
            double best = -INFINITY;
            for (int a = 0; a < 3; a++) {  /* the coordinate directions */
                double g1 = wb[a] - pb[3 + a], g2 = pb[a] - wb[3 + a];
                double g = g1 > g2 ? g1 : g2;
                if (g > best) best = g;
            }
            if (best >= cur) continue;
            for (long long k = P->fs[i]; k < P->fs[i + 1] && best < cur; k++) {
                double g = gap_along(P->v, pa0, pa1, wv, wa0, wa1, P->f + 3 * k);
                if (g > best) best = g;
            }
            for (long long k = W->fs[j]; k < W->fs[j + 1] && best < cur; k++) {
                double g = gap_along(P->v, pa0, pa1, wv, wa0, wa1, wf + 3 * k);
                if (g > best) best = g;
            }
            for (long long a = P->es[i]; a < P->es[i + 1] && best < cur; a++) {
                const double *ea = P->e + 3 * a;
                for (long long b = W->es[j]; b < W->es[j + 1] && best < cur; b++) {
                    if (!unit_cross(ea, we + 3 * b, n)) continue;
                    double g = gap_along(P->v, pa0, pa1, wv, wa0, wa1, n);
                    if (g > best) best = g;
                }
            }
            if (best < cur) cur = best;
        }
    }
    return cur;
}

static void boxes(const double *v, const long long *vs, Py_ssize_t n, double *out) {
    for (Py_ssize_t i = 0; i < n; i++) {
        double *b = out + 6 * i;
        for (int a = 0; a < 3; a++) { b[a] = INFINITY; b[3 + a] = -INFINITY; }
        for (long long k = vs[i]; k < vs[i + 1]; k++)
            for (int a = 0; a < 3; a++) {
                double c = v[3 * k + a];
                if (c < b[a]) b[a] = c;
                if (c > b[3 + a]) b[3 + a] = c;
            }
    }
}

/* Parse the 12 polytope buffers; views[] receives them for release. */
static int parse_polys(PyObject *const *objs, Py_buffer *views, Polys *P, Polys *W) {
    const char *fmts[12] = {"d", "q", "d", "q", "d", "q", "d", "q", "d", "q", "d", "q"};
    for (int i = 0; i < 12; i++) {
        if (get_buf(objs[i], &views[i], fmts[i], 0) < 0) {
            for (int k = 0; k < i; k++) PyBuffer_Release(&views[k]);
            return -1;
        }
    }
    Polys *sets[2] = {P, W};
    for (int s = 0; s < 2; s++) {
        Py_buffer *b = views + 6 * s;
        sets[s]->v = (const double *)b[0].buf;
        sets[s]->vs = (const long long *)b[1].buf;
        sets[s]->f = (const double *)b[2].buf;
        sets[s]->fs = (const long long *)b[3].buf;
        sets[s]->e = (const double *)b[4].buf;
        sets[s]->es = (const long long *)b[5].buf;
        sets[s]->n = b[1].len / 8 - 1;
        if (sets[s]->n < 0 || b[3].len != b[1].len || b[5].len != b[1].len) {
            PyErr_SetString(PyExc_ValueError, "inconsistent polytope start arrays");
            for (int k = 0; k < 12; k++) PyBuffer_Release(&views[k]);
            return -1;
        }
    }
    return 0;
}

/* clearances(12 polytope arrays, xs (K,3), rs (K,9), out (K,)) */
static PyObject *py_clearances(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 15) {
        PyErr_SetString(PyExc_TypeError, "clearances takes 15 arguments");
        return NULL;
    }
    Py_buffer views[12], xb, rb, ob;
    Polys P, W;
    if (parse_polys(args, views, &P, &W) < 0) return NULL;
    if (get_buf(args[12], &xb, "d", 0) < 0) goto fail0;
    if (get_buf(args[13], &rb, "d", 0) < 0) goto fail1;
    if (get_buf(args[14], &ob, "d", 1) < 0) goto fail2;
    Py_ssize_t K = ob.len / 8;
    int quats = rb.len == 32 * K && K > 0;
    if (xb.len != 24 * K || (rb.len != 72 * K && !quats)) {
        PyErr_SetString(PyExc_ValueError, "positions, rotations and out disagree in length");
        goto fail3;
    }
    Py_ssize_t nwv = views[6].len / 24, nwf = views[8].len / 24, nwe = views[10].len / 24;
    double *tmp = malloc(sizeof(double) * (3 * (nwv + nwf + nwe) + 6 * (P.n + W.n) + 1));
    if (!tmp) { PyErr_NoMemory(); goto fail3; }
    double *wv = tmp, *wf = wv + 3 * nwv, *we = wf + 3 * nwf, *pbox = we + 3 * nwe,
           *wbox = pbox + 6 * P.n;
    const double *xs = xb.buf, *rs = rb.buf;
    double *out = ob.buf;
    Py_BEGIN_ALLOW_THREADS
    boxes(P.v, P.vs, P.n, pbox);
    double rq[9];
    for (Py_ssize_t k = 0; k < K; k++) {
        const double *r = rs + 9 * k, *x = xs + 3 * k;
        if (quats) {
            quat_matrix(rs + 4 * k, rq);
            r = rq;
        }
        rotate_rows(W.v, nwv, r, x, wv);
        rotate_rows(W.f, nwf, r, NULL, wf);
        rotate_rows(W.e, nwe, r, NULL, we);
        boxes(wv, W.vs, W.n, wbox);
        out[k] = pose_clearance(&P, &W, wv, wf, we, pbox, wbox);
    }
    Py_END_ALLOW_THREADS
    free(tmp);
    PyBuffer_Release(&ob); PyBuffer_Release(&rb); PyBuffer_Release(&xb);
    for (int k = 0; k < 12; k++) PyBuffer_Release(&views[k]);
    Py_RETURN_NONE;
fail3:
    PyBuffer_Release(&ob);
fail2:
    PyBuffer_Release(&rb);
fail1:
    PyBuffer_Release(&xb);
fail0:
    for (int k = 0; k < 12; k++) PyBuffer_Release(&views[k]);
    return NULL;
}

/* Cyrus-Beck of [xa, xb] against one row n.x <= h (+grow); returns 0 when the segment
 * lies outside the row, else narrows [t0, t1]. */
static inline int clip_row(const double *n, double h, const double *xa, const double *d,
                           double *t0, double *t1) {
    double num = h - dot3(n, xa), den = dot3(n, d);
    if (den > PAR_EPS) {
        double t = num / den;
        if (t < *t1) *t1 = t;
    } else if (den < -PAR_EPS) {
        double t = num / den;
        if (t > *t0) *t0 = t;
    } else if (num < 0) {
        return 0;
    }
    return 1;
}

/* both rows of axis n: n.x <= phi - wlo + grow and -n.x <= whi - plo + grow (wv unposed) */
static inline int clip_axis(const double *pv, long long pa, long long pb, const double *wv,
                            long long wa, long long wb, const double *n, double grow,
                            const double *xa, const double *d, double *t0, double *t1) {
    double plo, phi, wlo, whi, m[3] = {-n[0], -n[1], -n[2]};
    range_along(pv, pa, pb, n, &plo, &phi);
    range_along(wv, wa, wb, n, &wlo, &whi);
    if (!clip_row(n, phi - wlo + grow, xa, d, t0, t1)) return 0;
    if (!clip_row(m, whi - plo + grow, xa, d, t0, t1)) return 0;
    return 1;
}

/* segment_hits(12 polytope arrays, xa (3,), xb (3,), r (9,), grow) -> bool */
static PyObject *py_segment_hits(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 16) {
        PyErr_SetString(PyExc_TypeError, "segment_hits takes 16 arguments");
        return NULL;
    }
    double grow = PyFloat_AsDouble(args[15]);
    if (grow == -1.0 && PyErr_Occurred()) return NULL;
    Py_buffer views[12], ab, bb, rb;
    Polys P, W;
    if (parse_polys(args, views, &P, &W) < 0) return NULL;
    int hit = 0, ok = 0;
    if (get_buf(args[12], &ab, "d", 0) < 0) goto fail0;
    if (get_buf(args[13], &bb, "d", 0) < 0) goto fail1;
    if (get_buf(args[14], &rb, "d", 0) < 0) goto fail2;
    if (ab.len != 24 || bb.len != 24 || (rb.len != 72 && rb.len != 32)) {
        PyErr_SetString(PyExc_ValueError, "xa, xb must be 3 numbers and r 9 (or a quaternion)");
        goto fail3;
    }
    Py_ssize_t nwv = views[6].len / 24, nwf = views[8].len / 24, nwe = views[10].len / 24;
    double *tmp = malloc(sizeof(double) * (3 * (nwv + nwf + nwe) + 1));
    if (!tmp) { PyErr_NoMemory(); goto fail3; }
    double *wv = tmp, *wf = wv + 3 * nwv, *we = wf + 3 * nwf;
    const double *xa = ab.buf, *xbp = bb.buf, *r = rb.buf;
    double rq[9];
    if (rb.len == 32) {
        quat_matrix(r, rq);
        r = rq;
    }
    double d[3] = {xbp[0] - xa[0], xbp[1] - xa[1], xbp[2] - xa[2]};
    Py_BEGIN_ALLOW_THREADS
    rotate_rows(W.v, nwv, r, NULL, wv);
    rotate_rows(W.f, nwf, r, NULL, wf);
    rotate_rows(W.e, nwe, r, NULL, we);
    double n[3];
    static const double ax[3][3] = {{1, 0, 0}, {0, 1, 0}, {0, 0, 1}};
    for (Py_ssize_t i = 0; i < P.n && !hit; i++) {
        long long pa0 = P.vs[i], pa1 = P.vs[i + 1];
        for (Py_ssize_t j = 0; j < W.n && !hit; j++) {
            long long wa0 = W.vs[j], wa1 = W.vs[j + 1];
            double t0 = 0.0, t1 = 1.0;
            int in = 1;
            for (int a = 0; a < 3 && in; a++)
                in = clip_axis(P.v, pa0, pa1, wv, wa0, wa1, ax[a], grow, xa, d, &t0, &t1)
                     && t0 <= t1 + 1e-12;
            for (long long k = P.fs[i]; k < P.fs[i + 1] && in; k++)
                in = clip_axis(P.v, pa0, pa1, wv, wa0, wa1, P.f + 3 * k, grow, xa, d, &t0, &t1)
                     && t0 <= t1 + 1e-12;
            for (long long k = W.fs[j]; k < W.fs[j + 1] && in; k++)
                in = clip_axis(P.v, pa0, pa1, wv, wa0, wa1, wf + 3 * k, grow, xa, d, &t0, &t1)
                     && t0 <= t1 + 1e-12;
            for (long long a = P.es[i]; a < P.es[i + 1] && in; a++) {
                const double *ea = P.e + 3 * a;
                for (long long b = W.es[j]; b < W.es[j + 1] && in; b++) {
                    if (!unit_cross(ea, we + 3 * b, n)) continue;
                    in = clip_axis(P.v, pa0, pa1, wv, wa0, wa1, n, grow, xa, d, &t0, &t1)
                         && t0 <= t1 + 1e-12;
                }
            }
            if (in) hit = 1;
        }
    }
    Py_END_ALLOW_THREADS
    free(tmp);
    ok = 1;
fail3:
    PyBuffer_Release(&rb);
fail2:
    PyBuffer_Release(&bb);
fail1:
    PyBuffer_Release(&ab);
fail0:
    for (int k = 0; k < 12; k++) PyBuffer_Release(&views[k]);
    if (!ok) return NULL;
    return PyBool_FromLong(hit);
}

/* slerps(qa (4,), qb (4,), ts (K,), out (K, 4)) */
static PyObject *py_slerps(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "slerps takes 4 arguments");
        return NULL;
    }
    Py_buffer a, b, t, o;
    if (get_buf(args[0], &a, "d", 0) < 0) return NULL;
    if (get_buf(args[1], &b, "d", 0) < 0) { PyBuffer_Release(&a); return NULL; }
    if (get_buf(args[2], &t, "d", 0) < 0) { PyBuffer_Release(&a); PyBuffer_Release(&b); return NULL; }
    if (get_buf(args[3], &o, "d", 1) < 0) {
        PyBuffer_Release(&a); PyBuffer_Release(&b); PyBuffer_Release(&t);
        return NULL;
    }
    PyObject *ret = Py_None;
    if (a.len != 32 || b.len != 32 || o.len != 4 * t.len) {
        PyErr_SetString(PyExc_ValueError, "slerps: qa, qb are 4 numbers, out is (len(ts), 4)");
        ret = NULL;
    } else {
        const double *ts = t.buf;
        double *out = o.buf;
        for (Py_ssize_t k = 0; k < t.len / 8; k++) slerp(a.buf, b.buf, ts[k], out + 4 * k);
    }
    PyBuffer_Release(&a); PyBuffer_Release(&b); PyBuffer_Release(&t); PyBuffer_Release(&o);
    if (ret) Py_INCREF(ret);
    return ret;
}

/* ------------------------------------------------------------------------------------
 * Point-to-hand distances (sphere objects; cage_ros.engine.geometry.PieceSet is the layout and
 * the numpy reference is geometry.point_piece_distance).  A piece is a point (kind 0), a
 * segment (1), a flat polygon (2: its triangles) or a solid (3: its boundary triangles and
 * its facet half-spaces n.x <= h, inside which the distance is 0).
 * ------------------------------------------------------------------------------------ */

typedef struct {
    const long long *kind, *vs, *ts, *hs;
    const double *v, *t, *hn, *hh, *box; /* box: (n, 6) lo, hi */
    Py_ssize_t n;
} Pieces;

static inline double seg_dist(const double *p, const double *a, const double *b) {
    double ab[3] = {b[0] - a[0], b[1] - a[1], b[2] - a[2]};
    double ap[3] = {p[0] - a[0], p[1] - a[1], p[2] - a[2]};
    double den = dot3(ab, ab), t = 0.0;
    if (den > 0) {
        t = dot3(ap, ab) / den;
        t = t < 0.0 ? 0.0 : (t > 1.0 ? 1.0 : t);
    }
    double d[3] = {ap[0] - t * ab[0], ap[1] - t * ab[1], ap[2] - t * ab[2]};
    return sqrt(dot3(d, d));
}

static inline double tparam(double dn, double dd) {
    double t = fabs(dd) > 1e-300 ? dn / dd : 0.0;
    return t < 0.0 ? 0.0 : (t > 1.0 ? 1.0 : t);
}

/* Ericson, Real-Time Collision Detection 5.1.5, as geometry.point_triangle_distance */
static double tri_dist(const double *p, const double *t) {
    const double *a = t, *b = t + 3, *c = t + 6;
    double ab[3], ac[3], ap[3], bp[3], cp[3], q[3];
    for (int i = 0; i < 3; i++) {
        ab[i] = b[i] - a[i]; ac[i] = c[i] - a[i];
        ap[i] = p[i] - a[i]; bp[i] = p[i] - b[i]; cp[i] = p[i] - c[i];
    }
    double d1 = dot3(ab, ap), d2 = dot3(ac, ap), d3 = dot3(ab, bp), d4 = dot3(ac, bp);
    double d5 = dot3(ab, cp), d6 = dot3(ac, cp);
    double va = d3 * d6 - d5 * d4, vb = d5 * d2 - d1 * d6, vc = d1 * d4 - d3 * d2;
    double den = va + vb + vc;
    if (!(fabs(den) > 1e-300)) { /* zero area: its three edges */
        double e0 = seg_dist(p, a, b), e1 = seg_dist(p, b, c), e2 = seg_dist(p, c, a);
        return fmin(fmin(e0, e1), e2);
    }
    if (d1 <= 0 && d2 <= 0) {
        for (int i = 0; i < 3; i++) q[i] = a[i];
    } else if (d3 >= 0 && d4 <= d3) {
        for (int i = 0; i < 3; i++) q[i] = b[i];
    } else if (vc <= 0 && d1 >= 0 && d3 <= 0) {
        double s = tparam(d1, d1 - d3);
        for (int i = 0; i < 3; i++) q[i] = a[i] + ab[i] * s;
    } else if (d6 >= 0 && d5 <= d6) {
        for (int i = 0; i < 3; i++) q[i] = c[i];
    } else if (vb <= 0 && d2 >= 0 && d6 <= 0) {
        double s = tparam(d2, d2 - d6);
        for (int i = 0; i < 3; i++) q[i] = a[i] + ac[i] * s;
    } else if (va <= 0 && (d4 - d3) >= 0 && (d5 - d6) >= 0) {
        double s = tparam(d4 - d3, (d4 - d3) + (d5 - d6));
        for (int i = 0; i < 3; i++) q[i] = b[i] + (c[i] - b[i]) * s;
    } else {
        double v = vb / den, w = vc / den;
        for (int i = 0; i < 3; i++) q[i] = a[i] + ab[i] * v + ac[i] * w;
    }
    double d[3] = {p[0] - q[0], p[1] - q[1], p[2] - q[2]};
    return sqrt(dot3(d, d));
}

/* distance from p to piece k; stops early (returning a value <= stop) once below stop */
static double piece_dist(const Pieces *S, Py_ssize_t k, const double *p, double stop) {
    const double *v = S->v + 3 * S->vs[k];
    switch (S->kind[k]) {
    case 0: {
        double d[3] = {p[0] - v[0], p[1] - v[1], p[2] - v[2]};
        return sqrt(dot3(d, d));
    }
    case 1:
        return seg_dist(p, v, v + 3);
    default:
        break;
    }
    if (S->kind[k] == 3) {
        int inside = 1;
        for (long long j = S->hs[k]; j < S->hs[k + 1] && inside; j++)
            inside = dot3(p, S->hn + 3 * j) <= S->hh[j] + 1e-15;
        if (inside) return 0.0;
    }
    double best = INFINITY;
    for (long long j = S->ts[k]; j < S->ts[k + 1]; j++) {
        double d = tri_dist(p, S->t + 9 * j);
        if (d < best) {
            best = d;
            if (best <= stop) break;
        }
    }
    return best;
}

static inline double box_dist(const double *box, const double *p) {
    double s = 0.0;
    for (int i = 0; i < 3; i++) {
        double g = fmax(fmax(box[i] - p[i], p[i] - box[3 + i]), 0.0);
        s += g * g;
    }
    return sqrt(s);
}

static int parse_pieces(PyObject *const *objs, Py_buffer *views, Pieces *S) {
    const char *fmts[9] = {"q", "d", "q", "d", "q", "d", "d", "q", "d"};
    for (int i = 0; i < 9; i++) {
        if (get_buf(objs[i], &views[i], fmts[i], 0) < 0) {
            for (int k = 0; k < i; k++) PyBuffer_Release(&views[k]);
            return -1;
        }
    }
    S->kind = views[0].buf; S->v = views[1].buf; S->vs = views[2].buf; S->t = views[3].buf;
    S->ts = views[4].buf; S->hn = views[5].buf; S->hh = views[6].buf; S->hs = views[7].buf;
    S->box = views[8].buf;
    S->n = views[0].len / 8;
    if (views[2].len != 8 * (S->n + 1) || views[4].len != 8 * (S->n + 1)
        || views[7].len != 8 * (S->n + 1) || views[8].len != 48 * S->n) {
        PyErr_SetString(PyExc_ValueError, "inconsistent piece arrays");
        for (int k = 0; k < 9; k++) PyBuffer_Release(&views[k]);
        return -1;
    }
    return 0;
}

/* point_distances(9 piece arrays, points (N,3), out (N,)): min over pieces, exact */
static PyObject *py_point_distances(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 11) {
        PyErr_SetString(PyExc_TypeError, "point_distances takes 11 arguments");
        return NULL;
    }
    Py_buffer views[9], pb, ob;
    Pieces S;
    if (parse_pieces(args, views, &S) < 0) return NULL;
    if (get_buf(args[9], &pb, "d", 0) < 0) goto fail0;
    if (get_buf(args[10], &ob, "d", 1) < 0) goto fail1;
    Py_ssize_t N = ob.len / 8;
    if (pb.len != 24 * N) {
        PyErr_SetString(PyExc_ValueError, "points and out disagree in length");
        goto fail2;
    }
    const double *pts = pb.buf;
    double *out = ob.buf;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < N; i++) {
        const double *p = pts + 3 * i;
        double best = INFINITY;
        for (Py_ssize_t k = 0; k < S.n; k++) {
            if (box_dist(S.box + 6 * k, p) > best) continue; /* cannot lower the minimum */
            double d = piece_dist(&S, k, p, -INFINITY);
            if (d < best) best = d;
        }
        out[i] = best;
    }
    Py_END_ALLOW_THREADS
    PyBuffer_Release(&ob); PyBuffer_Release(&pb);
    for (int k = 0; k < 9; k++) PyBuffer_Release(&views[k]);
    Py_RETURN_NONE;
fail2:
    PyBuffer_Release(&ob);
fail1:
    PyBuffer_Release(&pb);
fail0:
    for (int k = 0; k < 9; k++) PyBuffer_Release(&views[k]);
    return NULL;
}

static inline Py_ssize_t clamp_index(double v, Py_ssize_t n) {
    if (!(v > 0)) return 0; /* also NaN */
    if (v > (double)n) return n;
    return (Py_ssize_t)v;
}

/* raster(9 piece arrays, origin (3,), h, shape (3,) int64, reach, thr, mode, out):
 * mode 0: out (double) = min(out, d) at voxel centres within each piece's box +- reach;
 * mode 1: out (uint8) |= d <= thr at those centres (cobstacle.rasterize of a sphere);
 * mode 2: out (uint8) |= all eight corners of the voxel within thr of one piece
 *         (certify.ball_blocked; the region of each piece as there). */
static PyObject *py_raster(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 16) {
        PyErr_SetString(PyExc_TypeError, "raster takes 16 arguments");
        return NULL;
    }
    Py_buffer views[9], gb, sb, ob;
    Pieces S;
    if (parse_pieces(args, views, &S) < 0) return NULL;
    double h = PyFloat_AsDouble(args[10]), reach = PyFloat_AsDouble(args[12]),
           thr = PyFloat_AsDouble(args[13]);
    long mode = PyLong_AsLong(args[14]);
    if (PyErr_Occurred()) goto fail0;
    if (get_buf(args[9], &gb, "d", 0) < 0) goto fail0;
    if (get_buf(args[11], &sb, "q", 0) < 0) goto fail1;
    if (get_buf(args[15], &ob, mode == 0 ? "d" : "B", 1) < 0) goto fail2;
    const double *o = gb.buf;
    const long long *shp = sb.buf;
    Py_ssize_t nx = shp[0], ny = shp[1], nz = shp[2];
    if (gb.len != 24 || sb.len != 24 || mode < 0 || mode > 2
        || ob.len != (Py_ssize_t)(mode == 0 ? 8 : 1) * nx * ny * nz) {
        PyErr_SetString(PyExc_ValueError, "raster: bad grid, mode or output size");
        goto fail3;
    }
    int failed = 0;
    Py_BEGIN_ALLOW_THREADS
    double *field = mode == 0 ? (double *)ob.buf : NULL;
    unsigned char *blk = mode == 0 ? NULL : (unsigned char *)ob.buf;
    Py_ssize_t n[3] = {nx, ny, nz};
    for (Py_ssize_t k = 0; k < S.n && !failed; k++) {
        const double *box = S.box + 6 * k;
        Py_ssize_t a[3], b[3];
        int empty = 0;
        for (int i = 0; i < 3; i++) {
            /* as VoxelGrid.index_range; mode 2: only voxels whose centre is within
             * thr - h/2 of the box can lie in the piece dilated by thr (the ball of radius
             * h/2 about the centre is inside the voxel, hence inside the convex dilation) */
            double rr = mode == 2 ? thr - 0.5 * h + 1e-9 : reach;
            a[i] = clamp_index(ceil((box[i] - rr - o[i]) / h - 0.5), n[i]);
            b[i] = clamp_index(floor((box[3 + i] + rr - o[i]) / h - 0.5) + 1, n[i]);
            if (b[i] <= a[i]) empty = 1;
        }
        if (empty) continue;
        if (mode < 2) {
            double p[3];
            for (Py_ssize_t i = a[0]; i < b[0]; i++) {
                p[0] = o[0] + (i + 0.5) * h;
                for (Py_ssize_t j = a[1]; j < b[1]; j++) {
                    p[1] = o[1] + (j + 0.5) * h;
                    Py_ssize_t row = (i * ny + j) * nz;
                    for (Py_ssize_t l = a[2]; l < b[2]; l++) {
                        p[2] = o[2] + (l + 0.5) * h;
                        if (mode == 1) {
                            if (blk[row + l]) continue;
                            if (piece_dist(&S, k, p, thr) <= thr) blk[row + l] = 1;
                        } else {
                            double d = piece_dist(&S, k, p, -INFINITY);
                            if (d < field[row + l]) field[row + l] = d;
                        }
                    }
                }
            }
            continue;
        }
        /* mode 2: the corners (lattice a..b inclusive) of this piece, evaluated lazily
         * (0 unknown, 1 within, 2 not): voxels already blocked are skipped */
        Py_ssize_t cx = b[0] - a[0] + 1, cy = b[1] - a[1] + 1, cz = b[2] - a[2] + 1;
        unsigned char *in = calloc((size_t)(cx * cy * cz), 1);
        if (!in) { failed = 1; break; }
        for (Py_ssize_t i = 0; i < cx - 1; i++)
            for (Py_ssize_t j = 0; j < cy - 1; j++)
                for (Py_ssize_t l = 0; l < cz - 1; l++) {
                    unsigned char *cell = blk + ((a[0] + i) * ny + a[1] + j) * nz + a[2] + l;
                    if (*cell) continue;
                    int full = 1;
                    for (int c = 0; c < 8 && full; c++) {
                        Py_ssize_t ci = i + (c & 1), cj = j + ((c >> 1) & 1), cl = l + ((c >> 2) & 1);
                        unsigned char *st = in + (ci * cy + cj) * cz + cl;
                        if (!*st) {
                            double p[3] = {o[0] + (double)(a[0] + ci) * h, o[1] + (double)(a[1] + cj) * h,
                                           o[2] + (double)(a[2] + cl) * h};
                            *st = piece_dist(&S, k, p, thr) <= thr ? 1 : 2;
                        }
                        full = *st == 1;
                    }
                    if (full) *cell = 1;
                }
        free(in);
    }
    Py_END_ALLOW_THREADS
    if (failed) { PyErr_NoMemory(); goto fail3; }
    PyBuffer_Release(&ob); PyBuffer_Release(&sb); PyBuffer_Release(&gb);
    for (int k = 0; k < 9; k++) PyBuffer_Release(&views[k]);
    Py_RETURN_NONE;
fail3:
    PyBuffer_Release(&ob);
fail2:
    PyBuffer_Release(&sb);
fail1:
    PyBuffer_Release(&gb);
fail0:
    for (int k = 0; k < 9; k++) PyBuffer_Release(&views[k]);
    return NULL;
}

/* polytope_intervals(normals (N,3), offsets (N,), rs (K,), re (K,), box (K,4), origin (3,),
 *                    h, shape (3,) int64, grow, counts int32 (nx, ny, nz + 1)):
 * cobstacle._add_polytope_intervals for K (piece, part) pairs at once: pair k's C-obstacle
 * {x : n.x <= h + grow, rows rs[k]..re[k]} meets the column of voxel centres (x_i, y_j) in
 * a z-interval, added to the difference array counts (+1 at its first voxel, -1 after its
 * last).  box[k] = (xlo, xhi, ylo, yhi): the columns visited (as VoxelGrid.index_range). */
static PyObject *py_polytope_intervals(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 10) {
        PyErr_SetString(PyExc_TypeError, "polytope_intervals takes 10 arguments");
        return NULL;
    }
    Py_buffer b[10];
    const char *fmts[10] = {"d", "d", "q", "q", "d", "d", NULL, "q", NULL, "i"};
    int got = 0;
    for (int i = 0; i < 10; i++) {
        if (!fmts[i]) continue;
        if (get_buf(args[i], &b[i], fmts[i], i == 9) < 0) goto fail;
        got |= 1 << i;
    }
    double h = PyFloat_AsDouble(args[6]), grow = PyFloat_AsDouble(args[8]);
    if (PyErr_Occurred()) goto fail;
    const double *nrm = b[0].buf, *off = b[1].buf, *box = b[4].buf, *o = b[5].buf;
    const long long *rs = b[2].buf, *re = b[3].buf, *shp = b[7].buf;
    int *counts = b[9].buf;
    Py_ssize_t N = b[1].len / 8, K = b[2].len / 8;
    if (b[0].len != 24 * N || b[3].len != 8 * K || b[4].len != 32 * K || b[5].len != 24
        || b[7].len != 24 || b[9].len != 4 * shp[0] * shp[1] * (shp[2] + 1)) {
        PyErr_SetString(PyExc_ValueError, "polytope_intervals: inconsistent arrays");
        goto fail;
    }
    for (Py_ssize_t k = 0; k < K; k++)
        if (rs[k] < 0 || re[k] < rs[k] || re[k] > N) {
            PyErr_SetString(PyExc_ValueError, "polytope_intervals: bad row range");
            goto fail;
        }
    Py_BEGIN_ALLOW_THREADS
    Py_ssize_t nx = shp[0], ny = shp[1], nz = shp[2];
    for (Py_ssize_t k = 0; k < K; k++) {
        const double *bx = box + 4 * k;
        Py_ssize_t ia = clamp_index(ceil((bx[0] - o[0]) / h - 0.5), nx);
        Py_ssize_t ib = clamp_index(floor((bx[1] - o[0]) / h - 0.5) + 1, nx);
        Py_ssize_t ja = clamp_index(ceil((bx[2] - o[1]) / h - 0.5), ny);
        Py_ssize_t jb = clamp_index(floor((bx[3] - o[1]) / h - 0.5) + 1, ny);
        for (Py_ssize_t i = ia; i < ib; i++) {
            double x = o[0] + (i + 0.5) * h;
            for (Py_ssize_t j = ja; j < jb; j++) {
                double y = o[1] + (j + 0.5) * h;
                double zlo = -INFINITY, zhi = INFINITY;
                int feasible = 1, nan = 0;
                for (long long m = rs[k]; m < re[k]; m++) {
                    const double *n = nrm + 3 * m;
                    double rhs = ((off[m] + grow) - x * n[0]) - y * n[1];
                    if (n[2] > 1e-12) {
                        double z = rhs / n[2];
                        if (isnan(z)) nan = 1; else if (z < zhi) zhi = z;
                    } else if (n[2] < -1e-12) {
                        double z = rhs / n[2];
                        if (isnan(z)) nan = 1; else if (z > zlo) zlo = z;
                    } else if (!(rhs >= 0)) {
                        feasible = 0;
                        break;
                    }
                }
                if (!feasible || nan) continue;
                /* as numpy: ceil / floor, nan_to_num (inf -> ends), clip */
                double a = ceil((zlo - o[2]) / h - 0.5), c = floor((zhi - o[2]) / h - 0.5);
                long long klo, khi;
                if (isnan(a)) klo = nz; else if (a <= 0) klo = 0; else if (a >= (double)nz) klo = nz;
                else klo = (long long)a;
                if (isnan(c)) khi = -1; else if (c <= -1) khi = -1; else if (c >= (double)(nz - 1)) khi = nz - 1;
                else khi = (long long)c;
                if (klo > khi) continue;
                int *col = counts + (i * ny + j) * (nz + 1);
                col[klo] += 1;
                col[khi + 1] -= 1;
            }
        }
    }
    Py_END_ALLOW_THREADS
    for (int i = 0; i < 10; i++) if (got & (1 << i)) PyBuffer_Release(&b[i]);
    Py_RETURN_NONE;
fail:
    for (int i = 0; i < 10; i++) if (got & (1 << i)) PyBuffer_Release(&b[i]);
    return NULL;
}

/* ---------------------------------------------------------------------------------------
 * The window-layer proof of cage_ros.engine.layer_proof (a box object; the hand as segments).
 *
 * A cell is a set of poses: reference point within `delta` of the centre c, rotation within
 * angle r of R (object -> world, row-major), beta = 2 sin(r/2).  A hand point p then has
 * object-frame position a' with |a' - a| <= delta + beta |a|, a = R^T (p - c).  cell_blocked
 * is 1 when a test proves that every pose of the cell puts a hand point inside the box
 * |a'_k| < e_k (deep segment end, a robust piercing, or the wedge between two chord
 * points); layer_proof.blocked_cells is the same arithmetic in numpy (the reference).
 * Segments farther than |e| + delta from c are skipped: none of their points can enter
 * the box, and they have no chord (that changes the work, not the result).
 */
#define LAYER_EPS 1e-9
#define LAYER_FRACS 5

typedef struct {
    const double *P, *U, *L; /* segment starts, unit directions (rows of 3), lengths */
    Py_ssize_t m;
    double e[3];
    double reach; /* |e| */
} Segs;

static inline double norm3(const double *a) { return sqrt(dot3(a, a)); }

static inline double seg_point_dist(const double *p, const double *u, double len, const double *c) {
    double d[3] = {c[0] - p[0], c[1] - p[1], c[2] - p[2]};
    double s = dot3(d, u);
    if (s < 0) s = 0;
    if (s > len) s = len;
    double q[3] = {d[0] - s * u[0], d[1] - s * u[1], d[2] - s * u[2]};
    return norm3(q);
}

/* the robust piercing tests of one chord point (layer_proof.blocked_cells, "pierce") */
static int pierce(const double *pp, const double *up, double len, double s0, double beta,
                  double delta, const double *e) {
    double x0[3] = {pp[0] + s0 * up[0], pp[1] + s0 * up[1], pp[2] + s0 * up[2]};
    double A = delta + beta * norm3(x0);
    double S = A / (1 - beta); /* the plane across the segment */
    if (s0 - S >= 0 && s0 + S <= len) {
        int good = 1;
        for (int k = 0; k < 3 && good; k++) {
            double t = 1 - up[k] * up[k];
            good = fabs(x0[k]) + S * sqrt(t > 0 ? t : 0) <= e[k] - LAYER_EPS;
        }
        if (good) return 1;
    }
    for (int k = 0; k < 3; k++) { /* the planes parallel to the box's faces */
        double sphi = fabs(up[k]);
        if (!(sphi > beta)) continue;
        double t = 1 - sphi * sphi, cphi = sqrt(t > 0 ? t : 0);
        double Sk = A / (sphi - beta), r = A * (cphi + sphi) / (sphi - beta);
        if (!(s0 - Sk >= 0 && s0 + Sk <= len && fabs(x0[k]) < e[k] - LAYER_EPS)) continue;
        int good = 1;
        for (int j = 0; j < 3 && good; j++)
            if (j != k) good = fabs(x0[j]) + r <= e[j] - LAYER_EPS;
        if (good) return 1;
    }
    return 0;
}

/* 1 when the segment pp + s up, 0 <= s <= len, meets the box |x_k| <= g_k */
static inline int meets_box(const double *pp, const double *up, double len, const double *g) {
    double s_in = 0, s_out = len;
    for (int k = 0; k < 3; k++) {
        if (fabs(up[k]) < 1e-12) {
            if (fabs(pp[k]) > g[k]) return 0;
            continue;
        }
        double t1 = (-g[k] - pp[k]) / up[k], t2 = (g[k] - pp[k]) / up[k];
        if (t1 > t2) { double t = t1; t1 = t2; t2 = t; }
        if (t1 > s_in) s_in = t1;
        if (t2 < s_out) s_out = t2;
    }
    return s_in <= s_out;
}

/* wk: 5 * LAYER_FRACS * m doubles; idx: the segments to visit (n of them); *first: the
 * segment tried first (the one that proved the last cell; updated).  keep (may be NULL): on
 * a 0 return, the segments of idx that some pose of the cell may put inside the box (*nkeep
 * of them) -- the only ones whose tests can succeed on a sub-cell: a point at distance d
 * from the box has |a| <= |e| + d, so it can enter only if d <= (delta + beta |e|) / (1 - beta);
 * the box grown by that on every axis is tested, which keeps more, never fewer. */
static int cell_blocked(const Segs *S, const Py_ssize_t *idx, Py_ssize_t n, const double *c,
                        const double *R, double beta, double delta, double *wk, Py_ssize_t *first,
                        Py_ssize_t *keep, Py_ssize_t *nkeep) {
    static const double fr[LAYER_FRACS] = {0.1, 0.3, 0.5, 0.7, 0.9};
    static const double pf[3] = {0.5, 0.25, 0.75};
    const double *e = S->e;
    Py_ssize_t npts = 0, t0 = 0;
    if (nkeep) *nkeep = 0;
    /* beta >= 1 (r >= 60 deg): the pierce reach A / (1 - beta) is no bound; claim nothing */
    if (!(beta < 1)) {
        if (keep) for (Py_ssize_t t = 0; t < n; t++) keep[(*nkeep)++] = idx[t];
        return 0;
    }
    for (Py_ssize_t t = 0; t < n; t++)
        if (idx[t] == *first) { t0 = t; break; }
    double grow = (delta + beta * S->reach) / (1 - beta) + LAYER_EPS;
    double g[3] = {e[0] + grow, e[1] + grow, e[2] + grow};
    for (Py_ssize_t tt = 0; tt < n; tt++) {
        Py_ssize_t t = tt + t0 < n ? tt + t0 : tt + t0 - n, i = idx[t];
        const double *p = S->P + 3 * i, *u = S->U + 3 * i;
        double len = S->L[i];
        double d[3] = {p[0] - c[0], p[1] - c[1], p[2] - c[2]};
        double pp[3], up[3];
        for (int k = 0; k < 3; k++) { /* R^T (p - c), R^T u */
            pp[k] = R[k] * d[0] + R[3 + k] * d[1] + R[6 + k] * d[2];
            up[k] = R[k] * u[0] + R[3 + k] * u[1] + R[6 + k] * u[2];
        }
        if (!meets_box(pp, up, len, g)) continue; /* no pose of the cell puts it inside */
        if (keep) keep[(*nkeep)++] = i;
        for (int end = 0; end < 2; end++) { /* deep points: the segment's ends */
            double q[3];
            for (int k = 0; k < 3; k++) q[k] = pp[k] + (end ? len * up[k] : 0.0);
            double A = delta + beta * norm3(q);
            if (fabs(q[0]) + A <= e[0] - LAYER_EPS && fabs(q[1]) + A <= e[1] - LAYER_EPS
                && fabs(q[2]) + A <= e[2] - LAYER_EPS) {
                *first = i;
                return 1;
            }
        }
        double s_in = 0, s_out = len; /* the chord in the box (nominal pose) */
        for (int k = 0; k < 3; k++) {
            double uk = up[k];
            int inside = fabs(pp[k]) < e[k];
            if (fabs(uk) < 1e-12) {
                if (!inside) { s_in = INFINITY; s_out = -INFINITY; }
                continue;
            }
            double t1 = (-e[k] - pp[k]) / uk, t2 = (e[k] - pp[k]) / uk;
            double lo = t1 < t2 ? t1 : t2, hi = t1 < t2 ? t2 : t1;
            if (lo > s_in) s_in = lo;
            if (hi < s_out) s_out = hi;
        }
        if (!(s_in < s_out)) continue;
        for (int f = 0; f < 3; f++)
            if (pierce(pp, up, len, s_in + pf[f] * (s_out - s_in), beta, delta, e)) {
                *first = i;
                return 1;
            }
        for (int f = 0; f < LAYER_FRACS; f++) { /* chord points for the wedge */
            double s = s_in + fr[f] * (s_out - s_in);
            double *w = wk + 5 * npts++;
            for (int k = 0; k < 3; k++) w[k] = pp[k] + s * up[k];
            w[3] = delta + beta * norm3(w); /* need */
        }
    }
    /* the wedge: per axis, the chord point deepest above the lower face that cannot leave
     * through the upper one, and vice versa; translation moves both alike */
    for (int k = 0; k < 3; k++) {
        double best1 = -INFINITY, best2 = -INFINITY;
        Py_ssize_t i1 = -1, i2 = -1;
        for (Py_ssize_t q = 0; q < npts; q++) {
            const double *w = wk + 5 * q;
            double need = w[3];
            int lat = 1;
            for (int j = 0; j < 3 && lat; j++)
                if (j != k) lat = e[j] - fabs(w[j]) >= need + LAYER_EPS;
            if (!lat) continue;
            double below = w[k] + e[k], above = e[k] - w[k];
            if (above > need + LAYER_EPS && below > 0 && below > best1) { best1 = below; i1 = q; }
            if (below > need + LAYER_EPS && above > 0 && above > best2) { best2 = above; i2 = q; }
        }
        if (i1 < 0 || i2 < 0) continue;
        const double *a = wk + 5 * i1, *b = wk + 5 * i2;
        double dd[3] = {a[0] - b[0], a[1] - b[1], a[2] - b[2]};
        if (best1 + best2 > beta * norm3(dd) + LAYER_EPS) return 1;
    }
    return 0;
}

static int parse_segs(PyObject *const *args, Py_buffer *v, Segs *S) {
    /* args: P (m,3), U (m,3), L (m,), e (3,) */
    int got = 0;
    for (int i = 0; i < 4; i++) {
        if (get_buf(args[i], &v[i], "d", 0) < 0) goto fail;
        got++;
    }
    S->m = v[2].len / 8;
    if (v[0].len != 24 * S->m || v[1].len != 24 * S->m || v[3].len != 24) {
        PyErr_SetString(PyExc_ValueError, "layer kernels: bad segment arrays");
        goto fail;
    }
    S->P = v[0].buf; S->U = v[1].buf; S->L = v[2].buf;
    for (int k = 0; k < 3; k++) S->e[k] = ((const double *)v[3].buf)[k];
    S->reach = norm3(S->e);
    return 0;
fail:
    for (int i = 0; i < got; i++) PyBuffer_Release(&v[i]);
    return -1;
}

static Py_ssize_t near_segments(const Segs *S, const double *c, double reach, Py_ssize_t *idx) {
    Py_ssize_t n = 0;
    for (Py_ssize_t i = 0; i < S->m; i++)
        if (seg_point_dist(S->P + 3 * i, S->U + 3 * i, S->L[i], c) <= reach) idx[n++] = i;
    return n;
}

/* layer_cells(P, U, L, e, centres (K,3), rotations (K,9), beta (K,), delta, out uint8 (K,)) */
static PyObject *py_layer_cells(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 9) {
        PyErr_SetString(PyExc_TypeError, "layer_cells takes 9 arguments");
        return NULL;
    }
    Py_buffer v[4], cb, rb, bb, ob;
    Segs S;
    if (parse_segs(args, v, &S) < 0) return NULL;
    int got = 0;
    double delta = PyFloat_AsDouble(args[7]);
    if (PyErr_Occurred()) goto fail;
    if (get_buf(args[4], &cb, "d", 0) < 0) goto fail;
    got = 1;
    if (get_buf(args[5], &rb, "d", 0) < 0) goto fail;
    got = 2;
    if (get_buf(args[6], &bb, "d", 0) < 0) goto fail;
    got = 3;
    if (get_buf(args[8], &ob, "B", 1) < 0) goto fail;
    got = 4;
    Py_ssize_t K = ob.len;
    if (cb.len != 24 * K || rb.len != 72 * K || bb.len != 8 * K) {
        PyErr_SetString(PyExc_ValueError, "layer_cells: bad cell arrays");
        goto fail;
    }
    double *wk = malloc(sizeof(double) * (size_t)(5 * LAYER_FRACS * S.m + 1));
    Py_ssize_t *idx = malloc(sizeof(Py_ssize_t) * (size_t)(S.m + 1));
    if (!wk || !idx) { free(wk); free(idx); PyErr_NoMemory(); goto fail; }
    Py_BEGIN_ALLOW_THREADS
    const double *C = cb.buf, *R = rb.buf, *B = bb.buf;
    unsigned char *out = ob.buf;
    for (Py_ssize_t k = 0; k < K; k++) {
        Py_ssize_t n = near_segments(&S, C + 3 * k, S.reach + delta, idx), first = -1;
        out[k] = (unsigned char)cell_blocked(&S, idx, n, C + 3 * k, R + 9 * k, B[k], delta, wk,
                                             &first, NULL, NULL);
    }
    Py_END_ALLOW_THREADS
    free(wk); free(idx);
    for (int i = 0; i < 4; i++) PyBuffer_Release(&v[i]);
    PyBuffer_Release(&cb); PyBuffer_Release(&rb); PyBuffer_Release(&bb); PyBuffer_Release(&ob);
    Py_RETURN_NONE;
fail:
    for (int i = 0; i < 4; i++) PyBuffer_Release(&v[i]);
    if (got > 0) PyBuffer_Release(&cb);
    if (got > 1) PyBuffer_Release(&rb);
    if (got > 2) PyBuffer_Release(&bb);
    if (got > 3) PyBuffer_Release(&ob);
    return NULL;
}

static inline double now_monotonic(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* R = B exp(w) (Rodrigues), all row-major */
static void rot_exp(const double *B, const double *w, double *R) {
    double th = norm3(w), M[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};
    if (th > 0) {
        double k[3] = {w[0] / th, w[1] / th, w[2] / th}, s = sin(th), c1 = 1 - cos(th);
        double K[9] = {0, -k[2], k[1], k[2], 0, -k[0], -k[1], k[0], 0};
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++) {
                double kk = 0;
                for (int l = 0; l < 3; l++) kk += K[3 * i + l] * K[3 * l + j];
                M[3 * i + j] += s * K[3 * i + j] + c1 * kk;
            }
    }
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            R[3 * i + j] = B[3 * i] * M[j] + B[3 * i + 1] * M[3 + j] + B[3 * i + 2] * M[6 + j];
}

typedef struct {
    const Segs *S;
    Py_ssize_t *lists;     /* (depth + 2) x m: the segments that matter, per level */
    const double *B;       /* the root's rotation (row-major) */
    double theta, rho, deadline;
    int depth;
    long long *counts; /* (depth + 1) x 2: cells tested, cells unproven */
    double *wk;
    volatile unsigned char *stop;
    long long ticks;
    Py_ssize_t first; /* cell_blocked's start */
    int status; /* 1 all blocked so far, 0 a finest cell unproven, -1 past the deadline */
} Refine;

/* The cell (voxel centre c, half-width hv; omega-cube w, half-width hw) at level lv; level 0
 * is the root ball |omega| <= theta.  An unproven cell is split: the root into split^3
 * omega-cubes, later cells into 8 omega-cubes, or into 8 voxels when the voxel's
 * half-diagonal outweighs what the next rotation split would leave (beta * rho); cubes that
 * miss the root ball are dropped.  (Dropping the cubes that lie in another sample's Voronoi
 * cell was tried: 16 % fewer cells, but slower, the nearness test costing more than the
 * cells it saved.)  A cell tests only the segments its parent kept; a cube of the root's
 * split may reach past the root ball (to 1.73 theta), where the root's list was not
 * computed: that can only prove less, each test being a proof on its own.  The deadline
 * and the stop flag are looked at every 256 cells. */
static void refine_cell(Refine *st, const double *c, double hv, const double *w, double hw,
                        int lv, int split, const Py_ssize_t *idx, Py_ssize_t n, unsigned mask) {
    if (st->status != 1) return;
    if ((++st->ticks & 255) == 0) {
        if (*st->stop) { st->status = -2; return; }
        if (now_monotonic() > st->deadline) { st->status = -1; return; }
    }
    double r = lv == 0 ? st->theta : hw * sqrt(3.0), R[9], delta = hv * sqrt(3.0);
    rot_exp(st->B, w, R);
    st->counts[2 * lv]++;
    Py_ssize_t *kept = st->lists + (Py_ssize_t)(lv + 1) * st->S->m, nk = 0;
    if (cell_blocked(st->S, idx, n, c, R, 2 * sin(0.5 * (r < M_PI ? r : M_PI)), delta,
                     st->wk, &st->first, kept, &nk))
        return;
    st->counts[2 * lv + 1]++;
    if (lv == st->depth) { st->status = 0; return; }
    int m = lv == 0 ? split : 2;
    double chw = hw / m;
    if (lv > 0 && delta > 2 * sin(0.5 * chw * sqrt(3.0)) * st->rho) {
        double chv = 0.5 * hv;
        for (int q = 0; q < 8 && st->status == 1; q++) {
            if (!(mask & (1u << q))) continue; /* not a voxel of the layer */
            double cc[3] = {c[0] + ((q & 1) ? chv : -chv), c[1] + ((q & 2) ? chv : -chv),
                            c[2] + ((q & 4) ? chv : -chv)};
            refine_cell(st, cc, chv, w, hw, lv + 1, split, kept, nk, 255u);
        }
        return;
    }
    for (int a = 0; a < m; a++)
        for (int b = 0; b < m; b++)
            for (int k = 0; k < m; k++) {
                double cw[3] = {w[0] + (2 * a + 1 - m) * chw, w[1] + (2 * b + 1 - m) * chw,
                                w[2] + (2 * k + 1 - m) * chw};
                if (norm3(cw) - chw * sqrt(3.0) > st->theta) continue; /* misses the root ball */
                refine_cell(st, c, hv, cw, chw, lv + 1, split, kept, nk, mask);
                if (st->status != 1) return;
            }
}

/* layer_refine(P, U, L, e, centres (V,3), bases (N,9), theta, hv, split, depth, deadline,
 *              counts int64 (2 (depth+1),), stop uint8 (1,), rho, masks uint8 (V,)) -> 1
 * proved, 0 a finest cell unproven, -1 past the deadline (perf_counter seconds), -2 stopped
 * (stop[0] set by another caller).  Each (voxel of half-width hv, base) root cell is the
 * ball of radius theta about the base, split as refine_cell says; the first split of root
 * voxel k into 8 keeps only the octants whose bit is set in masks[k] (bit q: +x if q & 1,
 * +y if q & 2, +z if q & 4), the others being no part of the set to prove.  On failure
 * stop[0] is set. */
static PyObject *py_layer_refine(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 15) {
        PyErr_SetString(PyExc_TypeError, "layer_refine takes 15 arguments");
        return NULL;
    }
    Py_buffer v[4], cb, bb, kb, sb, mb;
    Segs S;
    if (parse_segs(args, v, &S) < 0) return NULL;
    int got = 0;
    double theta = PyFloat_AsDouble(args[6]), hv = PyFloat_AsDouble(args[7]);
    double rho = PyFloat_AsDouble(args[13]);
    long split = PyLong_AsLong(args[8]), depth = PyLong_AsLong(args[9]);
    double deadline = PyFloat_AsDouble(args[10]);
    if (PyErr_Occurred()) goto fail;
    if (get_buf(args[4], &cb, "d", 0) < 0) goto fail;
    got = 1;
    if (get_buf(args[5], &bb, "d", 0) < 0) goto fail;
    got = 2;
    if (get_buf(args[11], &kb, "q", 1) < 0) goto fail;
    got = 3;
    if (get_buf(args[12], &sb, "B", 1) < 0) goto fail;
    got = 4;
    if (get_buf(args[14], &mb, "B", 0) < 0) goto fail;
    got = 5;
    Py_ssize_t V = cb.len / 24, N = bb.len / 72;
    if (cb.len != 24 * V || bb.len != 72 * N || depth < 0 || depth > 30 || split < 2
        || kb.len != 16 * (depth + 1) || sb.len != 1 || mb.len != V) {
        PyErr_SetString(PyExc_ValueError, "layer_refine: bad arguments");
        goto fail;
    }
    double *wk = malloc(sizeof(double) * (size_t)(5 * LAYER_FRACS * S.m + 1));
    Py_ssize_t *idx = malloc(sizeof(Py_ssize_t) * (size_t)((depth + 2) * S.m + 1));
    if (!wk || !idx) { free(wk); free(idx); PyErr_NoMemory(); goto fail; }
    int status = 1;
    Py_BEGIN_ALLOW_THREADS
    Refine st = {&S, idx, NULL, theta, rho, deadline, (int)depth, kb.buf, wk,
                 (volatile unsigned char *)sb.buf, 0, -1, 1};
    const double *C = cb.buf, *B = bb.buf, zero[3] = {0, 0, 0};
    const unsigned char *masks = mb.buf;
    for (Py_ssize_t k = 0; k < V && st.status == 1; k++) {
        Py_ssize_t n = near_segments(&S, C + 3 * k, S.reach + hv * sqrt(3.0), idx);
        for (Py_ssize_t b = 0; b < N && st.status == 1; b++) {
            st.B = B + 9 * b;
            refine_cell(&st, C + 3 * k, hv, zero, theta, 0, (int)split, idx, n, masks[k]);
        }
    }
    status = st.status;
    if (status == 0) *(volatile unsigned char *)sb.buf = 1;
    Py_END_ALLOW_THREADS
    free(wk); free(idx);
    for (int i = 0; i < 4; i++) PyBuffer_Release(&v[i]);
    PyBuffer_Release(&cb); PyBuffer_Release(&bb); PyBuffer_Release(&kb); PyBuffer_Release(&sb);
    PyBuffer_Release(&mb);
    return PyLong_FromLong(status);
fail:
    for (int i = 0; i < 4; i++) PyBuffer_Release(&v[i]);
    if (got > 0) PyBuffer_Release(&cb);
    if (got > 1) PyBuffer_Release(&bb);
    if (got > 2) PyBuffer_Release(&kb);
    if (got > 3) PyBuffer_Release(&sb);
    if (got > 4) PyBuffer_Release(&mb);
    return NULL;
}

static PyMethodDef methods[] = {
    {"slerps", (PyCFunction)(void (*)(void))py_slerps, METH_FASTCALL,
     "slerps(qa, qb, ts, out): out[k] = slerp(qa, qb, ts[k])"},
    {"clearances", (PyCFunction)(void (*)(void))py_clearances, METH_FASTCALL,
     "clearances(pv, pvs, pf, pfs, pe, pes, wv, wvs, wf, wfs, we, wes, xs, rs, out)"},
    {"segment_hits", (PyCFunction)(void (*)(void))py_segment_hits, METH_FASTCALL,
     "segment_hits(pv, pvs, pf, pfs, pe, pes, wv, wvs, wf, wfs, we, wes, xa, xb, r, grow)"},
    {"point_distances", (PyCFunction)(void (*)(void))py_point_distances, METH_FASTCALL,
     "point_distances(kind, v, vs, t, ts, hn, hh, hs, box, points, out)"},
    {"raster", (PyCFunction)(void (*)(void))py_raster, METH_FASTCALL,
     "raster(kind, v, vs, t, ts, hn, hh, hs, box, origin, h, shape, reach, thr, mode, out)"},
    {"polytope_intervals", (PyCFunction)(void (*)(void))py_polytope_intervals, METH_FASTCALL,
     "polytope_intervals(normals, offsets, rs, re, box, origin, h, shape, grow, counts)"},
    {"layer_cells", (PyCFunction)(void (*)(void))py_layer_cells, METH_FASTCALL,
     "layer_cells(P, U, L, e, centres, rotations, beta, delta, out)"},
    {"layer_refine", (PyCFunction)(void (*)(void))py_layer_refine, METH_FASTCALL,
     "layer_refine(P, U, L, e, centres, bases, theta, hv, split, depth, deadline, counts, stop, rho, "
     "masks)"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_kernels",
                                    "Compiled pose and translation tests (see cage_ros.engine.clearance).",
                                    -1, methods};

PyMODINIT_FUNC PyInit__kernels(void) { return PyModule_Create(&module); }
