#include "model.h"
void model_outputs(Model *m) {
    double price = V(alpha) - V(beta) * (V(q_a) + V(q_b));
    V(profit_a) = V(q_a) * (price - V(c));
    V(profit_b) = V(q_b) * (price - V(c));
}
