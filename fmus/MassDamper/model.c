#include "model.h"

void model_derivatives(Model *m) {
    V(der_x) = V(v);
    V(der_v) = (V(u) - V(k) * V(x)) / V(m) - V(c) * V(v);
}

void model_outputs(Model *m) {
    double e = V(x) - V(x_ref);
    V(J) = e * e + V(w) * V(u) * V(u);
}
