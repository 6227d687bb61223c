/* mmpc_qp_daqp.c - the "daqp" QP route: a Riccati recursion turns the step's QP into a least-distance problem
 * (LDP) that DAQP's dual active-set method solves exactly, with only the rows that matter.
 *
 * With the unconstrained optimum (u*, z*) and the Cholesky factors Huu_k = L_k L_k' of the recursion,
 * u_k = u*_k + K_k dz_k + L_k^-T y_k, dz_{k+1} = A_k dz_k + B_k du_k parametrizes every dynamically feasible
 * trajectory, and the cost is J* + 0.5 |y|^2 (completion of squares). A constraint row in y is one adjoint sweep
 * (O(k) for a row at stage k). DAQP solves the LDP with the rows active at the previous step (shifted) and those
 * the iterate violates; rows are added until the solution satisfies all of them (exact for a convex QP). The
 * wheel-speed rows enter hard first: when every wheel-row multiplier is at most rho1 that is the soft problem's
 * solution (exact penalty: the slacks are 0). Otherwise (or when the hard rows are infeasible) the LDP is solved
 * again with a slack per wheel row: rho1 s + rho2 s^2 = 0.5 sigma^2 - c0 with sigma = sqrt(2 rho2) (s + rho1 /
 * (2 rho2)), and s >= 0 is sigma >= rho1 / sqrt(2 rho2), so the problem stays an LDP in v = [sigma; y].
 * The recursion and the change of variables are in mmpc_riccati.c; this file holds the candidate rows and DAQP.
 * mmpc_route_create sets DAQP's workspace up for the largest LDP; solving allocates nothing.
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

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
#define NO_ROOM (-100)               /* ldp_solve: a violated row found no room among the candidates */
#define OUT_OF_BUDGET (-200)         /* ldp_solve: the step's budget ran out (usol, zsol: the best so far) */
#define DAQP_ITER_LIMIT_FLAG (-4)    /* DAQP's exit flag when it hits its iteration limit */
#define DEADLINE_CHUNK 10            /* with a deadline, DAQP runs this many iterations between clock readings */
#ifndef MMPC_HELD_ITER
#define MMPC_HELD_ITER 5 /* the held-row iteration's solves before it hands the step to DAQP */
#endif
#define HELD_DUAL_TOL 1e-9 /* a held row's multiplier this far below 0 releases it */
#define HELD_DAQP 0   /* held_solve: the step goes to DAQP */
#define HELD_SOLVED 1 /* held_solve: the QP's optimum */
#define HELD_CUT 2    /* held_solve: the budget ran out; the last iterate */
#define HELD_SOFT 3   /* held_solve: the hard problem's optimum, but a wheel row needs its slack */
#ifndef MMPC_WARM_FRACTION
#define MMPC_WARM_FRACTION 0.8 /* the share of the time left that factoring the warm rows may take */
#endif

/* the old interval (node) whose active rows warm-start new interval (node) k after the shift by one period
 * (-1: none; k + 1 when uniform) */
static const int warm_u_map[NH] = MMPC_WARM_U_INIT;
static const int warm_w_map[NH + 1] = MMPC_WARM_W_INIT;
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

static double wheel_speed(const mmpc_solver *s, const double *z, int i)
{
    return s->J[i] * z[3] + s->J[i + NW] * z[4] + s->J[i + 2 * NW] * z[5];
}

/* Add a candidate row (no-op if present; the caller makes room). Returns its index. */
static int add_candidate(mmpc_route *q, const mmpc_solver *s, int type, int stage, int idx)
{
    int *slot = (type == ROW_U) ? &q->cand_of_u[stage * NU + idx] : &q->cand_of_w[stage * NW + idx];
    int c;
    double lim, val;
    if (*slot >= 0)
        return *slot;
    c = q->ncand++;
    *slot = c;
    q->cand_type[c] = type;
    q->cand_stage[c] = stage;
    q->cand_idx[c] = idx;
    q->cand_sigma[c] = -1;
    if (type == ROW_W)
        q->cand_sigma[c] = q->nwheel++;
    mmpc_riccati_row(&q->ric, s, type, stage, idx, q->rowy + (size_t)c * NY);
    if (type == ROW_U) {
        val = q->ric.uu[stage * NU + idx];
        lim = s->p[6];
    } else {
        val = wheel_speed(s, q->ric.zu + stage * NZ, idx);
        lim = s->p[7];
    }
    q->clo[c] = -lim - val;
    q->cup[c] = lim - val;
    q->act[c] = 0;
    return c;
}

/* Make room: drop the candidates outside DAQP's last working set. Their multipliers are 0 and the last
 * solution satisfies them, so the LDP's optimum stays where it is; a violated row added afterwards still raises
 * it strictly, so the rounds cannot cycle. */
static void drop_inactive(mmpc_route *q)
{
    int c, k = 0, w = 0;
    for (c = 0; c < q->ncand; c++) {
        int *slot = q->cand_type[c] == ROW_U ? &q->cand_of_u[q->cand_stage[c] * NU + q->cand_idx[c]]
                                              : &q->cand_of_w[q->cand_stage[c] * NW + q->cand_idx[c]];
        if (!q->act[c]) {
            *slot = -1;
            continue;
        }
        if (k != c) {
            memcpy(q->rowy + (size_t)k * NY, q->rowy + (size_t)c * NY, NY * sizeof(double));
            q->cup[k] = q->cup[c];
            q->clo[k] = q->clo[c];
            q->act[k] = q->act[c];
            q->cand_type[k] = q->cand_type[c];
            q->cand_stage[k] = q->cand_stage[c];
            q->cand_idx[k] = q->cand_idx[c];
        }
        q->cand_sigma[k] = q->cand_type[k] == ROW_W ? w++ : -1;
        *slot = k++;
    }
    q->ncand = k;
    q->nwheel = w;
}

static int violates(const mmpc_route *q, const mmpc_solver *s, const double *u, const double *z, int type, int k,
                    int i)
{
    if (type == ROW_U)
        return q->cand_of_u[k * NU + i] < 0 && fabs(u[k * NU + i]) > s->p[6] + 1e-9 * (1.0 + s->p[6]);
    return q->cand_of_w[k * NW + i] < 0 && fabs(wheel_speed(s, z + k * NZ, i)) > s->p[7] + 1e-9 * (1.0 + s->p[7]);
}

/* Add the rows the trajectory (u, z) violates by more than a rounding tolerance, as many as the candidates
 * have room for (MCAND rows, MSIG wheel rows when soft), dropping the inactive ones first if needed. Returns
 * how many were added, or NO_ROOM when violated rows remain and none fits. */
static int add_violated(mmpc_route *q, const mmpc_solver *s, const double *u, const double *z, int soft)
{
    int k, i, type, need = 0, need_w = 0, added = 0;
    for (k = 0; k < NH; k++)
        for (i = 0; i < NU; i++)
            need += violates(q, s, u, z, ROW_U, k, i);
    for (k = 1; k <= NH; k++)
        for (i = 0; i < NW; i++)
            need_w += violates(q, s, u, z, ROW_W, k, i);
    if (need + need_w == 0)
        return 0;
    if (q->ncand + need + need_w > MCAND || (soft && q->nwheel + need_w > MSIG))
        drop_inactive(q);
    for (type = ROW_U; type <= ROW_W; type++)
        for (k = type == ROW_U ? 0 : 1; k < (type == ROW_U ? NH : NH + 1); k++)
            for (i = 0; i < (type == ROW_U ? NU : NW); i++) {
                if (q->ncand == MCAND || (type == ROW_W && soft && q->nwheel == MSIG))
                    break;
                if (violates(q, s, u, z, type, k, i)) {
                    add_candidate(q, s, type, k, i);
                    added++;
                }
            }
    return added > 0 ? added : NO_ROOM;
}

static int daqp_setup(mmpc_route *q)
{
    int i, flag;
    for (i = 0; i < MDQ_MAX; i++) { /* placeholder rows: unit vectors, never active */
        q->Adq[(size_t)i * NV_MAX + (i % NV_MAX)] = 1.0;
        q->bup[i] = MMPC_INF;
        q->blo[i] = -MMPC_INF;
        q->sense[i] = 0;
    }
    q->dq.n = NV_MAX;
    q->dq.m = MDQ_MAX;
    q->dq.ms = 0; /* no simple bounds: every row is general (DAQP's row scaling then applies to all) */
    q->dq.H = NULL; /* an LDP: min 0.5 |v|^2 */
    q->dq.f = NULL;
    q->dq.A = q->Adq;
    q->dq.bupper = q->bup;
    q->dq.blower = q->blo;
    q->dq.sense = q->sense;
    memset(&q->dw, 0, sizeof(q->dw));
    q->dw.settings = NULL;
    flag = setup_daqp(&q->dq, &q->dw, NULL);
    if (flag < 0)
        return 0;
    q->dw.settings->primal_tol = MMPC_DAQP_PRIMAL_TOL;
    q->dw.settings->iter_limit = MMPC_DAQP_ITER_LIMIT;
    q->dr.x = q->v;
    q->dr.lam = q->lam;
    /* DAQP's own allocations (its copy of the rows, bounds, scaling, states, LDL factors), for the record */
    q->daqp_bytes = sizeof(double) * ((size_t)NV_MAX * MDQ_MAX + 4 * (size_t)MDQ_MAX +
                                        (size_t)(NV_MAX + 2) * (NV_MAX + 3) / 2 + 8 * (size_t)(NV_MAX + 2)) +
                      sizeof(int) * ((size_t)MDQ_MAX + NV_MAX + 2) + sizeof(DAQPSettings);
    return 1;
}

/* The LDP of the candidate rows for DAQP. hard: one row per candidate, v = y. soft: v = [sigma; y], the slack
 * bounds sigma_j >= rho1 / sqrt(2 rho2) first, then the torque rows and two rows per wheel row,
 * J v - s <= wmax and J v + s >= -wmax with s = sigma / sqrt(2 rho2) - rho1 / (2 rho2). Returns (n, m). */
static void ldp_assemble(mmpc_route *q, int soft, int *n_out, int *m_out)
{
    const int nsig = soft ? q->nwheel : 0;
    const double c2 = sqrt(2.0 * MMPC_SLACK_L2), shift = MMPC_SLACK_L1 / (2.0 * MMPC_SLACK_L2);
    int c, j, n, ny = 0, r = 0;
    /* a row of stage k involves y_0..y_k (a torque row) or y_0..y_{k-1} (a wheel row): the variables past the
     * last candidate's stage are in no row, so they are 0 at the optimum and DAQP does not see them */
    for (c = 0; c < q->ncand; c++) {
        int blocks = q->cand_type[c] == ROW_U ? q->cand_stage[c] + 1 : q->cand_stage[c];
        if (NU * blocks > ny)
            ny = NU * blocks;
    }
    q->ny_eff = ny;
    n = nsig + ny;
    for (j = 0; j < nsig; j++, r++) {
        double *row = q->Adq + (size_t)r * n;
        memset(row, 0, (size_t)n * sizeof(double));
        row[j] = 1.0;
        q->blo[r] = MMPC_SLACK_L1 / c2;
        q->bup[r] = MMPC_INF;
    }
    for (c = 0; c < q->ncand; c++) {
        const double *ry = q->rowy + (size_t)c * NY;
        int sides = (soft && q->cand_type[c] == ROW_W) ? 2 : 1, side;
        q->row_of_cand[c] = r;
        for (side = 0; side < sides; side++, r++) {
            double *row = q->Adq + (size_t)r * n;
            if (nsig > 0)
                memset(row, 0, (size_t)nsig * sizeof(double));
            memcpy(row + nsig, ry, (size_t)ny * sizeof(double));
            if (sides == 1) {
                q->blo[r] = q->clo[c];
                q->bup[r] = q->cup[c];
            } else if (side == 0) { /* upper: J v - s <= wmax */
                row[q->cand_sigma[c]] = -1.0 / c2;
                q->blo[r] = -MMPC_INF;
                q->bup[r] = q->cup[c] - shift;
            } else { /* lower: J v + s >= -wmax */
                row[q->cand_sigma[c]] = 1.0 / c2;
                q->blo[r] = q->clo[c] + shift;
                q->bup[r] = MMPC_INF;
            }
        }
    }
    *n_out = n;
    *m_out = r;
}

/* With a deadline, the DAQP iterations to run before the clock is read again: DEADLINE_CHUNK, fewer when that
 * many (at the largest cost per iteration seen) would not fit in what is left, at least one. */
static int deadline_chunk(const mmpc_route *q, const mmpc_solver *s)
{
    double left = s->budget_time - (mmpc_clock_s() - s->t_start);
    if (q->est_iter <= 0.0 || left >= DEADLINE_CHUNK * q->est_iter)
        return DEADLINE_CHUNK;
    return left > q->est_iter ? (int)(left / q->est_iter) : 1;
}

/* With a budget: keep at most the warm rows whose factorization (est_factor w^2 (n + w)) fits in
 * MMPC_WARM_FRACTION of the time left, and no more than the iterations left (factoring a warm row costs about what
 * the iteration adding it would), the earliest stages' first (they shape the input applied now); the others start
 * inactive, and DAQP adds back those it needs one iteration at a time, with the clock read between chunks. The
 * slack bounds (soft: the first nwheel rows) always stay. Returns the active rows kept. */
static int cap_warm_rows(mmpc_route *q, const mmpc_solver *s, int soft, int n, int nact, int iter_left)
{
    double left = MMPC_WARM_FRACTION * (s->budget_time - (mmpc_clock_s() - s->t_start));
    int keep = 0, j, stage, fixed = soft ? q->nwheel : 0;
    if (s->budget_time > 0.0 && q->est_factor > 0.0)
        while (keep < nact && q->est_factor * (keep + 1.0) * (keep + 1.0) * (n + keep + 1.0) <= left)
            keep++;
    else
        keep = nact;
    if (s->budget_iter > 0 && keep > fixed + iter_left) /* a warm row costs about what an iteration adding it does */
        keep = fixed + iter_left;
    if (keep < fixed)
        keep = fixed;
    if (keep >= nact)
        return nact;
    /* drop the latest stages' rows until keep are left */
    for (stage = NH; stage >= 0 && nact > keep; stage--)
        for (j = q->ncand - 1; j >= 0 && nact > keep; j--) {
            int r = q->row_of_cand[j];
            if (q->cand_stage[j] != stage)
                continue;
            if (soft && q->cand_type[j] == ROW_W) {
                if (q->dw.sense[r] & ACTIVE || q->dw.sense[r + 1] & ACTIVE) {
                    q->dw.sense[r] &= ~(ACTIVE | LOWER);
                    q->dw.sense[r + 1] &= ~(ACTIVE | LOWER);
                    nact--;
                }
            } else if (q->dw.sense[r] & ACTIVE) {
                q->dw.sense[r] &= ~(ACTIVE | LOWER);
                nact--;
            }
        }
    return nact;
}

/* One DAQP solve of the candidate rows, warm-started from q->act (and, soft, the slack bounds at their
 * minimum). Reads the active sides back into q->act. Returns DAQP's exit flag. */
static int daqp_round(mmpc_route *q, const mmpc_solver *s, int soft, int left, int *iters, int *cut)
{
    int c, j, flag, n, m, nact = 0, used = 0;
    double t_a = mmpc_cpu_clock_s();
    ldp_assemble(q, soft, &n, &m);
    q->dq.n = q->dw.n = n;
    q->dq.m = q->dw.m = m;
    q->dq.ms = q->dw.ms = 0;
    update_ldp(UPDATE_M + UPDATE_d, &q->dw);
    for (j = 0; j < m; j++)
        q->dw.sense[j] &= ~(ACTIVE | LOWER);
    reset_daqp_workspace(&q->dw);
    if (soft)
        for (j = 0; j < q->nwheel; j++, nact++)
            q->dw.sense[j] |= ACTIVE | LOWER;
    for (c = 0; c < q->ncand; c++) {
        int r = q->row_of_cand[c];
        if (!q->act[c])
            continue;
        if (soft && q->cand_type[c] == ROW_W)
            q->dw.sense[q->act[c] > 0 ? r : r + 1] |= ACTIVE | (q->act[c] > 0 ? 0 : LOWER);
        else
            q->dw.sense[r] |= ACTIVE | (q->act[c] > 0 ? 0 : LOWER);
        nact++;
    }
    if (nact > 0 && (s->budget_time > 0.0 || s->budget_iter > 0))
        nact = cap_warm_rows(q, s, soft, n, nact, left);
    if (nact > 0) {
        double t_f = mmpc_cpu_clock_s(), work = (double)nact * nact * (n + nact);
        if (activate_constraints(&q->dw) < 0) {
            for (j = 0; j < m; j++)
                q->dw.sense[j] &= ~(ACTIVE | LOWER);
            reset_daqp_workspace(&q->dw);
        }
        if ((mmpc_cpu_clock_s() - t_f) / work > q->est_factor)
            q->est_factor = (mmpc_cpu_clock_s() - t_f) / work;
    }
    if (mmpc_cpu_clock_s() - t_a > q->est_setup[soft])
        q->est_setup[soft] = mmpc_cpu_clock_s() - t_a;
    /* DAQP's iterations, in chunks when there is a deadline: its workspace keeps the working set and its
     * factorization between calls, so the solve resumes where it stopped, and the clock is read between chunks */
    *cut = 0;
    for (;;) {
        int chunk = s->budget_time > 0.0 ? deadline_chunk(q, s) : left;
        double t_c = mmpc_cpu_clock_s();
        q->dw.settings->iter_limit = chunk < left - used ? chunk : left - used;
        daqp_solve(&q->dr, &q->dw);
        if (q->dr.iter > 0 && (mmpc_cpu_clock_s() - t_c) / q->dr.iter > q->est_iter)
            q->est_iter = (mmpc_cpu_clock_s() - t_c) / q->dr.iter;
        used += q->dr.iter;
        flag = q->dr.exitflag;
        if (flag != DAQP_ITER_LIMIT_FLAG)
            break;
        if (used >= left || (s->budget_time > 0.0 && mmpc_budget_time_up(s))) {
            *cut = used >= left ? left < MMPC_DAQP_ITER_LIMIT : 1; /* the budget's limit, not DAQP's own */
            break;
        }
    }
    *iters += used;
    for (c = 0; c < q->ncand; c++) {
        int r = q->row_of_cand[c];
        if (soft && q->cand_type[c] == ROW_W)
            q->act[c] = (q->dw.sense[r] & ACTIVE) ? 1 : ((q->dw.sense[r + 1] & ACTIVE) ? -1 : 0);
        else
            q->act[c] = (q->dw.sense[r] & ACTIVE) ? ((q->dw.sense[r] & LOWER) ? -1 : 1) : 0;
    }
    return flag;
}

/* Solve the LDP of the current candidates, adding violated rows until none is left. Returns DAQP's last
 * exit flag (> 0: optimal), or 0 when the rounds ran out. */
static int ldp_solve(mmpc_route *q, const mmpc_solver *s, int soft, int *iters)
{
    int round, flag = 1, added, left, cut;
    memcpy(q->ric.usol, q->ric.uu, sizeof(q->ric.usol));
    memcpy(q->ric.zsol, q->ric.zu, sizeof(q->ric.zsol));
    if (soft && q->nwheel > MSIG) {
        drop_inactive(q); /* the hard solve's candidates: keep its active rows only */
        if (q->nwheel > MSIG)
            return NO_ROOM;
    }
    for (round = 0; round < DAQP_MAX_ROUNDS; round++) {
        if (q->ncand == 0)
            return 1; /* the unconstrained optimum is feasible */
        /* the step's budget covers every round: what is left of it caps this solve, the deadline is checked
         * before it (usol, zsol keep the last completed round's trajectory, or the unconstrained optimum) */
        left = mmpc_budget_iterations_left(s, *iters);
        /* a new round only when its set-up (the largest seen, in thread CPU time: what the work costs without
         * preemption) fits before the deadline; the step's first round always runs when the held rows gave no
         * iterate (mmpc_route_solve), so that every step makes progress, its warm rows cut to what fits */
        if (q->rounds > 0 && s->budget_time > 0.0 &&
            s->budget_time - (mmpc_clock_s() - s->t_start) <= q->est_setup[soft])
            return OUT_OF_BUDGET;
        if (left <= 0)
            return OUT_OF_BUDGET;
        flag = daqp_round(q, s, soft, left < MMPC_DAQP_ITER_LIMIT ? left : MMPC_DAQP_ITER_LIMIT, iters, &cut);
        q->rounds++;
        if (cut)
            return OUT_OF_BUDGET;
        if (flag <= 0)
            return flag;
        memset(q->y, 0, sizeof(q->y));
        memcpy(q->y, q->v + (soft ? q->nwheel : 0), (size_t)q->ny_eff * sizeof(double));
        mmpc_riccati_primal(&q->ric, s, q->y);
        added = add_violated(q, s, q->ric.usol, q->ric.zsol, soft);
        if (added == 0)
            return flag;
        if (added == NO_ROOM)
            return NO_ROOM;
    }
    return 0;
}

/* The returned trajectory's residuals (inf-norm): [0, dynamics, rows, 0]. The LDP is solved exactly, so there is
 * no stationarity or complementarity error to report; the dynamics hold by construction up to rounding, and the
 * rows' violation is beyond the slacks of the solution (s->slack). */
static void residuals(const mmpc_solver *s, const double *u, const double *z, double res[4])
{
    double eq = 0.0, ineq = 0.0;
    int k, i, j;
    for (k = 0; k < NH; k++) {
        const double *A = s->Az + k * NZ * NZ, *B = s->Bz + k * NZ * NU, *b = s->bz + k * NZ;
        for (i = 0; i < NZ; i++) {
            double v = b[i] - z[(k + 1) * NZ + i];
            for (j = 0; j < NZ; j++)
                v += A[i + NZ * j] * z[k * NZ + j];
            for (j = 0; j < NU; j++)
                v += B[i + NZ * j] * u[k * NU + j];
            if (fabs(v) > eq)
                eq = fabs(v);
        }
        for (i = 0; i < NU; i++)
            if (fabs(u[k * NU + i]) - s->p[6] > ineq)
                ineq = fabs(u[k * NU + i]) - s->p[6];
    }
    for (k = 1; k <= NH; k++)
        for (i = 0; i < NW; i++) {
            double v = fabs(wheel_speed(s, z + k * NZ, i)) - s->p[7] - s->slack[(k - 1) * NW + i];
            if (v > ineq)
                ineq = v;
        }
    res[0] = 0.0;
    res[1] = eq;
    res[2] = ineq;
    res[3] = 0.0;
}

/* The last step's active rows as marks (+1 upper, -1 lower) in warm_u, warm_w: the warm start of the held rows
 * and of DAQP's candidates. With mmpc_warm_start (same_time) they belong to this solve's own stages. Otherwise one
 * period later: new interval k takes the active torque rows of old interval warm_u_map[k], new node k the wheel
 * rows of old node warm_w_map[k] (the tables the guess's shift uses). On a uniform grid every row moves one stage
 * earlier; on a blocked grid a long interval keeps its rows, since one period later it still holds the same input.
 * Returns how many rows are marked. */
static int warm_rows(mmpc_route *q)
{
    signed char old_u[NH * NU], old_w[(NH + 1) * NW];
    int i, k, n = 0;
    memset(old_u, 0, sizeof(old_u));
    memset(old_w, 0, sizeof(old_w));
    for (i = 0; i < q->warm_n; i++) {
        signed char a = q->warm_lower[i] ? -1 : 1;
        if (q->warm_type[i] == ROW_U)
            old_u[q->warm_stage[i] * NU + q->warm_idx[i]] = a;
        else
            old_w[q->warm_stage[i] * NW + q->warm_idx[i]] = a;
    }
    if (q->same_time) {
        memcpy(q->warm_u, old_u, sizeof(old_u));
        memcpy(q->warm_w, old_w, sizeof(old_w));
        return q->warm_n;
    }
    memset(q->warm_u, 0, sizeof(q->warm_u));
    memset(q->warm_w, 0, sizeof(q->warm_w));
    for (k = 0; k < NH; k++)
        for (i = 0; i < NU && warm_u_map[k] >= 0; i++)
            if ((q->warm_u[k * NU + i] = old_u[warm_u_map[k] * NU + i]) != 0)
                n++;
    for (k = 1; k <= NH; k++)
        for (i = 0; i < NW && warm_w_map[k] >= 1; i++)
            if ((q->warm_w[k * NW + i] = old_w[warm_w_map[k] * NW + i]) != 0)
                n++;
    return n;
}

/* DAQP's candidates from the warm rows (warm_u, warm_w), active on their side. */
static void warm_candidates(mmpc_route *q, const mmpc_solver *s)
{
    const signed char *hu = q->warm_u, *hw = q->warm_w;
    int i, k, c;
    for (k = 0; k < NH; k++)
        for (i = 0; i < NU; i++)
            if (hu[k * NU + i] && q->ncand < MCAND) {
                c = add_candidate(q, s, ROW_U, k, i);
                q->act[c] = hu[k * NU + i];
            }
    for (k = 1; k <= NH; k++)
        for (i = 0; i < NW; i++)
            if (hw[k * NW + i] && q->ncand < MCAND) {
                c = add_candidate(q, s, ROW_W, k, i);
                q->act[c] = hw[k * NW + i];
            }
}

/* The torques held at the stage of wheel row w (index in held_w) that push its speed past the held limit (all of
 * them if none does): released, so that the wheel row can hold. */
static void release_pushing(mmpc_route *q, const mmpc_solver *s, int w)
{
    const int k = w / NW - 1, i = w % NW, side = q->held_w[w];
    const double *B = s->Bz + k * NZ * NU;
    int j, l, n = 0;
    for (j = 0; j < NU; j++) {
        double d = 0.0;
        for (l = 0; l < 3; l++)
            d += s->J[i + NW * l] * B[(3 + l) + NZ * j];
        if (q->held_u[k * NU + j] * side * d > 0.0) {
            q->held_u[k * NU + j] = 0;
            n++;
        }
    }
    if (n == 0)
        for (j = 0; j < NU; j++)
            q->held_u[k * NU + j] = 0;
}

/* The step's QP by a primal-dual active-set iteration (Hintermueller, Ito, Kunisch) on the rows held at a limit,
 * each iterate one Riccati recursion on the free input directions (mmpc_held_solve: linear in N, no dense
 * factorization), started from the warm rows. A held row whose multiplier is negative is released, a free one
 * beyond its limit is held; when nothing changes the iterate satisfies every row with multipliers of the right
 * sign: the QP's KKT point, the optimum DAQP would find (the QP is strictly convex; a wheel row's multiplier
 * within the slack's L1 weight keeps its slack at 0). at_hand: no warm rows, and the unconstrained optimum (the
 * first iterate) is in ric.uu, zu. Returns HELD_SOLVED then (the plan in usol, zsol); HELD_CUT when the budget
 * stops it after an iterate (with a deadline, a solve starts only when its cost, the largest seen, fits): the
 * last iterate in usol, zsol, the rows it would hold next in held_u, held_w, for the next step to go on from;
 * HELD_SOFT when it settles on the hard problem's optimum but a wheel row needs its slack (that optimum is
 * primal feasible: the soft problem's DAQP solve starts from its rows and falls back on it); HELD_DAQP when the
 * step goes to DAQP: no settling within MMPC_HELD_ITER solves, a solve that fails (a reduced Huu_k not positive),
 * or the budget before any iterate. Rows that leave a
 * stage no room are released as they show (the torques that push a held wheel past its limit; those of a stage
 * whose dependent rows pile up on the stages before). */
static int held_solve(mmpc_route *q, mmpc_solver *s, int *iters, int at_hand)
{
    const double tu = s->p[6] + 1e-9 * (1.0 + s->p[6]), tw = s->p[7] + 1e-9 * (1.0 + s->p[7]);
    int it, k, i, changed, flag, release = -1;
    q->have_iterate = at_hand;
    memcpy(q->held_u, q->warm_u, sizeof(q->held_u));
    memcpy(q->held_w, q->warm_w, sizeof(q->held_w));
    if (at_hand) {
        memcpy(q->ric.usol, q->ric.uu, sizeof(q->ric.usol));
        memcpy(q->ric.zsol, q->ric.zu, sizeof(q->ric.zsol));
        memset(q->mu_u, 0, sizeof(q->mu_u));
        memset(q->mu_w, 0, sizeof(q->mu_w));
    }
    for (it = 0;; at_hand = 0) {
        if (!at_hand) {
            double t0 = mmpc_cpu_clock_s();
            if (it == MMPC_HELD_ITER)
                return HELD_DAQP;
            if (mmpc_budget_iterations_left(s, *iters) <= 0 ||
                (s->budget_time > 0.0 && s->budget_time - (mmpc_clock_s() - s->t_start) < q->est_held))
                return q->have_iterate ? HELD_CUT : HELD_DAQP;
            flag = mmpc_held_solve(&q->held, &q->ric, s, q->held_u, q->held_w, q->mu_u, q->mu_w, &release);
            if (mmpc_cpu_clock_s() - t0 > q->est_held)
                q->est_held = mmpc_cpu_clock_s() - t0;
            ++*iters;
            it++;
            if (flag == 3) { /* the torques held at a wheel row's stage leave it no room: release them */
                release_pushing(q, s, release);
                continue;
            }
            if (flag == 4) { /* rows moved back through stage `release` pile up: release its torques */
                for (i = 0; i < NU; i++)
                    q->held_u[release * NU + i] = 0;
                continue;
            }
            if (flag != 1)
                return HELD_DAQP;
            q->have_iterate = 1;
        }
        changed = 0;
        for (i = 0; i < NH * NU; i++) {
            const double u = q->ric.usol[i];
            if (q->held_u[i] != 0 && q->mu_u[i] < -HELD_DUAL_TOL) {
                q->held_u[i] = 0;
                changed = 1;
            } else if (q->held_u[i] == 0 && fabs(u) > tu) {
                q->held_u[i] = u > 0.0 ? 1 : -1;
                changed = 1;
            }
        }
        for (k = 1; k <= NH; k++)
            for (i = 0; i < NW; i++) {
                const int j = k * NW + i;
                const double w = wheel_speed(s, q->ric.zsol + k * NZ, i);
                if (q->held_w[j] != 0 && q->mu_w[j] < -HELD_DUAL_TOL) {
                    q->held_w[j] = 0;
                    changed = 1;
                } else if (q->held_w[j] == 0 && fabs(w) > tw) {
                    q->held_w[j] = w > 0.0 ? 1 : -1;
                    changed = 1;
                }
            }
        if (!changed)
            break;
        /* a stage holding more rows than inputs (its torques and the wheel rows of its next node) is degenerate:
         * an optimum does not need it, and the rows it moves to the stages before pile up; the torques that push
         * a held wheel past its limit are released, so that the wheel row holds instead */
        for (k = 0; k < NH; k++) {
            int n = 0;
            for (i = 0; i < NU; i++)
                n += q->held_u[k * NU + i] != 0;
            for (i = 0; i < NW; i++)
                n += q->held_w[(k + 1) * NW + i] != 0;
            for (i = 0; i < NW && n > NU; i++)
                if (q->held_w[(k + 1) * NW + i])
                    release_pushing(q, s, (k + 1) * NW + i);
        }
    }
    for (i = 0; i < (NH + 1) * NW; i++)
        if (q->held_w[i] && q->mu_w[i] > MMPC_SLACK_L1 * (1.0 - 1e-9))
            return HELD_SOFT;
    return HELD_SOLVED;
}

/* The unconstrained recursion (mmpc_riccati_solve), its cost measured for est_ric. */
static int riccati_timed(mmpc_route *q, const mmpc_solver *s)
{
    double t0 = mmpc_cpu_clock_s();
    int ok = mmpc_riccati_solve(&q->ric, s);
    if (mmpc_cpu_clock_s() - t0 > q->est_ric)
        q->est_ric = mmpc_cpu_clock_s() - t0;
    return ok;
}

/* Whether the budget leaves DAQP room for a round: an iteration, and with a deadline the time for the
 * unconstrained recursion (unless done) and a round's set-up, at the largest costs seen. */
static int daqp_fits(const mmpc_route *q, const mmpc_solver *s, int iters, int have_ric, int soft)
{
    if (mmpc_budget_iterations_left(s, iters) <= 0)
        return 0;
    return s->budget_time <= 0.0 ||
           s->budget_time - (mmpc_clock_s() - s->t_start) > (have_ric ? 0.0 : q->est_ric) + q->est_setup[soft];
}

/* A cut iterate's plan made safe: its torques within the limits and its states their trajectory from z0 through
 * the step's dynamics (an iterate holds rows at limits that may conflict, and its plan can be far out). */
static void clip_and_roll(mmpc_route *q, const mmpc_solver *s)
{
    int k, i;
    for (i = 0; i < NH * NU; i++) {
        double u = q->ric.usol[i];
        q->ric.usol[i] = u > s->p[6] ? s->p[6] : (u < -s->p[6] ? -s->p[6] : u);
    }
    memcpy(q->ric.zsol, s->z0, sizeof(s->z0));
    for (k = 0; k < NH; k++) {
        double *zn = q->ric.zsol + (k + 1) * NZ;
        memcpy(zn, s->bz + k * NZ, NZ * sizeof(double));
        mmpc_gemm_acc(NZ, 1, NZ, s->Az + k * NZ * NZ, q->ric.zsol + k * NZ, zn);
        mmpc_gemm_acc(NZ, 1, NU, s->Bz + k * NZ * NU, q->ric.usol + k * NU, zn);
    }
}

/* The plan from the route's solution (usol, zsol), its residuals, and the step's status. */
static int finish(mmpc_route *q, mmpc_solver *s, const double *x_hat, mmpc_info *info, int budget)
{
    int k;
    memcpy(s->xbar, x_hat, NX * sizeof(double));
    for (k = 1; k <= NH; k++)
        memcpy(s->xbar + k * NX, q->ric.zsol + k * NZ, NX * sizeof(double));
    memcpy(s->ubar, q->ric.usol, sizeof(s->ubar));
    residuals(s, q->ric.usol, q->ric.zsol, info->qp_res);
    return budget ? MMPC_BUDGET_EXHAUSTED : MMPC_SUCCESS;
}

/* ---------------------------------------------------------------------------------------------- */
/* the route interface (mmpc_internal.h) */

/* The step's QP: the held-row iteration from the warm rows (from the unconstrained optimum when there are none),
 * then, when it does not settle and the budget leaves room, the candidate rows, the hard LDP and the soft one when
 * the exact-penalty check asks for it. On success the plan is in s->xbar/ubar and the slacks in s->slack; the active
 * rows warm-start the next. When the budget cuts the step: the held iteration's last iterate or DAQP's best (a
 * primal-feasible trajectory, the last completed round's, the unconstrained optimum), torques within the limits. */
int mmpc_route_solve(mmpc_route *q, mmpc_solver *s, const double *x_hat, mmpc_info *info)
{
    int i, flag, iters = 0, soft = 0, need_soft = 0, have_feasible = 0, budget = 0, nwarm, held, have_ric = 0;
    int have_iterate;
    q->rounds = 0;
    q->est_setup[0] *= 0.95; /* costs seen long ago count less: the estimate follows the machine */
    q->est_setup[1] *= 0.95;
    q->est_factor *= 0.95;
    q->est_iter *= 0.95;
    q->est_held *= 0.95;
    q->est_ric *= 0.95;
    nwarm = warm_rows(q);
    q->same_time = 0;
    /* the unconstrained optimum: the held rows' first iterate when there are no warm rows, and DAQP's variables */
    if (nwarm == 0 && !(have_ric = riccati_timed(q, s)))
        return MMPC_QP_NAN;
    held = held_solve(q, s, &iters, nwarm == 0);
    if (held == HELD_SOFT) {
        /* the hard problem's optimum, primal feasible with every slack 0: the soft LDP starts from its rows, and
         * a cut step returns it */
        memcpy(q->feas_u, q->ric.usol, sizeof(q->feas_u));
        memcpy(q->feas_z, q->ric.zsol, sizeof(q->feas_z));
        memcpy(q->warm_u, q->held_u, sizeof(q->warm_u));
        memcpy(q->warm_w, q->held_w, sizeof(q->warm_w));
        have_feasible = 1;
        soft = 1;
        held = daqp_fits(q, s, iters, have_ric, 1) ? HELD_DAQP : HELD_CUT;
    }
    /* the held rows did not settle: DAQP solves the step when the budget leaves it room, else the step ends with
     * the held iteration's last iterate, as when the budget stops the iteration itself */
    if (held == HELD_DAQP && !soft && q->have_iterate && !daqp_fits(q, s, iters, have_ric, 0))
        held = HELD_CUT;
    have_iterate = held == HELD_DAQP && q->have_iterate;
    if (have_iterate)
        memcpy(q->iter_u, q->ric.usol, sizeof(q->iter_u));
    if (held != HELD_DAQP) {
        if (held == HELD_CUT)
            clip_and_roll(q, s);
        if (!mmpc_all_finite(q->ric.usol, NH * NU) || !mmpc_all_finite(q->ric.zsol, (NH + 1) * NZ))
            return MMPC_QP_NAN;
        info->iterations += iters;
        info->qp_status = held == HELD_SOLVED ? 1 : OUT_OF_BUDGET;
        info->qp_soft = 0;
        info->qp_rounds = 0;
        info->max_slack = 0.0;
        memset(s->slack, 0, sizeof(s->slack));
        q->warm_n = 0;
        for (i = 0; i < NH * NU + (NH + 1) * NW; i++) {
            const int w = i >= NH * NU, j = w ? i - NH * NU : i;
            const signed char h = w ? q->held_w[j] : q->held_u[j];
            if (!h || q->warm_n == MCAND)
                continue;
            q->warm_type[q->warm_n] = w ? ROW_W : ROW_U;
            q->warm_stage[q->warm_n] = w ? j / NW : j / NU;
            q->warm_idx[q->warm_n] = w ? j % NW : j % NU;
            q->warm_lower[q->warm_n] = h < 0;
            q->warm_n++;
        }
        return finish(q, s, x_hat, info, held == HELD_CUT);
    }
    if (!have_ric && !riccati_timed(q, s))
        return MMPC_QP_NAN;
    if (mmpc_budget_iterations_left(s, iters) <= 0) {
        /* no iteration left for a round (nor its candidate rows): the unconstrained optimum, its torques within the
         * limits; the next step starts from it, its held rows from what it violates */
        memcpy(q->ric.usol, q->ric.uu, sizeof(q->ric.usol));
        clip_and_roll(q, s);
        info->iterations += iters;
        info->qp_status = OUT_OF_BUDGET;
        info->qp_soft = soft;
        info->qp_rounds = 0;
        info->max_slack = 0.0;
        memset(s->slack, 0, sizeof(s->slack));
        q->warm_n = 0;
        return finish(q, s, x_hat, info, 1);
    }
    /* DAQP's candidates: the warm rows, then what the unconstrained optimum violates */
    q->ncand = 0;
    q->nwheel = 0;
    for (i = 0; i < NH * NU; i++)
        q->cand_of_u[i] = -1;
    for (i = 0; i < (NH + 1) * NW; i++)
        q->cand_of_w[i] = -1;
    warm_candidates(q, s);
    flag = add_violated(q, s, q->ric.uu, q->ric.zu, soft) == NO_ROOM ? NO_ROOM : ldp_solve(q, s, soft, &iters);
    if (MMPC_SOFT && !soft) {
        /* exact penalty: with hard rows feasible and every wheel-row multiplier <= rho1 the slacks are 0 */
        if (flag == -1)
            need_soft = 1;
        else if (flag > 0)
            for (i = 0; i < q->ncand && !need_soft; i++)
                if (q->act[i] && q->cand_type[i] == ROW_W &&
                    fabs(q->lam[q->row_of_cand[i]]) > MMPC_SLACK_L1 * (1.0 - 1e-9))
                    need_soft = 1;
        if (need_soft) {
            if (flag > 0) { /* the hard rows' optimum satisfies every row: feasible, if not optimal */
                memcpy(q->feas_u, q->ric.usol, sizeof(q->feas_u));
                memcpy(q->feas_z, q->ric.zsol, sizeof(q->feas_z));
                have_feasible = 1;
            }
            soft = 1;
            flag = ldp_solve(q, s, 1, &iters);
        }
    }
    info->iterations += iters;
    info->qp_status = flag;
    info->qp_soft = soft;
    info->qp_rounds = q->rounds;
    if (flag == OUT_OF_BUDGET) {
        /* the best the step has: a primal-feasible trajectory when there is one, else the last completed round's
         * (optimal for a subset of the rows) or the unconstrained optimum; the working set reached warm-starts the
         * next step, which continues the work */
        budget = 1;
        if (have_feasible) {
            memcpy(q->ric.usol, q->feas_u, sizeof(q->feas_u));
            memcpy(q->ric.zsol, q->feas_z, sizeof(q->feas_z));
        } else {
            /* the held iteration's iterate (closer to the optimum than a round over a subset of the rows, which
             * can break the others far), else the last round's or the unconstrained optimum; torques clipped */
            if (have_iterate)
                memcpy(q->ric.usol, q->iter_u, sizeof(q->iter_u));
            clip_and_roll(q, s);
        }
    } else if (flag <= 0) {
        q->warm_n = 0;
        if (flag == -1)
            return MMPC_QP_INFEASIBLE;
        if (flag == NO_ROOM)
            return MMPC_QP_ROWS;
        return flag == -4 ? MMPC_QP_MAX_ITER : MMPC_QP_OTHER;
    }
    if (!mmpc_all_finite(q->ric.usol, NH * NU) || !mmpc_all_finite(q->ric.zsol, (NH + 1) * NZ))
        return MMPC_QP_NAN;
    /* slacks (soft): s = sigma / sqrt(2 rho2) - rho1 / (2 rho2) >= 0 */
    memset(s->slack, 0, sizeof(s->slack));
    info->max_slack = 0.0;
    if (soft && !budget)
        for (i = 0; i < q->ncand; i++)
            if (q->cand_type[i] == ROW_W) {
                double sl = q->v[q->cand_sigma[i]] / sqrt(2.0 * MMPC_SLACK_L2) - MMPC_SLACK_L1 / (2.0 * MMPC_SLACK_L2);
                if (sl < 0.0)
                    sl = 0.0;
                s->slack[(q->cand_stage[i] - 1) * NW + q->cand_idx[i]] = sl;
                if (sl > info->max_slack)
                    info->max_slack = sl;
            }
    /* the active rows, for the next step's warm start; a step cut before any DAQP round, whose held rows gave no
     * iterate either, made no progress from its warm rows: the next starts from the unconstrained optimum */
    q->warm_n = 0;
    for (i = 0; i < q->ncand && !(budget && q->rounds == 0); i++) {
        if (!q->act[i])
            continue;
        q->warm_type[q->warm_n] = q->cand_type[i];
        q->warm_stage[q->warm_n] = q->cand_stage[i];
        q->warm_idx[q->warm_n] = q->cand_idx[i];
        q->warm_lower[q->warm_n] = q->act[i] < 0;
        q->warm_n++;
    }
    return finish(q, s, x_hat, info, budget);
}

mmpc_route *mmpc_route_create(mmpc_solver *s)
{
    mmpc_route *q = (mmpc_route *)calloc(1, sizeof(mmpc_route));
    (void)s; /* every step builds the LDP from s */
    if (q == NULL)
        return NULL;
    if (!daqp_setup(q)) {
        free(q);
        return NULL;
    }
    return q;
}

void mmpc_route_free(mmpc_route *q)
{
    if (q == NULL)
        return;
    q->dq.n = q->dw.n = NV_MAX;
    q->dq.m = q->dw.m = MDQ_MAX;
    free_daqp_ldp(&q->dw);
    free_daqp_workspace(&q->dw);
    free(q);
}

size_t mmpc_route_memory_bytes(const mmpc_route *q) { return sizeof(mmpc_route) + q->daqp_bytes; }

void mmpc_route_set_params(mmpc_route *q, mmpc_solver *s)
{
    (void)q; /* every step reads the limits and J from s */
    (void)s;
}

void mmpc_route_new_guess(mmpc_route *q) { q->warm_n = 0; }

void mmpc_route_same_time(mmpc_route *q) { q->same_time = 1; }

void mmpc_route_step_failed(mmpc_route *q)
{
    q->warm_n = 0;
}
