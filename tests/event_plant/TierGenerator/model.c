#include "config.h"
#include "model.h"

/* P' = (u - P) / tau;  J = (P - Pref)^2 + tier beta (P - Pt)^2 - lambda P, tier = 1 above Pt.
   The tier changes at the state event P = Pt only (event indicator P - Pt): between events the
   cost keeps its branch, as Modelica's "if" does. At steady state P = u, and the cost-minimising
   set-point is u = Pref + lambda / 2 below Pt, (Pref + beta Pt + lambda / 2) / (1 + beta) above. */

Status setStartValues(ModelInstance *comp) {
    M(tau) = 1.0;
    M(Pref) = 3.0;
    M(Pt) = 4.0;
    M(beta) = 1.0;
    M(P0) = 0.0;
    M(u) = 0.0;
    M(lambda) = 0.0;
    M(P) = 0.0;
    M(tier) = 0;
    return OK;
}

Status calculateValues(ModelInstance *comp) {
    /* at initialization the tier follows the start value (the "if" evaluated at t0) */
    if (comp->state == Instantiated || comp->state == InitializationMode) M(tier) = M(P) > M(Pt);
    return OK;
}

Status getFloat64(ModelInstance *comp, ValueReference vr, double values[], size_t nValues, size_t *index) {
    calculateValues(comp);
    const double e = M(P) - M(Pt);
    switch (vr) {
        case vr_time:   ASSERT_NVALUES(1); values[(*index)++] = comp->time; return OK;
        case vr_tau:    ASSERT_NVALUES(1); values[(*index)++] = M(tau); return OK;
        case vr_Pref:   ASSERT_NVALUES(1); values[(*index)++] = M(Pref); return OK;
        case vr_Pt:     ASSERT_NVALUES(1); values[(*index)++] = M(Pt); return OK;
        case vr_beta:   ASSERT_NVALUES(1); values[(*index)++] = M(beta); return OK;
        case vr_P0:     ASSERT_NVALUES(1); values[(*index)++] = M(P0); return OK;
        case vr_u:      ASSERT_NVALUES(1); values[(*index)++] = M(u); return OK;
        case vr_lambda: ASSERT_NVALUES(1); values[(*index)++] = M(lambda); return OK;
        case vr_P:      ASSERT_NVALUES(1); values[(*index)++] = M(P); return OK;
        case vr_der_P:  ASSERT_NVALUES(1); values[(*index)++] = (M(u) - M(P)) / M(tau); return OK;
        case vr_J:      ASSERT_NVALUES(1);
            values[(*index)++] = (M(P) - M(Pref)) * (M(P) - M(Pref)) + (M(tier) ? M(beta) * e * e : 0.0) - M(lambda) * M(P);
            return OK;
        case vr_z:      ASSERT_NVALUES(1); values[(*index)++] = e; return OK;
        case vr_dJ:     ASSERT_NVALUES(1);
            values[(*index)++] = 2.0 * (M(P) - M(Pref)) + (M(tier) ? 2.0 * M(beta) * e : 0.0) - M(lambda);
            return OK;
        default:
            logError(comp, "Get Float64 is not allowed for value reference %u.", vr);
            return Error;
    }
}

Status getInt32(ModelInstance *comp, ValueReference vr, int32_t values[], size_t nValues, size_t *index) {
    calculateValues(comp);
    if (vr != vr_tier) {
        logError(comp, "Get Int32 is not allowed for value reference %u.", vr);
        return Error;
    }
    ASSERT_NVALUES(1);
    values[(*index)++] = M(tier);
    return OK;
}

Status setFloat64(ModelInstance *comp, ValueReference vr, const double values[], size_t nValues, size_t *index) {
    const bool init = comp->state == Instantiated || comp->state == InitializationMode;
    ASSERT_NVALUES(1);
    const double v = values[(*index)++];
    switch (vr) {
        case vr_u:      M(u) = v; break;
        case vr_lambda: M(lambda) = v; break;
        case vr_tau: case vr_Pref: case vr_Pt: case vr_beta: case vr_P0:
            if (!init) {
                logError(comp, "Parameter %u can only be set after instantiation or in initialization mode.", vr);
                return Error;
            }
            if (vr == vr_tau) M(tau) = v;
            else if (vr == vr_Pref) M(Pref) = v;
            else if (vr == vr_Pt) M(Pt) = v;
            else if (vr == vr_beta) M(beta) = v;
            else { M(P0) = v; M(P) = v; }
            break;
        default:
            logError(comp, "Set Float64 is not allowed for value reference %u.", vr);
            return Error;
    }
    comp->isDirtyValues = true;
    return OK;
}

Status eventUpdate(ModelInstance *comp) {
    M(tier) = M(P) > M(Pt);
    comp->valuesOfContinuousStatesChanged = false;
    comp->nominalsOfContinuousStatesChanged = false;
    comp->terminateSimulation = false;
    comp->nextEventTimeDefined = false;
    return OK;
}

size_t getNumberOfEventIndicators(ModelInstance *comp) { UNUSED(comp); return MAX_EVENT_INDICATORS; }

size_t getNumberOfContinuousStates(ModelInstance *comp) { UNUSED(comp); return MAX_CONTINUOUS_STATES; }

Status getContinuousStates(ModelInstance *comp, double x[], size_t nx) {
    ASSERT_SIZE_T(nx, MAX_CONTINUOUS_STATES);
    x[0] = M(P);
    return OK;
}

Status getNominalsOfContinuousStates(ModelInstance *comp, double nominals[], size_t nx) {
    ASSERT_SIZE_T(nx, MAX_CONTINUOUS_STATES);
    nominals[0] = 1.0;
    UNUSED(comp);
    return OK;
}

Status setContinuousStates(ModelInstance *comp, const double x[], size_t nx) {
    ASSERT_SIZE_T(nx, MAX_CONTINUOUS_STATES);
    M(P) = x[0];
    comp->isDirtyValues = true;
    return OK;
}

Status getDerivatives(ModelInstance *comp, double dx[], size_t nx) {
    ASSERT_SIZE_T(nx, MAX_CONTINUOUS_STATES);
    dx[0] = (M(u) - M(P)) / M(tau);
    return OK;
}

Status getEventIndicators(ModelInstance *comp, double z[], size_t nz) {
    ASSERT_SIZE_T(nz, MAX_EVENT_INDICATORS);
    z[0] = M(P) - M(Pt);
    return OK;
}
