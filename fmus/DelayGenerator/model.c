#include "model.h"

void model_derivatives(Model *m) {
    double r = 4.0 / V(D);     /* four lags of D/4 */
    V(der_x1) = (V(u) - V(x1)) * r;
    V(der_x2) = (V(x1) - V(x2)) * r;
    V(der_x3) = (V(x2) - V(x3)) * r;
    V(der_P) = (V(x3) - V(P)) * r;
}

void model_outputs(Model *m) {
    double e = V(P) - V(Pref);
    V(J) = e * e - V(lambda) * V(P);
    V(dJ) = 2.0 * e - V(lambda);
}
