/* Two-state nonlinear system; equations in readme.md. */
#include <math.h>
#include "model.h"

int model_derivatives(double t, const double *x, const double *u, const double *p, double *dx) {
    const double g = cos(2.0 * x[X_x1]) + 2.0;
    (void)t;
    dx[X_x1] = p[P_theta1] * x[X_x1] + p[P_theta2] * x[X_x2];
    dx[X_x2] = p[P_theta3] * x[X_x1] + p[P_theta4] * x[X_x2] * (1.0 - g * g) + g * u[U_u];
    return 0;
}
