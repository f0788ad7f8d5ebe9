/*
 * The exact control law's per-node problem, compiled: the primal-dual active-set method of
 * `pdas.pdas_numpy` (Hintermueller, Ito and Kunisch, 2002), node by node.
 *
 *     minimise tau^T tau + q^T tau   subject to   A tau + b >= 0
 *
 * Arrays are C-ordered, one node after the other: q (m, n), A (m, k, n), b (m, k),
 * active (m, k) in and out, tau (m, n), lam (m, k). status (m): 1 converged, 0 no KKT point
 * found within the iterations, 2 a working-set system was singular (the caller solves that
 * node again with the NumPy method, whose least-squares fallback handles it).
 *
 * Each step is that of the NumPy method, so both give the same result to rounding: the
 * multipliers of the working set W solve (A_W A_W^T / 2) lam_W = -g_W(tau_0) from
 * tau_0 = -q / 2; the next W is the rows with lam_j - c_j g_j > 0 (c_j = 2 / |A_j|^2), the
 * n of the highest score when there are more.
 */

#include <math.h>

#define CBP_PDAS_MAX_ROWS 64
#define CBP_PDAS_MAX_CABLES 16

/* Solve the r x r system M x = rhs (row-major, overwritten) by Gaussian elimination with
 * partial pivoting; return 0 when a pivot is exactly zero (as LAPACK's getrf). */
static int solve_small(int r, double *M, double *rhs)
{
    for (int c = 0; c < r; ++c) {
        int p = c;
        for (int i = c + 1; i < r; ++i)
            if (fabs(M[i * r + c]) > fabs(M[p * r + c]))
                p = i;
        if (M[p * r + c] == 0.0)
            return 0;
        if (p != c) {
            for (int j = 0; j < r; ++j) {
                double t = M[c * r + j];
                M[c * r + j] = M[p * r + j];
                M[p * r + j] = t;
            }
            double t = rhs[c];
            rhs[c] = rhs[p];
            rhs[p] = t;
        }
        for (int i = c + 1; i < r; ++i) {
            double f = M[i * r + c] / M[c * r + c];
            if (f == 0.0)
                continue;
            for (int j = c + 1; j < r; ++j)
                M[i * r + j] -= f * M[c * r + j];
            rhs[i] -= f * rhs[c];
        }
    }
    for (int c = r - 1; c >= 0; --c) {
        double s = rhs[c];
        for (int j = c + 1; j < r; ++j)
            s -= M[c * r + j] * rhs[j];
        rhs[c] = s / M[c * r + c];
    }
    return 1;
}

/* One node; returns its status. */
static int pdas_node(int k, int n, const double *q, const double *A, const double *b,
                     unsigned char *active, double *tau, double *lam, int iterations,
                     double tol_rel, double tol_margin)
{
    double tau0[CBP_PDAS_MAX_CABLES], g0[CBP_PDAS_MAX_ROWS], c[CBP_PDAS_MAX_ROWS];
    double G[CBP_PDAS_MAX_ROWS * CBP_PDAS_MAX_ROWS], lt[CBP_PDAS_MAX_ROWS];
    double gt[CBP_PDAS_MAX_ROWS], score[CBP_PDAS_MAX_ROWS];
    double M[CBP_PDAS_MAX_CABLES * CBP_PDAS_MAX_CABLES], x[CBP_PDAS_MAX_ROWS];
    int W[CBP_PDAS_MAX_ROWS];
    double qmax = 0.0;
    int status = 0;
    for (int i = 0; i < n; ++i) {
        tau0[i] = -0.5 * q[i];
        if (fabs(q[i]) > qmax)
            qmax = fabs(q[i]);
    }
    double tol = tol_rel * (1.0 + qmax);
    for (int j = 0; j < k; ++j) {
        double s = b[j];
        for (int i = 0; i < n; ++i)
            s += A[j * n + i] * tau0[i];
        g0[j] = s;
    }
    for (int j = 0; j < k; ++j)
        for (int l = 0; l <= j; ++l) {
            double s = 0.0;
            for (int i = 0; i < n; ++i)
                s += A[j * n + i] * A[l * n + i];
            G[j * k + l] = G[l * k + j] = 0.5 * s;
        }
    for (int j = 0; j < k; ++j)
        c[j] = 1.0 / (G[j * k + j] > 1e-300 ? G[j * k + j] : 1e-300);
    for (int it = 0; it < iterations; ++it) {
        int r = 0;
        for (int j = 0; j < k; ++j) {
            lt[j] = 0.0;
            if (active[j])
                W[r++] = j;
        }
        if (r > n)
            return 2;   /* more rows than torques: dependent (a start set from outside) */
        if (r) {
            for (int a = 0; a < r; ++a) {
                for (int d = 0; d < r; ++d)
                    M[a * r + d] = G[W[a] * k + W[d]];
                x[a] = -g0[W[a]];
            }
            if (!solve_small(r, M, x))
                return 2;
            for (int a = 0; a < r; ++a)
                lt[W[a]] = x[a];
        }
        int ok = 1;
        for (int j = 0; j < k; ++j) {
            double s = g0[j];
            for (int a = 0; a < r; ++a)
                s += G[j * k + W[a]] * lt[W[a]];
            gt[j] = s;
            if (!(lt[j] >= -tol) || !(s >= -tol_margin))    /* NaN: not ok */
                ok = 0;
        }
        for (int j = 0; j < k; ++j)
            lam[j] = lt[j];
        if (ok) {
            status = 1;
            break;
        }
        int count = 0;
        for (int j = 0; j < k; ++j) {
            score[j] = lt[j] - c[j] * gt[j];
            active[j] = score[j] > 0.0;
            count += active[j];
        }
        /* at most n rows: the n of the highest score (independent rows, else singular) */
        while (count > n) {
            int worst = -1;
            for (int j = 0; j < k; ++j)
                if (active[j] && (worst < 0 || score[j] < score[worst]))
                    worst = j;
            active[worst] = 0;
            --count;
        }
    }
    for (int i = 0; i < n; ++i) {
        double s = tau0[i];
        for (int j = 0; j < k; ++j)
            s += 0.5 * A[j * n + i] * lam[j];
        tau[i] = s;
    }
    for (int j = 0; j < k; ++j)
        lam[j] = active[j] ? (lam[j] > 0.0 ? lam[j] : 0.0) : 0.0;
    return status;
}

/* All nodes; returns -1 if k or n exceed the fixed sizes (nothing computed), else 0. */
int cbp_pdas(int m, int k, int n, const double *q, const double *A, const double *b,
             unsigned char *active, double *tau, double *lam, unsigned char *status,
             int iterations, double tol_rel, double tol_margin)
{
    if (k > CBP_PDAS_MAX_ROWS || n > CBP_PDAS_MAX_CABLES)
        return -1;
    for (int node = 0; node < m; ++node)
        status[node] = (unsigned char)pdas_node(
            k, n, q + node * n, A + node * k * n, b + node * k, active + node * k,
            tau + node * n, lam + node * k, iterations, tol_rel, tol_margin);
    return 0;
}
