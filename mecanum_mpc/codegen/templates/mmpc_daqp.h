/* mmpc_daqp.h - the "daqp" route's state and its least-distance problem (mmpc_ldp.c), shared by the route
 * (mmpc_qp_daqp.c); not part of the API. */
#ifndef MMPC_DAQP_H
#define MMPC_DAQP_H

#include <stddef.h>

#include "daqp/api.h"
#include "daqp/auxiliary.h"
#include "daqp/daqp.h"
#include "daqp/utils.h"
/* DAQP's constants.h defines macros of its own with these names */
#undef NX
#undef NU

#include "mmpc_internal.h"
#include "mmpc_riccati.h"
#include "mmpc_held.h"

#define MROWS (NU * NH + NW * NH) /* every (two-sided) inequality row: torques, wheel speeds */
/* the candidate rows the LDP holds at most, and how many of them may be slacked wheel rows (mmpc_config.h):
 * the memory of the route grows with their product with NY, not with MROWS * NY */
#define MCAND (MMPC_QP_MAX_ROWS < MROWS ? MMPC_QP_MAX_ROWS : MROWS)
#define MSIG (MMPC_QP_MAX_SOFT_ROWS < NW * NH ? MMPC_QP_MAX_SOFT_ROWS : NW * NH)
#define NV_MAX (NY + MSIG)           /* LDP variables with a slack per (slacked) wheel row */
#define MDQ_MAX (MCAND + 2 * MSIG)   /* DAQP rows: the candidates, and a slack bound and a second side per slack */
#define DAQP_MAX_ROUNDS (4 * MROWS + 1) /* each round adds a row and raises the optimum: never the limit */
#define NO_ROOM (-100)               /* mmpc_ldp_solve: a violated row found no room */
#define OUT_OF_BUDGET (-200)         /* mmpc_ldp_solve: the budget ran out (usol, zsol: the best so far) */
#define DAQP_ITER_LIMIT_FLAG (-4)    /* DAQP's exit flag when it hits its iteration limit */
#define DEADLINE_CHUNK 10            /* with a deadline, DAQP runs this many iterations between clock readings */
#ifndef MMPC_WARM_FRACTION
#define MMPC_WARM_FRACTION 0.8 /* the share of the time left that factoring the warm rows may take */
#endif

#define MMPC_INF 1e30

struct mmpc_route {
    mmpc_riccati ric; /* the recursion, the unconstrained optimum and the constrained solution */
    /* the candidate rows, in the variables y: row-major, with their bounds and warm-start sides */
    double rowy[MCAND * NY];
    double cup[MCAND], clo[MCAND];
    int act[MCAND]; /* +1 upper, -1 lower side active, 0 inactive */
    int ncand, nwheel;
    int cand_type[MCAND], cand_stage[MCAND], cand_idx[MCAND], cand_sigma[MCAND];
    int cand_of_u[NH * NU], cand_of_w[(NH + 1) * NW];
    /* the LDP handed to DAQP (hard: the candidate rows; soft: slack bounds, then rows with slack columns) */
    double Adq[MDQ_MAX * NV_MAX];
    double bup[MDQ_MAX], blo[MDQ_MAX];
    int sense[MDQ_MAX];
    int row_of_cand[MCAND];
    double v[NV_MAX + 1], lam[MDQ_MAX + 1], y[NY];
    int ny_eff; /* LDP variables y that DAQP sees (the stages up to the last candidate row's) */
    /* the previous step's active rows, for the warm start */
    int warm_n;
    int warm_type[MCAND], warm_stage[MCAND], warm_idx[MCAND], warm_lower[MCAND];
    /* a primal-feasible solution of the step (the hard rows' optimum when the soft problem is solved next) */
    double feas_u[NH * NU], feas_z[(NH + 1) * NZ];
    /* the held-row iteration's last iterate's inputs when it hands the step to DAQP: a cut DAQP solve falls back
     * on them (clip_and_roll rebuilds the states) */
    double iter_u[NH * NU];
    int rounds;    /* DAQP solves of the step */
    int same_time; /* the warm rows belong to the next solve's own stages (mmpc_warm_start) */
    /* what a round's set-up (assembly, the warm working set's factorization) costs on this machine, s: the
     * largest seen, decaying across steps; with a deadline, a new round starts only when it fits */
    double est_setup[2]; /* [hard, soft]: the soft LDP has more variables and rows */
    /* what factoring a warm working set costs per w^2 (n + w) (w its rows, n the LDP's variables), s: the
     * largest seen, decaying; with a deadline, the warm rows a round starts with are capped to what fits */
    double est_factor;
    double est_iter; /* what one DAQP iteration costs, s: the largest seen, decaying */
    double est_held; /* what one held-row solve costs, s: the largest seen, decaying */
    double est_ric;  /* what the unconstrained recursion costs, s: the largest seen, decaying */
    int have_iterate; /* the held-row iteration has an iterate in usol, zsol (held_solve) */
    /* the held-row iteration: its recursion, the rows it holds at a limit (+1 upper, -1 lower), their multipliers */
    mmpc_held held;
    signed char held_u[NH * NU], held_w[(NH + 1) * NW];
    signed char warm_u[NH * NU], warm_w[(NH + 1) * NW]; /* the step's warm rows (warm_rows) */
    double mu_u[NH * NU], mu_w[(NH + 1) * NW];
    DAQPProblem dq;
    DAQPWorkspace dw;
    DAQPResult dr;
    size_t daqp_bytes; /* DAQP's own allocations (estimated) */
};

static inline double wheel_speed(const mmpc_solver *s, const double *z, int i)
{
    return s->J[i] * z[3] + s->J[i + NW] * z[4] + s->J[i + 2 * NW] * z[5];
}

/* The LDP (mmpc_ldp.c). setup: DAQP's workspace for the largest LDP (0 on failure). warm_candidates: the
 * candidates from the warm rows (warm_u, warm_w), active on their side. add_violated: the rows (u, z) violates,
 * as many as fit (their count, or NO_ROOM). solve: the LDP of the candidates, rows added until none is
 * violated (DAQP's last exit flag, > 0 optimal; NO_ROOM; OUT_OF_BUDGET). residuals: the trajectory's
 * [0, dynamics, rows, 0] (inf-norm). */
int mmpc_ldp_setup(mmpc_route *q);
void mmpc_ldp_warm_candidates(mmpc_route *q, const mmpc_solver *s);
int mmpc_ldp_add_violated(mmpc_route *q, const mmpc_solver *s, const double *u, const double *z, int soft);
int mmpc_ldp_solve(mmpc_route *q, const mmpc_solver *s, int soft, int *iters);
void mmpc_ldp_residuals(const mmpc_solver *s, const double *u, const double *z, double res[4]);

#endif
