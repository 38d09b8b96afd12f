/* Mass-spring-damper with events that leave the dynamics unchanged: the state event
 * z = pos - level and a time event every `period` seconds. */
#include <math.h>
#include "model.h"

int model_derivatives(double t, const double *x, const double *u, const double *p, double *dx) {
    (void)t;
    dx[X_pos] = x[X_vel];
    dx[X_vel] = (-p[P_k] * x[X_pos] - p[P_c] * x[X_vel] + u[U_u]) / p[P_m];
    return 0;
}

void model_event_indicators(double t, const double *x, const double *u, const double *p, double *z) {
    (void)t; (void)u;
    z[0] = x[X_pos] - p[P_level];
}

int model_event(double t, double *x, const double *u, const double *p) {
    (void)t; (void)x; (void)u; (void)p;
    return 0;
}

double model_next_event_time(double t, const double *p) {
    return (floor(t / p[P_period] + 1e-9) + 1.0) * p[P_period];
}
