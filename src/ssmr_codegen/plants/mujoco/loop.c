/* The MuJoCo closed loop: a law's firmware step (ssmr_step) at the control rate on the
 * measured chassis state, the held torque on the wheels' tendons, mj_step in between.
 * No Python in the per-step path: one call per block of recording steps.
 *
 * Compiled by ssmr_codegen/plants/mujoco/native.py, once per law, against the mujoco
 * wheel's libmujoco and build/libssmr.so (the generated plant's reference kinematics and
 * the law's closed loop, used here for the reference pose and the recorded diagnostic
 * signals). The firmware step, the sensor model and the delay are those of the law's
 * sampled loop, included verbatim: MJL_SAMPLED names it (generated/ssmr_sampled.c, the
 * default law's, unless given), and MJL_CLOSED_LOOP the closed loop it records with
 * (closed_loop_<law>; unset for the default law, which picks closed_loop or its frozen
 * closed_loop_fast as its sampled loop does). So the controller is exactly the one the
 * sampled-mode runs and the robot execute, for every law. */

#include <math.h>
#include <stddef.h>
#include <string.h>

#include <mujoco/mujoco.h>

#ifndef MJL_SAMPLED
#define MJL_SAMPLED "ssmr_sampled.c"
#endif
#include MJL_SAMPLED

#define MJL_EXPORT __attribute__((visibility("default")))
#define MJL_NW 4
/* rows of plants/mujoco/__init__.py SIGNALS, in that order */
#define MJL_NP (5 + 3 * MJL_NW)
/* fault codes */
#define MJL_OK 0
#define MJL_TILT 1
#define MJL_AIRBORNE 2
#define MJL_NONFINITE 3
/* a wheel whose lowest point is this far above the floor is off the ground, m */
#define MJL_LIFT 0.01

typedef struct {
  ssmr_sampled_ctx c;     /* firmware state, settings, sensor model, counters */
  mjModel *m;
  mjData *d;
  long sub;               /* MuJoCo steps per recording step */
  double dt, r;           /* recording step s, wheel radius m */
  double mu_lat, rolling; /* the plant's base coefficients */
  double mu_x0, mu_y0;    /* the nominal ones the uncertainty schedules add to */
  double max_tilt;        /* rad */
  double airborne;        /* s with every wheel off the floor that counts as leaving the ground */
  double half;            /* half the capsule's length, m */
  double air_time;        /* s, current spell without contact */
  int qadr, dadr, body;   /* the chassis' free joint and body */
  int wq[MJL_NW], wd[MJL_NW], wb[MJL_NW], wg[MJL_NW], pair[MJL_NW];
  double yaw_raw, theta;  /* last raw yaw and the unwrapped heading */
  double ref[3];          /* reference pose X_ref, Y_ref, theta_ref */
  double normal[MJL_NW];  /* last measured normal forces, N */
  int warned;             /* MuJoCo's bad-qacc warnings already seen */
  long fault_step;        /* index in the block of the failing step */
  double fault_value;
} mjl_ctx;

MJL_EXPORT long mjl_ctx_bytes(void) { return (long)sizeof(mjl_ctx); }

static double mjl_wrap(double a) {
  while (a > SSMR_SAMPLED_PI) a -= 2.0 * SSMR_SAMPLED_PI;
  while (a <= -SSMR_SAMPLED_PI) a += 2.0 * SSMR_SAMPLED_PI;
  return a;
}

/* MuJoCo's count of bad qpos, qvel and qacc so far. */
static int mjl_bad(const mjData *d) {
  return d->warning[mjWARN_BADQPOS].number + d->warning[mjWARN_BADQVEL].number +
         d->warning[mjWARN_BADQACC].number;
}

/* Normal force on each wheel (sum over its contact points), N. */
static void mjl_normals(const mjl_ctx *L, double *N) {
  int i, w;
  mjtNum f[6];
  for (w = 0; w < MJL_NW; ++w) N[w] = 0.0;
  for (i = 0; i < L->d->ncon; ++i) {
    const mjContact *con = L->d->contact + i;
    for (w = 0; w < MJL_NW; ++w) {
      if (con->geom[0] == L->wg[w] || con->geom[1] == L->wg[w]) {
        mj_contactForce(L->m, L->d, i, f);
        N[w] += f[0];
      }
    }
  }
}

/* The measured state x[0..7] (X, Y, theta, X_ref, Y_ref, theta_ref, v, omega) and, if P
 * is not NULL, the plant rows (SIGNALS; the normal forces L->normal of the last step).
 * Updates the unwrapped heading. */
static void mjl_measure(mjl_ctx *L, double *x, double *P) {
  const mjData *d = L->d;
  const mjtNum *q = d->qpos + L->qadr, *qd = d->qvel + L->dadr;
  const mjtNum *R = d->xmat + 9 * L->body;
  double raw = atan2(R[3], R[0]);
  double hx, hy, hn, wz, v, vy, om[3];
  int w, i;
  L->theta += mjl_wrap(raw - L->yaw_raw);
  L->yaw_raw = raw;
  hn = hypot(R[0], R[3]);
  hx = R[0] / hn;
  hy = R[3] / hn;
  /* free joint: linear velocity of the body origin (the CoM) in the world frame, angular
   * velocity in the body frame */
  for (i = 0; i < 3; ++i) om[i] = R[3 * i] * qd[3] + R[3 * i + 1] * qd[4] + R[3 * i + 2] * qd[5];
  wz = om[2];
  v = hx * qd[0] + hy * qd[1];
  vy = -hy * qd[0] + hx * qd[1];
  x[0] = q[0];
  x[1] = q[1];
  x[2] = L->theta;
  x[3] = L->ref[0];
  x[4] = L->ref[1];
  x[5] = L->ref[2];
  x[6] = v;
  x[7] = wz;
  if (P == NULL) return;
  P[0] = atan2(R[7], R[8]);                 /* roll */
  P[1] = asin(fmax(-1.0, fmin(1.0, -R[6]))); /* pitch, nose down > 0 */
  P[2] = acos(fmax(-1.0, fmin(1.0, R[8])));  /* tilt */
  P[3] = vy;
  P[4] = fabs(wz) > 1e-3 ? -vy / wz : NAN;   /* X_ICR = -v_y / omega */
  for (w = 0; w < MJL_NW; ++w) P[5 + w] = L->normal[w]; /* from the last mj_step */
  for (w = 0; w < MJL_NW; ++w) {
    const mjtNum *pw = d->xpos + 3 * L->wb[w];
    double rel[3], vc[3], lat;
    for (i = 0; i < 3; ++i) rel[i] = pw[i] - q[i];
    vc[0] = qd[0] + om[1] * rel[2] - om[2] * rel[1];
    vc[1] = qd[1] + om[2] * rel[0] - om[0] * rel[2];
    vc[2] = qd[2] + om[0] * rel[1] - om[1] * rel[0];
    lat = -hy * vc[0] + hx * vc[1];
    /* wheel spin about its axle relative to the chassis, positive rolling forward */
    P[5 + MJL_NW + w] = L->r * d->qvel[L->wd[w]] - (hx * vc[0] + hy * vc[1]);
    P[5 + 2 * MJL_NW + w] = lat;
  }
}

/* ref0: X_ref, Y_ref, theta_ref at t = 0 and the initial heading theta (unwrapped).
 * cfg: sub, dt, r, mu_lateral, rolling, mu_x0, mu_y0, max_tilt (rad), airborne (s),
 * half the capsule length (m), the static loads (4, N), then int-valued: qadr, dadr, body, wq[4], wd[4], wb[4], wg[4], pair[4].
 * p: the law's packed parameters (layout.law_params); s: sampled SETTINGS; xc0 (SSMR_N_XC).
 * The model's initial state must be set (mj_forward done) before. Returns 0 or 1. */
MJL_EXPORT int mjl_init(mjl_ctx *L, mjModel *m, mjData *d, const double *cfg, const double *p,
                        const double *s, const double *xc0, const double *ref0) {
  int w, k;
  if (L == NULL || m == NULL || d == NULL) return 1;
  memset(L, 0, sizeof(*L));
  if (ssmr_sampled_init(&L->c, p, s, xc0) != 0) return 1;
  L->m = m;
  L->d = d;
  L->sub = (long)cfg[0];
  L->dt = cfg[1];
  L->r = cfg[2];
  L->mu_lat = cfg[3];
  L->rolling = cfg[4];
  L->mu_x0 = cfg[5];
  L->mu_y0 = cfg[6];
  L->max_tilt = cfg[7];
  L->airborne = cfg[8];
  L->half = cfg[9];
  k = 14; /* cfg[10..13]: the static loads, the rolling resistance's until contact forms */
  L->qadr = (int)cfg[k++];
  L->dadr = (int)cfg[k++];
  L->body = (int)cfg[k++];
  for (w = 0; w < MJL_NW; ++w) L->wq[w] = (int)cfg[k + w];
  for (w = 0; w < MJL_NW; ++w) L->wd[w] = (int)cfg[k + MJL_NW + w];
  for (w = 0; w < MJL_NW; ++w) L->wb[w] = (int)cfg[k + 2 * MJL_NW + w];
  for (w = 0; w < MJL_NW; ++w) L->wg[w] = (int)cfg[k + 3 * MJL_NW + w];
  for (w = 0; w < MJL_NW; ++w) L->pair[w] = (int)cfg[k + 4 * MJL_NW + w];
  if (L->sub < 1) return 1;
  L->yaw_raw = atan2(d->xmat[9 * L->body + 3], d->xmat[9 * L->body]);
  L->theta = ref0[3]; /* the scenario's initial heading, unwrapped as given */
  L->ref[0] = ref0[0];
  L->ref[1] = ref0[1];
  L->ref[2] = ref0[2];
  L->warned = mjl_bad(d);
  mjl_normals(L, L->normal);
  if (L->normal[0] + L->normal[1] + L->normal[2] + L->normal[3] <= 0.0)
    for (w = 0; w < MJL_NW; ++w) L->normal[w] = cfg[10 + w];
  return 0;
}

/* Height above the floor of the lowest wheel point (the lowest end of a capsule), m. A
 * geometric test: contact forces flicker on a wheel that spins while sliding. */
static double mjl_lowest(const mjl_ctx *L) {
  double low = HUGE_VAL;
  int w;
  for (w = 0; w < MJL_NW; ++w) {
    const mjtNum *c = L->d->xpos + 3 * L->wb[w], *R = L->d->xmat + 9 * L->wb[w];
    /* the capsule lies along the wheel body's y axis: column 1 of its rotation */
    double zt = fabs(R[7]) * L->half;
    low = fmin(low, c[2] - zt - L->r);
  }
  return low;
}

/* RK4 of the reference pose over one recording step (w at t, t + h/2, t + h). */
static void mjl_reference(mjl_ctx *L, const double *w0, const double *wm, const double *w1) {
  const double *arg[2];
  double *res[1];
  double k[4][3], xs[3];
  const double *ws[4] = {w0, wm, wm, w1};
  const double h = L->dt, a[4] = {0.0, 0.5, 0.5, 1.0};
  int s, i;
  for (s = 0; s < 4; ++s) {
    for (i = 0; i < 3; ++i) xs[i] = L->ref[i] + (s ? a[s] * h * k[s - 1][i] : 0.0);
    arg[0] = xs;
    arg[1] = ws[s] + 6;
    res[0] = k[s];
    reference(arg, res, NULL, NULL, 0);
  }
  for (i = 0; i < 3; ++i) L->ref[i] += h / 6 * (k[0][i] + 2 * k[1][i] + 2 * k[2][i] + k[3][i]);
}

static int mjl_finite(const mjl_ctx *L) {
  int i;
  for (i = 0; i < L->m->nq; ++i) if (!isfinite(L->d->qpos[i])) return 0;
  for (i = 0; i < L->m->nv; ++i) if (!isfinite(L->d->qvel[i])) return 0;
  return 1;
}

/* n recording steps. x (SSMR_SAMPLED_NX): out, the state after the block (measured plant, reference,
 * controller state). W: w at t, t + h/2, t + h per step (10 x 3n, column-major); noise: 5
 * per control instant in these steps; p: the law's packed parameters. X (SSMR_SAMPLED_NX x n), Y (SSMR_SAMPLED_NY x n),
 * Z (NZ x n), P (MJL_NP x n): the rows at the start of each step. Returns MJL_OK, or a
 * fault code with L->fault_step (the step after which it was found) and fault_value. */
MJL_EXPORT int mjl_loop(mjl_ctx *L, double *x, const double *W, const double *noise,
                        const double *p, long n, double *X, double *Y, double *Z, double *P) {
  ssmr_sampled_ctx *c = &L->c;
  mjModel *m = L->m;
  mjData *d = L->d;
  const double *arg[3];
  double *res[2];
  double x_dot[SSMR_SAMPLED_NX];
  long j, s, used_noise = 0;
  int i, w;
  for (j = 0; j < n; ++j) {
    const double *w0 = W + 30 * j, *wm = w0 + 10, *w1 = w0 + 20;
    double *Xj = X + SSMR_SAMPLED_NX * j, *Yj = Y + SSMR_SAMPLED_NY * j;
    double *Zj = Z + SSMR_SAMPLED_NZ * j, *Pj = P + MJL_NP * j;
    double mu_lat, rolling, xn[8], th, any;
    mjl_measure(L, x, Pj);
    for (i = 0; i < SSMR_N_XC; ++i) x[8 + i] = c->st.xc[i];
    /* the encoders count the wheels' angles (a side's front wheel) */
    c->phi[0] = d->qpos[L->wq[0]];
    c->phi[1] = d->qpos[L->wq[1]];
    if (c->k % c->m == 0) {
      ssmr_sampled_instant(c, x, w0, noise + 5 * used_noise);
      used_noise += 1;
    }
    c->tau_app[0] = c->tau_hold[0];
    c->tau_app[1] = c->tau_hold[1];
    for (i = 0; i < SSMR_SAMPLED_NX; ++i) Xj[i] = x[i];
    arg[0] = x; arg[1] = w0; arg[2] = p;
    res[0] = x_dot; res[1] = Yj;
#ifdef MJL_CLOSED_LOOP
    MJL_CLOSED_LOOP(arg, res, NULL, NULL, 0);
#else
    if (c->fast) closed_loop_fast(arg, res, NULL, NULL, 0);
    else closed_loop(arg, res, NULL, NULL, 0);
#endif
    /* the plant's inputs over this step: torque, friction with the uncertainty added,
     * the disturbance tau_d~ = [force along the heading, yaw torque], resisting as in (9) */
    d->ctrl[0] = c->tau_app[0];
    d->ctrl[1] = c->tau_app[1];
    mu_lat = fmax(1e-5, L->mu_lat + (w0[1] - L->mu_y0));
    rolling = fmax(0.0, L->rolling + (w0[0] - L->mu_x0));
    for (w = 0; w < MJL_NW; ++w) {
      m->pair_friction[5 * L->pair[w]] = mu_lat;
      /* rolling resistance mu_x N r at the axle, with the wheel's measured load */
      m->dof_frictionloss[L->wd[w]] = rolling * L->normal[w] * L->r;
    }
    th = x[2];
    d->xfrc_applied[6 * L->body + 0] = -w0[4] * cos(th);
    d->xfrc_applied[6 * L->body + 1] = -w0[4] * sin(th);
    d->xfrc_applied[6 * L->body + 5] = -w0[5];
    for (s = 0; s < L->sub; ++s) {
      mj_step(m, d);
      /* MuJoCo resets a state with a bad number and only warns: any new warning stops */
      if (mjl_bad(d) != L->warned || !mjl_finite(L)) {
        L->fault_step = j;
        L->fault_value = NAN;
        return MJL_NONFINITE;
      }
    }
    mjl_reference(L, w0, wm, w1);
    /* the applied torque and the measured acceleration over the step */
    Yj[SSMR_SAMPLED_TAU_LEFT] = c->tau_app[0];
    Yj[SSMR_SAMPLED_TAU_RIGHT] = c->tau_app[1];
    {
      double save_raw = L->yaw_raw, save_theta = L->theta;
      mjl_measure(L, xn, NULL);
      L->yaw_raw = save_raw;
      L->theta = save_theta;
    }
    Yj[SSMR_SAMPLED_V_DOT] = (xn[6] - x[6]) / L->dt;
    Yj[SSMR_SAMPLED_OMEGA_DOT] = (xn[7] - x[7]) / L->dt;
    Zj[0] = c->st.tau_cmd[0]; Zj[1] = c->st.tau_cmd[1];
    Zj[2] = c->tau_hold[0]; Zj[3] = c->tau_hold[1];
    for (i = 0; i < 5; ++i) Zj[4 + i] = c->y_used[i];
    Zj[9] = (double)c->status;
    Zj[10] = (double)c->saturated;
    c->k += 1;
    /* tipping and loss of contact, checked on the state after the step */
    {
      const mjtNum *R = d->xmat + 9 * L->body;
      double tilt = acos(fmax(-1.0, fmin(1.0, R[8])));
      mjl_normals(L, L->normal);
      if (tilt > L->max_tilt) {
        L->fault_step = j;
        L->fault_value = tilt;
        return MJL_TILT;
      }
      any = mjl_lowest(L);
      L->air_time = any <= MJL_LIFT ? 0.0 : L->air_time + L->dt;
      if (any > MJL_LIFT && L->air_time > L->airborne) {
        L->fault_step = j;
        L->fault_value = L->air_time;
        return MJL_AIRBORNE;
      }
    }
  }
  mjl_measure(L, x, NULL);
  for (i = 0; i < SSMR_N_XC; ++i) x[8 + i] = c->st.xc[i];
  return MJL_OK;
}

/* The measured state x (SSMR_SAMPLED_NX) and the plant rows P (MJL_NP) now, without stepping. */
MJL_EXPORT void mjl_observe(mjl_ctx *L, double *x, double *P) {
  int i;
  mjl_measure(L, x, P);
  for (i = 0; i < SSMR_N_XC; ++i) x[8 + i] = L->c.st.xc[i];
}

/* Where the last fault was found: the step's index in its block, and its value. */
MJL_EXPORT void mjl_fault(const mjl_ctx *L, long *step, double *value) {
  *step = L->fault_step;
  *value = L->fault_value;
}

/* Counters of the firmware step: [instants, left limited, right limited, either, rejected]. */
MJL_EXPORT void mjl_counters(const mjl_ctx *L, long *out) { ssmr_sampled_counters(&L->c, out); }
