#include "model.h"

void model_outputs(Model *m) {
    double S = 0.0;
    for (int i = 0; i < N; i++) S += VA(u, i);
    V(price) = V(p0) + V(c) * S;
    for (int i = 0; i < N; i++) {
        double e = VA(u, i) - VA(d, i);
        VA(J, i) = V(price) * VA(u, i) + 0.5 * V(q) * e * e;
        VA(g, i) = V(price) + V(c) * VA(u, i) + V(q) * e;
    }
}
