/* Shared FMI 3.0 layer (Model Exchange and Co-Simulation) for the models in
 * fmus/src. The model supplies model_derivatives() and config.h; this file
 * supplies every function of the FMI 3.0 C API. Float64 variables may be
 * arrays: value reference vr holds VR_SIZE[vr] consecutive values. */
#include <stdio.h>
#include <stdlib.h>
#include "fmi3Functions.h"
#include "layer.h"

typedef struct {
    Instance base;
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log;
    char name[128];
} Fmi3Instance;

#define INST ((Fmi3Instance *)c)

static fmi3Status fail(fmi3Instance c, const char *fn, const char *why) {
    if (c) {
        char msg[512];
        INST->base.mode = MODE_ERROR;
        snprintf(msg, sizeof(msg), "%s: %s (t = %g)", fn, why, INST->base.time);
        if (INST->log) INST->log(INST->env, fmi3Error, "logStatusError", msg);
    }
    return fmi3Error;
}

#define REQUIRE(modes, fn) \
    if (!c) return fmi3Error; \
    if (!(INST->base.mode & (modes))) return fail(c, fn, "not allowed in the current state");

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean on, size_t n, const fmi3String cat[]) {
    (void)on; (void)n; (void)cat;
    return c ? fmi3OK : fmi3Error;
}

static fmi3Instance instantiate(fmi3String name, fmi3String token, fmi3InstanceEnvironment env,
                                fmi3LogMessageCallback log, int co_simulation) {
    Fmi3Instance *c;
    if (!token || strcmp(token, INSTANTIATION_TOKEN) != 0) {
        if (log) log(env, fmi3Error, "logStatusError", "instantiation token does not match the model description");
        return NULL;
    }
    c = (Fmi3Instance *)calloc(1, sizeof(Fmi3Instance));
    if (!c) return NULL;
    c->env = env;
    c->log = log;
    strncpy(c->name, name ? name : "instance", sizeof(c->name) - 1);
    layer_reset(&c->base);
    c->base.co_simulation = co_simulation;
    return c;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String name, fmi3String token, fmi3String resources,
                                          fmi3Boolean visible, fmi3Boolean logging,
                                          fmi3InstanceEnvironment env, fmi3LogMessageCallback log) {
    (void)resources; (void)visible; (void)logging;
    return instantiate(name, token, env, log, 0);
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String resources,
                                         fmi3Boolean visible, fmi3Boolean logging, fmi3Boolean eventMode,
                                         fmi3Boolean earlyReturn, const fmi3ValueReference req[], size_t nreq,
                                         fmi3InstanceEnvironment env, fmi3LogMessageCallback log,
                                         fmi3IntermediateUpdateCallback update) {
    (void)resources; (void)visible; (void)logging; (void)eventMode; (void)earlyReturn; (void)req; (void)nreq; (void)update;
    return instantiate(name, token, env, log, 1);
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String name, fmi3String token, fmi3String resources,
                                               fmi3Boolean visible, fmi3Boolean logging,
                                               fmi3InstanceEnvironment env, fmi3LogMessageCallback log,
                                               fmi3ClockUpdateCallback clock, fmi3LockPreemptionCallback lock,
                                               fmi3UnlockPreemptionCallback unlock) {
    (void)name; (void)token; (void)resources; (void)visible; (void)logging; (void)clock; (void)lock; (void)unlock;
    if (log) log(env, fmi3Error, "logStatusError", "Scheduled Execution is not supported");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance c) { free(c); }

fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean tolDefined, fmi3Float64 tol,
                                       fmi3Float64 start, fmi3Boolean stopDefined, fmi3Float64 stop) {
    (void)tolDefined; (void)tol; (void)stopDefined; (void)stop;
    REQUIRE(MODE_INSTANTIATED, "fmi3EnterInitializationMode");
    INST->base.time = start;
    INST->base.mode = MODE_INITIALIZATION;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance c) {
    REQUIRE(MODE_INITIALIZATION, "fmi3ExitInitializationMode");
    layer_initial_states(&INST->base);
    if (layer_update(&INST->base)) return fail(c, "fmi3ExitInitializationMode", INST->base.message);
    INST->base.mode = INST->base.co_simulation ? MODE_STEP : MODE_EVENT;
    return fmi3OK;
}

fmi3Status fmi3EnterEventMode(fmi3Instance c) {
    REQUIRE(MODE_EVENT | MODE_CONTINUOUS, "fmi3EnterEventMode");
    INST->base.mode = MODE_EVENT;
    return fmi3OK;
}

fmi3Status fmi3Terminate(fmi3Instance c) {
    REQUIRE(MODE_EVENT | MODE_CONTINUOUS | MODE_STEP, "fmi3Terminate");
    INST->base.mode = MODE_TERMINATED;
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance c) {
    if (!c) return fmi3Error;
    layer_reset(&INST->base);
    return fmi3OK;
}

fmi3Status fmi3GetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Float64 values[], size_t nv) {
    size_t i, k = 0;
    REQUIRE(ANY_MODE & ~MODE_ERROR, "fmi3GetFloat64");
    if (INST->base.mode & (MODE_INITIALIZATION | MODE_EVENT | MODE_CONTINUOUS | MODE_STEP))
        if (layer_update(&INST->base)) return fail(c, "fmi3GetFloat64", INST->base.message);
    for (i = 0; i < n; i++) {
        if (vr[i] == 0) { if (k + 1 > nv) break; values[k++] = INST->base.time; continue; }
        if (vr[i] >= N_VR) return fail(c, "fmi3GetFloat64", "unknown value reference");
        if (k + VR_SIZE[vr[i]] > nv) break;
        memcpy(values + k, INST->base.v + VR_OFFSET[vr[i]], VR_SIZE[vr[i]] * sizeof(double));
        k += VR_SIZE[vr[i]];
    }
    if (i != n || k != nv) return fail(c, "fmi3GetFloat64", "nValues does not match the variables' sizes");
    return fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Float64 values[], size_t nv) {
    size_t i, k = 0;
    REQUIRE(ANY_MODE & ~(MODE_ERROR | MODE_TERMINATED), "fmi3SetFloat64");
    for (i = 0; i < n; i++) {
        if (vr[i] == 0 || vr[i] >= N_VR) return fail(c, "fmi3SetFloat64", "unknown value reference");
        if (!layer_settable(&INST->base, vr[i])) return fail(c, "fmi3SetFloat64", "variable cannot be set now");
        if (k + VR_SIZE[vr[i]] > nv) break;
        memcpy(INST->base.v + VR_OFFSET[vr[i]], values + k, VR_SIZE[vr[i]] * sizeof(double));
        k += VR_SIZE[vr[i]];
    }
    if (i != n || k != nv) return fail(c, "fmi3SetFloat64", "nValues does not match the variables' sizes");
    return fmi3OK;
}

#define NO_SUCH_VARIABLES(T, Name) \
    fmi3Status fmi3Get##Name(fmi3Instance c, const fmi3ValueReference vr[], size_t n, T values[], size_t nv) { \
        (void)vr; (void)values; (void)nv; return n ? fail(c, "fmi3Get" #Name, "the model has no such variables") : fmi3OK; } \
    fmi3Status fmi3Set##Name(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const T values[], size_t nv) { \
        (void)vr; (void)values; (void)nv; return n ? fail(c, "fmi3Set" #Name, "the model has no such variables") : fmi3OK; }
NO_SUCH_VARIABLES(fmi3Float32, Float32)
NO_SUCH_VARIABLES(fmi3Int8, Int8)
NO_SUCH_VARIABLES(fmi3UInt8, UInt8)
NO_SUCH_VARIABLES(fmi3Int16, Int16)
NO_SUCH_VARIABLES(fmi3UInt16, UInt16)
NO_SUCH_VARIABLES(fmi3Int32, Int32)
NO_SUCH_VARIABLES(fmi3UInt32, UInt32)
NO_SUCH_VARIABLES(fmi3Int64, Int64)
NO_SUCH_VARIABLES(fmi3UInt64, UInt64)
NO_SUCH_VARIABLES(fmi3Boolean, Boolean)
NO_SUCH_VARIABLES(fmi3String, String)

#define UNSUPPORTED(decl, fn) decl { return fail(c, fn, "not supported by this FMU"); }
UNSUPPORTED(fmi3Status fmi3GetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t n, size_t sizes[], fmi3Binary v[], size_t nv), "fmi3GetBinary")
UNSUPPORTED(fmi3Status fmi3SetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const size_t sizes[], const fmi3Binary v[], size_t nv), "fmi3SetBinary")
UNSUPPORTED(fmi3Status fmi3GetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Clock v[]), "fmi3GetClock")
UNSUPPORTED(fmi3Status fmi3SetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Clock v[]), "fmi3SetClock")
UNSUPPORTED(fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance c, fmi3ValueReference vr, size_t *n), "fmi3GetNumberOfVariableDependencies")
UNSUPPORTED(fmi3Status fmi3GetVariableDependencies(fmi3Instance c, fmi3ValueReference d, size_t ed[], fmi3ValueReference i[], size_t ei[], fmi3DependencyKind k[], size_t n), "fmi3GetVariableDependencies")
UNSUPPORTED(fmi3Status fmi3GetFMUState(fmi3Instance c, fmi3FMUState *s), "fmi3GetFMUState")
UNSUPPORTED(fmi3Status fmi3SetFMUState(fmi3Instance c, fmi3FMUState s), "fmi3SetFMUState")
UNSUPPORTED(fmi3Status fmi3FreeFMUState(fmi3Instance c, fmi3FMUState *s), "fmi3FreeFMUState")
UNSUPPORTED(fmi3Status fmi3SerializedFMUStateSize(fmi3Instance c, fmi3FMUState s, size_t *n), "fmi3SerializedFMUStateSize")
UNSUPPORTED(fmi3Status fmi3SerializeFMUState(fmi3Instance c, fmi3FMUState s, fmi3Byte b[], size_t n), "fmi3SerializeFMUState")
UNSUPPORTED(fmi3Status fmi3DeserializeFMUState(fmi3Instance c, const fmi3Byte b[], size_t n, fmi3FMUState *s), "fmi3DeserializeFMUState")
UNSUPPORTED(fmi3Status fmi3GetDirectionalDerivative(fmi3Instance c, const fmi3ValueReference u[], size_t nu, const fmi3ValueReference k[], size_t nk,
            const fmi3Float64 seed[], size_t ns, fmi3Float64 sens[], size_t nsens), "fmi3GetDirectionalDerivative")
UNSUPPORTED(fmi3Status fmi3GetAdjointDerivative(fmi3Instance c, const fmi3ValueReference u[], size_t nu, const fmi3ValueReference k[], size_t nk,
            const fmi3Float64 seed[], size_t ns, fmi3Float64 sens[], size_t nsens), "fmi3GetAdjointDerivative")
UNSUPPORTED(fmi3Status fmi3EnterConfigurationMode(fmi3Instance c), "fmi3EnterConfigurationMode")
UNSUPPORTED(fmi3Status fmi3ExitConfigurationMode(fmi3Instance c), "fmi3ExitConfigurationMode")
UNSUPPORTED(fmi3Status fmi3GetIntervalDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Float64 i[], fmi3IntervalQualifier q[]), "fmi3GetIntervalDecimal")
UNSUPPORTED(fmi3Status fmi3GetIntervalFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3UInt64 k[], fmi3UInt64 r[], fmi3IntervalQualifier q[]), "fmi3GetIntervalFraction")
UNSUPPORTED(fmi3Status fmi3GetShiftDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Float64 s[]), "fmi3GetShiftDecimal")
UNSUPPORTED(fmi3Status fmi3GetShiftFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3UInt64 k[], fmi3UInt64 r[]), "fmi3GetShiftFraction")
UNSUPPORTED(fmi3Status fmi3SetIntervalDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Float64 i[]), "fmi3SetIntervalDecimal")
UNSUPPORTED(fmi3Status fmi3SetIntervalFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3UInt64 k[], const fmi3UInt64 r[]), "fmi3SetIntervalFraction")
UNSUPPORTED(fmi3Status fmi3SetShiftDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Float64 s[]), "fmi3SetShiftDecimal")
UNSUPPORTED(fmi3Status fmi3SetShiftFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3UInt64 k[], const fmi3UInt64 r[]), "fmi3SetShiftFraction")
UNSUPPORTED(fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance c), "fmi3EvaluateDiscreteStates")
UNSUPPORTED(fmi3Status fmi3GetOutputDerivatives(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Int32 o[], fmi3Float64 v[], size_t nv), "fmi3GetOutputDerivatives")
UNSUPPORTED(fmi3Status fmi3ActivateModelPartition(fmi3Instance c, fmi3ValueReference clock, fmi3Float64 t), "fmi3ActivateModelPartition")

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance c, fmi3Boolean *update, fmi3Boolean *terminate,
                                    fmi3Boolean *nominalsChanged, fmi3Boolean *valuesChanged,
                                    fmi3Boolean *nextDefined, fmi3Float64 *next) {
    REQUIRE(MODE_EVENT | MODE_STEP, "fmi3UpdateDiscreteStates");
    *update = fmi3False; *terminate = fmi3False; *nominalsChanged = fmi3False;
    *valuesChanged = fmi3False; *nextDefined = fmi3False; *next = 0.0;
    return fmi3OK;
}

/* ---- Model Exchange ---- */

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance c) {
    REQUIRE(MODE_EVENT, "fmi3EnterContinuousTimeMode");
    INST->base.mode = MODE_CONTINUOUS;
    return fmi3OK;
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance c, fmi3Boolean noSet, fmi3Boolean *enterEvent, fmi3Boolean *terminate) {
    (void)noSet;
    REQUIRE(MODE_CONTINUOUS, "fmi3CompletedIntegratorStep");
    *enterEvent = fmi3False;
    *terminate = fmi3False;
    return fmi3OK;
}

fmi3Status fmi3SetTime(fmi3Instance c, fmi3Float64 time) {
    REQUIRE(MODE_EVENT | MODE_CONTINUOUS, "fmi3SetTime");
    INST->base.time = time;
    return fmi3OK;
}

fmi3Status fmi3SetContinuousStates(fmi3Instance c, const fmi3Float64 x[], size_t nx) {
    REQUIRE(MODE_CONTINUOUS, "fmi3SetContinuousStates");
    if (nx != NX) return fail(c, "fmi3SetContinuousStates", "wrong number of states");
    memcpy(INST->base.v + X_OFF, x, NX * sizeof(double));
    return fmi3OK;
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance c, fmi3Float64 dx[], size_t nx) {
    REQUIRE(MODE_INITIALIZATION | MODE_EVENT | MODE_CONTINUOUS | MODE_TERMINATED, "fmi3GetContinuousStateDerivatives");
    if (nx != NX) return fail(c, "fmi3GetContinuousStateDerivatives", "wrong number of states");
    if (layer_update(&INST->base)) return fail(c, "fmi3GetContinuousStateDerivatives", INST->base.message);
    memcpy(dx, INST->base.v + DX_OFF, NX * sizeof(double));
    return fmi3OK;
}

fmi3Status fmi3GetEventIndicators(fmi3Instance c, fmi3Float64 z[], size_t nz) {
    (void)z;
    REQUIRE(ANY_MODE & ~MODE_ERROR, "fmi3GetEventIndicators");
    return nz == 0 ? fmi3OK : fail(c, "fmi3GetEventIndicators", "the model has no event indicators");
}

fmi3Status fmi3GetContinuousStates(fmi3Instance c, fmi3Float64 x[], size_t nx) {
    REQUIRE(ANY_MODE & ~MODE_ERROR, "fmi3GetContinuousStates");
    if (nx != NX) return fail(c, "fmi3GetContinuousStates", "wrong number of states");
    memcpy(x, INST->base.v + X_OFF, NX * sizeof(double));
    return fmi3OK;
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance c, fmi3Float64 x[], size_t nx) {
    size_t i;
    REQUIRE(ANY_MODE & ~MODE_ERROR, "fmi3GetNominalsOfContinuousStates");
    for (i = 0; i < nx; i++) x[i] = 1.0;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance c, size_t *n) {
    if (!c) return fmi3Error;
    *n = 0;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance c, size_t *n) {
    if (!c) return fmi3Error;
    *n = NX;
    return fmi3OK;
}

/* ---- Co-Simulation ---- */

fmi3Status fmi3EnterStepMode(fmi3Instance c) {
    REQUIRE(MODE_EVENT | MODE_STEP, "fmi3EnterStepMode");
    INST->base.mode = MODE_STEP;
    return fmi3OK;
}

fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 t, fmi3Float64 h, fmi3Boolean noSet, fmi3Boolean *eventNeeded,
                      fmi3Boolean *terminate, fmi3Boolean *earlyReturn, fmi3Float64 *lastTime) {
    (void)noSet;
    REQUIRE(MODE_STEP, "fmi3DoStep");
    *eventNeeded = fmi3False; *terminate = fmi3False; *earlyReturn = fmi3False;
    if (h < 0) return fail(c, "fmi3DoStep", "negative communication step");
    if (layer_do_step(&INST->base, t, h)) { *lastTime = INST->base.time; return fail(c, "fmi3DoStep", INST->base.message); }
    *lastTime = INST->base.time;
    return fmi3OK;
}
