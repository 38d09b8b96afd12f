/* cladp-verify: the learned policy of eq:Vu, u = -1/2 R^-1 g(x)' sigma'(x)' Wa, as the
 * callbacks of model.h, under the FMI 2.0 or FMI 3.0 layer (layer.c with fmi2.c or
 * fmi3.c); placed after the value references (generated from the model description's
 * rows, export.policy.variables), model.h, the generated cv_terms (CV_N, CV_P, CV_M, CV_L)
 * and inverse.c. The Float value references: 0 time, then the blocks VR_X (the inputs x,
 * n), VR_U (the outputs u, m), VR_WA (the parameters Wa, L) and VR_R (the parameters R,
 * m x m, row-major). No states, no events: the outputs follow the inputs. */
#include <math.h>
#include <string.h>

enum { n = CV_N, m = CV_M, L = CV_L, NT = CV_NT };
/* The generated value references have the blocks in this order and size (a compile error if not). */
typedef char cv_value_references_check[(VR_X == 1 && VR_U == VR_X + n && VR_WA == VR_U + m && VR_R == VR_WA + L
                                        && N_FLOAT == VR_R + m * m && N_INT == 0) ? 1 : -1];
static const double CV_START[N_FLOAT] = { CV_START_VALUES };

struct Model {
    double v[N_FLOAT];           /* v[vr]; v[0] is time */
    double Rinv[m * m];
    int initialized;             /* R inverted into Rinv, the parameters fixed */
};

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

/* The outputs at the inputs: NULL, or why not. Before initialization they are the
 * policy at the values set so far, when it can be computed (else they stay as they are). */
static const char *cv_outputs(Model *p)
{
    if (p->initialized)
        return cv_policy(p->v + VR_X, p->v + VR_WA, p->Rinv, p->v + VR_U) ? NULL : "the policy is not finite at the inputs";
    double Rinv[m * m], u[m];
    if (cv_invert_R(p->v + VR_R, Rinv) && cv_policy(p->v + VR_X, p->v + VR_WA, Rinv, u))
        memcpy(p->v + VR_U, u, sizeof u);
    return NULL;
}

static void model_reset(Model *p)
{
    memcpy(p->v, CV_START, sizeof p->v);
    p->initialized = 0;
}

static void model_start(Model *p, double t0) { p->v[0] = t0; }

static const char *model_initialize(Model *p)
{
    if (!cv_invert_R(p->v + VR_R, p->Rinv)) return "R is singular";
    p->initialized = 1;
    return cv_outputs(p);
}

static const char *model_get_float(Model *p, unsigned vr, double *out)
{
    if (vr >= VR_U && vr < VR_WA) {
        const char *why = cv_outputs(p);
        if (why) return why;
    }
    *out = p->v[vr];
    return NULL;
}

static const char *model_set_float(Model *p, unsigned vr, double value)
{
    if (vr == 0 || (vr >= VR_U && vr < VR_WA)) return "not an input or a parameter";
    if (p->initialized && vr >= VR_WA) return "parameters are fixed after initialization";
    p->v[vr] = value;
    return NULL;
}

/* The FMU state is the whole Model (plain values). */
#define MODEL_STATE_SIZE sizeof(Model)
static void model_save(const Model *p, void *state) { memcpy(state, p, sizeof(Model)); }
static void model_restore(Model *p, const void *state) { memcpy(p, state, sizeof(Model)); }

static double model_time(const Model *p) { return p->v[0]; }
static void model_set_time(Model *p, double t) { p->v[0] = t; }

/* Co-Simulation: the outputs follow the inputs at every communication point. */
static const char *model_step(Model *p, double t, double h, char *why, size_t size)
{
    (void)why; (void)size;
    if (h < 0) return "negative communication step";
    p->v[0] = t + h;
    return NULL;
}
