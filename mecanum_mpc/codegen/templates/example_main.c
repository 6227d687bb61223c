/* example_main.c - closed loop of the generated NMPC against an RK4 plant on the reference lemniscate.
 *
 * The plant is the generation-time model, integrated with MMPC_PLANT_SUBSTEPS RK4 steps per control
 * interval (zero-order hold); the reference is X = 2 sin(a t), Y = sin(2 a t), theta = 0.5 sin(a t),
 * a = 2 pi / 20, with the robot-frame velocity Rot(theta)^T [Xdot, Ydot] and omega = theta_dot.
 * The run starts at x0 = [0.3, -0.3, 0.2, 0, 0, 0].
 *
 * usage: example_main [-n STEPS] [-r REPEATS] [-o TRAJECTORY.csv] [-q]
 *   -n  control steps per run (default 400 = 20 s at dt 0.05 s)
 *   -r  run the closed loop this many times (timing statistics over all of them; default 1)
 *   -o  write the first run's trajectory: k, t, state (6), torques (4), step time (us), status
 *   -q  do not print one line per step
 * Prints per-step timing, then summary lines "RESULT <name> <value>" (times in microseconds).
 *
 * With the generated EKF (mmpc_est.h, MMPC_EST_ENABLED) the controller runs on its estimate: each period the
 * filter gets the torques applied over the last period, the encoder counts (the wheel angles integrated from the
 * plant's wheel speeds, floored to whole counts), the gyro's yaw rate and the pose taken one period before
 * (a late pose); the summary adds the filter's update time (feeding and mmpc_est_predict) and its position error.
 */
#define _POSIX_C_SOURCE 199309L

#include <limits.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "mmpc_est_config.h"
#include "mmpc_model.h"
#include "mmpc_solver.h"
#if MMPC_EST_ENABLED
#include "mmpc_est.h"
#endif

#define EX_PI 3.14159265358979323846

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* The reference state [X, Y, theta, vx, vy, omega] of the lemniscate at time t. */
static void lemniscate(double t, double *r)
{
    const double a = 2.0 * EX_PI / 20.0;
    double xd = 2.0 * a * cos(a * t), yd = 2.0 * a * cos(2.0 * a * t);
    double th = 0.5 * sin(a * t);
    double c = cos(th), s = sin(th);
    r[0] = 2.0 * sin(a * t);
    r[1] = sin(2.0 * a * t);
    r[2] = th;
    r[3] = c * xd + s * yd;
    r[4] = -s * xd + c * yd;
    r[5] = 0.5 * a * cos(a * t);
}

static void plant_step(const double *x, const double *u, const double *p, double *xn)
{
    const double *arg[mmpc_plant_SZ_ARG + 1];
    double *res[mmpc_plant_SZ_RES + 1];
    casadi_int iw[mmpc_plant_SZ_IW + 1];
    double w[mmpc_plant_SZ_W + 1];
    arg[0] = x;
    arg[1] = u;
    arg[2] = p;
    res[0] = xn;
    mmpc_plant(arg, res, iw, w, 0);
}

#if MMPC_EST_ENABLED
/* The wheel speeds (4, rad/s) of the state x with the parameters p. */
static void wheel_speeds(const double *x, const double *p, double *w)
{
    const double *arg[mmpc_wheel_jac_SZ_ARG + 1];
    double *res[mmpc_wheel_jac_SZ_RES + 1], J[12];
    int i;
    arg[0] = p;
    res[0] = J;
    mmpc_wheel_jac(arg, res, NULL, NULL, 0);
    for (i = 0; i < 4; i++) /* J is column-major, 4 x 3 */
        w[i] = J[i] * x[3] + J[4 + i] * x[4] + J[8 + i] * x[5];
}

/* The estimator's period: feed what the sensors read over it, predict to t; its wall time, s. */
static double estimator_period(mmpc_est *est, int k, double t, const double *x, const double *u_prev,
                               const double *pose_prev, const double *phi, double *x_est)
{
    double counts[4], z[MMPC_EST_NZ], start = now_s();
    int i;
    if (k > 0) {
        mmpc_est_torques(est, t - MMPC_DT, u_prev);
        if (MMPC_EST_HAS_POSE)
            mmpc_est_pose(est, t - MMPC_DT, pose_prev);
    }
    if (MMPC_EST_HAS_ENCODERS) {
        for (i = 0; i < 4; i++)
            counts[i] = floor(phi[i] / MMPC_EST_QUANTUM);
        mmpc_est_encoders(est, t, counts);
    }
    if (MMPC_EST_HAS_GYRO)
        mmpc_est_gyro(est, t, x[5]);
    mmpc_est_predict(est, t, z, NULL);
    memcpy(x_est, z, sizeof(double) * MMPC_NX);
    return now_s() - start;
}
#endif

static int cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

/* Percentile q (0..100) of sorted values, linear interpolation (numpy's default). */
static double percentile(const double *sorted, int n, double q)
{
    double pos = q / 100.0 * (double)(n - 1);
    int lo = (int)floor(pos);
    int hi = lo + 1 < n ? lo + 1 : n - 1;
    return sorted[lo] + (pos - (double)lo) * (sorted[hi] - sorted[lo]);
}

static double wrap(double a)
{
    double w = fmod(a + EX_PI, 2.0 * EX_PI);
    if (w < 0.0)
        w += 2.0 * EX_PI;
    return w - EX_PI;
}

int main(int argc, char **argv)
{
    int steps = 400, repeats = 1, quiet = 0, i, k, run, failures = 0;
    const char *out_path = NULL;
    FILE *out = NULL;
    double x[MMPC_NX], xn[MMPC_NX], u[MMPC_NU], p[MMPC_NP];
    double ref[(MMPC_N + 1) * MMPC_NX], r[MMPC_NX], tau[MMPC_N + 1];
    double *times, *sorted, se_pos = 0.0, se_head = 0.0, t_create, first_step = 0.0;
    mmpc_info info;
    mmpc_solver *s;
    const double x0[MMPC_NX] = {0.3, -0.3, 0.2, 0.0, 0.0, 0.0};
    double *x_hat = x;
#if MMPC_EST_ENABLED
    mmpc_est *est = mmpc_est_create();
    mmpc_est_info est_info;
    double x_est[MMPC_NX], u_prev[MMPC_NU], pose_prev[3], phi[4], w0[4], w1[4], *est_times = NULL, se_est = 0.0;
    int l, est_rejected;
#endif

    for (i = 1; i < argc; i++) {
        if (strcmp(argv[i], "-n") == 0 && i + 1 < argc)
            steps = atoi(argv[++i]);
        else if (strcmp(argv[i], "-r") == 0 && i + 1 < argc)
            repeats = atoi(argv[++i]);
        else if (strcmp(argv[i], "-o") == 0 && i + 1 < argc)
            out_path = argv[++i];
        else if (strcmp(argv[i], "-q") == 0)
            quiet = 1;
        else {
            fprintf(stderr, "usage: %s [-n STEPS] [-r REPEATS] [-o TRAJECTORY.csv] [-q]\n", argv[0]);
            return 2;
        }
    }
    if (steps < 1 || repeats < 1 || steps > INT_MAX / repeats) {
        fprintf(stderr, "error: -n and -r need positive integers whose product fits an int\n");
        return 2;
    }
    times = (double *)malloc(sizeof(double) * (size_t)steps * (size_t)repeats);
    sorted = (double *)malloc(sizeof(double) * (size_t)steps * (size_t)repeats);
    if (times == NULL || sorted == NULL) {
        fprintf(stderr, "error: out of memory\n");
        free(times);
        free(sorted);
        return 1;
    }
#if MMPC_EST_ENABLED
    est_times = (double *)malloc(sizeof(double) * (size_t)steps * (size_t)repeats);
    x_hat = x_est;
    if (est == NULL || est_times == NULL) {
        fprintf(stderr, "error: mmpc_est_create failed\n");
        return 1;
    }
#endif
    if (out_path != NULL) {
        out = fopen(out_path, "w");
        if (out == NULL) {
            fprintf(stderr, "error: cannot write %s\n", out_path);
            free(times);
            free(sorted);
            return 1;
        }
        fprintf(out, "k,t,X,Y,theta,vx,vy,omega,T1,T2,T3,T4,step_us,status\n");
    }

    t_create = now_s();
    s = mmpc_create();
    t_create = now_s() - t_create;
    if (s == NULL) {
        fprintf(stderr, "error: mmpc_create failed\n");
        if (out != NULL)
            fclose(out);
        free(times);
        free(sorted);
        return 1;
    }
    mmpc_get_params(s, p);
    mmpc_get_stage_times(tau);

    for (run = 0; run < repeats; run++) {
        memcpy(x, x0, sizeof(x));
        mmpc_reset(s, x0);
#if MMPC_EST_ENABLED
        mmpc_est_reset(est, x0, 0.0, NULL);
        memset(phi, 0, sizeof(phi));
#endif
        for (k = 0; k < steps; k++) {
            double t = (double)k * MMPC_DT;
            int j;
            if (run == 0) {
                lemniscate(t, r);
                se_pos += (x[0] - r[0]) * (x[0] - r[0]) + (x[1] - r[1]) * (x[1] - r[1]);
                se_head += wrap(x[2] - r[2]) * wrap(x[2] - r[2]);
            }
            for (j = 0; j <= MMPC_N; j++)
                lemniscate(t + tau[j], ref + j * MMPC_NX);
#if MMPC_EST_ENABLED
            est_times[run * steps + k] = 1e6 * estimator_period(est, k, t, x, u_prev, pose_prev, phi, x_est);
            if (run == 0)
                se_est += (x_est[0] - x[0]) * (x_est[0] - x[0]) + (x_est[1] - x[1]) * (x_est[1] - x[1]);
            memcpy(pose_prev, x, sizeof(pose_prev));
#endif
            mmpc_step(s, x_hat, ref, u, &info);
            times[run * steps + k] = info.solve_time_s * 1e6;
            if (run == 0 && k == 0)
                first_step = info.solve_time_s * 1e6;
            if (info.status != MMPC_SUCCESS)
                failures++;
            if (run == 0 && !quiet)
                printf("step %4d t %7.3f step_us %8.2f qp_us %8.2f iters %2d status %s\n", k, t,
                       info.solve_time_s * 1e6, info.qp_time_s * 1e6, info.iterations,
                       mmpc_status_string(info.status));
            if (run == 0 && out != NULL)
                fprintf(out, "%d,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.6f,%d\n", k, t,
                        x[0], x[1], x[2], x[3], x[4], x[5], u[0], u[1], u[2], u[3], info.solve_time_s * 1e6,
                        info.status);
            plant_step(x, u, p, xn);
#if MMPC_EST_ENABLED
            memcpy(u_prev, u, sizeof(u_prev));
            wheel_speeds(x, p, w0);
            wheel_speeds(xn, p, w1);
            for (l = 0; l < 4; l++) /* the wheels' angles over the period, trapezoidal */
                phi[l] += MMPC_DT * (w0[l] + w1[l]) / 2.0;
#endif
            memcpy(x, xn, sizeof(x));
        }
        if (run == 0) {
            double t = (double)steps * MMPC_DT;
            lemniscate(t, r);
            se_pos += (x[0] - r[0]) * (x[0] - r[0]) + (x[1] - r[1]) * (x[1] - r[1]);
            se_head += wrap(x[2] - r[2]) * wrap(x[2] - r[2]);
            if (out != NULL)
                fprintf(out, "%d,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,0,0,0,0,0,-1\n", steps, t, x[0], x[1],
                        x[2], x[3], x[4], x[5]);
        }
    }
    if (out != NULL)
        fclose(out);

    memcpy(sorted, times, sizeof(double) * (size_t)steps * (size_t)repeats);
    qsort(sorted, (size_t)steps * (size_t)repeats, sizeof(double), cmp_double);
    {
        int n = steps * repeats;
        printf("RESULT horizon %d\n", MMPC_N);
        printf("RESULT dt %.6g\n", MMPC_DT);
        printf("RESULT qp_solver %s\n", mmpc_qp_solver_name());
        printf("RESULT steps %d\n", n);
        printf("RESULT create_us %.2f\n", t_create * 1e6);
        printf("RESULT first_step_us %.2f\n", first_step);
        printf("RESULT median_us %.3f\n", percentile(sorted, n, 50.0));
        printf("RESULT p95_us %.3f\n", percentile(sorted, n, 95.0));
        printf("RESULT p99_us %.3f\n", percentile(sorted, n, 99.0));
        printf("RESULT max_us %.3f\n", sorted[n - 1]);
        printf("RESULT failures %d\n", failures);
        printf("RESULT memory_bytes %lu\n", (unsigned long)mmpc_memory_bytes(s));
        printf("RESULT rmse_position %.9f\n", sqrt(se_pos / (double)(steps + 1)));
        printf("RESULT rmse_heading %.9f\n", sqrt(se_head / (double)(steps + 1)));
#if MMPC_EST_ENABLED
        memcpy(sorted, est_times, sizeof(double) * (size_t)n);
        qsort(sorted, (size_t)n, sizeof(double), cmp_double);
        mmpc_est_get_info(est, &est_info);
        printf("RESULT est_median_us %.3f\n", percentile(sorted, n, 50.0));
        printf("RESULT est_p99_us %.3f\n", percentile(sorted, n, 99.0));
        printf("RESULT est_max_us %.3f\n", sorted[n - 1]);
        printf("RESULT est_rmse_position %.9f\n", sqrt(se_est / (double)steps));
        printf("RESULT est_memory_bytes %lu\n", (unsigned long)mmpc_est_memory_bytes(est));
        for (l = 0, est_rejected = 0; l < MMPC_EST_REASONS; l++)
            est_rejected += est_info.rejected[l];
        printf("RESULT est_rejected %d\n", est_rejected);
#endif
    }
    mmpc_free(s);
#if MMPC_EST_ENABLED
    mmpc_est_free(est);
    free(est_times);
#endif
    free(times);
    free(sorted);
    return 0;
}
