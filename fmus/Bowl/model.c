#include "model.h"

void model_outputs(Model *m) {
    double dx = V(x) - V(x0), dy = V(y) - V(y0);
    V(J) = dx * dx + dy * dy + V(c) * dx * dy;
}
