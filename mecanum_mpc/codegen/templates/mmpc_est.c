/* mmpc_est.c - the generated extended Kalman filter (mmpc_est.h): the Python EKF's algorithm, in the same order of
 * operations, on fixed-size memory.
 *
 * Readings are queued as they are fed; mmpc_est_predict(t) checks them in time order, turns them into events
 * (an encoder reading per fusion period, the mean of a gyro window, a pose, the torques), fuses each at its time
 * and propagates to t. The history is a ring buffer of events, each with the filter's state just before it: an
 * event older than the newest goes back to the state before the first later event and replays the later ones
 * (their decisions, the pose gate's, are kept). The process step and its Jacobian are the CasADi-generated
 * mmpc_est_step (mmpc_est_model.c), the model's RK4 step.
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "mmpc_est.h"
#include "mmpc_est_model.h"

#define NZ MMPC_EST_NZ
#define HLEN MMPC_EST_HISTORY_LEN
#define QLEN MMPC_EST_QUEUE_LEN
#define TOL MMPC_EST_TOL
#define ANG 7 /* index of the first wheel angle */

enum { EV_TORQUES, EV_ANCHOR, EV_ENCODERS, EV_GYRO, EV_POSE };

typedef struct {
    double stamp;
    int kind;
    double v[4];
    double var;
    int decision; /* a pose: -1 not yet gated, 0 gated out, 1 taken */
} est_event;

typedef struct {
    double t;
    double z[NZ];
    double P[NZ * NZ];
    double u[4];
} est_state;

typedef struct {
    int kind;
    int n;
    double t;
    double v[4];
} est_reading;

struct mmpc_est {
    est_state s;                   /* the filter at its last event */
    double t_out;                  /* the last update's time */
    est_event ev[HLEN];            /* the history: events ... */
    est_state before[HLEN];        /* ... and the state before each */
    int head, count;
    est_event later[HLEN];         /* the events replayed after a late one */
    double slip_t[HLEN];           /* times of the flagged slips (a ring, in the order flagged) */
    int slip_head, slip_count;
    est_reading queue[QLEN];
    int nqueue;
    est_event pending[QLEN + 1];   /* the events of one update */
    int npending;
    double last[4];                /* the last accepted stamp of each kind */
    double enc_last;
    int nrates;                    /* the gyro window: samples, first and last stamps, sums in order */
    double rate_first, rate_last, rate_tsum, rate_vsum;
    int gated;
    mmpc_est_info info;
    double z_out[NZ], P_out[NZ * NZ];
    /* scratch */
    est_state tmp;
    double zz[NZ], PP[NZ * NZ], M1[NZ * NZ], M2[NZ * NZ], A[NZ * NZ], zn[NZ];
    double znew[NZ], Pnew[NZ * NZ], PHt[NZ * 4], K[NZ * 4], KR[NZ * 4];
    const double *arg[mmpc_est_step_SZ_ARG + 1];
    double *res[mmpc_est_step_SZ_RES + 1];
    casadi_int iw[mmpc_est_step_SZ_IW + 1];
    double w[mmpc_est_step_SZ_W + 1];
};

static const double P0_INIT[NZ * NZ] = MMPC_EST_P0_INIT;
static const double QC[NZ * NZ] = MMPC_EST_QC_INIT;
static const double QC_SLIP[NZ * NZ] = MMPC_EST_QC_SLIP_INIT;
static const double R_POSE[9] = MMPC_EST_R_POSE_INIT;
static const double SLIP_N[4] = MMPC_EST_SLIP_N_INIT;
static const char *const REASONS[MMPC_EST_REASONS] = {"non_finite", "malformed", "future", "non_monotone",
                                                        "too_old", "outlier", "slip", "numerical"};

static int all_finite(const double *v, int n)
{
    int i;
    for (i = 0; i < n; i++)
        if (!isfinite(v[i]))
            return 0;
    return 1;
}

static int total_rejected(const mmpc_est *e)
{
    int i, n = 0;
    for (i = 0; i < MMPC_EST_REASONS; i++)
        n += e->info.rejected[i];
    return n;
}

/* -- the history's ring buffer ------------------------------------------------------------------------------ */
static int slot(const mmpc_est *e, int k) { return (e->head + k) % HLEN; }

/* Append an event with the state before it (the oldest entry goes when full); the stored event. */
static est_event *push(mmpc_est *e, const est_event *ev)
{
    int i;
    if (e->count == HLEN) {
        e->head = (e->head + 1) % HLEN;
        e->count--;
        e->info.overflow++;
    }
    i = slot(e, e->count);
    e->ev[i] = *ev;
    e->before[i] = e->s;
    e->count++;
    return &e->ev[i];
}

static void slip_push(mmpc_est *e, double t)
{
    if (e->slip_count == HLEN) {
        e->slip_head = (e->slip_head + 1) % HLEN;
        e->slip_count--;
    }
    e->slip_t[(e->slip_head + e->slip_count) % HLEN] = t;
    e->slip_count++;
}

/* -- linear algebra (row-major, in the Python filter's order of operations) ---------------------------------- */
/* C (n x m) = A (n x k) B (k x m); bt: B given as its transpose (m x k). */
static void matmul(const double *A, const double *B, double *C, int n, int k, int m, int bt)
{
    int i, j, l;
    for (i = 0; i < n; i++)
        for (j = 0; j < m; j++) {
            double acc = 0.0;
            for (l = 0; l < k; l++)
                acc += A[i * k + l] * (bt ? B[j * k + l] : B[l * m + j]);
            C[i * m + j] = acc;
        }
}

/* LU factorization with partial pivoting of S (m x m, in place); 0 when S is singular. */
static int lu(double *S, int *piv, int m)
{
    int i, j, k;
    for (k = 0; k < m; k++) {
        int p = k;
        for (i = k + 1; i < m; i++)
            if (fabs(S[i * m + k]) > fabs(S[p * m + k]))
                p = i;
        piv[k] = p;
        if (S[p * m + k] == 0.0)
            return 0;
        if (p != k)
            for (j = 0; j < m; j++) {
                double t = S[k * m + j];
                S[k * m + j] = S[p * m + j];
                S[p * m + j] = t;
            }
        for (i = k + 1; i < m; i++) {
            double f = S[i * m + k] / S[k * m + k];
            S[i * m + k] = f;
            for (j = k + 1; j < m; j++)
                S[i * m + j] -= f * S[k * m + j];
        }
    }
    return 1;
}

static void lu_solve(const double *S, const int *piv, int m, double *b)
{
    int i, j;
    for (i = 0; i < m; i++) {
        double t = b[i];
        b[i] = b[piv[i]];
        b[piv[i]] = t;
    }
    for (i = 0; i < m; i++)
        for (j = 0; j < i; j++)
            b[i] -= S[i * m + j] * b[j];
    for (i = m - 1; i >= 0; i--) {
        for (j = i + 1; j < m; j++)
            b[i] -= S[i * m + j] * b[j];
        b[i] /= S[i * m + i];
    }
}

/* -- the model ----------------------------------------------------------------------------------------------- */
/* z, P propagated over h s from t0 with u held (into zo, Po; they may not alias z, P). */
static void propagate(mmpc_est *e, const double *z, const double *P, const double *u, double h, double t0,
                      double *zo, double *Po)
{
    int i, k, n, slipping = 0;
    double hn;
    const double *Qc;
    memcpy(zo, z, sizeof(double) * NZ);
    memcpy(Po, P, sizeof(double) * NZ * NZ);
    if (!(h > 0.0))
        return;
    for (i = 0; i < e->slip_count; i++) {
        double ts = e->slip_t[(e->slip_head + i) % HLEN];
        if (t0 - MMPC_EST_SLIP_HOLD <= ts && ts <= t0 + h)
            slipping = 1;
    }
    Qc = slipping ? QC_SLIP : QC;
    {
        double steps = ceil(h / MMPC_EST_MAX_STEP - 1e-9);
        n = steps < 1.0 ? 1 : (steps > 2e9 ? 2000000000 : (int)steps);
    }
    hn = h / n;
    for (k = 0; k < n; k++) {
        e->arg[0] = zo;
        e->arg[1] = u;
        e->arg[2] = &hn;
        e->res[0] = e->zn;
        e->res[1] = e->M2; /* A, column-major */
        mmpc_est_step(e->arg, e->res, e->iw, e->w, 0);
        for (i = 0; i < NZ * NZ; i++)
            e->A[(i % NZ) * NZ + i / NZ] = e->M2[i];
        matmul(e->A, Po, e->M1, NZ, NZ, NZ, 0);       /* A P */
        matmul(e->M1, e->A, e->M2, NZ, NZ, NZ, 1);    /* (A P) A' */
        for (i = 0; i < NZ * NZ; i++)
            Po[i] = e->M2[i] + Qc[i] * hn;
        memcpy(zo, e->zn, sizeof(double) * NZ);
    }
}

/* z, P with the wheel angles set to the counts' and correlated with nothing (in place). */
static void anchored(double *z, double *P, const double *angles, double var)
{
    int i, j;
    for (i = 0; i < 4; i++)
        z[ANG + i] = angles[i];
    for (i = ANG; i < ANG + 4; i++)
        for (j = 0; j < NZ; j++) {
            P[i * NZ + j] = 0.0;
            P[j * NZ + i] = 0.0;
        }
    for (i = 0; i < 4; i++)
        P[(ANG + i) * NZ + ANG + i] = var;
}

/* The Kalman update of zz, PP for the innovation r (m) of the measurement whose row l sums the state entries
 * sel[l][0] (and sel[l][1] when >= 0), with noise R (m x m): znew, Pnew (Joseph form, symmetrized) and the
 * normalized innovation squared (NaN, and no change, when S is singular). */
static double kalman(mmpc_est *e, const double *r, int m, const int sel[4][2], const double *R)
{
    double S[16], y[4], nis = 0.0;
    int piv[4], i, j, l;
    for (i = 0; i < NZ; i++) /* PHt = P H' */
        for (l = 0; l < m; l++)
            e->PHt[i * m + l] = e->PP[i * NZ + sel[l][0]] + (sel[l][1] >= 0 ? e->PP[i * NZ + sel[l][1]] : 0.0);
    for (l = 0; l < m; l++) /* S = H PHt + R */
        for (j = 0; j < m; j++) {
            double hp = e->PHt[sel[l][0] * m + j] + (sel[l][1] >= 0 ? e->PHt[sel[l][1] * m + j] : 0.0);
            S[l * m + j] = hp + R[l * m + j];
        }
    if (!lu(S, piv, m)) {
        memcpy(e->znew, e->zz, sizeof(e->znew));
        memcpy(e->Pnew, e->PP, sizeof(e->Pnew));
        return NAN;
    }
    for (i = 0; i < NZ; i++) { /* K = (S^-1 PHt')' */
        for (l = 0; l < m; l++)
            y[l] = e->PHt[i * m + l];
        lu_solve(S, piv, m, y);
        for (l = 0; l < m; l++)
            e->K[i * m + l] = y[l];
    }
    for (i = 0; i < NZ; i++) /* M1 = I - K H */
        for (j = 0; j < NZ; j++) {
            double kh = 0.0;
            for (l = 0; l < m; l++)
                if (sel[l][0] == j || sel[l][1] == j)
                    kh = e->K[i * m + l];
            e->M1[i * NZ + j] = (i == j ? 1.0 : 0.0) - kh;
        }
    matmul(e->M1, e->PP, e->M2, NZ, NZ, NZ, 0);      /* (I - KH) P */
    matmul(e->M2, e->M1, e->Pnew, NZ, NZ, NZ, 1);    /* ((I - KH) P) (I - KH)' */
    matmul(e->K, R, e->KR, NZ, m, m, 0);             /* K R */
    matmul(e->KR, e->K, e->M2, NZ, m, NZ, 1);        /* (K R) K' */
    for (i = 0; i < NZ * NZ; i++)
        e->Pnew[i] += e->M2[i];
    for (i = 0; i < NZ; i++)
        for (j = 0; j < NZ; j++)
            e->M1[i * NZ + j] = (e->Pnew[i * NZ + j] + e->Pnew[j * NZ + i]) / 2;
    memcpy(e->Pnew, e->M1, sizeof(e->Pnew));
    for (i = 0; i < NZ; i++) {
        double kr = 0.0;
        for (l = 0; l < m; l++)
            kr += e->K[i * m + l] * r[l];
        e->znew[i] = e->zz[i] + kr;
    }
    for (l = 0; l < m; l++)
        y[l] = r[l];
    lu_solve(S, piv, m, y);
    for (l = 0; l < m; l++)
        nis += r[l] * y[l];
    return nis;
}

static int gate(mmpc_est *e, double nis)
{
    if (nis <= MMPC_EST_GATE || e->gated >= MMPC_EST_MAX_GATED) {
        e->gated = 0;
        return 1;
    }
    e->gated++;
    e->info.rejected[MMPC_EST_OUTLIER]++;
    return 0;
}

static void take(mmpc_est *e, const double *z, const double *P)
{
    memcpy(e->s.z, z, sizeof(e->s.z));
    memcpy(e->s.P, P, sizeof(e->s.P));
}

/* Propagate to the event's time and apply it (first: its first time, when its decisions are made and counted). */
static void apply(mmpc_est *e, est_event *ev, int first)
{
    static const int SEL_ENC[4][2] = {{ANG, -1}, {ANG + 1, -1}, {ANG + 2, -1}, {ANG + 3, -1}};
    static const int SEL_GYRO[4][2] = {{5, 6}, {-1, -1}, {-1, -1}, {-1, -1}};
    static const int SEL_POSE[4][2] = {{0, -1}, {1, -1}, {2, -1}, {-1, -1}};
    double r[4], R[16], nis;
    int i, m, kind = ev->kind;
    const int(*sel)[2];
    propagate(e, e->s.z, e->s.P, e->s.u, ev->stamp - e->s.t, e->s.t, e->zz, e->PP);
    e->s.t = ev->stamp;
    if (kind == EV_TORQUES) {
        take(e, e->zz, e->PP);
        memcpy(e->s.u, ev->v, sizeof(e->s.u));
        return;
    }
    if (kind == EV_ANCHOR) {
        anchored(e->zz, e->PP, ev->v, ev->var);
        take(e, e->zz, e->PP);
        return;
    }
    memset(R, 0, sizeof(R));
    if (kind == EV_ENCODERS) {
        double nr = 0.0, npn = 0.0, residual;
        int slipping, j;
        m = 4;
        sel = SEL_ENC;
        for (i = 0; i < 4; i++) {
            r[i] = ev->v[i] - e->zz[ANG + i];
            R[i * 4 + i] = ev->var;
        }
        for (i = 0; i < 4; i++)
            nr += SLIP_N[i] * r[i];
        for (j = 0; j < 4; j++) {
            double np = 0.0;
            for (i = 0; i < 4; i++)
                np += SLIP_N[i] * e->PP[(ANG + i) * NZ + ANG + j];
            npn += np * SLIP_N[j];
        }
        residual = nr / sqrt(npn + ev->var);
        slipping = fabs(residual) > MMPC_EST_SLIP_GATE;
        if (first) {
            e->info.slip_checks++;
            e->info.slip_residual = residual;
            if (slipping) {
                e->info.rejected[MMPC_EST_SLIP]++;
                slip_push(e, ev->stamp);
            }
        }
        if (slipping) {
            anchored(e->zz, e->PP, ev->v, ev->var);
            take(e, e->zz, e->PP);
            return;
        }
    } else if (kind == EV_GYRO) {
        m = 1;
        sel = SEL_GYRO;
        r[0] = ev->v[0] - (e->zz[5] + e->zz[6]);
        R[0] = ev->var;
    } else {
        m = 3;
        sel = SEL_POSE;
        for (i = 0; i < 3; i++)
            r[i] = ev->v[i] - e->zz[i];
        r[2] = atan2(sin(r[2]), cos(r[2]));
        for (i = 0; i < 9; i++)
            R[i] = R_POSE[i];
    }
    nis = kalman(e, r, m, sel, R);
    if (kind == EV_POSE) {
        if (ev->decision < 0)
            ev->decision = gate(e, nis);
        if (!ev->decision) {
            take(e, e->zz, e->PP);
            return;
        }
    }
    if (!(all_finite(e->znew, NZ) && all_finite(e->Pnew, NZ * NZ))) {
        if (first)
            e->info.rejected[MMPC_EST_NUMERICAL]++;
        take(e, e->zz, e->PP);
        return;
    }
    if (first)
        e->info.fused[kind == EV_ENCODERS ? 0 : (kind == EV_GYRO ? 1 : 2)]++;
    take(e, e->znew, e->Pnew);
}

/* Fuse one event at its time: at the end of the history, or by going back and running forward again. */
static void insert(mmpc_est *e, const est_event *ev)
{
    int i, k, nlater;
    if (ev->stamp >= e->s.t - TOL) {
        apply(e, push(e, ev), 1);
        return;
    }
    for (i = 0; i < e->count && !(e->ev[slot(e, i)].stamp > ev->stamp); i++)
        ;
    if (i == 0 && (e->count == 0 || e->before[slot(e, 0)].t > ev->stamp + TOL)) {
        e->info.rejected[MMPC_EST_TOO_OLD]++;
        return;
    }
    nlater = e->count - i;
    for (k = 0; k < nlater; k++)
        e->later[k] = e->ev[slot(e, i + k)];
    e->s = e->before[slot(e, i)];
    e->count = i;
    apply(e, push(e, ev), 1);
    for (k = 0; k < nlater; k++)
        apply(e, push(e, &e->later[k]), 0);
}

/* -- readings to events -------------------------------------------------------------------------------------- */
static void add_event(mmpc_est *e, double stamp, int kind, const double *v, int n, double var)
{
    est_event *ev = &e->pending[e->npending++];
    int i;
    ev->stamp = stamp;
    ev->kind = kind;
    for (i = 0; i < 4; i++)
        ev->v[i] = i < n ? v[i] : 0.0;
    ev->var = var;
    ev->decision = -1;
}

static void gyro_event(mmpc_est *e)
{
    double mean = e->rate_vsum / e->nrates;
    add_event(e, e->rate_tsum / e->nrates, EV_GYRO, &mean, 1, MMPC_EST_GYRO_VAR / e->nrates);
    e->nrates = 0;
    e->rate_tsum = e->rate_vsum = 0.0;
}

/* The reading's values checked (1), or rejected and counted (0). */
static int checked(mmpc_est *e, const est_reading *r, int n)
{
    if (r->n != n) {
        e->info.rejected[MMPC_EST_MALFORMED]++;
        return 0;
    }
    if (!all_finite(r->v, n)) {
        e->info.rejected[MMPC_EST_NON_FINITE]++;
        return 0;
    }
    return 1;
}

static void reading_event(mmpc_est *e, const est_reading *r)
{
    double stamp = r->t;
    switch (r->kind) {
    case MMPC_EST_TORQUES:
        if (checked(e, r, 4))
            add_event(e, stamp, EV_TORQUES, r->v, 4, 0.0);
        return;
    case MMPC_EST_GYRO:
        if (!MMPC_EST_HAS_GYRO || !checked(e, r, 1))
            return;
        if (e->nrates > 0 && (stamp - e->rate_first >= MMPC_EST_FUSION_PERIOD - TOL ||
                              stamp - e->rate_last > MMPC_EST_GYRO_GAP))
            gyro_event(e);
        if (e->nrates == 0)
            e->rate_first = stamp;
        e->rate_last = stamp;
        e->rate_tsum += stamp;
        e->rate_vsum += r->v[0];
        e->nrates++;
        return;
    case MMPC_EST_POSE:
        if (MMPC_EST_HAS_POSE && checked(e, r, 3))
            add_event(e, stamp, EV_POSE, r->v, 3, 0.0);
        return;
    case MMPC_EST_ENCODERS:
        if (MMPC_EST_HAS_ENCODERS && checked(e, r, 4)) {
            double angles[4], q = MMPC_EST_QUANTUM;
            int i, first;
            if (stamp - e->enc_last < MMPC_EST_FUSION_PERIOD - TOL)
                return;
            first = !isfinite(e->enc_last);
            e->enc_last = stamp;
            for (i = 0; i < 4; i++)
                angles[i] = (r->v[i] + 0.5) * q;
            add_event(e, stamp, first ? EV_ANCHOR : EV_ENCODERS, angles, 4, q * q / 12.0);
        }
        return;
    default:
        e->info.rejected[MMPC_EST_MALFORMED]++;
    }
}

static double sort_key(const est_reading *r) { return isfinite(r->t) ? r->t : 0.0; }

/* Check the queued readings in time order (a stable sort) and turn them into events. */
static void intake(mmpc_est *e, double t)
{
    int i, j;
    double oldest = e->count > 0 ? e->before[slot(e, 0)].t : e->s.t;
    double floor_t = fmax(oldest, t - MMPC_EST_HISTORY);
    for (i = 1; i < e->nqueue; i++) {
        est_reading r = e->queue[i];
        for (j = i - 1; j >= 0 && sort_key(&e->queue[j]) > sort_key(&r); j--)
            e->queue[j + 1] = e->queue[j];
        e->queue[j + 1] = r;
    }
    e->npending = 0;
    for (i = 0; i < e->nqueue; i++) {
        const est_reading *r = &e->queue[i];
        int known = r->kind >= 0 && r->kind < MMPC_EST_UNKNOWN, before;
        double last = known ? e->last[r->kind] : -INFINITY;
        if (!isfinite(r->t)) {
            e->info.rejected[MMPC_EST_NON_FINITE]++;
            continue;
        }
        if (r->t > t + TOL) {
            e->info.rejected[MMPC_EST_FUTURE]++;
            continue;
        }
        if (r->t <= last + (r->kind != MMPC_EST_TORQUES ? TOL : -TOL)) {
            e->info.rejected[MMPC_EST_NON_MONOTONE]++;
            continue;
        }
        if (r->t < floor_t - TOL) {
            e->info.rejected[MMPC_EST_TOO_OLD]++;
            continue;
        }
        before = total_rejected(e);
        reading_event(e, r);
        if (known && total_rejected(e) == before)
            e->last[r->kind] = r->t;
    }
    e->nqueue = 0;
    if (e->nrates > 0 && t - e->rate_first >= MMPC_EST_FUSION_PERIOD - TOL)
        gyro_event(e);
    for (i = 1; i < e->npending; i++) {
        est_event ev = e->pending[i];
        for (j = i - 1; j >= 0 && e->pending[j].stamp > ev.stamp; j--)
            e->pending[j + 1] = e->pending[j];
        e->pending[j + 1] = ev;
    }
}

/* -- the API ------------------------------------------------------------------------------------------------- */
mmpc_est *mmpc_est_create(void)
{
    static const double zero[6] = {0.0, 0.0, 0.0, 0.0, 0.0, 0.0};
    mmpc_est *e = (mmpc_est *)calloc(1, sizeof(mmpc_est));
    if (e != NULL)
        mmpc_est_reset(e, zero, 0.0, NULL);
    return e;
}

void mmpc_est_free(mmpc_est *e) { free(e); }

int mmpc_est_reset(mmpc_est *e, const double x0[6], double t0, const double *P0)
{
    int i;
    if (e == NULL || x0 == NULL || !all_finite(x0, 6) || !isfinite(t0) || (P0 != NULL && !all_finite(P0, NZ * NZ)))
        return MMPC_EST_BAD_ARGUMENT;
    memset(&e->s, 0, sizeof(e->s));
    memcpy(e->s.z, x0, sizeof(double) * 6);
    memcpy(e->s.P, P0 != NULL ? P0 : P0_INIT, sizeof(e->s.P));
    e->s.t = t0;
    e->t_out = t0;
    e->head = e->count = 0;
    e->slip_head = e->slip_count = 0;
    e->nqueue = e->npending = 0;
    for (i = 0; i < 4; i++)
        e->last[i] = -INFINITY;
    e->enc_last = -INFINITY;
    e->nrates = 0;
    e->rate_first = e->rate_last = e->rate_tsum = e->rate_vsum = 0.0;
    e->gated = 0;
    memset(&e->info, 0, sizeof(e->info));
    e->info.t = t0;
    memcpy(e->z_out, e->s.z, sizeof(e->z_out));
    memcpy(e->P_out, e->s.P, sizeof(e->P_out));
    return MMPC_EST_OK;
}

int mmpc_est_feed(mmpc_est *e, int kind, double t, const double *values, int n)
{
    est_reading *r;
    int i;
    if (e == NULL)
        return -1;
    if (e->nqueue == QLEN) {
        e->info.dropped++;
        return -1;
    }
    r = &e->queue[e->nqueue++];
    r->kind = kind >= 0 && kind < MMPC_EST_UNKNOWN ? kind : MMPC_EST_UNKNOWN;
    r->t = t;
    r->n = (values == NULL && n > 0) || n > 4 ? -1 : n;
    for (i = 0; i < 4; i++)
        r->v[i] = r->n > i ? values[i] : 0.0;
    return 0;
}

int mmpc_est_torques(mmpc_est *e, double t, const double torques[4])
{
    return mmpc_est_feed(e, MMPC_EST_TORQUES, t, torques, 4);
}

int mmpc_est_encoders(mmpc_est *e, double t, const double counts[4])
{
    return mmpc_est_feed(e, MMPC_EST_ENCODERS, t, counts, 4);
}

int mmpc_est_gyro(mmpc_est *e, double t, double rate) { return mmpc_est_feed(e, MMPC_EST_GYRO, t, &rate, 1); }

int mmpc_est_pose(mmpc_est *e, double t_taken, const double pose[3])
{
    return mmpc_est_feed(e, MMPC_EST_POSE, t_taken, pose, 3);
}

int mmpc_est_predict(mmpc_est *e, double t, double *z_out, double *P_out)
{
    int i, result = MMPC_EST_OK;
    if (e == NULL)
        return MMPC_EST_BAD_ARGUMENT;
    if (!isfinite(t) || t < e->t_out - TOL) {
        e->info.rejected[isfinite(t) ? MMPC_EST_NON_MONOTONE : MMPC_EST_NON_FINITE]++;
        e->nqueue = 0;
        result = MMPC_EST_TIME_REJECTED;
    } else {
        intake(e, t);
        for (i = 0; i < e->npending; i++)
            if (MMPC_EST_LATENCY_AWARE || e->pending[i].kind != EV_POSE)
                insert(e, &e->pending[i]);
        if (!MMPC_EST_LATENCY_AWARE)
            for (i = 0; i < e->npending; i++)
                if (e->pending[i].kind == EV_POSE) {
                    e->pending[i].stamp = t;
                    insert(e, &e->pending[i]);
                }
        while (e->count > 1 && e->ev[e->head].stamp < t - MMPC_EST_HISTORY) { /* prune */
            e->head = (e->head + 1) % HLEN;
            e->count--;
        }
        while (e->slip_count > 0 && e->slip_t[e->slip_head] < t - MMPC_EST_HISTORY - MMPC_EST_SLIP_HOLD) {
            e->slip_head = (e->slip_head + 1) % HLEN;
            e->slip_count--;
        }
        propagate(e, e->s.z, e->s.P, e->s.u, t - e->s.t, e->s.t, e->tmp.z, e->tmp.P);
        if (all_finite(e->tmp.z, NZ) && all_finite(e->tmp.P, NZ * NZ)) {
            memcpy(e->z_out, e->tmp.z, sizeof(e->z_out));
            memcpy(e->P_out, e->tmp.P, sizeof(e->P_out));
        } else {
            e->info.rejected[MMPC_EST_NUMERICAL]++;
            memcpy(e->z_out, e->s.z, sizeof(e->z_out));
            memcpy(e->P_out, e->s.P, sizeof(e->P_out));
            result = MMPC_EST_HELD;
        }
        e->t_out = t;
        e->info.t = t;
    }
    e->info.gated_in_row = e->gated;
    e->info.history = e->count;
    if (z_out != NULL)
        memcpy(z_out, e->z_out, sizeof(e->z_out));
    if (P_out != NULL)
        memcpy(P_out, e->P_out, sizeof(e->P_out));
    return result;
}

void mmpc_est_get_info(const mmpc_est *e, mmpc_est_info *info)
{
    if (e != NULL && info != NULL)
        *info = e->info;
}

const char *mmpc_est_reason_string(int reason)
{
    return reason >= 0 && reason < MMPC_EST_REASONS ? REASONS[reason] : "unknown";
}

int mmpc_est_nz(void) { return NZ; }

size_t mmpc_est_info_size(void) { return sizeof(mmpc_est_info); }

size_t mmpc_est_memory_bytes(const mmpc_est *e) { return e != NULL ? sizeof(mmpc_est) : 0; }
