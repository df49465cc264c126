/* A mass driven through a force lag against a hard end stop:
 *     der(x) = v,  m der(v) = F - c v,  tau der(F) = u - F,  p = F / area
 * Indicator 0 (free): x_stop - x; at x >= x_stop: x = x_stop, v = 0 (plastic
 * impact), and the mass sticks while F > 0.  Indicator 1 (stuck): F; when F
 * falls to <= 0 the mass is released.  While stuck der(x) = der(v) = 0.
 * Keep the value references in sync with events_build.py. */
#include "model.h"

enum { X, V, F, DX, DV, DF, U, M, C, TAU, XSTOP, AREA, P, FC, STUCK };
const int NX = 3, NZ = 2, NEEDS_COMPLETED_STEP = 0;
const unsigned X_VR[] = {X, V, F}, DX_VR[] = {DX, DV, DF};

void model_start(Model *m) {
    double *r = m->r;
    r[X] = 0.0; r[V] = 0.0; r[F] = 0.0; r[U] = 0.0; r[M] = 1.0; r[C] = 10.0; r[TAU] = 0.05;
    r[XSTOP] = 0.05; r[AREA] = 1e-3; r[STUCK] = 0.0;
}
void model_init(Model *m) { m->next_defined = 0; }
void model_eval(Model *m) {
    double *r = m->r;
    int stuck = r[STUCK] != 0.0;
    r[DX] = stuck ? 0.0 : r[V];
    r[DV] = stuck ? 0.0 : (r[F] - r[C] * r[V]) / r[M];
    r[DF] = (r[U] - r[F]) / r[TAU];
    r[P] = r[F] / r[AREA];
    r[FC] = stuck ? r[F] : 0.0;
}
void model_indicators(Model *m, double *z) {
    int stuck = m->r[STUCK] != 0.0;
    z[0] = stuck ? 1.0 : m->r[XSTOP] - m->r[X];
    z[1] = stuck ? m->r[F] : 1.0;
}
void model_event(Model *m, EventResult *e) {
    double *r = m->r;
    /* moving into the stop, or past it (not: resting against it just after a release) */
    if (r[STUCK] == 0.0 && r[X] >= r[XSTOP] && (r[V] > 0.0 || r[X] > r[XSTOP])) {
        r[X] = r[XSTOP]; r[V] = 0.0;
        if (r[F] > 0.0) r[STUCK] = 1.0;
        e->changed = e->values_changed = 1;
    } else if (r[STUCK] != 0.0 && r[F] <= 0.0) {
        r[STUCK] = 0.0;
        e->changed = 1;
    }
}
int model_step_event(Model *m) { (void)m; return 0; }
