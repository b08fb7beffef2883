/*
 * _kernel: one simplified-Newton iteration of the Radau IIA core, in C.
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
        cplx eb = cexp(I * th[b]);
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

static PyMethodDef methods[] = {
    {"newton_iteration", newton_iteration, METH_VARARGS,
     "newton_iteration(ictx, ctx, Q, K, Bc, hA, lu, piv) -> scaled RMS of dQ.\n"
     "One simplified-Newton iteration of the Radau IIA core; Q and K are\n"
     "updated in place (see the module source for the layout)."},
    {"filtered_drag", filtered_drag, METH_VARARGS,
     "filtered_drag(ictx, ctx, q, v, lu, piv, out): out = Re (A0 + z_0 C0)^-1 R(q) v,\n"
     "the filter of the Radau error estimate."},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_kernel",
                                    "Compiled Newton iteration of the Radau IIA core.",
                                    -1, methods};

PyMODINIT_FUNC PyInit__kernel(void) { return PyModule_Create(&module); }
