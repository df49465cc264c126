/* FMI 2.0 model-exchange wrapper of one event test model (see model.h). */
#include <stdio.h>
#include "fmi2Functions.h"
#include "core.h"

typedef struct { Core c; fmi2CallbackFunctions cb; char name[64]; } Inst;

static fmi2Status fail(Inst *s, const char *msg) {
    if (s && s->cb.logger) s->cb.logger(s->cb.componentEnvironment, s->name, fmi2Error, "logStatusError", msg);
    return fmi2Error;
}
#define INST Inst *s = (Inst *)c
#define NEED(cond, msg) do { if (!(cond)) return fail(s, msg); } while (0)

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) {
    (void)c; (void)on; (void)n; (void)cat; return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String res,
                              const fmi2CallbackFunctions *cb, fmi2Boolean vis, fmi2Boolean log) {
    Inst *s;
    (void)guid; (void)res; (void)vis; (void)log;
    if (type != fmi2ModelExchange) return NULL;
    s = calloc(1, sizeof *s);
    if (!s) return NULL;
    if (cb) s->cb = *cb;
    strncpy(s->name, name ? name : "", sizeof s->name - 1);
    core_reset(&s->c);
    return s;
}
void fmi2FreeInstance(fmi2Component c) { free(c); }
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real t0,
                               fmi2Boolean stopDef, fmi2Real t1) {
    INST; (void)tolDef; (void)tol; (void)stopDef; (void)t1;
    s->c.m.time = t0;
    return fmi2OK;
}
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { INST; s->c.mode = M_INIT; return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    INST;
    NEED(s->c.mode == M_INIT, "fmi2ExitInitializationMode outside initialization mode");
    model_init(&s->c.m);
    core_eval(&s->c);
    s->c.mode = M_EVENT;
    return fmi2OK;
}
fmi2Status fmi2Terminate(fmi2Component c) { INST; s->c.mode = M_TERMINATED; return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) { INST; core_reset(&s->c); return fmi2OK; }

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    size_t i; INST;
    core_eval(&s->c);
    for (i = 0; i < n; i++) { NEED(core_vr_ok(vr[i]), "fmi2GetReal: unknown value reference"); v[i] = s->c.m.r[vr[i]]; }
    return fmi2OK;
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    size_t i; INST;
    for (i = 0; i < n; i++) { NEED(core_vr_ok(vr[i]), "fmi2SetReal: unknown value reference"); s->c.m.r[vr[i]] = v[i]; }
    return fmi2OK;
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    INST; (void)vr; (void)v; NEED(n == 0, "fmi2GetInteger: no Integer variables"); return fmi2OK;
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) {
    INST; (void)vr; (void)v; NEED(n == 0, "fmi2SetInteger: no Integer variables"); return fmi2OK;
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) {
    INST; (void)vr; (void)v; NEED(n == 0, "fmi2GetBoolean: no Boolean variables"); return fmi2OK;
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) {
    INST; (void)vr; (void)v; NEED(n == 0, "fmi2SetBoolean: no Boolean variables"); return fmi2OK;
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) {
    INST; (void)vr; (void)v; NEED(n == 0, "fmi2GetString: no String variables"); return fmi2OK;
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) {
    INST; (void)vr; (void)v; NEED(n == 0, "fmi2SetString: no String variables"); return fmi2OK;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *st) {
    INST;
    if (!*st) *st = malloc(sizeof(Core));
    if (!*st) return fail(s, "fmi2GetFMUstate: out of memory");
    memcpy(*st, &s->c, sizeof(Core));
    return fmi2OK;
}
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate st) { INST; memcpy(&s->c, st, sizeof(Core)); return fmi2OK; }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *st) { (void)c; free(*st); *st = NULL; return fmi2OK; }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate st, size_t *size) {
    (void)c; (void)st; *size = sizeof(Core); return fmi2OK;
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate st, fmi2Byte b[], size_t size) {
    INST; NEED(size >= sizeof(Core), "fmi2SerializeFMUstate: buffer too small"); memcpy(b, st, sizeof(Core)); return fmi2OK;
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t size, fmi2FMUstate *st) {
    INST; NEED(size >= sizeof(Core), "fmi2DeSerializeFMUstate: buffer too small");
    if (!*st) *st = malloc(sizeof(Core));
    memcpy(*st, b, sizeof(Core));
    return fmi2OK;
}
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference k[], size_t nk, const fmi2Real dk[], fmi2Real du[]) {
    INST; (void)u; (void)nu; (void)k; (void)nk; (void)dk; (void)du;
    return fail(s, "fmi2GetDirectionalDerivative: not provided");
}

fmi2Status fmi2EnterEventMode(fmi2Component c) {
    INST;
    NEED(s->c.mode == M_CONT || s->c.mode == M_EVENT, "fmi2EnterEventMode outside continuous-time mode");
    s->c.mode = M_EVENT;
    return fmi2OK;
}
fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *info) {
    EventResult e; INST;
    NEED(s->c.mode == M_EVENT, "fmi2NewDiscreteStates outside event mode");
    core_event_pass(&s->c, &e);
    info->newDiscreteStatesNeeded = e.changed;
    info->terminateSimulation = e.terminate;
    info->nominalsOfContinuousStatesChanged = e.nominals_changed;
    info->valuesOfContinuousStatesChanged = e.values_changed;
    info->nextEventTimeDefined = s->c.m.next_defined;
    info->nextEventTime = s->c.m.next_time;
    return fmi2OK;
}
fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) {
    INST; NEED(s->c.mode == M_EVENT, "fmi2EnterContinuousTimeMode outside event mode");
    s->c.mode = M_CONT; return fmi2OK;
}
fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSet, fmi2Boolean *enter, fmi2Boolean *term) {
    INST; (void)noSet;
    NEED(s->c.mode == M_CONT, "fmi2CompletedIntegratorStep outside continuous-time mode");
    core_eval(&s->c);
    *enter = model_step_event(&s->c.m);
    *term = fmi2False;
    return fmi2OK;
}
fmi2Status fmi2SetTime(fmi2Component c, fmi2Real t) { INST; s->c.m.time = t; return fmi2OK; }
fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    int i; INST;
    NEED(s->c.mode == M_CONT, "fmi2SetContinuousStates outside continuous-time mode");
    NEED(nx == (size_t)NX, "fmi2SetContinuousStates: wrong number of states");
    for (i = 0; i < NX; i++) s->c.m.r[X_VR[i]] = x[i];
    return fmi2OK;
}
fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real dx[], size_t nx) {
    int i; INST;
    NEED(nx == (size_t)NX, "fmi2GetDerivatives: wrong number of states");
    core_eval(&s->c);
    for (i = 0; i < NX; i++) dx[i] = s->c.m.r[DX_VR[i]];
    return fmi2OK;
}
fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real z[], size_t nz) {
    INST;
    NEED(nz == (size_t)NZ, "fmi2GetEventIndicators: wrong number of event indicators");
    core_eval(&s->c);
    model_indicators(&s->c.m, z);
    return fmi2OK;
}
fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    int i; INST;
    NEED(nx == (size_t)NX, "fmi2GetContinuousStates: wrong number of states");
    for (i = 0; i < NX; i++) x[i] = s->c.m.r[X_VR[i]];
    return fmi2OK;
}
fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    int i; INST;
    NEED(nx == (size_t)NX, "fmi2GetNominalsOfContinuousStates: wrong number of states");
    for (i = 0; i < NX; i++) x[i] = 1.0;
    return fmi2OK;
}
