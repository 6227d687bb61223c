/* mmpc_held.c - the step's QP with rows held at their limits: the Riccati recursion on the free input directions
 * (mmpc_held.h). Plain loops on the small stage matrices; nothing is allocated.
 *
 * Stage k carries its held torques (u_i = +-tmax), the held wheel rows of node k + 1 (J_i v_{k+1} = +-wmax, a row in
 * (z_k, u_k) through the dynamics) and the rows moved to it from stage k + 1. A row whose input direction the
 * stage's other rows already span (four torques held and a wheel at its limit) is no condition on u_k: less the
 * combination of the others that cancels its u_k part, it is a condition on z_k alone, and it moves to stage k - 1
 * through z_k = A z + B u + b. A row still dependent at stage 0 (on z_0, fixed) cannot be held.
 */
#include <string.h>

#include "mmpc_held.h"

#define DEPENDENT 1e-12 /* a row keeping less of its squared norm than this share after the others is dependent */

typedef struct {
    double d[NU], c[NZ], e; /* d' u + c' z = e */
    int id;                 /* torque i, NU + wheel i, or -1: moved from the next stage */
    int origin, sign;       /* a wheel row's (or the one it was moved from): its index in hw, its side */
} row;

/* The state row c' z_{k+1} = e as a row of stage k (z_{k+1} = A z_k + B u_k + b). */
static void move_back(const mmpc_solver *s, int k, const double *c, double e, row *r)
{
    /* r->origin and r->sign are the caller's */
    const double *A = s->Az + k * NZ * NZ, *B = s->Bz + k * NZ * NU, *b = s->bz + k * NZ;
    int i, j;
    r->e = e;
    for (i = 0; i < NZ; i++)
        r->e -= c[i] * b[i];
    for (j = 0; j < NU; j++) {
        double v = 0.0;
        for (i = 0; i < NZ; i++)
            v += c[i] * B[i + NZ * j];
        r->d[j] = v;
    }
    for (j = 0; j < NZ; j++) {
        double v = 0.0;
        for (i = 0; i < NZ; i++)
            v += c[i] * A[i + NZ * j];
        r->c[j] = v;
    }
    r->id = -1;
}

/* Stage k's own held rows; returns their count. */
static int own_rows(const mmpc_solver *s, int k, const signed char *hu, const signed char *hw, row *rows)
{
    double c[NZ];
    int n = 0, i, l;
    for (i = 0; i < NU; i++)
        if (hu[k * NU + i]) {
            memset(&rows[n], 0, sizeof(row));
            rows[n].origin = -1;
            rows[n].d[i] = 1.0;
            rows[n].e = hu[k * NU + i] * s->p[6];
            rows[n++].id = i;
        }
    for (i = 0; i < NW; i++)
        if (hw[(k + 1) * NW + i]) {
            memset(c, 0, sizeof(c));
            for (l = 0; l < 3; l++)
                c[3 + l] = s->J[i + NW * l];
            move_back(s, k, c, hw[(k + 1) * NW + i] * s->p[7], &rows[n]);
            rows[n].origin = (k + 1) * NW + i;
            rows[n].sign = hw[(k + 1) * NW + i];
            rows[n++].id = NU + i;
        }
    return n;
}

/* v less its projection on the first n columns of Q (NU x NU, orthonormal), Gram-Schmidt twice; beta (if not
 * NULL) accumulates the coefficients. */
static void orthogonalize(const double *Q, int n, double *v, double *beta)
{
    int pass, i, m;
    for (pass = 0; pass < 2; pass++)
        for (i = 0; i < n; i++) {
            double dot = 0.0;
            for (m = 0; m < NU; m++)
                dot += Q[m + NU * i] * v[m];
            for (m = 0; m < NU; m++)
                v[m] -= dot * Q[m + NU * i];
            if (beta != NULL)
                beta[i] += dot;
        }
}

/* Gram-Schmidt (twice) of the rows' input directions: the independent ones give Q1 (NU x nind) and R (D' = Q1 R);
 * each dependent one its combination alpha of the independent ones and, less that combination, the state row it
 * becomes (c, e into moved, for the stage before). Q2 completes Q1 to a basis. Returns nind; -1 when a dependent
 * row finds no room; at stage 0, where it is a condition on z_0, -3 when z_0 violates it (the torques held where
 * its wheel row is leave the limit no room; *release: that wheel row). One that z_0 meets is dropped: with the
 * others held its wheel row holds nothing back. */
static int split_rows(mmpc_held *h, int k, const row *rows, int n, double *Q2, row *moved, int *nmoved,
                      const mmpc_solver *s, int *release)
{
    double *Q1 = h->Q1 + k * NU * NU, *R = h->R + k * NU * NU, Q[NU * NU], v[NU], beta[NU], c[NZ];
    int ind[NU], nind = 0, j, i, m;
    memset(R, 0, NU * NU * sizeof(double));
    for (j = 0; j < n; j++) {
        double nrm = 0.0, scale = 0.0;
        memcpy(v, rows[j].d, sizeof(v));
        memset(beta, 0, sizeof(beta));
        for (i = 0; i < NU; i++)
            scale += v[i] * v[i];
        orthogonalize(Q, nind, v, beta);
        for (i = 0; i < NU; i++)
            nrm += v[i] * v[i];
        if (nind < NU && nrm > DEPENDENT * scale && nrm > 0.0) {
            nrm = sqrt(nrm);
            for (i = 0; i < nind; i++)
                R[i + NU * nind] = beta[i];
            R[nind + NU * nind] = nrm;
            for (m = 0; m < NU; m++)
                Q[m + NU * nind] = v[m] / nrm;
            h->pos[k * HELD_ROWS + j] = nind;
            ind[nind++] = j;
            continue;
        }
        /* dependent: d = Q1 beta = D_ind' alpha, R alpha = beta; the state row c - C_ind' alpha, e - e_ind' alpha */
        {
            double *alpha = h->alpha + (k * HELD_ROWS + j) * NU, e = rows[j].e;
            if (*nmoved == HELD_ROWS)
                return -1;
            memset(alpha, 0, NU * sizeof(double));
            for (i = nind - 1; i >= 0; i--) {
                double a = beta[i];
                for (m = i + 1; m < nind; m++)
                    a -= R[i + NU * m] * alpha[m];
                alpha[i] = a / R[i + NU * i];
            }
            memcpy(c, rows[j].c, sizeof(c));
            for (i = 0; i < nind; i++) {
                for (m = 0; m < NZ; m++)
                    c[m] -= alpha[i] * rows[ind[i]].c[m];
                e -= alpha[i] * rows[ind[i]].e;
            }
            if (k == 0) {
                double res = -e;
                for (m = 0; m < NZ; m++)
                    res += c[m] * s->z0[m];
                if (rows[j].sign * res > 1e-9 * (1.0 + s->p[7])) {
                    *release = rows[j].origin;
                    return -3;
                }
                /* z_0 meets it: with the others held its wheel row holds nothing back; dropped (nu 0) */
                h->pos[j] = -2;
                h->dropped[h->ndropped++] = rows[j].origin;
                continue;
            }
            moved[*nmoved].origin = rows[j].origin;
            moved[*nmoved].sign = rows[j].sign;
            move_back(s, k - 1, c, e, &moved[*nmoved]);
            h->pos[k * HELD_ROWS + j] = -1;
            h->to[k * HELD_ROWS + j] = (*nmoved)++;
        }
    }
    /* Q2: the unit vectors furthest from the span so far */
    for (j = nind; j < NU; j++) {
        double best = -1.0, nrm = 0.0;
        int pick = 0;
        for (m = 0; m < NU; m++) {
            double t = 1.0;
            for (i = 0; i < j; i++)
                t -= Q[m + NU * i] * Q[m + NU * i];
            if (t > best) {
                best = t;
                pick = m;
            }
        }
        memset(v, 0, sizeof(v));
        v[pick] = 1.0;
        orthogonalize(Q, j, v, NULL);
        for (m = 0; m < NU; m++)
            nrm += v[m] * v[m];
        nrm = sqrt(nrm);
        for (m = 0; m < NU; m++)
            Q[m + NU * j] = v[m] / nrm;
    }
    memcpy(Q1, Q, (size_t)nind * NU * sizeof(double));
    memcpy(Q2, Q + nind * NU, (size_t)(NU - nind) * NU * sizeof(double));
    h->nind[k] = nind;
    return nind;
}

/* Stage k's policy u = K z + kff: the independent rows' particular input Q1 R'^-1 (e - C z), then the free
 * directions Q2 w minimizing the Q-function. Returns 0 if the reduced Huu is not positive. */
static int stage_policy(mmpc_held *h, int k, const row *rows, int n, const double *Q2)
{
    const double *Huu = h->Huu + k * NU * NU, *Hux = h->Hux + k * NU * NZ, *gu = h->gu + k * NU;
    const double *Q1 = h->Q1 + k * NU * NU, *R = h->R + k * NU * NU;
    double *K = h->K + k * NU * NZ, *kf = h->kff + k * NU;
    double a[NU], M[NU * NZ], Hz[NU * NZ], ge[NU], HQ[NU * NU], Hw[NU * NU], Li[NU * NU], Lt[NU * NU];
    double Hinv[NU * NU], t[NU * NZ], tv[NU];
    const int r = h->nind[k], nf = NU - r;
    int i, j, l, jj;
    /* a = R'^-1 e_ind, M = R'^-1 C_ind (forward substitution; R' is lower) */
    for (i = 0, jj = 0; jj < n; jj++) {
        const row *rw = &rows[jj];
        if (h->pos[k * HELD_ROWS + jj] != i)
            continue;
        a[i] = rw->e;
        for (l = 0; l < i; l++)
            a[i] -= R[l + NU * i] * a[l];
        a[i] /= R[i + NU * i];
        for (j = 0; j < NZ; j++) {
            double w = rw->c[j];
            for (l = 0; l < i; l++)
                w -= R[l + NU * i] * M[l + NU * j];
            M[i + NU * j] = w / R[i + NU * i];
        }
        i++;
    }
    memset(kf, 0, NU * sizeof(double));
    memset(K, 0, NU * NZ * sizeof(double));
    for (i = 0; i < r; i++)
        for (l = 0; l < NU; l++) {
            kf[l] += Q1[l + NU * i] * a[i];
            for (j = 0; j < NZ; j++)
                K[l + NU * j] -= Q1[l + NU * i] * M[i + NU * j];
        }
    if (nf == 0)
        return 1;
    if (r == 0) /* no row: the plain Riccati policy */
        return mmpc_lq_policy(Huu, Hux, gu, Li, K, kf);
    /* Hw = Q2' Huu Q2 (the identity outside its nf x nf block, for the NU x NU Cholesky); w = -Hw^-1 Q2' (Hz z + ge)
     * with Hz = Hux + Huu K_p, ge = gu + Huu kff_p */
    memcpy(Hz, Hux, sizeof(Hz));
    mmpc_gemm_acc(NU, NZ, NU, Huu, K, Hz);
    memcpy(ge, gu, sizeof(ge));
    mmpc_gemm_acc(NU, 1, NU, Huu, kf, ge);
    memset(HQ, 0, sizeof(HQ));
    mmpc_gemm_acc(NU, nf, NU, Huu, Q2, HQ);
    memset(Hw, 0, sizeof(Hw));
    for (i = 0; i < NU; i++)
        Hw[i + NU * i] = 1.0;
    for (j = 0; j < nf; j++)
        for (i = 0; i <= j; i++) {
            double v = 0.0, w = 0.0;
            for (l = 0; l < NU; l++) {
                v += Q2[l + NU * i] * HQ[l + NU * j];
                w += Q2[l + NU * j] * HQ[l + NU * i];
            }
            Hw[i + NU * j] = Hw[j + NU * i] = 0.5 * (v + w);
        }
    if (!mmpc_chol_inv_nu(Hw, Li))
        return 0;
    mmpc_transpose(NU, NU, Li, Lt);
    memset(Hinv, 0, sizeof(Hinv));
    mmpc_gemm_acc(NU, NU, NU, Lt, Li, Hinv);
    for (i = 0; i < nf; i++) {
        double v = 0.0;
        for (l = 0; l < NU; l++)
            v += Q2[l + NU * i] * ge[l];
        tv[i] = v;
        for (j = 0; j < NZ; j++) {
            double w = 0.0;
            for (l = 0; l < NU; l++)
                w += Q2[l + NU * i] * Hz[l + NU * j];
            t[i + NU * j] = w;
        }
    }
    for (i = 0; i < nf; i++) {
        double kw = 0.0;
        for (l = 0; l < nf; l++)
            kw -= Hinv[i + NU * l] * tv[l];
        for (j = 0; j < NZ; j++) {
            double w = 0.0;
            for (l = 0; l < nf; l++)
                w -= Hinv[i + NU * l] * t[l + NU * j];
            for (l = 0; l < NU; l++)
                K[l + NU * j] += Q2[l + NU * i] * w;
        }
        for (l = 0; l < NU; l++)
            kf[l] += Q2[l + NU * i] * kw;
    }
    return 1;
}

int mmpc_held_solve(mmpc_held *h, mmpc_riccati *ric, const mmpc_solver *s, const signed char *hu, signed char *hw,
                    double *mu_u, double *mu_w, int *release)
{
    double P[NZ * NZ], p[NZ], At[NZ * NZ], PA[NZ * NZ], Pb[NZ], Q2[NU * NU];
    double Huxt[NZ * NU], Kt[NZ * NU], HK[NU * NZ], Hk[NU];
    row rows[HELD_ROWS], moved[HELD_ROWS], next[HELD_ROWS];
    int k, i, j, l, split, nmoved = 0, nnext = 0;
    h->ndropped = 0;
    memcpy(P, s->QzN, sizeof(P));
    memcpy(p, s->qz + NH * NZ, sizeof(p));
    for (k = NH - 1; k >= 0; k--) {
        const double *A = s->Az + k * NZ * NZ;
        double *Huu = h->Huu + k * NU * NU, *Hux = h->Hux + k * NU * NZ, *gu = h->gu + k * NU;
        const double *K = h->K + k * NU * NZ, *kf = h->kff + k * NU;
        int n = own_rows(s, k, hu, hw, rows);
        if (n + nnext > HELD_ROWS) { /* the rows moved through stage k + 1 pile up: its torques span its inputs */
            *release = k + 1;
            return 4;
        }
        memcpy(rows + n, next, (size_t)nnext * sizeof(row));
        h->nrows[k] = n + nnext;
        h->nown[k] = n;
        for (i = 0; i < n + nnext; i++)
            h->id[k * HELD_ROWS + i] = rows[i].id;
        nmoved = 0;
        split = n + nnext == 0 ? (h->nind[k] = 0) : split_rows(h, k, rows, n + nnext, Q2, moved, &nmoved, s, release);
        if (split < 0)
            return split == -3 ? 3 : 0;
        memcpy(next, moved, (size_t)nmoved * sizeof(row));
        nnext = nmoved;
        mmpc_transpose(NZ, NZ, A, At);
        mmpc_stage_q(s, k, P, p, PA, Pb, Huu, Hux, gu);
        if (!stage_policy(h, k, rows, h->nrows[k], Q2))
            return 0;
        if (k > 0) {
            /* P <- Qz + A'PA + Hux'K + K'(Hux + Huu K), p <- qz + A'Pb + Hux'kff + K'(Huu kff + gu); with no row
             * the policy is the stationary one, Hux + Huu K = 0 and Huu kff + gu = 0, and the last terms vanish */
            mmpc_transpose(NU, NZ, Hux, Huxt);
            memcpy(P, s->Qzk + k * NZ * NZ, sizeof(P));
            mmpc_gemm_acc(NZ, NZ, NZ, At, PA, P);
            mmpc_gemm_acc(NZ, NZ, NU, Huxt, K, P);
            memcpy(p, s->qz + k * NZ, sizeof(p));
            mmpc_gemm_acc(NZ, 1, NZ, At, Pb, p);
            mmpc_gemm_acc(NZ, 1, NU, Huxt, kf, p);
            if (h->nrows[k] > 0) {
                mmpc_transpose(NU, NZ, K, Kt);
                memcpy(HK, Hux, sizeof(HK));
                mmpc_gemm_acc(NU, NZ, NU, Huu, K, HK);
                mmpc_gemm_acc(NZ, NZ, NU, Kt, HK, P);
                memcpy(Hk, gu, sizeof(Hk));
                mmpc_gemm_acc(NU, 1, NU, Huu, kf, Hk);
                mmpc_gemm_acc(NZ, 1, NU, Kt, Hk, p);
            }
            for (j = 0; j < NZ; j++)
                for (i = j + 1; i < NZ; i++)
                    P[i + NZ * j] = P[j + NZ * i] = 0.5 * (P[i + NZ * j] + P[j + NZ * i]);
        }
    }
    /* forward; the multipliers: Huu u + Hux z + gu + D_ind' nu_ind + sum over the dependent rows d nu = 0, where a
     * dependent row's nu is that of the row it became at the stage before (d = D_ind' alpha) */
    memset(mu_u, 0, NH * NU * sizeof(double));
    memset(mu_w, 0, (NH + 1) * NW * sizeof(double));
    memcpy(ric->zsol, s->z0, sizeof(s->z0));
    for (k = 0; k < NH; k++) {
        const double *A = s->Az + k * NZ * NZ, *B = s->Bz + k * NZ * NU, *b = s->bz + k * NZ;
        const double *z = ric->zsol + k * NZ, *Q1 = h->Q1 + k * NU * NU, *R = h->R + k * NU * NU;
        double *u = ric->usol + k * NU, *zn = ric->zsol + (k + 1) * NZ, g[NU], qg[NU], nu[NU];
        const int n = h->nrows[k], r = h->nind[k];
        memcpy(u, h->kff + k * NU, NU * sizeof(double));
        mmpc_gemm_acc(NU, 1, NZ, h->K + k * NU * NZ, z, u);
        memcpy(zn, b, NZ * sizeof(double));
        mmpc_gemm_acc(NZ, 1, NZ, A, z, zn);
        mmpc_gemm_acc(NZ, 1, NU, B, u, zn);
        if (n == 0)
            continue;
        memcpy(g, h->gu + k * NU, sizeof(g));
        mmpc_gemm_acc(NU, 1, NU, h->Huu + k * NU * NU, u, g);
        mmpc_gemm_acc(NU, 1, NZ, h->Hux + k * NU * NZ, z, g);
        for (i = 0; i < r; i++) { /* R nu_ind = -Q1' g - R alpha-sum: first qg = -Q1' g */
            double v = 0.0;
            for (l = 0; l < NU; l++)
                v -= Q1[l + NU * i] * g[l];
            qg[i] = v;
        }
        for (i = r - 1; i >= 0; i--) {
            double v = qg[i];
            for (l = i + 1; l < r; l++)
                v -= R[i + NU * l] * nu[l];
            nu[i] = v / R[i + NU * i];
        }
        for (j = 0; j < n; j++) { /* the dependent rows: their nu from the stage before, and the correction */
            const int at = k * HELD_ROWS + j;
            if (h->pos[at] >= 0)
                continue;
            if (h->pos[at] == -2) {
                h->nu[at] = 0.0;
                continue;
            }
            h->nu[at] = h->nu[(k - 1) * HELD_ROWS + h->nown[k - 1] + h->to[at]];
            for (i = 0; i < r; i++)
                nu[i] -= h->alpha[at * NU + i] * h->nu[at];
        }
        for (j = 0; j < n; j++) {
            const int at = k * HELD_ROWS + j, id = h->id[at];
            if (h->pos[at] >= 0)
                h->nu[at] = nu[h->pos[at]];
            if (id >= 0 && id < NU)
                mu_u[k * NU + id] = hu[k * NU + id] * h->nu[at];
            else if (id >= NU)
                mu_w[(k + 1) * NW + (id - NU)] = hw[(k + 1) * NW + (id - NU)] * h->nu[at];
        }
    }
    for (i = 0; i < h->ndropped; i++)
        hw[h->dropped[i]] = 0;
    return 1;
}
