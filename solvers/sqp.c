/* The reduced-space SQP of CosseratModel.inverse (robots/models/cosserat.py) with its iterations in
 * C: solvers/compiled_sqp.py drives it. Per iteration: dG/d act (generated: DGDACT); the tip's
 * sensitivity from the adjoint rows of the m constrained tip axes, Y = J^-T E^T (E S = -Y^T dG/d act,
 * E w_newton = -Y^T G), against a factor from an earlier point; the small equality + bound QP on
 * the active set of the last step (one KKT solve); the update w - J^-1 (G + dG/d act du), one
 * forward column; the residual (generated: RESIDUAL) and the same stopping and refactoring tests
 * as the Python loop. 1 + m condensed columns per iteration instead of the Python loop's 1 + n_t
 * (the same quantities, rounded differently). What is rare goes back to Python and resumes here:
 * a fresh factor, a QP whose active set changed, a projection onto equilibrium.
 *
 * Buffers (see CompiledSQP): st doubles {L, tol, progress, last_err, err, step, norm};
 * si ints {n_t, m, act0, max_iter, iters, fresh, stalled, have_factor, phase, have_active_set}.
 * phase on entry: 0 start an iteration, 1 a QP step du was supplied, 2 w was projected.
 * Return: 0 done (converged, stalled or max_iter), 1 needs a factor at (w, p), 2 needs the QP
 * (A, b, h, ref, qlo, qhi written), 3 needs a projection of w at p, -1 out of memory.
 */
#include "chord.c"

int DGDACT(const double** arg, double** res, crp_int* iw, double* w, int mem);
int DGDACT_WORK(crp_int* sz_arg, crp_int* sz_res, crp_int* sz_iw, crp_int* sz_w);

enum { ST_L, ST_TOL, ST_PROGRESS, ST_LAST_ERR, ST_ERR, ST_STEP, ST_NORM };
enum { SI_NT, SI_M, SI_ACT0, SI_MAX_ITER, SI_ITERS, SI_FRESH, SI_STALLED, SI_HAVE_FACTOR, SI_PHASE, SI_HAVE_ACTIVE };

/* Y += sign A^T X: A r x c, X r x nc (ldx), Y c x nc (ldy), column-major */
static void gemm_t_add(const double* A, const double* X, double* Y, crp_int r, crp_int c, crp_int nc, crp_int ldx,
                       crp_int ldy, double sign) {
    for (crp_int j = 0; j < c; ++j) {
        const double* col = A + j * r;
        for (crp_int q = 0; q < nc; ++q) {
            const double* x = X + q * ldx;
            double v = 0.0;
            for (crp_int i = 0; i < r; ++i) v += col[i] * x[i];
            Y[q * ldy + j] += sign * v;
        }
    }
}

/* Y = J^-T C for nc columns (C, Y: n x nc, column-major): chord.c's condensed_solve transposed,
 * its steps in reverse, each block applied to every column while in cache.
 * Work: abar (K mI nc), tbar (K ny nc), tmp (nc (3 ny + mI)). */
static void condensed_solve_transposed_multi(const double* F, const crp_int* dims, const crp_int* idx, const double* C,
                                             double* Y, crp_int nc, double* abar, double* tbar, double* tmp) {
    crp_int n = dims[0], K = dims[1], ny = dims[2], mI = dims[3];
    const crp_int *rI = idx, *rC = rI + K * mI, *rB = rC + (K - 1) * ny, *cX = rB + ny, *cI = cX + K * ny;
    const double *Binv = F, *M = Binv + K * mI * mI, *Phi = M + K * mI * ny, *CI = Phi + (K - 1) * ny * ny;
    const double *T = CI + (K - 1) * ny * mI, *BXI = T + K * ny * ny, *BI = BXI + ny * ny, *Sinv = BI + ny * mI;
    crp_int la = K * mI, lt = K * ny;
    double *x0bar = tmp, *rhsbar = x0bar + ny * nc, *Xbar = rhsbar + ny * nc, *XIbar = Xbar + ny * nc;
    memset(x0bar, 0, sizeof(double) * ny * nc);
    for (crp_int k = 0; k < K; ++k) {
        for (crp_int q = 0; q < nc; ++q) {
            for (crp_int i = 0; i < mI; ++i) XIbar[q * mI + i] = C[q * n + cI[k * mI + i]];
            for (crp_int i = 0; i < ny; ++i) Xbar[q * ny + i] = C[q * n + cX[k * ny + i]];
        }
        gemm_t_add(M + k * mI * ny, XIbar, Xbar, mI, ny, nc, mI, ny, 1.0);
        for (crp_int q = 0; q < nc; ++q) {
            memcpy(abar + q * la + k * mI, XIbar + q * mI, sizeof(double) * mI);
            memcpy(tbar + q * lt + k * ny, Xbar + q * ny, sizeof(double) * ny);
        }
        gemm_t_add(T + k * ny * ny, Xbar, x0bar, ny, ny, nc, ny, ny, 1.0);
    }
    memset(rhsbar, 0, sizeof(double) * ny * nc);
    gemm_t_add(Sinv, x0bar, rhsbar, ny, ny, nc, ny, ny, 1.0);
    for (crp_int q = 0; q < nc; ++q)
        for (crp_int i = 0; i < ny; ++i) Y[q * n + rB[i]] = rhsbar[q * ny + i];
    gemm_t_add(BXI, rhsbar, tbar + (K - 1) * ny, ny, ny, nc, ny, lt, -1.0);
    gemm_t_add(BI, rhsbar, abar + (K - 1) * mI, ny, mI, nc, ny, la, -1.0);
    for (crp_int k = K - 2; k >= 0; --k) {
        const double* next = tbar + (k + 1) * ny;
        for (crp_int q = 0; q < nc; ++q)
            for (crp_int i = 0; i < ny; ++i) Y[q * n + rC[k * ny + i]] = next[q * lt + i];
        gemm_t_add(Phi + k * ny * ny, next, tbar + k * ny, ny, ny, nc, lt, lt, 1.0);
        gemm_t_add(CI + k * ny * mI, next, abar + k * mI, ny, mI, nc, lt, la, -1.0);
    }
    for (crp_int k = 0; k < K; ++k) {
        for (crp_int q = 0; q < nc; ++q) memset(XIbar + q * mI, 0, sizeof(double) * mI);
        gemm_t_add(Binv + k * mI * mI, abar + k * mI, XIbar, mI, mI, nc, la, mI, 1.0);
        for (crp_int q = 0; q < nc; ++q)
            for (crp_int i = 0; i < mI; ++i) Y[q * n + rI[k * mI + i]] = XIbar[q * mI + i];
    }
}

/* x = K^-1 r by Gaussian elimination with partial pivoting (K is s x s, row-major, overwritten);
 * 0 when K is singular */
static int dense_solve(double* K, double* r, crp_int s) {
    for (crp_int c = 0; c < s; ++c) {
        crp_int piv = c;
        for (crp_int i = c + 1; i < s; ++i)
            if (fabs(K[i * s + c]) > fabs(K[piv * s + c])) piv = i;
        if (K[piv * s + c] == 0.0) return 0;
        if (piv != c) {
            for (crp_int j = 0; j < s; ++j) {
                double t = K[c * s + j]; K[c * s + j] = K[piv * s + j]; K[piv * s + j] = t;
            }
            double t = r[c]; r[c] = r[piv]; r[piv] = t;
        }
        for (crp_int i = c + 1; i < s; ++i) {
            double f = K[i * s + c] / K[c * s + c];
            if (f == 0.0) continue;
            for (crp_int j = c; j < s; ++j) K[i * s + j] -= f * K[c * s + j];
            r[i] -= f * r[c];
        }
    }
    for (crp_int c = s - 1; c >= 0; --c) {
        double v = r[c];
        for (crp_int j = c + 1; j < s; ++j) v -= K[c * s + j] * r[j];
        r[c] = v / K[c * s + c];
    }
    return 1;
}

/* warm_qp's first try (solvers/small_qp.py): min 1/2 sum h (x - ref)^2 s.t. A x = b, lo <= x <= hi
 * with the variables of ``fixed`` at their bounds; 1 with x when that active set is optimal */
static int active_set_qp(const double* h, const double* ref, const double* A, const double* b, const double* lo,
                         const double* hi, const int* fixed, crp_int n, crp_int m, double* x, double* work) {
    crp_int k = 0;
    for (crp_int i = 0; i < n; ++i) k += !fixed[i];
    if (k < m) return 0;
    crp_int s = k + m;
    double *K = work, *r = K + s * s, *grad = r + s;
    crp_int* F = (crp_int*)(grad + n);
    for (crp_int i = 0, j = 0; i < n; ++i)
        if (!fixed[i]) F[j++] = i;
    memset(K, 0, sizeof(double) * s * s);
    for (crp_int a = 0; a < k; ++a) {
        K[a * s + a] = h[F[a]];
        for (crp_int q = 0; q < m; ++q) K[a * s + k + q] = K[(k + q) * s + a] = A[q * n + F[a]];
    }
    for (crp_int i = 0; i < n; ++i) {
        int at_hi = fixed[i] && fabs(hi[i]) < fabs(lo[i]);
        x[i] = fixed[i] ? (at_hi ? hi[i] : lo[i]) : 0.0;
    }
    for (crp_int a = 0; a < k; ++a) r[a] = h[F[a]] * ref[F[a]];
    for (crp_int q = 0; q < m; ++q) {
        double v = b[q];
        for (crp_int i = 0; i < n; ++i)
            if (fixed[i]) v -= A[q * n + i] * x[i];
        r[k + q] = v;
    }
    if (!dense_solve(K, r, s)) return 0;
    double width = 0.0;
    for (crp_int i = 0; i < n; ++i) width = fmax(width, fabs(hi[i] - lo[i]));
    double span = 1e-12 * (1.0 + width);
    for (crp_int a = 0; a < k; ++a) {
        x[F[a]] = r[a];
        if (!(r[a] >= lo[F[a]] - span && r[a] <= hi[F[a]] + span)) return 0;
    }
    double gmax = 0.0, wrong = 0.0;
    for (crp_int i = 0; i < n; ++i) {
        double g = h[i] * (x[i] - ref[i]);
        for (crp_int q = 0; q < m; ++q) g += A[q * n + i] * r[k + q];
        grad[i] = g;
        gmax = fmax(gmax, fabs(g));
    }
    for (crp_int i = 0; i < n; ++i) {
        if (!fixed[i]) continue;
        int at_hi = fabs(hi[i]) < fabs(lo[i]);
        wrong = fmax(wrong, at_hi ? grad[i] : -grad[i]);
    }
    if (!(wrong <= 1e-12 * (1.0 + gmax))) return 0;
    for (crp_int i = 0; i < n; ++i) x[i] = fmin(fmax(x[i], lo[i]), hi[i]);
    return 1;
}

/* The iterations of one inverse solve from the state in the buffers (see the header).
 * w, p (act at p[act0..]), G: residual at (w, p), D: n x n_t, dG/d act at (w, p) (kept for phase 1,
 * which may come in a later call), E: 3 x n row-major tip rows, target, weights (3), axes (m),
 * lo, hi, span (n_t), fixed (n_t: active set of the last QP), du (n_t), A (m x n_t), b (m),
 * h, ref, qlo, qhi (n_t). */
int crp_sqp(double* st, int* si, double* p, double* w, double* G, double* D, const double* F,
            const crp_int* dims, const crp_int* idx, const double* E, const double* target, const double* weights,
            const int* axes, const double* lo, const double* hi, const double* span, const int* fixed, double* du,
            double* A, double* b, double* h, double* ref, double* qlo, double* qhi) {
    crp_int n = dims[0], K = dims[1], ny = dims[2], mI = dims[3];
    crp_int n_t = si[SI_NT], m = si[SI_M];
    double L = st[ST_L], tol = st[ST_TOL];
    double* u = p + si[SI_ACT0];
    crp_int sz_arg, sz_res, sz_iw, sz_w, d_arg, d_res, d_iw, d_w;
    RESIDUAL_WORK(&sz_arg, &sz_res, &sz_iw, &sz_w);
    DGDACT_WORK(&d_arg, &d_res, &d_iw, &d_w);
    if (d_arg > sz_arg) sz_arg = d_arg;
    if (d_res > sz_res) sz_res = d_res;
    if (d_iw > sz_iw) sz_iw = d_iw;
    if (d_w > sz_w) sz_w = d_w;
    crp_int qp_work = (n_t + m) * (n_t + m) + (n_t + m) + n_t + n_t + 1;
    crp_int wr = m > 1 ? 2 * m : 2, wk = m > 2 ? m : 2;   /* columns of R, and of the solves' work */
    crp_int scratch = n * wr + wk * (K * mI + K * ny + 3 * ny + mI) + qp_work + sz_w;
    double* buf = malloc(sizeof(double) * scratch);
    const double** arg = malloc(sizeof(double*) * (sz_arg > 2 ? sz_arg : 2));
    double** res = malloc(sizeof(double*) * (sz_res > 2 ? sz_res : 2));
    crp_int* iw = malloc(sizeof(crp_int) * (sz_iw > 0 ? sz_iw : 1));
    if (!buf || !arg || !res || !iw) {
        free(buf); free(arg); free(res); free(iw);
        return -1;
    }
    residual_mem mem = {arg, res, iw, buf + scratch - sz_w};
    double *R = buf, *a = R + n * wr, *t = a + wk * K * mI, *tmp = t + wk * K * ny;
    double* qp = tmp + wk * (3 * ny + mI);
    int phase = si[SI_PHASE], outcome = 0;
    while (1) {
        if (phase == 0) {
            if (si[SI_ITERS] >= si[SI_MAX_ITER]) { outcome = 0; break; }
            if (!si[SI_HAVE_FACTOR]) { outcome = 1; break; }   /* Python factors, sets fresh, residual */
            si[SI_ITERS] += 1;
            arg[0] = w; arg[1] = p; res[0] = D;
            DGDACT(arg, res, iw, mem.w, 0);
            /* adjoint rows of the constrained tip axes: Y = J^-T E_axes^T, then E S = -Y^T D */
            for (crp_int q = 0; q < m; ++q) memcpy(R + q * n, E + axes[q] * n, sizeof(double) * n);
            double* Y = R + m * n;
            condensed_solve_transposed_multi(F, dims, idx, R, Y, m, a, t, tmp);
            for (crp_int q = 0; q < m; ++q) {
                const double *e = E + axes[q] * n, *y = Y + q * n;
                double ew = 0.0, yg = 0.0;
                for (crp_int i = 0; i < n; ++i) { ew += e[i] * w[i]; yg += y[i] * G[i]; }
                b[q] = (target[axes[q]] - L * (ew - yg)) * weights[axes[q]] / L;
                for (crp_int j = 0; j < n_t; ++j) {
                    const double* d = D + j * n;
                    double v = 0.0;
                    for (crp_int i = 0; i < n; ++i) v += y[i] * d[i];
                    A[q * n_t + j] = L * -v * weights[axes[q]] / L;
                }
            }
            for (crp_int j = 0; j < n_t; ++j) {
                double trust = 0.25 * span[j];
                h[j] = 1.0 / (span[j] * span[j]);
                ref[j] = lo[j] - u[j];
                qlo[j] = fmax(lo[j] - u[j], -trust);
                qhi[j] = fmin(hi[j] - u[j], trust);
            }
            if (!si[SI_HAVE_ACTIVE] || !active_set_qp(h, ref, A, b, qlo, qhi, fixed, n_t, m, du, qp)) {
                outcome = 2;   /* Python solves the QP, then phase 1 */
                break;
            }
            phase = 1;
        }
        if (phase == 1) {
            double step = 0.0;
            for (crp_int j = 0; j < n_t; ++j) {
                du[j] = fmin(fmax(u[j] + du[j], lo[j]), hi[j]) - u[j];
                step = fmax(step, fabs(du[j]) / span[j]);
            }
            /* w <- w + w_newton + S du = w - J^-1 (G + dG/d act du): one column */
            for (crp_int i = 0; i < n; ++i) {
                double v = G[i];
                for (crp_int j = 0; j < n_t; ++j) v += D[j * n + i] * du[j];
                R[i] = v;
            }
            condensed_solve(F, dims, idx, R, R + n, a, t, tmp);
            for (crp_int i = 0; i < n; ++i) w[i] -= R[n + i];
            for (crp_int j = 0; j < n_t; ++j) u[j] += du[j];
            st[ST_STEP] = step;
            st[ST_NORM] = residual(&mem, w, p, G);
            if (st[ST_NORM] > 1e-3) { outcome = 3; break; }    /* Python projects, then phase 2 */
            phase = 2;
        } else if (phase == 2) {
            st[ST_NORM] = residual(&mem, w, p, G);
        }
        /* phase 2: the tests of the iteration */
        double err2 = 0.0;
        for (crp_int q = 0; q < m; ++q) {
            const double* e = E + axes[q] * n;
            double tip = 0.0;
            for (crp_int i = 0; i < n; ++i) tip += e[i] * w[i];
            double d = (target[axes[q]] - L * tip) * weights[axes[q]];
            err2 += d * d;
        }
        double err = sqrt(err2), step = st[ST_STEP], norm = st[ST_NORM];
        st[ST_ERR] = err;
        double measure = err / L + norm + step;
        if (!si[SI_FRESH] && measure > 0.25 * st[ST_PROGRESS]) si[SI_HAVE_FACTOR] = 0;
        st[ST_PROGRESS] = measure;
        phase = 0;
        if (err <= tol && step < (si[SI_FRESH] ? 1e-3 : 1e-7) && norm <= 1e-9) break;
        if (step < 1e-12 && norm <= 1e-9) break;
        si[SI_STALLED] = err > 0.999 * st[ST_LAST_ERR] ? si[SI_STALLED] + 1 : 0;
        st[ST_LAST_ERR] = fmin(st[ST_LAST_ERR], err);
        if (si[SI_STALLED] > 8) break;
        si[SI_FRESH] = 0;
    }
    si[SI_PHASE] = phase;
    free(buf); free(arg); free(res); free(iw);
    return outcome;
}
