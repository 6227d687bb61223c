/* mmpc_solver.c - one real-time iteration (RTI) of the mecanum_mpc NMPC per call, in plain C99: the common part.
 *
 * A fixed solver, the same for every problem: the per-problem configuration header (mmpc_config.h: horizon,
 * dt, weights, limits, QP settings) and the CasADi-generated model functions (mmpc_model.c: the linearized RK4
 * step and the wheel Jacobian) plug into it, and one QP route solves the step's QP (mmpc_qp_daqp.c or
 * mmpc_qp_hpipm.c, through the interface of mmpc_internal.h). This file holds the lifecycle, the guess and its
 * shift, the heading anchoring, the step (linearization, QP data, fallback, clamp, timing) and the accessors.
 *
 * The QP of every step is the one of the Python "rti" backend:
 *
 *   min  sum_{k<N} (x_k - r_k)' Q (x_k - r_k) + (u_k - uff_k)' R (u_k - uff_k) + (u_k - u_{k-1})' S (u_k - u_{k-1})
 *        + (x_N - r_N)' Qf (x_N - r_N) + sum_{k=1..N} rho1 1's_k + rho2 s_k's_k
 *   s.t. x_0 = x_hat,  x_{k+1} = a_k + A_k x_k + B_k u_k  (F linearized at the shifted guess),
 *        -Tmax <= u_k <= Tmax,  -wmax - s_k <= J(p) v_k <= wmax + s_k,  s_k >= 0  (k = 1..N)
 *
 * with u_{-1} the previously applied input and uff_k the input reference (MMPC_INPUT_REFERENCE: the model's
 * feed-forward of the window, mmpc_uff stage by stage; else 0). A torque-rate weight S != 0 augments the state with the
 * previous input, z_k = [x_k; u_{k-1}], so that the route sees a stage-wise QP. With the disturbance observer
 * (MMPC_OBSERVER) F carries the wrench estimate d, updated from each measurement before the QP is built.
 *
 * Memory: mmpc_create() allocates everything (the solver struct and the route's workspace); mmpc_step(),
 * mmpc_reset() and mmpc_set_params() allocate nothing.
 */
#define _POSIX_C_SOURCE 199309L

#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "mmpc_internal.h"
#include "mmpc_model.h"

#define MMPC_TWO_PI 6.28318530717958647692

/* ---------------------------------------------------------------------------------------------- */
const double mmpc_stage_dt[NH] = MMPC_STAGE_DT_INIT;
const double mmpc_stage_weight[NH] = MMPC_STAGE_WEIGHT_INIT;
#if !MMPC_UNIFORM
static const int shift_j[NH + 1] = MMPC_SHIFT_J_INIT;
static const double shift_w[NH + 1] = MMPC_SHIFT_W_INIT;
static const int shift_ju[NH] = MMPC_SHIFT_JU_INIT;
#endif

/* x_next, A = dF/dx, B = dF/du (and, with the observer, E = dF/dd, NULL: not wanted) of the model discretized
 * over the interval h at (x, u, p) and the wrench estimate d (CasADi-generated). */
static void linearize(const mmpc_solver *s, const double *x, const double *u, double h, double *xn, double *A,
                      double *B, double *E)
{
    const double *arg[mmpc_lin_SZ_ARG + 1];
    double *res[mmpc_lin_SZ_RES + 1];
    casadi_int iw[mmpc_lin_SZ_IW + 1];
    double w[mmpc_lin_SZ_W + 1];
    arg[0] = x;
    arg[1] = u;
    arg[2] = s->p;
    res[0] = xn;
    res[1] = A;
    res[2] = B;
#if MMPC_OBSERVER
    arg[3] = s->d;
    res[3] = E;
    arg[4] = &h;
#else
    (void)E;
    arg[3] = &h;
#endif
    mmpc_lin(arg, res, iw, w, 0);
}

static void wheel_jacobian(const double *p, double *J)
{
    const double *arg[mmpc_wheel_jac_SZ_ARG + 1];
    double *res[mmpc_wheel_jac_SZ_RES + 1];
    casadi_int iw[mmpc_wheel_jac_SZ_IW + 1];
    double w[mmpc_wheel_jac_SZ_W + 1];
    arg[0] = p;
    res[0] = J;
    mmpc_wheel_jac(arg, res, iw, w, 0);
}

/* Whether the n states x (stage-major) are plausible: every |X|, |Y|, |theta| <= MMPC_POSITION_LIMIT and every
 * velocity within MMPC_SPEED_FACTOR times the largest it can have alone with every wheel at wheel_speed_max (from
 * the wheel Jacobian J of the current parameters), as the Python side's state_limits. NaN fails too. */
static int plausible_states(const mmpc_solver *s, const double *x, int n)
{
    double lim[NX];
    int i, k;
    for (i = 0; i < 3; i++) {
        double top = 0.0;
        for (k = 0; k < NW; k++)
            top = fmax(top, fabs(s->J[k + NW * i]));
        lim[i] = MMPC_POSITION_LIMIT;
        lim[3 + i] = MMPC_SPEED_FACTOR * s->p[7] / top;
    }
    for (k = 0; k < n; k++)
        for (i = 0; i < NX; i++)
            if (!(fabs(x[k * NX + i]) <= lim[i]))
                return 0;
    return 1;
}

/* Whether the parameters p are plausible: every entry within [MMPC_PARAM_MIN, MMPC_PARAM_MAX] (NaN fails). */
static int plausible_params(const double *p)
{
    int i;
    for (i = 0; i < NP; i++)
        if (!(p[i] >= MMPC_PARAM_MIN && p[i] <= MMPC_PARAM_MAX))
            return 0;
    return 1;
}

/* The weights in HPIPM's convention (twice ours); the torque-rate weight acts on z = [x; u_{k-1}]. */
static void set_weights(mmpc_solver *s)
{
    int i, j, k;
    memset(s->Qz, 0, sizeof(s->Qz));
    memset(s->QzN, 0, sizeof(s->QzN));
    memset(s->Sz, 0, sizeof(s->Sz));
    for (j = 0; j < NX; j++)
        for (i = 0; i < NX; i++) {
            s->Qz[i + NZ * j] = 2.0 * s->Q[i + NX * j];
            s->QzN[i + NZ * j] = 2.0 * s->Qf[i + NX * j];
        }
    for (j = 0; j < NU; j++)
        for (i = 0; i < NU; i++)
            s->Rz[i + NU * j] = 2.0 * s->R[i + NU * j] + (MMPC_TORQUE_RATE ? 2.0 * s->S[i + NU * j] : 0.0);
#if MMPC_TORQUE_RATE
    for (j = 0; j < NU; j++)
        for (i = 0; i < NU; i++) {
            s->Qz[(NX + i) + NZ * (NX + j)] = 2.0 * s->S[i + NU * j];
            s->Sz[i + NU * (NX + j)] = -2.0 * s->S[i + NU * j];
        }
#endif
    /* stage k: the tracking and torque weights times h_k / dt, the torque-rate weight as it is */
    for (k = 0; k < NH; k++) {
        double wk = mmpc_stage_weight[k], *Qk = s->Qzk + k * NZ * NZ, *Rk = s->Rzk + k * NU * NU;
        memcpy(Qk, s->Qz, sizeof(s->Qz));
        memcpy(Rk, s->Rz, sizeof(s->Rz));
        if (wk == 1.0)
            continue;
        for (j = 0; j < NX; j++)
            for (i = 0; i < NX; i++)
                Qk[i + NZ * j] *= wk;
        for (j = 0; j < NU; j++)
            for (i = 0; i < NU; i++)
                Rk[i + NU * j] = 2.0 * wk * s->R[i + NU * j] + (MMPC_TORQUE_RATE ? 2.0 * s->S[i + NU * j] : 0.0);
    }
}

/* ---------------------------------------------------------------------------------------------- */
/* lifecycle */

mmpc_solver *mmpc_create(void)
{
    static const double Q0[NX * NX] = MMPC_Q_INIT, R0[NU * NU] = MMPC_R_INIT;
    static const double Qf0[NX * NX] = MMPC_QF_INIT, S0[NU * NU] = MMPC_S_INIT, p0[NP] = MMPC_P_INIT;
    static const double x_zero[NX] = {0.0};
    mmpc_solver *s = (mmpc_solver *)calloc(1, sizeof(mmpc_solver));
    if (s == NULL)
        return NULL;
    memcpy(s->Q, Q0, sizeof(Q0));
    memcpy(s->R, R0, sizeof(R0));
    memcpy(s->Qf, Qf0, sizeof(Qf0));
    memcpy(s->S, S0, sizeof(S0));
    memcpy(s->p, p0, sizeof(p0));
    s->budget_iter = MMPC_BUDGET_ITER;
    s->budget_time = MMPC_BUDGET_TIME;
    set_weights(s);
    wheel_jacobian(s->p, s->J);
    s->route = mmpc_route_create(s);
    if (s->route == NULL) {
        mmpc_free(s);
        return NULL;
    }
    mmpc_reset(s, x_zero);
    return s;
}

void mmpc_free(mmpc_solver *s)
{
    if (s == NULL)
        return;
    mmpc_route_free(s->route);
    free(s);
}

/* The cold guess: x0 repeated, zero torques, no plan. */
static void mmpc_reset_guess(mmpc_solver *s, const double x0[NX])
{
    int k;
    for (k = 0; k <= NH; k++)
        memcpy(s->xs + k * NX, x0, NX * sizeof(double));
    memset(s->us, 0, sizeof(s->us));
    memset(s->slack, 0, sizeof(s->slack));
    s->shift_pending = 0;
    s->fail_count = 0;
    mmpc_route_new_guess(s->route);
}

int mmpc_reset(mmpc_solver *s, const double x0[NX])
{
    if (s == NULL || x0 == NULL || !mmpc_all_finite(x0, NX))
        return MMPC_BAD_ARGUMENT;
    if (!plausible_states(s, x0, 1))
        return MMPC_IMPLAUSIBLE_MEASUREMENT;
    mmpc_reset_guess(s, x0);
    memset(s->u_prev, 0, sizeof(s->u_prev));
    memset(&s->last, 0, sizeof(s->last));
#if MMPC_OBSERVER
    memset(s->d, 0, sizeof(s->d));
    s->obs_valid = 0;
#endif
    return MMPC_SUCCESS;
}

int mmpc_warm_start(mmpc_solver *s, const double x0[NX], const double ref[(NH + 1) * NX])
{
    double u[NU];
    int status, budget_iter, i;
    double budget_time;
    if (s == NULL || ref == NULL || mmpc_reset(s, x0) != MMPC_SUCCESS)
        return MMPC_BAD_ARGUMENT;
    budget_iter = s->budget_iter;
    budget_time = s->budget_time;
    s->budget_iter = 0;
    s->budget_time = 0.0;
    status = mmpc_step(s, x0, ref, u, NULL);
    s->budget_iter = budget_iter;
    s->budget_time = budget_time;
    if (status != MMPC_SUCCESS) {
        mmpc_reset(s, x0);
        return status;
    }
    s->shift_pending = 0; /* the plan is for the next step's own time */
    mmpc_route_same_time(s->route);
    for (i = 0; i < NU; i++)
        s->u_prev[i] = 0.0; /* nothing was applied */
#if MMPC_OBSERVER
    memset(s->d, 0, sizeof(s->d));
    s->obs_valid = 0;
#endif
    return MMPC_SUCCESS;
}

int mmpc_set_params(mmpc_solver *s, const double p[NP])
{
    int i;
    if (s == NULL || p == NULL)
        return MMPC_BAD_ARGUMENT;
    for (i = 0; i < NP; i++)
        if (!isfinite(p[i]) || p[i] <= 0.0)
            return MMPC_BAD_ARGUMENT;
    if (!plausible_params(p))
        return MMPC_IMPLAUSIBLE_PARAMS;
    memcpy(s->p, p, sizeof(s->p));
    wheel_jacobian(s->p, s->J);
    mmpc_route_set_params(s->route, s);
    return MMPC_SUCCESS;
}

void mmpc_get_params(const mmpc_solver *s, double p[NP])
{
    if (s == NULL || p == NULL)
        return;
    memcpy(p, s->p, sizeof(s->p));
}

int mmpc_set_budget(mmpc_solver *s, int iterations, double seconds)
{
    if (s == NULL || iterations < 0 || !isfinite(seconds) || seconds < 0.0)
        return MMPC_BAD_ARGUMENT;
    s->budget_iter = iterations;
    s->budget_time = seconds;
    return MMPC_SUCCESS;
}

/* ---------------------------------------------------------------------------------------------- */
/* the step */

/* The guess: the plan shifted by one stage (xbar_N = F(x*_N, u*_{N-1}), ubar_{N-1} = u*_{N-1}), or the
 * plan itself right after a reset (x0 repeated, zero torques). */
static void make_guess(mmpc_solver *s)
{
    if (s->shift_pending) {
        double A[NX * NX], B[NX * NU];
#if MMPC_UNIFORM
        memcpy(s->xbar, s->xs + NX, NH * NX * sizeof(double));
        memcpy(s->ubar, s->us + NU, (NH - 1) * NU * sizeof(double));
        memcpy(s->ubar + (NH - 1) * NU, s->us + (NH - 1) * NU, NU * sizeof(double));
        linearize(s, s->xs + NH * NX, s->us + (NH - 1) * NU, MMPC_DT, s->xbar + NH * NX, A, B, NULL);
#else
        /* the plan one period later, interpolated between its stages (mecanum_mpc's shift_map) */
        double past[NX];
        int k, i;
        linearize(s, s->xs + NH * NX, s->us + (NH - 1) * NU, MMPC_DT, past, A, B, NULL);
        for (k = 0; k <= NH; k++) {
            const double *a = s->xs + shift_j[k] * NX, *b = shift_j[k] < NH ? a + NX : past;
            double w = shift_w[k];
            for (i = 0; i < NX; i++)
                s->xbar[k * NX + i] = (1.0 - w) * a[i] + w * b[i];
        }
        for (k = 0; k < NH; k++)
            memcpy(s->ubar + k * NU, s->us + shift_ju[k] * NU, NU * sizeof(double));
#endif
    } else {
        memcpy(s->xbar, s->xs, sizeof(s->xbar));
        memcpy(s->ubar, s->us, sizeof(s->ubar));
    }
}

/* The reference window with its heading unwrapped along k and anchored to the measured heading, as the
 * Python backend does (mecanum_mpc.control.nmpc.anchor_reference): theta_k -= 2 pi sum_{j<=k} round((theta_j -
 * theta_{j-1}) / 2 pi), then every heading moves by 2 pi round((theta_hat - theta_0) / 2 pi). */
static void anchor_reference(mmpc_solver *s, const double *ref, double theta_hat)
{
    double cum = 0.0, offset;
    int k;
    memcpy(s->ref, ref, sizeof(s->ref));
    for (k = 1; k <= NH; k++) {
        double d = ref[k * NX + 2] - ref[(k - 1) * NX + 2];
        cum += MMPC_TWO_PI * nearbyint(d / MMPC_TWO_PI);
        s->ref[k * NX + 2] = ref[k * NX + 2] - cum;
    }
    offset = MMPC_TWO_PI * nearbyint((theta_hat - s->ref[2]) / MMPC_TWO_PI);
    for (k = 0; k <= NH; k++)
        s->ref[k * NX + 2] += offset;
}

/* A measured heading that jumped by whole turns from the guess's (a wrapped heading): move the guess along. */
static void turn_guess(mmpc_solver *s, double theta_hat)
{
    double turns = MMPC_TWO_PI * nearbyint((theta_hat - s->xbar[2]) / MMPC_TWO_PI);
    int k;
    if (turns != 0.0)
        for (k = 0; k <= NH; k++)
            s->xbar[k * NX + 2] += turns;
}

#if MMPC_CORRECTION
static void grid_correction(mmpc_solver *s, const double *d);
#endif

#if MMPC_INPUT_REFERENCE
/* The input reference of the (anchored) window, u_ff,k = mmpc_uff(r_k, v(r_{k+1}), p[, d]) (CasADi-generated:
 * the least-norm torques that take the model from r_k to the velocity of r_{k+1}), and its gradients
 * rz_k = -2 R u_ff,k. */
static void input_reference(mmpc_solver *s, const double *d)
{
    const double *arg[mmpc_uff_SZ_ARG + 1];
    double *res[mmpc_uff_SZ_RES + 1];
    casadi_int iw[mmpc_uff_SZ_IW + 1];
    double w[mmpc_uff_SZ_W + 1];
    int k, i, j;
    arg[2] = s->p;
#if MMPC_OBSERVER
    arg[3] = d;
#else
    (void)d;
#endif
    for (k = 0; k < NH; k++) {
        arg[0] = s->ref + k * NX;
        arg[1] = s->ref + (k + 1) * NX + 3;
        arg[MMPC_OBSERVER ? 4 : 3] = mmpc_stage_dt + k;
        res[0] = s->u_ff + k * NU;
        mmpc_uff(arg, res, iw, w, 0);
    }
    for (k = 0; k < NH; k++)
        for (i = 0; i < NU; i++) {
            double v = 0.0;
            for (j = 0; j < NU; j++)
                v += s->R[i + NU * j] * s->u_ff[k * NU + j];
            s->rz[k * NU + i] = mmpc_stage_weight[k] == 1.0 ? -2.0 * v : -2.0 * mmpc_stage_weight[k] * v;
        }
#if MMPC_CORRECTION
    grid_correction(s, d);
#endif
}
#endif

#if MMPC_CORRECTION
/* r_{k+1} - F_k(r_k, u_ff,k) of stage k into g (6): where the model under the input reference leaves the
 * reference over the interval (mmpc_pred, CasADi-generated). */
static void model_gap(const mmpc_solver *s, const double *d, int k, double *g)
{
    const double *arg[mmpc_pred_SZ_ARG + 1];
    double *res[mmpc_pred_SZ_RES + 1];
    casadi_int iw[mmpc_pred_SZ_IW + 1];
    double w[mmpc_pred_SZ_W + 1], xn[NX];
    int i;
    arg[0] = s->ref + k * NX;
    arg[1] = s->u_ff + k * NU;
    arg[2] = s->p;
#if MMPC_OBSERVER
    arg[3] = d;
#else
    (void)d;
#endif
    arg[MMPC_OBSERVER ? 4 : 3] = mmpc_stage_dt + k;
    res[0] = xn;
    mmpc_pred(arg, res, iw, w, 0);
    for (i = 0; i < NX; i++)
        g[i] = s->ref[(k + 1) * NX + i] - xn[i];
}

/* The grid correction (mmpc_config.h): c_k = r_{k+1} - F_k(r_k, u_ff,k) - m_k e on the intervals of m_k > 1
 * periods, added to their affine terms bz (after the input reference u_ff of the window). */
static void grid_correction(mmpc_solver *s, const double *d)
{
    double e[NX], g[NX];
    int k, i;
    model_gap(s, d, MMPC_CORRECTION_DRIFT, e);
    for (k = 0; k < NH; k++) {
        double m = floor(mmpc_stage_dt[k] / MMPC_DT + 0.5);
        if (m < 2.0)
            continue;
        model_gap(s, d, k, g);
        for (i = 0; i < NX; i++)
            s->bz[k * NZ + i] += g[i] - m * e[i];
    }
}
#endif

#if MMPC_OBSERVER
/* The observer's update from the measurement x_hat (finite) into d_new: d + g delta with delta =
 * mmpc_observer(x', u', p, d, v_hat) (CasADi-generated, the Python observer's correction), x', u' the last
 * successful step's measurement and applied input. d_new = d when there is none or delta is not finite. */
static void observer_update(const mmpc_solver *s, const double *x_hat, double *d_new)
{
    const double *arg[mmpc_observer_SZ_ARG + 1];
    double *res[mmpc_observer_SZ_RES + 1];
    casadi_int iw[mmpc_observer_SZ_IW + 1];
    double w[mmpc_observer_SZ_W + 1], delta[3];
    int i;
    memcpy(d_new, s->d, sizeof(s->d));
    if (!s->obs_valid)
        return;
    arg[0] = s->obs_x;
    arg[1] = s->obs_u;
    arg[2] = s->p;
    arg[3] = s->d;
    arg[4] = x_hat + 3;
    res[0] = delta;
    mmpc_observer(arg, res, iw, w, 0);
    if (!mmpc_all_finite(delta, 3))
        return;
    for (i = 0; i < 3; i++)
        d_new[i] = s->d[i] + MMPC_OBSERVER_GAIN * delta[i];
}
#endif

/* Linearize at the guess and build the stage-wise QP data: Az, Bz, bz, qz, rz, z0. With the observer the
 * linearization is at the previous estimate s->d and the affine terms move by E_k (d_new - s->d), as the Python
 * backend does between its preparation and its feedback. */
static void prepare_qp(mmpc_solver *s, const double *x_hat, const double *d_new)
{
    int k, i, j;
    for (k = 0; k < NH; k++) {
        double *E = NULL;
#if MMPC_OBSERVER
        E = s->E + k * NX * 3;
#endif
        linearize(s, s->xbar + k * NX, s->ubar + k * NU, mmpc_stage_dt[k], s->f + k * NX, s->A + k * NX * NX,
                  s->B + k * NX * NU, E);
    }
    for (k = 0; k < NH; k++) {
        const double *A = s->A + k * NX * NX, *B = s->B + k * NX * NU, *xb = s->xbar + k * NX, *ub = s->ubar + k * NU;
        double *Az = s->Az + k * NZ * NZ, *Bz = s->Bz + k * NZ * NU, *bz = s->bz + k * NZ;
        memset(Az, 0, NZ * NZ * sizeof(double));
        memset(Bz, 0, NZ * NU * sizeof(double));
        memset(bz, 0, NZ * sizeof(double));
        for (j = 0; j < NX; j++)
            for (i = 0; i < NX; i++)
                Az[i + NZ * j] = A[i + NX * j];
        for (j = 0; j < NU; j++)
            for (i = 0; i < NX; i++)
                Bz[i + NZ * j] = B[i + NX * j];
#if MMPC_TORQUE_RATE
        for (i = 0; i < NU; i++)
            Bz[(NX + i) + NZ * i] = 1.0;
#endif
        /* a_k = F(xbar, ubar) - A xbar - B ubar */
        for (i = 0; i < NX; i++) {
            double v = s->f[k * NX + i];
            for (j = 0; j < NX; j++)
                v -= A[i + NX * j] * xb[j];
            for (j = 0; j < NU; j++)
                v -= B[i + NX * j] * ub[j];
            bz[i] = v;
        }
#if MMPC_OBSERVER
        {
            const double *E = s->E + k * NX * 3;
            double dd[3];
            for (j = 0; j < 3; j++)
                dd[j] = d_new[j] - s->d[j];
            if (dd[0] != 0.0 || dd[1] != 0.0 || dd[2] != 0.0)
                for (i = 0; i < NX; i++) {
                    double v = 0.0;
                    for (j = 0; j < 3; j++)
                        v += E[i + NX * j] * dd[j];
                    bz[i] += v;
                }
        }
#endif
    }
    /* gradients -2 W r_k on the state part (stage 0's is irrelevant: x_0 is fixed) */
    for (k = 0; k <= NH; k++) {
        const double *W = (k == NH) ? s->Qf : s->Q;
        double wk = (k == NH) ? 1.0 : mmpc_stage_weight[k];
        double *q = s->qz + k * NZ;
        memset(q, 0, NZ * sizeof(double));
        for (i = 0; i < NX; i++) {
            double v = 0.0;
            for (j = 0; j < NX; j++)
                v += W[i + NX * j] * s->ref[k * NX + j];
            q[i] = wk == 1.0 ? -2.0 * v : -2.0 * wk * v;
        }
    }
#if MMPC_INPUT_REFERENCE
    input_reference(s, d_new);
#endif
    (void)d_new;
    memset(s->z0, 0, sizeof(s->z0));
    memcpy(s->z0, x_hat, NX * sizeof(double));
#if MMPC_TORQUE_RATE
    memcpy(s->z0 + NX, s->u_prev, NU * sizeof(double));
#endif
}

/* The least-norm du (4) with Bv du = r (3), Bv the velocity rows 3..5 of B (column-major, leading dimension ld):
 * du = Bv' (Bv Bv')^-1 r, by Cramer's rule (Bv Bv' is 3 x 3). Returns 0, du untouched, when Bv Bv' is singular. */
static int least_norm_velocity(const double *B, int ld, const double *r, double *du)
{
    double M[9], y[3], det;
    int i, j, k;
    for (i = 0; i < 3; i++)
        for (j = 0; j < 3; j++) {
            double v = 0.0;
            for (k = 0; k < NU; k++)
                v += B[(3 + i) + ld * k] * B[(3 + j) + ld * k];
            M[i + 3 * j] = v;
        }
    det = M[0] * (M[4] * M[8] - M[7] * M[5]) - M[3] * (M[1] * M[8] - M[7] * M[2]) + M[6] * (M[1] * M[5] - M[4] * M[2]);
    if (!(fabs(det) > 0.0) || !isfinite(det))
        return 0;
    for (i = 0; i < 3; i++) {
        double Mi[9];
        memcpy(Mi, M, sizeof(Mi));
        for (j = 0; j < 3; j++)
            Mi[j + 3 * i] = r[j];
        y[i] = (Mi[0] * (Mi[4] * Mi[8] - Mi[7] * Mi[5]) - Mi[3] * (Mi[1] * Mi[8] - Mi[7] * Mi[2]) +
                Mi[6] * (Mi[1] * Mi[5] - Mi[4] * Mi[2])) / det;
    }
    for (j = 0; j < NU; j++) {
        double v = 0.0;
        for (i = 0; i < 3; i++)
            v += B[(3 + i) + ld * j] * y[i];
        du[j] = v;
    }
    return 1;
}

/* The fallback once the plan is used up (or when there is none): the least-norm torques that take the model from
 * x_hat to rest (zero body velocities) in one period, by Gauss-Newton on the linearized step from u = 0 (with the
 * wrench estimate d), scaled down as a whole to +-torque_max -- the Python NMPC's braking_input. Zero torque when
 * x_hat is not finite or not plausible (nothing to brake from). */
static void brake(mmpc_solver *s, const double *x_hat, const double *d, double *u)
{
    double xn[NX], A[NX * NX], B[NX * NU], peak = 0.0;
    int it, j;
#if MMPC_OBSERVER
    double d_keep[3];
    memcpy(d_keep, s->d, sizeof(d_keep));
    memcpy(s->d, d, sizeof(d_keep));
#else
    (void)d;
#endif
    memset(u, 0, NU * sizeof(double));
    if (mmpc_all_finite(x_hat, NX) && plausible_states(s, x_hat, 1))
        for (it = 0; it < 4; it++) {
            double du[NU];
            linearize(s, x_hat, u, MMPC_DT, xn, A, B, NULL);
            /* the least-norm change that takes the next velocity to 0 */
            if (!least_norm_velocity(B, NX, xn + 3, du))
                break;
            for (j = 0; j < NU; j++)
                u[j] -= du[j];
        }
#if MMPC_OBSERVER
    memcpy(s->d, d_keep, sizeof(d_keep));
#endif
    for (j = 0; j < NU; j++)
        peak = fmax(peak, fabs(u[j]));
    if (!isfinite(peak) || !mmpc_all_finite(u, NU))
        memset(u, 0, NU * sizeof(double));
    else if (peak > s->p[6])
        for (j = 0; j < NU; j++)
            u[j] *= s->p[6] / peak;
}

double mmpc_cpu_clock_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

double mmpc_clock_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* The degraded input of a step whose budget ran out, kept within the wheel-speed limits at the next sample: u is
 * moved toward the torque that holds the measured velocity (least norm, clamped), u_safe, just far enough that no
 * wheel's predicted speed at stage 1 (the step's linearization) exceeds the limit, or what u_safe leaves (a robot
 * already over the limit is not pushed further). Both ends are within the torque limits, so the result is. */
static void wheel_guard(const mmpc_solver *s, double *u)
{
    const double *A = s->Az, *B = s->Bz, *b = s->bz, *z0 = s->z0;
    double v0[3], Bv[3 * NU], r[3], safe[NU], w0[NW], dw[NW], alpha = 1.0, tmax = s->p[6];
    int i, j, k;
    for (i = 0; i < 3; i++) { /* v_1 = v0 + Bv u (the velocity rows 3..5 of stage 0) */
        double v = b[3 + i];
        for (j = 0; j < NZ; j++)
            v += A[(3 + i) + NZ * j] * z0[j];
        v0[i] = v;
        for (j = 0; j < NU; j++)
            Bv[i + 3 * j] = B[(3 + i) + NZ * j];
        r[i] = z0[3 + i] - v; /* the change that holds the measured velocity */
    }
    if (!least_norm_velocity(B, NZ, r, safe))
        return;
    for (j = 0; j < NU; j++) /* u_safe, clamped */
        safe[j] = safe[j] > tmax ? tmax : (safe[j] < -tmax ? -tmax : safe[j]);
    for (i = 0; i < NW; i++) { /* wheel speeds at stage 1: w0 at u_safe, dw per unit of (u - u_safe) */
        double a = 0.0, d = 0.0;
        for (k = 0; k < 3; k++) {
            double bs = 0.0, bd = 0.0;
            for (j = 0; j < NU; j++) {
                bs += Bv[k + 3 * j] * safe[j];
                bd += Bv[k + 3 * j] * (u[j] - safe[j]);
            }
            a += s->J[i + NW * k] * (v0[k] + bs);
            d += s->J[i + NW * k] * bd;
        }
        w0[i] = a;
        dw[i] = d;
    }
    for (i = 0; i < NW; i++) {
        double lim = fabs(w0[i]) > s->p[7] ? fabs(w0[i]) : s->p[7];
        if (w0[i] + alpha * dw[i] > lim)
            alpha = (lim - w0[i]) / dw[i];
        if (w0[i] + alpha * dw[i] < -lim)
            alpha = (-lim - w0[i]) / dw[i];
    }
    if (!(alpha >= 0.0))
        alpha = 0.0;
    for (j = 0; j < NU; j++)
        u[j] = safe[j] + alpha * (u[j] - safe[j]);
}

int mmpc_step(mmpc_solver *s, const double x_hat[NX], const double ref[(NH + 1) * NX], double u_out[NU],
              mmpc_info *info_out)
{
    mmpc_info info;
    double t0 = mmpc_clock_s(), t1 = t0, t2 = t0, c0 = mmpc_cpu_clock_s();
    double tmax, d_new[3] = {0.0, 0.0, 0.0};
    int status, i, shifted;
    if (s == NULL || x_hat == NULL || ref == NULL || u_out == NULL) {
        if (u_out != NULL)
            memset(u_out, 0, NU * sizeof(double));
        return MMPC_BAD_ARGUMENT;
    }
    tmax = s->p[6];
    s->t_start = t0;
    memset(&info, 0, sizeof(info));
    shifted = s->shift_pending;
    info.first_step = !shifted;

    make_guess(s);
#if MMPC_OBSERVER
    if (mmpc_all_finite(x_hat, NX) && plausible_states(s, x_hat, 1))
        observer_update(s, x_hat, d_new);
    else
        memcpy(d_new, s->d, sizeof(d_new));
#endif
    if (!mmpc_all_finite(x_hat, NX)) {
        status = MMPC_BAD_MEASUREMENT;
    } else if (!mmpc_all_finite(ref, (NH + 1) * NX)) {
        status = MMPC_BAD_REFERENCE;
    } else if (!plausible_states(s, x_hat, 1)) {
        status = MMPC_IMPLAUSIBLE_MEASUREMENT;
    } else if (!plausible_states(s, ref, NH + 1)) {
        status = MMPC_IMPLAUSIBLE_REFERENCE;
    } else {
        anchor_reference(s, ref, x_hat[2]);
        turn_guess(s, x_hat[2]);
        prepare_qp(s, x_hat, d_new);
        t1 = mmpc_clock_s();
        status = mmpc_route_solve(s->route, s, x_hat, &info);
        t2 = mmpc_clock_s();
        if ((status == MMPC_SUCCESS || status == MMPC_BUDGET_EXHAUSTED) &&
            (!mmpc_all_finite(s->xbar, (NH + 1) * NX) || !mmpc_all_finite(s->ubar, NH * NU)))
            status = MMPC_QP_NAN;
        if (status == MMPC_SUCCESS || status == MMPC_BUDGET_EXHAUSTED) {
            memcpy(s->xs, s->xbar, sizeof(s->xs));
            memcpy(s->us, s->ubar, sizeof(s->us));
        }
        if (status == MMPC_BUDGET_EXHAUSTED) { /* the plan's inputs within the limits, for the shift and fallbacks */
            for (i = 0; i < NH * NU; i++)
                s->us[i] = s->us[i] > tmax ? tmax : (s->us[i] < -tmax ? -tmax : s->us[i]);
            wheel_guard(s, s->us);
        }
    }
    if (status == MMPC_SUCCESS || status == MMPC_BUDGET_EXHAUSTED) {
        /* solved, or the best the budget allowed: the next step shifts it and continues from it */
        s->shift_pending = 1;
        s->fail_count = 0;
        memcpy(u_out, s->us, NU * sizeof(double));
    } else {
        /* fallback (as the Python backend): with a plan, the next step shifts the guess once more and the
         * input is the last successful plan's next one (0 N m past its end); without a plan (no success since
         * the reset) the next step starts cold again, from this measurement when it is finite, and the input
         * is 0 N m. The guess buffers may hold a rejected solution: rebuild them. */
        info.fallback = 1;
        memset(s->slack, 0, sizeof(s->slack));
        mmpc_route_step_failed(s->route);
        if (shifted) {
            make_guess(s);
            if (mmpc_all_finite(x_hat, NX))
                turn_guess(s, x_hat[2]);
            memcpy(s->xs, s->xbar, sizeof(s->xs));
            memcpy(s->us, s->ubar, sizeof(s->us));
            s->fail_count++;
            if (s->fail_count < MMPC_PERIODS)
                memcpy(u_out, s->us, NU * sizeof(double));
            else
                brake(s, x_hat, d_new, u_out);
        } else {
            if (mmpc_all_finite(x_hat, NX) && plausible_states(s, x_hat, 1))
                mmpc_reset_guess(s, x_hat);
            brake(s, x_hat, d_new, u_out);
        }
    }
    for (i = 0; i < NU; i++) {
        /* an active-set or interior-point solution may sit a rounding error beyond a bound: not a clamp */
        double u = u_out[i];
        double c = isfinite(u) ? u : 0.0;
        if (c > tmax)
            c = tmax;
        if (c < -tmax)
            c = -tmax;
        if (!isfinite(u) || fabs(u) > tmax * (1.0 + 1e-6))
            info.clamped = 1;
        u_out[i] = c;
        s->u_prev[i] = c;
    }
#if MMPC_OBSERVER
    /* the new estimate from now on (the fallback's guess above still used the old one, as in Python); the next
     * update predicts from this step only when it succeeded */
    memcpy(s->d, d_new, sizeof(s->d));
    s->obs_valid = status == MMPC_SUCCESS;
    if (s->obs_valid) {
        memcpy(s->obs_x, x_hat, sizeof(s->obs_x));
        memcpy(s->obs_u, u_out, sizeof(s->obs_u));
    }
#endif
    info.status = status;
    info.lin_time_s = t1 - t0;
    info.qp_time_s = t2 - t1;
    info.solve_time_s = mmpc_clock_s() - t0;
    info.cpu_time_s = mmpc_cpu_clock_s() - c0;
    if (s->budget_iter > 0)
        info.budget_used = (double)info.iterations / (double)s->budget_iter;
    if (s->budget_time > 0.0 && info.solve_time_s / s->budget_time > info.budget_used)
        info.budget_used = info.solve_time_s / s->budget_time;
    s->last = info;
    if (info_out != NULL)
        *info_out = info;
    return status;
}

/* ---------------------------------------------------------------------------------------------- */
/* accessors */

void mmpc_get_prediction(const mmpc_solver *s, double x_pred[(NH + 1) * NX])
{
    if (s != NULL && x_pred != NULL)
        memcpy(x_pred, s->xs, sizeof(s->xs));
}

void mmpc_get_inputs(const mmpc_solver *s, double u_pred[NH * NU])
{
    if (s != NULL && u_pred != NULL)
        memcpy(u_pred, s->us, sizeof(s->us));
}

void mmpc_get_reference(const mmpc_solver *s, double ref[(NH + 1) * NX])
{
    if (s != NULL && ref != NULL)
        memcpy(ref, s->ref, sizeof(s->ref));
}

void mmpc_get_disturbance(const mmpc_solver *s, double d[3])
{
    if (d == NULL)
        return;
#if MMPC_OBSERVER
    if (s != NULL) {
        memcpy(d, s->d, sizeof(s->d));
        return;
    }
#else
    (void)s;
#endif
    d[0] = d[1] = d[2] = 0.0;
}

void mmpc_get_info(const mmpc_solver *s, mmpc_info *info)
{
    if (s != NULL && info != NULL)
        *info = s->last;
}

int mmpc_last_status(const mmpc_solver *s)
{
    return s == NULL ? MMPC_BAD_ARGUMENT : s->last.status;
}

int mmpc_last_iterations(const mmpc_solver *s)
{
    return s == NULL ? 0 : s->last.iterations;
}

double mmpc_last_solve_time(const mmpc_solver *s)
{
    return s == NULL ? 0.0 : s->last.solve_time_s;
}

const char *mmpc_status_string(int status)
{
    switch (status) {
    case MMPC_SUCCESS: return "success";
    case MMPC_QP_MAX_ITER: return "qp_max_iter";
    case MMPC_QP_MIN_STEP: return "qp_min_step";
    case MMPC_QP_NAN: return "qp_nan";
    case MMPC_QP_INCONSISTENT: return "qp_inconsistent";
    case MMPC_BAD_MEASUREMENT: return "bad_measurement";
    case MMPC_BAD_REFERENCE: return "bad_reference";
    case MMPC_BAD_ARGUMENT: return "bad_argument";
    case MMPC_QP_OTHER: return "qp_failed";
    case MMPC_QP_INFEASIBLE: return "qp_infeasible";
    case MMPC_QP_ROWS: return "qp_rows_exhausted";
    case MMPC_IMPLAUSIBLE_MEASUREMENT: return "implausible_measurement";
    case MMPC_IMPLAUSIBLE_REFERENCE: return "implausible_reference";
    case MMPC_BUDGET_EXHAUSTED: return "budget_exhausted";
    case MMPC_IMPLAUSIBLE_PARAMS: return "implausible_params";
    default: return "unknown";
    }
}

int mmpc_horizon(void) { return NH; }
double mmpc_dt(void) { return MMPC_DT; }
void mmpc_get_stage_times(double tau[NH + 1])
{
    int k;
    if (tau == NULL)
        return;
    tau[0] = 0.0;
    for (k = 0; k < NH; k++) /* whole periods: exact multiples of dt, as the Python side samples the reference */
        tau[k + 1] = MMPC_DT * nearbyint(tau[k] / MMPC_DT + mmpc_stage_dt[k] / MMPC_DT);
}
int mmpc_nx(void) { return NX; }
int mmpc_nu(void) { return NU; }
int mmpc_np(void) { return NP; }
size_t mmpc_info_size(void) { return sizeof(mmpc_info); }
size_t mmpc_memory_bytes(const mmpc_solver *s)
{
    return s == NULL ? 0 : sizeof(mmpc_solver) + mmpc_route_memory_bytes(s->route);
}
const char *mmpc_qp_solver_name(void) { return MMPC_QP_SOLVER_NAME; }
