/* Mass-spring-damper; equations in readme.md. */
#include "model.h"

int model_derivatives(double t, const double *x, const double *u, const double *p, double *dx) {
    (void)t;
    if (p[P_m] == 0.0) return 1;
    dx[X_pos] = x[X_vel];
    dx[X_vel] = (-p[P_k] * x[X_pos] - p[P_c] * x[X_vel] + u[U_u]) / p[P_m];
    return 0;
}
