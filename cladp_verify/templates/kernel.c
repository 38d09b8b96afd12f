/* cladp-verify controller kernel: the fixed part.
 *
 * The update laws of the concurrent-learning actor-critic (Kamalapurkar, Walters and
 * Dixon, CDC 2013) written once in C, over the model terms that cladp_verify/kernel.py
 * generates from the scenario's SymPy trees and places above this file:
 *
 *     CV_N, CV_P, CV_M, CV_L    states, parameters, inputs, basis functions
 *     CV_NT                     n + n p + n m + L n, the flat terms
 *     cv_terms(x, T)            T = [f0 (n) | Y (n x p) | g (n x m) | sigma' (L x n)], row-major
 *     cv_ctx, CV_Z_*, CV_ROW_*  the context struct, the controller vector's and the recorder
 *                               row's offsets, and the status codes (cladp_verify/layout.py)
 *
 * Every function here mirrors one function of the NumPy reference (named in its comment);
 * tests/test_kernel.py holds the two to 1e-10 on every shipped scenario. All arrays are
 * row-major doubles owned by Python; nothing here allocates.
 */
#include <math.h>
#include <stdint.h>
#include <string.h>

enum { n = CV_N, p = CV_P, m = CV_M, L = CV_L, NT = CV_NT };

/* cv_ctx (everything a run fixes: sizes, gains, cost, the terms at the points, the history
 * stack and sampler buffers), the CV_Z_* and CV_ROW_* offsets and the CV_<status> codes are
 * generated above this file from cladp_verify/layout.py. */

/* ---- small dense linear algebra ------------------------------------------------ */

/* Eigenvalues w (unordered) and, if V is not NULL, eigenvectors (columns of V) of the
 * symmetric k x k matrix A, which is overwritten: the cyclic Jacobi method, whose
 * rotations are skipped once an off-diagonal entry no longer changes the diagonal
 * (Numerical Recipes' test); it needs no LAPACK and is exact to rounding for small k. */
static void cv_jacobi(int k, double *A, double *V, double *w)
{
    if (V) {
        memset(V, 0, sizeof(double) * k * k);
        for (int i = 0; i < k; i++) V[i * k + i] = 1.0;
    }
    for (int sweep = 0; sweep < 60; sweep++) {
        double off = 0.0;
        for (int i = 0; i < k; i++)
            for (int j = i + 1; j < k; j++) off += fabs(A[i * k + j]);
        if (off == 0.0) break;
        for (int P = 0; P < k; P++) {
            for (int q = P + 1; q < k; q++) {
                double apq = A[P * k + q], app = A[P * k + P], aqq = A[q * k + q];
                double g = 100.0 * fabs(apq);
                if (sweep > 3 && fabs(app) + g == fabs(app) && fabs(aqq) + g == fabs(aqq)) {
                    A[P * k + q] = A[q * k + P] = 0.0;
                    continue;
                }
                if (apq == 0.0) continue;
                double h = aqq - app, t;
                if (fabs(h) + g == fabs(h)) t = apq / h;
                else {
                    double theta = 0.5 * h / apq;
                    t = 1.0 / (fabs(theta) + sqrt(1.0 + theta * theta));
                    if (theta < 0.0) t = -t;
                }
                double c = 1.0 / sqrt(1.0 + t * t), s = t * c, tau = s / (1.0 + c);
                A[P * k + P] = app - t * apq;
                A[q * k + q] = aqq + t * apq;
                A[P * k + q] = A[q * k + P] = 0.0;
                for (int r = 0; r < k; r++) {
                    if (r == P || r == q) continue;
                    double arp = A[r * k + P], arq = A[r * k + q];
                    A[r * k + P] = A[P * k + r] = arp - s * (arq + tau * arp);
                    A[r * k + q] = A[q * k + r] = arq + s * (arp - tau * arq);
                }
                if (V)
                    for (int r = 0; r < k; r++) {
                        double vp = V[r * k + P], vq = V[r * k + q];
                        V[r * k + P] = vp - s * (vq + tau * vp);
                        V[r * k + q] = vq + s * (vp - tau * vq);
                    }
            }
        }
    }
    for (int i = 0; i < k; i++) w[i] = A[i * k + i];
}

static double cv_min(int k, const double *w)
{
    double v = w[0];
    for (int i = 1; i < k; i++) if (w[i] < v) v = w[i];
    return v;
}

static int cv_finite(int k, const double *v)
{
    for (int i = 0; i < k; i++) if (!isfinite(v[i])) return 0;
    return 1;
}

/* ---- the controller's right-hand side -------------------------------------------- */

/* The fast path of simulation._check: finite state within plant.divergence_limit, finite
 * controller state with |x_hat, theta, Wc, Wa| within controller.divergence_limit. */
static int cv_inputs_ok(const cv_ctx *c, const double *x, const double *z)
{
    double xx = 0.0;
    for (int k = 0; k < n; k++) xx += x[k] * x[k];
    if (!(xx <= c->x_limit * c->x_limit)) return 0;      /* also false for NaN */
    if (!cv_finite(CV_Z_SIZE, z)) return 0;
    for (int k = 0; k < CV_Z_GAMMA; k++) if (fabs(z[k]) > c->w_limit) return 0;
    return 1;
}

/* Controller.rates: z_dot of eq:observer, eq:ThetaUpdate, eq:criticupdate and
 * eq:actorupdate at measured state x and controller state
 * z = [x_hat (n), theta (p), Wc (L), Wa (L), Gamma (L x L)]; u the applied control (the
 * policy of eq:Vu plus `probe` when it is not NULL). With `row` not NULL it also writes
 * the recorder's row [t, x, u, x_hat, theta, Wc, Wa, delta, rms(delta_i), lambda_min,
 * Gamma, excitation matrix].
 * Returns CV_OK; CV_DIVERGED when the inputs fail the divergence check; CV_NOT_FINITE when an
 * output is not finite. */
int cv_rates(const cv_ctx *c, double t, const double *x, const double *z, const double *probe,
             double *zdot, double *u, double *row)
{
    const double *x_hat = z + CV_Z_X_HAT, *theta = z + CV_Z_THETA, *Wc = z + CV_Z_WC, *Wa = z + CV_Z_WA,
                 *G = z + CV_Z_GAMMA;
    double *x_hat_dot = zdot + CV_Z_X_HAT, *theta_dot = zdot + CV_Z_THETA, *Wc_dot = zdot + CV_Z_WC,
           *Wa_dot = zdot + CV_Z_WA, *G_dot = zdot + CV_Z_GAMMA;
    int status = cv_inputs_ok(c, x, z) ? CV_OK : CV_DIVERGED;
    double T[NT];
    cv_terms(x, T);
    const double *f0 = T, *Y = T + n, *g = T + n + n * p, *ds = T + n + n * p + n * m;

    /* eq:Vu (actor.policy): u = -1/2 R^-1 g' sigma'' Wa */
    double sW[n], gsW[m], up[m];
    for (int k = 0; k < n; k++) { double s = 0.0; for (int l = 0; l < L; l++) s += ds[l * n + k] * Wa[l]; sW[k] = s; }
    for (int j = 0; j < m; j++) { double s = 0.0; for (int k = 0; k < n; k++) s += g[k * m + j] * sW[k]; gsW[j] = s; }
    for (int i = 0; i < m; i++) { double s = 0.0; for (int j = 0; j < m; j++) s += c->Rinv[i * m + j] * gsW[j]; up[i] = -0.5 * s; }
    for (int i = 0; i < m; i++) u[i] = probe ? up[i] + probe[i] : up[i];

    /* eq:delta3 (Controller.evaluate): f_hat, sigma' g u_policy, omega, rho, delta */
    double f_hat[n], gu[n], sgu[L], omega[L], Go[L];
    for (int k = 0; k < n; k++) {
        double s = 0.0; for (int q = 0; q < p; q++) s += Y[k * p + q] * theta[q];
        f_hat[k] = f0[k] + s;
        double r = 0.0; for (int j = 0; j < m; j++) r += g[k * m + j] * up[j];
        gu[k] = r;
    }
    for (int l = 0; l < L; l++) {
        double a = 0.0, b = 0.0;
        for (int k = 0; k < n; k++) { a += ds[l * n + k] * gu[k]; b += ds[l * n + k] * f_hat[k]; }
        sgu[l] = a; omega[l] = b + a;
    }
    double oGo = 0.0;
    for (int l = 0; l < L; l++) { double s = 0.0; for (int j = 0; j < L; j++) s += G[l * L + j] * omega[j]; Go[l] = s; oGo += omega[l] * s; }
    double rho = 1.0 + c->nu * oGo;
    double xQx = 0.0, uRu = 0.0, oWc = 0.0;
    for (int a = 0; a < n; a++) for (int b = 0; b < n; b++) xQx += x[a] * c->Q[a * n + b] * x[b];
    for (int a = 0; a < m; a++) for (int b = 0; b < m; b++) uRu += up[a] * c->R[a * m + b] * up[b];
    for (int l = 0; l < L; l++) oWc += omega[l] * Wc[l];
    double delta = oWc + xQx + uRu;

    /* eq:deltai1 at the N points (critic.*_at, actor.policy_at), fused into one pass */
    double ext[L], act[L], sq = 0.0, *exc = row ? row + CV_ROW_EXCITATION_MATRIX : NULL;
    memset(ext, 0, sizeof ext); memset(act, 0, sizeof act);
    if (exc) memset(exc, 0, sizeof(double) * L * L);
    const int64_t N = c->N;
    /* omega_i' Gamma omega_i at every point: with Gamma symmetric (it stays so when Gamma0
     * is, both gain laws adding symmetric terms), over the upper triangle of G2 = Gamma
     * with the off-diagonal entries doubled: L(L+1)/2 products instead of L^2. */
    int sym = 1;
    double G2[L * L];
    for (int a = 0; a < L && sym; a++)
        for (int b = a + 1; b < L; b++) if (G[a * L + b] != G[b * L + a]) { sym = 0; break; }
    for (int a = 0; a < L; a++)
        for (int b = 0; b < L; b++) G2[a * L + b] = b > a ? 2.0 * G[a * L + b] : G[a * L + b];
    for (int64_t i = 0; i < N; i++) {
        const double *ci = c->Pc + i * L, *Ai = c->PA + i * L * p, *Bi = c->PBg + i * L * m;
        double BW[m], ui[m], om[L], sg[L];
        for (int j = 0; j < m; j++) { double s = 0.0; for (int l = 0; l < L; l++) s += Bi[l * m + j] * Wa[l]; BW[j] = s; }
        for (int j = 0; j < m; j++) { double s = 0.0; for (int k = 0; k < m; k++) s += c->Rinv[j * m + k] * BW[k]; ui[j] = -0.5 * s; }
        double owc = 0.0;
        for (int l = 0; l < L; l++) {
            double s = 0.0, a = 0.0;
            for (int j = 0; j < m; j++) s += Bi[l * m + j] * ui[j];
            for (int q = 0; q < p; q++) a += Ai[l * p + q] * theta[q];
            sg[l] = s; om[l] = ci[l] + a + s; owc += om[l] * Wc[l];
        }
        double ogo = 0.0;
        if (sym)                                     /* Gamma symmetric: its upper triangle, doubled */
            for (int l = 0; l < L; l++) { double s = 0.0; for (int j = l; j < L; j++) s += G2[l * L + j] * om[j]; ogo += om[l] * s; }
        else
            for (int l = 0; l < L; l++) { double s = 0.0; for (int j = 0; j < L; j++) s += G[l * L + j] * om[j]; ogo += om[l] * s; }
        double rho_i = 1.0 + c->nu * ogo, uRu_i = 0.0;
        for (int a = 0; a < m; a++) for (int b = 0; b < m; b++) uRu_i += ui[a] * c->R[a * m + b] * ui[b];
        double delta_i = owc + c->PxQx[i] + uRu_i, inv = 1.0 / rho_i, w = delta_i * inv, coef = owc * inv;
        for (int l = 0; l < L; l++) { ext[l] += w * om[l]; act[l] += coef * (-2.0 * sg[l]); }
        sq += delta_i * delta_i;
        if (exc)
            for (int a = 0; a < L; a++) for (int b = 0; b < L; b++) exc[a * L + b] += om[a] / rho_i * om[b];
    }

    /* eq:observer and eq:ThetaUpdate (identifier.observer_rate, parameter_rate[_published]) */
    double xt[n];
    for (int k = 0; k < n; k++) xt[k] = x[k] - x_hat[k];
    for (int k = 0; k < n; k++) {
        double gu_k = 0.0, kx = 0.0;
        for (int j = 0; j < m; j++) gu_k += g[k * m + j] * u[j];
        for (int q = 0; q < n; q++) kx += c->k_x[k * n + q] * xt[q];
        x_hat_dot[k] = (f_hat[k] + gu_k) + kx;
    }
    const int64_t count = c->Hint[CV_HINT_COUNT];
    double r[p];                                     /* b - S theta */
    for (int a = 0; a < p; a++) { double s = 0.0; for (int b = 0; b < p; b++) s += c->HS[a * p + b] * theta[b]; r[a] = c->Hb[a] - s; }
    for (int a = 0; a < p; a++) {
        double gr = 0.0; for (int b = 0; b < p; b++) gr += c->Gamma_theta[a * p + b] * r[b];
        if (c->paper) {
            double gy = 0.0;
            for (int b = 0; b < p; b++) { double yx = 0.0; for (int k = 0; k < n; k++) yx += Y[k * p + b] * xt[k]; gy += c->Gamma_theta[a * p + b] * yx; }
            theta_dot[a] = gy + c->k_theta * gr;
        } else
            theta_dot[a] = count ? (c->k_theta / (double)count) * gr : 0.0;
    }

    /* eq:criticupdate (critic.gamma_norm, gamma_rate[_published], critic_rate) */
    double fro = 0.0;
    for (int k = 0; k < L * L; k++) fro += G[k] * G[k];
    double gnorm = sqrt(fro);
    if (gnorm > c->Gamma_bar && isfinite(gnorm)) {
        double A[L * L], w[L];
        memcpy(A, G, sizeof A);
        cv_jacobi(L, A, NULL, w);
        gnorm = 0.0;
        for (int l = 0; l < L; l++) if (fabs(w[l]) > gnorm) gnorm = fabs(w[l]);
    }
    for (int a = 0; a < L; a++)
        for (int b = 0; b < L; b++)
            G_dot[a * L + b] = gnorm > c->Gamma_bar ? 0.0
                : c->paper ? c->beta * G[a * L + b] - c->eta_c1 * (Go[a] * Go[b]) / rho
                           : c->beta * G[a * L + b] - (Go[a] * Go[b]) / (rho * rho);
    double v[L];
    for (int l = 0; l < L; l++) v[l] = c->eta_c1 * omega[l] * (delta / rho) + (N ? c->eta_c2 * (ext[l] / (double)N) : 0.0);
    for (int a = 0; a < L; a++) { double s = 0.0; for (int b = 0; b < L; b++) s += G[a * L + b] * v[b]; Wc_dot[a] = -s; }

    /* eq:actorupdate (actor.actor_rate, with G_sigma Wa = -2 sigma' g u), or the reduced law */
    for (int l = 0; l < L; l++) {
        if (c->full_actor) {
            double own = c->eta_c1 * (-2.0 * sgu[l]) * oWc / (4.0 * rho);
            if (N) own += c->eta_c2 / (4.0 * (double)N) * act[l];
            Wa_dot[l] = -c->eta_a1 * (Wa[l] - Wc[l]) - c->eta_a2 * Wa[l] + own;
        } else
            Wa_dot[l] = c->eta_a1 * (Wc[l] - Wa[l]);
    }

    if (row) {                                       /* Recorder's row, Controller.diagnostics */
        row[CV_ROW_T] = t;
        memcpy(row + CV_ROW_X, x, sizeof(double) * CV_ROW_X_SIZE);
        memcpy(row + CV_ROW_U, u, sizeof(double) * CV_ROW_U_SIZE);
        memcpy(row + CV_ROW_X_HAT, x_hat, sizeof(double) * CV_ROW_X_HAT_SIZE);
        memcpy(row + CV_ROW_THETA, theta, sizeof(double) * CV_ROW_THETA_SIZE);
        memcpy(row + CV_ROW_WC, Wc, sizeof(double) * CV_ROW_WC_SIZE);
        memcpy(row + CV_ROW_WA, Wa, sizeof(double) * CV_ROW_WA_SIZE);
        row[CV_ROW_BELLMAN_ERROR] = delta;
        row[CV_ROW_BELLMAN_ERROR_POINTS_RMS] = N ? sqrt(sq / (double)N) : 0.0;
        row[CV_ROW_HISTORY_LAMBDA_MIN] = *c->Hlam;
        memcpy(row + CV_ROW_GAMMA, G, sizeof(double) * CV_ROW_GAMMA_SIZE);
        if (N) for (int k = 0; k < L * L; k++) exc[k] /= (double)N;
    }
    if (!c->learning) memset(zdot, 0, sizeof(double) * CV_Z_SIZE);
    if (status == CV_OK && !(cv_finite(CV_Z_SIZE, zdot) && cv_finite(m, u))) status = CV_NOT_FINITE;
    return status;
}

/* ---- the history stack (identifier.HistoryStack) --------------------------------- */

/* HistoryStack._recompute: S, b, the eigen-decomposition of S and lambda_min (eq:RankCond). */
static void cv_recompute(cv_ctx *c)
{
    const int64_t k = c->Hint[CV_HINT_COUNT];
    memset(c->HS, 0, sizeof(double) * p * p);
    memset(c->Hb, 0, sizeof(double) * p);
    for (int64_t j = 0; j < k; j++) {
        for (int a = 0; a < p * p; a++) c->HS[a] += c->HYtY[j * p * p + a];
        for (int a = 0; a < p; a++) {
            double s = 0.0;
            for (int r = 0; r < n; r++) s += c->HY[(j * n + r) * p + a] * c->Hd[j * n + r];
            c->Hb[a] += s;
        }
    }
    double A[p * p];
    memcpy(A, c->HS, sizeof A);
    cv_jacobi(p, A, c->Hvec, c->Hval);
    *c->Hlam = cv_min(p, c->Hval);
    c->Hint[CV_HINT_VERSION] += 1;
}

/* HistoryStack.offer of (Yc, dc). While the stack fills, the sample is appended;
 * afterwards it replaces the stored sample whose replacement gives the largest
 * lambda_min(S - Y_j'Y_j + Yc'Yc), if that exceeds lambda_min(S) (1 + 1e-12).
 * The eigenvalue problems are solved only for the candidates that can win: for the
 * eigenpairs (w_k, v_k) of S, v_k'(S - Y_j'Y_j + Yc'Yc)v_k = w_k - |Y_j v_k|^2 + |Yc v_k|^2
 * bounds lambda_min of that candidate from above (Rayleigh), so a candidate whose bound
 * is below the threshold (less a rounding margin) can neither win nor be accepted.
 * Returns 1 when stored. */
int cv_offer(cv_ctx *c, const double *Yc, const double *dc)
{
    double C[p * p];
    for (int a = 0; a < p; a++)
        for (int b = 0; b < p; b++) {
            double s = 0.0;
            for (int r = 0; r < n; r++) s += Yc[r * p + a] * Yc[r * p + b];
            C[a * p + b] = s;
        }
    int64_t j;
    if (c->Hint[CV_HINT_COUNT] < c->M) {
        j = c->Hint[CV_HINT_COUNT]++;
    } else {
        const double lam0 = *c->Hlam, threshold = lam0 * (1 + 1e-12);
        double trS = 0.0, trC = 0.0, gain[p];
        for (int a = 0; a < p; a++) { trS += fabs(c->HS[a * p + a]); trC += C[a * p + a]; }
        const double margin = 1e-9 * (trS + trC);
        for (int k = 0; k < p; k++) {                /* |Yc v_k|^2 */
            double s = 0.0;
            for (int r = 0; r < n; r++) { double y = 0.0; for (int a = 0; a < p; a++) y += Yc[r * p + a] * c->Hvec[a * p + k]; s += y * y; }
            gain[k] = s;
        }
        double best = -INFINITY;
        j = -1;
        for (int64_t i = 0; i < c->M; i++) {
            double bound = INFINITY;
            const double *Yi = c->HY + i * n * p;
            for (int k = 0; k < p; k++) {
                double s = 0.0;
                for (int r = 0; r < n; r++) { double y = 0.0; for (int a = 0; a < p; a++) y += Yi[r * p + a] * c->Hvec[a * p + k]; s += y * y; }
                double b = c->Hval[k] - s + gain[k];
                if (b < bound) bound = b;
            }
            if (bound < threshold - margin || bound <= best - margin) continue;
            double A[p * p], w[p];
            for (int a = 0; a < p * p; a++) A[a] = c->HS[a] - c->HYtY[i * p * p + a] + C[a];
            cv_jacobi(p, A, NULL, w);
            c->Hint[CV_HINT_SOLVED] += 1;
            double lam = cv_min(p, w);
            if (lam > best) { best = lam; j = i; }
        }
        if (j < 0 || best <= threshold) return 0;
        c->Hint[CV_HINT_REPLACEMENTS] += 1;
    }
    memcpy(c->HY + j * n * p, Yc, sizeof(double) * n * p);
    memcpy(c->Hd + j * n, dc, sizeof(double) * n);
    memcpy(c->HYtY + j * p * p, C, sizeof C);
    cv_recompute(c);
    return 1;
}

/* stepper.Sampler._filtered: the terms at the newest sample x_buf[W-1] into T_buf; once
 * the window is full the sample of identifier.Window,
 *     Y_c = sum_k b_k Y_k,  d_c = sum_k c_k x_k - sum_k b_k f0_k - sum_k g_k (now_k u_k + prev_k u_(k-1)),
 * is offered. Returns as cv_sample. */
static int cv_window_sample(cv_ctx *c)
{
    const int64_t W = c->W;
    memmove(c->T_buf, c->T_buf + NT, sizeof(double) * (W - 1) * NT);
    double *Tw = c->T_buf + (W - 1) * NT;
    cv_terms(c->x_buf + (W - 1) * n, Tw);
    if (!cv_finite(NT, Tw)) return -1;
    if (++*c->sg_count < W) return 0;
    double Yc[n * p], dx[n], f[n], gu[n], dc[n];
    memset(Yc, 0, sizeof Yc); memset(dx, 0, sizeof dx); memset(f, 0, sizeof f); memset(gu, 0, sizeof gu);
    for (int64_t k = 0; k < W; k++) {
        const double *T = c->T_buf + k * NT, *f0 = T, *Y = T + n, *g = T + n + n * p;
        const double *xk = c->x_buf + k * n, *uk = c->u_buf + k * m, *up = k ? uk - m : uk;
        const double wc = c->w_x[k], wb = c->w_b[k], wn = c->w_now[k], wp = k ? c->w_prev[k] : 0.0;
        double v[m];
        for (int j = 0; j < m; j++) v[j] = wn * uk[j] + wp * up[j];
        for (int r = 0; r < n; r++) {
            double s = 0.0;
            for (int j = 0; j < m; j++) s += g[r * m + j] * v[j];
            gu[r] += s;
            dx[r] += wc * xk[r];
            f[r] += wb * f0[r];
            for (int q = 0; q < p; q++) Yc[r * p + q] += wb * Y[r * p + q];
        }
    }
    for (int r = 0; r < n; r++) dc[r] = (dx[r] - f[r]) - gu[r];
    return cv_offer(c, Yc, dc);
}

/* simulation.Sampler.sample at time t: nothing before sample_from (history.start); then,
 * with `xdot` NULL, push (x, u) into the window and, once it is full, offer its sample:
 * with `centred` the Savitzky-Golay derivative at the centre with the centre's (x, u),
 * else cv_window_sample's; with `xdot` given offer (x, u, xdot).
 * Returns 1 stored, 0 not stored or not yet offered, -1 when the model terms at the
 * offered state (filtered window: the newest state) are not finite (Python then names the
 * culprit). */
int cv_sample(cv_ctx *c, double t, const double *x, const double *u, const double *xdot)
{
    const double *xs = x, *us = u;
    double d[n];
    if (t < c->sample_from) return 0;
    if (!xdot) {
        const int64_t W = c->W;
        memmove(c->x_buf, c->x_buf + n, sizeof(double) * (W - 1) * n);
        memmove(c->u_buf, c->u_buf + m, sizeof(double) * (W - 1) * m);
        memcpy(c->x_buf + (W - 1) * n, x, sizeof(double) * n);
        memcpy(c->u_buf + (W - 1) * m, u, sizeof(double) * m);
        if (!c->centred) return cv_window_sample(c);
        if (++*c->sg_count < W) return 0;
        for (int k = 0; k < n; k++) {
            double s = 0.0;
            for (int64_t w = 0; w < W; w++) s += c->w_x[w] * c->x_buf[w * n + k];
            d[k] = s;
        }
        const int64_t centre = (W - 1) / 2;
        xs = c->x_buf + centre * n;
        us = c->u_buf + centre * m;
        xdot = d;
    }
    double T[NT], dc[n];
    cv_terms(xs, T);
    if (!cv_finite(NT, T)) return -1;
    const double *f0 = T, *Y = T + n, *g = T + n + n * p;
    for (int k = 0; k < n; k++) {
        double s = 0.0;
        for (int j = 0; j < m; j++) s += g[k * m + j] * us[j];
        dc[k] = (xdot[k] - f0[k]) - s;
    }
    return cv_offer(c, Y, dc);
}

/* ---- the master step's explicit updates (integrators.Euler, integrators.Imex) ---- */

/* Controller.parameter_jacobian, once per stack version: imex = (I - dt J)^-1 with
 * J = -k_theta Gamma_theta S (divided by the count in the published variant). */
void cv_imex_prepare(cv_ctx *c, double dt)
{
    if (*c->imex_version == c->Hint[CV_HINT_VERSION]) return;
    const int64_t count = c->Hint[CV_HINT_COUNT];
    double f = c->paper ? c->k_theta : (count ? c->k_theta / (double)count : 0.0), A[p * p];
    for (int a = 0; a < p; a++)
        for (int b = 0; b < p; b++) {
            double s = 0.0;
            for (int k = 0; k < p; k++) s += c->Gamma_theta[a * p + k] * c->HS[k * p + b];
            A[a * p + b] = (a == b ? 1.0 : 0.0) + dt * f * s;
        }
    if (!cv_inverse(p, A, c->imex)) {             /* cannot happen for PSD S; keep explicit */
        memset(c->imex, 0, sizeof(double) * p * p);
        for (int a = 0; a < p; a++) c->imex[a * p + a] = 1.0;
    }
    *c->imex_version = c->Hint[CV_HINT_VERSION];
}

/* y += dt dy over `size` entries; with `theta_at` >= 0 the p entries from there take the
 * linearly implicit step y_b += dt (I - dt J)^-1 dy_b of integrators.Imex instead.
 * Returns CV_NOT_FINITE, leaving y as it is, when one of the first `nf` rates (the FMU's
 * derivatives) is not finite. */
int cv_advance(const cv_ctx *c, double *y, const double *dy, int64_t size, double dt, int64_t theta_at, int64_t nf)
{
    if (!cv_finite((int)nf, dy)) return CV_NOT_FINITE;
    for (int64_t k = 0; k < size; k++)
        if (theta_at < 0 || k < theta_at || k >= theta_at + p) y[k] += dt * dy[k];
    if (theta_at >= 0) {
        double s[p];
        for (int a = 0; a < p; a++) { double v = 0.0; for (int b = 0; b < p; b++) v += c->imex[a * p + b] * dy[theta_at + b]; s[a] = v; }
        for (int a = 0; a < p; a++) y[theta_at + a] += dt * s[a];
    }
    return CV_OK;
}

/* One Co-Simulation step of the controller (the fused form of stepper.Stepper.step, called
 * by master.c's cv_master_cs or stepper.KernelStepper.stepping): the rates at (t, x, z),
 * then, unless `last` or the rates returned a nonzero status, the imex matrix, the
 * sampler's step (from t = sample_from on) and the update of z. Returns the status of
 * cv_rates, or CV_SAMPLE_NOT_FINITE when the model terms at the sampled state are not
 * finite. */
int cv_step_cs(cv_ctx *c, double t, const double *x, double *z, const double *probe, double *zdot, double *u,
               double *row, double dt, int64_t theta_at, int64_t last)
{
    int status = cv_rates(c, t, x, z, probe, zdot, u, row);
    if (status || last) return status;
    if (theta_at >= 0) cv_imex_prepare(c, dt);
    if (cv_sample(c, t, x, u, NULL) < 0) return CV_SAMPLE_NOT_FINITE;
    cv_advance(c, z, zdot, CV_Z_SIZE, dt, theta_at, 0);
    return CV_OK;
}

/* The model terms alone (for tests and the point-rate benchmark). */
void cv_terms_at(const double *x, double *T) { cv_terms(x, T); }
int cv_sizes(int64_t *out) { out[0] = n; out[1] = p; out[2] = m; out[3] = L; out[4] = NT; return 0; }
