/* Smooth decay der(x) = -k x, y = 2 x, with nan_after = 0.5 s by default:
 * the derivative is NaN after that (the wrapper does it).  No events.
 * Keep the value references in sync with events_build.py. */
#include "model.h"

enum { X, DX, K, Y };
const int NX = 1, NZ = 0, NEEDS_COMPLETED_STEP = 0;
const unsigned X_VR[] = {X}, DX_VR[] = {DX};

void model_start(Model *m) { m->r[X] = 1.0; m->r[K] = 1.0; m->r[VR_NAN_AFTER] = 0.5; }
void model_init(Model *m) { m->next_defined = 0; }
void model_eval(Model *m) { m->r[DX] = -m->r[K] * m->r[X]; m->r[Y] = 2.0 * m->r[X]; }
void model_indicators(Model *m, double *z) { (void)m; (void)z; }
void model_event(Model *m, EventResult *e) { (void)m; (void)e; }
int model_step_event(Model *m) { (void)m; return 0; }
