/* Bouncing ball: der(h) = v, der(v) = -g + u; indicator h; at h <= 0 with
 * v < 0: h = 0, v = -e v; a rebound slower than v_min comes to rest (final).
 * Keep the value references in sync with events_build.py. */
#include "model.h"

enum { H, V, DH, DV, G, E, U, VMIN, REST };
const int NX = 2, NZ = 1, NEEDS_COMPLETED_STEP = 0;
const unsigned X_VR[] = {H, V}, DX_VR[] = {DH, DV};

void model_start(Model *m) {
    double *r = m->r;
    r[H] = 1.0; r[V] = 0.0; r[G] = 9.81; r[E] = 0.7; r[U] = 0.0; r[VMIN] = 0.5; r[REST] = 0.0;
}
void model_init(Model *m) { m->next_defined = 0; }
void model_eval(Model *m) {
    double *r = m->r;
    if (r[REST] != 0.0) { r[DH] = 0.0; r[DV] = 0.0; }
    else { r[DH] = r[V]; r[DV] = -r[G] + r[U]; }
}
void model_indicators(Model *m, double *z) { z[0] = m->r[REST] != 0.0 ? 1.0 : m->r[H]; }
void model_event(Model *m, EventResult *e) {
    double *r = m->r;
    if (r[REST] == 0.0 && r[H] <= 0.0 && r[V] < 0.0) {
        r[H] = 0.0;
        r[V] = -r[E] * r[V];
        if (r[V] < r[VMIN]) { r[V] = 0.0; r[REST] = 1.0; }
        e->changed = e->values_changed = 1;
    }
}
int model_step_event(Model *m) { (void)m; return 0; }
