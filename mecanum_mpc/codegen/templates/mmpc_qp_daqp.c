/* mmpc_qp_daqp.c - the "daqp" QP route: the held-row iteration first (mmpc_held.c), then, when it does not
 * settle and the budget leaves room, the least-distance problem that DAQP solves exactly (mmpc_ldp.c); the
 * budget's cut, and the warm rows each step hands the next. mmpc_route_create sets DAQP's workspace up for the
 * largest LDP; solving allocates nothing.
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "mmpc_daqp.h"

#ifndef MMPC_HELD_ITER
#define MMPC_HELD_ITER 5 /* the held-row iteration's solves before it hands the step to DAQP */
#endif
#define HELD_DUAL_TOL 1e-9 /* a held row's multiplier this far below 0 releases it */
#define HELD_DAQP 0   /* held_solve: the step goes to DAQP */
#define HELD_SOLVED 1 /* held_solve: the QP's optimum */
#define HELD_CUT 2    /* held_solve: the budget ran out; the last iterate */
#define HELD_SOFT 3   /* held_solve: the hard problem's optimum, but a wheel row needs its slack */

/* the old interval (node) whose active rows warm-start new interval (node) k after the shift by one period
 * (-1: none; k + 1 when uniform) */
static const int warm_u_map[NH] = MMPC_WARM_U_INIT;
static const int warm_w_map[NH + 1] = MMPC_WARM_W_INIT;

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

/* The active-set update of one row held at side *h (+1, -1; 0: free) with multiplier mu, at value v against
 * limit +-lim: a held row whose multiplier is negative is released, a free one beyond its limit held. Returns
 * whether it changed. */
static int update_row(signed char *h, double mu, double v, double lim)
{
    if (*h != 0 && mu < -HELD_DUAL_TOL) {
        *h = 0;
        return 1;
    }
    if (*h == 0 && fabs(v) > lim) {
        *h = v > 0.0 ? 1 : -1;
        return 1;
    }
    return 0;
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
        for (i = 0; i < NH * NU; i++)
            changed |= update_row(&q->held_u[i], q->mu_u[i], q->ric.usol[i], tu);
        for (k = 1; k <= NH; k++)
            for (i = 0; i < NW; i++)
                changed |= update_row(&q->held_w[k * NW + i], q->mu_w[k * NW + i],
                                      wheel_speed(s, q->ric.zsol + k * NZ, i), tw);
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
    mmpc_ldp_residuals(s, q->ric.usol, q->ric.zsol, info->qp_res);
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
    mmpc_ldp_warm_candidates(q, s);
    flag = mmpc_ldp_add_violated(q, s, q->ric.uu, q->ric.zu, soft) == NO_ROOM ? NO_ROOM : mmpc_ldp_solve(q, s, soft, &iters);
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
            flag = mmpc_ldp_solve(q, s, 1, &iters);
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
    if (!mmpc_ldp_setup(q)) {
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
