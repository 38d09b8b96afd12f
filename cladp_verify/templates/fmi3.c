/* cladp-verify: the FMI 3.0 layer of the exported FMUs, every function of the FMI 3.0 C API
 * over the callbacks of model.h (controller.c or policy.c, placed above with layer.c).
 * Which call is allowed in which state is the MASK_* table below, checked by BEGIN at the
 * top of every function offered and nowhere else (as the Reference FMUs do): a call out
 * of order is refused with fmi3Error and a logged message, and the instance goes to its
 * error state, where only the getters (for diagnosis), the FMU state, fmi3Reset and
 * fmi3FreeInstance are allowed. Scheduled Execution is not offered; the FMUs have no
 * states, no event indicators and no clocks. */
#include "fmi3Functions.h"

#define MODES_GET (MODE_INITIALIZATION | MODE_RUNNING | MODE_TERMINATED | MODE_ERROR)
#define MODES_SET (MODE_INSTANTIATED | MODE_INITIALIZATION | MODE_RUNNING)
#define MODES_EQUATIONS (MODE_INITIALIZATION | MODE_EVENT | MODE_CONTINUOUS | MODE_TERMINATED | MODE_ERROR)
#define MASK_fmi3SetDebugLogging MODE_ANY
#define MASK_fmi3EnterInitializationMode MODE_INSTANTIATED
#define MASK_fmi3ExitInitializationMode MODE_INITIALIZATION
#define MASK_fmi3EnterEventMode (MODE_CONTINUOUS | MODE_STEP)
#define MASK_fmi3Terminate MODE_RUNNING
#define MASK_fmi3Reset MODE_ANY
#define MASK_fmi3GetFloat64 MODES_GET
#define MASK_fmi3SetFloat64 MODES_SET
#define MASK_fmi3GetInt32 MODES_GET
#define MASK_fmi3SetInt32 MODES_SET
#define MASK_fmi3GetOther MODES_GET               /* the types the FMUs have no variables of */
#define MASK_fmi3SetOther MODES_SET
#define MASK_fmi3GetFMUState MODE_ANY
#define MASK_fmi3SetFMUState MODE_ANY
#define MASK_fmi3FreeFMUState MODE_ANY
#define MASK_fmi3SerializedFMUStateSize MODE_ANY
#define MASK_fmi3SerializeFMUState MODE_ANY
#define MASK_fmi3DeserializeFMUState MODE_ANY
#define MASK_fmi3UpdateDiscreteStates MODE_EVENT
/* Model Exchange */
#define MASK_fmi3EnterContinuousTimeMode MODE_EVENT
#define MASK_fmi3CompletedIntegratorStep MODE_CONTINUOUS
#define MASK_fmi3SetTime (MODE_EVENT | MODE_CONTINUOUS)
#define MASK_fmi3SetContinuousStates MODE_CONTINUOUS
#define MASK_fmi3GetContinuousStateDerivatives MODES_EQUATIONS
#define MASK_fmi3GetEventIndicators MODES_EQUATIONS
#define MASK_fmi3GetContinuousStates MODES_EQUATIONS
#define MASK_fmi3GetNominalsOfContinuousStates MODES_EQUATIONS
#define MASK_fmi3GetNumberOfEventIndicators MODE_ANY
#define MASK_fmi3GetNumberOfContinuousStates MODE_ANY
/* Co-Simulation (the functions not offered, UNSUPPORTED, are refused in every state) */
#define MASK_fmi3EnterStepMode (MODE_EVENT | MODE_STEP)
#define MASK_fmi3DoStep MODE_STEP

typedef struct {
    Layer l;
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log;
} Instance;

#define INST(c) (&((Instance *)(c))->l)
#define SCALARS "nValues does not match the variables (all are scalars)"

static fmi3Status fail(fmi3Instance c, const char *fn, const char *why)
{
    Instance *i = (Instance *)c;
    char msg[320];
    i->l.mode = MODE_ERROR;
    snprintf(msg, sizeof msg, "%s: %s", fn, why);
    if (i->log) i->log(i->env, fmi3Error, "logStatusError", msg);
    return fmi3Error;
}

static fmi3Status done(fmi3Instance c, const char *fn, const char *why) { return why ? fail(c, fn, why) : fmi3OK; }

/* The instance is alive and the call allowed in its state (MASK_fn), or the call is refused. */
#define BEGIN(fn) \
    if (!layer_live(c)) return fmi3Error; \
    if (!(INST(c)->mode & MASK_##fn)) return fail(c, __func__, layer_refusal(INST(c)))

#define UNSUPPORTED(decl, fn) decl { return layer_live(c) ? fail(c, #fn, "not supported by this FMU") : fmi3Error; }

const char *fmi3GetVersion(void) { return fmi3Version; }
fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean on, size_t k, const fmi3String cat[])
{ (void)on; (void)k; (void)cat; BEGIN(fmi3SetDebugLogging); return fmi3OK; }

static fmi3Instance instantiate(fmi3String name, fmi3String token, fmi3InstanceEnvironment env,
                                fmi3LogMessageCallback log, int cs)
{
    const char *why = !token || strcmp(token, CV_GUID) != 0 ? "the instantiation token does not match the model description"
                    : !cs && !MODEL_ME ? "this FMU is Co-Simulation only" : NULL;
    if (why) {
        if (log) log(env, fmi3Error, "logStatusError", why);
        return NULL;
    }
    Instance *i = (Instance *)layer_new(sizeof(Instance), name, cs);
    if (i) { i->env = env; i->log = log; }
    return i;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String name, fmi3String token, fmi3String res, fmi3Boolean visible,
                                          fmi3Boolean logging, fmi3InstanceEnvironment env, fmi3LogMessageCallback log)
{ (void)res; (void)visible; (void)logging; return instantiate(name, token, env, log, 0); }

fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String res, fmi3Boolean visible,
                                         fmi3Boolean logging, fmi3Boolean eventMode, fmi3Boolean earlyReturn,
                                         const fmi3ValueReference req[], size_t nreq, fmi3InstanceEnvironment env,
                                         fmi3LogMessageCallback log, fmi3IntermediateUpdateCallback update)
{
    (void)res; (void)visible; (void)logging; (void)eventMode; (void)earlyReturn; (void)req; (void)nreq; (void)update;
    return instantiate(name, token, env, log, 1);
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String name, fmi3String token, fmi3String res, fmi3Boolean visible,
                                               fmi3Boolean logging, fmi3InstanceEnvironment env, fmi3LogMessageCallback log,
                                               fmi3ClockUpdateCallback clock, fmi3LockPreemptionCallback lock,
                                               fmi3UnlockPreemptionCallback unlock)
{
    (void)name; (void)token; (void)res; (void)visible; (void)logging; (void)clock; (void)lock; (void)unlock;
    if (log) log(env, fmi3Error, "logStatusError", "Scheduled Execution is not supported");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance c) { layer_free(c); }

fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean tolDefined, fmi3Float64 tol, fmi3Float64 start,
                                       fmi3Boolean stopDefined, fmi3Float64 stop)
{
    (void)tolDefined; (void)tol; (void)stopDefined; (void)stop;
    BEGIN(fmi3EnterInitializationMode);
    model_start(&INST(c)->m, start);
    INST(c)->mode = MODE_INITIALIZATION;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance c)
{ BEGIN(fmi3ExitInitializationMode); return done(c, __func__, layer_initialize(INST(c))); }
fmi3Status fmi3EnterEventMode(fmi3Instance c) { BEGIN(fmi3EnterEventMode); INST(c)->mode = MODE_EVENT; return fmi3OK; }
fmi3Status fmi3Terminate(fmi3Instance c) { BEGIN(fmi3Terminate); INST(c)->mode = MODE_TERMINATED; return fmi3OK; }
fmi3Status fmi3Reset(fmi3Instance c) { BEGIN(fmi3Reset); layer_reset(INST(c)); return fmi3OK; }

fmi3Status fmi3GetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t k, fmi3Float64 v[], size_t nv)
{ BEGIN(fmi3GetFloat64); return done(c, __func__, nv != k ? SCALARS : layer_get_floats(INST(c), vr, k, v)); }
fmi3Status fmi3SetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t k, const fmi3Float64 v[], size_t nv)
{ BEGIN(fmi3SetFloat64); return done(c, __func__, nv != k ? SCALARS : layer_set_floats(INST(c), vr, k, v)); }
fmi3Status fmi3GetInt32(fmi3Instance c, const fmi3ValueReference vr[], size_t k, fmi3Int32 v[], size_t nv)
{ BEGIN(fmi3GetInt32); return done(c, __func__, nv != k ? SCALARS : layer_get_ints(INST(c), vr, k, v)); }
fmi3Status fmi3SetInt32(fmi3Instance c, const fmi3ValueReference vr[], size_t k, const fmi3Int32 v[], size_t nv)
{ (void)vr; (void)v; (void)nv; BEGIN(fmi3SetInt32); return done(c, __func__, k ? "the Int32 variables are outputs" : NULL); }

/* The types the FMUs have no variables of: nothing to get or set. */
#define NO_SUCH_VARIABLES(T, Name) \
    fmi3Status fmi3Get##Name(fmi3Instance c, const fmi3ValueReference vr[], size_t k, T v[], size_t nv) { \
        (void)vr; (void)v; (void)nv; BEGIN(fmi3GetOther); return done(c, __func__, k ? "the FMU has no such variables" : NULL); } \
    fmi3Status fmi3Set##Name(fmi3Instance c, const fmi3ValueReference vr[], size_t k, const T v[], size_t nv) { \
        (void)vr; (void)v; (void)nv; BEGIN(fmi3SetOther); return done(c, __func__, k ? "the FMU has no such variables" : NULL); }
NO_SUCH_VARIABLES(fmi3Float32, Float32)
NO_SUCH_VARIABLES(fmi3Int8, Int8)
NO_SUCH_VARIABLES(fmi3UInt8, UInt8)
NO_SUCH_VARIABLES(fmi3Int16, Int16)
NO_SUCH_VARIABLES(fmi3UInt16, UInt16)
NO_SUCH_VARIABLES(fmi3UInt32, UInt32)
NO_SUCH_VARIABLES(fmi3Int64, Int64)
NO_SUCH_VARIABLES(fmi3UInt64, UInt64)
NO_SUCH_VARIABLES(fmi3Boolean, Boolean)
NO_SUCH_VARIABLES(fmi3String, String)
UNSUPPORTED(fmi3Status fmi3GetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t k, size_t sizes[], fmi3Binary v[], size_t nv), fmi3GetBinary)
UNSUPPORTED(fmi3Status fmi3SetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t k, const size_t sizes[], const fmi3Binary v[], size_t nv), fmi3SetBinary)
UNSUPPORTED(fmi3Status fmi3GetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t k, fmi3Clock v[]), fmi3GetClock)
UNSUPPORTED(fmi3Status fmi3SetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t k, const fmi3Clock v[]), fmi3SetClock)
UNSUPPORTED(fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance c, fmi3ValueReference vr, size_t *k), fmi3GetNumberOfVariableDependencies)
UNSUPPORTED(fmi3Status fmi3GetVariableDependencies(fmi3Instance c, fmi3ValueReference d, size_t ed[], fmi3ValueReference i[], size_t ei[],
            fmi3DependencyKind kd[], size_t k), fmi3GetVariableDependencies)

/* The FMU state (layer.c). */
LAYER_FMU_STATE_FUNCTIONS(fmi3Status, fmi3Instance, fmi3FMUState, fmi3Byte, fmi3GetFMUState, fmi3SetFMUState, fmi3FreeFMUState,
                          fmi3SerializedFMUStateSize, fmi3SerializeFMUState, fmi3DeserializeFMUState)

UNSUPPORTED(fmi3Status fmi3GetDirectionalDerivative(fmi3Instance c, const fmi3ValueReference u[], size_t nu, const fmi3ValueReference kk[], size_t nk,
            const fmi3Float64 seed[], size_t ns, fmi3Float64 sens[], size_t nsens), fmi3GetDirectionalDerivative)
UNSUPPORTED(fmi3Status fmi3GetAdjointDerivative(fmi3Instance c, const fmi3ValueReference u[], size_t nu, const fmi3ValueReference kk[], size_t nk,
            const fmi3Float64 seed[], size_t ns, fmi3Float64 sens[], size_t nsens), fmi3GetAdjointDerivative)
UNSUPPORTED(fmi3Status fmi3EnterConfigurationMode(fmi3Instance c), fmi3EnterConfigurationMode)
UNSUPPORTED(fmi3Status fmi3ExitConfigurationMode(fmi3Instance c), fmi3ExitConfigurationMode)
UNSUPPORTED(fmi3Status fmi3GetIntervalDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t k, fmi3Float64 i[], fmi3IntervalQualifier q[]), fmi3GetIntervalDecimal)
UNSUPPORTED(fmi3Status fmi3GetIntervalFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t k, fmi3UInt64 a[], fmi3UInt64 r[], fmi3IntervalQualifier q[]), fmi3GetIntervalFraction)
UNSUPPORTED(fmi3Status fmi3GetShiftDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t k, fmi3Float64 s[]), fmi3GetShiftDecimal)
UNSUPPORTED(fmi3Status fmi3GetShiftFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t k, fmi3UInt64 a[], fmi3UInt64 r[]), fmi3GetShiftFraction)
UNSUPPORTED(fmi3Status fmi3SetIntervalDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t k, const fmi3Float64 i[]), fmi3SetIntervalDecimal)
UNSUPPORTED(fmi3Status fmi3SetIntervalFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t k, const fmi3UInt64 a[], const fmi3UInt64 r[]), fmi3SetIntervalFraction)
UNSUPPORTED(fmi3Status fmi3SetShiftDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t k, const fmi3Float64 s[]), fmi3SetShiftDecimal)
UNSUPPORTED(fmi3Status fmi3SetShiftFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t k, const fmi3UInt64 a[], const fmi3UInt64 r[]), fmi3SetShiftFraction)
UNSUPPORTED(fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance c), fmi3EvaluateDiscreteStates)
UNSUPPORTED(fmi3Status fmi3GetOutputDerivatives(fmi3Instance c, const fmi3ValueReference vr[], size_t k, const fmi3Int32 o[], fmi3Float64 v[], size_t nv), fmi3GetOutputDerivatives)
UNSUPPORTED(fmi3Status fmi3ActivateModelPartition(fmi3Instance c, fmi3ValueReference clock, fmi3Float64 t), fmi3ActivateModelPartition)

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance c, fmi3Boolean *update, fmi3Boolean *terminate, fmi3Boolean *nominals,
                                    fmi3Boolean *values, fmi3Boolean *nextDefined, fmi3Float64 *next)
{
    BEGIN(fmi3UpdateDiscreteStates);
    *update = *terminate = *nominals = *values = *nextDefined = fmi3False;
    *next = 0.0;
    return fmi3OK;
}

/* ---- Model Exchange: no states, no event indicators ---- */
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance c)
{ BEGIN(fmi3EnterContinuousTimeMode); INST(c)->mode = MODE_CONTINUOUS; return fmi3OK; }
fmi3Status fmi3CompletedIntegratorStep(fmi3Instance c, fmi3Boolean noSet, fmi3Boolean *event, fmi3Boolean *terminate)
{ (void)noSet; BEGIN(fmi3CompletedIntegratorStep); *event = *terminate = fmi3False; return fmi3OK; }
fmi3Status fmi3SetTime(fmi3Instance c, fmi3Float64 t) { BEGIN(fmi3SetTime); layer_set_time(INST(c), t); return fmi3OK; }
#define NO_STATES(fn, T, what) \
    fmi3Status fn(fmi3Instance c, T x[], size_t k) { (void)x; BEGIN(fn); return done(c, __func__, k ? "the FMU has no " what : NULL); }
NO_STATES(fmi3SetContinuousStates, const fmi3Float64, "states")
NO_STATES(fmi3GetContinuousStateDerivatives, fmi3Float64, "states")
NO_STATES(fmi3GetEventIndicators, fmi3Float64, "event indicators")
NO_STATES(fmi3GetContinuousStates, fmi3Float64, "states")
NO_STATES(fmi3GetNominalsOfContinuousStates, fmi3Float64, "states")
fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance c, size_t *k) { BEGIN(fmi3GetNumberOfEventIndicators); *k = 0; return fmi3OK; }
fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance c, size_t *k) { BEGIN(fmi3GetNumberOfContinuousStates); *k = 0; return fmi3OK; }

/* ---- Co-Simulation ---- */
fmi3Status fmi3EnterStepMode(fmi3Instance c)
{
    BEGIN(fmi3EnterStepMode);
    if (!INST(c)->cs) return fail(c, __func__, "a Model Exchange instance has no step mode");
    INST(c)->mode = MODE_STEP;
    return fmi3OK;
}

fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 t, fmi3Float64 h, fmi3Boolean noSet, fmi3Boolean *eventNeeded,
                      fmi3Boolean *terminate, fmi3Boolean *earlyReturn, fmi3Float64 *lastTime)
{
    (void)noSet;
    BEGIN(fmi3DoStep);
    *eventNeeded = *terminate = *earlyReturn = fmi3False;
    const char *why = model_step(&INST(c)->m, t, h, INST(c)->why, sizeof INST(c)->why);
    *lastTime = model_time(&INST(c)->m);
    return done(c, __func__, why);
}
