#include <math.h>
#include "model.h"

void model_outputs(Model *m) {
    for (int i = 0; i < N; i++) {
        double s = 0.0;   /* sum_j S_ij (u_j - a_j): S_i,i+1 = 1, S_i,i-1 = -1 */
        if (i + 1 < N) s += VA(u, i + 1) - VA(a, i + 1);
        if (i > 0) s -= VA(u, i - 1) - VA(a, i - 1);
        double e = VA(u, i) - VA(a, i);
        VA(J, i) = exp(e) - e + V(k) * e * s;
        VA(g, i) = exp(e) - 1.0 + V(k) * s;
    }
}
