#include "model.h"

void model_outputs(Model *m) {
    double s = 0.0;
    for (int i = 0; i < N; i++) s += VA(u, i);
    V(grad) = s - V(U_d);
    V(J_reg) = V(lambda) * V(grad);
}
