/* der(x2) of fmus/src/two_state, with x1 an input: the same operations in the same order. */
#include <math.h>
#include "model.h"

int model_derivatives(double t, const double *x, const double *u, const double *p, double *dx) {
    const double g = cos(2.0 * u[U_x1]) + 2.0;
    (void)t;
    dx[X_x2] = p[P_theta3] * u[U_x1] + p[P_theta4] * x[X_x2] * (1.0 - g * g) + g * u[U_u];
    return 0;
}
