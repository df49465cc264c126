/* Step events: a relay oscillator der(x) = s ? -rate : rate whose switch s
 * flips when completedIntegratorStep finds x above hi (s = 0) or below lo
 * (s = 1); no event indicators.  The switching is on the importer's step grid.
 * Keep the value references in sync with events_build.py. */
#include "model.h"

enum { X, DX, S, RATE, HI, LO };
const int NX = 1, NZ = 0, NEEDS_COMPLETED_STEP = 1;
const unsigned X_VR[] = {X}, DX_VR[] = {DX};

void model_start(Model *m) {
    double *r = m->r;
    r[X] = 0.0; r[S] = 0.0; r[RATE] = 1.0; r[HI] = 0.101; r[LO] = -0.101;
}
void model_init(Model *m) { m->next_defined = 0; }
void model_eval(Model *m) { m->r[DX] = m->r[S] != 0.0 ? -m->r[RATE] : m->r[RATE]; }
void model_indicators(Model *m, double *z) { (void)m; (void)z; }
static int wants(Model *m) {
    double *r = m->r;
    return (r[S] == 0.0 && r[X] > r[HI]) || (r[S] != 0.0 && r[X] < r[LO]);
}
void model_event(Model *m, EventResult *e) {
    if (wants(m)) { m->r[S] = m->r[S] != 0.0 ? 0.0 : 1.0; e->changed = 1; }
}
int model_step_event(Model *m) { return wants(m); }
