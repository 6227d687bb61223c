/* mmpc_internal.h - what the solver's common part (mmpc_solver.c) and its QP route share; not part of the API.
 *
 * The solver struct, sized at generation time by mmpc_config.h, and the route interface: the one QP route
 * compiled into this folder (mmpc_qp_daqp.c or mmpc_qp_hpipm.c) defines struct mmpc_route, its workspace, and
 * the mmpc_route_* functions below. The common part builds the stage-wise QP every step (Az, Bz, bz, qz, rz, z0);
 * the route solves it and writes the plan back (xbar, ubar, slack).
 */
#ifndef MMPC_INTERNAL_H
#define MMPC_INTERNAL_H

#include <math.h>
#include <stddef.h>

#include "mmpc_solver.h"

#define NX MMPC_NX
#define NU MMPC_NU
#define NP MMPC_NP
#define NH MMPC_N
#define NW 4 /* wheels: wheel-speed rows per stage */
#define NZ MMPC_NZ /* QP state size: NX, or NX + NU with a torque-rate weight */

typedef struct mmpc_route mmpc_route;

struct mmpc_solver {
    /* problem data */
    double p[NP];
    double J[NW * 3]; /* inverse kinematics, 4 x 3 column-major */
    double Q[NX * NX], R[NU * NU], Qf[NX * NX], S[NU * NU];
    /* the QP's weights in HPIPM's convention 0.5 [u; z]' [Rz Sz; Sz' Qz] [u; z] (twice ours); Qzk, Rzk those of
     * each stage k, the tracking and torque parts weighted by h_k / dt */
    double Qz[NZ * NZ], QzN[NZ * NZ], Rz[NU * NU], Sz[NU * NZ];
    double Qzk[NH * NZ * NZ], Rzk[NH * NU * NU];
    /* the step's budget (0: none) and the step's start on its clock */
    int budget_iter;
    double budget_time;
    double t_start;
    /* the plan: primal solution (or shifted guess after a fallback) */
    double xs[(NH + 1) * NX];
    double us[NH * NU];
    double slack[NH * NW];
    int shift_pending; /* 0 right after mmpc_reset: the plan is the initial guess, used unshifted */
    int fail_count;    /* failed steps since the last successful one */
    double u_prev[NU]; /* previously applied input, for the torque-rate weight */
    /* per-step data: guess, linearization, stage-wise QP (z_{k+1} = Az z_k + Bz u_k + bz) */
    double xbar[(NH + 1) * NX], ubar[NH * NU];
    double A[NH * NX * NX], B[NH * NX * NU], f[NH * NX];
    double ref[(NH + 1) * NX];
    double Az[NH * NZ * NZ], Bz[NH * NZ * NU], bz[NH * NZ];
    double qz[(NH + 1) * NZ]; /* state gradients, -2 W r_k */
    double rz[NH * NU];       /* input gradients, -2 R u_ff,k (zeros without an input reference) */
    double u_ff[NH * NU];     /* the step's input reference (zeros without one) */
    double z0[NZ];            /* [x_hat; u_prev] */
#if MMPC_OBSERVER
    /* disturbance observer: the wrench estimate, dF/dd of every stage at the guess, the previous step */
    double d[3];
    double E[NH * NX * 3];
    double obs_x[NX], obs_u[NU]; /* the last successful step's measurement and applied input */
    int obs_valid;               /* 1: there is one to predict from */
#endif
    mmpc_info last;
    mmpc_route *route; /* the QP route's workspace */
};

/* The time grid (mmpc_config.h): interval lengths h_k, s, and the stage-cost weights h_k / dt. */
extern const double mmpc_stage_dt[NH];
extern const double mmpc_stage_weight[NH];

/* The step's clock (CLOCK_MONOTONIC), s, and the thread's CPU time (CLOCK_THREAD_CPUTIME_ID), s. */
double mmpc_clock_s(void);
double mmpc_cpu_clock_s(void);

/* What remains of the step's budget: QP iterations (a large number when there is no iteration budget), and
 * whether the deadline has passed. */
static inline int mmpc_budget_iterations_left(const mmpc_solver *s, int used)
{
    return s->budget_iter > 0 ? s->budget_iter - used : 1 << 30;
}
static inline int mmpc_budget_time_up(const mmpc_solver *s)
{
    return s->budget_time > 0.0 && mmpc_clock_s() - s->t_start >= s->budget_time;
}

static inline int mmpc_all_finite(const double *v, int n)
{
    int i;
    for (i = 0; i < n; i++)
        if (!isfinite(v[i]))
            return 0;
    return 1;
}

/* The route interface. */

/* Allocate the route's workspace for solver s (its weights, parameters and wheel Jacobian set; s is not const
 * because HPIPM's setters take non-const pointers); NULL when memory
 * is exhausted or the QP library's setup fails. Called by mmpc_create only. */
mmpc_route *mmpc_route_create(mmpc_solver *s);
/* Release it (NULL is ignored). */
void mmpc_route_free(mmpc_route *q);
/* Bytes it allocated (the QP library's share included, estimated where the library does not say). */
size_t mmpc_route_memory_bytes(const mmpc_route *q);
/* s->p and s->J changed (mmpc_set_params): update the limits the route keeps. */
void mmpc_route_set_params(mmpc_route *q, mmpc_solver *s);
/* A new guess (reset, or a cold restart): the previous step's solution no longer warm-starts the next. */
void mmpc_route_new_guess(mmpc_route *q);
/* The plan was solved for the time of the next step (mmpc_warm_start): its active rows warm-start the next solve
 * at their own stages, not shifted. */
void mmpc_route_same_time(mmpc_route *q);
/* The step failed (no solve, or a failed one): forget everything carried over from the previous solution. */
void mmpc_route_step_failed(mmpc_route *q);
/* Solve the step's QP (s->Az, Bz, bz, qz, rz, z0 and the weights) within the step's budget. On MMPC_SUCCESS the
 * plan is in s->xbar (x_0 = x_hat), s->ubar and s->slack; on MMPC_BUDGET_EXHAUSTED the best the route has when the
 * budget ran out is there instead (a dynamically consistent trajectory, x_0 = x_hat; its inputs may exceed the
 * torque limits, which the step's clamp enforces). info gets qp_status, iterations, qp_soft, max_slack, qp_res,
 * qp_rounds. Returns an mmpc status. */
int mmpc_route_solve(mmpc_route *q, mmpc_solver *s, const double *x_hat, mmpc_info *info);

#endif /* MMPC_INTERNAL_H */
