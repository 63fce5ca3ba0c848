#include <math.h>
#include <stdlib.h>
#include "model.h"

void model_outputs(Model *m) {
    V(J) = (V(u) - V(target)) * (V(u) - V(target));
}

fmi2Status model_step(Model *m, double t, double h) {
    int mode = (int)V(mode);
    (void)h;
    model_outputs(m);
    if (mode == 0 || t < V(t_fault)) return fmi2OK;
    switch (mode) {
    case 1:
        model_log(m, fmi2Error, "logStatusError", "injected error at t = %g", t);
        return fmi2Error;
    case 2:
        V(discards) += 1.0;
        model_log(m, fmi2Discard, "logStatusDiscard", "injected discard at t = %g", t);
        return fmi2Discard;
    case 3:
        V(J) = NAN;
        return fmi2OK;
    case 4:
        abort();
    case 5:
        if (V(discards) == 0.0) {
            V(discards) = 1.0;
            model_log(m, fmi2Discard, "logStatusDiscard", "injected transient discard at t = %g", t);
            return fmi2Discard;
        }
        return fmi2OK;
    case 6:
        V(J) = INFINITY;
        return fmi2OK;
    default:
        return fmi2OK;
    }
}
