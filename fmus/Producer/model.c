#include "model.h"

void model_outputs(Model *m) {
    V(J) = V(u) * (V(u) - 2.0 * V(U)) - V(lambda) * V(u);
    V(dJ) = 2.0 * (V(u) - V(U)) - V(lambda);
}
