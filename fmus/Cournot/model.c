#include "model.h"

void model_outputs(Model *m) {
    double s = 0.0;
    for (int i = 0; i < N; i++) s += VA(q, i);
    V(price) = V(alpha) - V(beta) * s;
    for (int i = 0; i < N; i++) {
        VA(profit, i) = VA(q, i) * (V(price) - VA(c, i));
        VA(g, i) = -(V(price) - VA(c, i) - V(beta) * VA(q, i));   /* d(-profit_i)/dq_i */
    }
}
