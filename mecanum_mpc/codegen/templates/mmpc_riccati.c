/* mmpc_riccati.c - the "daqp" route's change of variables: the Riccati recursion of the step's QP without its
 * inequalities, the rows of its constraints in the least-distance variables y, and the trajectory of a point y
 * (mmpc_riccati.h). Plain loops on the small stage matrices; nothing is allocated.
 */
#include <string.h>

#include "mmpc_riccati.h"

/* The inverse Li of the Cholesky factor L (H = L L', lower) of an NU x NU symmetric matrix: H^-1 = Li' Li.
 * 0 if H is not positive definite. */
int mmpc_chol_inv_nu(const double *H, double *Li)
{
    double L[NU * NU], dinv[NU];
    int i, j, k;
    memset(L, 0, sizeof(L));
    for (j = 0; j < NU; j++) {
        double d = H[j + NU * j];
        for (k = 0; k < j; k++)
            d -= L[j + NU * k] * L[j + NU * k];
        if (!(d > 0.0))
            return 0;
        d = sqrt(d);
        L[j + NU * j] = d;
        dinv[j] = 1.0 / d;
        for (i = j + 1; i < NU; i++) {
            double v = H[i + NU * j];
            for (k = 0; k < j; k++)
                v -= L[i + NU * k] * L[j + NU * k];
            L[i + NU * j] = v * dinv[j];
        }
    }
    /* Li = L^-1, column by column (forward substitution on the identity) */
    memset(Li, 0, NU * NU * sizeof(double));
    for (j = 0; j < NU; j++)
        for (i = j; i < NU; i++) {
            double v = (i == j) ? 1.0 : 0.0;
            for (k = j; k < i; k++)
                v -= L[i + NU * k] * Li[k + NU * j];
            Li[i + NU * j] = v * dinv[i];
        }
    return 1;
}

void mmpc_stage_q(const mmpc_solver *s, int k, const double *P, const double *p, double *PA, double *Pb,
                  double *Huu, double *Hux, double *gu)
{
    const double *A = s->Az + k * NZ * NZ, *B = s->Bz + k * NZ * NU, *b = s->bz + k * NZ;
    double Bt[NU * NZ], PB[NZ * NU];
    int i, j;
    mmpc_transpose(NZ, NU, B, Bt);
    memset(PA, 0, NZ * NZ * sizeof(double));
    mmpc_gemm_acc(NZ, NZ, NZ, P, A, PA);
    memset(PB, 0, sizeof(PB));
    mmpc_gemm_acc(NZ, NU, NZ, P, B, PB);
    memcpy(Pb, p, NZ * sizeof(double));
    mmpc_gemm_acc(NZ, 1, NZ, P, b, Pb);
    memcpy(Huu, s->Rzk + k * NU * NU, NU * NU * sizeof(double));
    mmpc_gemm_acc(NU, NU, NZ, Bt, PB, Huu);
    memcpy(Hux, s->Sz, NU * NZ * sizeof(double));
    mmpc_gemm_acc(NU, NZ, NZ, Bt, PA, Hux);
    memcpy(gu, s->rz + k * NU, NU * sizeof(double));
    mmpc_gemm_acc(NU, 1, NZ, Bt, Pb, gu);
    for (j = 0; j < NU; j++) /* symmetrize */
        for (i = j + 1; i < NU; i++)
            Huu[i + NU * j] = Huu[j + NU * i] = 0.5 * (Huu[i + NU * j] + Huu[j + NU * i]);
}

int mmpc_lq_policy(const double *Huu, const double *Hux, const double *gu, double *Li, double *K, double *kf)
{
    double Lit[NU * NU], Hinv[NU * NU];
    int i;
    if (!mmpc_chol_inv_nu(Huu, Li))
        return 0;
    /* Huu^-1 = Li' Li; K = -Huu^-1 Hux, kff = -Huu^-1 gu */
    mmpc_transpose(NU, NU, Li, Lit);
    memset(Hinv, 0, sizeof(Hinv));
    mmpc_gemm_acc(NU, NU, NU, Lit, Li, Hinv);
    for (i = 0; i < NU * NU; i++)
        Hinv[i] = -Hinv[i];
    memset(K, 0, NU * NZ * sizeof(double));
    mmpc_gemm_acc(NU, NZ, NU, Hinv, Hux, K);
    memset(kf, 0, NU * sizeof(double));
    mmpc_gemm_acc(NU, 1, NU, Hinv, gu, kf);
    return 1;
}

/* Riccati recursion of the QP without inequalities, and its solution from z0. 0 if Huu is not positive. */
int mmpc_riccati_solve(mmpc_riccati *q, const mmpc_solver *s)
{
    double P[NZ * NZ], p[NZ];
    double At[NZ * NZ], Bt[NU * NZ], Huxt[NZ * NU];
    double PA[NZ * NZ], Pb[NZ], Huu[NU * NU], Hux[NU * NZ], gu[NU];
    int k, i, j;
    memcpy(P, s->QzN, sizeof(P));
    memcpy(p, s->qz + NH * NZ, sizeof(p));
    for (k = NH - 1; k >= 0; k--) {
        const double *A = s->Az + k * NZ * NZ, *B = s->Bz + k * NZ * NU;
        double *Li = q->Li + k * NU * NU, *K = q->K + k * NU * NZ, *kf = q->kff + k * NU;
        double *Acl = q->Acl + k * NZ * NZ;
        mmpc_transpose(NZ, NZ, A, At);
        mmpc_transpose(NZ, NU, B, Bt);
        mmpc_stage_q(s, k, P, p, PA, Pb, Huu, Hux, gu);
        if (!mmpc_lq_policy(Huu, Hux, gu, Li, K, kf))
            return 0;
        /* closed loop Acl = A + B K */
        memcpy(Acl, A, NZ * NZ * sizeof(double));
        mmpc_gemm_acc(NZ, NZ, NU, B, K, Acl);
        if (k > 0) {
            /* P <- Qz + A' P A + Hux' K, p <- qz + A' Pb + Hux' kff */
            mmpc_transpose(NU, NZ, Hux, Huxt);
            memcpy(P, s->Qzk + k * NZ * NZ, sizeof(P));
            mmpc_gemm_acc(NZ, NZ, NZ, At, PA, P);
            mmpc_gemm_acc(NZ, NZ, NU, Huxt, K, P);
            for (j = 0; j < NZ; j++) /* symmetrize */
                for (i = j + 1; i < NZ; i++)
                    P[i + NZ * j] = P[j + NZ * i] = 0.5 * (P[i + NZ * j] + P[j + NZ * i]);
            memcpy(p, s->qz + k * NZ, sizeof(p));
            mmpc_gemm_acc(NZ, 1, NZ, At, Pb, p);
            mmpc_gemm_acc(NZ, 1, NU, Huxt, kf, p);
        }
    }
    /* forward: the unconstrained optimum */
    memcpy(q->zu, s->z0, sizeof(s->z0));
    for (k = 0; k < NH; k++) {
        const double *A = s->Az + k * NZ * NZ, *B = s->Bz + k * NZ * NU, *b = s->bz + k * NZ;
        const double *K = q->K + k * NU * NZ, *z = q->zu + k * NZ;
        double *u = q->uu + k * NU, *zn = q->zu + (k + 1) * NZ;
        memcpy(u, q->kff + k * NU, NU * sizeof(double));
        mmpc_gemm_acc(NU, 1, NZ, K, z, u);
        memcpy(zn, b, NZ * sizeof(double));
        mmpc_gemm_acc(NZ, 1, NZ, A, z, zn);
        mmpc_gemm_acc(NZ, 1, NU, B, u, zn);
    }
    return 1;
}

/* Row of a constraint in the LDP variables y (adjoint sweep from its stage down to 0). */
void mmpc_riccati_row(const mmpc_riccati *q, const mmpc_solver *s, int type, int stage, int idx, double *row)
{
    double g[NZ], gn[NZ], t[NU];
    int k, j, i, l;
    memset(row, 0, NY * sizeof(double));
    memset(g, 0, sizeof(g));
    k = stage;
    if (type == ROW_U) {
        const double *K = q->K + k * NU * NZ;
        memcpy(row + k * NU, q->Li + k * NU * NU + NU * idx, sizeof(t)); /* Li e_idx */
        for (j = 0; j < NZ; j++)
            g[j] = K[idx + NU * j];
    } else {
        for (j = 0; j < 3; j++)
            g[3 + j] = s->J[idx + NW * j];
    }
    for (j = k - 1; j >= 0; j--) {
        const double *B = s->Bz + j * NZ * NU, *Acl = q->Acl + j * NZ * NZ;
        double *r = row + j * NU;
        for (i = 0; i < NU; i++) {
            double v = 0.0;
            for (l = 0; l < NZ; l++)
                v += B[l + NZ * i] * g[l];
            t[i] = v;
        }
        mmpc_gemm_acc(NU, 1, NU, q->Li + j * NU * NU, t, r); /* Li B' g */
        if (j > 0) {
            for (i = 0; i < NZ; i++) {
                double v = 0.0;
                for (l = 0; l < NZ; l++)
                    v += Acl[l + NZ * i] * g[l];
                gn[i] = v;
            }
            memcpy(g, gn, sizeof(g));
        }
    }
}

/* The trajectory of an LDP point y: usol = uu + du, zsol = zu + dz. */
void mmpc_riccati_primal(mmpc_riccati *q, const mmpc_solver *s, const double *y)
{
    double dz[NZ], dzn[NZ], du[NU];
    int k, i, l;
    memset(dz, 0, sizeof(dz));
    memcpy(q->zsol, q->zu, NZ * sizeof(double));
    for (k = 0; k < NH; k++) {
        const double *A = s->Az + k * NZ * NZ, *B = s->Bz + k * NZ * NU, *K = q->K + k * NU * NZ;
        const double *Li = q->Li + k * NU * NU;
        for (i = 0; i < NU; i++) { /* du = Li' y_k */
            double v = 0.0;
            for (l = 0; l < NU; l++)
                v += Li[l + NU * i] * y[k * NU + l];
            du[i] = v;
        }
        for (i = 0; i < NU; i++) {
            double v = du[i];
            for (l = 0; l < NZ; l++)
                v += K[i + NU * l] * dz[l];
            du[i] = v;
            q->usol[k * NU + i] = q->uu[k * NU + i] + v;
        }
        for (i = 0; i < NZ; i++) {
            double v = 0.0;
            for (l = 0; l < NZ; l++)
                v += A[i + NZ * l] * dz[l];
            for (l = 0; l < NU; l++)
                v += B[i + NZ * l] * du[l];
            dzn[i] = v;
        }
        memcpy(dz, dzn, sizeof(dz));
        for (i = 0; i < NZ; i++)
            q->zsol[(k + 1) * NZ + i] = q->zu[(k + 1) * NZ + i] + dz[i];
    }
}
