/* cladp-verify: the FMI 2.0 layer of the exported FMUs, every function of the FMI 2.0 C API
 * over the callbacks of model.h (controller.c or policy.c, placed above with layer.c).
 * Which call is allowed in which state is the MASK_* table below, checked by BEGIN at the
 * top of every function and nowhere else (as the Reference FMUs do): a call out of order
 * is refused with fmi2Error and a logged message, and the instance goes to its error
 * state, where only the getters (for diagnosis), the FMU state, fmi2Reset and
 * fmi2FreeInstance are allowed. The FMUs have no states and no event indicators. */
#include "fmi2Functions.h"

#define MODES_GET (MODE_INITIALIZATION | MODE_RUNNING | MODE_TERMINATED | MODE_ERROR)
#define MASK_fmi2SetDebugLogging MODE_ANY
#define MASK_fmi2SetupExperiment MODE_INSTANTIATED
#define MASK_fmi2EnterInitializationMode MODE_INSTANTIATED
#define MASK_fmi2ExitInitializationMode MODE_INITIALIZATION
#define MASK_fmi2Terminate MODE_RUNNING
#define MASK_fmi2Reset MODE_ANY
#define MASK_fmi2GetReal MODES_GET
#define MASK_fmi2GetInteger MODES_GET
#define MASK_fmi2GetBoolean MODES_GET
#define MASK_fmi2GetString MODES_GET
#define MASK_fmi2SetReal (MODE_INSTANTIATED | MODE_INITIALIZATION | MODE_RUNNING)
#define MASK_fmi2SetInteger (MODE_INSTANTIATED | MODE_INITIALIZATION | MODE_EVENT | MODE_STEP)
#define MASK_fmi2SetBoolean MASK_fmi2SetInteger
#define MASK_fmi2SetString MASK_fmi2SetInteger
#define MASK_fmi2GetFMUstate MODE_ANY
#define MASK_fmi2SetFMUstate MODE_ANY
#define MASK_fmi2FreeFMUstate MODE_ANY
#define MASK_fmi2SerializedFMUstateSize MODE_ANY
#define MASK_fmi2SerializeFMUstate MODE_ANY
#define MASK_fmi2DeSerializeFMUstate MODE_ANY
/* Model Exchange */
#define MASK_fmi2EnterEventMode (MODE_EVENT | MODE_CONTINUOUS)
#define MASK_fmi2NewDiscreteStates MODE_EVENT
#define MASK_fmi2EnterContinuousTimeMode MODE_EVENT
#define MASK_fmi2CompletedIntegratorStep MODE_CONTINUOUS
#define MASK_fmi2SetTime (MODE_EVENT | MODE_CONTINUOUS)
#define MASK_fmi2SetContinuousStates MODE_CONTINUOUS
#define MASK_fmi2GetEventIndicators (MODE_INITIALIZATION | MODE_EVENT | MODE_CONTINUOUS | MODE_TERMINATED | MODE_ERROR)
#define MASK_fmi2GetContinuousStates MASK_fmi2GetEventIndicators
#define MASK_fmi2GetDerivatives (MODE_EVENT | MODE_CONTINUOUS | MODE_TERMINATED | MODE_ERROR)
#define MASK_fmi2GetNominalsOfContinuousStates (MODE_INSTANTIATED | MODE_EVENT | MODE_CONTINUOUS | MODE_TERMINATED | MODE_ERROR)
/* Co-Simulation (the functions not offered, UNSUPPORTED, are refused in every state) */
#define MASK_fmi2DoStep MODE_STEP
#define MASK_fmi2GetRealStatus (MODE_STEP | MODE_TERMINATED)

typedef struct {
    Layer l;
    fmi2CallbackFunctions cb;
} Instance;

#define INST(c) (&((Instance *)(c))->l)

static fmi2Status fail(fmi2Component c, const char *fn, const char *why)
{
    Instance *i = (Instance *)c;
    i->l.mode = MODE_ERROR;
    if (i->cb.logger) i->cb.logger(i->cb.componentEnvironment, i->l.name, fmi2Error, "logStatusError", "%s: %s", fn, why);
    return fmi2Error;
}

static fmi2Status done(fmi2Component c, const char *fn, const char *why) { return why ? fail(c, fn, why) : fmi2OK; }

/* The instance is alive and the call allowed in its state (MASK_fn), or the call is refused. */
#define BEGIN(fn) \
    if (!layer_live(c)) return fmi2Error; \
    if (!(INST(c)->mode & MASK_##fn)) return fail(c, __func__, layer_refusal(INST(c)))

#define NONE(k) ((k) ? "the FMU has no such variables" : NULL)
#define UNSUPPORTED(decl, fn) decl { return layer_live(c) ? fail(c, #fn, "not supported by this FMU") : fmi2Error; }

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t k, const fmi2String cat[])
{ (void)on; (void)k; (void)cat; BEGIN(fmi2SetDebugLogging); return fmi2OK; }

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String res,
                              const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean logging)
{
    (void)res; (void)visible; (void)logging;
    const char *why = !guid || strcmp(guid, CV_GUID) != 0 ? "the GUID does not match the model description"
                    : type != fmi2CoSimulation && !MODEL_ME ? "this FMU is Co-Simulation only" : NULL;
    if (!cb) return NULL;
    if (why) {
        if (cb->logger) cb->logger(cb->componentEnvironment, name, fmi2Error, "logStatusError", "fmi2Instantiate: %s", why);
        return NULL;
    }
    Instance *i = (Instance *)layer_new(sizeof(Instance), name, type == fmi2CoSimulation);
    if (i) i->cb = *cb;
    return i;
}

void fmi2FreeInstance(fmi2Component c) { layer_free(c); }

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real t0, fmi2Boolean sd, fmi2Real t1)
{
    (void)td; (void)tol; (void)sd; (void)t1;
    BEGIN(fmi2SetupExperiment);
    model_start(&INST(c)->m, t0);
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    BEGIN(fmi2EnterInitializationMode);
    INST(c)->mode = MODE_INITIALIZATION;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{ BEGIN(fmi2ExitInitializationMode); return done(c, __func__, layer_initialize(INST(c))); }

fmi2Status fmi2Terminate(fmi2Component c) { BEGIN(fmi2Terminate); INST(c)->mode = MODE_TERMINATED; return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) { BEGIN(fmi2Reset); layer_reset(INST(c)); return fmi2OK; }

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t k, fmi2Real v[])
{ BEGIN(fmi2GetReal); return done(c, __func__, layer_get_floats(INST(c), vr, k, v)); }
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t k, const fmi2Real v[])
{ BEGIN(fmi2SetReal); return done(c, __func__, layer_set_floats(INST(c), vr, k, v)); }
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t k, fmi2Integer v[])
{ BEGIN(fmi2GetInteger); return done(c, __func__, layer_get_ints(INST(c), vr, k, v)); }
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t k, const fmi2Integer v[])
{ (void)vr; (void)v; BEGIN(fmi2SetInteger); return done(c, __func__, k ? "the Integer variables are outputs" : NULL); }
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t k, fmi2Boolean v[])
{ (void)vr; (void)v; BEGIN(fmi2GetBoolean); return done(c, __func__, NONE(k)); }
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t k, const fmi2Boolean v[])
{ (void)vr; (void)v; BEGIN(fmi2SetBoolean); return done(c, __func__, NONE(k)); }
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t k, fmi2String v[])
{ (void)vr; (void)v; BEGIN(fmi2GetString); return done(c, __func__, NONE(k)); }
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t k, const fmi2String v[])
{ (void)vr; (void)v; BEGIN(fmi2SetString); return done(c, __func__, NONE(k)); }

/* The FMU state (layer.c). */
LAYER_FMU_STATE_FUNCTIONS(fmi2Status, fmi2Component, fmi2FMUstate, fmi2Byte, fmi2GetFMUstate, fmi2SetFMUstate, fmi2FreeFMUstate,
                          fmi2SerializedFMUstateSize, fmi2SerializeFMUstate, fmi2DeSerializeFMUstate)
UNSUPPORTED(fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference a[], size_t na,
            const fmi2ValueReference b[], size_t nb, const fmi2Real dv[], fmi2Real out[]), fmi2GetDirectionalDerivative)

/* ---- Model Exchange: no states, no event indicators ---- */
fmi2Status fmi2EnterEventMode(fmi2Component c) { BEGIN(fmi2EnterEventMode); INST(c)->mode = MODE_EVENT; return fmi2OK; }
fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *e)
{ BEGIN(fmi2NewDiscreteStates); memset(e, 0, sizeof *e); return fmi2OK; }      /* no events, nothing changed */
fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c)
{ BEGIN(fmi2EnterContinuousTimeMode); INST(c)->mode = MODE_CONTINUOUS; return fmi2OK; }
fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean no, fmi2Boolean *event, fmi2Boolean *term)
{ (void)no; BEGIN(fmi2CompletedIntegratorStep); *event = *term = fmi2False; return fmi2OK; }
fmi2Status fmi2SetTime(fmi2Component c, fmi2Real t) { BEGIN(fmi2SetTime); layer_set_time(INST(c), t); return fmi2OK; }
fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t k)
{ (void)x; BEGIN(fmi2SetContinuousStates); return done(c, __func__, k ? "the FMU has no states" : NULL); }
fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real dx[], size_t k)
{ (void)dx; BEGIN(fmi2GetDerivatives); return done(c, __func__, k ? "the FMU has no states" : NULL); }
fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real z[], size_t k)
{ (void)z; BEGIN(fmi2GetEventIndicators); return done(c, __func__, k ? "the FMU has no event indicators" : NULL); }
fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t k)
{ (void)x; BEGIN(fmi2GetContinuousStates); return done(c, __func__, k ? "the FMU has no states" : NULL); }
fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x[], size_t k)
{ (void)x; BEGIN(fmi2GetNominalsOfContinuousStates); return done(c, __func__, k ? "the FMU has no states" : NULL); }

/* ---- Co-Simulation ---- */
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no)
{ (void)no; BEGIN(fmi2DoStep); return done(c, __func__, model_step(&INST(c)->m, t, h, INST(c)->why, sizeof INST(c)->why)); }
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *v)
{
    BEGIN(fmi2GetRealStatus);
    if (k != fmi2LastSuccessfulTime) return fail(c, __func__, "only fmi2LastSuccessfulTime is offered");
    *v = model_time(&INST(c)->m);
    return fmi2OK;
}
UNSUPPORTED(fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t k,
            const fmi2Integer o[], const fmi2Real v[]), fmi2SetRealInputDerivatives)
UNSUPPORTED(fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t k,
            const fmi2Integer o[], fmi2Real v[]), fmi2GetRealOutputDerivatives)
UNSUPPORTED(fmi2Status fmi2CancelStep(fmi2Component c), fmi2CancelStep)
UNSUPPORTED(fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v), fmi2GetStatus)
UNSUPPORTED(fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *v), fmi2GetIntegerStatus)
UNSUPPORTED(fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v), fmi2GetBooleanStatus)
UNSUPPORTED(fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v), fmi2GetStringStatus)
