/* cladp-verify: the learned policy as an FMI 3.0 FMU (Model Exchange and Co-Simulation).
 *
 * u = -1/2 R^-1 g(x)' sigma'(x)' Wa (eq:Vu, policy.c, placed above this file with the
 * generated cv_terms): inputs the controller's states (under the plant's variable names),
 * outputs the control inputs, parameters Wa and R, value references as in policy.c (0 is
 * the independent variable time). No states, no events: the outputs follow the inputs.
 * The functions it does not offer are fmi3_unsupported.c, placed after it. */
#include <stdio.h>
#include <stdlib.h>
#include "fmi3Functions.h"

enum { INSTANTIATED = 1, INITIALIZATION = 2, EVENT = 4, CONTINUOUS = 8, STEP = 16, TERMINATED = 32, FAILED = 64 };

typedef struct {
    double v[N_VR];              /* v[vr]; v[0] is time */
    double Rinv[m * m];
    int mode, cs, rinv_ok;
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log;
} Policy;

#define P ((Policy *)c)

static fmi3Status fail(fmi3Instance c, const char *fn, const char *why)
{
    if (c) {
        char msg[256];
        P->mode = FAILED;
        snprintf(msg, sizeof msg, "%s: %s", fn, why);
        if (P->log) P->log(P->env, fmi3Error, "logStatusError", msg);
    }
    return fmi3Error;
}

#define REQUIRE(modes, fn) \
    if (!c) return fmi3Error; \
    if (!(P->mode & (modes))) return fail(c, fn, "not allowed in the current state");

/* eq:Vu at the inputs, into the outputs (policy.c). */
static int policy(Policy *c) { return c->rinv_ok && cv_policy(c->v + VR_X, c->v + VR_WA, c->Rinv, c->v + VR_U); }

const char *fmi3GetVersion(void) { return fmi3Version; }
fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean on, size_t k, const fmi3String cat[])
{ (void)on; (void)k; (void)cat; return c ? fmi3OK : fmi3Error; }

static fmi3Instance instantiate(fmi3String token, fmi3InstanceEnvironment env, fmi3LogMessageCallback log, int cs)
{
    if (!token || strcmp(token, CV_GUID) != 0) {
        if (log) log(env, fmi3Error, "logStatusError", "instantiation token does not match the model description");
        return NULL;
    }
    Policy *c = (Policy *)calloc(1, sizeof(Policy));
    if (!c) return NULL;
    c->env = env; c->log = log; c->cs = cs; c->mode = INSTANTIATED;
    memcpy(c->v, CV_START, sizeof c->v);
    return c;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String name, fmi3String token, fmi3String res, fmi3Boolean visible,
                                          fmi3Boolean logging, fmi3InstanceEnvironment env, fmi3LogMessageCallback log)
{ (void)name; (void)res; (void)visible; (void)logging; return instantiate(token, env, log, 0); }

fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String res, fmi3Boolean visible,
                                         fmi3Boolean logging, fmi3Boolean eventMode, fmi3Boolean earlyReturn,
                                         const fmi3ValueReference req[], size_t nreq, fmi3InstanceEnvironment env,
                                         fmi3LogMessageCallback log, fmi3IntermediateUpdateCallback update)
{
    (void)name; (void)res; (void)visible; (void)logging; (void)eventMode; (void)earlyReturn; (void)req; (void)nreq; (void)update;
    return instantiate(token, env, log, 1);
}

void fmi3FreeInstance(fmi3Instance c) { free(c); }

fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean tolDefined, fmi3Float64 tol, fmi3Float64 start,
                                       fmi3Boolean stopDefined, fmi3Float64 stop)
{
    (void)tolDefined; (void)tol; (void)stopDefined; (void)stop;
    REQUIRE(INSTANTIATED, "fmi3EnterInitializationMode");
    P->v[0] = start;
    P->mode = INITIALIZATION;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance c)
{
    REQUIRE(INITIALIZATION, "fmi3ExitInitializationMode");
    P->rinv_ok = cv_invert_R(P->v + VR_R, P->Rinv);
    if (!P->rinv_ok) return fail(c, "fmi3ExitInitializationMode", "R is singular");
    if (!policy(P)) return fail(c, "fmi3ExitInitializationMode", "the policy is not finite at the inputs");
    P->mode = P->cs ? STEP : EVENT;
    return fmi3OK;
}

fmi3Status fmi3EnterEventMode(fmi3Instance c) { REQUIRE(EVENT | CONTINUOUS, "fmi3EnterEventMode"); P->mode = EVENT; return fmi3OK; }
fmi3Status fmi3Terminate(fmi3Instance c) { REQUIRE(EVENT | CONTINUOUS | STEP, "fmi3Terminate"); P->mode = TERMINATED; return fmi3OK; }
fmi3Status fmi3Reset(fmi3Instance c)
{
    if (!c) return fmi3Error;
    memcpy(P->v, CV_START, sizeof P->v);
    P->rinv_ok = 0;
    P->mode = INSTANTIATED;
    return fmi3OK;
}

fmi3Status fmi3GetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t k, fmi3Float64 values[], size_t nv)
{
    REQUIRE(INSTANTIATED | INITIALIZATION | EVENT | CONTINUOUS | STEP | TERMINATED, "fmi3GetFloat64");
    if (nv != k) return fail(c, "fmi3GetFloat64", "nValues does not match the variables (all are scalars)");
    if (P->mode & (EVENT | CONTINUOUS | STEP)) {
        if (!policy(P)) return fail(c, "fmi3GetFloat64", "the policy is not finite at the inputs");
    } else if (P->mode == INITIALIZATION) {              /* the outputs at the values set so far */
        double Rinv[m * m], u[m];
        if (cv_invert_R(P->v + VR_R, Rinv) && cv_policy(P->v + VR_X, P->v + VR_WA, Rinv, u))
            memcpy(P->v + VR_U, u, sizeof u);
    }
    for (size_t i = 0; i < k; i++) {
        if (vr[i] >= N_VR) return fail(c, "fmi3GetFloat64", "unknown value reference");
        values[i] = P->v[vr[i]];
    }
    return fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t k, const fmi3Float64 values[], size_t nv)
{
    REQUIRE(INSTANTIATED | INITIALIZATION | EVENT | CONTINUOUS | STEP, "fmi3SetFloat64");
    if (nv != k) return fail(c, "fmi3SetFloat64", "nValues does not match the variables (all are scalars)");
    for (size_t i = 0; i < k; i++) {
        if (vr[i] == 0 || vr[i] >= N_VR || (vr[i] >= VR_U && vr[i] < VR_WA))
            return fail(c, "fmi3SetFloat64", "not an input or a parameter");
        if (vr[i] >= VR_WA && !(P->mode & (INSTANTIATED | INITIALIZATION)))
            return fail(c, "fmi3SetFloat64", "parameters are fixed after initialization");
        P->v[vr[i]] = values[i];
    }
    return fmi3OK;
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance c, fmi3Boolean *update, fmi3Boolean *terminate, fmi3Boolean *nominals,
                                    fmi3Boolean *values, fmi3Boolean *nextDefined, fmi3Float64 *next)
{
    REQUIRE(EVENT | STEP, "fmi3UpdateDiscreteStates");
    *update = *terminate = *nominals = *values = *nextDefined = fmi3False;
    *next = 0.0;
    return fmi3OK;
}

/* ---- Model Exchange: no states, no event indicators ---- */
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance c) { REQUIRE(EVENT, "fmi3EnterContinuousTimeMode"); P->mode = CONTINUOUS; return fmi3OK; }
fmi3Status fmi3CompletedIntegratorStep(fmi3Instance c, fmi3Boolean noSet, fmi3Boolean *event, fmi3Boolean *terminate)
{ (void)noSet; REQUIRE(CONTINUOUS, "fmi3CompletedIntegratorStep"); *event = *terminate = fmi3False; return fmi3OK; }
fmi3Status fmi3SetTime(fmi3Instance c, fmi3Float64 t) { REQUIRE(EVENT | CONTINUOUS, "fmi3SetTime"); P->v[0] = t; return fmi3OK; }
fmi3Status fmi3SetContinuousStates(fmi3Instance c, const fmi3Float64 x[], size_t k)
{ (void)x; REQUIRE(CONTINUOUS, "fmi3SetContinuousStates"); return k ? fail(c, "fmi3SetContinuousStates", "the FMU has no states") : fmi3OK; }
fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance c, fmi3Float64 dx[], size_t k)
{ (void)dx; if (!c) return fmi3Error; return k ? fail(c, "fmi3GetContinuousStateDerivatives", "the FMU has no states") : fmi3OK; }
fmi3Status fmi3GetEventIndicators(fmi3Instance c, fmi3Float64 z[], size_t k)
{ (void)z; if (!c) return fmi3Error; return k ? fail(c, "fmi3GetEventIndicators", "the FMU has no event indicators") : fmi3OK; }
fmi3Status fmi3GetContinuousStates(fmi3Instance c, fmi3Float64 x[], size_t k)
{ (void)x; if (!c) return fmi3Error; return k ? fail(c, "fmi3GetContinuousStates", "the FMU has no states") : fmi3OK; }
fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance c, fmi3Float64 x[], size_t k)
{ (void)x; if (!c) return fmi3Error; return k ? fail(c, "fmi3GetNominalsOfContinuousStates", "the FMU has no states") : fmi3OK; }
fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance c, size_t *k) { if (!c) return fmi3Error; *k = 0; return fmi3OK; }
fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance c, size_t *k) { if (!c) return fmi3Error; *k = 0; return fmi3OK; }

/* ---- Co-Simulation: the outputs follow the inputs at every communication point ---- */
fmi3Status fmi3EnterStepMode(fmi3Instance c) { REQUIRE(EVENT | STEP, "fmi3EnterStepMode"); P->mode = STEP; return fmi3OK; }
fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 t, fmi3Float64 h, fmi3Boolean noSet, fmi3Boolean *eventNeeded,
                      fmi3Boolean *terminate, fmi3Boolean *earlyReturn, fmi3Float64 *lastTime)
{
    (void)noSet;
    REQUIRE(STEP, "fmi3DoStep");
    *eventNeeded = *terminate = *earlyReturn = fmi3False;
    if (h < 0) return fail(c, "fmi3DoStep", "negative communication step");
    P->v[0] = t + h;
    *lastTime = P->v[0];
    return fmi3OK;
}
