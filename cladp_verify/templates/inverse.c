/* cladp-verify: a small matrix inverse, shared by the controller kernel (kernel.c) and
 * the exported policy FMU (policy.c); placed after the generated terms. */
#include <math.h>
#include <string.h>

/* Inverse of the k x k matrix A (overwritten) into B: Gauss-Jordan with partial pivoting.
 * Returns 0 when A is singular. */
static int cv_inverse(int k, double *A, double *B)
{
    memset(B, 0, sizeof(double) * k * k);
    for (int i = 0; i < k; i++) B[i * k + i] = 1.0;
    for (int c = 0; c < k; c++) {
        int piv = c;
        for (int r = c + 1; r < k; r++) if (fabs(A[r * k + c]) > fabs(A[piv * k + c])) piv = r;
        if (A[piv * k + c] == 0.0) return 0;
        if (piv != c)
            for (int j = 0; j < k; j++) {
                double t = A[c * k + j]; A[c * k + j] = A[piv * k + j]; A[piv * k + j] = t;
                t = B[c * k + j]; B[c * k + j] = B[piv * k + j]; B[piv * k + j] = t;
            }
        double d = 1.0 / A[c * k + c];
        for (int j = 0; j < k; j++) { A[c * k + j] *= d; B[c * k + j] *= d; }
        for (int r = 0; r < k; r++) {
            if (r == c || A[r * k + c] == 0.0) continue;
            double f = A[r * k + c];
            for (int j = 0; j < k; j++) { A[r * k + j] -= f * A[c * k + j]; B[r * k + j] -= f * B[c * k + j]; }
        }
    }
    return 1;
}
