/* FMI 3.0 model-exchange wrapper of one event test model (see model.h). */
#include <stdio.h>
#include "fmi3Functions.h"
#include "core.h"

typedef struct { Core c; fmi3InstanceEnvironment env; fmi3LogMessageCallback log; char name[64]; } Inst;

static fmi3Status fail(Inst *s, const char *msg) {
    if (s && s->log) s->log(s->env, fmi3Error, "logStatusError", msg);
    return fmi3Error;
}
#define INST Inst *s = (Inst *)inst
#define NEED(cond, msg) do { if (!(cond)) return fail(s, msg); } while (0)
#define UNSUPPORTED(name) return fail((Inst *)inst, name ": not supported by this test FMU")

const char *fmi3GetVersion(void) { return fmi3Version; }
fmi3Status fmi3SetDebugLogging(fmi3Instance inst, fmi3Boolean on, size_t n, const fmi3String cat[]) {
    (void)inst; (void)on; (void)n; (void)cat; return fmi3OK;
}
fmi3Instance fmi3InstantiateModelExchange(fmi3String name, fmi3String token, fmi3String res, fmi3Boolean vis,
                                          fmi3Boolean logOn, fmi3InstanceEnvironment env, fmi3LogMessageCallback log) {
    Inst *s = calloc(1, sizeof *s);
    (void)token; (void)res; (void)vis; (void)logOn;
    if (!s) return NULL;
    s->env = env; s->log = log;
    strncpy(s->name, name ? name : "", sizeof s->name - 1);
    core_reset(&s->c);
    return s;
}
fmi3Instance fmi3InstantiateCoSimulation(fmi3String a, fmi3String b, fmi3String c, fmi3Boolean d, fmi3Boolean e,
                                         fmi3Boolean f, fmi3Boolean g, const fmi3ValueReference h[], size_t i,
                                         fmi3InstanceEnvironment j, fmi3LogMessageCallback k,
                                         fmi3IntermediateUpdateCallback l) {
    (void)a; (void)b; (void)c; (void)d; (void)e; (void)f; (void)g; (void)h; (void)i; (void)j; (void)k; (void)l;
    return NULL;
}
fmi3Instance fmi3InstantiateScheduledExecution(fmi3String a, fmi3String b, fmi3String c, fmi3Boolean d,
                                               fmi3Boolean e, fmi3InstanceEnvironment f, fmi3LogMessageCallback g,
                                               fmi3ClockUpdateCallback h, fmi3LockPreemptionCallback i,
                                               fmi3UnlockPreemptionCallback j) {
    (void)a; (void)b; (void)c; (void)d; (void)e; (void)f; (void)g; (void)h; (void)i; (void)j;
    return NULL;
}
void fmi3FreeInstance(fmi3Instance inst) { free(inst); }
fmi3Status fmi3EnterInitializationMode(fmi3Instance inst, fmi3Boolean tolDef, fmi3Float64 tol, fmi3Float64 t0,
                                       fmi3Boolean stopDef, fmi3Float64 t1) {
    INST; (void)tolDef; (void)tol; (void)stopDef; (void)t1;
    s->c.m.time = t0; s->c.mode = M_INIT; return fmi3OK;
}
fmi3Status fmi3ExitInitializationMode(fmi3Instance inst) {
    INST;
    NEED(s->c.mode == M_INIT, "fmi3ExitInitializationMode outside initialization mode");
    model_init(&s->c.m);
    core_eval(&s->c);
    s->c.mode = M_EVENT;
    return fmi3OK;
}
fmi3Status fmi3EnterEventMode(fmi3Instance inst) {
    INST;
    NEED(s->c.mode == M_CONT || s->c.mode == M_EVENT, "fmi3EnterEventMode outside continuous-time mode");
    s->c.mode = M_EVENT; return fmi3OK;
}
fmi3Status fmi3Terminate(fmi3Instance inst) { INST; s->c.mode = M_TERMINATED; return fmi3OK; }
fmi3Status fmi3Reset(fmi3Instance inst) { INST; core_reset(&s->c); return fmi3OK; }

fmi3Status fmi3GetFloat64(fmi3Instance inst, const fmi3ValueReference vr[], size_t n, fmi3Float64 v[], size_t nv) {
    size_t i; INST;
    NEED(nv == n, "fmi3GetFloat64: scalar variables only");
    core_eval(&s->c);
    for (i = 0; i < n; i++) { NEED(core_vr_ok(vr[i]), "fmi3GetFloat64: unknown value reference"); v[i] = s->c.m.r[vr[i]]; }
    return fmi3OK;
}
fmi3Status fmi3SetFloat64(fmi3Instance inst, const fmi3ValueReference vr[], size_t n, const fmi3Float64 v[], size_t nv) {
    size_t i; INST;
    NEED(nv == n, "fmi3SetFloat64: scalar variables only");
    for (i = 0; i < n; i++) { NEED(core_vr_ok(vr[i]), "fmi3SetFloat64: unknown value reference"); s->c.m.r[vr[i]] = v[i]; }
    return fmi3OK;
}
#define NO_VARS(NAME, T, CONST) \
    fmi3Status NAME(fmi3Instance inst, const fmi3ValueReference vr[], size_t n, CONST T v[], size_t nv) { \
        (void)vr; (void)v; (void)nv; if (n) UNSUPPORTED(#NAME); return fmi3OK; }
NO_VARS(fmi3GetFloat32, fmi3Float32, ) NO_VARS(fmi3SetFloat32, fmi3Float32, const)
NO_VARS(fmi3GetInt8, fmi3Int8, ) NO_VARS(fmi3SetInt8, fmi3Int8, const)
NO_VARS(fmi3GetUInt8, fmi3UInt8, ) NO_VARS(fmi3SetUInt8, fmi3UInt8, const)
NO_VARS(fmi3GetInt16, fmi3Int16, ) NO_VARS(fmi3SetInt16, fmi3Int16, const)
NO_VARS(fmi3GetUInt16, fmi3UInt16, ) NO_VARS(fmi3SetUInt16, fmi3UInt16, const)
NO_VARS(fmi3GetInt32, fmi3Int32, ) NO_VARS(fmi3SetInt32, fmi3Int32, const)
NO_VARS(fmi3GetUInt32, fmi3UInt32, ) NO_VARS(fmi3SetUInt32, fmi3UInt32, const)
NO_VARS(fmi3GetInt64, fmi3Int64, ) NO_VARS(fmi3SetInt64, fmi3Int64, const)
NO_VARS(fmi3GetUInt64, fmi3UInt64, ) NO_VARS(fmi3SetUInt64, fmi3UInt64, const)
NO_VARS(fmi3GetBoolean, fmi3Boolean, ) NO_VARS(fmi3SetBoolean, fmi3Boolean, const)
NO_VARS(fmi3GetString, fmi3String, ) NO_VARS(fmi3SetString, fmi3String, const)
fmi3Status fmi3GetBinary(fmi3Instance inst, const fmi3ValueReference vr[], size_t n, size_t sz[], fmi3Binary v[], size_t nv) {
    (void)vr; (void)sz; (void)v; (void)nv; if (n) UNSUPPORTED("fmi3GetBinary"); return fmi3OK;
}
fmi3Status fmi3SetBinary(fmi3Instance inst, const fmi3ValueReference vr[], size_t n, const size_t sz[],
                         const fmi3Binary v[], size_t nv) {
    (void)vr; (void)sz; (void)v; (void)nv; if (n) UNSUPPORTED("fmi3SetBinary"); return fmi3OK;
}
fmi3Status fmi3GetClock(fmi3Instance inst, const fmi3ValueReference vr[], size_t n, fmi3Clock v[]) {
    (void)vr; (void)v; if (n) UNSUPPORTED("fmi3GetClock"); return fmi3OK;
}
fmi3Status fmi3SetClock(fmi3Instance inst, const fmi3ValueReference vr[], size_t n, const fmi3Clock v[]) {
    (void)vr; (void)v; if (n) UNSUPPORTED("fmi3SetClock"); return fmi3OK;
}
fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance inst, fmi3ValueReference vr, size_t *n) {
    (void)vr; (void)n; UNSUPPORTED("fmi3GetNumberOfVariableDependencies");
}
fmi3Status fmi3GetVariableDependencies(fmi3Instance inst, fmi3ValueReference a, size_t b[], fmi3ValueReference c[],
                                       size_t d[], fmi3DependencyKind e[], size_t f) {
    (void)a; (void)b; (void)c; (void)d; (void)e; (void)f; UNSUPPORTED("fmi3GetVariableDependencies");
}
fmi3Status fmi3GetFMUState(fmi3Instance inst, fmi3FMUState *st) {
    INST;
    if (!*st) *st = malloc(sizeof(Core));
    if (!*st) return fail(s, "fmi3GetFMUState: out of memory");
    memcpy(*st, &s->c, sizeof(Core));
    return fmi3OK;
}
fmi3Status fmi3SetFMUState(fmi3Instance inst, fmi3FMUState st) { INST; memcpy(&s->c, st, sizeof(Core)); return fmi3OK; }
fmi3Status fmi3FreeFMUState(fmi3Instance inst, fmi3FMUState *st) { (void)inst; free(*st); *st = NULL; return fmi3OK; }
fmi3Status fmi3SerializedFMUStateSize(fmi3Instance inst, fmi3FMUState st, size_t *size) {
    (void)inst; (void)st; *size = sizeof(Core); return fmi3OK;
}
fmi3Status fmi3SerializeFMUState(fmi3Instance inst, fmi3FMUState st, fmi3Byte b[], size_t size) {
    INST; NEED(size >= sizeof(Core), "fmi3SerializeFMUState: buffer too small"); memcpy(b, st, sizeof(Core)); return fmi3OK;
}
fmi3Status fmi3DeserializeFMUState(fmi3Instance inst, const fmi3Byte b[], size_t size, fmi3FMUState *st) {
    INST; NEED(size >= sizeof(Core), "fmi3DeserializeFMUState: buffer too small");
    if (!*st) *st = malloc(sizeof(Core));
    memcpy(*st, b, sizeof(Core));
    return fmi3OK;
}
fmi3Status fmi3GetDirectionalDerivative(fmi3Instance inst, const fmi3ValueReference a[], size_t b,
                                        const fmi3ValueReference c[], size_t d, const fmi3Float64 e[], size_t f,
                                        fmi3Float64 g[], size_t h) {
    (void)a; (void)b; (void)c; (void)d; (void)e; (void)f; (void)g; (void)h; UNSUPPORTED("fmi3GetDirectionalDerivative");
}
fmi3Status fmi3GetAdjointDerivative(fmi3Instance inst, const fmi3ValueReference a[], size_t b,
                                    const fmi3ValueReference c[], size_t d, const fmi3Float64 e[], size_t f,
                                    fmi3Float64 g[], size_t h) {
    (void)a; (void)b; (void)c; (void)d; (void)e; (void)f; (void)g; (void)h; UNSUPPORTED("fmi3GetAdjointDerivative");
}
fmi3Status fmi3EnterConfigurationMode(fmi3Instance inst) { UNSUPPORTED("fmi3EnterConfigurationMode"); }
fmi3Status fmi3ExitConfigurationMode(fmi3Instance inst) { UNSUPPORTED("fmi3ExitConfigurationMode"); }
#define NO_INTERVAL(NAME, T) \
    fmi3Status NAME(fmi3Instance inst, const fmi3ValueReference a[], size_t b, T c[], fmi3IntervalQualifier d[]) { \
        (void)a; (void)b; (void)c; (void)d; UNSUPPORTED(#NAME); }
NO_INTERVAL(fmi3GetIntervalDecimal, fmi3Float64)
fmi3Status fmi3GetIntervalFraction(fmi3Instance inst, const fmi3ValueReference a[], size_t b, fmi3UInt64 c[],
                                   fmi3UInt64 d[], fmi3IntervalQualifier e[]) {
    (void)a; (void)b; (void)c; (void)d; (void)e; UNSUPPORTED("fmi3GetIntervalFraction");
}
fmi3Status fmi3GetShiftDecimal(fmi3Instance inst, const fmi3ValueReference a[], size_t b, fmi3Float64 c[]) {
    (void)a; (void)b; (void)c; UNSUPPORTED("fmi3GetShiftDecimal");
}
fmi3Status fmi3GetShiftFraction(fmi3Instance inst, const fmi3ValueReference a[], size_t b, fmi3UInt64 c[], fmi3UInt64 d[]) {
    (void)a; (void)b; (void)c; (void)d; UNSUPPORTED("fmi3GetShiftFraction");
}
fmi3Status fmi3SetIntervalDecimal(fmi3Instance inst, const fmi3ValueReference a[], size_t b, const fmi3Float64 c[]) {
    (void)a; (void)b; (void)c; UNSUPPORTED("fmi3SetIntervalDecimal");
}
fmi3Status fmi3SetIntervalFraction(fmi3Instance inst, const fmi3ValueReference a[], size_t b, const fmi3UInt64 c[],
                                   const fmi3UInt64 d[]) {
    (void)a; (void)b; (void)c; (void)d; UNSUPPORTED("fmi3SetIntervalFraction");
}
fmi3Status fmi3SetShiftDecimal(fmi3Instance inst, const fmi3ValueReference a[], size_t b, const fmi3Float64 c[]) {
    (void)a; (void)b; (void)c; UNSUPPORTED("fmi3SetShiftDecimal");
}
fmi3Status fmi3SetShiftFraction(fmi3Instance inst, const fmi3ValueReference a[], size_t b, const fmi3UInt64 c[],
                                const fmi3UInt64 d[]) {
    (void)a; (void)b; (void)c; (void)d; UNSUPPORTED("fmi3SetShiftFraction");
}
fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance inst) { UNSUPPORTED("fmi3EvaluateDiscreteStates"); }
fmi3Status fmi3UpdateDiscreteStates(fmi3Instance inst, fmi3Boolean *need, fmi3Boolean *term, fmi3Boolean *nomCh,
                                    fmi3Boolean *valCh, fmi3Boolean *nextDef, fmi3Float64 *next) {
    EventResult e; INST;
    NEED(s->c.mode == M_EVENT, "fmi3UpdateDiscreteStates outside event mode");
    core_event_pass(&s->c, &e);
    *need = e.changed; *term = e.terminate; *nomCh = e.nominals_changed; *valCh = e.values_changed;
    *nextDef = s->c.m.next_defined; *next = s->c.m.next_time;
    return fmi3OK;
}
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance inst) {
    INST; NEED(s->c.mode == M_EVENT, "fmi3EnterContinuousTimeMode outside event mode");
    s->c.mode = M_CONT; return fmi3OK;
}
fmi3Status fmi3CompletedIntegratorStep(fmi3Instance inst, fmi3Boolean noSet, fmi3Boolean *enter, fmi3Boolean *term) {
    INST; (void)noSet;
    NEED(s->c.mode == M_CONT, "fmi3CompletedIntegratorStep outside continuous-time mode");
    core_eval(&s->c);
    *enter = model_step_event(&s->c.m);
    *term = fmi3False;
    return fmi3OK;
}
fmi3Status fmi3SetTime(fmi3Instance inst, fmi3Float64 t) { INST; s->c.m.time = t; return fmi3OK; }
fmi3Status fmi3SetContinuousStates(fmi3Instance inst, const fmi3Float64 x[], size_t nx) {
    int i; INST;
    NEED(s->c.mode == M_CONT, "fmi3SetContinuousStates outside continuous-time mode");
    NEED(nx == (size_t)NX, "fmi3SetContinuousStates: wrong number of states");
    for (i = 0; i < NX; i++) s->c.m.r[X_VR[i]] = x[i];
    return fmi3OK;
}
fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance inst, fmi3Float64 dx[], size_t nx) {
    int i; INST;
    NEED(nx == (size_t)NX, "fmi3GetContinuousStateDerivatives: wrong number of states");
    core_eval(&s->c);
    for (i = 0; i < NX; i++) dx[i] = s->c.m.r[DX_VR[i]];
    return fmi3OK;
}
fmi3Status fmi3GetEventIndicators(fmi3Instance inst, fmi3Float64 z[], size_t nz) {
    INST;
    NEED(nz == (size_t)NZ, "fmi3GetEventIndicators: wrong number of event indicators");
    core_eval(&s->c);
    model_indicators(&s->c.m, z);
    return fmi3OK;
}
fmi3Status fmi3GetContinuousStates(fmi3Instance inst, fmi3Float64 x[], size_t nx) {
    int i; INST;
    NEED(nx == (size_t)NX, "fmi3GetContinuousStates: wrong number of states");
    for (i = 0; i < NX; i++) x[i] = s->c.m.r[X_VR[i]];
    return fmi3OK;
}
fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance inst, fmi3Float64 x[], size_t nx) {
    int i; INST;
    NEED(nx == (size_t)NX, "fmi3GetNominalsOfContinuousStates: wrong number of states");
    for (i = 0; i < NX; i++) x[i] = 1.0;
    return fmi3OK;
}
fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance inst, size_t *nz) { (void)inst; *nz = (size_t)NZ; return fmi3OK; }
fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance inst, size_t *nx) { (void)inst; *nx = (size_t)NX; return fmi3OK; }
fmi3Status fmi3GetOutputDerivatives(fmi3Instance inst, const fmi3ValueReference a[], size_t b, const fmi3Int32 c[],
                                    fmi3Float64 d[], size_t e) {
    (void)a; (void)b; (void)c; (void)d; (void)e; UNSUPPORTED("fmi3GetOutputDerivatives");
}
fmi3Status fmi3EnterStepMode(fmi3Instance inst) { UNSUPPORTED("fmi3EnterStepMode"); }
fmi3Status fmi3DoStep(fmi3Instance inst, fmi3Float64 a, fmi3Float64 b, fmi3Boolean c, fmi3Boolean *d,
                      fmi3Boolean *e, fmi3Boolean *f, fmi3Float64 *g) {
    (void)a; (void)b; (void)c; (void)d; (void)e; (void)f; (void)g; UNSUPPORTED("fmi3DoStep");
}
fmi3Status fmi3ActivateModelPartition(fmi3Instance inst, fmi3ValueReference a, fmi3Float64 b) {
    (void)a; (void)b; UNSUPPORTED("fmi3ActivateModelPartition");
}
