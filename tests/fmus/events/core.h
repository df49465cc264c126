/* What fmi2.c and fmi3.c share: the instance, its modes and the calls into
 * the model.  Included once by each wrapper. */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include "model.h"

enum { M_INSTANTIATED, M_INIT, M_EVENT, M_CONT, M_TERMINATED };

typedef struct {
    Model m;
    int mode;
    int first_pass;       /* the next event pass is the first since enterEventMode */
} Core;

static void core_reset(Core *c) {
    memset(&c->m, 0, sizeof c->m);
    c->m.r[VR_NAN_AFTER] = 1e300;
    model_start(&c->m);
    c->mode = M_INSTANTIATED;
}

static void core_eval(Core *c) {
    int i;
    c->m.r[VR_TIME] = c->m.time;
    model_eval(&c->m);
    if (NZ) model_indicators(&c->m, &c->m.r[VR_Z]);
    if (c->m.time > c->m.r[VR_NAN_AFTER])
        for (i = 0; i < NX; i++) c->m.r[DX_VR[i]] = NAN;
}

static int core_vr_ok(unsigned vr) { return vr < NR; }

/* One pass of the event iteration; the flags are those of this pass only, so
 * an importer must OR values_changed over the passes. */
static void core_event_pass(Core *c, EventResult *e) {
    memset(e, 0, sizeof *e);
    model_event(&c->m, e);
    core_eval(c);
}
