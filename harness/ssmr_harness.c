/* ssmr_harness: the paper scenario's closed loop from the generated C alone.
 *
 * Usage:
 *   ssmr_harness run [T [fast]] > traj.csv  simulate the paper scenario (Section 5, schedule
 *                                           as printed) for T seconds (default 50) with the
 *                                           generated sim_loop (or sim_loop_fast); prints
 *                                           t,X,Y,theta,v,omega,tau_left,tau_right every 10 ms
 *   ssmr_harness bench [N]                  time N controller evaluations and the 50 s run,
 *                                           generic and fast variants
 *   ssmr_harness controller N [fast]        only N controller calls, or only a T-second run,
 *   ssmr_harness sim T [fast]               with no output (for instruction counts)
 *   ssmr_harness simtime R [fast]           time R 50 s runs; prints the median in ms
 *
 * Links against generated/ssmr_{sim,control,fast}.c only. C99, no allocation
 * beyond static buffers, so it runs unchanged on a microcontroller-class toolchain with
 * the printing and timing removed.
 */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "ssmr_control.h"
#include "ssmr_fast.h"
#include "ssmr_sim.h"

#define NX SSMR_N_STATE
#define NW SSMR_N_EXOGENOUS
#define NP SSMR_N_PARAM
#define NY SSMR_N_SIGNAL
#define CHUNK 1000
#define H 1e-3
#define PARAM(name) SSMR_PARAM_##name
#define STATE(name) SSMR_STATE_##name
#define EXO(name) SSMR_EXOGENOUS_##name

/* The paper scenario (src/ssmr_codegen/scenarios/paper.toml), every entry placed by its
 * index constant from the generated headers (src/ssmr_codegen/layout.py). */
static double PARAMS[NP];

static void pack_params(double *p) {
    int i;
    for (i = 0; i < NP; ++i) p[i] = -1e300; /* a missed entry would show at once */
    p[PARAM(A)] = 0.55; p[PARAM(B)] = 0.37; p[PARAM(C)] = 0.315; p[PARAM(R)] = 0.2;
    p[PARAM(M)] = 116.0; p[PARAM(I)] = 20.0; p[PARAM(G)] = 9.81;
    p[PARAM(MU_X0)] = 0.15; p[PARAM(MU_Y0)] = 0.35; p[PARAM(X_ICR0)] = -0.18;
    p[PARAM(K_X)] = 1.5; p[PARAM(K_Y)] = 20.5; p[PARAM(K_THETA)] = 2.5;
    p[PARAM(BETA_1)] = 2.4; p[PARAM(BETA_2)] = 2.4;
    p[PARAM(GAMMA_1)] = 1.5; p[PARAM(GAMMA_2)] = 1.5;
    p[PARAM(K_11)] = 4.5; p[PARAM(K_12)] = 4.5; p[PARAM(K_21)] = 20.0; p[PARAM(K_22)] = 20.0;
    p[PARAM(SIGMA_1)] = 0.5; p[PARAM(SIGMA_2)] = 0.5;
    p[PARAM(ALPHA_0)] = 22.0; p[PARAM(ALPHA_1)] = 22.0;
    p[PARAM(PHI)] = 0.05; p[PARAM(KAPPA)] = 0.01; p[PARAM(DELTA)] = 0.01;
    p[PARAM(NOMINAL_MODEL)] = SSMR_NOMINALMODEL_DERIVED;
    p[PARAM(COMPENSATION)] = SSMR_COMPENSATION_AS_PRINTED;
    p[PARAM(ADAPTATION)] = SSMR_ADAPTATION_AS_PRINTED;
    p[PARAM(FRICTION)] = SSMR_FRICTION_SIGN;
    p[PARAM(EPSILON)] = 0.01;
    p[PARAM(KINEMATICS)] = SSMR_KINEMATICS_COM;
    /* the robust kinematic loop at its defaults (unused with com, the filter off) */
    p[PARAM(POINT_X)] = 0.0; p[PARAM(ICR_MARGIN)] = 0.05;
    p[PARAM(ICR_OBSERVER_GAIN)] = 4.0; p[PARAM(ICR_ADAPTATION_GAIN)] = 5.0;
    p[PARAM(COMMAND_FILTER)] = SSMR_COMMANDFILTER_OFF; p[PARAM(COMMAND_BANDWIDTH)] = 20.0;
    p[PARAM(V_C_MAX)] = 1e6; p[PARAM(OMEGA_C_MAX)] = 1e6;
    p[PARAM(V_C_RATE_MAX)] = 1e6; p[PARAM(OMEGA_C_RATE_MAX)] = 1e6;
    p[PARAM(PLANT_FRICTION)] = SSMR_FRICTION_SIGN;
    p[PARAM(PLANT_EPSILON)] = 0.01;
    p[PARAM(PLANT_M)] = 116.0; p[PARAM(PLANT_I)] = 20.0; /* the true plant: [robot] m, I */
    /* the drive train: no gear (wheel torque = motor torque) */
    p[PARAM(GEAR_RATIO)] = 1.0; p[PARAM(GEAR_EFFICIENCY)] = 1.0;
    p[PARAM(PLANT_GEAR_EFFICIENCY)] = 1.0;
}

/* w(t): the printed schedule, constant steps with amplitude |sin(pi/4)|. */
static void exogenous(double t, double *w) {
    const double s = fabs(sin(3.14159265358979323846 / 4.0));
    const double d_mu_x = t >= 10.0 ? 0.15 * s : 0.0;
    const double d_mu_y = (t >= 15.0 && t <= 20.0) ? 0.2 * s : 0.0;
    const double d_x_icr = (t >= 25.0 && t <= 30.0) ? -0.09 * s : 0.0;
    const double d_tau = (t >= 35.0 && t <= 45.0) ? 35.0 * s : 0.0;
    w[EXO(MU_X)] = 0.15 + d_mu_x;
    w[EXO(MU_Y)] = 0.35 + d_mu_y;
    w[EXO(X_ICR)] = -0.18 + d_x_icr;
    w[EXO(X_ICR_DOT)] = 0.0;
    w[EXO(TAU_D1)] = d_tau;
    w[EXO(TAU_D2)] = d_tau;
    w[EXO(V_REF)] = 0.5;
    w[EXO(OMEGA_REF)] = 0.2;
    w[EXO(V_REF_DOT)] = 0.0;
    w[EXO(OMEGA_REF_DOT)] = 0.0;
}

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* Work buffers sized from the generated *_work() functions at start-up. */
static casadi_real *g_w;
static casadi_int *g_iw;
static const casadi_real **g_arg;
static casadi_real **g_res;

static int alloc_work(void) {
    casadi_int a, r, i, w, ma = 0, mr = 0, mi = 0, mw = 0;
    rk4_step_fast_work(&a, &r, &i, &w);
    ma = a; mr = r; mi = i; mw = w;
    rk4_step_work(&a, &r, &i, &w);
    if (a > ma) ma = a;
    if (r > mr) mr = r;
    if (i > mi) mi = i;
    if (w > mw) mw = w;
    controller_fast_work(&a, &r, &i, &w);
    if (a > ma) ma = a;
    if (r > mr) mr = r;
    if (i > mi) mi = i;
    if (w > mw) mw = w;
    controller_work(&a, &r, &i, &w);
    if (a > ma) ma = a;
    if (r > mr) mr = r;
    if (i > mi) mi = i;
    if (w > mw) mw = w;
    g_w = calloc((size_t)(mw > 0 ? mw : 1), sizeof(casadi_real));
    g_iw = calloc((size_t)(mi > 0 ? mi : 1), sizeof(casadi_int));
    g_arg = calloc((size_t)(ma > 0 ? ma : 1), sizeof(casadi_real *));
    g_res = calloc((size_t)(mr > 0 ? mr : 1), sizeof(casadi_real *));
    return g_w && g_iw && g_arg && g_res;
}

static void free_work(void) {
    free(g_w);
    free(g_iw);
    free((void *)g_arg);
    free(g_res);
}

static double g_X[NX * CHUNK], g_Y[NY * CHUNK], g_W[NW * 3 * CHUNK];

typedef int (*loop_fn)(const casadi_real *, const casadi_real *, const casadi_real *,
                       const casadi_real *, casadi_int, casadi_real *, casadi_real *);

/* Advance x (in place) by n steps from step index k0 with the generated step loop, writing
 * every 10th step into out. */
static int simulate(loop_fn loop, double *x, long k0, long n_steps, FILE *out) {
    long k = k0, end = k0 + n_steps;
    double h = H;
    while (k < end) {
        long m = (end - k >= CHUNK) ? CHUNK : end - k;
        long j;
        for (j = 0; j < m; ++j) {
            double t = (double)(k + j) * h;
            exogenous(t, g_W + NW * (3 * j));
            exogenous(t + h / 2, g_W + NW * (3 * j + 1));
            exogenous(t + h, g_W + NW * (3 * j + 2));
        }
        if (loop(x, g_W, &h, PARAMS, m, g_X, g_Y)) return 1;
        for (j = 0; j < m; ++j) {
            const double *xs = g_X + NX * j, *ys = g_Y + NY * j;
            long step = k + j; /* ys: signals at t_step; xs: state at t_step+1 */
            if (out && step % 10 == 0) {
                const double *xp = (j == 0) ? x : g_X + NX * (j - 1);
                fprintf(out, "%.3f,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g\n", (double)step * h,
                        xp[STATE(X)], xp[STATE(Y)], xp[STATE(THETA)], xp[STATE(V)],
                        xp[STATE(OMEGA)], ys[SSMR_SIGNAL_TAU_LEFT], ys[SSMR_SIGNAL_TAU_RIGHT]);
            }
            if (!isfinite(xs[STATE(X)]) || !isfinite(xs[STATE(V)])) {
                fprintf(stderr, "non-finite state at t = %g s\n", (double)(step + 1) * h);
                return 1;
            }
        }
        memcpy(x, g_X + NX * (m - 1), NX * sizeof(double));
        k += m;
    }
    return 0;
}

static void initial_state(double *x) {
    memset(x, 0, NX * sizeof(double));
    x[STATE(X)] = 2.0;
    x[STATE(Y)] = 1.0;
    x[STATE(X_HAT)] = 2.0; /* the X_ICR estimator starts at the pose and X_ICR0 */
    x[STATE(Y_HAT)] = 1.0;
    x[STATE(X_ICR_HAT)] = -0.18;
    x[STATE(THETA)] = 3.14159265358979323846 / 4.0;
}

static int run(loop_fn loop, double T) {
    double x[NX];
    long n = lround(T / H);
    initial_state(x);
    printf("t,X,Y,theta,v,omega,tau_left,tau_right\n");
    return simulate(loop, x, 0, n, stdout);
}

typedef int (*casadi_fn)(const casadi_real **, casadi_real **, casadi_int *, casadi_real *, int);

/* the controller states x_c: every state from e_z1 on */
#define NXC (SSMR_N_STATE - SSMR_STATE_E_Z1)
/* the initialiser of controller_loop's x_c lists 11 values: refuse to build if x_c grows */
typedef char nxc_is_11[(NXC == 11) ? 1 : -1];

/* n_calls controller evaluations at a fixed mid-run state; returns the mean tau_left. */
static int controller_loop(casadi_fn controller_f, long n_calls, double *mean_tau) {
    double q[3] = {2.0, 1.0, 0.78}, eta[2] = {0.4, 0.1}, q_ref[3] = {0.1, 0.2, 0.3};
    /* x_c: the law's e_z, b0_hat, b1_hat, then the X_ICR estimator (at the robot, X_ICR0)
       and the command filter (at eta); sized by the generated header, checked below */
    double ref[4] = {0.5, 0.2, 0.0, 0.0};
    double xc[NXC] = {0.01, -0.02, 0.1, 0.1, 0.05, 0.05, 2.0, 1.0, -0.18, 0.4, 0.1};
    double tau[2], xc_dot[NXC], S[2], z_c_dot[2], e[3], z_c_ddot[2];
    double acc = 0.0;
    long i;
    g_arg[0] = q; g_arg[1] = eta; g_arg[2] = q_ref; g_arg[3] = ref; g_arg[4] = xc;
    g_arg[5] = PARAMS + PARAM(A); g_arg[6] = PARAMS + PARAM(MU_X0);
    g_arg[7] = PARAMS + PARAM(K_X); g_arg[8] = PARAMS + PARAM(NOMINAL_MODEL);
    g_res[0] = tau; g_res[1] = xc_dot; g_res[2] = S; g_res[3] = z_c_dot; g_res[4] = e;
    g_res[5] = z_c_ddot;
    for (i = 0; i < n_calls; ++i) {
        eta[0] = 0.4 + 1e-9 * (double)(i & 1023); /* defeat hoisting */
        if (controller_f(g_arg, g_res, g_iw, g_w, 0)) return 1;
        acc += tau[0];
    }
    *mean_tau = n_calls > 0 ? acc / (double)n_calls : 0.0;
    return 0;
}

static int bench(long n_calls) {
    double acc = 0.0, acc_fast = 0.0, t0, dt_ctrl, dt_ctrl_fast, dt_sim, dt_sim_fast, x[NX];
    t0 = now();
    if (controller_loop(controller, n_calls, &acc)) return 1;
    dt_ctrl = (now() - t0) / (double)n_calls;
    t0 = now();
    if (controller_loop(controller_fast, n_calls, &acc_fast)) return 1;
    dt_ctrl_fast = (now() - t0) / (double)n_calls;
    initial_state(x);
    t0 = now();
    if (simulate(sim_loop, x, 0, 50000, NULL)) return 1;
    dt_sim = now() - t0;
    initial_state(x);
    t0 = now();
    if (simulate(sim_loop_fast, x, 0, 50000, NULL)) return 1;
    dt_sim_fast = now() - t0;
    printf("{\"controller_ns\": %.2f, \"controller_fast_ns\": %.2f, \"sim_50s_ms\": %.3f, "
           "\"sim_50s_fast_ms\": %.3f, \"steps_per_s\": %.0f, \"check\": %.6g, "
           "\"check_fast\": %.6g}\n",
           dt_ctrl * 1e9, dt_ctrl_fast * 1e9, dt_sim * 1e3, dt_sim_fast * 1e3, 50000.0 / dt_sim,
           acc, acc_fast);
    return 0;
}

static int cmp_double(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

/* R timed 50 s runs of loop; prints {"sim_50s_ms": median}. */
static int simtime(loop_fn loop, long R) {
    double times[64], x[NX], t0;
    long r;
    if (R < 1 || R > 64) R = 5;
    for (r = 0; r < R; ++r) {
        initial_state(x);
        t0 = now();
        if (simulate(loop, x, 0, 50000, NULL)) return 1;
        times[r] = now() - t0;
    }
    qsort(times, (size_t)R, sizeof times[0], cmp_double);
    printf("{\"sim_50s_ms\": %.4f}\n",
           1e3 * (R % 2 ? times[R / 2] : 0.5 * (times[R / 2 - 1] + times[R / 2])));
    return 0;
}

int main(int argc, char **argv) {
    int rc, fast, i;
    const char *mode = argc > 1 ? argv[1] : "";
    pack_params(PARAMS);
    for (i = 0; i < NP; ++i) {
        if (PARAMS[i] == -1e300) {
            fprintf(stderr, "parameter %d is not set (layout changed?)\n", i);
            return 2;
        }
    }
    if (strcmp(mode, "run") != 0 && strcmp(mode, "bench") != 0 && strcmp(mode, "controller") != 0
        && strcmp(mode, "sim") != 0 && strcmp(mode, "simtime") != 0) {
        fprintf(stderr,
                "usage: %s run [T [fast]] | bench [N] | controller N [fast] | sim T [fast] | "
                "simtime R [fast]\n",
                argv[0]);
        return 2;
    }
    if (!alloc_work()) {
        fprintf(stderr, "out of memory\n");
        return 1;
    }
    fast = argc > 3 && strcmp(argv[3], "fast") == 0;
    if (strcmp(mode, "run") == 0) {
        double T = argc > 2 ? atof(argv[2]) : 50.0;
        rc = run(fast ? sim_loop_fast : sim_loop, T > 0 ? T : 50.0);
    } else if (strcmp(mode, "controller") == 0) {
        double mean_tau;
        rc = controller_loop(fast ? controller_fast : controller, argc > 2 ? atol(argv[2]) : 0,
                             &mean_tau);
    } else if (strcmp(mode, "sim") == 0) {
        double x[NX];
        initial_state(x);
        rc = simulate(fast ? sim_loop_fast : sim_loop, x, 0,
                      lround((argc > 2 ? atof(argv[2]) : 0.0) / H), NULL);
    } else if (strcmp(mode, "simtime") == 0) {
        rc = simtime(fast ? sim_loop_fast : sim_loop, argc > 2 ? atol(argv[2]) : 5);
    } else {
        long n = argc > 2 ? atol(argv[2]) : 2000000;
        rc = bench(n > 0 ? n : 2000000);
    }
    free_work();
    return rc;
}
