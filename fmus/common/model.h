/* The interface between a plant's equations (model.c) and the shared FMI 2.0
 * co-simulation glue (fmi2_glue.c).
 *
 * A plant is its variable table (model.toml, turned into vars.h by the
 * builder) and its equations: model.c defines model_outputs(), and may define
 * model_step() when it needs the communication time (define MODEL_HAS_STEP).
 * Everything else, every fmi2* entry point included, lives in fmi2_glue.c. */
#ifndef NESC_MODEL_H
#define NESC_MODEL_H

#include <stddef.h>
#include "fmi2Functions.h"
#include "vars.h" /* generated: VR_<name>, NR, START_VALUES, build constants */

typedef struct {
    double r[NR > 0 ? NR : 1];            /* every Real, indexed by value reference */
    const fmi2CallbackFunctions *cb;
    char *instance_name;
    int logging_on;
    int state;                             /* one of the MODEL_STATE_* below */
    double time;
} Model;

enum { MODEL_STATE_INSTANTIATED, MODEL_STATE_INIT, MODEL_STATE_STEPPING,
       MODEL_STATE_TERMINATED, MODEL_STATE_ERROR };

/* The value of variable `name` of model instance `m`. */
#define V(name) (m->r[VR_##name])
/* Element i (0-based) of an array variable declared with count = ... */
#define VA(name, i) (m->r[VR_##name##_1 + (i)])

/* Outputs from the current inputs and parameters (a static plant). */
void model_outputs(Model *m);

/* One communication step [t, t + h]; returns an fmi2Status. The default
 * (when the model does not define MODEL_HAS_STEP) calls model_outputs. */
fmi2Status model_step(Model *m, double t, double h);

/* Log through the importer's callback (printf-style). */
void model_log(Model *m, fmi2Status status, const char *category, const char *fmt, ...);

#endif
