/* DC motor, position control; equations in readme.md. p = [J, b, K, Ra, La]. */
#include "model.h"

int model_derivatives(double t, const double *x, const double *u, const double *p, double *dx) {
    const double J = p[P_p + 0], b = p[P_p + 1], K = p[P_p + 2], Ra = p[P_p + 3], La = p[P_p + 4];
    (void)t;
    if (J == 0.0 || La == 0.0) return 1;
    dx[X_angle] = x[X_speed];
    dx[X_speed] = (-b * x[X_speed] + K * x[X_current]) / J;
    dx[X_current] = (-K * x[X_speed] - Ra * x[X_current] + u[U_u]) / La;
    return 0;
}
