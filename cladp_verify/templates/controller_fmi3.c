/* cladp-verify: the learning controller (controller.c) as an FMI 3.0 Co-Simulation FMU.
 * Float64 value references as in controller.c (0 the independent variable time); Int32
 * N_VR history_count, N_VR + 1 history_replacements (FMI 3.0 value references are unique
 * across types). Model Exchange and Scheduled Execution are not offered; the other
 * functions it does not offer are fmi3_unsupported.c, placed after it. */
#include "fmi3Functions.h"
#define CV_HAS_INT32
#define CV_HAS_FMU_STATE

enum { INSTANTIATED = 1, INITIALIZATION = 2, STEP = 16, TERMINATED = 32, FAILED = 64 };

typedef struct {
    Learner c;
    int mode;
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log;
} Instance;

#define I ((Instance *)c)

static fmi3Status fail(fmi3Instance c, const char *fn, const char *why)
{
    if (c) {
        char msg[320];
        I->mode = FAILED;
        I->c.s.failed = 1;
        snprintf(msg, sizeof msg, "%s: %s", fn, why);
        if (I->log) I->log(I->env, fmi3Error, "logStatusError", msg);
    }
    return fmi3Error;
}

#define REQUIRE(modes, fn) \
    if (!c) return fmi3Error; \
    if (!(I->mode & (modes))) return fail(c, fn, "not allowed in the current state");

const char *fmi3GetVersion(void) { return fmi3Version; }
fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean on, size_t k, const fmi3String cat[])
{ (void)on; (void)k; (void)cat; return c ? fmi3OK : fmi3Error; }

fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String res, fmi3Boolean visible,
                                         fmi3Boolean logging, fmi3Boolean eventMode, fmi3Boolean earlyReturn,
                                         const fmi3ValueReference req[], size_t nreq, fmi3InstanceEnvironment env,
                                         fmi3LogMessageCallback log, fmi3IntermediateUpdateCallback update)
{
    (void)name; (void)res; (void)visible; (void)logging; (void)eventMode; (void)earlyReturn; (void)req; (void)nreq; (void)update;
    if (!token || strcmp(token, CV_GUID) != 0) {
        if (log) log(env, fmi3Error, "logStatusError", "instantiation token does not match the model description");
        return NULL;
    }
    Instance *i = (Instance *)calloc(1, sizeof(Instance));
    if (!i) return NULL;
    i->env = env; i->log = log; i->mode = INSTANTIATED;
    cl_reset(&i->c);
    return i;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String name, fmi3String token, fmi3String res, fmi3Boolean visible,
                                          fmi3Boolean logging, fmi3InstanceEnvironment env, fmi3LogMessageCallback log)
{
    (void)name; (void)token; (void)res; (void)visible; (void)logging;
    if (log) log(env, fmi3Error, "logStatusError", "the learning controller is Co-Simulation only");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance c) { free(c); }

fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean tolDefined, fmi3Float64 tol, fmi3Float64 start,
                                       fmi3Boolean stopDefined, fmi3Float64 stop)
{
    (void)tolDefined; (void)tol; (void)stopDefined; (void)stop;
    REQUIRE(INSTANTIATED, "fmi3EnterInitializationMode");
    I->c.s.t0 = start;
    I->mode = INITIALIZATION;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance c)
{
    REQUIRE(INITIALIZATION, "fmi3ExitInitializationMode");
    cl_start(&I->c);
    I->c.s.initialized = 1;
    I->mode = STEP;
    return fmi3OK;
}

fmi3Status fmi3EnterEventMode(fmi3Instance c) { REQUIRE(STEP, "fmi3EnterEventMode"); return fmi3OK; }
fmi3Status fmi3EnterStepMode(fmi3Instance c) { REQUIRE(STEP, "fmi3EnterStepMode"); return fmi3OK; }
fmi3Status fmi3Terminate(fmi3Instance c) { REQUIRE(STEP, "fmi3Terminate"); I->mode = TERMINATED; return fmi3OK; }
fmi3Status fmi3Reset(fmi3Instance c)
{
    if (!c) return fmi3Error;
    cl_reset(&I->c);
    I->mode = INSTANTIATED;
    return fmi3OK;
}

fmi3Status fmi3GetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t k, fmi3Float64 values[], size_t nv)
{
    REQUIRE(INSTANTIATED | INITIALIZATION | STEP | TERMINATED | FAILED, "fmi3GetFloat64");   /* FAILED: for diagnosis */
    if (nv != k) return fail(c, "fmi3GetFloat64", "nValues does not match the variables (all are scalars)");
    for (size_t j = 0; j < k; j++) {
        const char *why = cl_get(&I->c, vr[j], &values[j]);
        if (why) return fail(c, "fmi3GetFloat64", why);
    }
    return fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t k, const fmi3Float64 values[], size_t nv)
{
    REQUIRE(INSTANTIATED | INITIALIZATION | STEP, "fmi3SetFloat64");
    if (nv != k) return fail(c, "fmi3SetFloat64", "nValues does not match the variables (all are scalars)");
    for (size_t j = 0; j < k; j++) {
        if (vr[j] == 0) return fail(c, "fmi3SetFloat64", "not an input or a parameter");
        const char *why = cl_set(&I->c, vr[j], values[j]);
        if (why) return fail(c, "fmi3SetFloat64", why);
    }
    return fmi3OK;
}

fmi3Status fmi3GetInt32(fmi3Instance c, const fmi3ValueReference vr[], size_t k, fmi3Int32 values[], size_t nv)
{
    REQUIRE(INSTANTIATED | INITIALIZATION | STEP | TERMINATED | FAILED, "fmi3GetInt32");
    if (nv != k) return fail(c, "fmi3GetInt32", "nValues does not match the variables (all are scalars)");
    for (size_t j = 0; j < k; j++) {
        if (vr[j] != N_VR && vr[j] != N_VR + 1) return fail(c, "fmi3GetInt32", "unknown value reference");
        values[j] = (fmi3Int32)I->c.s.Hint[vr[j] - N_VR];       /* count, replacements */
    }
    return fmi3OK;
}

fmi3Status fmi3SetInt32(fmi3Instance c, const fmi3ValueReference vr[], size_t k, const fmi3Int32 values[], size_t nv)
{ (void)vr; (void)values; (void)nv; return k ? fail(c, "fmi3SetInt32", "the Int32 variables are outputs") : fmi3OK; }

/* The FMU state is the State struct: a master can save, restore and serialize it. */
fmi3Status fmi3GetFMUState(fmi3Instance c, fmi3FMUState *out)
{
    if (!c || !out) return fmi3Error;
    return (*out = cl_copy(&I->c.s, *out)) ? fmi3OK : fail(c, "fmi3GetFMUState", "out of memory");
}
fmi3Status fmi3SetFMUState(fmi3Instance c, fmi3FMUState st)
{
    if (!c || !st) return fmi3Error;
    cl_restore(&I->c, st);
    if (I->mode == FAILED) I->mode = STEP;
    return fmi3OK;
}
fmi3Status fmi3FreeFMUState(fmi3Instance c, fmi3FMUState *st) { if (!c || !st) return fmi3Error; free(*st); *st = NULL; return fmi3OK; }
fmi3Status fmi3SerializedFMUStateSize(fmi3Instance c, fmi3FMUState st, size_t *k) { (void)st; if (!c || !k) return fmi3Error; *k = sizeof(State); return fmi3OK; }
fmi3Status fmi3SerializeFMUState(fmi3Instance c, fmi3FMUState st, fmi3Byte b[], size_t k)
{
    if (!c || !st || k != sizeof(State)) return fail(c, "fmi3SerializeFMUState", "wrong size");
    memcpy(b, st, sizeof(State));
    return fmi3OK;
}
fmi3Status fmi3DeserializeFMUState(fmi3Instance c, const fmi3Byte b[], size_t k, fmi3FMUState *st)
{
    if (!c || !st || k != sizeof(State)) return fail(c, "fmi3DeserializeFMUState", "wrong size");
    return (*st = cl_copy(b, *st)) ? fmi3OK : fail(c, "fmi3DeserializeFMUState", "out of memory");
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance c, fmi3Boolean *update, fmi3Boolean *terminate, fmi3Boolean *nominals,
                                    fmi3Boolean *values, fmi3Boolean *nextDefined, fmi3Float64 *next)
{
    REQUIRE(STEP, "fmi3UpdateDiscreteStates");
    *update = *terminate = *nominals = *values = *nextDefined = fmi3False;
    *next = 0.0;
    return fmi3OK;
}

/* ---- Model Exchange: not offered ---- */
#define ME_ONLY(decl, fn) decl { return fail(c, fn, "the learning controller is Co-Simulation only"); }
ME_ONLY(fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance c), "fmi3EnterContinuousTimeMode")
ME_ONLY(fmi3Status fmi3CompletedIntegratorStep(fmi3Instance c, fmi3Boolean noSet, fmi3Boolean *event, fmi3Boolean *terminate), "fmi3CompletedIntegratorStep")
ME_ONLY(fmi3Status fmi3SetTime(fmi3Instance c, fmi3Float64 t), "fmi3SetTime")
ME_ONLY(fmi3Status fmi3SetContinuousStates(fmi3Instance c, const fmi3Float64 x[], size_t k), "fmi3SetContinuousStates")
ME_ONLY(fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance c, fmi3Float64 dx[], size_t k), "fmi3GetContinuousStateDerivatives")
ME_ONLY(fmi3Status fmi3GetEventIndicators(fmi3Instance c, fmi3Float64 z[], size_t k), "fmi3GetEventIndicators")
ME_ONLY(fmi3Status fmi3GetContinuousStates(fmi3Instance c, fmi3Float64 x[], size_t k), "fmi3GetContinuousStates")
ME_ONLY(fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance c, fmi3Float64 x[], size_t k), "fmi3GetNominalsOfContinuousStates")
fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance c, size_t *k) { if (!c) return fmi3Error; *k = 0; return fmi3OK; }
fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance c, size_t *k) { if (!c) return fmi3Error; *k = 0; return fmi3OK; }

/* ---- Co-Simulation ---- */
fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 t, fmi3Float64 h, fmi3Boolean noSet, fmi3Boolean *eventNeeded,
                      fmi3Boolean *terminate, fmi3Boolean *earlyReturn, fmi3Float64 *lastTime)
{
    (void)noSet;
    REQUIRE(STEP, "fmi3DoStep");
    *eventNeeded = *terminate = *earlyReturn = fmi3False;
    char buf[200];
    const char *why = cl_step(&I->c, t, h, buf, sizeof buf);
    *lastTime = cl_now(&I->c);
    return why ? fail(c, "fmi3DoStep", why) : fmi3OK;
}
