/* cladp-verify: the learned policy of eq:Vu, u = -1/2 R^-1 g(x)' sigma'(x)' Wa, shared by
 * the FMI 2.0 and FMI 3.0 layers of the exported policy FMU (policy_fmi2.c, policy_fmi3.c);
 * placed after the generated cv_terms (CV_N, CV_P, CV_M, CV_L) and inverse.c. The value
 * references of both: 0 time, 1..n the inputs x, n+1..n+m the outputs u, then Wa (L),
 * then R (m x m, row-major). */
#include <math.h>
#include <string.h>

enum { n = CV_N, m = CV_M, L = CV_L, NT = CV_NT, VR_X = 1, VR_U = 1 + CV_N, VR_WA = 1 + CV_N + CV_M,
       VR_R = 1 + CV_N + CV_M + CV_L, N_VR = 1 + CV_N + CV_M + CV_L + CV_M * CV_M };
static const double CV_START[N_VR] = { CV_START_VALUES };

/* R^-1 (cv_inverse of inverse.c, on a copy); 0 when R is singular. */
static int cv_invert_R(const double *R, double *out)
{
    double A[m * m];
    memcpy(A, R, sizeof A);
    return cv_inverse(m, A, out);
}

/* eq:Vu at x into u; 0 when a value is not finite. */
static int cv_policy(const double *x, const double *Wa, const double *Rinv, double *u)
{
    double T[NT], sW[n], gsW[m];
    cv_terms(x, T);
    const double *g = T + n + n * CV_P, *ds = T + n + n * CV_P + n * m;
    for (int k = 0; k < n; k++) { double s = 0.0; for (int l = 0; l < L; l++) s += ds[l * n + k] * Wa[l]; sW[k] = s; }
    for (int j = 0; j < m; j++) { double s = 0.0; for (int k = 0; k < n; k++) s += g[k * m + j] * sW[k]; gsW[j] = s; }
    for (int i = 0; i < m; i++) {
        double s = 0.0;
        for (int j = 0; j < m; j++) s += Rinv[i * m + j] * gsW[j];
        u[i] = -0.5 * s;
        if (!isfinite(u[i])) return 0;
    }
    return 1;
}
