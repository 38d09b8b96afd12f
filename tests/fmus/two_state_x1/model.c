/* der(x1) of fmus/src/two_state, with x2 an input: the same operations in the same order. */
#include <math.h>
#include "model.h"

int model_derivatives(double t, const double *x, const double *u, const double *p, double *dx) {
    (void)t;
    dx[X_x1] = p[P_theta1] * x[X_x1] + p[P_theta2] * u[U_x2];
    return 0;
}
