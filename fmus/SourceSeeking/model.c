#include "model.h"

void model_outputs(Model *m) {
    double w = N > 1 ? V(c) / (double)(N - 1) : 0.0;
    for (int i = 0; i < N; i++) {
        double d = VA(x, i) - VA(s, i), spread = 0.0, pull = 0.0;
        for (int j = 0; j < N; j++) {
            double e = VA(x, i) - VA(x, j);
            spread += e * e;
            pull += e;
        }
        VA(J, i) = d * d + w * spread;
        VA(g, i) = 2.0 * d + 2.0 * w * pull;
    }
}
