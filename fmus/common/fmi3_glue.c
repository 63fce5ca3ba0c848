/* FMI 3.0 boilerplate (co-simulation and model exchange), written once and
 * shared by every plant: the same model.c and vars.h as the FMI 2.0 build.
 *
 * Every fmi3* entry point exists; what a plant has no use for (clocks, FMU
 * state, derivatives, scheduled execution, variables of types other than
 * Float64) answers fmi3Error with a logged reason. */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "fmi3Functions.h"
#include "model.h"
#include "model_common.c"


void model_log(Model *m, ModelStatus status, const char *category, const char *fmt, ...) {
    char buf[1024];
    va_list ap;
    fmi3LogMessageCallback logger = m ? (fmi3LogMessageCallback)m->cb : NULL;
    if (!logger) return;
    if (!m->logging_on && status == MODEL_OK) return;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    logger(m->env, (fmi3Status)status, category, buf);   /* FMI 3 messages are plain text */
}

#define M ((Model *)instance)
#define REQUIRE(cond, ...) do { if (!(cond)) { model_log(M, MODEL_ERROR, "logStatusError", __VA_ARGS__); return fmi3Error; } } while (0)
#define UNSUPPORTED(fname) do { if (instance) model_log(M, MODEL_ERROR, "logStatusError", fname " is not supported by " MODEL_IDENTIFIER); return fmi3Error; } while (0)

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories, const fmi3String categories[]) {
    (void)nCategories; (void)categories;
    if (!instance) return fmi3Error;
    M->logging_on = loggingOn;
    return fmi3OK;
}

static fmi3Instance instantiate(fmi3String instanceName, fmi3String token, fmi3Boolean loggingOn,
                                fmi3InstanceEnvironment env, fmi3LogMessageCallback logMessage, int me) {
    if (!instanceName) instanceName = MODEL_IDENTIFIER;
    if (!token || strcmp(token, MODEL_GUID) != 0) {
        if (logMessage) logMessage(env, fmi3Error, "logStatusError", "wrong instantiation token, expected " MODEL_GUID);
        return NULL;
    }
    return model_new(instanceName, (const void *)logMessage, env, me, loggingOn);
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
                                          fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment, fmi3LogMessageCallback logMessage) {
    (void)resourcePath; (void)visible;
    return instantiate(instanceName, instantiationToken, loggingOn, instanceEnvironment, logMessage, 1);
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
                                         fmi3Boolean visible, fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
                                         fmi3Boolean earlyReturnAllowed, const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables, fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage, fmi3IntermediateUpdateCallback intermediateUpdate) {
    (void)resourcePath; (void)visible; (void)earlyReturnAllowed; (void)requiredIntermediateVariables;
    (void)nRequiredIntermediateVariables; (void)intermediateUpdate;
    if (eventModeUsed) {
        if (logMessage) logMessage(instanceEnvironment, fmi3Error, "logStatusError", MODEL_IDENTIFIER " has no event mode in co-simulation");
        return NULL;
    }
    return instantiate(instanceName, instantiationToken, loggingOn, instanceEnvironment, logMessage, 0);
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
                                               fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption, fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    (void)clockUpdate; (void)lockPreemption; (void)unlockPreemption;
    if (logMessage) logMessage(instanceEnvironment, fmi3Error, "logStatusError", MODEL_IDENTIFIER " has no scheduled execution");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) { model_free(M); }

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    if (!instance) return fmi3Error;
    REQUIRE(M->state == MODEL_STATE_INSTANTIATED, "fmi3EnterInitializationMode called in the wrong state");
    M->time = startTime;
    M->state = MODEL_STATE_INIT;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    if (!instance) return fmi3Error;
    REQUIRE(M->state == MODEL_STATE_INIT, "fmi3ExitInitializationMode called in the wrong state");
    init_states(M);
    model_outputs(M);
    M->state = M->me ? MODEL_STATE_EVENT : MODEL_STATE_STEPPING;
    return fmi3OK;
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    if (!instance) return fmi3Error;
    REQUIRE(M->me, "fmi3EnterEventMode: " MODEL_IDENTIFIER " has an event mode in model exchange only");
    M->state = MODEL_STATE_EVENT;
    return fmi3OK;
}

fmi3Status fmi3Terminate(fmi3Instance instance) {
    if (!instance) return fmi3Error;
    M->state = MODEL_STATE_TERMINATED;
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance instance) {
    if (!instance) return fmi3Error;
    model_reset(M);
    return fmi3OK;
}

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 values[], size_t nValues) {
    size_t i;
    if (!instance) return fmi3Error;
    REQUIRE(nValues == nvr, "fmi3GetFloat64: %u values for %u scalar variables", (unsigned)nValues, (unsigned)nvr);
    if (M->me && M->state != MODEL_STATE_INSTANTIATED) model_outputs(M);
    for (i = 0; i < nvr; i++) {
        if (vr[i] == NR) { values[i] = M->time; continue; }   /* the independent variable, time */
        REQUIRE(vr[i] < NR, "fmi3GetFloat64: unknown value reference %u", vr[i]);
        values[i] = M->r[vr[i]];
    }
    return fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 values[], size_t nValues) {
    size_t i;
    if (!instance) return fmi3Error;
    REQUIRE(nValues == nvr, "fmi3SetFloat64: %u values for %u scalar variables", (unsigned)nValues, (unsigned)nvr);
    for (i = 0; i < nvr; i++) {
        REQUIRE(vr[i] < NR, "fmi3SetFloat64: unknown value reference %u", vr[i]);
        REQUIRE(causality[vr[i]] == CAUS_INPUT || causality[vr[i]] == CAUS_PARAMETER,
                "fmi3SetFloat64: variable with value reference %u is not an input or a parameter", vr[i]);
        REQUIRE(causality[vr[i]] != CAUS_PARAMETER || M->state == MODEL_STATE_INSTANTIATED || M->state == MODEL_STATE_INIT,
                "fmi3SetFloat64: parameter with value reference %u is fixed after initialization", vr[i]);
        M->r[vr[i]] = values[i];
    }
    return fmi3OK;
}

/* no variables of the other types */
#define NO_VARS(fname, T)                                                                              \
    fmi3Status fname(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, T values[], size_t nValues) { \
        (void)vr; (void)values; (void)nValues;                                                         \
        if (!instance) return fmi3Error;                                                               \
        REQUIRE(nvr == 0, #fname ": " MODEL_IDENTIFIER " has no variables of this type");              \
        return fmi3OK;                                                                                 \
    }
NO_VARS(fmi3GetFloat32, fmi3Float32) NO_VARS(fmi3GetInt8, fmi3Int8) NO_VARS(fmi3GetUInt8, fmi3UInt8)
NO_VARS(fmi3GetInt16, fmi3Int16) NO_VARS(fmi3GetUInt16, fmi3UInt16) NO_VARS(fmi3GetInt32, fmi3Int32)
NO_VARS(fmi3GetUInt32, fmi3UInt32) NO_VARS(fmi3GetInt64, fmi3Int64) NO_VARS(fmi3GetUInt64, fmi3UInt64)
NO_VARS(fmi3GetBoolean, fmi3Boolean) NO_VARS(fmi3GetString, fmi3String)
NO_VARS(fmi3SetFloat32, const fmi3Float32) NO_VARS(fmi3SetInt8, const fmi3Int8) NO_VARS(fmi3SetUInt8, const fmi3UInt8)
NO_VARS(fmi3SetInt16, const fmi3Int16) NO_VARS(fmi3SetUInt16, const fmi3UInt16) NO_VARS(fmi3SetInt32, const fmi3Int32)
NO_VARS(fmi3SetUInt32, const fmi3UInt32) NO_VARS(fmi3SetInt64, const fmi3Int64) NO_VARS(fmi3SetUInt64, const fmi3UInt64)
NO_VARS(fmi3SetBoolean, const fmi3Boolean) NO_VARS(fmi3SetString, const fmi3String)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, size_t sizes[], fmi3Binary values[], size_t nValues) {
    (void)vr; (void)nvr; (void)sizes; (void)values; (void)nValues; UNSUPPORTED("fmi3GetBinary");
}
fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const size_t sizes[], const fmi3Binary values[], size_t nValues) {
    (void)vr; (void)nvr; (void)sizes; (void)values; (void)nValues; UNSUPPORTED("fmi3SetBinary");
}
fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Clock values[]) {
    (void)vr; (void)nvr; (void)values; UNSUPPORTED("fmi3GetClock");
}
fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Clock values[]) {
    (void)vr; (void)nvr; (void)values; UNSUPPORTED("fmi3SetClock");
}
fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference vr, size_t *n) {
    (void)vr; (void)n; UNSUPPORTED("fmi3GetNumberOfVariableDependencies");
}
fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent, size_t ed[], fmi3ValueReference ind[],
                                       size_t ei[], fmi3DependencyKind kinds[], size_t n) {
    (void)dependent; (void)ed; (void)ind; (void)ei; (void)kinds; (void)n; UNSUPPORTED("fmi3GetVariableDependencies");
}
fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *s) {
    if (!instance || !s) return fmi3Error;
    REQUIRE((*s = (fmi3FMUState)model_snapshot(M, (ModelSnapshot *)*s)) != NULL, "fmi3GetFMUState: out of memory");
    return fmi3OK;
}
fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState s) {
    if (!instance) return fmi3Error;
    REQUIRE(s != NULL, "fmi3SetFMUState: no FMU state given");
    model_restore(M, (const ModelSnapshot *)s);
    return fmi3OK;
}
fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *s) {
    if (!instance || !s) return fmi3Error;
    free(*s);
    *s = NULL;
    return fmi3OK;
}
fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState s, size_t *size) { (void)s; (void)size; UNSUPPORTED("fmi3SerializedFMUStateSize"); }
fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState s, fmi3Byte b[], size_t size) { (void)s; (void)b; (void)size; UNSUPPORTED("fmi3SerializeFMUState"); }
fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte b[], size_t size, fmi3FMUState *s) { (void)s; (void)b; (void)size; UNSUPPORTED("fmi3DeserializeFMUState"); }
fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference u[], size_t nu, const fmi3ValueReference k[], size_t nk,
                                        const fmi3Float64 seed[], size_t ns, fmi3Float64 sens[], size_t nsens) {
    (void)u; (void)nu; (void)k; (void)nk; (void)seed; (void)ns; (void)sens; (void)nsens; UNSUPPORTED("fmi3GetDirectionalDerivative");
}
fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference u[], size_t nu, const fmi3ValueReference k[], size_t nk,
                                    const fmi3Float64 seed[], size_t ns, fmi3Float64 sens[], size_t nsens) {
    (void)u; (void)nu; (void)k; (void)nk; (void)seed; (void)ns; (void)sens; (void)nsens; UNSUPPORTED("fmi3GetAdjointDerivative");
}
fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) { UNSUPPORTED("fmi3EnterConfigurationMode"); }
fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) { UNSUPPORTED("fmi3ExitConfigurationMode"); }
fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, fmi3Float64 iv[], fmi3IntervalQualifier q[]) {
    (void)vr; (void)n; (void)iv; (void)q; UNSUPPORTED("fmi3GetIntervalDecimal");
}
fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, fmi3UInt64 c[], fmi3UInt64 r[], fmi3IntervalQualifier q[]) {
    (void)vr; (void)n; (void)c; (void)r; (void)q; UNSUPPORTED("fmi3GetIntervalFraction");
}
fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, fmi3Float64 s[]) {
    (void)vr; (void)n; (void)s; UNSUPPORTED("fmi3GetShiftDecimal");
}
fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, fmi3UInt64 c[], fmi3UInt64 r[]) {
    (void)vr; (void)n; (void)c; (void)r; UNSUPPORTED("fmi3GetShiftFraction");
}
fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, const fmi3Float64 iv[]) {
    (void)vr; (void)n; (void)iv; UNSUPPORTED("fmi3SetIntervalDecimal");
}
fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, const fmi3UInt64 c[], const fmi3UInt64 r[]) {
    (void)vr; (void)n; (void)c; (void)r; UNSUPPORTED("fmi3SetIntervalFraction");
}
fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, const fmi3Float64 s[]) {
    (void)vr; (void)n; (void)s; UNSUPPORTED("fmi3SetShiftDecimal");
}
fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, const fmi3UInt64 c[], const fmi3UInt64 r[]) {
    (void)vr; (void)n; (void)c; (void)r; UNSUPPORTED("fmi3SetShiftFraction");
}
fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) { UNSUPPORTED("fmi3EvaluateDiscreteStates"); }

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate, fmi3Boolean *terminateSimulation,
                                    fmi3Boolean *nominalsChanged, fmi3Boolean *valuesChanged,
                                    fmi3Boolean *nextEventTimeDefined, fmi3Float64 *nextEventTime) {
    if (!instance) return fmi3Error;
    REQUIRE(M->state == MODEL_STATE_EVENT, "fmi3UpdateDiscreteStates called outside event mode");
    model_outputs(M);
    *discreteStatesNeedUpdate = fmi3False;
    *terminateSimulation = M->terminate ? fmi3True : fmi3False;
    *nominalsChanged = fmi3False;
    *valuesChanged = fmi3False;
    *nextEventTimeDefined = fmi3False;
    *nextEventTime = 0.0;
    return fmi3OK;
}

/* ---- model exchange: the states and derivatives of model_common.c -------- */

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
    if (!instance) return fmi3Error;
    REQUIRE(M->me && M->state == MODEL_STATE_EVENT, "fmi3EnterContinuousTimeMode called outside event mode");
    M->state = MODEL_STATE_STEPPING;
    return fmi3OK;
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!instance) return fmi3Error;
    *enterEventMode = fmi3False;
    *terminateSimulation = M->terminate ? fmi3True : fmi3False;
    return fmi3OK;
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    if (!instance) return fmi3Error;
    M->time = time;
    return fmi3OK;
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 x[], size_t nx) {
    if (!instance) return fmi3Error;
    REQUIRE(nx == NX, "fmi3SetContinuousStates: %u states given, the model has %d", (unsigned)nx, NX);
    set_states(M, x);
    return fmi3OK;
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 dx[], size_t nx) {
    if (!instance) return fmi3Error;
    REQUIRE(nx == NX, "fmi3GetContinuousStateDerivatives: %u states asked, the model has %d", (unsigned)nx, NX);
    get_derivatives(M, dx);
    return fmi3OK;
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 z[], size_t nz) {
    (void)z;
    if (!instance) return fmi3Error;
    REQUIRE(nz == 0, "fmi3GetEventIndicators: the model has no event indicators");
    return fmi3OK;
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 x[], size_t nx) {
    if (!instance) return fmi3Error;
    REQUIRE(nx == NX, "fmi3GetContinuousStates: %u states asked, the model has %d", (unsigned)nx, NX);
    get_states(M, x);
    return fmi3OK;
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[], size_t nx) {
    size_t i;
    if (!instance) return fmi3Error;
    REQUIRE(nx == NX, "fmi3GetNominalsOfContinuousStates: %u states asked, the model has %d", (unsigned)nx, NX);
    for (i = 0; i < nx; i++) nominals[i] = 1.0;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *n) {
    if (!instance) return fmi3Error;
    *n = 0;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *n) {
    if (!instance) return fmi3Error;
    *n = NX;
    return fmi3OK;
}

/* ---- co-simulation ------------------------------------------------------- */

fmi3Status fmi3EnterStepMode(fmi3Instance instance) { UNSUPPORTED("fmi3EnterStepMode (no event mode in co-simulation)"); }

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Int32 orders[],
                                    fmi3Float64 values[], size_t nValues) {
    (void)vr; (void)nvr; (void)orders; (void)values; (void)nValues; UNSUPPORTED("fmi3GetOutputDerivatives");
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 t, fmi3Float64 h, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn,
                      fmi3Float64 *lastSuccessfulTime) {
    ModelStatus status;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!instance) return fmi3Error;
    REQUIRE(!M->me && M->state == MODEL_STATE_STEPPING, "fmi3DoStep called outside step mode");
    REQUIRE(h >= 0.0, "fmi3DoStep: negative step size %g", h);
    status = model_step(M, t, h);
    *eventHandlingNeeded = fmi3False;
    *earlyReturn = fmi3False;
    *terminateSimulation = M->terminate ? fmi3True : fmi3False;
    if (status == MODEL_OK || status == MODEL_WARNING) M->time = t + h;
    else if (status >= MODEL_ERROR) M->state = MODEL_STATE_ERROR;
    *lastSuccessfulTime = M->time;
    if (status == MODEL_DISCARD && M->terminate) status = MODEL_OK; /* FMI 3 says it with terminateSimulation */
    return (fmi3Status)status;
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference, fmi3Float64 activationTime) {
    (void)clockReference; (void)activationTime; UNSUPPORTED("fmi3ActivateModelPartition");
}
