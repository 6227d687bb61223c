/* mmpc_held.h - the "daqp" route's fast path (mmpc_held.c); not part of the API.
 *
 * The step's QP with a set of its rows held at their limits as equalities and no other inequality: a Riccati
 * recursion on each stage's free input directions, linear in N, which mmpc_qp_daqp.c iterates on the held set
 * (a primal-dual active-set method) before it turns to DAQP's dense least-distance problem.
 */
#ifndef MMPC_HELD_H
#define MMPC_HELD_H

#include "mmpc_riccati.h"

/* rows a stage may carry: its torques and wheel rows, and those moved from the next stage (a degenerate working
 * set, as an active-set solver leaves at a vertex, can chain them over several stages) */
#define HELD_ROWS (NU + 2 * NW + NZ)

typedef struct {
    double K[NH * NU * NZ], kff[NH * NU];               /* the policy u_k = K_k z_k + kff_k */
    double Huu[NH * NU * NU], Hux[NH * NU * NZ], gu[NH * NU]; /* each stage's Q-function, to differentiate it */
    /* each stage's rows (its own first, nown of them, then those moved from the next stage): the independent
     * ones (pos: their column) span Q1 R (D' = Q1 R, nind of them); a dependent one (pos -1) moves to the stage
     * before as a state row (alpha: its combination of the independent ones; to: its index among those moved),
     * or at stage 0 is dropped (pos -2) */
    double Q1[NH * NU * NU], R[NH * NU * NU], alpha[NH * HELD_ROWS * NU];
    int nrows[NH], nown[NH], nind[NH], id[NH * HELD_ROWS], pos[NH * HELD_ROWS], to[NH * HELD_ROWS];
    double nu[NH * HELD_ROWS]; /* the rows' multipliers (forward pass) */
    int dropped[NH * HELD_ROWS], ndropped; /* wheel rows (index in hw) that z_0 met with the others held */
} mmpc_held;

/* The optimum of the QP with the torque rows marked in hu (NH * NU) and the wheel-speed rows marked in hw
 * ((NH + 1) * NW, nodes 1..NH) held at their limits (+1: the upper, -1: the lower, 0: free) and no other row, into
 * ric->usol, ric->zsol. mu_u, mu_w get the held rows' multipliers (>= 0 where the limit holds the optimum back;
 * 0 for free rows). A held wheel row that the others imply (it becomes a condition on z_0, which z_0 meets) is
 * released in hw. Returns 1; 3 when z_0 violates that condition: the torques held at the wheel row's stage leave
 * it no room (*release: its index in hw), and the caller releases some; 4 when the rows moved back through stage
 * *release (whose held torques span its inputs) overflow the stage before, and the caller releases its torques; 0
 * when a dependent row finds no room or a reduced Huu_k is not positive. */
int mmpc_held_solve(mmpc_held *h, mmpc_riccati *ric, const mmpc_solver *s, const signed char *hu, signed char *hw,
                    double *mu_u, double *mu_w, int *release);

#endif
