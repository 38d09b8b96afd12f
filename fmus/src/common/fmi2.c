/* Shared FMI 2.0 layer (Model Exchange and Co-Simulation) for the models in
 * fmus/src. The model supplies model_derivatives() and config.h; this file
 * supplies every function of the FMI 2.0 C API. */
#include <stdio.h>
#include <stdlib.h>
#include "fmi2Functions.h"
#include "layer.h"

typedef struct {
    Instance base;
    fmi2CallbackFunctions cb;
    char name[128];
} Fmi2Instance;

#define INST ((Fmi2Instance *)c)

static fmi2Status fail(fmi2Component c, const char *fn, const char *why) {
    if (c) {
        INST->base.mode = MODE_ERROR;
        if (INST->cb.logger)
            INST->cb.logger(INST->cb.componentEnvironment, INST->name, fmi2Error, "logStatusError",
                            "%s: %s (t = %g)", fn, why, INST->base.time);
    }
    return fmi2Error;
}

#define REQUIRE(modes, fn) \
    if (!c) return fmi2Error; \
    if (!(INST->base.mode & (modes))) return fail(c, fn, "not allowed in the current state");

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) {
    (void)on; (void)n; (void)cat;
    return c ? fmi2OK : fmi2Error;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String resources,
                              const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean logging) {
    Fmi2Instance *c;
    (void)resources; (void)visible; (void)logging;
    if (!cb || !guid || strcmp(guid, INSTANTIATION_TOKEN) != 0) {
        if (cb && cb->logger)
            cb->logger(cb->componentEnvironment, name, fmi2Error, "logStatusError",
                       "fmi2Instantiate: GUID does not match the model description");
        return NULL;
    }
    c = (Fmi2Instance *)calloc(1, sizeof(Fmi2Instance));
    if (!c) return NULL;
    c->cb = *cb;
    strncpy(c->name, name ? name : "instance", sizeof(c->name) - 1);
    layer_reset(&c->base);
    c->base.co_simulation = (type == fmi2CoSimulation);
    return c;
}

void fmi2FreeInstance(fmi2Component c) { free(c); }

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDefined, fmi2Real tol, fmi2Real start,
                               fmi2Boolean stopDefined, fmi2Real stop) {
    (void)tolDefined; (void)tol; (void)stopDefined; (void)stop;
    REQUIRE(MODE_INSTANTIATED, "fmi2SetupExperiment");
    INST->base.time = start;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    REQUIRE(MODE_INSTANTIATED, "fmi2EnterInitializationMode");
    INST->base.mode = MODE_INITIALIZATION;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    REQUIRE(MODE_INITIALIZATION, "fmi2ExitInitializationMode");
    layer_initial_states(&INST->base);
    if (layer_update(&INST->base)) return fail(c, "fmi2ExitInitializationMode", INST->base.message);
    INST->base.mode = INST->base.co_simulation ? MODE_STEP : MODE_EVENT;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    REQUIRE(MODE_EVENT | MODE_CONTINUOUS | MODE_STEP, "fmi2Terminate");
    INST->base.mode = MODE_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    if (!c) return fmi2Error;
    layer_reset(&INST->base);
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real value[]) {
    size_t i;
    REQUIRE(ANY_MODE & ~MODE_ERROR, "fmi2GetReal");
    if (INST->base.mode & (MODE_INITIALIZATION | MODE_EVENT | MODE_CONTINUOUS | MODE_STEP))
        if (layer_update(&INST->base)) return fail(c, "fmi2GetReal", INST->base.message);
    for (i = 0; i < n; i++) {
        if (vr[i] >= N_VR || VR_SIZE[vr[i]] != 1) return fail(c, "fmi2GetReal", "unknown value reference");
        value[i] = INST->base.v[VR_OFFSET[vr[i]]];
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real value[]) {
    size_t i;
    REQUIRE(ANY_MODE & ~(MODE_ERROR | MODE_TERMINATED), "fmi2SetReal");
    for (i = 0; i < n; i++) {
        if (vr[i] >= N_VR || VR_SIZE[vr[i]] != 1) return fail(c, "fmi2SetReal", "unknown value reference");
        if (!layer_settable(&INST->base, vr[i])) return fail(c, "fmi2SetReal", "variable cannot be set now");
        INST->base.v[VR_OFFSET[vr[i]]] = value[i];
    }
    return fmi2OK;
}

#define NO_SUCH_VARIABLES(T, Name) \
    fmi2Status fmi2Get##Name(fmi2Component c, const fmi2ValueReference vr[], size_t n, T value[]) { \
        (void)vr; (void)value; return n ? fail(c, "fmi2Get" #Name, "the model has no such variables") : fmi2OK; } \
    fmi2Status fmi2Set##Name(fmi2Component c, const fmi2ValueReference vr[], size_t n, const T value[]) { \
        (void)vr; (void)value; return n ? fail(c, "fmi2Set" #Name, "the model has no such variables") : fmi2OK; }
NO_SUCH_VARIABLES(fmi2Integer, Integer)
NO_SUCH_VARIABLES(fmi2Boolean, Boolean)
NO_SUCH_VARIABLES(fmi2String, String)

#define UNSUPPORTED(decl, fn) decl { return fail(c, fn, "not supported by this FMU"); }
UNSUPPORTED(fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s), "fmi2GetFMUstate")
UNSUPPORTED(fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s), "fmi2SetFMUstate")
UNSUPPORTED(fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s), "fmi2FreeFMUstate")
UNSUPPORTED(fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n), "fmi2SerializedFMUstateSize")
UNSUPPORTED(fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n), "fmi2SerializeFMUstate")
UNSUPPORTED(fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s), "fmi2DeSerializeFMUstate")
UNSUPPORTED(fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
            const fmi2ValueReference k[], size_t nk, const fmi2Real dk[], fmi2Real du[]), "fmi2GetDirectionalDerivative")
UNSUPPORTED(fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
            const fmi2Integer order[], const fmi2Real value[]), "fmi2SetRealInputDerivatives")
UNSUPPORTED(fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
            const fmi2Integer order[], fmi2Real value[]), "fmi2GetRealOutputDerivatives")
UNSUPPORTED(fmi2Status fmi2CancelStep(fmi2Component c), "fmi2CancelStep")
UNSUPPORTED(fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status *v), "fmi2GetStatus")
UNSUPPORTED(fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *v), "fmi2GetRealStatus")
UNSUPPORTED(fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer *v), "fmi2GetIntegerStatus")
UNSUPPORTED(fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v), "fmi2GetBooleanStatus")
UNSUPPORTED(fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String *v), "fmi2GetStringStatus")

/* ---- Model Exchange ---- */

fmi2Status fmi2EnterEventMode(fmi2Component c) {
    REQUIRE(MODE_EVENT | MODE_CONTINUOUS, "fmi2EnterEventMode");
    INST->base.mode = MODE_EVENT;
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *info) {
    REQUIRE(MODE_EVENT, "fmi2NewDiscreteStates");
    info->newDiscreteStatesNeeded = fmi2False;
    info->terminateSimulation = fmi2False;
    info->nominalsOfContinuousStatesChanged = fmi2False;
    info->valuesOfContinuousStatesChanged = fmi2False;
    info->nextEventTimeDefined = fmi2False;
    info->nextEventTime = 0.0;
#if NZ > 0 || TIME_EVENTS
    {
        Instance *b = &INST->base;
        int r = model_event(b->time, b->v + X_OFF, b->v + U_OFF, b->v + P_OFF);
        info->valuesOfContinuousStatesChanged = (r & 1) ? fmi2True : fmi2False;
        info->newDiscreteStatesNeeded = (r & 2) ? fmi2True : fmi2False;
    }
#endif
#if TIME_EVENTS
    {
        double te = model_next_event_time(INST->base.time, INST->base.v + P_OFF);
        if (isfinite(te)) {
            info->nextEventTimeDefined = fmi2True;
            info->nextEventTime = te;
        }
    }
#endif
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) {
    REQUIRE(MODE_EVENT, "fmi2EnterContinuousTimeMode");
    INST->base.mode = MODE_CONTINUOUS;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSet, fmi2Boolean *enterEvent,
                                       fmi2Boolean *terminate) {
    (void)noSet;
    REQUIRE(MODE_CONTINUOUS, "fmi2CompletedIntegratorStep");
    *enterEvent = fmi2False;
    *terminate = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time) {
    REQUIRE(MODE_EVENT | MODE_CONTINUOUS, "fmi2SetTime");
    INST->base.time = time;
    return fmi2OK;
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    REQUIRE(MODE_CONTINUOUS, "fmi2SetContinuousStates");
    if (nx != NX) return fail(c, "fmi2SetContinuousStates", "wrong number of states");
    memcpy(INST->base.v + X_OFF, x, NX * sizeof(double));
    return fmi2OK;
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real dx[], size_t nx) {
    REQUIRE(MODE_INITIALIZATION | MODE_EVENT | MODE_CONTINUOUS | MODE_TERMINATED, "fmi2GetDerivatives");
    if (nx != NX) return fail(c, "fmi2GetDerivatives", "wrong number of states");
    if (layer_update(&INST->base)) return fail(c, "fmi2GetDerivatives", INST->base.message);
    memcpy(dx, INST->base.v + DX_OFF, NX * sizeof(double));
    return fmi2OK;
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real z[], size_t nz) {
    REQUIRE(ANY_MODE & ~MODE_ERROR, "fmi2GetEventIndicators");
    if (nz != NZ) return fail(c, "fmi2GetEventIndicators", "wrong number of event indicators");
#if NZ > 0
    {
        Instance *b = &INST->base;
        model_event_indicators(b->time, b->v + X_OFF, b->v + U_OFF, b->v + P_OFF, z);
    }
#else
    (void)z;
#endif
    return fmi2OK;
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    REQUIRE(ANY_MODE & ~MODE_ERROR, "fmi2GetContinuousStates");
    if (nx != NX) return fail(c, "fmi2GetContinuousStates", "wrong number of states");
    memcpy(x, INST->base.v + X_OFF, NX * sizeof(double));
    return fmi2OK;
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    size_t i;
    REQUIRE(ANY_MODE & ~MODE_ERROR, "fmi2GetNominalsOfContinuousStates");
    for (i = 0; i < nx; i++) x[i] = 1.0;
    return fmi2OK;
}

/* ---- Co-Simulation ---- */

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSet) {
    (void)noSet;
    REQUIRE(MODE_STEP, "fmi2DoStep");
    if (h < 0) return fail(c, "fmi2DoStep", "negative communication step");
    if (layer_do_step(&INST->base, t, h)) return fail(c, "fmi2DoStep", INST->base.message);
    return fmi2OK;
}
