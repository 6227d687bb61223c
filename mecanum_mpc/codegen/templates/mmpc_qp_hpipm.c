/* mmpc_qp_hpipm.c - the "hpipm" QP route: HPIPM's sparse OCP QP interior-point solver through its own C API.
 *
 * x_0 is eliminated (stage 0 has no state); the wheel-speed rows are general constraints with HPIPM's native
 * soft-constraint slacks (a lower and an upper slack: at the optimum at most one of them is non-zero, so their
 * sum is the problem's s_k and the optimum is the same). mmpc_route_create allocates one block for HPIPM's
 * dimensions, QP, solution, arguments and workspace and sets the constant data (weights, bounds, constraint
 * matrices); solving allocates nothing. Exact to HPIPM's tolerances (mmpc_config.h).
 */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "hpipm_d_ocp_qp.h"
#include "hpipm_d_ocp_qp_dim.h"
#include "hpipm_d_ocp_qp_ipm.h"
#include "hpipm_d_ocp_qp_sol.h"

#include "mmpc_internal.h"

#ifndef MMPC_HPIPM_WARM_START
#define MMPC_HPIPM_WARM_START 0
#endif
#ifndef MMPC_HPIPM_RIC_ALG
#define MMPC_HPIPM_RIC_ALG 1
#endif

struct mmpc_route {
    void *qp_mem; /* the one block */
    struct d_ocp_qp_dim dim;
    struct d_ocp_qp qp;
    struct d_ocp_qp_sol sol;
    struct d_ocp_qp_ipm_arg arg;
    struct d_ocp_qp_ipm_ws ws;
    double xz[NZ], tmpz[NZ];
    size_t bytes; /* allocated by mmpc_route_create */
};

/* p rounded up to the next 64-byte boundary */
static char *align64(void *p)
{
    return (char *)(((uintptr_t)p + 63) & ~(uintptr_t)63);
}

static void hp_dims(struct d_ocp_qp_dim *dim)
{
    int k;
    for (k = 0; k <= NH; k++) {
        d_ocp_qp_dim_set_nx(k, k == 0 ? 0 : NZ, dim);
        d_ocp_qp_dim_set_nu(k, k < NH ? NU : 0, dim);
        d_ocp_qp_dim_set_nbx(k, 0, dim);
        d_ocp_qp_dim_set_nbu(k, k < NH ? NU : 0, dim);
        d_ocp_qp_dim_set_ng(k, k == 0 ? 0 : NW, dim);
        d_ocp_qp_dim_set_ns(k, (MMPC_SOFT && k > 0) ? NW : 0, dim);
        d_ocp_qp_dim_set_nbxe(k, 0, dim);
        d_ocp_qp_dim_set_nbue(k, 0, dim);
        d_ocp_qp_dim_set_nge(k, 0, dim);
    }
}

static void hp_set_args(struct d_ocp_qp_ipm_arg *arg)
{
    int iter_max = MMPC_HPIPM_ITER_MAX, warm_start = MMPC_HPIPM_WARM_START, pred_corr = 1;
    int ric_alg = MMPC_HPIPM_RIC_ALG;
    double mu0 = MMPC_HPIPM_MU0, tol_stat = MMPC_HPIPM_TOL_STAT, tol_eq = MMPC_HPIPM_TOL_EQ;
    double tol_ineq = MMPC_HPIPM_TOL_INEQ, tol_comp = MMPC_HPIPM_TOL_COMP, reg_prim = 1e-15;
    d_ocp_qp_ipm_arg_set_default((enum hpipm_mode)MMPC_HPIPM_MODE, arg);
    d_ocp_qp_ipm_arg_set_iter_max(&iter_max, arg);
    arg->stat_max = iter_max;
    d_ocp_qp_ipm_arg_set_mu0(&mu0, arg);
    d_ocp_qp_ipm_arg_set_tol_stat(&tol_stat, arg);
    d_ocp_qp_ipm_arg_set_tol_eq(&tol_eq, arg);
    d_ocp_qp_ipm_arg_set_tol_ineq(&tol_ineq, arg);
    d_ocp_qp_ipm_arg_set_tol_comp(&tol_comp, arg);
    d_ocp_qp_ipm_arg_set_reg_prim(&reg_prim, arg);
    d_ocp_qp_ipm_arg_set_warm_start(&warm_start, arg);
    d_ocp_qp_ipm_arg_set_pred_corr(&pred_corr, arg);
    d_ocp_qp_ipm_arg_set_ric_alg(&ric_alg, arg);
}

static void hp_set_weights(mmpc_route *q, mmpc_solver *s)
{
    int k;
    for (k = 0; k <= NH; k++) {
        if (k > 0)
            d_ocp_qp_set_Q(k, k == NH ? s->QzN : s->Qzk + k * NZ * NZ, &q->qp);
        if (k < NH) {
            d_ocp_qp_set_R(k, s->Rzk + k * NU * NU, &q->qp);
            if (k > 0)
                d_ocp_qp_set_S(k, s->Sz, &q->qp);
        }
    }
}

/* Bounds and constraint rows that depend on the parameters (torque and wheel-speed limits, J); the route
 * interface's parameter update, and part of mmpc_route_create. */
void mmpc_route_set_params(mmpc_route *q, mmpc_solver *s)
{
    double lbu[NU], ubu[NU], lg[NW], ug[NW], C[NW * NZ], D[NW * NU];
    int idxbu[NU];
    int k, i, j;
    const double tmax = s->p[6], wmax = s->p[7];
    for (i = 0; i < NU; i++) {
        idxbu[i] = i;
        lbu[i] = -tmax;
        ubu[i] = tmax;
    }
    memset(C, 0, sizeof(C));
    memset(D, 0, sizeof(D));
    for (i = 0; i < NW; i++) {
        lg[i] = -wmax;
        ug[i] = wmax;
        for (j = 0; j < 3; j++)
            C[i + NW * (3 + j)] = s->J[i + NW * j];
    }
    for (k = 0; k <= NH; k++) {
        if (k < NH) {
            d_ocp_qp_set_idxbu(k, idxbu, &q->qp);
            d_ocp_qp_set_lbu(k, lbu, &q->qp);
            d_ocp_qp_set_ubu(k, ubu, &q->qp);
        }
        if (k > 0) {
            d_ocp_qp_set_C(k, C, &q->qp);
            if (k < NH)
                d_ocp_qp_set_D(k, D, &q->qp);
            d_ocp_qp_set_lg(k, lg, &q->qp);
            d_ocp_qp_set_ug(k, ug, &q->qp);
        }
    }
#if MMPC_SOFT
    {
        double Z[NW], z[NW], zero[NW];
        int rev[NU + NW];
        for (i = 0; i < NW; i++) {
            Z[i] = 2.0 * MMPC_SLACK_L2; /* HPIPM: 0.5 s' Z s + z' s */
            z[i] = MMPC_SLACK_L1;
            zero[i] = 0.0;
        }
        for (k = 1; k <= NH; k++) {
            int nb = (k < NH) ? NU : 0;
            for (i = 0; i < nb; i++)
                rev[i] = -1;
            for (i = 0; i < NW; i++)
                rev[nb + i] = i;
            d_ocp_qp_set_idxs_rev(k, rev, &q->qp);
            d_ocp_qp_set_Zl(k, Z, &q->qp);
            d_ocp_qp_set_Zu(k, Z, &q->qp);
            d_ocp_qp_set_zl(k, z, &q->qp);
            d_ocp_qp_set_zu(k, z, &q->qp);
            d_ocp_qp_set_lls(k, zero, &q->qp);
            d_ocp_qp_set_lus(k, zero, &q->qp);
        }
    }
#endif
}

/* Load the step's dynamics and gradients (x_0 eliminated: b_0 <- Az_0 z_0 + bz_0, r_0 <- rz_0 + Sz z_0). */
static void hp_load(mmpc_route *q, mmpc_solver *s)
{
    double r0[NU];
    int k, i, j;
    for (k = 0; k < NH; k++) {
        if (k == 0) {
            const double *A0 = s->Az;
            for (i = 0; i < NZ; i++) {
                double v = s->bz[i];
                for (j = 0; j < NZ; j++)
                    v += A0[i + NZ * j] * s->z0[j];
                q->tmpz[i] = v;
            }
            d_ocp_qp_set_b(0, q->tmpz, &q->qp);
        } else {
            d_ocp_qp_set_A(k, s->Az + k * NZ * NZ, &q->qp);
            d_ocp_qp_set_b(k, s->bz + k * NZ, &q->qp);
        }
        d_ocp_qp_set_B(k, s->Bz + k * NZ * NU, &q->qp);
    }
    for (k = 1; k <= NH; k++)
        d_ocp_qp_set_q(k, s->qz + k * NZ, &q->qp);
    for (k = 1; k < NH; k++)
        d_ocp_qp_set_r(k, s->rz + k * NU, &q->qp);
    for (i = 0; i < NU; i++) {
        double v = s->rz[i];
        for (j = 0; j < NZ; j++)
            v += s->Sz[i + NU * j] * s->z0[j];
        r0[i] = v;
    }
    d_ocp_qp_set_r(0, r0, &q->qp);
}

static int hp_status(int hpipm_status)
{
    switch (hpipm_status) {
    case 0: return MMPC_SUCCESS;
    case 1: return MMPC_QP_MAX_ITER;
    case 2: return MMPC_QP_MIN_STEP;
    case 3: return MMPC_QP_NAN;
    case 4: return MMPC_QP_INCONSISTENT;
    default: return MMPC_QP_OTHER;
    }
}

/* Solve with HPIPM; on success the solution goes to s->xbar/ubar (x_0 = x_hat) and the slacks to s->slack. */
int mmpc_route_solve(mmpc_route *q, mmpc_solver *s, const double *x_hat, mmpc_info *info)
{
    int k, i, hstatus = 0, iters = 0, status, budget_binds;
    double res;
    hp_load(q, s);
#if MMPC_HPIPM_WARM_START
    for (k = 0; k < NH; k++)
        d_ocp_qp_sol_set_u(k, s->ubar + k * NU, &q->sol);
    for (k = 1; k <= NH; k++) {
        memset(q->xz, 0, sizeof(q->xz));
        memcpy(q->xz, s->xbar + k * NX, NX * sizeof(double));
        d_ocp_qp_sol_set_x(k, q->xz, &q->sol);
    }
#endif
    /* the step's iteration budget caps the interior point's iterations (HPIPM has no deadline of its own) */
    {
        int limit = MMPC_HPIPM_ITER_MAX, left = mmpc_budget_iterations_left(s, info->iterations);
        budget_binds = left < limit;
        if (budget_binds)
            limit = left > 0 ? left : 0;
        d_ocp_qp_ipm_arg_set_iter_max(&limit, &q->arg);
        q->arg.stat_max = limit > 0 ? limit : 1;
    }
    d_ocp_qp_ipm_solve(&q->qp, &q->sol, &q->arg, &q->ws);
    info->qp_rounds = 1;
    d_ocp_qp_ipm_get_status(&q->ws, &hstatus);
    d_ocp_qp_ipm_get_iter(&q->ws, &iters);
    info->qp_status = hstatus;
    info->iterations += iters;
    d_ocp_qp_ipm_get_max_res_stat(&q->ws, &res);
    info->qp_res[0] = res;
    d_ocp_qp_ipm_get_max_res_eq(&q->ws, &res);
    info->qp_res[1] = res;
    d_ocp_qp_ipm_get_max_res_ineq(&q->ws, &res);
    info->qp_res[2] = res;
    d_ocp_qp_ipm_get_max_res_comp(&q->ws, &res);
    info->qp_res[3] = res;
    status = hp_status(hstatus);
    if (status == MMPC_QP_MAX_ITER && budget_binds)
        status = MMPC_BUDGET_EXHAUSTED; /* the interior point's last iterate is the best the step has */
    if (status != MMPC_SUCCESS && status != MMPC_BUDGET_EXHAUSTED)
        return status;
    memcpy(s->xbar, x_hat, NX * sizeof(double));
    for (k = 0; k < NH; k++)
        d_ocp_qp_sol_get_u(k, &q->sol, s->ubar + k * NU);
    for (k = 1; k <= NH; k++) {
        d_ocp_qp_sol_get_x(k, &q->sol, q->xz);
        memcpy(s->xbar + k * NX, q->xz, NX * sizeof(double));
    }
    memset(s->slack, 0, sizeof(s->slack));
    info->max_slack = 0.0;
#if MMPC_SOFT
    for (k = 1; k <= NH; k++) {
        double sl[NW], su[NW];
        d_ocp_qp_sol_get_sl(k, &q->sol, sl);
        d_ocp_qp_sol_get_su(k, &q->sol, su);
        for (i = 0; i < NW; i++) {
            double v = sl[i] + su[i];
            s->slack[(k - 1) * NW + i] = v;
            if (v > info->max_slack)
                info->max_slack = v;
        }
    }
#else
    (void)i;
#endif
    return status;
}

/* HPIPM's memory: one block, each part 64-byte aligned (HPIPM/BLASFEO want cache-line alignment). */
static int hp_create(mmpc_route *q, mmpc_solver *s)
{
    size_t sz_dim, sz_qp, sz_sol, sz_arg, sz_ws, total;
    char *c;
    sz_dim = d_ocp_qp_dim_memsize(NH) + 64;
    {
        /* the dims first: every other memsize depends on them */
        void *dim_mem = calloc(1, sz_dim + 64);
        struct d_ocp_qp_dim dim_tmp;
        struct d_ocp_qp_ipm_arg arg_tmp;
        if (dim_mem == NULL)
            return 0;
        d_ocp_qp_dim_create(NH, &dim_tmp, align64(dim_mem));
        hp_dims(&dim_tmp);
        sz_qp = d_ocp_qp_memsize(&dim_tmp) + 64;
        sz_sol = d_ocp_qp_sol_memsize(&dim_tmp) + 64;
        sz_arg = d_ocp_qp_ipm_arg_memsize(&dim_tmp) + 64;
        memset(&arg_tmp, 0, sizeof(arg_tmp));
        d_ocp_qp_ipm_arg_create(&dim_tmp, &arg_tmp, NULL);
        hp_set_args(&arg_tmp);
        sz_ws = d_ocp_qp_ipm_ws_memsize(&dim_tmp, &arg_tmp) + 64;
        free(dim_mem);
    }
    total = sz_dim + sz_qp + sz_sol + sz_arg + sz_ws + 64;
    q->qp_mem = calloc(1, total);
    if (q->qp_mem == NULL)
        return 0;
    q->bytes = sizeof(mmpc_route) + total;
    c = align64(q->qp_mem);
    d_ocp_qp_dim_create(NH, &q->dim, c);
    hp_dims(&q->dim);
    c = align64(c + sz_dim);
    d_ocp_qp_create(&q->dim, &q->qp, c);
    c = align64(c + sz_qp);
    d_ocp_qp_sol_create(&q->dim, &q->sol, c);
    c = align64(c + sz_sol);
    d_ocp_qp_ipm_arg_create(&q->dim, &q->arg, c);
    hp_set_args(&q->arg);
    c = align64(c + sz_arg);
    d_ocp_qp_ipm_ws_create(&q->dim, &q->arg, &q->ws, c);
    hp_set_weights(q, s);
    mmpc_route_set_params(q, s);
    return 1;
}

/* ---------------------------------------------------------------------------------------------- */
/* the rest of the route interface (mmpc_internal.h) */

mmpc_route *mmpc_route_create(mmpc_solver *s)
{
    mmpc_route *q = (mmpc_route *)calloc(1, sizeof(mmpc_route));
    if (q == NULL)
        return NULL;
    if (!hp_create(q, s)) {
        mmpc_route_free(q);
        return NULL;
    }
    return q;
}

void mmpc_route_free(mmpc_route *q)
{
    if (q == NULL)
        return;
    free(q->qp_mem);
    free(q);
}

size_t mmpc_route_memory_bytes(const mmpc_route *q) { return q->bytes; }

/* HPIPM keeps no state between steps beyond what each solve sets. */
void mmpc_route_new_guess(mmpc_route *q) { (void)q; }

void mmpc_route_same_time(mmpc_route *q) { (void)q; /* HPIPM warm-starts from the guess itself */ }

void mmpc_route_step_failed(mmpc_route *q) { (void)q; }
