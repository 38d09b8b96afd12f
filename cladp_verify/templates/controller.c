/* cladp-verify: the learning controller of an exported FMU, its state and its step, shared
 * by the FMI 2.0 and FMI 3.0 layers (controller_fmi2.c, controller_fmi3.c).
 *
 * The concurrent-learning actor-critic of Kamalapurkar, Walters and Dixon (observer
 * eq:observer, identifier eq:ThetaUpdate with its history stack eq:RankCond, critic
 * eq:criticupdate, actor eq:actorupdate, policy eq:Vu), stepped exactly as the toolkit's
 * loops step it (simulation._run_cs_compiled): at each communication point the master
 * sets the measured state x and reads the control u = policy + probe, computed by cv_rates
 * at (t, x, z); the step then offers the sample to the history stack (cv_sample,
 * Savitzky-Golay derivative) and advances z with the scenario's integrator, x held over
 * the step. Everything else is kernel.c, the same file the toolkit compiles.
 *
 * Above this file the export writes: the generated cv_terms (CV_N, CV_P, CV_M, CV_L), the
 * run's constants (CV_* sizes and flags, the point terms cv_Pc, cv_PA, cv_PBg, cv_PxQx,
 * the cost cv_Q, cv_R, cv_Rinv, the Savitzky-Golay coefficients cv_sg, the probe) and the
 * parameters' start values cv_start, and inverse.c and kernel.c.
 *
 * Float value references: 0 time; then x (n inputs), u (m outputs), z (outputs: x_hat n,
 * theta p, Wc L, Wa L, Gamma L x L), delta and lambda_min (outputs), and the parameters:
 * the eight scalar gains, history_start, k_x (n x n), Gamma_theta (p x p) and the initial
 * z. The integer outputs history_count and history_replacements are the stack's Hint[0..1].
 */
#include <stdio.h>
#include <stdlib.h>

#define NZ (n + p + 2 * L + L * L)
#define NS 9                 /* scalar parameters: the eight gains and history_start */
#define NPAR (NS + n * n + p * p + NZ)
#define DIM(k) ((k) > 0 ? (k) : 1)
enum { VR_X = 1, VR_U = VR_X + CV_N, VR_Z = VR_U + CV_M, VR_DELTA = VR_Z + CV_N + CV_P + 2 * CV_L + CV_L * CV_L,
       VR_LAMBDA = VR_DELTA + 1, VR_PAR = VR_LAMBDA + 1,
       N_VR = VR_PAR + 9 + CV_N * CV_N + CV_P * CV_P + CV_N + CV_P + 2 * CV_L + CV_L * CV_L,
       ROW = 1 + 2 * CV_N + CV_M + CV_P + 2 * CV_L + 3 + 2 * CV_L * CV_L,
       HM = DIM(CV_HISTORY), WN = DIM(CV_WINDOW) };

/* What the controller holds between steps: fixed-size arrays only, so that saving the
 * FMU state is one copy of this struct. */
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
} Learner;

static double cl_now(const Learner *c) { return c->s.t0 + (double)c->s.steps * CV_DT; }

/* baseline.Probing: sum_k a_k sin(w_k t + phi_k + 0.7 j) on input j, decaying, off after off_time. */
static const double *cl_probe(Learner *c, double t)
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
static void cl_bind(Learner *c)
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
static void cl_start(Learner *c)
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
    cl_bind(c);
}

/* A new instance: the parameters at their start values, the state at t0 = 0. */
static void cl_reset(Learner *c)
{
    memcpy(c->s.par, cv_start, sizeof c->s.par);
    c->s.initialized = c->s.failed = 0;
    c->s.t0 = 0.0;
    cl_start(c);
}

/* The rates at (t, x, z) (and, with `row`, the recorder's row): NULL, or why not. */
static const char *cl_rates(Learner *c, int row)
{
    State *s = &c->s;
    if (s->fresh && (!row || s->rows_fresh)) return NULL;
    if (!s->initialized) memcpy(s->z, s->par + NS + n * n + p * p, sizeof s->z);
    cl_bind(c);
    double t = cl_now(c);
    int status = cv_rates(&c->ctx, t, s->x, s->z, cl_probe(c, t), s->zdot, s->u, row ? s->row : NULL);
    if (status == 1) return "diverged: the state or a controller weight left its divergence limit (or is not finite)";
    if (status == 2) return "a rate of the controller or the control is not finite";
    s->fresh = 1;
    s->rows_fresh = row;
    return NULL;
}

/* integrators.RK4 over z with x held, k1 = the rates the master already read. */
static const char *cl_rk4(Learner *c, double t, double h)
{
    State *s = &c->s;
    double k1[NZ], k2[NZ], k3[NZ], k4[NZ], y[NZ], u[m];
    memcpy(k1, s->zdot, sizeof k1);
    for (int i = 0; i < NZ; i++) y[i] = s->z[i] + h / 2 * k1[i];
    if (cv_rates(&c->ctx, t + h / 2, s->x, y, cl_probe(c, t + h / 2), k2, u, NULL) == 2) return "a stage rate is not finite";
    for (int i = 0; i < NZ; i++) y[i] = s->z[i] + h / 2 * k2[i];
    if (cv_rates(&c->ctx, t + h / 2, s->x, y, cl_probe(c, t + h / 2), k3, u, NULL) == 2) return "a stage rate is not finite";
    for (int i = 0; i < NZ; i++) y[i] = s->z[i] + h * k3[i];
    if (cv_rates(&c->ctx, t + h, s->x, y, cl_probe(c, t + h), k4, u, NULL) == 2) return "a stage rate is not finite";
    for (int i = 0; i < NZ; i++) s->z[i] = s->z[i] + h / 6 * (((k1[i] + 2 * k2[i]) + 2 * k3[i]) + k4[i]);
    return NULL;
}

/* One communication step from t over h: the sample offered to the history stack, then z
 * advanced with x held (simulation._run_cs_compiled, kernel.c's cv_step_cs after its
 * rates). NULL, or why not (written into `why`). */
static const char *cl_step(Learner *c, double t, double h, char *why, size_t size)
{
    State *s = &c->s;
    if (!s->initialized || s->failed) return s->failed ? "the controller failed before" : "not initialized";
    if (fabs(h - CV_DT) > 1e-9 * CV_DT) {
        snprintf(why, size, "the communication step must be the scenario's dt = %.17g (got %.17g)", CV_DT, h);
        return why;
    }
    if (fabs(t - cl_now(c)) > 1e-9 * CV_DT + 1e-12 * fabs(t)) {
        snprintf(why, size, "the communication point %.17g is not the controller's time %.17g", t, cl_now(c));
        return why;
    }
    const char *bad = cl_rates(c, 0);
    if (bad) return bad;
    const double tk = cl_now(c);
    if (CV_INTEGRATOR == 1) cv_imex_prepare(&c->ctx, CV_DT);        /* J from the stack the rates saw */
    if (cv_sample(&c->ctx, tk, s->x, s->u, NULL) < 0)
        return "the model's terms are not finite at the sampled state";
    if (CV_INTEGRATOR == 2) {
        bad = cl_rk4(c, tk, CV_DT);
        if (bad) return bad;
    } else
        cv_advance(&c->ctx, s->z, s->zdot, NZ, CV_DT, CV_INTEGRATOR == 1 ? n : -1, 0);
    s->steps += 1;
    s->fresh = s->rows_fresh = 0;
    return NULL;
}

/* The FMU state is one copy of State. cl_copy copies `from` (the controller's state, or a
 * serialized one) into `into`, or into a new one when `into` is NULL (NULL: out of
 * memory); cl_restore makes a saved state the controller's. */
static State *cl_copy(const void *from, void *into)
{
    State *copy = into ? (State *)into : (State *)malloc(sizeof(State));
    if (copy) memcpy(copy, from, sizeof(State));
    return copy;
}

static void cl_restore(Learner *c, const void *saved)
{
    memcpy(&c->s, saved, sizeof(State));
    cl_bind(c);
}

/* The Float value of `vr` into *out: NULL, or why not. */
static const char *cl_get(Learner *c, unsigned vr, double *out)
{
    State *s = &c->s;
    if (vr >= N_VR) return "unknown value reference";
    if ((vr >= VR_U && vr < VR_Z) || vr == VR_DELTA) {            /* these depend on the inputs */
        const char *why = cl_rates(c, vr == VR_DELTA);
        if (why) return why;
    }
    *out = vr == 0 ? cl_now(c)
         : vr < VR_U ? s->x[vr - VR_X]
         : vr < VR_Z ? s->u[vr - VR_U]
         : vr < VR_DELTA ? (s->initialized ? s->z[vr - VR_Z] : s->par[NS + n * n + p * p + (vr - VR_Z)])
         : vr == VR_DELTA ? s->row[1 + 2 * n + m + p + 2 * L]
         : vr == VR_LAMBDA ? s->Hlam[0]
         : s->par[vr - VR_PAR];
    return NULL;
}

/* Set the Float `vr` (an input, or a parameter before initialization): NULL, or why not. */
static const char *cl_set(Learner *c, unsigned vr, double value)
{
    if (vr >= VR_X && vr < VR_U) { c->s.x[vr - VR_X] = value; c->s.fresh = 0; return NULL; }
    if (vr < VR_PAR || vr >= N_VR) return "not an input or a parameter";
    if (c->s.initialized) return "parameters are fixed after initialization";
    c->s.par[vr - VR_PAR] = value;
    c->s.fresh = 0;
    return NULL;
}
