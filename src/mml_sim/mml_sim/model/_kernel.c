/*
 * _kernel: the Radau IIA core's arithmetic in C -- one whole attempted step
 * (radau_attempt, further down: what RadauCore uses); the regularised
 * Stokeslet mobility (stokeslet_matrix); the 3D chain's velocities and
 * Newton Jacobian (chain3d), and in a step's local chart (chain3d_chart).
 *
 * What it computes is defined by the numpy attempt in chain.py / radau.py,
 * which stays the reference (and the fallback when this module is not
 * built, or for a law the kernel has no form of); the tests check that both
 * agree to rounding.  It exists because at the paper's N = 10 a Newton
 * iteration is ~45 small numpy operations, and their call overhead, not the
 * arithmetic, is what a Radau step costs.
 *
 * One iteration (RadauCore._newton), for s stages, nb bodies, ns = nb + 2
 * state components and k decoupled shifted systems:
 *   r_i   = R(Q_i) K_i - f(Q_i, B_i)        the collocation residual, eq. 8
 *                                            (ChainModel.residual_c)
 *   z_j   = -(T^-1 r)_j                      eigen-split of A (Tinv negated)
 *   dz_j  = (A0 + h lambda_j C0)^-1 z_j      banded LU (ChainModel.
 *                                            solve_shifted)
 *   dK    = T dz  (a complex pair counts as 2 Re)
 *   K += dK,  Q += (h A) dK,  returns the scaled RMS of (h A) dK.
 *
 * Planar vectors are complex numbers x + i y, as in ChainModel.residual_c:
 * e_b = exp(i theta_b) is body b's axis, n_b = i e_b its normal.
 *
 * The chain's constants (all C-contiguous buffers, float64 unless said;
 * sizes checked):
 *   ictx  int32: nb, s, k, n_ne (Newton-Euler unknowns per system), ldab,
 *                kl, ku, then w_index[nb] (row of body b's torque equation)
 *   ctx   model and method constants, in this order:
 *         Lb[nb], al[nb], be_re[nb], be_im[nb], dw_re[nb], dw_im[nb],
 *         dww[nb], mag[nb], kap[nb-1],
 *         Tinv_re[k*s], Tinv_im[k*s], T_re[s*k], T_im[s*k], sc[ns]
 * (the step's own arguments: at radau_attempt).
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
    const int *w_index;
    chain ch;
    const double *Ti_re, *Ti_im, *T_re, *T_im, *sc;
} dims;

/* the Newton-Euler row of state component m: the two forces, then torques */
static inline int row_of(const dims *d, int m) { return m < 2 ? m : d->w_index[m - 2]; }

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
 *   Newton      RadauCore._newton with RadauCore._iterate's arithmetic;
 *   estimate    RadauCore._estimate with RadauCore._filter.
 * The step-size control stays in Python (RadauCore.step_to), so one call is
 * one attempt and both paths share every decision.  The field is uniform,
 * or linear in space (spc, read_spatial: then the stage residuals and the
 * velocities take each segment's field and gradient force, and the Newton
 * matrix the field at the first end, as RadauCore._matrix_field).  The drag
 * is each body's constant resistance (ctx), or the side wall's, evaluated at
 * every state where the step needs it (dlt, read_drag: the Newton matrix
 * freezes it at its own state, as ChainModel.newton_setup); further loads
 * (frc) enter wherever the magnetic and spring torques do.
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

/* ------------------------------------------------------------------------
 * A drag that depends on position, and further loads (beyond the paper).
 *
 * The side wall (forces.SideWall): the resistance density at each of a
 * segment's three Gauss points depends on the point's distance d to the wall
 * y = wall_y (side +1: the fluid at y > wall_y).
 *   tail points  the paper's xi, eta scaled by the whole tail's wall factors
 *                (walls.FilamentTable: cubic Hermite in ln d over a table, 1
 *                beyond its last node): K = f_t xi e e^T +
 *                eta (f_n n_x^2 + f_w n_y^2) n n^T, n the segment's normal;
 *   head points  a sphere's factors parallel to the wall (walls.
 *                sphere_parallel: lubrication joined to Faxen's series) and
 *                towards it (walls.sphere_normal: Brenner's series):
 *                K = xi diag(f_par, f_nor).
 * The quadrature into each body's body-frame resistance about its first end
 * is forces.body_resistance (eqs. 3-5); the constants from it are
 * ChainModel._drag_constants.  A point too close to the wall is an error
 * (status 3), as SideWall.tensor raises.
 *
 * The loads (forces.HeadForce, forces.UniformFlow): a constant force F at
 * the head's centre (lever l_0 / 2 on body 0's angle) and a uniform flow U,
 * whose load is each body's resistance applied to (U, 0) in its frame, taken
 * to the generalised coordinates by virtual work (UniformFlow.generalised).
 *
 * The drag table dlt (float64; empty: the constant drag of ctx):
 *   nseg, ntab, wall_y, side, a_tail, a_head (m), L (m per internal length),
 *   Z (the drag unit, N s m^-2), join_lo, join_hi (the gaps over the radius
 *   of walls.JOIN_GAPS), Gauss nodes[3] and weights[3] on [0, 1],
 *   x[ntab] (ln d), f[ntab*3], df[ntab*3] (slopes per unit ln d),
 *   then per segment: body, offset in its body (m), length (m), head (0/1),
 *   xi, eta.
 * The loads frc (float64; empty: none): Fx, Fy (internal force units), the
 * lever (internal length), Ux, Uy (internal lengths per second).
 * ------------------------------------------------------------------------ */
#define DLT_HEAD 16
typedef struct {
    int nseg, ntab;
    double wall_y, side, a, ahead, L, Z, jlo, jhi;
    const double *gn, *gw, *tx, *tf, *tdf, *seg;
    int loads;
    double F[2], lever, U[2];
} dragc;

static int read_drag(dragc *w, const dims *d, Py_buffer *bt, Py_buffer *bf)
{
    const double *c = (const double *)bt->buf;
    w->nseg = 0;
    w->loads = 0;
    if (bt->len) {
        if (bt->len < DLT_HEAD * 8 || !(c[0] >= 1 && c[0] <= 1e6) || !(c[1] >= 2 && c[1] <= 1e6) ||
            bt->len != (Py_ssize_t)(DLT_HEAD + 7 * (Py_ssize_t)c[1] + 6 * (Py_ssize_t)c[0]) * 8) {
            PyErr_SetString(PyExc_ValueError, "dlt: inconsistent sizes");
            return 0;
        }
        w->nseg = (int)c[0]; w->ntab = (int)c[1];
        w->wall_y = c[2]; w->side = c[3]; w->a = c[4]; w->ahead = c[5];
        w->L = c[6]; w->Z = c[7]; w->jlo = c[8]; w->jhi = c[9];
        w->gn = c + 10; w->gw = c + 13;
        w->tx = c + DLT_HEAD; w->tf = w->tx + w->ntab; w->tdf = w->tf + 3 * w->ntab;
        w->seg = w->tdf + 3 * w->ntab;
        if (!(w->side == 1.0 || w->side == -1.0) || !(w->a > 0) || !(w->ahead > 0) ||
            !(w->L > 0) || !(w->Z > 0) || !(w->jlo > 0 && w->jhi > w->jlo) ||
            !isfinite(w->wall_y)) {
            PyErr_SetString(PyExc_ValueError, "dlt: a constant out of range");
            return 0;
        }
        for (int i = 1; i < w->ntab; i++)
            if (!(w->tx[i] > w->tx[i - 1])) {
                PyErr_SetString(PyExc_ValueError, "dlt: the table's nodes must increase");
                return 0;
            }
        for (int i = 0; i < w->nseg; i++) {
            double bb = w->seg[6 * i];
            if (!(bb >= 0 && bb < d->nb) || (i > 0 && bb < w->seg[6 * (i - 1)])) {
                PyErr_SetString(PyExc_ValueError, "dlt: segment bodies out of range or order");
                return 0;
            }
        }
    }
    if (bf->len) {
        const double *f = (const double *)bf->buf;
        if (bf->len != 5 * 8) {
            PyErr_SetString(PyExc_ValueError, "frc: expected 5 float64");
            return 0;
        }
        w->loads = 1;
        w->F[0] = f[0]; w->F[1] = f[1]; w->lever = f[2]; w->U[0] = f[3]; w->U[1] = f[4];
    }
    return 1;
}

/* the tail's three factors at distance d (walls.FilamentTable.factors) */
static void tail_factors(const dragc *w, double d, double *f)
{
    const int n = w->ntab;
    const double *xs = w->tx;
    const double x = log(d);
    if (x > xs[n - 1]) { f[0] = f[1] = f[2] = 1.0; return; }
    const double xr = x < xs[0] ? xs[0] : x;
    int lo = 0, hi = n;                 /* the first node > xr */
    while (lo < hi) {
        int mid = (lo + hi) / 2;
        if (xs[mid] > xr) hi = mid; else lo = mid + 1;
    }
    int i = lo - 1;
    if (i < 0) i = 0;
    if (i > n - 2) i = n - 2;
    const double h = xs[i + 1] - xs[i], t = (x - xs[i]) / h, t2 = t * t, t3 = t2 * t;
    const double h00 = 2 * t3 - 3 * t2 + 1, h10 = t3 - 2 * t2 + t;
    const double h01 = -2 * t3 + 3 * t2, h11 = t3 - t2;
    for (int j = 0; j < 3; j++)
        f[j] = h00 * w->tf[3 * i + j] + h10 * h * w->tdf[3 * i + j] +
               h01 * w->tf[3 * (i + 1) + j] + h11 * h * w->tdf[3 * (i + 1) + j];
}

/* a sphere of radius a at centre distance d: walls.sphere_parallel (each
 * form evaluated only where its weight is not 0) */
static double sphere_par(const dragc *w, double a, double d)
{
    const double s = a / d, delta = 1.0 / s - 1.0;
    double wt = 1.0, near = 0.0, far = 0.0;
    if (delta < w->jhi) {
        double x = log(delta / w->jlo) / log(w->jhi / w->jlo);
        x = x < 0 ? 0.0 : x;
        wt = x * x * (3 - 2 * x);
        /* lubrication (walls.lubrication_parallel at radius 1, gap dn) */
        const double sn = 1.0 / (1.0 + delta), dn = 1.0 / sn - 1.0, li = -log(dn);
        near = 8.0 / 15.0 * li + 0.9588 + 64.0 / 375.0 * dn * li;
    }
    if (wt > 0) {
        /* Faxen's series (walls.faxen_parallel) */
        const double s2 = s * s, s3 = s2 * s, s4 = s3 * s, s5 = s4 * s;
        far = 1.0 / (1 - 9.0 / 16.0 * s + s3 / 8 - 45.0 / 256.0 * s4 - s5 / 16);
    }
    return (1 - wt) * near + wt * far;
}

/* the same towards the wall: Brenner's series (walls.brenner_normal),
 * alpha = arccosh(d / a), up to the same number of terms (a term past
 * exp(700) is 0: its ratio is 1 there; the sum stops once a term no longer
 * changes it).  The sinh of the multiples k alpha / 2 and k alpha come from
 * powers of exp(alpha / 2) and their reciprocals. */
static double sphere_nor(double a, double d)
{
    const double s = a / d, h = 1.0 / s, alpha = acosh(h);
    int nt = (int)ceil(20.0 / alpha) + 5;
    if (nt > 20000) nt = 20000;
    const double sa = sinh(alpha), s2a = sinh(2 * alpha), q = exp(0.5 * alpha);
    const double q2 = q * q, iq2 = 1.0 / q2;
    double qk = q * q2, iqk = 1.0 / qk;          /* q^k, q^-k, k = 2n + 1 */
    double sum = 0.0;
    for (int n = 1; n <= nt; n++) {
        const double k = 2.0 * n + 1.0;
        if (k * alpha >= 700) break;
        const double sh = 0.5 * (qk - iqk);                     /* sinh(k alpha / 2) */
        const double sk = 0.5 * (qk * qk - iqk * iqk);          /* sinh(k alpha) */
        const double num = 2 * sk + k * s2a;
        const double den = 4 * sh * sh - (k * sa) * (k * sa);
        const double term = (double)n * (n + 1) * (num - den) /
                            ((2.0 * n - 1) * (2.0 * n + 3) * den);
        sum += term;
        if (fabs(term) < 1e-17 * fabs(sum)) break;
        qk *= q2;
        iqk *= iq2;
    }
    return 4.0 / 3.0 * sa * sum;
}

/* each body's body-frame resistance at internal state q, internal units:
 * D[9 b + 3 i + j] (forces.body_resistance of SideWall); returns 1 when a
 * point is too close to the wall (nothing is defined then) */
static int wall_drag(const dims *d, const dragc *w, const double *q, double *D)
{
    const int nb = d->nb;
    memset(D, 0, (size_t)9 * nb * sizeof(double));
    double px = q[0] * w->L, py = q[1] * w->L;          /* the segment's start, m */
    for (int i = 0; i < w->nseg; i++) {
        const double *sg = w->seg + 6 * i;
        const int b = (int)sg[0], head = sg[3] != 0.0;
        const double off0 = sg[1], l = sg[2], xi = sg[4], eta = sg[5];
        const double c = cos(q[2 + b]), s = sin(q[2 + b]);
        double *Db = D + 9 * b;
        for (int g = 0; g < 3; g++) {
            const double sl = l * w->gn[g];
            const double dist = w->side * (py + sl * s - w->wall_y);
            /* the density in the body frame (e, n) */
            double kee, knn, ken;
            if (head) {
                /* xi diag(f_par, f_nor) in the world frame, turned */
                if (!(dist > 1.05 * w->ahead)) return 1;
                const double kx = xi * sphere_par(w, w->ahead, dist);
                const double ky = xi * sphere_nor(w->ahead, dist);
                kee = c * c * kx + s * s * ky;
                knn = s * s * kx + c * c * ky;
                ken = c * s * (ky - kx);
            } else {
                /* already diagonal in the body frame: along e and along n,
                   n = (-s, c) split along the wall and towards it */
                if (!(dist >= 2 * w->a)) return 1;
                double f[3];
                tail_factors(w, dist, f);
                kee = xi * f[0];
                knn = eta * (f[1] * s * s + f[2] * c * c);
                ken = 0.0;
            }
            /* the lever of the point about x_b */
            const double o = off0 + sl, wt = l * w->gw[g];
            Db[0] += wt * kee; Db[1] += wt * ken; Db[2] += wt * ken * o;
            Db[4] += wt * knn; Db[5] += wt * knn * o; Db[8] += wt * knn * o * o;
        }
        px += l * c;
        py += l * s;
    }
    const double f1 = w->Z * w->L, f2 = f1 * w->L, f3 = f2 * w->L;
    for (int b = 0; b < nb; b++) {
        double *Db = D + 9 * b;
        Db[0] /= f1; Db[1] /= f1; Db[4] /= f1;
        Db[2] /= f2; Db[5] /= f2; Db[8] /= f3;
        Db[3] = Db[1]; Db[6] = Db[2]; Db[7] = Db[5];
    }
    return 0;
}

/* the drag constants of ChainModel._drag_constants from body-frame
 * resistances D: cb = al, be_re, be_im, dw_re, dw_im, dww (nb each) and,
 * with coef, the assembly's five drag kinds over the basis (cc, ss, cs, s, c) */
static void set_drag(int nb, const double *D, double *cb, double *coef)
{
    for (int b = 0; b < nb; b++) {
        const double *Db = D + 9 * b;
        const double ee = Db[0], en = Db[1], ew = Db[2], nn = Db[4], nw = Db[5];
        cb[b] = (ee + nn) / 2; cb[nb + b] = (ee - nn) / 2; cb[2 * nb + b] = en;
        cb[3 * nb + b] = ew; cb[4 * nb + b] = nw; cb[5 * nb + b] = Db[8];
        if (!coef) continue;
        const double row[5][5] = {{ee, nn, -2 * en, 0, 0},      /* xx */
                                  {en, -en, ee - nn, 0, 0},     /* xy */
                                  {0, 0, 0, -nw, ew},           /* x-w */
                                  {nn, ee, 2 * en, 0, 0},       /* yy */
                                  {0, 0, 0, ew, nw}};           /* y-w */
        for (int kd = 0; kd < 5; kd++)
            for (int j = 0; j < 5; j++) coef[(kd * 5 + j) * nb + b] = row[kd][j];
    }
}

/* the chain with the drag constants cb (set_drag) */
static void chain_view(const dims *d, const double *cb, chain *cw)
{
    const int nb = d->nb;
    *cw = d->ch;
    cw->al = cb; cw->be_re = cb + nb; cw->be_im = cb + 2 * nb;
    cw->dw_re = cb + 3 * nb; cw->dw_im = cb + 4 * nb; cw->dww = cb + 5 * nb;
}

/* the chain at state q: the constant one, or the wall's drag there (D: 9 nb
 * scratch, cb: 6 nb); returns 1 when q touches the wall */
static int chain_at(const dims *d, const dragc *w, const double *q, double *D, double *cb,
                    double *coef, chain *cw)
{
    if (!w->nseg) { *cw = d->ch; return 0; }
    if (wall_drag(d, w, q, D)) return 1;
    set_drag(d->nb, D, cb, coef);
    chain_view(d, cb, cw);
    return 0;
}

/* the loads' generalised forces at q with the chain's drag c, added to
 * force (2) and tq (nb) */
static void add_loads(const dims *d, const dragc *w, const chain *c, const double *q,
                      double *force, double *tq)
{
    if (!w->loads) return;
    const int nb = d->nb;
    const double *th = q + 2;
    force[0] += w->F[0];
    force[1] += w->F[1];
    tq[0] += w->lever * (cos(th[0]) * w->F[1] - sin(th[0]) * w->F[0]);
    if (w->U[0] == 0.0 && w->U[1] == 0.0) return;
    double ax = 0.0, ay = 0.0;          /* the flow's force on the bodies after b */
    for (int b = nb - 1; b >= 0; b--) {
        const double cb = cos(th[b]), sb = sin(th[b]);
        const double ue = cb * w->U[0] + sb * w->U[1], un = -sb * w->U[0] + cb * w->U[1];
        const double ee = c->al[b] + c->be_re[b], nn = c->al[b] - c->be_re[b];
        const double en = c->be_im[b];
        const double Fe = ee * ue + en * un, Fn = en * ue + nn * un;
        const double T = c->dw_re[b] * ue + c->dw_im[b] * un;
        const double Fx = cb * Fe - sb * Fn, Fy = sb * Fe + cb * Fn;
        tq[b] += T + c->Lb[b] * (cb * ay - sb * ax);
        ax += Fx;
        ay += Fy;
    }
    force[0] += ax;
    force[1] += ay;
}

/* A0 at state q (ChainModel._assemble) into ab (ldab*n, real), and the
 * solution u of A0 u = the loads at q in the uniform field B (the magnetic
 * torque, the springs and any further loads: ChainModel._loads,
 * ChainModel._gbsv); lu, piv, bas: scratch.  The chain at q goes to cw (with
 * the wall: its constants in wk, the drag kinds of the assembly in coef,
 * which t->coef must be).  Returns 0, the gbtrf info of a singular matrix,
 * or -1 when q touches the wall. */
typedef struct {
    double *D, *cb, *coef;      /* the wall's scratch: 9 nb, 6 nb, 45 nb (or NULL) */
} wallwork;

static int setup_solve(const dims *d, const stepc *t, const dragc *w, const wallwork *wk,
                       const double *q, cplx B, double *ab, double *lu, int *piv,
                       double *bas, double *u, chain *cw)
{
    const int nb = d->nb, n = t->n, size = d->ldab * n;
    const double *th = q + 2;
    if (chain_at(d, w, q, wk->D, wk->cb, wk->coef, cw)) return -1;
    memcpy(ab, t->tmpl, (size_t)size * sizeof(double));
    basis(nb, th, bas, NULL);
    for (int i = 0; i < t->nvary; i++) ab[t->fv[i]] = entry(t, nb, i, bas);
    if (w->nseg)
        for (int b = 0; b < nb; b++) ab[t->dpos[b]] = cw->dww[b];
    memcpy(lu, ab, (size_t)size * sizeof(double));
    int info = band_factor_d(n, d->kl, d->ku, d->ldab, lu, piv);
    if (info) return info;
    double *tq = bas;                   /* (the basis is no longer needed) */
    torques(d, th, B, tq);
    memset(u, 0, (size_t)n * sizeof(double));
    add_loads(d, w, cw, q, u, tq);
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
 * q and the chain there cw (setup_solve); ld: 3 nb + 2 scratch */
static void spatial_velocity(const dims *d, const spatial *sp, const dragc *w,
                             const chain *cw, const double *q, cplx B0, const double *lu,
                             const int *piv, double *ld, double *u, double *g)
{
    const int nb = d->nb, n = d->nne;
    double *tq = ld + 2;
    spatial_loads(d, sp, q, B0, ld, tq, ld + 2 + nb);
    add_springs(d, q + 2, tq);
    add_loads(d, w, cw, q, ld, tq);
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

/* one Newton iteration (RadauCore._iterate's arithmetic, the real block in
 * real numbers); returns the scaled RMS of hA dK, or -1 when a stage
 * touches the wall.  ld: 3 nb + 2 scratch, lf: nb + 2, wk: the wall's. */
static double iterate(const dims *d, const spatial *sp, const dragc *w, const wallwork *wk,
                      double *Q, double *K, const cplx *Bc, const double *hA,
                      const factors *f, cplx *rhs, double *x0, cplx *e, cplx *C, double *r,
                      double *dK, double *ld, double *lf)
{
    const int nb = d->nb, s = d->s, k = d->k, n = d->nne, ns = d->ns;
    const int size = d->ldab * n;
    for (int i = 0; i < s; i++) {
        double *ri = r + i * ns;
        const double *qi = Q + i * ns;
        chain cw;
        if (chain_at(d, w, qi, wk->D, wk->cb, NULL, &cw)) return -1.0;
        if (!sp->nseg) {
            stage_residual(nb, &cw, qi, K + i * ns, 1, Bc[i], e, C, ri);
        } else {
            /* ChainModel.residual_spatial: the drag, minus the field's and
               the springs' generalised forces (ld: force, torques, 2 nb
               scratch) */
            stage_residual(nb, &cw, qi, K + i * ns, 0, 0.0, e, C, ri);
            spatial_loads(d, sp, qi, Bc[i], ld, ld + 2, ld + 2 + nb);
            add_springs(d, qi + 2, ld + 2);
            ri[0] -= ld[0]; ri[1] -= ld[1];
            for (int b = 0; b < nb; b++) ri[2 + b] -= ld[2 + b];
        }
        if (w->loads) {
            /* minus the further loads (ChainModel.applied) */
            memset(lf, 0, (size_t)(nb + 2) * sizeof(double));
            add_loads(d, w, &cw, qi, lf, lf + 2);
            for (int m = 0; m < ns; m++) ri[m] -= lf[m];
        }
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

/* (A0 + z_0 C0)^-1 R(q) v: the estimate's filter (RadauCore._filter), on the
 * real block, with the drag at q; returns 1 when q touches the wall */
static int filter(const dims *d, const dragc *w, const wallwork *wk, const double *q,
                  const double *v, const factors *f, double *x0, cplx *e, cplx *C,
                  double *r, double *out)
{
    const int nb = d->nb, ns = d->ns, n = d->nne;
    chain cw;
    if (chain_at(d, w, q, wk->D, wk->cb, NULL, &cw)) return 1;
    stage_residual(nb, &cw, q, v, 0, 0.0, e, C, r);
    memset(x0, 0, (size_t)n * sizeof(double));
    for (int m = 0; m < ns; m++) x0[row_of(d, m)] = r[m];
    band_solve_dr(n, d->kl, d->ku, d->ldab, f->d0, f->p0, f->i0, x0);
    for (int m = 0; m < ns; m++) out[m] = x0[row_of(d, m)];
    return 0;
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
    Py_buffer bi, bc, bs, bd, by, bb, bp, bg, bk, bq, bx, bt, bf;
    double h, ratio, eta;
    Py_complex B0c;
    int flags, max_newton;
    if (!PyArg_ParseTuple(args, "y*y*y*y*y*dy*Dy*dw*idiw*w*y*y*y*", &bi, &bc, &bs, &bd, &by,
                          &h, &bb, &B0c, &bp, &ratio, &bg, &flags, &eta, &max_newton, &bk,
                          &bq, &bx, &bt, &bf))
        return NULL;
    PyObject *result = NULL;
    void *work = NULL;
    dims d;
    stepc t;
    spatial sp;
    dragc w;
    if (!read_core(&d, &bi, &bc) || !read_step(&t, &d, &bs, &bd) ||
        !read_spatial(&sp, &d, &bx) || !read_drag(&w, &d, &bt, &bf))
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
                (size_t)s * s + (size_t)(s + 1) * ns + 3 * (size_t)nb + 2 +
                (nb + 2) + (w.nseg ? 60 * (size_t)nb : 0);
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
    double *lf = ld + 3 * (size_t)nb + 2;                    /* further loads, nb + 2 */
    wallwork wk = {NULL, NULL, NULL};
    double *wend = lf + nb + 2;
    if (w.nseg) {
        wk.D = wend; wk.cb = wk.D + 9 * (size_t)nb; wk.coef = wk.cb + 6 * (size_t)nb;
        wend = wk.coef + 45 * (size_t)nb;
        /* the assembly's kinds: the drag's five at each state, the rest fixed */
        memcpy(wk.coef, t.coef, 45 * (size_t)nb * sizeof(double));
        t.coef = wk.coef;
    }
    chain cw;
    f.p0 = (int *)wend;
    f.pz = f.p0 + n;
    int *dpiv = f.pz + (size_t)(k - 1) * n;
    int status = 0, nit = 0, info = 0, nsolve = 0;
    double en = 0.0;

    /* the velocity at (t, y), if not given */
    if (!(flags & HAVE_G) || restart) {
        info = setup_solve(&d, &t, &w, &wk, y, matrix_field(&sp, B0, y), A0, dlu, dpiv, bas,
                           u, &cw);
        nsolve++;
        if (info) { status = info < 0 ? 3 : 2; goto out; }
        if (sp.nseg)
            spatial_velocity(&d, &sp, &w, &cw, y, B0, dlu, dpiv, ld, gw, g);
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
        info = setup_solve(&d, &t, &w, &wk, yJ, Bj, A0, dlu, dpiv, bas, u, &cw);
        nsolve++;
        if (info) { status = info < 0 ? 3 : 2; goto out; }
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
        double dn = iterate(&d, &sp, &w, &wk, Q, K, Bs, hA, &f, rhs, x0, e, C, r, dK, ld, lf);
        nit = it + 1;
        if (dn < 0) { status = 3; goto out; }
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
            if (filter(&d, &w, &wk, yJ, tmp, &f, x0, e, C, r, err)) { status = 3; goto out; }
            en = scaled(&d, err);
            if (!(en > 1.0 && restart) || pass == 1) break;
            /* RADAU5's second estimate after a restart: f at y0 + err */
            for (int m = 0; m < ns; m++) tmp[m] = y[m] + err[m];
            info = setup_solve(&d, &t, &w, &wk, tmp, matrix_field(&sp, B0, tmp), A0, dlu,
                               dpiv, bas, u, &cw);
            nsolve++;
            if (info < 0) { status = 3; goto out; }
            if (info) { en = INFINITY; break; }
            if (sp.nseg)
                spatial_velocity(&d, &sp, &w, &cw, tmp, B0, dlu, dpiv, ld, gw, g1);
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
    PyBuffer_Release(&bq); PyBuffer_Release(&bx); PyBuffer_Release(&bt);
    PyBuffer_Release(&bf);
    return result;
}

/* ------------------------------------------------------------------------
 * The mobility of P regularised Stokeslets (hydro.stokeslet_matrix, whose
 * numpy form is the reference): points X (P, 3), blob sizes e (P,) (a pair
 * takes their mean eps), viscosity mu; out (3P, 3P), block (i, j)
 *   [ (r^2 + 2 eps^2) I + r r^T ] / (8 pi mu (r^2 + eps^2)^(3/2)),
 * r = X_i - X_j (Cortez's blob, model.blake.stokeslet); symmetric.
 * ------------------------------------------------------------------------ */
static PyObject *stokeslet_matrix(PyObject *self, PyObject *args)
{
    Py_buffer bx, be, bs;
    double mu;
    if (!PyArg_ParseTuple(args, "y*y*dw*", &bx, &be, &mu, &bs))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t P = bx.len / 24, n = 3 * P;
    if (bx.len % 24 || P < 1 || !need(&be, P * 8, "eps") || !need(&bs, n * n * 8, "out"))
        goto done;
    if (!(mu > 0) || !isfinite(mu)) {
        PyErr_SetString(PyExc_ValueError, "mu: must be finite and > 0");
        goto done;
    }
    {
        const double *X = (const double *)bx.buf, *e = (const double *)be.buf;
        double *S = (double *)bs.buf;
        const double scale = 8 * 3.141592653589793 * mu;
        /* every pair (both orders: the rows are written in order, which
           costs less than the mirrored half's scattered writes) */
        for (Py_ssize_t i = 0; i < P; i++) {
            double *row0 = S + (3 * i) * n, *row1 = row0 + n, *row2 = row1 + n;
            for (Py_ssize_t j = 0; j < P; j++) {
                const double r[3] = {X[3 * i] - X[3 * j], X[3 * i + 1] - X[3 * j + 1],
                                     X[3 * i + 2] - X[3 * j + 2]};
                const double r2 = r[0] * r[0] + r[1] * r[1] + r[2] * r[2];
                double ep = (e[i] + e[j]) / 2;
                ep *= ep;
                const double d = r2 + ep, inv = 1.0 / (d * sqrt(d) * scale);
                const double dg = (r2 + 2 * ep) * inv;
                /* (r_a inv) r_b with a <= b for both (a, b) and (b, a): the
                   (j, i) block is then this one's transpose exactly */
                const double xx = r[0] * inv * r[0] + dg, yy = r[1] * inv * r[1] + dg;
                const double zz = r[2] * inv * r[2] + dg;
                const double xy = r[0] * inv * r[1], xz = r[0] * inv * r[2];
                const double yz = r[1] * inv * r[2];
                double *a0 = row0 + 3 * j, *a1 = row1 + 3 * j, *a2 = row2 + 3 * j;
                a0[0] = xx; a0[1] = xy; a0[2] = xz;
                a1[0] = xy; a1[1] = yy; a1[2] = yz;
                a2[0] = xz; a2[1] = yz; a2[2] = zz;
            }
        }
    }
    result = Py_None;
    Py_INCREF(result);
done:
    PyBuffer_Release(&bx); PyBuffer_Release(&be); PyBuffer_Release(&bs);
    return result;
}

/* ------------------------------------------------------------------------
 * The 3D chain (chain3d.Chain3D) in C: its velocities and the Newton
 * Jacobian its integrator takes, for one state.  What it computes is
 * defined by Chain3D.resistance / loads / fun and chain3d.newton_jacobian,
 * the numpy references the tests hold it to.
 *
 * Constants (C-contiguous, checked):
 *   ictx int32: nb (bodies), nseg (segments), then body_of_segment[nseg]
 *   ctx  float64: xi[nseg], eta[nseg], the drag moments of each segment
 *        about its body's first end m0[nseg], m1[nseg], m2[nseg] (the
 *        integrals of 1, s', s'^2), then per body its length L[nb], moment
 *        along its axis mag[nb] and spin drag spin[nb], then each joint's
 *        stiffness diag(twist, out-of-plane, in-plane) K[3 (nb - 1)].
 * The state y = (x_1 (3), q_1 .. q_nb (x, y, z, w each: scalar last)).
 * ------------------------------------------------------------------------ */
typedef struct {
    int nb, nseg, nv, n;
    const int *bs;
    const double *xi, *eta, *m0, *m1, *m2, *L, *mag, *spin, *K;
} c3;

static int read_c3(c3 *c, Py_buffer *bi, Py_buffer *bc)
{
    if (bi->len < 8) {
        PyErr_SetString(PyExc_ValueError, "ictx: too short");
        return 0;
    }
    const int *ii = (const int *)bi->buf;
    c->nb = ii[0];
    c->nseg = ii[1];
    if (c->nb < 1 || c->nseg < c->nb || c->nseg > 100000) {
        PyErr_SetString(PyExc_ValueError, "ictx: bad sizes");
        return 0;
    }
    if (!need(bi, (Py_ssize_t)(2 + c->nseg) * 4, "ictx"))
        return 0;
    c->bs = ii + 2;
    for (int i = 0; i < c->nseg; i++)
        if (c->bs[i] < 0 || c->bs[i] >= c->nb || (i && c->bs[i] < c->bs[i - 1])) {
            PyErr_SetString(PyExc_ValueError, "ictx: body_of_segment out of order");
            return 0;
        }
    const int ns = c->nseg, nb = c->nb;
    if (!need(bc, (Py_ssize_t)(5 * ns + 3 * nb + 3 * (nb - 1)) * 8, "ctx"))
        return 0;
    const double *d = (const double *)bc->buf;
    c->xi = d; c->eta = d + ns; c->m0 = d + 2 * ns; c->m1 = d + 3 * ns; c->m2 = d + 4 * ns;
    c->L = d + 5 * ns; c->mag = c->L + nb; c->spin = c->mag + nb; c->K = c->spin + nb;
    c->nv = 3 + 3 * nb;
    c->n = 3 + 4 * nb;
    return 1;
}

static inline void xcross(const double *a, const double *b, double *o)
{
    o[0] = a[1] * b[2] - a[2] * b[1];
    o[1] = a[2] * b[0] - a[0] * b[2];
    o[2] = a[0] * b[1] - a[1] * b[0];
}

/* each body's rotation matrix (row major, 9 per body) from its normalised
 * quaternion (Chain3D.rotations) */
static void c3_rotations(const c3 *c, const double *y, double *Rm)
{
    for (int b = 0; b < c->nb; b++) {
        const double *q = y + 3 + 4 * b;
        const double nq = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
        const double x = q[0] / nq, yy = q[1] / nq, z = q[2] / nq, w = q[3] / nq;
        double *R = Rm + 9 * b;
        R[0] = 1 - 2 * (yy * yy + z * z); R[1] = 2 * (x * yy - z * w); R[2] = 2 * (x * z + yy * w);
        R[3] = 2 * (x * yy + z * w); R[4] = 1 - 2 * (x * x + z * z); R[5] = 2 * (yy * z - x * w);
        R[6] = 2 * (x * z - yy * w); R[7] = 2 * (yy * z + x * w); R[8] = 1 - 2 * (x * x + yy * yy);
    }
}

/* the generalised force F (nv) at orientations Rm in field B (Chain3D.loads):
 * m e x B on each body (eqs. 6-7 in space) and each joint's spring (eq. 2
 * generalised, forces.spring_torques_3d: 1/2 phi^T K phi, phi the child's
 * rotation vector relative to its parent, here from the relative
 * quaternion, which holds up to a half turn; the child's torque
 * -R_c J_r(phi)^-T K phi and the parent's its opposite) */
static void c3_loads(const c3 *c, const double *y, const double *Rm, const double *B, double *F)
{
    const int nb = c->nb;
    F[0] = F[1] = F[2] = 0.0;
    for (int b = 0; b < nb; b++) {
        const double e[3] = {Rm[9 * b], Rm[9 * b + 3], Rm[9 * b + 6]};
        double t[3];
        xcross(e, B, t);
        for (int k = 0; k < 3; k++)
            F[3 + 3 * b + k] = c->mag[b] * t[k];
    }
    for (int j = 0; j + 1 < nb; j++) {
        const double *qp = y + 3 + 4 * j, *qc = y + 7 + 4 * j;
        const double np_ = sqrt(qp[0] * qp[0] + qp[1] * qp[1] + qp[2] * qp[2] + qp[3] * qp[3]);
        const double nc = sqrt(qc[0] * qc[0] + qc[1] * qc[1] + qc[2] * qc[2] + qc[3] * qc[3]);
        /* conj(q_p) q_c (Hamilton, scalar last) */
        const double pv[3] = {-qp[0] / np_, -qp[1] / np_, -qp[2] / np_}, pw = qp[3] / np_;
        const double cv[3] = {qc[0] / nc, qc[1] / nc, qc[2] / nc}, cw = qc[3] / nc;
        double v[3], x[3];
        xcross(pv, cv, x);
        double w = pw * cw - (pv[0] * cv[0] + pv[1] * cv[1] + pv[2] * cv[2]);
        for (int k = 0; k < 3; k++)
            v[k] = pw * cv[k] + cw * pv[k] + x[k];
        if (w < 0) {                 /* the same rotation, the shorter way */
            w = -w;
            v[0] = -v[0]; v[1] = -v[1]; v[2] = -v[2];
        }
        const double s = sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
        const double th = 2.0 * atan2(s, w);
        const double f = s > 1e-12 ? th / s : 2.0 / w;
        const double phi[3] = {f * v[0], f * v[1], f * v[2]};
        const double *Kj = c->K + 3 * j;
        const double kp[3] = {Kj[0] * phi[0], Kj[1] * phi[1], Kj[2] * phi[2]};
        /* J_r^-T = I - P/2 + cc P^2, P = [phi]_x */
        double cc;
        if (th < 1e-4)
            cc = 1.0 / 12.0 + th * th / 720.0;
        else
            cc = 1.0 / (th * th) - (1.0 + cos(th)) / (2.0 * th * sin(th));
        double a[3], a2[3], g[3];
        xcross(phi, kp, a);
        xcross(phi, a, a2);
        for (int k = 0; k < 3; k++)
            g[k] = kp[k] - 0.5 * a[k] + cc * a2[k];
        const double *Rc = Rm + 9 * (j + 1);
        for (int k = 0; k < 3; k++) {
            const double tc = -(Rc[3 * k] * g[0] + Rc[3 * k + 1] * g[1] + Rc[3 * k + 2] * g[2]);
            F[3 + 3 * (j + 1) + k] += tc;
            F[3 + 3 * j + k] -= tc;
        }
    }
}

/* small dense helpers: 3x3 row major */
static inline void mm3(const double *A, const double *B, double *C)
{
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            C[3 * i + j] = A[3 * i] * B[j] + A[3 * i + 1] * B[3 + j] + A[3 * i + 2] * B[6 + j];
}
static inline void mtm3(const double *A, const double *B, double *C)   /* A^T B */
{
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            C[3 * i + j] = A[i] * B[j] + A[3 + i] * B[3 + j] + A[6 + i] * B[6 + j];
}

/* R (nv x nv, row major) of Chain3D.resistance at orientations Rm; work:
 * 5 * 9 * nb doubles */
static void c3_resistance(const c3 *c, const double *Rm, double *R, double *work)
{
    const int nb = c->nb, nv = c->nv;
    double *A = work, *Bm = A + 9 * nb, *C = Bm + 9 * nb, *H = C + 9 * nb, *Rub = H + 9 * nb;
    memset(work, 0, sizeof(double) * 27 * nb);
    for (int i = 0; i < c->nseg; i++) {
        const int b = c->bs[i];
        const double e[3] = {Rm[9 * b], Rm[9 * b + 3], Rm[9 * b + 6]};
        const double d = c->xi[i] - c->eta[i];
        for (int r = 0; r < 3; r++)
            for (int s = 0; s < 3; s++) {
                const double K = (r == s ? c->eta[i] : 0.0) + d * e[r] * e[s];  /* eq. 4 */
                A[9 * b + 3 * r + s] += c->m0[i] * K;
                Bm[9 * b + 3 * r + s] += c->m1[i] * K;
                C[9 * b + 3 * r + s] += c->m2[i] * K;
            }
    }
    double S[9] = {0}, G[9], T1[9], T2[9];
    for (int b = 0; b < nb; b++) {            /* H_b = -[e_b]_x */
        const double e[3] = {Rm[9 * b], Rm[9 * b + 3], Rm[9 * b + 6]};
        double *h = H + 9 * b;
        h[0] = 0; h[1] = e[2]; h[2] = -e[1];
        h[3] = -e[2]; h[4] = 0; h[5] = e[0];
        h[6] = e[1]; h[7] = -e[0]; h[8] = 0;
    }
    memset(R, 0, sizeof(double) * nv * nv);
    for (int b = nb - 1; b >= 0; b--) {       /* S = the sum of A after b */
        const double *h = H + 9 * b;
        for (int k = 0; k < 9; k++)
            G[k] = c->L[b] * h[k];
        mm3(S, G, T1);
        mm3(Bm + 9 * b, h, T2);
        double *ru = Rub + 9 * b;
        for (int k = 0; k < 9; k++)
            ru[k] = T1[k] + T2[k];
        /* R_bb = G^T S G + H^T C H + spin e e^T */
        double Rbb[9], T3[9];
        mtm3(G, T1, Rbb);
        mm3(C + 9 * b, h, T2);
        mtm3(h, T2, T3);
        const double e[3] = {Rm[9 * b], Rm[9 * b + 3], Rm[9 * b + 6]};
        for (int r = 0; r < 3; r++)
            for (int s = 0; s < 3; s++)
                Rbb[3 * r + s] += T3[3 * r + s] + c->spin[b] * e[r] * e[s];
        const int o = 3 + 3 * b;
        for (int r = 0; r < 3; r++)
            for (int s = 0; s < 3; s++) {
                R[(o + r) * nv + o + s] = Rbb[3 * r + s];
                R[r * nv + o + s] = ru[3 * r + s];
                R[(o + s) * nv + r] = ru[3 * r + s];
            }
        for (int k = 0; k < 9; k++)
            S[k] += A[9 * b + k];
    }
    for (int r = 0; r < 3; r++)
        for (int s = 0; s < 3; s++)
            R[r * nv + s] = S[3 * r + s];
    /* R_cb = G_c^T R_ub for c < b, and its transpose */
    for (int cb = 0; cb < nb; cb++) {
        double Gc[9];
        for (int k = 0; k < 9; k++)
            Gc[k] = c->L[cb] * H[9 * cb + k];
        for (int b = cb + 1; b < nb; b++) {
            mtm3(Gc, Rub + 9 * b, T1);
            const int oc = 3 + 3 * cb, ob = 3 + 3 * b;
            for (int r = 0; r < 3; r++)
                for (int s = 0; s < 3; s++) {
                    R[(oc + r) * nv + ob + s] = T1[3 * r + s];
                    R[(ob + s) * nv + oc + r] = T1[3 * r + s];
                }
        }
    }
}

/* Cholesky R = L L^T in place (lower triangle, row major); 0 or -1 */
static int chol(int n, double *R)
{
    for (int j = 0; j < n; j++) {
        double d = R[j * n + j];
        for (int k = 0; k < j; k++)
            d -= R[j * n + k] * R[j * n + k];
        if (!(d > 0))
            return -1;
        d = sqrt(d);
        R[j * n + j] = d;
        for (int i = j + 1; i < n; i++) {
            double s = R[i * n + j];
            for (int k = 0; k < j; k++)
                s -= R[i * n + k] * R[j * n + k];
            R[i * n + j] = s / d;
        }
    }
    return 0;
}

/* solve L L^T x = b for m right-hand sides stored as rows x[r * n + i] */
static void chol_solve(int n, const double *L, int m, double *x)
{
    for (int r = 0; r < m; r++) {
        double *b = x + (Py_ssize_t)r * n;
        for (int i = 0; i < n; i++) {
            double s = b[i];
            for (int k = 0; k < i; k++)
                s -= L[i * n + k] * b[k];
            b[i] = s / L[i * n + i];
        }
        for (int i = n - 1; i >= 0; i--) {
            double s = b[i];
            for (int k = i + 1; k < n; k++)
                s -= L[k * n + i] * b[k];
            b[i] = s / L[i * n + i];
        }
    }
}

/* dq/dt = 1/2 (w, 0) q (Hamilton, scalar last) */
static void c3_kinematics(const c3 *c, const double *y, const double *v, const double *Om,
                          double *dy)
{
    double ox[3];
    xcross(Om, y, ox);
    for (int k = 0; k < 3; k++)
        dy[k] = v[k] - ox[k];
    for (int b = 0; b < c->nb; b++) {
        const double *q = y + 3 + 4 * b;
        const double w[3] = {v[3 + 3 * b] - Om[0], v[4 + 3 * b] - Om[1], v[5 + 3 * b] - Om[2]};
        double x[3];
        xcross(w, q, x);
        double *d = dy + 3 + 4 * b;
        for (int k = 0; k < 3; k++)
            d[k] = 0.5 * (q[3] * w[k] + x[k]);
        d[3] = -0.5 * (w[0] * q[0] + w[1] * q[1] + w[2] * q[2]);
    }
}

/* chain3d(ictx, ctx, y, B, Omega, out, jac): dy/dt (out, n) of Chain3D.fun
 * in field B (3) seen from a frame turning at Omega (zeros: the lab), and
 * with jac=1 also newton_jacobian's J (out holds n + n*n: dy, then J row
 * major).  Returns None; ValueError for bad buffers, ArithmeticError for a
 * resistance that is not positive definite. */
static PyObject *chain3d(PyObject *self, PyObject *args)
{
    Py_buffer bi, bc, by, bb, bo, bout;
    int jac;
    if (!PyArg_ParseTuple(args, "y*y*y*y*y*w*p", &bi, &bc, &by, &bb, &bo, &bout, &jac))
        return NULL;
    PyObject *result = NULL;
    double *mem = NULL;
    c3 c;
    if (!read_c3(&c, &bi, &bc))
        goto done;
    const int n = c.n, nv = c.nv, nb = c.nb;
    if (!need(&by, (Py_ssize_t)n * 8, "y") || !need(&bb, 24, "B") || !need(&bo, 24, "Omega") ||
        !need(&bout, (Py_ssize_t)(jac ? n + n * n : n) * 8, "out"))
        goto done;
    const double *y = (const double *)by.buf, *B = (const double *)bb.buf;
    const double *Om = (const double *)bo.buf;
    double *out = (double *)bout.buf;
    const int nq = 4 * nb;
    const Py_ssize_t size = 9 * nb + (Py_ssize_t)nv * nv + 45 * nb + nv + n
                            + (jac ? (Py_ssize_t)nq * nv + n + 9 * nb : 0);
    mem = (double *)malloc(sizeof(double) * size);
    if (!mem) {
        PyErr_NoMemory();
        goto done;
    }
    double *Rm = mem, *R = Rm + 9 * nb, *wk = R + nv * nv, *v = wk + 45 * nb, *yp = v + nv;
    c3_rotations(&c, y, Rm);
    c3_resistance(&c, Rm, R, wk);
    c3_loads(&c, y, Rm, B, v);
    if (chol(nv, R)) {
        PyErr_SetString(PyExc_ArithmeticError, "chain3d: the resistance is not positive definite");
        goto done;
    }
    chol_solve(nv, R, 1, v);
    c3_kinematics(&c, y, v, Om, out);
    if (jac) {
        /* newton_jacobian: dF/dq by forward differences of the loads
           (1e-7 in each quaternion component), dv = R^-1 dF, the
           quaternions' kinematics exact */
        double *dF = yp + n, *Rp = dF + (Py_ssize_t)nq * nv, *J = out + n;
        double *F0 = wk;                       /* (the resistance's work is free now) */
        c3_loads(&c, y, Rm, B, F0);
        memcpy(yp, y, sizeof(double) * n);
        memcpy(Rp, Rm, sizeof(double) * 9 * nb);
        for (int j = 0; j < nq; j++) {
            const int b = j / 4;
            const double keep = yp[3 + j];
            yp[3 + j] = keep + 1e-7;
            c3_rotations(&c, yp, Rp);          /* (only body b's changes) */
            double *col = dF + (Py_ssize_t)j * nv;
            c3_loads(&c, yp, Rp, B, col);
            for (int i = 0; i < nv; i++)
                col[i] = (col[i] - F0[i]) / 1e-7;
            yp[3 + j] = keep;
            memcpy(Rp + 9 * b, Rm + 9 * b, sizeof(double) * 9);
        }
        chol_solve(nv, R, nq, dF);             /* column j of dv is row j of dF */
        memset(J, 0, sizeof(double) * n * n);
        /* rows of x: dv[:3], the frame's -[Omega]_x */
        for (int r = 0; r < 3; r++)
            for (int j = 0; j < nq; j++)
                J[r * n + 3 + j] = dF[(Py_ssize_t)j * nv + r];
        J[0 * n + 1] += Om[2]; J[0 * n + 2] -= Om[1];
        J[1 * n + 0] -= Om[2]; J[1 * n + 2] += Om[0];
        J[2 * n + 0] += Om[1]; J[2 * n + 1] -= Om[0];
        for (int b = 0; b < nb; b++) {
            const double *q = y + 3 + 4 * b;
            const double w[3] = {v[3 + 3 * b] - Om[0], v[4 + 3 * b] - Om[1],
                                 v[5 + 3 * b] - Om[2]};
            /* M = [1/2 (qs I - [qv]_x); -1/2 qv^T] (4 x 3) */
            const double M[12] = {0.5 * q[3], 0.5 * q[2], -0.5 * q[1],
                                  -0.5 * q[2], 0.5 * q[3], 0.5 * q[0],
                                  0.5 * q[1], -0.5 * q[0], 0.5 * q[3],
                                  -0.5 * q[0], -0.5 * q[1], -0.5 * q[2]};
            const int o = 3 + 4 * b;
            for (int r = 0; r < 4; r++)
                for (int j = 0; j < nq; j++) {
                    const double *dv = dF + (Py_ssize_t)j * nv + 3 + 3 * b;
                    J[(o + r) * n + 3 + j] = M[3 * r] * dv[0] + M[3 * r + 1] * dv[1]
                                             + M[3 * r + 2] * dv[2];
                }
            /* + d/dq of 1/2 (w, 0) q at fixed w */
            const double Nq[16] = {0, -0.5 * w[2], 0.5 * w[1], 0.5 * w[0],
                                   0.5 * w[2], 0, -0.5 * w[0], 0.5 * w[1],
                                   -0.5 * w[1], 0.5 * w[0], 0, 0.5 * w[2],
                                   -0.5 * w[0], -0.5 * w[1], -0.5 * w[2], 0};
            for (int r = 0; r < 4; r++)
                for (int s = 0; s < 4; s++)
                    J[(o + r) * n + o + s] += Nq[4 * r + s];
        }
    }
    result = Py_None;
    Py_INCREF(result);
done:
    free(mem);
    PyBuffer_Release(&bi); PyBuffer_Release(&bc); PyBuffer_Release(&by);
    PyBuffer_Release(&bb); PyBuffer_Release(&bo); PyBuffer_Release(&bout);
    return result;
}

/* The chart of chain3d._BodyChart: z = (x_1, phi_1 .. phi_nb), q_b = q0_b
 * exp(phi_b); rhs = (dx_1/dt, J_r(phi_b)^-1 R_b^T w_b).  mem: c3_chart_size
 * doubles.  Returns 0, or -1 for a resistance that is not positive definite. */
static Py_ssize_t c3_chart_size(const c3 *c)
{
    return 9 * c->nb + (Py_ssize_t)c->nv * c->nv + 45 * c->nb + c->nv + c->n;
}

static int c3_chart_rhs(const c3 *c, const double *q0, const double *z, const double *B,
                        double *mem, double *out)
{
    const int nb = c->nb, nv = c->nv;
    double *Rm = mem, *R = Rm + 9 * nb, *wk = R + nv * nv, *v = wk + 45 * nb, *y = v + nv;
    y[0] = z[0]; y[1] = z[1]; y[2] = z[2];
    for (int b = 0; b < nb; b++) {
        const double *p = z + 3 + 3 * b, *a = q0 + 4 * b;
        const double th = sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2]);
        const double f = th < 1e-4 ? 0.5 - th * th / 48.0 : sin(0.5 * th) / th;
        const double e[3] = {f * p[0], f * p[1], f * p[2]}, ew = cos(0.5 * th);
        double x[3];
        xcross(a, e, x);
        double *q = y + 3 + 4 * b;
        for (int k = 0; k < 3; k++)
            q[k] = a[3] * e[k] + ew * a[k] + x[k];
        q[3] = a[3] * ew - (a[0] * e[0] + a[1] * e[1] + a[2] * e[2]);
    }
    c3_rotations(c, y, Rm);
    c3_resistance(c, Rm, R, wk);
    c3_loads(c, y, Rm, B, v);
    if (chol(nv, R))
        return -1;
    chol_solve(nv, R, 1, v);
    out[0] = v[0]; out[1] = v[1]; out[2] = v[2];
    for (int b = 0; b < nb; b++) {
        const double *Rb = Rm + 9 * b, *w = v + 3 + 3 * b, *p = z + 3 + 3 * b;
        const double wb[3] = {Rb[0] * w[0] + Rb[3] * w[1] + Rb[6] * w[2],
                              Rb[1] * w[0] + Rb[4] * w[1] + Rb[7] * w[2],
                              Rb[2] * w[0] + Rb[5] * w[1] + Rb[8] * w[2]};
        const double th = sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2]);
        const double cc = th < 1e-4 ? 1.0 / 12.0 + th * th / 720.0
                                    : 1.0 / (th * th) - (1.0 + cos(th)) / (2.0 * th * sin(th));
        double a[3], a2[3];
        xcross(p, wb, a);
        xcross(p, a, a2);
        for (int k = 0; k < 3; k++)
            out[3 + 3 * b + k] = wb[k] + 0.5 * a[k] + cc * a2[k];
    }
    return 0;
}

/* chain3d_chart(ictx, ctx, q0, z, B, out, jac): the chart's rhs in out[:m]
 * (m = 3 + 3 nb; without jac z and B may hold k rows, out then k m values),
 * with jac also its Jacobian in out[m:] (m x m, row major):
 * forward differences of 1e-7 in each phi (a uniform field: nothing
 * depends on x_1, whose columns are zero).  q0: the chart's unit
 * quaternions (4 nb).  ArithmeticError for a resistance that is not
 * positive definite. */
static PyObject *chain3d_chart(PyObject *self, PyObject *args)
{
    Py_buffer bi, bc, bq, bz, bb, bout;
    int jac;
    if (!PyArg_ParseTuple(args, "y*y*y*y*y*w*p", &bi, &bc, &bq, &bz, &bb, &bout, &jac))
        return NULL;
    PyObject *result = NULL;
    double *mem = NULL;
    c3 c;
    if (!read_c3(&c, &bi, &bc))
        goto done;
    const int m = c.nv, nb = c.nb;
    /* without jac, z may hold several states (rows), each with its own B */
    const Py_ssize_t rows = bz.len / (8 * m);
    if (rows < 1 || bz.len != rows * 8 * m || (jac && rows != 1)) {
        PyErr_SetString(PyExc_ValueError, "z: expected m values (or rows of m without jac)");
        goto done;
    }
    if (!need(&bq, (Py_ssize_t)4 * nb * 8, "q0") || !need(&bb, 24 * rows, "B") ||
        !need(&bout, (jac ? m + (Py_ssize_t)m * m : rows * m) * 8, "out"))
        goto done;
    const Py_ssize_t size = c3_chart_size(&c);
    mem = (double *)malloc(sizeof(double) * (size + 2 * m));
    if (!mem) {
        PyErr_NoMemory();
        goto done;
    }
    const double *q0 = (const double *)bq.buf, *B = (const double *)bb.buf;
    double *out = (double *)bout.buf, *zp = mem + size, *col = zp + m;
    for (Py_ssize_t r = 0; r < rows; r++)
        if (c3_chart_rhs(&c, q0, (const double *)bz.buf + r * m, B + 3 * r, mem, out + r * m))
            goto singular;
    memcpy(zp, bz.buf, sizeof(double) * m);
    if (jac) {
        double *J = out + m;
        for (int r = 0; r < m; r++)
            J[r * m] = J[r * m + 1] = J[r * m + 2] = 0.0;
        for (int j = 3; j < m; j++) {
            const double keep = zp[j];
            zp[j] = keep + 1e-7;
            if (c3_chart_rhs(&c, q0, zp, B, mem, col))
                goto singular;
            zp[j] = keep;
            for (int r = 0; r < m; r++)
                J[r * m + j] = (col[r] - out[r]) / 1e-7;
        }
    }
    result = Py_None;
    Py_INCREF(result);
    goto done;
singular:
    PyErr_SetString(PyExc_ArithmeticError, "chain3d: the resistance is not positive definite");
done:
    free(mem);
    PyBuffer_Release(&bi); PyBuffer_Release(&bc); PyBuffer_Release(&bq);
    PyBuffer_Release(&bz); PyBuffer_Release(&bb); PyBuffer_Release(&bout);
    return result;
}

static PyMethodDef methods[] = {
    {"stokeslet_matrix", stokeslet_matrix, METH_VARARGS,
     "stokeslet_matrix(X, eps, mu, out): the (3P, 3P) mobility of P regularised\n"
     "Stokeslets at X (P, 3) with blob sizes eps (P,), written to out."},
    {"radau_attempt", radau_attempt, METH_VARARGS,
     "radau_attempt(ictx, ctx, sint, sdbl, y, h, Bs, B0, prev, ratio, g, flags, eta,\n"
     "max_newton, K, Q, spc, dlt, frc) -> (status, en, newton_iterations, eta,\n"
     "velocity_solves).  One attempted Radau IIA step (see the module source);\n"
     "status 0 converged, 1 Newton failed, 2 a singular matrix, 3 the swimmer\n"
     "touches the wall.  g, K and Q are written."},
    {"chain3d", chain3d, METH_VARARGS,
     "chain3d(ictx, ctx, y, B, Omega, out, jac): the 3D chain's dy/dt in out[:n]\n"
     "(Chain3D.fun), and with jac its Newton Jacobian in out[n:] (n x n, row\n"
     "major; chain3d.newton_jacobian).  See the module source for the buffers."},
    {"chain3d_chart", chain3d_chart, METH_VARARGS,
     "chain3d_chart(ictx, ctx, q0, z, B, out, jac): the 3D chain's step chart\n"
     "(chain3d._BodyChart): its rhs in out[:m], with jac its Jacobian in out[m:]."},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_kernel",
                                    "The compiled attempted step of the Radau IIA core.",
                                    -1, methods};

PyMODINIT_FUNC PyInit__kernel(void) { return PyModule_Create(&module); }
