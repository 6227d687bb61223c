/* mmpc_riccati.h - the "daqp" route's change of variables (mmpc_riccati.c); not part of the API.
 *
 * A Riccati recursion of the step's QP without its inequalities gives the unconstrained optimum (zu, uu) and
 * u_k = uu_k + K_k dz_k + L_k^-T y_k, under which every dynamically feasible trajectory is a point y of a
 * least-distance problem (cost J* + 0.5 |y|^2). mmpc_qp_daqp.c builds the LDP's rows with mmpc_riccati_row, solves
 * it with DAQP and maps its solution back with mmpc_riccati_primal.
 */
#ifndef MMPC_RICCATI_H
#define MMPC_RICCATI_H

#include "mmpc_internal.h"

#define NY (NU * NH) /* LDP variables (hard wheel rows) */
#define ROW_U 0      /* a torque row */
#define ROW_W 1      /* a wheel-speed row */

typedef struct {
    double Li[NH * NU * NU];    /* inverses of the Cholesky factors of Huu_k (lower, column-major) */
    double K[NH * NU * NZ];     /* feedback gains */
    double kff[NH * NU];        /* feed-forward terms */
    double Acl[NH * NZ * NZ];   /* closed loop A_k + B_k K_k */
    double zu[(NH + 1) * NZ];   /* unconstrained optimum: states */
    double uu[NH * NU];         /*                        inputs */
    double zsol[(NH + 1) * NZ]; /* the constrained solution (mmpc_riccati_primal, mmpc_riccati_held) */
    double usol[NH * NU];
} mmpc_riccati;

/* The recursion of the QP of s and its unconstrained optimum from s->z0. 0 if some Huu_k is not positive. */
int mmpc_riccati_solve(mmpc_riccati *q, const mmpc_solver *s);

/* The row (NY) in y of the torque (type ROW_U, stage 0..NH-1) or wheel-speed (ROW_W, stage 1..NH) constraint
 * idx: its value is row . y plus the unconstrained optimum's. One adjoint sweep from the stage down to 0. */
void mmpc_riccati_row(const mmpc_riccati *q, const mmpc_solver *s, int type, int stage, int idx, double *row);

/* The trajectory of the LDP point y (NY): usol = uu + du, zsol = zu + dz. */
void mmpc_riccati_primal(mmpc_riccati *q, const mmpc_solver *s, const double *y);

/* Stage k's Q-function from the value function (P, p) of stage k + 1: Huu = Rz + B'PB (symmetrized),
 * Hux = Sz + B'PA, gu = rz + B'(Pb + p); PA = P A and Pb = P b + p come out too (the value update takes them). */
void mmpc_stage_q(const mmpc_solver *s, int k, const double *P, const double *p, double *PA, double *Pb,
                  double *Huu, double *Hux, double *gu);

/* The small dense kernels the recursions share (column-major): C (m x n) += A (m x p) B (p x n), written as
 * column updates (axpy) that the compiler can vectorize; T = A' for A (m x n). Inline, so that every call, whose
 * sizes are compile-time constants, is specialized to them (unrolled) in each file that uses it. */
static inline void mmpc_gemm_acc(int m, int n, int p, const double *A, const double *B, double *C)
{
    int i, j, l;
    for (j = 0; j < n; j++)
        for (l = 0; l < p; l++) {
            const double b = B[l + p * j];
            for (i = 0; i < m; i++)
                C[i + m * j] += A[i + m * l] * b;
        }
}

static inline void mmpc_transpose(int m, int n, const double *A, double *T)
{
    int i, j;
    for (j = 0; j < n; j++)
        for (i = 0; i < m; i++)
            T[j + n * i] = A[i + m * j];
}

/* Li = L^-1 for the Cholesky factor L of an NU x NU matrix (0 if it is not positive definite). */
int mmpc_chol_inv_nu(const double *H, double *Li);

/* A stage's stationary policy with no row held: K = -Huu^-1 Hux (NU x NZ), kf = -Huu^-1 gu (overwritten), and
 * Li = L^-1 for Huu = L L'. 0 if Huu is not positive definite. */
int mmpc_lq_policy(const double *Huu, const double *Hux, const double *gu, double *Li, double *K, double *kf);

#endif
