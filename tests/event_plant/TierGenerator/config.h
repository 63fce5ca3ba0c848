#ifndef config_h
#define config_h

// A generator with a first-order lag and a two-tier fuel tariff, written against the Modelica
// Reference-FMUs' framework (tests/reference_fmus: its fmi2/3Functions.c and cosimulation.c), as
// another tool would export it: the tier is a discrete state that changes only at the state
// event P = Pt (a Modelica "if P > Pt" with its zero crossing), not a max() the solver can step over.
#define MODEL_IDENTIFIER TierGenerator
#define INSTANTIATION_TOKEN "{6B1F3E2A-7C44-4D1B-9E0A-2F5C8D9B7A31}"

#define CO_SIMULATION
#define MODEL_EXCHANGE

#define MAX_CONTINUOUS_STATES 1
#define MAX_EVENT_INDICATORS 1

#define SET_FLOAT64
#define GET_INT32
#define EVENT_UPDATE

#define FIXED_SOLVER_STEP 1e-3
#define DEFAULT_STOP_TIME 10

typedef enum {
    vr_time, vr_tau, vr_Pref, vr_Pt, vr_beta, vr_P0, vr_u, vr_lambda, vr_P, vr_der_P, vr_J, vr_dJ, vr_tier, vr_z
} ValueReference;

typedef struct {

    double tau, Pref, Pt, beta, P0;
    double u, lambda;
    double P;
    int tier;

} ModelData;

#endif /* config_h */
