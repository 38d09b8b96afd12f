/* Two-link planar robot with friction; equations in readme.md. */
#include <math.h>
#include "model.h"

int model_derivatives(double t, const double *x, const double *u, const double *p, double *dx) {
    const double c2 = cos(x[X_q2]), s2 = sin(x[X_q2]);
    const double v1 = x[X_dq1], v2 = x[X_dq2];
    const double m11 = p[P_p1] + 2.0 * p[P_p3] * c2, m12 = p[P_p2] + p[P_p3] * c2, m22 = p[P_p2];
    const double det = m11 * m22 - m12 * m12;
    /* tau = u - Vm*qdot - Fd*qdot - Fs*tanh(qdot) */
    const double tau1 = u[U_u1] - (-p[P_p3] * s2 * v2 * v1 - p[P_p3] * s2 * (v1 + v2) * v2)
                        - p[P_fd1] * v1 - p[P_fs1] * tanh(v1);
    const double tau2 = u[U_u2] - (p[P_p3] * s2 * v1 * v1) - p[P_fd2] * v2 - p[P_fs2] * tanh(v2);
    (void)t;
    if (det == 0.0) return 1;
    dx[X_q1] = v1;
    dx[X_q2] = v2;
    dx[X_dq1] = (m22 * tau1 - m12 * tau2) / det;
    dx[X_dq2] = (-m12 * tau1 + m11 * tau2) / det;
    return 0;
}
