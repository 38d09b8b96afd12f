/* cladp-verify: the learned policy as an FMI 2.0 FMU (Model Exchange and Co-Simulation).
 *
 * u = -1/2 R^-1 g(x)' sigma'(x)' Wa (eq:Vu, policy.c, placed above this file with the
 * generated cv_terms): inputs the controller's states (under the plant's variable names),
 * outputs the control inputs, parameters Wa and R, value references as in policy.c. The
 * FMU has no states: its outputs depend on its inputs directly. The functions it does not
 * offer are fmi2_unsupported.c, placed after it. */
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"

typedef struct {
    double v[N_VR];              /* v[vr]; v[0] is time */
    double Rinv[m * m];
    int rinv_ok, initialized, cs;
    fmi2CallbackFunctions cb;
    char name[128];
} Policy;

static fmi2Status fail(fmi2Component c, const char *fn, const char *why)
{
    Policy *p = (Policy *)c;
    if (p && p->cb.logger) p->cb.logger(p->cb.componentEnvironment, p->name, fmi2Error, "logStatusError", "%s: %s", fn, why);
    return fmi2Error;
}
static fmi2Status no_values(fmi2Component c, size_t k);       /* fmi2_unsupported.c */

/* eq:Vu at the inputs, into the outputs (policy.c). */
static int policy(Policy *c)
{
    return c->rinv_ok && cv_policy(c->v + VR_X, c->v + VR_WA, c->Rinv, c->v + VR_U);
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t k, const fmi2String cat[])
{ (void)on; (void)k; (void)cat; return c ? fmi2OK : fmi2Error; }

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String res,
                              const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean logging)
{
    (void)res; (void)visible; (void)logging;
    if (!cb || !guid || strcmp(guid, CV_GUID) != 0) return NULL;
    Policy *c = (Policy *)calloc(1, sizeof(Policy));
    if (!c) return NULL;
    c->cb = *cb;
    c->cs = type == fmi2CoSimulation;
    strncpy(c->name, name ? name : "policy", sizeof(c->name) - 1);
    memcpy(c->v, CV_START, sizeof c->v);
    return c;
}

void fmi2FreeInstance(fmi2Component c) { free(c); }
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real t0, fmi2Boolean sd, fmi2Real t1)
{ (void)td; (void)tol; (void)sd; (void)t1; if (!c) return fmi2Error; ((Policy *)c)->v[0] = t0; return fmi2OK; }
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return c ? fmi2OK : fmi2Error; }

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    Policy *p = (Policy *)c;
    if (!p) return fmi2Error;
    p->rinv_ok = cv_invert_R(p->v + VR_R, p->Rinv);
    if (!p->rinv_ok) return fail(p, "fmi2ExitInitializationMode", "R is singular");
    p->initialized = 1;
    return policy(p) ? fmi2OK : fail(p, "fmi2ExitInitializationMode", "the policy is not finite at the inputs");
}

fmi2Status fmi2Terminate(fmi2Component c) { return c ? fmi2OK : fmi2Error; }
fmi2Status fmi2Reset(fmi2Component c)
{
    Policy *p = (Policy *)c;
    if (!p) return fmi2Error;
    memcpy(p->v, CV_START, sizeof p->v);
    p->rinv_ok = p->initialized = 0;
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t k, fmi2Real value[])
{
    Policy *p = (Policy *)c;
    if (!p) return fmi2Error;
    if (p->initialized && !policy(p)) return fail(p, "fmi2GetReal", "the policy is not finite at the inputs");
    for (size_t i = 0; i < k; i++) {
        if (vr[i] >= N_VR) return fail(p, "fmi2GetReal", "unknown value reference");
        value[i] = p->v[vr[i]];
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t k, const fmi2Real value[])
{
    Policy *p = (Policy *)c;
    if (!p) return fmi2Error;
    for (size_t i = 0; i < k; i++) {
        if (vr[i] == 0 || vr[i] >= N_VR || (vr[i] >= VR_U && vr[i] < VR_WA))
            return fail(p, "fmi2SetReal", "not an input or parameter");
        if (p->initialized && vr[i] >= VR_WA) return fail(p, "fmi2SetReal", "parameters are fixed after initialization");
        p->v[vr[i]] = value[i];
    }
    return fmi2OK;
}

/* Model Exchange: no states, no events. */
fmi2Status fmi2EnterEventMode(fmi2Component c) { return c ? fmi2OK : fmi2Error; }
fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *e)
{
    if (!c || !e) return fmi2Error;
    memset(e, 0, sizeof *e);
    return fmi2OK;
}
fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) { return c ? fmi2OK : fmi2Error; }
fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean no, fmi2Boolean *event, fmi2Boolean *term)
{ (void)no; if (!c) return fmi2Error; *event = fmi2False; *term = fmi2False; return fmi2OK; }
fmi2Status fmi2SetTime(fmi2Component c, fmi2Real t) { if (!c) return fmi2Error; ((Policy *)c)->v[0] = t; return fmi2OK; }
fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t k) { (void)x; return no_values(c, k); }
fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real dx[], size_t k) { (void)dx; return no_values(c, k); }
fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real z[], size_t k) { (void)z; return no_values(c, k); }
fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t k) { (void)x; return no_values(c, k); }
fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x[], size_t k) { (void)x; return no_values(c, k); }

/* Co-Simulation: the outputs follow the inputs at every communication point. */
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no)
{ (void)no; if (!c) return fmi2Error; ((Policy *)c)->v[0] = t + h; return fmi2OK; }
