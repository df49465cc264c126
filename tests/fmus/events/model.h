/*
 * The model interface of the event test FMUs (tests/fmus/events_build.py).
 *
 * Each model family (ball.c, endstop.c, staircase.c, hysteresis.c, decay.c)
 * implements these functions on a plain-data Model; fmi2.c and fmi3.c wrap
 * one model into the FMI 2.0 or 3.0 model-exchange API.  Every variable is a
 * double r[vr] indexed by its value reference (discrete ones too), so the
 * FMU state is a memcpy of the Model.
 *
 * The wrapper mirrors the event indicators into r[VR_Z + j] (FMI 3.0 names
 * them as variables).  Every model has the parameter nan_after (vr VR_NAN_AFTER, start 1e300):
 * the derivatives are NaN while time > nan_after.
 */
#ifndef EVENTS_MODEL_H
#define EVENTS_MODEL_H

#define NR 24
#define VR_NAN_AFTER 23
#define VR_TIME 18       /* FMI 3.0's independent variable */
#define VR_Z 19          /* the event indicators, as variables, at 19..22 */
#define NXMAX 4
#define NZMAX 4

typedef struct {
    double time;
    double r[NR];
    int next_defined;     /* a time event is scheduled at next_time */
    double next_time;
} Model;

typedef struct {
    int changed;          /* a discrete state changed in this pass: another pass is needed */
    int values_changed;   /* a continuous state was re-initialised */
    int nominals_changed;
    int terminate;
} EventResult;

extern const int NX, NZ;
extern const int NEEDS_COMPLETED_STEP;   /* completedIntegratorStep may request an event */
extern const unsigned X_VR[], DX_VR[];

void model_start(Model *m);                      /* start values (nan_after already set) */
void model_init(Model *m);                       /* at the end of initialisation: first time event */
void model_eval(Model *m);                       /* derivatives and outputs from t, x, u, discrete */
void model_indicators(Model *m, double *z);      /* the NZ event indicators */
void model_event(Model *m, EventResult *e);      /* one pass of the event iteration */
int model_step_event(Model *m);                  /* 1: completedIntegratorStep asks for event mode */

#endif
