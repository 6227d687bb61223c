/* mmpc_ldp.c - the "daqp" route's least-distance problem: a Riccati recursion turns the step's QP into a
 * least-distance problem (LDP) that DAQP's dual active-set method solves exactly, with only the rows that matter.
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
 * The recursion and the change of variables are in mmpc_riccati.c; this file holds the candidate rows and DAQP,
 * the route (mmpc_qp_daqp.c) what comes before them. mmpc_ldp_setup sets DAQP's workspace up for the largest LDP;
 * solving allocates nothing.
 */
#include <math.h>
#include <string.h>

#include "mmpc_daqp.h"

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
int mmpc_ldp_add_violated(mmpc_route *q, const mmpc_solver *s, const double *u, const double *z, int soft)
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

int mmpc_ldp_setup(mmpc_route *q)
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
int mmpc_ldp_solve(mmpc_route *q, const mmpc_solver *s, int soft, int *iters)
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
        added = mmpc_ldp_add_violated(q, s, q->ric.usol, q->ric.zsol, soft);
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
void mmpc_ldp_residuals(const mmpc_solver *s, const double *u, const double *z, double res[4])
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

/* DAQP's candidates from the warm rows (warm_u, warm_w), active on their side. */
void mmpc_ldp_warm_candidates(mmpc_route *q, const mmpc_solver *s)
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
