/* The compiled stepping kernel: RK4 samples, one-sample Jacobians and whole
 * closed-loop trials, called straight against an FMU's C functions.
 *
 * The Python layer (ilc/plant.py, ilc/trial.py) is the reference
 * implementation; this file does the same arithmetic in the same order, so
 * tests can compare the two to rounding.  Conventions as in ilc/__init__.py:
 * u(k) is held over [t_k, t_k+1); a trial of N samples records y(0..N).
 *
 * FMI 2.0 and 3.0 differ here only in the Set/GetReal signatures (3.0 passes
 * the number of values again), selected by `v3`.
 */
#include <math.h>
#include <stddef.h>
#include <string.h>

typedef int (*set_time_t)(void *, double);
typedef int (*set_x_t)(void *, const double *, size_t);
typedef int (*get_dx_t)(void *, double *, size_t);
typedef int (*set_real2_t)(void *, const unsigned int *, size_t, const double *);
typedef int (*get_real2_t)(void *, const unsigned int *, size_t, double *);
typedef int (*set_real3_t)(void *, const unsigned int *, size_t, const double *, size_t);
typedef int (*get_real3_t)(void *, const unsigned int *, size_t, double *, size_t);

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
    double *work;            /* at least 6 n doubles */
} ilc_plant;

typedef struct {
    double K_px, K_pp, sp, u_min, u_max;
} ilc_controller;

/* status codes returned to Python */
enum { ILC_OK = 0, ILC_FMI_ERROR = 1, ILC_NOT_FINITE = 2 };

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

/* One sample of `substeps` classical RK4 steps with u (SI) held. */
int ilc_rk4_sample(const ilc_plant *p, double t, const double *z0, double u, double *z) {
    size_t n = p->n, i;
    int m = p->substeps, s, st;
    double h = p->T_a / m;
    double *k1 = p->work, *k2 = k1 + n, *k3 = k2 + n, *k4 = k3 + n, *zs = k4 + n;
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

/* Finite-perturbation Jacobians of the sample map: Fz (n x n, row-major) and Fu (n).
 * `zp` is scratch of 2 n doubles. */
int ilc_sample_jacobian(const ilc_plant *p, double t, const double *z, double u,
                        const double *dz, double du, int central,
                        double *Fz, double *Fu, double *zp) {
    size_t n = p->n, i, r;
    int st;
    double *zq = zp + n;
    double *f0 = p->work + 5 * n;  /* the 6th block of work is free during this call */
    if (!central && (st = ilc_rk4_sample(p, t, z, u, f0))) return st;
    for (i = 0; i <= n; i++) {
        double d = i < n ? dz[i] : du;
        double up = u, um = u;
        memcpy(zp, z, n * sizeof(double));
        if (i < n) zp[i] += d; else up += d;
        if ((st = ilc_rk4_sample(p, t, zp, up, zp))) return st;
        if (central) {
            memcpy(zq, z, n * sizeof(double));
            if (i < n) zq[i] -= d; else um -= d;
            if ((st = ilc_rk4_sample(p, t, zq, um, zq))) return st;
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

/* A whole closed-loop trial, as ilc.trial.run_trial does it (see there).
 * Outputs are pre-filled with NaN by the caller; on failure *k_end is the sample
 * where it happened and the status says why.  `noise` is (N+1) x 2 or NULL. */
int ilc_trial(const ilc_plant *p, const ilc_controller *c, size_t N, const double *t,
              const double *w_x, const double *w_p, const double *u_ff, const double *noise,
              long force_switch, double *z,
              double *x, double *pr, double *xt, double *pt, double *rec,
              double *u_r, double *u, long *k_switch, long *k_end) {
    size_t k;
    int mode = 0, st;
    double y[2];
    *k_switch = -1;
    *k_end = (long)N;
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

/* Per-sample Jacobians along nominal states Z (as ilc.linearise does it sample by
 * sample): A (N x n x n), B (N x n) of the sample map, C (N+1 x 2 x n) of the
 * outputs [x, p], by forward or central differences of sizes dz, du.
 * `scratch` holds 2 n + 4 doubles. */
int ilc_jacobians(const ilc_plant *p, size_t N, const double *t, const double *Z, const double *u,
                  const double *dz, double du, int central,
                  double *A, double *B, double *C, double *scratch) {
    size_t k, i, n = p->n;
    int st;
    double *zp = scratch, *y0 = scratch + 2 * n, *y1 = y0 + 2;
    for (k = 0; k <= N; k++) {
        const double *z = Z + k * n;
        double *Ck = C + k * 2 * n;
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
        if ((st = ilc_sample_jacobian(p, t[k], z, u[k], dz, du, central,
                                      A + k * n * n, B + k * n, zp))) return st;
    }
    return ILC_OK;
}
