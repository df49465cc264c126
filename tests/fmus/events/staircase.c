/* Time events: count += 1 at t = period, 2 period, ... (nextEventTime);
 * der(x) = count, so x is the integral of the staircase.
 * Keep the value references in sync with events_build.py. */
#include "model.h"

enum { X, DX, COUNT, PERIOD };
const int NX = 1, NZ = 0, NEEDS_COMPLETED_STEP = 0;
const unsigned X_VR[] = {X}, DX_VR[] = {DX};

void model_start(Model *m) { m->r[X] = 0.0; m->r[COUNT] = 0.0; m->r[PERIOD] = 0.025; }
void model_init(Model *m) { m->next_defined = 1; m->next_time = m->r[PERIOD]; }
void model_eval(Model *m) { m->r[DX] = m->r[COUNT]; }
void model_indicators(Model *m, double *z) { (void)m; (void)z; }
void model_event(Model *m, EventResult *e) {
    /* the importer sets the time to nextEventTime, up to its rounding */
    if (m->time >= m->next_time - 1e-9) {
        m->r[COUNT] += 1.0;
        m->next_time = (m->r[COUNT] + 1.0) * m->r[PERIOD];
        e->changed = 1;
    }
}
int model_step_event(Model *m) { (void)m; return 0; }
