/* Bouncing ball: h' = v, v' = -g + f; when h reaches 0 falling, v <- -e v. */
#include <math.h>
#include "model.h"

int model_derivatives(double t, const double *x, const double *u, const double *p, double *dx) {
    (void)t;
    dx[X_h] = x[X_v];
    dx[X_v] = -p[P_g] + u[U_f];
    return 0;
}

void model_event_indicators(double t, const double *x, const double *u, const double *p, double *z) {
    (void)t; (void)u; (void)p;
    z[0] = x[X_h];
}

int model_event(double t, double *x, const double *u, const double *p) {
    (void)t; (void)u;
    if (p[P_stuck] != 0) return 2;             /* a broken model: the event iteration never settles */
    if (x[X_h] <= 0 && x[X_v] < 0) {
        x[X_v] = -p[P_e] * x[X_v];
        return 1;
    }
    return 0;
}
