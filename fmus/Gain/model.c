#include "model.h"

void model_outputs(Model *m) {
    V(y) = V(k) * V(x);
}
