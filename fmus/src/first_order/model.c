/* Scalar linear plant; equations in readme.md. */
#include "model.h"

int model_derivatives(double t, const double *x, const double *u, const double *p, double *dx) {
    (void)t;
    dx[X_x] = p[P_a] * x[X_x] + p[P_b] * u[U_u];
    return 0;
}
