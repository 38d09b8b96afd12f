/* cladp-verify: the learning controller of an exported FMU, its state and its step: the
 * callbacks of model.h, under the FMI 2.0 or FMI 3.0 layer (layer.c with fmi2.c or fmi3.c).
 *
 * The concurrent-learning actor-critic of Kamalapurkar, Walters and Dixon (observer
 * eq:observer, identifier eq:ThetaUpdate with its history stack eq:RankCond, critic
 * eq:criticupdate, actor eq:actorupdate, policy eq:Vu), stepped exactly as the toolkit's
 * Co-Simulation loop steps it (simulation._run_cs over stepper.KernelStepper, kernel.c's
 * cv_step_cs): at each communication point the master
 * sets the measured state x and reads the control u = policy + probe, computed by cv_rates
 * at (t, x, z); the step then offers the sample to the history stack (cv_sample, the
 * scenario's window: a Savitzky-Golay derivative or the integral form) and advances z with the scenario's integrator, x held over
 * the step. Everything else is kernel.c, the same file the toolkit compiles.
 *
 * Above this file the export writes: the value references (generated from the model
 * description's rows, export.learning.variables), model.h, the generated cv_terms (CV_N,
 * CV_P, CV_M, CV_L) with the layouts of cladp_verify/layout.py (the controller vector's
 * CV_Z_* and the recorder row's CV_ROW_* offsets and sizes, the stack's counters
 * CV_HINT_*, the status codes CV_OK, CV_DIVERGED, CV_NOT_FINITE, ..., and cv_ctx), the
 * parameter vector's CV_PAR_* offsets (export.learning.PARAMETERS), the run's constants
 * (CV_* sizes; CV_SET_KERNEL_FLAGS, the law's variants in cv_ctx from laws.kernel_flags;
 * CV_INTEGRATOR, one of CV_EULER, CV_IMEX, CV_RK4; the point terms cv_Pc, cv_PA, cv_PBg,
 * cv_PxQx, the cost cv_Q, cv_R, cv_Rinv, the sampler's window CV_CENTRED, cv_wx, cv_wb,
 * cv_wnow, cv_wprev (identifier.Window), the probe), the parameters' start values cv_start and the Integer outputs' counters
 * cv_int_outputs, and inverse.c and kernel.c. No offset or code here is written by hand.
 *
 * Float value references: 0 time; then the blocks VR_X (x, the inputs), VR_U (u,
 * outputs), VR_Z (outputs: the controller vector z), VR_DELTA and VR_LAMBDA (delta and
 * lambda_min, outputs), VR_PAR (the parameters, laid out as CV_PAR_*). The two Integer
 * outputs from VR_INT0 on are the stack's counters Hint[cv_int_outputs[k]] (CV_HINT_COUNT,
 * CV_HINT_REPLACEMENTS: history_count, history_replacements).
 */
#include <stdio.h>
#include <stdlib.h>

#define DIM(k) ((k) > 0 ? (k) : 1)
enum { HM = DIM(CV_HISTORY), WN = DIM(CV_WINDOW) };
/* The generated value references have the blocks in this order and size, and the
 * parameters' initial z is the controller vector (a compile error if not). */
typedef char cl_value_references_check[(VR_X == 1 && VR_U == VR_X + n && VR_Z == VR_U + m
                                        && VR_DELTA == VR_Z + CV_Z_SIZE && VR_LAMBDA == VR_DELTA + 1
                                        && VR_PAR == VR_LAMBDA + 1 && N_FLOAT == VR_PAR + CV_PAR_SIZE
                                        && CV_PAR_Z0_SIZE == CV_Z_SIZE
                                        && N_INT == sizeof cv_int_outputs / sizeof *cv_int_outputs) ? 1 : -1];

/* What the controller holds between steps: fixed-size arrays only, so that saving the
 * FMU state is one copy of this struct. */
typedef struct {
    int64_t steps;             /* completed communication steps: t = t0 + steps dt */
    double t0;
    double x[n], u[m], z[CV_Z_SIZE], zdot[CV_Z_SIZE];
    double par[CV_PAR_SIZE];   /* gains, history_start, k_x, Gamma_theta, z0 (CV_PAR_*) */
    double HY[HM * n * p], Hd[HM * n], HYtY[HM * p * p], HS[p * p], Hb[p], Hvec[p * p], Hval[p];
    int64_t Hint[CV_HINT_SIZE];
    double Hlam[1];
    double x_buf[WN * n], u_buf[WN * m], T_buf[WN * NT];
    int64_t sg_count[1];
    double imex[p * p];
    int64_t imex_version[1];
    double row[CV_ROW_SIZE];
    double probe[m];
    int fresh;                 /* zdot, u are the rates at (t, x, z) */
    int rows_fresh;            /* row is the recorder's row at (t, x, z) */
    int initialized;
} State;

struct Model {
    State s;
    cv_ctx ctx;
};
#define MODEL_STATE_SIZE sizeof(State)

static double model_time(const Model *c) { return c->s.t0 + (double)c->s.steps * CV_DT; }

/* baseline.Probing: sum_k a_k sin(w_k t + phi_k + 0.7 j) on input j, decaying, off after off_time. */
static const double *cl_probe(Model *c, double t)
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

/* The parameters and the state's arrays into the kernel's context (kernel.Context). */
static void cl_bind(Model *c)
{
    State *s = &c->s;
    cv_ctx *k = &c->ctx;
    const double *g = s->par;
    k->N = CV_POINTS; k->M = CV_HISTORY; k->W = CV_WINDOW;
    CV_SET_KERNEL_FLAGS(k);
    k->learning = CV_LEARNING;
    k->eta_c1 = g[CV_PAR_ETA_C1]; k->eta_c2 = g[CV_PAR_ETA_C2]; k->eta_a1 = g[CV_PAR_ETA_A1]; k->eta_a2 = g[CV_PAR_ETA_A2];
    k->beta = g[CV_PAR_BETA]; k->nu = g[CV_PAR_NU]; k->Gamma_bar = g[CV_PAR_GAMMA_BAR]; k->k_theta = g[CV_PAR_K_THETA];
    k->x_limit = CV_X_LIMIT; k->w_limit = CV_W_LIMIT;
    k->sample_from = g[CV_PAR_HISTORY_START];
    k->k_x = g + CV_PAR_K_X; k->Gamma_theta = g + CV_PAR_GAMMA_THETA;
    k->Q = cv_Q; k->R = cv_R; k->Rinv = cv_Rinv;
    k->Pc = cv_Pc; k->PA = cv_PA; k->PBg = cv_PBg; k->PxQx = cv_PxQx;
    k->HY = s->HY; k->Hd = s->Hd; k->HYtY = s->HYtY; k->HS = s->HS; k->Hb = s->Hb; k->Hvec = s->Hvec; k->Hval = s->Hval;
    k->Hint = s->Hint; k->Hlam = s->Hlam; k->x_buf = s->x_buf; k->u_buf = s->u_buf; k->T_buf = s->T_buf;
    k->centred = CV_CENTRED; k->w_x = cv_wx; k->w_b = cv_wb; k->w_now = cv_wnow; k->w_prev = cv_wprev;
    k->sg_count = s->sg_count; k->imex = s->imex; k->imex_version = s->imex_version;
}

/* The state at t0: z = z0, an empty history stack and window (as controllers.build). */
static void cl_start(Model *c)
{
    State *s = &c->s;
    memcpy(s->z, s->par + CV_PAR_Z0, sizeof s->z);
    memset(s->HY, 0, sizeof s->HY); memset(s->Hd, 0, sizeof s->Hd); memset(s->HYtY, 0, sizeof s->HYtY);
    memset(s->HS, 0, sizeof s->HS); memset(s->Hb, 0, sizeof s->Hb);
    memset(s->Hvec, 0, sizeof s->Hvec); memset(s->Hval, 0, sizeof s->Hval);
    memset(s->Hint, 0, sizeof s->Hint); s->Hlam[0] = 0.0;
    memset(s->x_buf, 0, sizeof s->x_buf); memset(s->u_buf, 0, sizeof s->u_buf); memset(s->T_buf, 0, sizeof s->T_buf);
    s->sg_count[0] = 0;
    memset(s->imex, 0, sizeof s->imex);
    for (int a = 0; a < p; a++) s->imex[a * p + a] = 1.0;
    s->imex_version[0] = -1;
    s->steps = 0;
    s->fresh = s->rows_fresh = 0;
    cl_bind(c);
}

/* A new instance: the parameters at their start values, the state at t0 = 0. */
static void model_reset(Model *c)
{
    memcpy(c->s.par, cv_start, sizeof c->s.par);
    c->s.initialized = 0;
    c->s.t0 = 0.0;
    cl_start(c);
}

static void model_start(Model *c, double t0) { c->s.t0 = t0; }

/* The state at t0 with the parameters as set; they are fixed from here on. */
static const char *model_initialize(Model *c)
{
    cl_start(c);
    c->s.initialized = 1;
    return NULL;
}

/* The rates at (t, x, z) (and, with `row`, the recorder's row): NULL, or why not. */
static const char *cl_rates(Model *c, int row)
{
    State *s = &c->s;
    if (s->fresh && (!row || s->rows_fresh)) return NULL;
    if (!s->initialized) memcpy(s->z, s->par + CV_PAR_Z0, sizeof s->z);
    cl_bind(c);
    double t = model_time(c);
    int status = cv_rates(&c->ctx, t, s->x, s->z, cl_probe(c, t), s->zdot, s->u, row ? s->row : NULL);
    if (status == CV_DIVERGED)
        return "diverged: the state or a controller weight left its divergence limit (or is not finite)";
    if (status == CV_NOT_FINITE) return "a rate of the controller or the control is not finite";
    s->fresh = 1;
    s->rows_fresh = row;
    return NULL;
}

/* integrators.RK4 over z with x held, k1 = the rates the master already read. */
static const char *cl_rk4(Model *c, double t, double h)
{
    State *s = &c->s;
    double k1[CV_Z_SIZE], k2[CV_Z_SIZE], k3[CV_Z_SIZE], k4[CV_Z_SIZE], y[CV_Z_SIZE], u[m];
    memcpy(k1, s->zdot, sizeof k1);
    for (int i = 0; i < CV_Z_SIZE; i++) y[i] = s->z[i] + h / 2 * k1[i];
    if (cv_rates(&c->ctx, t + h / 2, s->x, y, cl_probe(c, t + h / 2), k2, u, NULL) == CV_NOT_FINITE)
        return "a stage rate is not finite";
    for (int i = 0; i < CV_Z_SIZE; i++) y[i] = s->z[i] + h / 2 * k2[i];
    if (cv_rates(&c->ctx, t + h / 2, s->x, y, cl_probe(c, t + h / 2), k3, u, NULL) == CV_NOT_FINITE)
        return "a stage rate is not finite";
    for (int i = 0; i < CV_Z_SIZE; i++) y[i] = s->z[i] + h * k3[i];
    if (cv_rates(&c->ctx, t + h, s->x, y, cl_probe(c, t + h), k4, u, NULL) == CV_NOT_FINITE)
        return "a stage rate is not finite";
    for (int i = 0; i < CV_Z_SIZE; i++) s->z[i] = s->z[i] + h / 6 * (((k1[i] + 2 * k2[i]) + 2 * k3[i]) + k4[i]);
    return NULL;
}

/* One communication step from t over h: the sample offered to the history stack, then z
 * advanced with x held (stepper.Stepper.step, kernel.c's cv_step_cs after its rates).
 * NULL, or why not (written into `why`). */
static const char *model_step(Model *c, double t, double h, char *why, size_t size)
{
    State *s = &c->s;
    if (fabs(h - CV_DT) > 1e-9 * CV_DT) {
        snprintf(why, size, "the communication step must be the scenario's dt = %.17g (got %.17g)", CV_DT, h);
        return why;
    }
    if (fabs(t - model_time(c)) > 1e-9 * CV_DT + 1e-12 * fabs(t)) {
        snprintf(why, size, "the communication point %.17g is not the controller's time %.17g", t, model_time(c));
        return why;
    }
    const char *bad = cl_rates(c, 0);
    if (bad) return bad;
    const double tk = model_time(c);
    if (CV_INTEGRATOR == CV_IMEX) cv_imex_prepare(&c->ctx, CV_DT);        /* J from the stack the rates saw */
    if (cv_sample(&c->ctx, tk, s->x, s->u, NULL) < 0)
        return "the model's terms are not finite at the sampled state";
    if (CV_INTEGRATOR == CV_RK4) {
        bad = cl_rk4(c, tk, CV_DT);
        if (bad) return bad;
    } else
        cv_advance(&c->ctx, s->z, s->zdot, CV_Z_SIZE, CV_DT, CV_INTEGRATOR == CV_IMEX ? CV_Z_THETA : -1, 0);
    s->steps += 1;
    s->fresh = s->rows_fresh = 0;
    return NULL;
}

/* The FMU state is one copy of State (fixed-size arrays only); restored, the kernel's
 * context points into it again. */
static void model_save(const Model *c, void *state) { memcpy(state, &c->s, sizeof(State)); }

static void model_restore(Model *c, const void *state)
{
    memcpy(&c->s, state, sizeof(State));
    cl_bind(c);
}

/* The Float value of `vr` into *out: NULL, or why not. */
static const char *model_get_float(Model *c, unsigned vr, double *out)
{
    State *s = &c->s;
    if ((vr >= VR_U && vr < VR_Z) || vr == VR_DELTA) {            /* these depend on the inputs */
        const char *why = cl_rates(c, vr == VR_DELTA);
        if (why) return why;
    }
    *out = vr == 0 ? model_time(c)
         : vr < VR_U ? s->x[vr - VR_X]
         : vr < VR_Z ? s->u[vr - VR_U]
         : vr < VR_DELTA ? (s->initialized ? s->z[vr - VR_Z] : s->par[CV_PAR_Z0 + (vr - VR_Z)])
         : vr == VR_DELTA ? s->row[CV_ROW_BELLMAN_ERROR]
         : vr == VR_LAMBDA ? s->Hlam[0]
         : s->par[vr - VR_PAR];
    return NULL;
}

/* Set the Float `vr` (an input, or a parameter before initialization): NULL, or why not. */
static const char *model_set_float(Model *c, unsigned vr, double value)
{
    if (vr >= VR_X && vr < VR_U) { c->s.x[vr - VR_X] = value; c->s.fresh = 0; return NULL; }
    if (vr < VR_PAR) return "not an input or a parameter";
    if (c->s.initialized) return "parameters are fixed after initialization";
    c->s.par[vr - VR_PAR] = value;
    c->s.fresh = 0;
    return NULL;
}

/* The Integer outputs: the history stack's counters cv_int_outputs (count, replacements). */
static const char *model_get_int(Model *c, unsigned k, int *out)
{
    *out = (int)c->s.Hint[cv_int_outputs[k]];
    return NULL;
}
