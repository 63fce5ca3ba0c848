/* FMI 2.0 boilerplate (co-simulation and model exchange), written once and
 * shared by every plant.
 *
 * Every fmi2* entry point exists (importers such as fmpy bind all of them when
 * they load the library); features a plant has no use for (FMU state,
 * serialized FMU states, directional derivatives, strings, integers, booleans) answer fmi2Error with a
 * logged reason. Only Real variables exist, addressed by value reference. */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"
#include "model.h"
#include "model_common.c"


void model_log(Model *m, ModelStatus status, const char *category, const char *fmt, ...) {
    char buf[1024];
    va_list ap;
    const fmi2CallbackFunctions *cb = m ? (const fmi2CallbackFunctions *)m->cb : NULL;
    if (!cb || !cb->logger) return;
    if (!m->logging_on && status == MODEL_OK) return;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    /* the importer formats the message with printf rules: pass the text as an argument */
    cb->logger(cb->componentEnvironment, m->instance_name, (fmi2Status)status, category, "%s", buf);
}

#define M ((Model *)c)
#define REQUIRE(cond, ...) do { if (!(cond)) { model_log(M, MODEL_ERROR, "logStatusError", __VA_ARGS__); return fmi2Error; } } while (0)
#define UNSUPPORTED(fname) do { if (c) model_log(M, MODEL_ERROR, "logStatusError", fname " is not supported by " MODEL_IDENTIFIER); return fmi2Error; } while (0)

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories, const fmi2String categories[]) {
    (void)nCategories; (void)categories;
    if (!c) return fmi2Error;
    M->logging_on = loggingOn;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    Model *m;
    (void)fmuResourceLocation; (void)visible;
    if (!functions || !functions->logger) return NULL;
    if (!instanceName) instanceName = MODEL_IDENTIFIER;
    if (fmuType != fmi2CoSimulation && fmuType != fmi2ModelExchange) {
        functions->logger(functions->componentEnvironment, instanceName, fmi2Error, "logStatusError",
                          "unknown fmuType %d", (int)fmuType);
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, MODEL_GUID) != 0) {
        functions->logger(functions->componentEnvironment, instanceName, fmi2Error, "logStatusError",
                          "wrong GUID %s, expected " MODEL_GUID, fmuGUID ? fmuGUID : "(null)");
        return NULL;
    }
    m = model_new(instanceName, functions, NULL, fmuType == fmi2ModelExchange, loggingOn);
    return m;
}

void fmi2FreeInstance(fmi2Component c) { model_free(M); }

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    if (!c) return fmi2Error;
    M->time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    if (!c) return fmi2Error;
    REQUIRE(M->state == MODEL_STATE_INSTANTIATED, "fmi2EnterInitializationMode called in the wrong state");
    M->state = MODEL_STATE_INIT;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    if (!c) return fmi2Error;
    REQUIRE(M->state == MODEL_STATE_INIT, "fmi2ExitInitializationMode called in the wrong state");
    init_states(M);
    model_outputs(M);
    M->state = M->me ? MODEL_STATE_EVENT : MODEL_STATE_STEPPING;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    if (!c) return fmi2Error;
    M->state = MODEL_STATE_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    if (!c) return fmi2Error;
    model_reset(M);
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    size_t i;
    if (!c) return fmi2Error;
    if (M->me && M->state != MODEL_STATE_INSTANTIATED) model_outputs(M); /* from the states and inputs set */
    for (i = 0; i < nvr; i++) {
        REQUIRE(vr[i] < NR, "fmi2GetReal: unknown value reference %u", vr[i]);
        value[i] = M->r[vr[i]];
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    size_t i;
    if (!c) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        REQUIRE(vr[i] < NR, "fmi2SetReal: unknown value reference %u", vr[i]);
        REQUIRE(causality[vr[i]] == CAUS_INPUT || causality[vr[i]] == CAUS_PARAMETER,
                "fmi2SetReal: variable with value reference %u is not an input or a parameter", vr[i]);
        REQUIRE(causality[vr[i]] != CAUS_PARAMETER || M->state != MODEL_STATE_STEPPING,
                "fmi2SetReal: parameter with value reference %u is fixed after initialization", vr[i]);
        M->r[vr[i]] = value[i];
    }
    return fmi2OK;
}

#define NO_VARIABLES_OF_TYPE(fname, T)                                                   \
    fmi2Status fname(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, T value[]) { \
        (void)vr; (void)value;                                                           \
        if (!c) return fmi2Error;                                                        \
        REQUIRE(nvr == 0, #fname ": " MODEL_IDENTIFIER " has no variables of this type"); \
        return fmi2OK;                                                                   \
    }
NO_VARIABLES_OF_TYPE(fmi2GetInteger, fmi2Integer)
NO_VARIABLES_OF_TYPE(fmi2GetBoolean, fmi2Boolean)
NO_VARIABLES_OF_TYPE(fmi2GetString, fmi2String)
NO_VARIABLES_OF_TYPE(fmi2SetInteger, const fmi2Integer)
NO_VARIABLES_OF_TYPE(fmi2SetBoolean, const fmi2Boolean)
NO_VARIABLES_OF_TYPE(fmi2SetString, const fmi2String)

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) {
    if (!c || !s) return fmi2Error;
    REQUIRE((*s = (fmi2FMUstate)model_snapshot(M, (ModelSnapshot *)*s)) != NULL, "fmi2GetFMUstate: out of memory");
    return fmi2OK;
}
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) {
    if (!c) return fmi2Error;
    REQUIRE(s != NULL, "fmi2SetFMUstate: no FMU state given");
    model_restore(M, (const ModelSnapshot *)s);
    return fmi2OK;
}
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) {
    if (!c || !s) return fmi2Error;
    free(*s);
    *s = NULL;
    return fmi2OK;
}
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) { (void)s; (void)n; UNSUPPORTED("fmi2SerializedFMUstateSize"); }
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) { (void)s; (void)b; (void)n; UNSUPPORTED("fmi2SerializeFMUstate"); }
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s) { (void)s; (void)b; (void)n; UNSUPPORTED("fmi2DeSerializeFMUstate"); }
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu, const fmi2ValueReference z[], size_t nz, const fmi2Real du[], fmi2Real dz[]) {
    (void)u; (void)nu; (void)z; (void)nz; (void)du; (void)dz; UNSUPPORTED("fmi2GetDirectionalDerivative");
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value; UNSUPPORTED("fmi2SetRealInputDerivatives");
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer order[], fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value; UNSUPPORTED("fmi2GetRealOutputDerivatives");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    fmi2Status status;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!c) return fmi2Error;
    REQUIRE(!M->me && M->state == MODEL_STATE_STEPPING, "fmi2DoStep called outside step mode");
    REQUIRE(h >= 0.0, "fmi2DoStep: negative step size %g", h);
    status = (fmi2Status)model_step(M, t, h);
    if (status == fmi2OK || status == fmi2Warning) M->time = t + h;
    else if (status >= fmi2Error) M->state = MODEL_STATE_ERROR;
    return status;
}

fmi2Status fmi2CancelStep(fmi2Component c) { UNSUPPORTED("fmi2CancelStep"); }

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)s; (void)value; UNSUPPORTED("fmi2GetStatus");
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    if (!c) return fmi2Error;
    if (s == fmi2LastSuccessfulTime) { *value = M->time; return fmi2OK; }
    UNSUPPORTED("fmi2GetRealStatus for this status kind");
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s; (void)value; UNSUPPORTED("fmi2GetIntegerStatus");
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    if (!c) return fmi2Error;
    /* A discarded step asks the importer to terminate only when the model says so. */
    if (s == fmi2Terminated) { *value = M->terminate ? fmi2True : fmi2False; return fmi2OK; }
    UNSUPPORTED("fmi2GetBooleanStatus for this status kind");
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)s; (void)value; UNSUPPORTED("fmi2GetStringStatus");
}

/* ---- model exchange: the states and derivatives of model_common.c -------- */

fmi2Status fmi2EnterEventMode(fmi2Component c) {
    if (!c) return fmi2Error;
    REQUIRE(M->me, "fmi2EnterEventMode: not instantiated for model exchange");
    M->state = MODEL_STATE_EVENT;
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *info) {
    if (!c) return fmi2Error;
    REQUIRE(M->me && M->state == MODEL_STATE_EVENT, "fmi2NewDiscreteStates called outside event mode");
    model_outputs(M);
    info->newDiscreteStatesNeeded = fmi2False;
    info->terminateSimulation = M->terminate ? fmi2True : fmi2False;
    info->nominalsOfContinuousStatesChanged = fmi2False;
    info->valuesOfContinuousStatesChanged = fmi2False;
    info->nextEventTimeDefined = fmi2False;
    info->nextEventTime = 0.0;
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) {
    if (!c) return fmi2Error;
    REQUIRE(M->me && M->state == MODEL_STATE_EVENT, "fmi2EnterContinuousTimeMode called outside event mode");
    M->state = MODEL_STATE_STEPPING;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!c) return fmi2Error;
    *enterEventMode = fmi2False;
    *terminateSimulation = M->terminate ? fmi2True : fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time) {
    if (!c) return fmi2Error;
    M->time = time;
    return fmi2OK;
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    if (!c) return fmi2Error;
    REQUIRE(nx == NX, "fmi2SetContinuousStates: %u states given, the model has %d", (unsigned)nx, NX);
    set_states(M, x);
    return fmi2OK;
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real dx[], size_t nx) {
    if (!c) return fmi2Error;
    REQUIRE(nx == NX, "fmi2GetDerivatives: %u states asked, the model has %d", (unsigned)nx, NX);
    get_derivatives(M, dx);
    return fmi2OK;
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real z[], size_t nz) {
    (void)z;
    if (!c) return fmi2Error;
    REQUIRE(nz == 0, "fmi2GetEventIndicators: the model has no event indicators");
    return fmi2OK;
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    if (!c) return fmi2Error;
    REQUIRE(nx == NX, "fmi2GetContinuousStates: %u states asked, the model has %d", (unsigned)nx, NX);
    get_states(M, x);
    return fmi2OK;
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real nominals[], size_t nx) {
    size_t i;
    if (!c) return fmi2Error;
    REQUIRE(nx == NX, "fmi2GetNominalsOfContinuousStates: %u states asked, the model has %d", (unsigned)nx, NX);
    for (i = 0; i < nx; i++) nominals[i] = 1.0;
    return fmi2OK;
}
