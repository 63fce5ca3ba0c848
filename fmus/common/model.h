/* The interface between a plant's equations (model.c) and the shared FMI glue
 * (fmi2_glue.c for FMI 2.0, fmi3_glue.c for FMI 3.0; the same model.c builds
 * with either).
 *
 * A plant is its variable table (model.toml, turned into vars.h by the
 * builder) and its equations: model.c defines model_outputs(), may define
 * model_step() when it needs the communication time (has_step = true), and a
 * plant with continuous states (state = true in its table) defines
 * model_derivatives(). Everything else, every fmi* entry point included, lives
 * in the glue. */
#ifndef NESC_MODEL_H
#define NESC_MODEL_H

#include <stddef.h>
#include "vars.h" /* generated: VR_<name>, NR, NX, START_VALUES, build constants */

/* The status codes of both standards (fmi2Status and fmi3Status have these values). */
typedef enum { MODEL_OK = 0, MODEL_WARNING = 1, MODEL_DISCARD = 2, MODEL_ERROR = 3, MODEL_FATAL = 4 } ModelStatus;

typedef struct {
    double r[NR > 0 ? NR : 1];            /* every Real, indexed by value reference */
    const void *cb;                        /* the importer's callbacks (FMI 2) or logger (FMI 3) */
    void *env;                             /* the importer's instance environment (FMI 3) */
    char *instance_name;
    int logging_on;
    int state;                             /* one of the MODEL_STATE_* below */
    int me;                                /* instantiated for model exchange */
    int terminate;                         /* the model asks the importer to end the simulation */
    double time;
} Model;

enum { MODEL_STATE_INSTANTIATED, MODEL_STATE_INIT, MODEL_STATE_STEPPING, MODEL_STATE_EVENT,
       MODEL_STATE_TERMINATED, MODEL_STATE_ERROR };

/* The value of variable `name` of model instance `m`. */
#define V(name) (m->r[VR_##name])
/* Element i (0-based) of an array variable declared with count = ... */
#define VA(name, i) (m->r[VR_##name##_1 + (i)])

/* Outputs from the current states, inputs and parameters. */
void model_outputs(Model *m);

/* Derivatives of the continuous states (plants with NX > 0). */
void model_derivatives(Model *m);

/* One communication step [t, t + h] of co-simulation. The default (when the
 * model does not define MODEL_HAS_STEP) integrates the continuous states, if
 * any, with fixed-step RK4 (sub-steps of at most CS_MAX_SUBSTEP s, or of the
 * plant's own CS_SUBSTEP(m), model.toml's substep, when it declares one), then calls
 * model_outputs. A model may set m->terminate and return MODEL_DISCARD to
 * ask the importer to end the simulation. */
ModelStatus model_step(Model *m, double t, double h);

/* Log through the importer's callback (printf-style). */
void model_log(Model *m, ModelStatus status, const char *category, const char *fmt, ...);

#endif
