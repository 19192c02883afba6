/* Chord-Newton steps on the condensed collocation Jacobian, the hot loop of
 * solvers/compiled_newton.py: one C call per warm forward solve instead of a Python loop around
 * three CasADi calls per step. Compiled into the same library as the CasADi-generated residual
 * RESIDUAL(w, p) -> (G, max|G|) (its name comes with -DRESIDUAL=... -DRESIDUAL_WORK=...).
 *
 * F holds the condensed factor column-major, block after block, as CondensedLayout packs it:
 * Binv (K of mI x mI), M (K, mI x ny), Phi (K-1, ny x ny), CI (K-1, ny x mI), T (K, ny x ny),
 * BXI (ny x ny), BI (ny x mI), Sinv (ny x ny). dims = {n, K, ny, mI}; idx = rows_interval (K mI),
 * rows_continuity ((K-1) ny), rows_bc (ny), cols_X (K ny), cols_I (K mI).
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

typedef long long int crp_int; /* casadi_int of the generated code */

int RESIDUAL(const double** arg, double** res, crp_int* iw, double* w, int mem);
int RESIDUAL_WORK(crp_int* sz_arg, crp_int* sz_res, crp_int* sz_iw, crp_int* sz_w);

/* y += A x, A r x c column-major */
static void gemv_add(const double* A, const double* x, double* y, crp_int r, crp_int c) {
    for (crp_int j = 0; j < c; ++j) {
        double xj = x[j];
        const double* col = A + j * r;
        for (crp_int i = 0; i < r; ++i) y[i] += col[i] * xj;
    }
}

/* y -= A x */
static void gemv_sub(const double* A, const double* x, double* y, crp_int r, crp_int c) {
    for (crp_int j = 0; j < c; ++j) {
        double xj = -x[j];
        const double* col = A + j * r;
        for (crp_int i = 0; i < r; ++i) y[i] += col[i] * xj;
    }
}

/* dx = J^-1 G from the condensed factor (CondensedFactor.solve for one right-hand side) */
static void condensed_solve(const double* F, const crp_int* dims, const crp_int* idx, const double* G,
                            double* dx, double* a, double* t, double* tmp) {
    crp_int K = dims[1], ny = dims[2], mI = dims[3];
    const crp_int *rI = idx, *rC = rI + K * mI, *rB = rC + (K - 1) * ny, *cX = rB + ny, *cI = cX + K * ny;
    const double *Binv = F, *M = Binv + K * mI * mI, *Phi = M + K * mI * ny, *CI = Phi + (K - 1) * ny * ny;
    const double *T = CI + (K - 1) * ny * mI, *BXI = T + K * ny * ny, *BI = BXI + ny * ny, *Sinv = BI + ny * mI;
    for (crp_int k = 0; k < K; ++k) {
        for (crp_int i = 0; i < mI; ++i) tmp[i] = G[rI[k * mI + i]];
        memset(a + k * mI, 0, sizeof(double) * mI);
        gemv_add(Binv + k * mI * mI, tmp, a + k * mI, mI, mI);
    }
    memset(t, 0, sizeof(double) * ny);
    for (crp_int k = 0; k + 1 < K; ++k) {
        double* next = t + (k + 1) * ny;
        for (crp_int i = 0; i < ny; ++i) next[i] = G[rC[k * ny + i]];
        gemv_add(Phi + k * ny * ny, t + k * ny, next, ny, ny);
        gemv_sub(CI + k * ny * mI, a + k * mI, next, ny, mI);
    }
    double* rhs = tmp;
    double* x0 = tmp + ny;
    for (crp_int i = 0; i < ny; ++i) rhs[i] = G[rB[i]];
    gemv_sub(BXI, t + (K - 1) * ny, rhs, ny, ny);
    gemv_sub(BI, a + (K - 1) * mI, rhs, ny, mI);
    memset(x0, 0, sizeof(double) * ny);
    gemv_add(Sinv, rhs, x0, ny, ny);
    double* X = tmp + 2 * ny;
    double* XI = X + ny;
    for (crp_int k = 0; k < K; ++k) {
        memcpy(X, t + k * ny, sizeof(double) * ny);
        gemv_add(T + k * ny * ny, x0, X, ny, ny);
        memcpy(XI, a + k * mI, sizeof(double) * mI);
        gemv_add(M + k * mI * ny, X, XI, mI, ny);
        for (crp_int i = 0; i < ny; ++i) dx[cX[k * ny + i]] = X[i];
        for (crp_int i = 0; i < mI; ++i) dx[cI[k * mI + i]] = XI[i];
    }
}

typedef struct {
    const double** arg;
    double** res;
    crp_int* iw;
    double* w;
} residual_mem;

static double residual(residual_mem* m, const double* w, const double* p, double* G) {
    double norm;
    m->arg[0] = w;
    m->arg[1] = p;
    m->res[0] = G;
    m->res[1] = &norm;
    RESIDUAL(m->arg, m->res, m->iw, m->w, 0);
    return norm;
}

/* Chord steps w <- w - J^-1 G(w) from (w, G, *norm) while max|G| > tol, at most max_steps. Stops
 * when a step does not decrease max|G| (the step is not taken) or contracts it less than 4x (the
 * step is taken): the caller then refactors. Returns the steps taken (w, G, *norm updated), or -1
 * when out of memory. *status: 0 converged, 1 no decrease, 2 slow contraction, 3 step limit. */
int crp_chord(const double* p, double* w, double* G, double* norm, const double* F, const crp_int* dims,
              const crp_int* idx, double tol, int max_steps, int* status) {
    crp_int n = dims[0], K = dims[1], ny = dims[2], mI = dims[3];
    crp_int sz_arg, sz_res, sz_iw, sz_w;
    RESIDUAL_WORK(&sz_arg, &sz_res, &sz_iw, &sz_w);
    crp_int scratch = 3 * n + K * mI + K * ny + 4 * ny + 2 * mI + sz_w;
    double* buf = malloc(sizeof(double) * scratch);
    const double** arg = malloc(sizeof(double*) * (sz_arg > 2 ? sz_arg : 2));
    double** res = malloc(sizeof(double*) * (sz_res > 2 ? sz_res : 2));
    crp_int* iw = malloc(sizeof(crp_int) * (sz_iw > 0 ? sz_iw : 1));
    if (!buf || !arg || !res || !iw) {
        free(buf); free(arg); free(res); free(iw);
        return -1;
    }
    residual_mem m = {arg, res, iw, buf + scratch - sz_w};
    double *dx = buf, *w_try = dx + n, *G_try = w_try + n, *a = G_try + n, *t = a + K * mI, *tmp = t + K * ny;
    int steps = 0;
    *status = 3;
    while (steps < max_steps) {
        if (*norm <= tol) {
            *status = 0;
            break;
        }
        condensed_solve(F, dims, idx, G, dx, a, t, tmp);
        for (crp_int i = 0; i < n; ++i) w_try[i] = w[i] - dx[i];
        double norm_try = residual(&m, w_try, p, G_try);
        if (!(norm_try < *norm)) {
            *status = 1;
            break;
        }
        memcpy(w, w_try, sizeof(double) * n);
        memcpy(G, G_try, sizeof(double) * n);
        ++steps;
        int slow = !(norm_try < 0.25 * *norm);
        *norm = norm_try;
        if (norm_try <= tol) {
            *status = 0;
            break;
        }
        if (slow) {
            *status = 2;
            break;
        }
    }
    free(buf); free(arg); free(res); free(iw);
    return steps;
}
