/* The compiled stepping kernel: RK4 samples, one-sample Jacobians and whole
 * closed-loop trials, called straight against an FMU's C functions.
 *
 * The Python layer (ilc/plant/model_exchange.py, ilc/loop/trial.py) is the reference
 * implementation; this file does the same arithmetic in the same order, so
 * tests can compare the two to rounding.  Conventions as in ilc/__init__.py:
 * u(k) is held over [t_k, t_k+1); a trial of N samples records y(0..N).
 *
 * FMI 2.0 and 3.0 differ here only in the Set/GetReal signatures (3.0 passes
 * the number of values again) and in the event calls, selected by `v3`.
 *
 * Events (`events` set): ilc_rk4_sample goes through event_sample, the same
 * algorithm as ilc/plant/events.py (read its docstring): input events at the
 * sample's start, time events as substep ends, state events located by
 * bisection on the RK4 step from the substep's start, step events from
 * completedIntegratorStep, then the event iteration.  `events` 0 is the
 * event-free fast path, unchanged.
 */
#include <math.h>
#include <stdbool.h>
#include <stddef.h>
#include <string.h>

typedef int (*set_time_t)(void *, double);
typedef int (*set_x_t)(void *, const double *, size_t);
typedef int (*get_dx_t)(void *, double *, size_t);
typedef int (*set_real2_t)(void *, const unsigned int *, size_t, const double *);
typedef int (*get_real2_t)(void *, const unsigned int *, size_t, double *);
typedef int (*set_real3_t)(void *, const unsigned int *, size_t, const double *, size_t);
typedef int (*get_real3_t)(void *, const unsigned int *, size_t, double *, size_t);
typedef int (*get_vec_t)(void *, double *, size_t);          /* GetEventIndicators, GetContinuousStates */
typedef int (*inst_only_t)(void *);                          /* EnterEventMode, EnterContinuousTimeMode */
typedef int (*set_state_t)(void *, void *);                  /* SetFMUState */
typedef int (*get_state_t)(void *, void **);                 /* GetFMUState */
typedef struct { int need, term, nom, val, ndef; double next; } fmi2_event_info;
typedef int (*update2_t)(void *, fmi2_event_info *);
typedef int (*update3_t)(void *, bool *, bool *, bool *, bool *, bool *, double *);
typedef int (*completed2_t)(void *, int, int *, int *);
typedef int (*completed3_t)(void *, bool, bool *, bool *);

/* Mirror of ilc.plant.events.EventState: the importer's bookkeeping between events. */
typedef struct {
    int next_defined;
    double next_time;
    long n_events;
    int nominals_changed;
} ilc_event_state;

typedef struct {
    int v3;
    void *inst;
    void *set_time, *set_x, *get_dx, *set_real, *get_real;
    size_t n;
    unsigned int u_vr;
    double u_scale;          /* SI = FMU * scale */
    unsigned int y_vr[2];    /* x, p */
    double y_scale[2];
    size_t nrec;
    const unsigned int *rec_vr;
    const double *rec_scale;
    int substeps;
    double T_a;
    double *work;            /* at least 8 n doubles */
    /* events; see the file's head comment */
    int events;              /* 0: the event-free fast path */
    size_t nz;
    int needs_cis;           /* call completedIntegratorStep after every step */
    void *get_z, *enter_event, *update, *enter_cont, *completed, *get_x, *set_state, *get_state;
    ilc_event_state *ev;
    double *zwork;           /* at least 3 nz doubles */
    double event_tol;        /* state events located to event_tol * the substep */
    int max_iterations, max_events;
} ilc_plant;

typedef struct {
    double K_px, K_pp, sp, u_min, u_max;
} ilc_controller;

/* status codes returned to Python */
enum { ILC_OK = 0, ILC_FMI_ERROR = 1, ILC_NOT_FINITE = 2, ILC_TERMINATE = 3, ILC_NO_CONVERGENCE = 4,
       ILC_CHATTER = 5, ILC_TIME_EVENT_PAST = 6, ILC_NOT_REPRODUCED = 7 };

#define CHECK(call) do { if ((call) > 1) return ILC_FMI_ERROR; } while (0)

static int set_real(const ilc_plant *p, unsigned int vr, double value) {
    if (p->v3) return ((set_real3_t)p->set_real)(p->inst, &vr, 1, &value, 1);
    return ((set_real2_t)p->set_real)(p->inst, &vr, 1, &value);
}

static int get_reals(const ilc_plant *p, const unsigned int *vr, size_t n, double *out) {
    if (p->v3) return ((get_real3_t)p->get_real)(p->inst, vr, n, out, n);
    return ((get_real2_t)p->get_real)(p->inst, vr, n, out);
}

static int deriv(const ilc_plant *p, double t, const double *z, double *dz) {
    CHECK(((set_time_t)p->set_time)(p->inst, t));
    CHECK(((set_x_t)p->set_x)(p->inst, z, p->n));
    CHECK(((get_dx_t)p->get_dx)(p->inst, dz, p->n));
    return ILC_OK;
}

/* ---- events ------------------------------------------------------------- */

static int crossed(const double *a, const double *b, size_t nz) {
    size_t i;
    for (i = 0; i < nz; i++)
        if ((a[i] < 0 && b[i] >= 0) || (a[i] > 0 && b[i] <= 0)) return 1;
    return 0;
}

/* One RK4 step of length dt from (t, z) into out (out must not alias z). */
static int rk4_step(const ilc_plant *p, double t, const double *z, double dt, double *out) {
    size_t n = p->n, i;
    int st;
    double *k1 = p->work, *k2 = k1 + n, *k3 = k2 + n, *k4 = k3 + n, *zs = k4 + n;
    if ((st = deriv(p, t, z, k1))) return st;
    for (i = 0; i < n; i++) zs[i] = z[i] + dt / 2 * k1[i];
    if ((st = deriv(p, t + dt / 2, zs, k2))) return st;
    for (i = 0; i < n; i++) zs[i] = z[i] + dt / 2 * k2[i];
    if ((st = deriv(p, t + dt / 2, zs, k3))) return st;
    for (i = 0; i < n; i++) zs[i] = z[i] + dt * k3[i];
    if ((st = deriv(p, t + dt, zs, k4))) return st;
    for (i = 0; i < n; i++) out[i] = z[i] + dt / 6 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]);
    return ILC_OK;
}

static int indicators(const ilc_plant *p, double t, const double *z, double *zi) {
    CHECK(((set_time_t)p->set_time)(p->inst, t));
    CHECK(((set_x_t)p->set_x)(p->inst, z, p->n));
    CHECK(((get_vec_t)p->get_z)(p->inst, zi, p->nz));
    return ILC_OK;
}

static int completed_step(const ilc_plant *p, double t, const double *z, int *enter) {
    CHECK(((set_time_t)p->set_time)(p->inst, t));
    CHECK(((set_x_t)p->set_x)(p->inst, z, p->n));
    if (p->v3) {
        bool e = false, term = false;
        CHECK(((completed3_t)p->completed)(p->inst, true, &e, &term));
        if (term) return ILC_TERMINATE;
        *enter = e;
    } else {
        int e = 0, term = 0;
        CHECK(((completed2_t)p->completed)(p->inst, 1, &e, &term));
        if (term) return ILC_TERMINATE;
        *enter = e;
    }
    return ILC_OK;
}

/* The event iteration (the FMU in event mode); *values: a pass changed the states. */
static int iterate(const ilc_plant *p, double t, int *values) {
    int k, nominals = 0, ndef = 0;
    double next = 0.0;
    *values = 0;
    for (k = 0; k < p->max_iterations; k++) {
        int need, term, nom, val;
        if (p->v3) {
            bool b[5] = {false, false, false, false, false};
            CHECK(((update3_t)p->update)(p->inst, &b[0], &b[1], &b[2], &b[3], &b[4], &next));
            need = b[0]; term = b[1]; nom = b[2]; val = b[3]; ndef = b[4];
        } else {
            fmi2_event_info info = {0, 0, 0, 0, 0, 0.0};
            CHECK(((update2_t)p->update)(p->inst, &info));
            need = info.need; term = info.term; nom = info.nom; val = info.val; ndef = info.ndef;
            next = info.next;
        }
        *values |= val != 0;
        nominals |= nom != 0;
        if (term) return ILC_TERMINATE;
        if (!need) break;
    }
    if (k == p->max_iterations) return ILC_NO_CONVERGENCE;
    if (ndef && next <= t) return ILC_TIME_EVENT_PAST;
    p->ev->next_defined = ndef != 0;
    p->ev->next_time = ndef ? next : 0.0;
    p->ev->nominals_changed |= nominals;
    return ILC_OK;
}

/* One event at (t, z): event mode, the iteration, back to continuous time; z re-read if changed. */
static int handle(const ilc_plant *p, double t, double *z) {
    int st, values;
    CHECK(((set_time_t)p->set_time)(p->inst, t));
    CHECK(((set_x_t)p->set_x)(p->inst, z, p->n));
    CHECK(((inst_only_t)p->enter_event)(p->inst));
    if ((st = iterate(p, t, &values))) return st;
    CHECK(((inst_only_t)p->enter_cont)(p->inst));
    p->ev->n_events++;
    if (values) CHECK(((get_vec_t)p->get_x)(p->inst, z, p->n));
    return ILC_OK;
}

/* One sample with events, as ilc.plant.events.rk4_sample. */
static int event_sample(const ilc_plant *p, double t0, const double *z0, double u, double *z) {
    size_t n = p->n, nz = p->nz, i;
    int m = p->substeps, s, st, events = 0;
    double h = p->T_a / m, tol = p->event_tol * h, t_end = t0 + p->T_a;
    double *zi = p->zwork, *zi1 = zi + nz, *zm = zi1 + nz;
    double *z1 = p->work + 6 * n, *zb = p->work + 7 * n;
    ilc_event_state *ev = p->ev;
    if (z != z0) memcpy(z, z0, n * sizeof(double));
    if (nz && (st = indicators(p, t0, z, zm))) return st;
    CHECK(set_real(p, p->u_vr, u / p->u_scale));
    if (nz) {
        if ((st = indicators(p, t0, z, zi))) return st;
        if (crossed(zm, zi, nz)) {  /* the input moved an indicator across zero: an input event */
            if ((st = handle(p, t0, z))) return st;
            if ((st = indicators(p, t0, z, zi))) return st;
            events++;
        }
    }
    for (s = 0; s < m; s++) {
        double ts = t0 + s * h;
        double te = s == m - 1 ? t_end : t0 + (s + 1) * h;
        for (;;) {
            int time_event = ev->next_defined && ev->next_time <= te + tol, step_event = 0;
            double tt = (!time_event || ev->next_time >= te - tol) ? te
                        : (ev->next_time > ts ? ev->next_time : ts);
            /* a whole substep takes exactly h, as the event-free path does (bit for bit) */
            double dt = (tt == te && ts == t0 + s * h) ? h : tt - ts;
            if (tt > ts) { if ((st = rk4_step(p, ts, z, dt, z1))) return st; }
            else memcpy(z1, z, n * sizeof(double));
            if (nz) {
                if ((st = indicators(p, tt, z1, zi1))) return st;
                if (crossed(zi, zi1, nz)) {
                    double lo = ts, hi = tt;
                    while (hi - lo > tol) {
                        double mid = 0.5 * (lo + hi);
                        if (mid <= lo || mid >= hi) break;  /* at the resolution of the time */
                        if ((st = rk4_step(p, ts, z, mid - ts, zb))) return st;
                        if ((st = indicators(p, mid, zb, zm))) return st;
                        if (crossed(zi, zm, nz)) hi = mid; else lo = mid;
                    }
                    if ((st = rk4_step(p, ts, z, hi - ts, zb))) return st;
                    memcpy(z, zb, n * sizeof(double));
                    if ((st = handle(p, hi, z))) return st;
                    if ((st = indicators(p, hi, z, zi))) return st;
                    ts = hi;
                    if (++events > p->max_events) return ILC_CHATTER;
                    continue;
                }
                memcpy(zi, zi1, nz * sizeof(double));
            }
            memcpy(z, z1, n * sizeof(double));
            ts = tt;
            if (p->needs_cis && (st = completed_step(p, ts, z, &step_event))) return st;
            if (time_event || step_event) {
                if ((st = handle(p, ts, z))) return st;
                if (nz && (st = indicators(p, ts, z, zi))) return st;
                if (++events > p->max_events) return ILC_CHATTER;
            }
            if (tt >= te) break;
        }
    }
    for (i = 0; i < n; i++) if (!isfinite(z[i])) return ILC_NOT_FINITE;
    return ILC_OK;
}

/* One sample of `substeps` classical RK4 steps with u (SI) held. */
int ilc_rk4_sample(const ilc_plant *p, double t, const double *z0, double u, double *z) {
    size_t n = p->n, i;
    int m = p->substeps, s, st;
    double h = p->T_a / m;
    double *k1 = p->work, *k2 = k1 + n, *k3 = k2 + n, *k4 = k3 + n, *zs = k4 + n;
    if (p->events) return event_sample(p, t, z0, u, z);
    CHECK(set_real(p, p->u_vr, u / p->u_scale));
    if (z != z0) memcpy(z, z0, n * sizeof(double));
    for (s = 0; s < m; s++) {
        double ti = t + s * h;
        if ((st = deriv(p, ti, z, k1))) return st;
        for (i = 0; i < n; i++) zs[i] = z[i] + h / 2 * k1[i];
        if ((st = deriv(p, ti + h / 2, zs, k2))) return st;
        for (i = 0; i < n; i++) zs[i] = z[i] + h / 2 * k2[i];
        if ((st = deriv(p, ti + h / 2, zs, k3))) return st;
        for (i = 0; i < n; i++) zs[i] = z[i] + h * k3[i];
        if ((st = deriv(p, ti + h, zs, k4))) return st;
        for (i = 0; i < n; i++) z[i] = z[i] + h / 6 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]);
    }
    for (i = 0; i < n; i++) if (!isfinite(z[i])) return ILC_NOT_FINITE;
    return ILC_OK;
}

/* Restore the FMU state `snap` and its event bookkeeping (no-op without a snapshot). */
static int restore(const ilc_plant *p, void *snap, const ilc_event_state *snap_ev) {
    if (!snap) return ILC_OK;
    CHECK(((set_state_t)p->set_state)(p->inst, snap));
    *p->ev = *snap_ev;
    return ILC_OK;
}

/* Finite-perturbation Jacobians of the sample map: Fz (n x n, row-major) and Fu (n).
 * `zp` is scratch of 2 n doubles.  With events, `snap`/`snap_ev` is the full state
 * at t, restored before every perturbed sample (NULL: none).  `f0_known` (forward
 * differences without events; NULL: computed here) is the unperturbed sample F(z, u)
 * as this plant's ilc_nominal computed it: the same map of the same inputs, so the
 * same bits, one of the n + 2 samples saved. */
int ilc_sample_jacobian(const ilc_plant *p, double t, const double *z, double u,
                        const double *dz, double du, int central,
                        double *Fz, double *Fu, double *zp, void *snap, const ilc_event_state *snap_ev,
                        const double *f0_known) {
    size_t n = p->n, i, r;
    int st;
    double *zq = zp + n;
    double *f0 = p->work + 5 * n;  /* the 6th block of work is free during this call */
    if (!central && f0_known && !snap) memcpy(f0, f0_known, n * sizeof(double));
    else if (!central && ((st = restore(p, snap, snap_ev)) || (st = ilc_rk4_sample(p, t, z, u, f0)))) return st;
    for (i = 0; i <= n; i++) {
        double d = i < n ? dz[i] : du;
        double up = u, um = u;
        memcpy(zp, z, n * sizeof(double));
        if (i < n) zp[i] += d; else up += d;
        if ((st = restore(p, snap, snap_ev)) || (st = ilc_rk4_sample(p, t, zp, up, zp))) return st;
        if (central) {
            memcpy(zq, z, n * sizeof(double));
            if (i < n) zq[i] -= d; else um -= d;
            if ((st = restore(p, snap, snap_ev)) || (st = ilc_rk4_sample(p, t, zq, um, zq))) return st;
        }
        for (r = 0; r < n; r++) {
            double v = central ? (zp[r] - zq[r]) / (2 * d) : (zp[r] - f0[r]) / d;
            if (i < n) Fz[r * n + i] = v; else Fu[r] = v;
        }
    }
    return ILC_OK;
}

static int measure(const ilc_plant *p, double t, const double *z, double *y, double *rec) {
    size_t i;
    CHECK(((set_time_t)p->set_time)(p->inst, t));
    CHECK(((set_x_t)p->set_x)(p->inst, z, p->n));
    CHECK(get_reals(p, p->y_vr, 2, y));
    y[0] *= p->y_scale[0]; y[1] *= p->y_scale[1];
    if (p->nrec && rec) {
        CHECK(get_reals(p, p->rec_vr, p->nrec, rec));
        for (i = 0; i < p->nrec; i++) rec[i] *= p->rec_scale[i];
    }
    return ILC_OK;
}

/* A whole closed-loop trial, as ilc.loop.trial.run_trial does it (see there).
 * Outputs are pre-filled with NaN by the caller; on failure *k_end is the sample
 * where it happened and the status says why.  `noise` is (N+1) x 2 or NULL. */
int ilc_trial(const ilc_plant *p, const ilc_controller *c, size_t N, const double *t,
              const double *w_x, const double *w_p, const double *u_ff, const double *noise,
              long force_switch, double *z,
              double *x, double *pr, double *xt, double *pt, double *rec,
              double *u_r, double *u, long *k_switch, long *k_end, double *Z) {
    /* Z (may be NULL): the states z(0..N), (N+1) x n, as ilc_nominal integrates them from z(0)
     * with the applied u (the same ilc_rk4_sample of the same inputs) */
    size_t k;
    int mode = 0, st;
    double y[2];
    *k_switch = -1;
    *k_end = (long)N;
    if (Z) memcpy(Z, z, p->n * sizeof(double));
    for (k = 0; k <= N; k++) {
        if ((st = measure(p, t[k], z, y, rec + k * p->nrec))) { *k_end = (long)k; return st; }
        if (!isfinite(y[0]) || !isfinite(y[1])) { *k_end = (long)k; return ILC_NOT_FINITE; }
        xt[k] = y[0]; pt[k] = y[1];
        if (noise) { y[0] += noise[2 * k]; y[1] += noise[2 * k + 1]; }
        x[k] = y[0]; pr[k] = y[1];
        if (k == N) break;
        if (mode == 0 && (force_switch >= 0 ? (long)k == force_switch : y[1] >= c->sp)) {
            mode = 1;
            *k_switch = (long)k;
        }
        u_r[k] = mode == 0 ? c->K_px * (w_x[k] - y[0]) : c->K_pp * (w_p[k] - y[1]);
        {
            double v = u_ff[k] + u_r[k];
            u[k] = v < c->u_min ? c->u_min : (v > c->u_max ? c->u_max : v);
        }
        if ((st = ilc_rk4_sample(p, t[k], z, u[k], z))) { *k_end = (long)k; return st; }
        if (Z) memcpy(Z + (k + 1) * p->n, z, p->n * sizeof(double));
    }
    return ILC_OK;
}

/* The nominal states of a trial: z(0) = z0, z(k+1) = F(z(k), u(k)); Z is (N+1) x n. */
int ilc_nominal(const ilc_plant *p, size_t N, const double *t, const double *z0, const double *u,
                double *Z) {
    size_t k, n = p->n;
    int st;
    memcpy(Z, z0, n * sizeof(double));
    for (k = 0; k < N; k++)
        if ((st = ilc_rk4_sample(p, t[k], Z + k * n, u[k], Z + (k + 1) * n))) return st;
    return ILC_OK;
}

/* Per-sample Jacobians along nominal states Z (as ilc.learning.linearise does it sample by
 * sample): A (N x n x n), B (N x n) of the sample map, C (N+1 x 2 x n) of the
 * outputs [x, p], by forward or central differences of sizes dz, du.
 * `nominal` (not rolling): Z is this plant's ilc_nominal of u, so Z(k+1) is the
 * unperturbed sample of each forward difference (ilc_sample_jacobian's f0_known).
 * `scratch` holds 3 n + 4 doubles.
 * `rolling` (FMUs with events): one forward pass from the nominal's full state at t[0]
 * (the FMU's state now), re-simulating each nominal sample after its perturbed ones,
 * which must reproduce Z bit for bit; the full state of the current sample is kept in
 * *slot (an FMU state, allocated on first use, freed by the caller; slot NULL: the FMU
 * cannot save its state and the caller watches for step events). */
int ilc_jacobians(const ilc_plant *p, size_t N, const double *t, const double *Z, const double *u,
                  const double *dz, double du, int central,
                  double *A, double *B, double *C, double *scratch, int rolling, void **slot, int nominal) {
    size_t k, i, n = p->n;
    int st;
    double *zp = scratch, *y0 = scratch + 2 * n, *y1 = y0 + 2, *znext = y1 + 2;
    ilc_event_state ev_k;
    for (k = 0; k <= N; k++) {
        const double *z = Z + k * n;
        double *Ck = C + k * 2 * n;
        /* with events (rolling): the FMU is at the nominal's full state of sample k; keep it */
        if (rolling) {
            if (slot) CHECK(((get_state_t)p->get_state)(p->inst, slot));
            ev_k = *p->ev;
        }
        memcpy(zp, z, n * sizeof(double));
        if (!central && (st = measure(p, t[k], zp, y0, NULL))) return st;
        for (i = 0; i < n; i++) {
            double d = dz[i], yp[2];
            zp[i] = z[i] + d;
            if ((st = measure(p, t[k], zp, yp, NULL))) return st;
            if (central) {
                zp[i] = z[i] - d;
                if ((st = measure(p, t[k], zp, y1, NULL))) return st;
                Ck[i] = (yp[0] - y1[0]) / (2 * d); Ck[n + i] = (yp[1] - y1[1]) / (2 * d);
            } else {
                Ck[i] = (yp[0] - y0[0]) / d; Ck[n + i] = (yp[1] - y0[1]) / d;
            }
            zp[i] = z[i];
        }
        if (k == N) break;
        if ((st = ilc_sample_jacobian(p, t[k], z, u[k], dz, du, central, A + k * n * n, B + k * n, zp,
                                      rolling && slot ? *slot : NULL, rolling ? &ev_k : NULL,
                                      nominal && !rolling ? Z + (k + 1) * n : NULL))) return st;
        if (rolling) {  /* back to sample k, and on to k + 1 along the nominal, which must reproduce Z */
            if (slot && (st = restore(p, *slot, &ev_k))) return st;
            *p->ev = ev_k;
            if ((st = ilc_rk4_sample(p, t[k], z, u[k], znext))) return st;
            if (memcmp(znext, Z + (k + 1) * n, n * sizeof(double))) return ILC_NOT_REPRODUCED;
        }
    }
    return ILC_OK;
}
