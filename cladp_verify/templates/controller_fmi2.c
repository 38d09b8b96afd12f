/* cladp-verify: the learning controller as an FMI 2.0 Co-Simulation FMU.
 *
 * The concurrent-learning actor-critic of Kamalapurkar, Walters and Dixon (observer
 * eq:observer, identifier eq:ThetaUpdate with its history stack eq:RankCond, critic
 * eq:criticupdate, actor eq:actorupdate, policy eq:Vu), stepped exactly as the toolkit's
 * Co-Simulation loop steps it (simulation._run_cs_compiled): at each communication point
 * the master sets the measured state x and reads the control u = policy + probe, computed
 * by cv_rates at (t, x, z); fmi2DoStep then offers the sample to the history stack
 * (cv_sample, Savitzky-Golay derivative) and advances z with the scenario's integrator,
 * x held over the step. Everything else is kernel.c, the same file the toolkit compiles.
 *
 * Above this file the export writes: the generated cv_terms (CV_N, CV_P, CV_M, CV_L), the
 * run's constants (CV_* sizes and flags, the point terms cv_Pc, cv_PA, cv_PBg, cv_PxQx,
 * the cost cv_Q, cv_R, cv_Rinv, the Savitzky-Golay coefficients cv_sg, the probe) and the
 * parameters' start values cv_start, and inverse.c and kernel.c.
 *
 * Value references (Real): 0 time; then x (n inputs), u (m outputs), z (outputs:
 * x_hat n, theta p, Wc L, Wa L, Gamma L x L), delta and lambda_min (outputs), and the
 * parameters: the eight scalar gains, history_start, k_x (n x n), Gamma_theta (p x p)
 * and the initial z. Integer outputs: 1 history_count, 2 history_replacements.
 */
#include <stdio.h>
#include <stdlib.h>
#include "fmi2Functions.h"

#define NZ (n + p + 2 * L + L * L)
#define NS 9                 /* scalar parameters: the eight gains and history_start */
#define NPAR (NS + n * n + p * p + NZ)
#define DIM(k) ((k) > 0 ? (k) : 1)
enum { VR_X = 1, VR_U = VR_X + CV_N, VR_Z = VR_U + CV_M, VR_DELTA = VR_Z + CV_N + CV_P + 2 * CV_L + CV_L * CV_L,
       VR_LAMBDA = VR_DELTA + 1, VR_PAR = VR_LAMBDA + 1,
       N_VR = VR_PAR + 9 + CV_N * CV_N + CV_P * CV_P + CV_N + CV_P + 2 * CV_L + CV_L * CV_L,
       ROW = 1 + 2 * CV_N + CV_M + CV_P + 2 * CV_L + 3 + 2 * CV_L * CV_L,
       HM = DIM(CV_HISTORY), WN = DIM(CV_WINDOW) };

/* What the controller holds between steps: fixed-size arrays only, so that
 * fmi2GetFMUstate is one copy of this struct. */
typedef struct {
    int64_t steps;             /* completed communication steps: t = t0 + steps dt */
    double t0;
    double x[n], u[m], z[NZ], zdot[NZ];
    double par[NPAR];          /* gains, history_start, k_x, Gamma_theta, z0 */
    double HY[HM * n * p], Hd[HM * n], HYtY[HM * p * p], HS[p * p], Hb[p], Hvec[p * p], Hval[p];
    int64_t Hint[4];
    double Hlam[1];
    double x_buf[WN * n], u_buf[WN * m];
    int64_t sg_count[1];
    double imex[p * p];
    int64_t imex_version[1];
    double row[ROW];
    double probe[m];
    int fresh;                 /* zdot, u are the rates at (t, x, z) */
    int rows_fresh;            /* row is the recorder's row at (t, x, z) */
    int initialized, failed;
} State;

typedef struct {
    State s;
    cv_ctx ctx;
    fmi2CallbackFunctions cb;
    char name[128];
} Instance;

static fmi2Status fail(Instance *c, const char *fn, const char *why)
{
    if (c) {
        c->s.failed = 1;
        if (c->cb.logger) c->cb.logger(c->cb.componentEnvironment, c->name, fmi2Error, "logStatusError", "%s: %s", fn, why);
    }
    return fmi2Error;
}

static double now(const Instance *c) { return c->s.t0 + (double)c->s.steps * CV_DT; }

/* baseline.Probing: sum_k a_k sin(w_k t + phi_k + 0.7 j) on input j, decaying, off after off_time. */
static const double *probe_at(Instance *c, double t)
{
#if CV_PROBES > 0
    for (int j = 0; j < m; j++) {
        double s = 0.0;
        if (!(CV_PROBE_OFF >= 0.0 && t >= CV_PROBE_OFF))
            for (int k = 0; k < CV_PROBES; k++) s += cv_probe_a[k] * sin(cv_probe_w[k] * t + cv_probe_p[k] + 0.7 * j);
        c->s.probe[j] = s;
    }
    if (CV_PROBE_DECAY > 0.0) for (int j = 0; j < m; j++) c->s.probe[j] *= exp(-t / CV_PROBE_DECAY);
    return c->s.probe;
#else
    (void)c; (void)t;
    return NULL;
#endif
}

/* The gains of the parameters into the kernel's context (kernel.Context, field by field). */
static void bind(Instance *c)
{
    State *s = &c->s;
    cv_ctx *k = &c->ctx;
    const double *g = s->par;
    k->N = CV_POINTS; k->M = CV_HISTORY; k->W = CV_WINDOW; k->paper = CV_PAPER; k->full_actor = CV_FULL_ACTOR;
    k->learning = CV_LEARNING;
    k->eta_c1 = g[0]; k->eta_c2 = g[1]; k->eta_a1 = g[2]; k->eta_a2 = g[3];
    k->beta = g[4]; k->nu = g[5]; k->Gamma_bar = g[6]; k->k_theta = g[7];
    k->x_limit = CV_X_LIMIT; k->w_limit = CV_W_LIMIT;
    k->sample_from = g[8];
    k->k_x = s->par + NS; k->Gamma_theta = s->par + NS + n * n;
    k->Q = cv_Q; k->R = cv_R; k->Rinv = cv_Rinv;
    k->Pc = cv_Pc; k->PA = cv_PA; k->PBg = cv_PBg; k->PxQx = cv_PxQx;
    k->HY = s->HY; k->Hd = s->Hd; k->HYtY = s->HYtY; k->HS = s->HS; k->Hb = s->Hb; k->Hvec = s->Hvec; k->Hval = s->Hval;
    k->Hint = s->Hint; k->Hlam = s->Hlam; k->sg_coeffs = cv_sg; k->x_buf = s->x_buf; k->u_buf = s->u_buf;
    k->sg_count = s->sg_count; k->imex = s->imex; k->imex_version = s->imex_version;
}

/* The state at t0: z = z0, an empty history stack and window (as simulation.build_controller). */
static void start(Instance *c)
{
    State *s = &c->s;
    memcpy(s->z, s->par + NS + n * n + p * p, sizeof s->z);
    memset(s->HY, 0, sizeof s->HY); memset(s->Hd, 0, sizeof s->Hd); memset(s->HYtY, 0, sizeof s->HYtY);
    memset(s->HS, 0, sizeof s->HS); memset(s->Hb, 0, sizeof s->Hb);
    memset(s->Hvec, 0, sizeof s->Hvec); memset(s->Hval, 0, sizeof s->Hval);
    memset(s->Hint, 0, sizeof s->Hint); s->Hlam[0] = 0.0;
    memset(s->x_buf, 0, sizeof s->x_buf); memset(s->u_buf, 0, sizeof s->u_buf); s->sg_count[0] = 0;
    memset(s->imex, 0, sizeof s->imex);
    for (int a = 0; a < p; a++) s->imex[a * p + a] = 1.0;
    s->imex_version[0] = -1;
    s->steps = 0;
    s->fresh = s->rows_fresh = 0;
}

/* The rates at (t, x, z) (and, with `row`, the recorder's row): 0, or why not. */
static const char *rates(Instance *c, int row)
{
    State *s = &c->s;
    if (s->fresh && (!row || s->rows_fresh)) return NULL;
    if (!s->initialized) memcpy(s->z, s->par + NS + n * n + p * p, sizeof s->z);
    bind(c);
    double t = now(c);
    int status = cv_rates(&c->ctx, t, s->x, s->z, probe_at(c, t), s->zdot, s->u, row ? s->row : NULL);
    if (status == 1) return "diverged: the state or a controller weight left its divergence limit (or is not finite)";
    if (status == 2) return "a rate of the controller or the control is not finite";
    s->fresh = 1;
    s->rows_fresh = row;
    return NULL;
}

/* integrators.RK4 over z with x held, k1 = the rates the master already read. */
static const char *rk4(Instance *c, double t, double h)
{
    State *s = &c->s;
    double k1[NZ], k2[NZ], k3[NZ], k4[NZ], y[NZ], u[m];
    memcpy(k1, s->zdot, sizeof k1);
    for (int i = 0; i < NZ; i++) y[i] = s->z[i] + h / 2 * k1[i];
    if (cv_rates(&c->ctx, t + h / 2, s->x, y, probe_at(c, t + h / 2), k2, u, NULL) == 2) return "a stage rate is not finite";
    for (int i = 0; i < NZ; i++) y[i] = s->z[i] + h / 2 * k2[i];
    if (cv_rates(&c->ctx, t + h / 2, s->x, y, probe_at(c, t + h / 2), k3, u, NULL) == 2) return "a stage rate is not finite";
    for (int i = 0; i < NZ; i++) y[i] = s->z[i] + h * k3[i];
    if (cv_rates(&c->ctx, t + h, s->x, y, probe_at(c, t + h), k4, u, NULL) == 2) return "a stage rate is not finite";
    for (int i = 0; i < NZ; i++) s->z[i] = s->z[i] + h / 6 * (((k1[i] + 2 * k2[i]) + 2 * k3[i]) + k4[i]);
    return NULL;
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t k, const fmi2String cat[])
{ (void)on; (void)k; (void)cat; return c ? fmi2OK : fmi2Error; }

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String res,
                              const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean logging)
{
    (void)res; (void)visible; (void)logging;
    if (!cb || !guid || strcmp(guid, CV_GUID) != 0 || type != fmi2CoSimulation) return NULL;
    Instance *c = (Instance *)calloc(1, sizeof(Instance));
    if (!c) return NULL;
    c->cb = *cb;
    strncpy(c->name, name ? name : "controller", sizeof(c->name) - 1);
    memcpy(c->s.par, cv_start, sizeof c->s.par);
    start(c);
    return c;
}

void fmi2FreeInstance(fmi2Component c) { free(c); }
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real t0, fmi2Boolean sd, fmi2Real t1)
{ (void)td; (void)tol; (void)sd; (void)t1; if (!c) return fmi2Error; ((Instance *)c)->s.t0 = t0; return fmi2OK; }
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return c ? fmi2OK : fmi2Error; }

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    Instance *p_ = (Instance *)c;
    if (!p_) return fmi2Error;
    start(p_);
    bind(p_);
    p_->s.initialized = 1;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) { return c ? fmi2OK : fmi2Error; }
fmi2Status fmi2Reset(fmi2Component c)
{
    Instance *i = (Instance *)c;
    if (!i) return fmi2Error;
    memcpy(i->s.par, cv_start, sizeof i->s.par);
    i->s.initialized = i->s.failed = 0;
    start(i);
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t k, fmi2Real value[])
{
    Instance *i = (Instance *)c;
    if (!i) return fmi2Error;
    State *s = &i->s;
    for (size_t j = 0; j < k; j++) {
        const fmi2ValueReference r = vr[j];
        if (r >= N_VR) return fail(i, "fmi2GetReal", "unknown value reference");
        if ((r >= VR_U && r < VR_Z) || r == VR_DELTA) {           /* depend on the inputs */
            const char *why = rates(i, r == VR_DELTA);
            if (why) return fail(i, "fmi2GetReal", why);
        }
        value[j] = r == 0 ? now(i)
                 : r < VR_U ? s->x[r - VR_X]
                 : r < VR_Z ? s->u[r - VR_U]
                 : r < VR_DELTA ? (s->initialized ? s->z[r - VR_Z] : s->par[NS + n * n + p * p + (r - VR_Z)])
                 : r == VR_DELTA ? s->row[1 + 2 * n + m + p + 2 * L]
                 : r == VR_LAMBDA ? s->Hlam[0]
                 : s->par[r - VR_PAR];
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t k, const fmi2Real value[])
{
    Instance *i = (Instance *)c;
    if (!i) return fmi2Error;
    for (size_t j = 0; j < k; j++) {
        const fmi2ValueReference r = vr[j];
        if (r >= VR_X && r < VR_U) { i->s.x[r - VR_X] = value[j]; i->s.fresh = 0; continue; }
        if (r < VR_PAR || r >= N_VR) return fail(i, "fmi2SetReal", "not an input or a parameter");
        if (i->s.initialized) return fail(i, "fmi2SetReal", "parameters are fixed after initialization");
        i->s.par[r - VR_PAR] = value[j];
        i->s.fresh = 0;
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t k, fmi2Integer v[])
{
    Instance *i = (Instance *)c;
    if (!i) return fmi2Error;
    for (size_t j = 0; j < k; j++) {
        if (vr[j] < 1 || vr[j] > 2) return fail(i, "fmi2GetInteger", "unknown value reference");
        v[j] = (fmi2Integer)i->s.Hint[vr[j] - 1];            /* count, replacements */
    }
    return fmi2OK;
}

#define NONE(fn, ...) fmi2Status fn(__VA_ARGS__)
static fmi2Status no_values(fmi2Component c, size_t k) { return (c && k == 0) ? fmi2OK : fmi2Error; }
NONE(fmi2GetBoolean, fmi2Component c, const fmi2ValueReference vr[], size_t k, fmi2Boolean v[]) { (void)vr; (void)v; return no_values(c, k); }
NONE(fmi2GetString, fmi2Component c, const fmi2ValueReference vr[], size_t k, fmi2String v[]) { (void)vr; (void)v; return no_values(c, k); }
NONE(fmi2SetInteger, fmi2Component c, const fmi2ValueReference vr[], size_t k, const fmi2Integer v[]) { (void)vr; (void)v; return no_values(c, k); }
NONE(fmi2SetBoolean, fmi2Component c, const fmi2ValueReference vr[], size_t k, const fmi2Boolean v[]) { (void)vr; (void)v; return no_values(c, k); }
NONE(fmi2SetString, fmi2Component c, const fmi2ValueReference vr[], size_t k, const fmi2String v[]) { (void)vr; (void)v; return no_values(c, k); }

/* The FMU state is the State struct: a master can save, restore and serialize it. */
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *out)
{
    Instance *i = (Instance *)c;
    if (!i || !out) return fmi2Error;
    State *copy = *out ? (State *)*out : (State *)malloc(sizeof(State));
    if (!copy) return fail(i, "fmi2GetFMUstate", "out of memory");
    memcpy(copy, &i->s, sizeof(State));
    *out = copy;
    return fmi2OK;
}
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate st)
{
    Instance *i = (Instance *)c;
    if (!i || !st) return fmi2Error;
    memcpy(&i->s, st, sizeof(State));
    bind(i);
    return fmi2OK;
}
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *st)
{ if (!c || !st) return fmi2Error; free(*st); *st = NULL; return fmi2OK; }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate st, size_t *k)
{ (void)st; if (!c || !k) return fmi2Error; *k = sizeof(State); return fmi2OK; }
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate st, fmi2Byte b[], size_t k)
{
    if (!c || !st || k != sizeof(State)) return fail((Instance *)c, "fmi2SerializeFMUstate", "wrong size");
    memcpy(b, st, sizeof(State));
    return fmi2OK;
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t k, fmi2FMUstate *st)
{
    if (!c || !st || k != sizeof(State)) return fail((Instance *)c, "fmi2DeSerializeFMUstate", "wrong size");
    return fmi2GetFMUstate(c, st) == fmi2OK ? (memcpy(*st, b, sizeof(State)), fmi2OK) : fmi2Error;
}
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference a[], size_t na, const fmi2ValueReference b[],
                                        size_t nb, const fmi2Real dv[], fmi2Real out[])
{ (void)a; (void)na; (void)b; (void)nb; (void)dv; (void)out; return fail((Instance *)c, "fmi2GetDirectionalDerivative", "not supported"); }

/* Co-Simulation. */
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t k, const fmi2Integer o[], const fmi2Real v[])
{ (void)vr; (void)k; (void)o; (void)v; return fail((Instance *)c, "fmi2SetRealInputDerivatives", "not supported"); }
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t k, const fmi2Integer o[], fmi2Real v[])
{ (void)vr; (void)k; (void)o; (void)v; return fail((Instance *)c, "fmi2GetRealOutputDerivatives", "not supported"); }

/* One communication step from t: the sample offered to the history stack, then z advanced
 * over h with x held (simulation._run_cs_compiled, kernel.c's cv_step_cs after its rates). */
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no)
{
    (void)no;
    Instance *i = (Instance *)c;
    if (!i) return fmi2Error;
    State *s = &i->s;
    char why[200];
    if (!s->initialized || s->failed) return fail(i, "fmi2DoStep", s->failed ? "the controller failed before" : "not initialized");
    if (fabs(h - CV_DT) > 1e-9 * CV_DT) {
        snprintf(why, sizeof why, "the communication step must be the scenario's dt = %.17g (got %.17g)", CV_DT, h);
        return fail(i, "fmi2DoStep", why);
    }
    if (fabs(t - now(i)) > 1e-9 * CV_DT + 1e-12 * fabs(t)) {
        snprintf(why, sizeof why, "the communication point %.17g is not the controller's time %.17g", t, now(i));
        return fail(i, "fmi2DoStep", why);
    }
    const char *bad = rates(i, 0);
    if (bad) return fail(i, "fmi2DoStep", bad);
    const double tk = now(i);
    if (CV_INTEGRATOR == 1) cv_imex_prepare(&i->ctx, CV_DT);        /* J from the stack the rates saw */
    if (tk >= i->ctx.sample_from && cv_sample(&i->ctx, s->x, s->u, NULL) < 0)
        return fail(i, "fmi2DoStep", "the model's terms are not finite at the sampled state");
    if (CV_INTEGRATOR == 2) {
        bad = rk4(i, tk, CV_DT);
        if (bad) return fail(i, "fmi2DoStep", bad);
    } else
        cv_advance(&i->ctx, s->z, s->zdot, NZ, CV_DT, CV_INTEGRATOR == 1 ? n : -1, 0);
    s->steps += 1;
    s->fresh = s->rows_fresh = 0;
    return fmi2OK;
}
fmi2Status fmi2CancelStep(fmi2Component c) { return c ? fmi2OK : fmi2Error; }
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v) { (void)s; (void)v; return fail((Instance *)c, "fmi2GetStatus", "not supported"); }
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *v)
{
    if (!c || !v || k != fmi2LastSuccessfulTime) return fail((Instance *)c, "fmi2GetRealStatus", "not supported");
    *v = now((Instance *)c);
    return fmi2OK;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *v) { (void)s; (void)v; return fail((Instance *)c, "fmi2GetIntegerStatus", "not supported"); }
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v) { (void)s; (void)v; return fail((Instance *)c, "fmi2GetBooleanStatus", "not supported"); }
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v) { (void)s; (void)v; return fail((Instance *)c, "fmi2GetStringStatus", "not supported"); }
