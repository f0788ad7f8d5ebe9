/*
 * The exact control law and the right-hand side of the BVP in one call (`law.py`).
 *
 * Compiled after the CasADi code of cbp_law_affine (the margins g = A tau + b and the
 * gradient q of psi_2^T X_ddot at one state, `limits._build_limit_functions`) and cbp_law_f
 * (the canonical right-hand side with given torques and multipliers), and after pdas.c
 * (the per-node QP). At each node: q, A, b from the model; the exact law's torques and
 * multipliers on the rows of the limits that are on; f. Arrays are C-ordered, node first:
 * y (m, n_y), active (m, r) in and out, q (m, n), A (m, k, n), b (m, k), tau (m, n),
 * lam (m, k), f (m, n_y) (may be NULL: the law only), status (m) as cbp_pdas. f is
 * computed only at nodes of status 1.
 */

#include <stdlib.h>
#include <string.h>

/* Scatter the nonzeros of a CasADi output (compact sparsity: dense if sp[2] == 1) into a
 * dense row-major (rows x cols) array. */
static void cbp_scatter(const casadi_int *sp, const double *nz, double *dense)
{
    casadi_int rows = sp[0], cols = sp[1];
    if (sp[2] == 1) {
        for (casadi_int j = 0; j < cols; ++j)
            for (casadi_int i = 0; i < rows; ++i)
                dense[i * cols + j] = nz[j * rows + i];
        return;
    }
    const casadi_int *colind = sp + 2, *row = sp + 3 + cols;
    memset(dense, 0, sizeof(double) * (size_t)(rows * cols));
    for (casadi_int j = 0; j < cols; ++j)
        for (casadi_int el = colind[j]; el < colind[j + 1]; ++el)
            dense[row[el] * cols + j] = nz[el];
}

static casadi_int cbp_nnz(const casadi_int *sp)
{
    return sp[2] == 1 ? sp[0] * sp[1] : sp[2 + sp[1]];
}

/* Returns 0, or -1 when the sizes do not fit (nothing computed), -2 out of memory. */
int cbp_law(int m, int n, int n_y, int k, int r, const int *rows, const double *y,
            const double *mc, const double *theta, const double *lim, unsigned char *active,
            double *q, double *A, double *b, double *tau, double *lam, double *f,
            unsigned char *status, int iterations, double tol_rel, double tol_margin)
{
    if (r > CBP_PDAS_MAX_ROWS || n > CBP_PDAS_MAX_CABLES)
        return -1;
    casadi_int a_arg, a_res, a_iw, a_w, f_arg, f_res, f_iw, f_w;
    cbp_law_affine_work(&a_arg, &a_res, &a_iw, &a_w);
    cbp_law_f_work(&f_arg, &f_res, &f_iw, &f_w);
    const casadi_int *sp_q = cbp_law_affine_sparsity_out(0);
    const casadi_int *sp_A = cbp_law_affine_sparsity_out(1);
    const casadi_int *sp_b = cbp_law_affine_sparsity_out(2);
    const casadi_int *sp_f = cbp_law_f_sparsity_out(0);
    casadi_int n_iw = a_iw > f_iw ? a_iw : f_iw, n_w = a_w > f_w ? a_w : f_w;
    casadi_int nnz = cbp_nnz(sp_q) + cbp_nnz(sp_A) + cbp_nnz(sp_b) + cbp_nnz(sp_f);
    casadi_int n_arg = a_arg > f_arg ? a_arg : f_arg, n_res = a_res > f_res ? a_res : f_res;
    double *w = malloc(sizeof(double) * (size_t)(n_w + nnz + 1));
    casadi_int *iw = malloc(sizeof(casadi_int) * (size_t)(n_iw + 1));
    const double **arg = malloc(sizeof(double *) * (size_t)(n_arg + 1));
    double **res = malloc(sizeof(double *) * (size_t)(n_res + 1));
    if (!w || !iw || !arg || !res) {
        free(w);
        free(iw);
        free(arg);
        free(res);
        return -2;
    }
    double *nz_q = w + n_w, *nz_A = nz_q + cbp_nnz(sp_q), *nz_b = nz_A + cbp_nnz(sp_A);
    double *nz_f = nz_b + cbp_nnz(sp_b);
    double A_rows[CBP_PDAS_MAX_ROWS * CBP_PDAS_MAX_CABLES], b_rows[CBP_PDAS_MAX_ROWS];
    double lam_rows[CBP_PDAS_MAX_ROWS];
    for (int node = 0; node < m; ++node) {
        const double *y_i = y + (size_t)node * n_y;
        double *q_i = q + (size_t)node * n, *A_i = A + (size_t)node * k * n;
        double *b_i = b + (size_t)node * k, *tau_i = tau + (size_t)node * n;
        double *lam_i = lam + (size_t)node * k;
        arg[0] = y_i;
        arg[1] = mc;
        arg[2] = theta;
        arg[3] = lim;
        res[0] = nz_q;
        res[1] = nz_A;
        res[2] = nz_b;
        cbp_law_affine(arg, res, iw, w, 0);
        cbp_scatter(sp_q, nz_q, q_i);
        cbp_scatter(sp_A, nz_A, A_i);
        cbp_scatter(sp_b, nz_b, b_i);
        for (int j = 0; j < r; ++j) {
            memcpy(A_rows + j * n, A_i + rows[j] * n, sizeof(double) * (size_t)n);
            b_rows[j] = b_i[rows[j]];
        }
        status[node] = (unsigned char)pdas_node(r, n, q_i, A_rows, b_rows,
                                                 active + (size_t)node * r, tau_i, lam_rows,
                                                 iterations, tol_rel, tol_margin);
        memset(lam_i, 0, sizeof(double) * (size_t)k);
        for (int j = 0; j < r; ++j)
            lam_i[rows[j]] = lam_rows[j];
        if (f && status[node] == 1) {
            arg[0] = y_i;
            arg[1] = tau_i;
            arg[2] = lam_i;
            arg[3] = mc;
            arg[4] = theta;
            arg[5] = lim;
            res[0] = nz_f;
            cbp_law_f(arg, res, iw, w, 0);
            cbp_scatter(sp_f, nz_f, f + (size_t)node * n_y);
        }
    }
    free(w);
    free(iw);
    free(arg);
    free(res);
    return 0;
}
