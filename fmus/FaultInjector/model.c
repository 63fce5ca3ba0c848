#include <math.h>
#include <stdlib.h>
#include <unistd.h>
#include "model.h"

void model_outputs(Model *m) {
    V(J) = (V(u) - V(target)) * (V(u) - V(target)) + V(blowup);
}

ModelStatus model_step(Model *m, double t, double h) {
    int mode = (int)V(mode);
    (void)h;
    model_outputs(m);
    if (mode == 0 || t < V(t_fault)) return MODEL_OK;
    switch (mode) {
    case 1:
        model_log(m, MODEL_ERROR, "logStatusError", "injected error at t = %g", t);
        return MODEL_ERROR;
    case 2:
        V(discards) += 1.0;
        model_log(m, MODEL_DISCARD, "logStatusDiscard", "injected discard at t = %g", t);
        return MODEL_DISCARD;
    case 3:
        V(J) = NAN;
        return MODEL_OK;
    case 4:
        abort();
    case 5:
        if (V(discards) == 0.0) {
            V(discards) = 1.0;
            model_log(m, MODEL_DISCARD, "logStatusDiscard", "injected transient discard at t = %g", t);
            return MODEL_DISCARD;
        }
        return MODEL_OK;
    case 6:
        V(J) = INFINITY;
        return MODEL_OK;
    case 8:   /* an unstable explicit-Euler state of its own: x <- (1 + lambda h) x with |1 + lambda h| = 100 */
        V(blowup) = V(blowup) == 0.0 ? 1.0 : 100.0 * V(blowup);
        model_outputs(m);
        return MODEL_OK;
    case 9:   /* the call never returns (a solver of its own stuck): for watchdogs */
        for (;;) sleep(1);
    case 7:
        m->terminate = 1;
        model_log(m, MODEL_DISCARD, "logStatusDiscard", "injected request to terminate at t = %g", t);
        return MODEL_DISCARD;
    default:
        return MODEL_OK;
    }
}
