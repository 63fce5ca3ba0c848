#include "model.h"

void model_outputs(Model *m) {
    V(profit) = V(q) * (V(price) - V(c));
}
