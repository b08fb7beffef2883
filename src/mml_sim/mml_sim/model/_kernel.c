/*
 * _kernel: the Radau IIA core's arithmetic in C -- one simplified-Newton
 * iteration and the error filter (newton_iteration, filtered_drag, on
 * LAPACK's factors), and one whole attempted step (radau_attempt, further
 * down: what RadauCore uses).
 *
 * What it computes is defined by the numpy code in chain.py / radau.py, which
 * stays the reference (and the fallback when this module is not built); the
 * tests check that both agree to rounding.  It exists because at the paper's
 * N = 10 an iteration is ~45 small numpy operations, and their call overhead,
 * not the arithmetic, is what a Radau step costs.
 *
 * One iteration (RadauCore._newton), for s stages, nb bodies, ns = nb + 2
 * state components and k decoupled shifted systems:
 *   r_i   = R(Q_i) K_i - f(Q_i, B_i)        the collocation residual, eq. 8
 *                                            (ChainModel.residual_c)
 *   z_j   = -(T^-1 r)_j                      eigen-split of A (Tinv negated)
 *   dz_j  = (A0 + h lambda_j C0)^-1 z_j      banded LU of LAPACK's zgbtrf
 *                                            (ChainModel.solve_shifted)
 *   dK    = T dz  (a complex pair counts as 2 Re)
 *   K += dK,  Q += (h A) dK,  returns the scaled RMS of (h A) dK.
 *
 * Planar vectors are complex numbers x + i y, as in ChainModel.residual_c:
 * e_b = exp(i theta_b) is body b's axis, n_b = i e_b its normal.
 *
 * Arguments (all C-contiguous buffers, float64 unless said; sizes checked):
 *   ictx  int32: nb, s, k, n_ne (Newton-Euler unknowns per system), ldab,
 *                kl, ku, then w_index[nb] (row of body b's torque equation)
 *   ctx   model and method constants, in this order:
 *         Lb[nb], al[nb], be_re[nb], be_im[nb], dw_re[nb], dw_im[nb],
 *         dww[nb], mag[nb], kap[nb-1],
 *         Tinv_re[k*s], Tinv_im[k*s], T_re[s*k], T_im[s*k], sc[ns]
 *   Q, K  (s, ns), updated in place
 *   Bc    complex (s,): the field Bx + i By at each stage
 *   hA    (s, s): h times the Radau matrix
 *   lu    complex (ldab, k*n_ne), Fortran order: zgbtrf's factors of the
 *         block-diagonal matrix diag(A0 + z_j C0)
 *   piv   int32 (k*n_ne,): zgbtrf's 0-based pivots
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <complex.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

typedef double complex cplx;

/* R(Q) K - f(Q, B) for one stage (with_field), or R(Q) K alone (drag).
 * q, kv: (ns,); out: (ns,).  The compiled twin of ChainModel.residual_c for
 * the three terms of the paper (mml_sim.model.forces): a drag given by each
 * body's constant body-frame resistance (its constants al, bec, dw, dww are
 * ChainModel._drag_constants of the drag law's quadrature, eqs. 3-5), the
 * magnetic torque of a uniform field (forces.magnetic_torque, eqs. 6-7) and
 * linear springs (forces.spring_torques, eq. 2).  Eq. 1 gives the first-end
 * velocities; rows are the total force on the chain and, for each body, the
 * torque balance about its first end including the moment of the drag on
 * the bodies after it (eq. 8). */
typedef struct {
    const double *Lb, *al, *be_re, *be_im, *dw_re, *dw_im, *dww, *mag, *kap;
} chain;

static void stage_residual(int nb, const chain *c, const double *q,
                           const double *kv, int with_field, cplx Bc,
                           cplx *e, cplx *C, double *out)
{
    const double *th = q + 2, *w = kv + 2;
    cplx v = kv[0] + I * kv[1];           /* velocity of body 0's first end */
    cplx acc = 0.0;
    for (int b = 0; b < nb; b++) {
        cplx eb = cos(th[b]) + I * sin(th[b]);   /* (one sincos; cexp costs ~3x) */
        cplx ec = conj(eb);
        cplx vl = v * ec;                  /* (v.e) + i (v.n) in the body frame */
        cplx dw = c->dw_re[b] + I * c->dw_im[b];
        e[b] = eb;
        /* minus the drag force: al vl + bec conj(vl) + dw w, body frame */
        acc += (c->al[b] * vl + (c->be_re[b] + I * c->be_im[b]) * conj(vl) + dw * w[b]) * eb;
        C[b] = acc;
        v += I * c->Lb[b] * w[b] * eb;     /* eq. 1: on to the next first end */
        /* minus the drag torque about x_b, minus the magnetic torque
           m (cos th By - sin th Bx) */
        double tq = creal(conj(dw) * vl) + c->dww[b] * w[b];
        if (with_field)
            tq -= c->mag[b] * (creal(eb) * cimag(Bc) - cimag(eb) * creal(Bc));
        out[2 + b] = tq;
    }
    cplx tot = C[nb - 1];
    out[0] = creal(tot);
    out[1] = cimag(tot);
    for (int b = 0; b < nb - 1; b++) {
        /* moment about x_b of the drag on the bodies after b */
        out[2 + b] += c->Lb[b] * cimag((tot - C[b]) * conj(e[b]));
        if (with_field) {
            double kd = c->kap[b] * (th[b + 1] - th[b]);   /* springs, eq. 2 */
            out[2 + b] -= kd;
            out[3 + b] += kd;
        }
    }
}

/* Solve with zgbtrf's factors (no transpose), as zgbtrs: row interchanges
 * and the unit lower factor, then the upper band (kl + ku superdiagonals). */
static void band_solve(int n, int kl, int ku, int ldab, const cplx *ab,
                       const int *piv, cplx *x)
{
    const int kd = kl + ku;               /* 0-based row of the diagonal */
    if (kl > 0) {
        for (int j = 0; j < n - 1; j++) {
            int lm = kl < n - 1 - j ? kl : n - 1 - j;
            int l = piv[j];
            if (l != j) {
                cplx t = x[l];
                x[l] = x[j];
                x[j] = t;
            }
            cplx xj = x[j];
            const cplx *col = ab + (size_t)j * ldab + kd + 1;
            for (int i = 0; i < lm; i++)
                x[j + 1 + i] -= col[i] * xj;
        }
    }
    const int ub = kl + ku;
    for (int j = n - 1; j >= 0; j--) {
        const cplx *col = ab + (size_t)j * ldab;
        x[j] /= col[kd];
        cplx xj = x[j];
        int i0 = j - ub > 0 ? j - ub : 0;
        for (int i = i0; i < j; i++)
            x[i] -= col[kd + i - j] * xj;
    }
}

static int need(Py_buffer *b, Py_ssize_t bytes, const char *name)
{
    if (b->len != bytes) {
        PyErr_Format(PyExc_ValueError, "%s: expected %zd bytes, got %zd",
                     name, bytes, b->len);
        return 0;
    }
    return 1;
}

/* The sizes of one call, read from ictx and checked against the buffers. */
typedef struct {
    int nb, s, k, nne, ldab, kl, ku, ns, ntot;
    const int *w_index, *piv;
    chain ch;
    const double *Ti_re, *Ti_im, *T_re, *T_im, *sc;
    const cplx *lu;
} dims;

static int read_dims(dims *d, Py_buffer *bi, Py_buffer *bc, Py_buffer *bl,
                     Py_buffer *bp)
{
    const int *ic = (const int *)bi->buf;
    if (bi->len < 7 * (Py_ssize_t)sizeof(int)) {
        PyErr_SetString(PyExc_ValueError, "ictx: too short");
        return 0;
    }
    d->nb = ic[0]; d->s = ic[1]; d->k = ic[2]; d->nne = ic[3];
    d->ldab = ic[4]; d->kl = ic[5]; d->ku = ic[6];
    d->w_index = ic + 7;
    d->ns = d->nb + 2;
    d->ntot = d->k * d->nne;
    const int nb = d->nb, s = d->s, k = d->k;
    if (nb < 1 || s < 1 || k < 1 || d->nne < d->ns || d->kl < 0 || d->ku < 0 ||
        d->ldab != 2 * d->kl + d->ku + 1) {
        PyErr_SetString(PyExc_ValueError, "ictx: inconsistent sizes");
        return 0;
    }
    const Py_ssize_t nctx = 9 * (Py_ssize_t)nb - 1 + 4 * (Py_ssize_t)k * s + d->ns;
    if (!need(bi, (7 + (Py_ssize_t)nb) * (Py_ssize_t)sizeof(int), "ictx") ||
        !need(bc, nctx * 8, "ctx") ||
        !need(bl, (Py_ssize_t)d->ldab * d->ntot * 16, "lu") ||
        !need(bp, (Py_ssize_t)d->ntot * (Py_ssize_t)sizeof(int), "piv"))
        return 0;
    for (int b = 0; b < nb; b++)
        if (d->w_index[b] < 2 || d->w_index[b] >= d->nne) {
            PyErr_SetString(PyExc_ValueError, "ictx: w_index out of range");
            return 0;
        }
    d->piv = (const int *)bp->buf;
    for (int j = 0; j < d->ntot; j++)
        if (d->piv[j] < 0 || d->piv[j] >= d->ntot) {
            PyErr_SetString(PyExc_ValueError, "piv: out of range");
            return 0;
        }
    const double *c = (const double *)bc->buf;
    chain *ch = &d->ch;
    ch->Lb = c; ch->al = c + nb; ch->be_re = ch->al + nb; ch->be_im = ch->be_re + nb;
    ch->dw_re = ch->be_im + nb; ch->dw_im = ch->dw_re + nb; ch->dww = ch->dw_im + nb;
    ch->mag = ch->dww + nb; ch->kap = ch->mag + nb;
    d->Ti_re = ch->kap + (nb - 1); d->Ti_im = d->Ti_re + k * s;
    d->T_re = d->Ti_im + k * s; d->T_im = d->T_re + s * k;
    d->sc = d->T_im + s * k;
    d->lu = (const cplx *)bl->buf;
    return 1;
}

/* the Newton-Euler row of state component m: the two forces, then torques */
static inline int row_of(const dims *d, int m) { return m < 2 ? m : d->w_index[m - 2]; }

static PyObject *newton_iteration(PyObject *self, PyObject *args)
{
    Py_buffer bi, bc, bq, bk, bb, bh, bl, bp;
    if (!PyArg_ParseTuple(args, "y*y*w*w*y*y*y*y*", &bi, &bc, &bq, &bk, &bb,
                          &bh, &bl, &bp))
        return NULL;
    PyObject *result = NULL;
    void *work = NULL;
    dims d;
    if (!read_dims(&d, &bi, &bc, &bl, &bp))
        goto done;
    const int nb = d.nb, s = d.s, k = d.k, nne = d.nne, ns = d.ns, ntot = d.ntot;
    if (!need(&bq, (Py_ssize_t)s * ns * 8, "Q") ||
        !need(&bk, (Py_ssize_t)s * ns * 8, "K") ||
        !need(&bb, (Py_ssize_t)s * 16, "Bc") ||
        !need(&bh, (Py_ssize_t)s * s * 8, "hA"))
        goto done;
    double *Q = (double *)bq.buf, *K = (double *)bk.buf;
    const cplx *Bc = (const cplx *)bb.buf;
    const double *hA = (const double *)bh.buf;

    /* scratch: rhs (ntot complex), e and C (nb complex each), then r and dK
       (s*ns doubles each) */
    work = malloc(((size_t)ntot + 2 * nb) * sizeof(cplx) +
                  (2 * (size_t)s * ns) * sizeof(double));
    if (!work) {
        PyErr_NoMemory();
        goto done;
    }
    cplx *rhs = (cplx *)work, *e = rhs + ntot, *C = e + nb;
    double *r = (double *)(C + nb), *dK = r + (size_t)s * ns;

    for (int i = 0; i < s; i++)
        stage_residual(nb, &d.ch, Q + i * ns, K + i * ns, 1, Bc[i], e, C, r + i * ns);
    /* transformed right-hand sides, placed in the force/torque rows */
    memset(rhs, 0, (size_t)ntot * sizeof(cplx));
    for (int j = 0; j < k; j++) {
        cplx *x = rhs + (size_t)j * nne;
        for (int m = 0; m < ns; m++) {
            cplx z = 0.0;
            for (int i = 0; i < s; i++)
                z += (d.Ti_re[j * s + i] + I * d.Ti_im[j * s + i]) * r[i * ns + m];
            x[row_of(&d, m)] = z;
        }
    }
    band_solve(ntot, d.kl, d.ku, d.ldab, d.lu, d.piv, rhs);
    /* back-transform to the stage velocities: dK = T dz */
    for (int i = 0; i < s; i++)
        for (int m = 0; m < ns; m++) {
            double dk = 0.0;
            for (int j = 0; j < k; j++) {
                cplx z = rhs[(size_t)j * nne + row_of(&d, m)];
                dk += d.T_re[i * k + j] * creal(z) - d.T_im[i * k + j] * cimag(z);
            }
            dK[i * ns + m] = dk;
            K[i * ns + m] += dk;
        }
    double ss = 0.0;
    for (int i = 0; i < s; i++)
        for (int m = 0; m < ns; m++) {
            double dq = 0.0;
            for (int j = 0; j < s; j++)
                dq += hA[i * s + j] * dK[j * ns + m];
            Q[i * ns + m] += dq;
            double z = dq / d.sc[m];
            ss += z * z;
        }
    result = PyFloat_FromDouble(sqrt(ss / ((double)s * ns)));
done:
    free(work);
    PyBuffer_Release(&bi); PyBuffer_Release(&bc); PyBuffer_Release(&bq);
    PyBuffer_Release(&bk); PyBuffer_Release(&bb); PyBuffer_Release(&bh);
    PyBuffer_Release(&bl); PyBuffer_Release(&bp);
    return result;
}

/* out = (A0 + z_0 C0)^-1 R(q) v, real part: the error estimate's filter
 * (RadauCore._filter_numpy: ChainModel.resistance_apply, then the solve), block 0 of the
 * factored system being the real shift h gamma0. */
static PyObject *filtered_drag(PyObject *self, PyObject *args)
{
    Py_buffer bi, bc, bq, bv, bl, bp, bo;
    if (!PyArg_ParseTuple(args, "y*y*y*y*y*y*w*", &bi, &bc, &bq, &bv, &bl,
                          &bp, &bo))
        return NULL;
    PyObject *result = NULL;
    void *work = NULL;
    dims d;
    if (!read_dims(&d, &bi, &bc, &bl, &bp))
        goto done;
    const int nb = d.nb, ns = d.ns, ntot = d.ntot;
    if (!need(&bq, (Py_ssize_t)ns * 8, "q") || !need(&bv, (Py_ssize_t)ns * 8, "v") ||
        !need(&bo, (Py_ssize_t)ns * 8, "out"))
        goto done;
    work = malloc(((size_t)ntot + 2 * nb) * sizeof(cplx) + ((size_t)ns) * sizeof(double));
    if (!work) {
        PyErr_NoMemory();
        goto done;
    }
    cplx *rhs = (cplx *)work, *e = rhs + ntot, *C = e + nb;
    double *r = (double *)(C + nb);
    stage_residual(nb, &d.ch, (const double *)bq.buf, (const double *)bv.buf, 0, 0.0,
                   e, C, r);
    memset(rhs, 0, (size_t)ntot * sizeof(cplx));
    for (int m = 0; m < ns; m++)
        rhs[row_of(&d, m)] = r[m];
    band_solve(ntot, d.kl, d.ku, d.ldab, d.lu, d.piv, rhs);
    double *out = (double *)bo.buf;
    for (int m = 0; m < ns; m++)
        out[m] = creal(rhs[row_of(&d, m)]);
    result = Py_None;
    Py_INCREF(result);
done:
    free(work);
    PyBuffer_Release(&bi); PyBuffer_Release(&bc); PyBuffer_Release(&bq);
    PyBuffer_Release(&bv); PyBuffer_Release(&bl); PyBuffer_Release(&bp);
    PyBuffer_Release(&bo);
    return result;
}

/* ------------------------------------------------------------------------
 * One whole attempted Radau IIA step (RadauCore._attempt_numpy in C).
 *
 * Everything a step does between choosing h and deciding on it:
 *   prediction  the previous step's collocation polynomial at the new stage
 *               times and the midpoint (radau._Dense), or a restart;
 *   setup       the Newton-Euler matrix A0 at the prediction's midpoint
 *               (ChainModel._assemble), its solution u there
 *               (ChainModel._gbsv) and C0 = d(R v - f)/dq
 *               (ChainModel._shape_jacobian: the basis' derivative in closed
 *               form, where the numpy code takes one complex step);
 *   factor      diag(A0 + z_j C0) for the method's shifts (zgbtrf's
 *               algorithm, unblocked);
 *   Newton      RadauCore._newton around newton_iteration's arithmetic;
 *   estimate    RadauCore._estimate with the filter of filtered_drag.
 * The step-size control stays in Python (RadauCore.step_to), so one call is
 * one attempt and both paths share every decision.  The field is uniform,
 * or linear in space (spc, read_spatial: then the stage residuals and the
 * velocities take each segment's field and gradient force, and the Newton
 * matrix the field at the first end, as RadauCore._matrix_field).
 *
 * The assembly is driven by index tables that ChainModel builds
 * (ChainModel.step_constants, layout there and in read_step below).
 * ------------------------------------------------------------------------ */

static inline double cabs1(cplx z) { return fabs(creal(z)) + fabs(cimag(z)); }

/* Banded LU with partial pivoting in LAPACK's gbtrf storage (A(i, j) at
 * ab[j*ldab + kl + ku + i - j]; the kl rows above hold the fill-in and must
 * be zero on entry), the algorithm of ?gbtf2: returns 0, or j + 1 when
 * column j has no pivot. */
#define BAND_FACTOR(NAME, T, ABS)                                              \
static int NAME(int n, int kl, int ku, int ldab, T *ab, int *piv)             \
{                                                                              \
    const int kv = kl + ku;                                                    \
    int jlast = 0;                      /* last column touched so far */       \
    int info = 0;                                                              \
    for (int j = 0; j < n; j++) {                                              \
        int km = kl < n - 1 - j ? kl : n - 1 - j;                              \
        T *col = ab + (size_t)j * ldab + kv;                                   \
        int jp = 0;                                                            \
        double big = ABS(col[0]);                                              \
        for (int i = 1; i <= km; i++)                                          \
            if (ABS(col[i]) > big) { big = ABS(col[i]); jp = i; }              \
        piv[j] = j + jp;                                                       \
        if (col[jp] == 0) {                                                    \
            if (!info) info = j + 1;                                           \
            continue;                                                          \
        }                                                                      \
        int top = j + ku + jp < n - 1 ? j + ku + jp : n - 1;                   \
        if (top > jlast) jlast = top;                                          \
        if (jp != 0)                                                           \
            for (int c = j; c <= jlast; c++) {                                 \
                T *a = ab + (size_t)c * ldab + kv + j - c;                     \
                T t = a[jp]; a[jp] = a[0]; a[0] = t;                           \
            }                                                                  \
        if (km > 0) {                                                          \
            T r = 1.0 / col[0];                                                \
            for (int i = 1; i <= km; i++) col[i] *= r;                         \
            for (int c = j + 1; c <= jlast; c++) {                             \
                T *a = ab + (size_t)c * ldab + kv + j - c;                     \
                T x = a[0];                                                    \
                if (x != 0)                                                    \
                    for (int i = 1; i <= km; i++) a[i] -= col[i] * x;          \
            }                                                                  \
        }                                                                      \
    }                                                                          \
    return info;                                                               \
}
BAND_FACTOR(band_factor_z, cplx, cabs1)
BAND_FACTOR(band_factor_d, double, fabs)


/* band_solve with the reciprocals of U's diagonal (band_inverse_diagonal):
 * the same substitutions, multiplying where band_solve divides */
#define BAND_SOLVE_R(NAME, T)                                                  \
static void NAME(int n, int kl, int ku, int ldab, const T *ab, const int *piv, \
                 const T *dinv, T *x)                                          \
{                                                                              \
    const int kd = kl + ku;                                                    \
    for (int j = 0; j < n - 1; j++) {                                          \
        int lm = kl < n - 1 - j ? kl : n - 1 - j;                              \
        int l = piv[j];                                                        \
        if (l != j) { T t = x[l]; x[l] = x[j]; x[j] = t; }                     \
        T xj = x[j];                                                           \
        const T *col = ab + (size_t)j * ldab + kd + 1;                         \
        for (int i = 0; i < lm; i++) x[j + 1 + i] -= col[i] * xj;              \
    }                                                                          \
    for (int j = n - 1; j >= 0; j--) {                                         \
        const T *col = ab + (size_t)j * ldab;                                  \
        T xj = x[j] * dinv[j];                                                 \
        x[j] = xj;                                                             \
        int i0 = j - kd > 0 ? j - kd : 0;                                      \
        for (int i = i0; i < j; i++) x[i] -= col[kd + i - j] * xj;             \
    }                                                                          \
}
BAND_SOLVE_R(band_solve_zr, cplx)
BAND_SOLVE_R(band_solve_dr, double)

#define BAND_INVDIAG(NAME, T)                                                  \
static void NAME(int n, int kl, int ku, int ldab, const T *ab, T *dinv)       \
{                                                                              \
    for (int j = 0; j < n; j++) dinv[j] = 1.0 / ab[(size_t)j * ldab + kl + ku];\
}
BAND_INVDIAG(band_invdiag_z, cplx)
BAND_INVDIAG(band_invdiag_d, double)

/* the real twin of band_solve */
static void band_solve_d(int n, int kl, int ku, int ldab, const double *ab,
                         const int *piv, double *x)
{
    const int kd = kl + ku;
    for (int j = 0; j < n - 1; j++) {
        int lm = kl < n - 1 - j ? kl : n - 1 - j;
        int l = piv[j];
        if (l != j) { double t = x[l]; x[l] = x[j]; x[j] = t; }
        double xj = x[j];
        const double *col = ab + (size_t)j * ldab + kd + 1;
        for (int i = 0; i < lm; i++) x[j + 1 + i] -= col[i] * xj;
    }
    for (int j = n - 1; j >= 0; j--) {
        const double *col = ab + (size_t)j * ldab;
        x[j] /= col[kd];
        double xj = x[j];
        int i0 = j - kd > 0 ? j - kd : 0;
        for (int i = i0; i < j; i++) x[i] -= col[kd + i - j] * xj;
    }
}

/* The step constants (ChainModel.step_constants and RadauCore), read from
 * two buffers:
 *   sint  int32: n, nvary, then fv, kr, bv, rv, cv [nvary each] (storage
 *         position, kind row, body, matrix row and column of each
 *         angle-dependent entry), dcol[n] (the storage position in row r's
 *         own angle column), dpos[nb], lpos[nb-1], upos[nb-1] (the torque
 *         rows' diagonal, sub- and super-diagonal spring entries)
 *   sdbl  tmpl[ldab*n] (the constant entries), coef[9*5*nb] (each kind's
 *         coefficients over the basis cc, ss, cs, s, c), kdiag[nb] (the
 *         springs' diagonal), A[s*s], Ainv[s*s], dcoef[(s+1)*(s+1)] (dense
 *         output: monomial coefficients of the Lagrange basis on 0, c),
 *         cmid[s+1] (the nodes and 1/2), e[s], gamma0, shift_re[k],
 *         shift_im[k], kappa (the Newton tolerance) */
typedef struct {
    int n, nvary;
    const int *fv, *kr, *bv, *rv, *cv, *dcol, *dpos, *lpos, *upos;
    const double *tmpl, *coef, *kdiag, *A, *Ainv, *dcoef, *cmid, *e, *sre, *sim;
    double gamma0, kappa;
} stepc;

static int read_step(stepc *t, const dims *d, Py_buffer *bs, Py_buffer *bd)
{
    const int nb = d->nb, s = d->s, k = d->k;
    const int *si = (const int *)bs->buf;
    if (bs->len < 2 * (Py_ssize_t)sizeof(int)) {
        PyErr_SetString(PyExc_ValueError, "sint: too short");
        return 0;
    }
    t->n = si[0]; t->nvary = si[1];
    const int n = t->n, nv = t->nvary;
    if (n != d->nne || nv < 0) {
        PyErr_SetString(PyExc_ValueError, "sint: inconsistent sizes");
        return 0;
    }
    if (!need(bs, (2 + 5 * (Py_ssize_t)nv + n + nb + 2 * (Py_ssize_t)(nb - 1)) *
                  (Py_ssize_t)sizeof(int), "sint"))
        return 0;
    t->fv = si + 2; t->kr = t->fv + nv; t->bv = t->kr + nv; t->rv = t->bv + nv;
    t->cv = t->rv + nv; t->dcol = t->cv + nv; t->dpos = t->dcol + n;
    t->lpos = t->dpos + nb; t->upos = t->lpos + (nb - 1);
    const int size = d->ldab * n;
    for (int i = 0; i < nv; i++)
        if (t->fv[i] < 0 || t->fv[i] >= size || t->kr[i] < 0 || t->kr[i] >= 9 ||
            t->bv[i] < 0 || t->bv[i] >= nb || t->rv[i] < 0 || t->rv[i] >= n ||
            t->cv[i] < 0 || t->cv[i] >= n) {
            PyErr_SetString(PyExc_ValueError, "sint: an entry out of range");
            return 0;
        }
    for (int i = 0; i < n + nb + 2 * (nb - 1); i++)
        if (t->dcol[i] < 0 || t->dcol[i] >= size) {
            PyErr_SetString(PyExc_ValueError, "sint: a position out of range");
            return 0;
        }
    const Py_ssize_t nd = (Py_ssize_t)size + 45 * nb + nb + 2 * s * s + (s + 1) * (s + 1) +
                          (s + 1) + s + 1 + 2 * k + 1;
    if (!need(bd, nd * 8, "sdbl"))
        return 0;
    const double *c = (const double *)bd->buf;
    t->tmpl = c; t->coef = c + size; t->kdiag = t->coef + 45 * nb;
    t->A = t->kdiag + nb; t->Ainv = t->A + s * s; t->dcoef = t->Ainv + s * s;
    t->cmid = t->dcoef + (s + 1) * (s + 1); t->e = t->cmid + (s + 1);
    t->gamma0 = t->e[s]; t->sre = t->e + s + 1; t->sim = t->sre + k;
    t->kappa = t->sim[k];
    return 1;
}

/* the sizes of ictx / ctx alone (read_dims without the factors) */
static int read_core(dims *d, Py_buffer *bi, Py_buffer *bc)
{
    const int *ic = (const int *)bi->buf;
    if (bi->len < 7 * (Py_ssize_t)sizeof(int)) {
        PyErr_SetString(PyExc_ValueError, "ictx: too short");
        return 0;
    }
    d->nb = ic[0]; d->s = ic[1]; d->k = ic[2]; d->nne = ic[3];
    d->ldab = ic[4]; d->kl = ic[5]; d->ku = ic[6];
    d->w_index = ic + 7;
    d->ns = d->nb + 2;
    d->ntot = d->k * d->nne;
    const int nb = d->nb, s = d->s, k = d->k;
    if (nb < 1 || s < 1 || k < 1 || d->nne < d->ns || d->kl < 0 || d->ku < 0 ||
        d->ldab != 2 * d->kl + d->ku + 1 || s > 15) {
        PyErr_SetString(PyExc_ValueError, "ictx: inconsistent sizes");
        return 0;
    }
    const Py_ssize_t nctx = 9 * (Py_ssize_t)nb - 1 + 4 * (Py_ssize_t)k * s + d->ns;
    if (!need(bi, (7 + (Py_ssize_t)nb) * (Py_ssize_t)sizeof(int), "ictx") ||
        !need(bc, nctx * 8, "ctx"))
        return 0;
    for (int b = 0; b < nb; b++)
        if (d->w_index[b] < 2 || d->w_index[b] >= d->nne) {
            PyErr_SetString(PyExc_ValueError, "ictx: w_index out of range");
            return 0;
        }
    const double *c = (const double *)bc->buf;
    chain *ch = &d->ch;
    ch->Lb = c; ch->al = c + nb; ch->be_re = ch->al + nb; ch->be_im = ch->be_re + nb;
    ch->dw_re = ch->be_im + nb; ch->dw_im = ch->dw_re + nb; ch->dww = ch->dw_im + nb;
    ch->mag = ch->dww + nb; ch->kap = ch->mag + nb;
    d->Ti_re = ch->kap + (nb - 1); d->Ti_im = d->Ti_re + k * s;
    d->T_re = d->Ti_im + k * s; d->T_im = d->T_re + s * k;
    d->sc = d->T_im + s * k;
    return 1;
}

/* the basis (cc, ss, cs, s, c) of every body at angles th, and with deriv
 * its derivative in th; out[j*nb + b] */
static void basis(int nb, const double *th, double *out, double *dout)
{
    for (int b = 0; b < nb; b++) {
        double c = cos(th[b]), s = sin(th[b]);
        out[b] = c * c; out[nb + b] = s * s; out[2 * nb + b] = c * s;
        out[3 * nb + b] = s; out[4 * nb + b] = c;
        if (dout) {
            dout[b] = -2 * c * s; dout[nb + b] = 2 * c * s; dout[2 * nb + b] = c * c - s * s;
            dout[3 * nb + b] = c; dout[4 * nb + b] = -s;
        }
    }
}

/* the value of angle-dependent entry i over a basis (ChainModel._table) */
static inline double entry(const stepc *t, int nb, int i, const double *bas)
{
    const double *cf = t->coef + (size_t)t->kr[i] * 5 * nb;
    const int b = t->bv[i];
    double v = 0.0;
    for (int j = 0; j < 5; j++) v += cf[j * nb + b] * bas[j * nb + b];
    return v;
}

/* the applied torques on the bodies (ChainModel.torques): magnetic
 * (forces.magnetic_torque, eqs. 6-7) and springs (forces.spring_torques, eq. 2) */
static void torques(const dims *d, const double *th, cplx B, double *tq)
{
    const int nb = d->nb;
    const chain *c = &d->ch;
    for (int b = 0; b < nb; b++)
        tq[b] = c->mag[b] * (cos(th[b]) * cimag(B) - sin(th[b]) * creal(B));
    for (int b = 0; b < nb - 1; b++) {
        double kd = c->kap[b] * (th[b + 1] - th[b]);
        tq[b] += kd;
        tq[b + 1] -= kd;
    }
}

/* A field B(x) = B0 + G x that varies linearly in space (fields.LinearGradient,
 * B0 its value at the origin): the generalised forces of
 * ChainModel.spatial_forces.  Each magnetic segment i, moment m_i e_i, feels
 * B_i at its midpoint p_i: the torque m_i e_i x B_i on its body and the
 * force F_i = G m_i e_i (grad(m.B), G symmetric), whose generalised force
 * is F_i on (x_1, y_1) and F_i . dp_i/dtheta_k on each body angle (virtual
 * work: d p_i / d theta_k = c_ik n_k, c_ik = the length of body k for the
 * bodies before segment i's, its offset in its body plus half its length for
 * its own).  The segment table spc (float64): nseg, G00, G01, G10, G11, L
 * (m per internal length), then per segment body, length, offset (internal
 * lengths), m / (Z L^3) and m / (Z L^2) (torque and force in internal units). */
typedef struct {
    int nseg;
    double G[4], L;
    const double *seg;
} spatial;

static int read_spatial(spatial *sp, const dims *d, Py_buffer *b)
{
    const double *c = (const double *)b->buf;
    sp->nseg = 0;
    if (b->len == 0) return 1;
    if (b->len < 6 * 8 || c[0] < 1 || c[0] > 1e6 || b->len != (Py_ssize_t)(6 + 5 * (Py_ssize_t)c[0]) * 8) {
        PyErr_SetString(PyExc_ValueError, "spc: inconsistent sizes");
        return 0;
    }
    sp->nseg = (int)c[0];
    for (int j = 0; j < 4; j++) sp->G[j] = c[1 + j];
    sp->L = c[5];
    sp->seg = c + 6;
    for (int i = 0; i < sp->nseg; i++) {
        double bb = sp->seg[5 * i];
        if (!(bb >= 0 && bb < d->nb) || (i > 0 && bb < sp->seg[5 * (i - 1)])) {
            PyErr_SetString(PyExc_ValueError, "spc: segment bodies out of range or order");
            return 0;
        }
    }
    return 1;
}

/* force (2) and torques (nb) of the field at state q (internal units: a
 * force in Z L^2 times an internal length is a torque in Z L^3); acc: 2 nb
 * scratch (the force on each body) */
static void spatial_loads(const dims *d, const spatial *sp, const double *q, cplx B0,
                          double *force, double *tq, double *acc)
{
    const int nb = d->nb;
    const double *th = q + 2, *G = sp->G;
    double *bfx = acc, *bfy = acc + nb;
    double px = q[0], py = q[1];              /* the current segment's first end */
    double fx = 0.0, fy = 0.0;
    for (int b = 0; b < nb; b++) { tq[b] = 0.0; bfx[b] = 0.0; bfy[b] = 0.0; }
    for (int i = 0; i < sp->nseg; i++) {
        const double *sg = sp->seg + 5 * i;
        const int b = (int)sg[0];
        const double l = sg[1], off = sg[2], mt = sg[3], mf = sg[4];
        const double c = cos(th[b]), s = sin(th[b]);
        const double mx = px + 0.5 * l * c, my = py + 0.5 * l * s;     /* midpoint */
        const double Bx = creal(B0) + sp->L * (G[0] * mx + G[1] * my);
        const double By = cimag(B0) + sp->L * (G[2] * mx + G[3] * my);
        tq[b] += mt * (c * By - s * Bx);                                /* e x B */
        const double Fx = mf * (G[0] * c + G[2] * s);                   /* G^T m */
        const double Fy = mf * (G[1] * c + G[3] * s);
        fx += Fx; fy += Fy;
        tq[b] += (off + 0.5 * l) * (-s * Fx + c * Fy);   /* its own body's lever */
        bfx[b] += Fx; bfy[b] += Fy;
        px += l * c; py += l * s;
    }
    force[0] = fx; force[1] = fy;
    /* the bodies after k pull body k's angle by Lb_k n_k . (their force) */
    double ax = 0.0, ay = 0.0;
    for (int k = nb - 1; k >= 0; k--) {
        tq[k] += d->ch.Lb[k] * (-sin(th[k]) * ax + cos(th[k]) * ay);
        ax += bfx[k]; ay += bfy[k];
    }
}

/* the springs' torques on the bodies (eq. 2), added to tq */
static void add_springs(const dims *d, const double *th, double *tq)
{
    for (int b = 0; b < d->nb - 1; b++) {
        double kd = d->ch.kap[b] * (th[b + 1] - th[b]);
        tq[b] += kd;
        tq[b + 1] -= kd;
    }
}

/* A0 at angles th (ChainModel._assemble) into ab (ldab*n, real), and the
 * solution u of A0 u = (0, 0, torques at B) (ChainModel._gbsv); lu, piv,
 * bas: scratch.  Returns 0, or the gbtrf info of a singular matrix. */
static int setup_solve(const dims *d, const stepc *t, const double *th, cplx B,
                       double *ab, double *lu, int *piv, double *bas, double *u)
{
    const int nb = d->nb, n = t->n, size = d->ldab * n;
    memcpy(ab, t->tmpl, (size_t)size * sizeof(double));
    basis(nb, th, bas, NULL);
    for (int i = 0; i < t->nvary; i++) ab[t->fv[i]] = entry(t, nb, i, bas);
    memcpy(lu, ab, (size_t)size * sizeof(double));
    int info = band_factor_d(n, d->kl, d->ku, d->ldab, lu, piv);
    if (info) return info;
    double *tq = bas;                   /* (the basis is no longer needed) */
    torques(d, th, B, tq);
    memset(u, 0, (size_t)n * sizeof(double));
    for (int b = 0; b < nb; b++) u[d->w_index[b]] = tq[b];
    band_solve_d(n, d->kl, d->ku, d->ldab, lu, piv, u);
    return 0;
}

/* the uniform field the Newton matrix is taken in (RadauCore._matrix_field):
 * B itself, or in a field that varies in space B0 + G x at the first end */
static cplx matrix_field(const spatial *sp, cplx B0, const double *q)
{
    if (!sp->nseg) return B0;
    const double *G = sp->G;
    return B0 + sp->L * (G[0] * q[0] + G[1] * q[1]) + I * sp->L * (G[2] * q[0] + G[3] * q[1]);
}

/* the velocity g at q in a field that varies in space (ChainModel.
 * velocity_spatial), with the factors lu, piv of the Newton-Euler matrix at
 * q (setup_solve); ld: 3 nb + 2 scratch */
static void spatial_velocity(const dims *d, const spatial *sp, const double *q, cplx B0,
                             const double *lu, const int *piv, double *ld, double *u,
                             double *g)
{
    const int nb = d->nb, n = d->nne;
    double *tq = ld + 2;
    spatial_loads(d, sp, q, B0, ld, tq, ld + 2 + nb);
    add_springs(d, q + 2, tq);
    /* the Newton-Euler system for these loads (u: n scratch) */
    memset(u, 0, (size_t)n * sizeof(double));
    u[0] = ld[0]; u[1] = ld[1];
    for (int b = 0; b < nb; b++) u[d->w_index[b]] = tq[b];
    band_solve_d(n, d->kl, d->ku, d->ldab, lu, piv, u);
    g[0] = u[0]; g[1] = u[1];
    for (int b = 0; b < nb; b++) g[2 + b] = u[d->w_index[b]];
}

/* C0 (ChainModel._shape_jacobian) at angles th, solution u, field B */
static void shape_jacobian(const dims *d, const stepc *t, const double *th, cplx B,
                           const double *u, double *C0, double *bas, double *g)
{
    const int nb = d->nb, n = t->n;
    memset(C0, 0, (size_t)d->ldab * n * sizeof(double));
    double *dbas = bas + 5 * nb;
    basis(nb, th, bas, dbas);
    memset(g, 0, (size_t)n * sizeof(double));
    for (int i = 0; i < t->nvary; i++) g[t->rv[i]] += entry(t, nb, i, dbas) * u[t->cv[i]];
    for (int r = 0; r < n; r++) C0[t->dcol[r]] = g[r];
    for (int b = 0; b < nb; b++) {
        double jd = -d->ch.mag[b] * (sin(th[b]) * cimag(B) + cos(th[b]) * creal(B)) + t->kdiag[b];
        C0[t->dpos[b]] -= jd;
    }
    for (int b = 0; b < nb - 1; b++) {
        C0[t->lpos[b]] -= d->ch.kap[b];
        C0[t->upos[b]] -= d->ch.kap[b];
    }
}

/* The factored shifted systems of one step: block 0 (the real eigenvalue
 * of A) in real arithmetic, the k - 1 complex ones each on its own; with the
 * reciprocals of U's diagonals. */
typedef struct {
    double *d0, *i0;
    int *p0, *pz;
    cplx *z, *iz;
} factors;

/* one Newton iteration (newton_iteration's arithmetic, the real block in
 * real numbers); returns the scaled RMS of hA dK */
static double iterate(const dims *d, const spatial *sp, double *Q, double *K,
                      const cplx *Bc, const double *hA, const factors *f, cplx *rhs,
                      double *x0, cplx *e, cplx *C, double *r, double *dK, double *ld)
{
    const int nb = d->nb, s = d->s, k = d->k, n = d->nne, ns = d->ns;
    const int size = d->ldab * n;
    for (int i = 0; i < s; i++) {
        double *ri = r + i * ns;
        if (!sp->nseg) {
            stage_residual(nb, &d->ch, Q + i * ns, K + i * ns, 1, Bc[i], e, C, ri);
            continue;
        }
        /* ChainModel.residual_spatial: the drag, minus the field's and the
           springs' generalised forces (ld: force, torques, 2 nb scratch) */
        stage_residual(nb, &d->ch, Q + i * ns, K + i * ns, 0, 0.0, e, C, ri);
        spatial_loads(d, sp, Q + i * ns, Bc[i], ld, ld + 2, ld + 2 + nb);
        add_springs(d, Q + i * ns + 2, ld + 2);
        ri[0] -= ld[0]; ri[1] -= ld[1];
        for (int b = 0; b < nb; b++) ri[2 + b] -= ld[2 + b];
    }
    memset(x0, 0, (size_t)n * sizeof(double));
    for (int m = 0; m < ns; m++) {
        double z = 0.0;
        for (int i = 0; i < s; i++) z += d->Ti_re[i] * r[i * ns + m];
        x0[row_of(d, m)] = z;
    }
    band_solve_dr(n, d->kl, d->ku, d->ldab, f->d0, f->p0, f->i0, x0);
    memset(rhs, 0, (size_t)(k - 1) * n * sizeof(cplx));
    for (int j = 1; j < k; j++) {
        cplx *x = rhs + (size_t)(j - 1) * n;
        for (int m = 0; m < ns; m++) {
            cplx z = 0.0;
            for (int i = 0; i < s; i++)
                z += (d->Ti_re[j * s + i] + I * d->Ti_im[j * s + i]) * r[i * ns + m];
            x[row_of(d, m)] = z;
        }
        band_solve_zr(n, d->kl, d->ku, d->ldab, f->z + (size_t)(j - 1) * size,
                      f->pz + (size_t)(j - 1) * n, f->iz + (size_t)(j - 1) * n, x);
    }
    for (int i = 0; i < s; i++)
        for (int m = 0; m < ns; m++) {
            const int row = row_of(d, m);
            double dk = d->T_re[i * k] * x0[row];
            for (int j = 1; j < k; j++) {
                cplx z = rhs[(size_t)(j - 1) * n + row];
                dk += d->T_re[i * k + j] * creal(z) - d->T_im[i * k + j] * cimag(z);
            }
            dK[i * ns + m] = dk;
            K[i * ns + m] += dk;
        }
    double ss = 0.0;
    for (int i = 0; i < s; i++)
        for (int m = 0; m < ns; m++) {
            double dq = 0.0;
            for (int j = 0; j < s; j++) dq += hA[i * s + j] * dK[j * ns + m];
            Q[i * ns + m] += dq;
            double z = dq / d->sc[m];
            ss += z * z;
        }
    return sqrt(ss / ((double)s * ns));
}

/* (A0 + z_0 C0)^-1 R(q) v: the estimate's filter (filtered_drag), on the
 * real block */
static void filter(const dims *d, const double *q, const double *v, const factors *f,
                   double *x0, cplx *e, cplx *C, double *r, double *out)
{
    const int nb = d->nb, ns = d->ns, n = d->nne;
    stage_residual(nb, &d->ch, q, v, 0, 0.0, e, C, r);
    memset(x0, 0, (size_t)n * sizeof(double));
    for (int m = 0; m < ns; m++) x0[row_of(d, m)] = r[m];
    band_solve_dr(n, d->kl, d->ku, d->ldab, f->d0, f->p0, f->i0, x0);
    for (int m = 0; m < ns; m++) out[m] = x0[row_of(d, m)];
}

static double scaled(const dims *d, const double *x)
{
    double ss = 0.0;
    for (int m = 0; m < d->ns; m++) { double z = x[m] / d->sc[m]; ss += z * z; }
    return sqrt(ss / d->ns);
}

/* flags of radau_attempt */
#define HAVE_G 1        /* g holds the velocity at (t, y) */
#define RESTART 2       /* no previous polynomial: Newton matrix at y */
#define ESTIMATE 4      /* compute the error estimate */

static PyObject *radau_attempt(PyObject *self, PyObject *args)
{
    Py_buffer bi, bc, bs, bd, by, bb, bp, bg, bk, bq, bx;
    double h, ratio, eta;
    Py_complex B0c;
    int flags, max_newton;
    if (!PyArg_ParseTuple(args, "y*y*y*y*y*dy*Dy*dw*idiw*w*y*", &bi, &bc, &bs, &bd, &by, &h,
                          &bb, &B0c, &bp, &ratio, &bg, &flags, &eta, &max_newton, &bk, &bq,
                          &bx))
        return NULL;
    PyObject *result = NULL;
    void *work = NULL;
    dims d;
    stepc t;
    spatial sp;
    if (!read_core(&d, &bi, &bc) || !read_step(&t, &d, &bs, &bd) || !read_spatial(&sp, &d, &bx))
        goto done;
    const int nb = d.nb, s = d.s, k = d.k, n = d.nne, ns = d.ns;
    const int ldab = d.ldab, size = ldab * n;
    const int restart = flags & RESTART;
    if (!need(&by, (Py_ssize_t)ns * 8, "y") ||
        !need(&bb, (Py_ssize_t)(s + 1) * 16, "Bs") ||
        !need(&bp, restart ? bp.len : (Py_ssize_t)(s + 1) * ns * 8, "prev") ||
        !need(&bg, (Py_ssize_t)ns * 8, "g") ||
        !need(&bk, (Py_ssize_t)s * ns * 8, "K") ||
        !need(&bq, (Py_ssize_t)s * ns * 8, "Q"))
        goto done;
    if (!(h > 0) || max_newton < 1 || max_newton > 64) {
        PyErr_SetString(PyExc_ValueError, "h or max_newton out of range");
        goto done;
    }
    const double *y = (const double *)by.buf;
    const cplx *Bs = (const cplx *)bb.buf;       /* stages, then the midpoint */
    const cplx B0 = B0c.real + I * B0c.imag;
    double *g = (double *)bg.buf, *K = (double *)bk.buf, *Q = (double *)bq.buf;

    /* scratch */
    size_t nd = 5 * (size_t)size + 10 * nb + 4 * (size_t)n + 4 * (size_t)s * ns + 4 * ns +
                (size_t)s * s + (size_t)(s + 1) * ns + 3 * (size_t)nb + 2;
    size_t nz = (size_t)(k - 1) * (size + 2 * (size_t)n) + 2 * nb;
    size_t ni = (size_t)k * n + n;
    work = malloc(nz * sizeof(cplx) + nd * sizeof(double) + ni * sizeof(int));
    if (!work) {
        PyErr_NoMemory();
        goto done;
    }
    factors f;
    f.z = (cplx *)work;
    f.iz = f.z + (size_t)(k - 1) * size;
    cplx *rhs = f.iz + (size_t)(k - 1) * n, *e = rhs + (size_t)(k - 1) * n, *C = e + nb;
    double *A0 = (double *)(C + nb), *C0 = A0 + size, *dlu = C0 + size, *bas = dlu + size;
    f.d0 = bas + 10 * nb;
    f.i0 = f.d0 + size;
    double *u = f.i0 + n, *gw = u + n, *x0 = gw + n, *r = x0 + n, *dK = r + (size_t)s * ns;
    double *yJ = dK + (size_t)s * ns, *err = yJ + ns, *tmp = err + ns, *g1 = tmp + ns;
    double *hA = g1 + ns;                          /* then P, (s + 1) ns */
    double *ld = hA + (size_t)s * s + (size_t)(s + 1) * ns;   /* loads, 3 nb + 2 */
    f.p0 = (int *)(ld + 3 * (size_t)nb + 2);
    f.pz = f.p0 + n;
    int *dpiv = f.pz + (size_t)(k - 1) * n;
    int status = 0, nit = 0, info = 0, nsolve = 0;
    double en = 0.0;

    /* the velocity at (t, y), if not given */
    if (!(flags & HAVE_G) || restart) {
        info = setup_solve(&d, &t, y + 2, matrix_field(&sp, B0, y), A0, dlu, dpiv, bas, u);
        nsolve++;
        if (info) { status = 2; goto out; }
        if (sp.nseg)
            spatial_velocity(&d, &sp, y, B0, dlu, dpiv, ld, gw, g);
        else {
            g[0] = u[0]; g[1] = u[1];
            for (int b = 0; b < nb; b++) g[2 + b] = u[d.w_index[b]];
        }
    }
    /* the stage guesses and the state of the Newton matrix */
    cplx Bj;
    if (restart) {
        for (int i = 0; i < s; i++) memcpy(K + i * ns, g, (size_t)ns * sizeof(double));
        memcpy(yJ, y, (size_t)ns * sizeof(double));
        Bj = matrix_field(&sp, B0, y);    /* and A0, u are at (y, Bj) already */
    } else {
        const double *prev = (const double *)bp.buf;
        double *P = hA + (size_t)s * s;
        for (int a = 0; a <= s; a++) {           /* at tau = 1 + cmid_a ratio */
            double tau = 1.0 + t.cmid[a] * ratio, w[16], pw = 1.0, pows[16];
            for (int p = 0; p <= s; p++) { pows[p] = pw; pw *= tau; }
            for (int nn = 0; nn <= s; nn++) {
                double acc = 0.0;
                for (int p = 0; p <= s; p++) acc += pows[p] * t.dcoef[p * (s + 1) + nn];
                w[nn] = acc;
            }
            for (int m = 0; m < ns; m++) {
                double acc = 0.0;
                for (int nn = 0; nn <= s; nn++) acc += w[nn] * prev[nn * ns + m];
                P[a * ns + m] = acc;
            }
        }
        for (int i = 0; i < s; i++)
            for (int m = 0; m < ns; m++) {
                double acc = 0.0;
                for (int j = 0; j < s; j++) acc += t.Ainv[i * s + j] * (P[j * ns + m] - y[m]);
                K[i * ns + m] = acc / h;
            }
        memcpy(yJ, P + s * ns, (size_t)ns * sizeof(double));
        Bj = matrix_field(&sp, Bs[s], yJ);
        info = setup_solve(&d, &t, yJ + 2, Bj, A0, dlu, dpiv, bas, u);
        nsolve++;
        if (info) { status = 2; goto out; }
    }
    shape_jacobian(&d, &t, yJ + 2, Bj, u, C0, bas, gw);
    /* the shifted systems: the real one, then each complex one */
    {
        const double z0 = h * t.sre[0];
        for (int q = 0; q < size; q++) f.d0[q] = A0[q] + z0 * C0[q];
        info = band_factor_d(n, d.kl, d.ku, ldab, f.d0, f.p0);
        if (info) { status = 2; goto out; }
        band_invdiag_d(n, d.kl, d.ku, ldab, f.d0, f.i0);
    }
    for (int j = 1; j < k; j++) {
        cplx z = h * (t.sre[j] + I * t.sim[j]);
        cplx *blk = f.z + (size_t)(j - 1) * size;
        for (int q = 0; q < size; q++) blk[q] = A0[q] + z * C0[q];
        info = band_factor_z(n, d.kl, d.ku, ldab, blk, f.pz + (size_t)(j - 1) * n);
        if (info) { status = 2; goto out; }
        band_invdiag_z(n, d.kl, d.ku, ldab, blk, f.iz + (size_t)(j - 1) * n);
    }

    /* simplified Newton (RadauCore._newton) */
    for (int i = 0; i < s * s; i++) hA[i] = h * t.A[i];
    for (int i = 0; i < s; i++)
        for (int m = 0; m < ns; m++) {
            double acc = y[m];
            for (int j = 0; j < s; j++) acc += hA[i * s + j] * K[j * ns + m];
            Q[i * ns + m] = acc;
        }
    double dns[64], et = pow(eta > 1e-10 ? eta : 1e-10, 0.8);
    int ok = 0;
    for (int it = 0; it < max_newton; it++) {
        double dn = iterate(&d, &sp, Q, K, Bs, hA, &f, rhs, x0, e, C, r, dK, ld);
        nit = it + 1;
        if (!isfinite(dn)) break;
        dns[it] = dn;
        if (it >= 1) {
            double th = it == 1 ? dn / dns[it - 1] : sqrt(dn / dns[it - 2]);
            if (th >= 0.9 || dn / dns[it - 1] > 2.0) break;
            et = th / (1.0 - th);
            if (it >= 2 && pow(th, max_newton - 1 - it) * et * dn > t.kappa) break;
        }
        if (dn <= t.kappa && (it >= 1 || dn <= 1e-3 * t.kappa) && et * dn <= t.kappa) {
            ok = 1;
            eta = et;
            break;
        }
    }
    if (!ok) { status = 1; goto out; }
    if (flags & ESTIMATE) {
        /* RadauCore._estimate */
        for (int pass = 0; pass < 2; pass++) {
            const double *gg = pass == 0 ? g : g1;
            for (int m = 0; m < ns; m++) {
                double acc = 0.0;
                for (int i = 0; i < s; i++) acc += t.e[i] * K[i * ns + m];
                tmp[m] = (h * t.gamma0) * gg[m] + h * acc;
            }
            filter(&d, yJ, tmp, &f, x0, e, C, r, err);
            en = scaled(&d, err);
            if (!(en > 1.0 && restart) || pass == 1) break;
            /* RADAU5's second estimate after a restart: f at y0 + err */
            for (int m = 0; m < ns; m++) tmp[m] = y[m] + err[m];
            info = setup_solve(&d, &t, tmp + 2, matrix_field(&sp, B0, tmp), A0, dlu, dpiv,
                               bas, u);
            nsolve++;
            if (info) { en = INFINITY; break; }
            if (sp.nseg)
                spatial_velocity(&d, &sp, tmp, B0, dlu, dpiv, ld, gw, g1);
            else {
                g1[0] = u[0]; g1[1] = u[1];
                for (int b = 0; b < nb; b++) g1[2 + b] = u[d.w_index[b]];
            }
        }
        if (!isfinite(en)) en = 1e10;
    }
out:
    result = Py_BuildValue("(ididi)", status, en, nit, eta, nsolve);
done:
    free(work);
    PyBuffer_Release(&bi); PyBuffer_Release(&bc); PyBuffer_Release(&bs);
    PyBuffer_Release(&bd); PyBuffer_Release(&by); PyBuffer_Release(&bb);
    PyBuffer_Release(&bp); PyBuffer_Release(&bg); PyBuffer_Release(&bk);
    PyBuffer_Release(&bq); PyBuffer_Release(&bx);
    return result;
}

static PyMethodDef methods[] = {
    {"newton_iteration", newton_iteration, METH_VARARGS,
     "newton_iteration(ictx, ctx, Q, K, Bc, hA, lu, piv) -> scaled RMS of dQ.\n"
     "One simplified-Newton iteration of the Radau IIA core; Q and K are\n"
     "updated in place (see the module source for the layout)."},
    {"filtered_drag", filtered_drag, METH_VARARGS,
     "filtered_drag(ictx, ctx, q, v, lu, piv, out): out = Re (A0 + z_0 C0)^-1 R(q) v,\n"
     "the filter of the Radau error estimate."},
    {"radau_attempt", radau_attempt, METH_VARARGS,
     "radau_attempt(ictx, ctx, sint, sdbl, y, h, Bs, B0, prev, ratio, g, flags, eta,\n"
     "max_newton, K, Q, spc) -> (status, en, newton_iterations, eta, velocity_solves).\n"
     "One attempted Radau IIA step (see the module source); status 0 converged,\n"
     "1 Newton failed, 2 a singular matrix.  g, K and Q are written."},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_kernel",
                                    "Compiled Newton iteration of the Radau IIA core.",
                                    -1, methods};

PyMODINIT_FUNC PyInit__kernel(void) { return PyModule_Create(&module); }
