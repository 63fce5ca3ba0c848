#include "model.h"

void model_outputs(Model *m) {
    V(J1) = 0.5 * V(q1) * V(u1) * V(u1) + V(u1) * (V(c1) + V(b12) * V(u2));
    V(J2) = 0.5 * V(q2) * V(u2) * V(u2) + V(u2) * (V(c2) + V(b21) * V(u1));
}
