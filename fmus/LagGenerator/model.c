#include "model.h"

void model_derivatives(Model *m) {
    V(der_P) = (V(u) - V(P)) / V(tau);
}

void model_outputs(Model *m) {
    double e = V(P) - V(Pref);
    V(J) = e * e - V(lambda) * V(P);
    V(dJ) = 2.0 * e - V(lambda);
}
