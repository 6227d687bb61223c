/* fuzz_mmpc.c - a seeded random driver of a generated mecanum_mpc solver's C API, for the sanitizers.
 *
 * Built with the generated sources and -fsanitize=address,undefined by tests/test_codegen_fuzz.py. It runs closed
 * loops of mmpc_step on a simple plant (the last input held, Euler) and, at random, hands the API adversarial input:
 * NaN, +-inf, 1e300 and other finite but absurd values in the measurement, the reference and the parameters,
 * jumps of the state, headings wrapped by whole turns, parameter changes, resets (some refused), NULL pointers. After
 * every call it checks what the API promises:
 *   - every u_out is finite and within +-torque_max (of the parameters in force);
 *   - no step whose measurement or reference this driver knows to be non-finite or implausible returns success;
 *   - mmpc_reset and mmpc_set_params refuse what they must and then leave the solver as it was.
 * Any broken promise is printed as "FINDING ..." and counted; the last line is "RESULT steps N findings M". It
 * stops after STEPS steps or SECONDS of processor time, whichever comes first.
 *
 *     fuzz_mmpc SEED STEPS SECONDS
 */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "mmpc_solver.h"

#ifndef M_PI
#define M_PI 3.14159265358979323846
#endif

#define NX MMPC_NX
#define NU MMPC_NU
#define NP MMPC_NP
#define NH MMPC_N

static uint64_t rng_state;

static uint64_t next_u64(void)
{
    /* splitmix64: small, seeded, the same sequence on every platform */
    uint64_t z = (rng_state += 0x9E3779B97F4A7C15ULL);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    return z ^ (z >> 31);
}

static double uniform(void) { return (double)(next_u64() >> 11) * (1.0 / 9007199254740992.0); }
static int chance(double p) { return uniform() < p; }
static double between(double a, double b) { return a + (b - a) * uniform(); }

/* A value no plausibility check may accept, or one that is not finite. */
static double adversarial(void)
{
    static const double pool[] = {1e300, -1e300, 1e200, -1e7, 2e6, 1e10, 5e3};
    switch (next_u64() % 4) {
    case 0: return NAN;
    case 1: return INFINITY;
    case 2: return -INFINITY;
    default: return pool[next_u64() % (sizeof(pool) / sizeof(pool[0]))];
    }
}

/* The plausibility limits, as the header states them (the wheel Jacobian of p: R w_max for vx, vy, R w_max / 2L
 * for omega). */
static void limits(const double p[NP], double lim[NX])
{
    lim[0] = lim[1] = lim[2] = MMPC_POSITION_LIMIT;
    lim[3] = lim[4] = MMPC_SPEED_FACTOR * p[2] * p[7];
    lim[5] = MMPC_SPEED_FACTOR * p[2] * p[7] / (2.0 * p[3]);
}

/* 1: every entry of the n states is finite and within the limits, with a relative margin (the driver only counts a
 * success as a finding when the input is clearly beyond them). */
static int clearly_bad(const double *x, int n, const double lim[NX])
{
    int k, i;
    for (k = 0; k < n; k++)
        for (i = 0; i < NX; i++)
            if (!isfinite(x[k * NX + i]) || fabs(x[k * NX + i]) > lim[i] * 1.01)
                return 1;
    return 0;
}

static long findings;

static void finding(long step, const char *what, double value)
{
    findings++;
    if (findings <= 20)
        printf("FINDING step %ld: %s (%g)\n", step, what, value);
}

static void reference(double t, double speed, double heading_turns, double *ref)
{
    int k;
    for (k = 0; k <= NH; k++) {
        double tk = t + k * MMPC_DT, w = 0.5 * speed;
        double *r = ref + k * NX;
        r[0] = sin(w * tk);
        r[1] = 0.5 * sin(2.0 * w * tk);
        r[2] = 0.3 * sin(w * tk) + 2.0 * M_PI * heading_turns;
        r[3] = speed * cos(w * tk);
        r[4] = 0.2 * speed;
        r[5] = 0.1;
    }
}

int main(int argc, char **argv)
{
    const double p_nominal[NP] = MMPC_P_INIT;
    double p[NP], p_try[NP], p_back[NP], lim[NX];
    double x[NX], x_hat[NX], u[NU], ref[(NH + 1) * NX];
    long steps, k;
    double seconds;
    clock_t start;
    mmpc_solver *s;
    mmpc_info info;
    int i;
    if (argc != 4) {
        fprintf(stderr, "usage: %s SEED STEPS SECONDS\n", argv[0]);
        return 2;
    }
    rng_state = strtoull(argv[1], NULL, 10);
    steps = strtol(argv[2], NULL, 10);
    seconds = strtod(argv[3], NULL);
    start = clock();
    s = mmpc_create();
    if (s == NULL) {
        fprintf(stderr, "mmpc_create failed\n");
        return 1;
    }
    memcpy(p, p_nominal, sizeof(p));
    memset(x, 0, sizeof(x));

    /* NULL everywhere: never a crash, never success */
    if (mmpc_step(NULL, x, ref, u, &info) == MMPC_SUCCESS || mmpc_step(s, NULL, ref, u, NULL) == MMPC_SUCCESS ||
        mmpc_step(s, x, NULL, u, NULL) == MMPC_SUCCESS || mmpc_step(s, x, ref, NULL, NULL) == MMPC_SUCCESS ||
        mmpc_reset(NULL, x) == MMPC_SUCCESS || mmpc_reset(s, NULL) == MMPC_SUCCESS ||
        mmpc_set_params(NULL, p) == MMPC_SUCCESS || mmpc_set_params(s, NULL) == MMPC_SUCCESS ||
        mmpc_last_status(NULL) == MMPC_SUCCESS || mmpc_memory_bytes(NULL) != 0)
        finding(-1, "a NULL argument was accepted", 0.0);
    mmpc_get_params(NULL, p_back);
    mmpc_get_params(s, NULL);
    mmpc_get_prediction(NULL, ref);
    mmpc_get_prediction(s, NULL);
    mmpc_get_inputs(NULL, NULL);
    mmpc_get_reference(NULL, NULL);
    mmpc_get_disturbance(NULL, NULL);
    mmpc_get_disturbance(s, NULL);
    mmpc_get_info(NULL, &info);
    mmpc_get_info(s, NULL);
    (void)mmpc_last_iterations(NULL);
    (void)mmpc_last_solve_time(NULL);
    mmpc_reset(s, x);

    for (k = 0; k < steps; k++) {
        int bad_x = 0, bad_ref = 0, status;
        if ((k & 255) == 0 && (double)(clock() - start) > seconds * CLOCKS_PER_SEC)
            break;
        double speed = 0.5, turns = 0.0;
        limits(p, lim);
        /* the run's events */
        if (chance(0.002)) { /* a new run from a random (sometimes refused) start */
            double x0[NX];
            for (i = 0; i < NX; i++)
                x0[i] = between(-2.0, 2.0);
            if (chance(0.3))
                x0[next_u64() % NX] = adversarial();
            status = mmpc_reset(s, x0);
            if (clearly_bad(x0, 1, lim)) {
                if (status == MMPC_SUCCESS)
                    finding(k, "mmpc_reset accepted a bad x0", x0[0]);
            } else if (status != MMPC_SUCCESS) {
                finding(k, "mmpc_reset refused a good x0", (double)status);
            } else {
                memcpy(x, x0, sizeof(x));
            }
        }
        if (chance(0.003)) { /* new parameters: mostly plausible, sometimes absurd or non-positive */
            for (i = 0; i < NP; i++)
                p_try[i] = p_nominal[i] * between(0.7, 1.3);
            if (chance(0.3))
                p_try[next_u64() % NP] = chance(0.5) ? adversarial() : -between(0.0, 1.0);
            status = mmpc_set_params(s, p_try);
            mmpc_get_params(s, p_back);
            {
                int bad = 0;
                for (i = 0; i < NP; i++)
                    bad |= !(p_try[i] >= MMPC_PARAM_MIN && p_try[i] <= MMPC_PARAM_MAX);
                if (bad && (status == MMPC_SUCCESS || memcmp(p_back, p, sizeof(p)) != 0))
                    finding(k, "mmpc_set_params accepted (or half-applied) bad parameters", (double)status);
                if (!bad && status != MMPC_SUCCESS)
                    finding(k, "mmpc_set_params refused good parameters", (double)status);
                if (!bad)
                    memcpy(p, p_try, sizeof(p));
            }
            limits(p, lim);
        }
        if (chance(0.01)) /* a jump of the state (a relocalization) */
            for (i = 0; i < 3; i++)
                x[i] += between(-3.0, 3.0);
        if (chance(0.01))
            speed = between(-30.0, 30.0); /* a reference the wheels cannot follow */
        turns = chance(0.05) ? (double)((long)(next_u64() % 2001) - 1000) : 0.0; /* wrapped headings */

        memcpy(x_hat, x, sizeof(x));
        if (chance(0.02))
            x_hat[2] += 2.0 * M_PI * (double)((long)(next_u64() % 21) - 10);
        reference((double)k * MMPC_DT, speed, turns, ref);
        if (chance(0.03)) {
            x_hat[next_u64() % NX] = adversarial();
        }
        if (chance(0.03)) {
            ref[next_u64() % ((NH + 1) * NX)] = adversarial();
        }
        bad_x = clearly_bad(x_hat, 1, lim);
        bad_ref = clearly_bad(ref, NH + 1, lim);

        status = mmpc_step(s, x_hat, ref, u, &info);
        if ((bad_x || bad_ref) && status == MMPC_SUCCESS)
            finding(k, "success for a measurement or reference the plausibility check refuses", x_hat[0]);
        if (status != info.status)
            finding(k, "the returned status differs from info.status", (double)status);
        if ((status == MMPC_SUCCESS) == (info.fallback != 0))
            finding(k, "fallback flag inconsistent with the status", (double)status);
        for (i = 0; i < NU; i++)
            if (!isfinite(u[i]) || fabs(u[i]) > p[6])
                finding(k, "u_out not finite or beyond torque_max", u[i]);
        if (mmpc_last_status(s) != status)
            finding(k, "mmpc_last_status differs", (double)status);

        /* the plant: Euler on a unit-mass body with friction, bounded so that the loop keeps plausible states */
        for (i = 0; i < 3; i++) {
            x[3 + i] = 0.9 * x[3 + i] + 0.05 * (u[0] + u[1] + u[2] + u[3]) * (i == 0 ? 1.0 : 0.1);
            x[i] += MMPC_DT * x[3 + i];
        }
        for (i = 0; i < NX; i++)
            if (!isfinite(x[i]) || fabs(x[i]) > 100.0)
                memset(x, 0, sizeof(x));
    }
    mmpc_free(s);
    printf("RESULT steps %ld findings %ld\n", k, findings);
    return findings != 0;
}
