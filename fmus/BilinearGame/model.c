#include "model.h"

void model_outputs(Model *m) {
    V(J1) = (V(u1) - V(u1_star)) * (V(u2) - V(u2_star));
    V(J2) = -V(J1);
}
