/* cladp-verify: the learning controller (controller.c) as an FMI 2.0 Co-Simulation FMU.
 * Real value references as in controller.c; Integer 1 history_count, 2 history_replacements.
 * The functions it does not offer are fmi2_unsupported.c, placed after it. */
#include "fmi2Functions.h"
#define CV_HAS_INTEGER
#define CV_HAS_FMU_STATE
#define CV_HAS_REAL_STATUS

typedef struct {
    Learner c;
    fmi2CallbackFunctions cb;
    char name[128];
} Instance;

static fmi2Status fail(fmi2Component c, const char *fn, const char *why)
{
    Instance *i = (Instance *)c;
    if (i) {
        i->c.s.failed = 1;
        if (i->cb.logger) i->cb.logger(i->cb.componentEnvironment, i->name, fmi2Error, "logStatusError", "%s: %s", fn, why);
    }
    return fmi2Error;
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
    Instance *i = (Instance *)calloc(1, sizeof(Instance));
    if (!i) return NULL;
    i->cb = *cb;
    strncpy(i->name, name ? name : "controller", sizeof(i->name) - 1);
    cl_reset(&i->c);
    return i;
}

void fmi2FreeInstance(fmi2Component c) { free(c); }
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real t0, fmi2Boolean sd, fmi2Real t1)
{ (void)td; (void)tol; (void)sd; (void)t1; if (!c) return fmi2Error; ((Instance *)c)->c.s.t0 = t0; return fmi2OK; }
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return c ? fmi2OK : fmi2Error; }

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    Instance *i = (Instance *)c;
    if (!i) return fmi2Error;
    cl_start(&i->c);
    i->c.s.initialized = 1;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) { return c ? fmi2OK : fmi2Error; }
fmi2Status fmi2Reset(fmi2Component c)
{
    if (!c) return fmi2Error;
    cl_reset(&((Instance *)c)->c);
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t k, fmi2Real value[])
{
    Instance *i = (Instance *)c;
    if (!i) return fmi2Error;
    for (size_t j = 0; j < k; j++) {
        const char *why = cl_get(&i->c, vr[j], &value[j]);
        if (why) return fail(i, "fmi2GetReal", why);
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t k, const fmi2Real value[])
{
    Instance *i = (Instance *)c;
    if (!i) return fmi2Error;
    for (size_t j = 0; j < k; j++) {
        if (vr[j] == 0) return fail(i, "fmi2SetReal", "not an input or a parameter");
        const char *why = cl_set(&i->c, vr[j], value[j]);
        if (why) return fail(i, "fmi2SetReal", why);
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t k, fmi2Integer v[])
{
    Instance *i = (Instance *)c;
    if (!i) return fmi2Error;
    for (size_t j = 0; j < k; j++) {
        if (vr[j] < 1 || vr[j] > 2) return fail(i, "fmi2GetInteger", "unknown value reference");
        v[j] = (fmi2Integer)i->c.s.Hint[vr[j] - 1];          /* count, replacements */
    }
    return fmi2OK;
}

/* The FMU state is the State struct: a master can save, restore and serialize it. */
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *out)
{
    if (!c || !out) return fmi2Error;
    return (*out = cl_copy(&((Instance *)c)->c.s, *out)) ? fmi2OK : fail(c, "fmi2GetFMUstate", "out of memory");
}
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate st)
{
    if (!c || !st) return fmi2Error;
    cl_restore(&((Instance *)c)->c, st);
    return fmi2OK;
}
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *st)
{ if (!c || !st) return fmi2Error; free(*st); *st = NULL; return fmi2OK; }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate st, size_t *k)
{ (void)st; if (!c || !k) return fmi2Error; *k = sizeof(State); return fmi2OK; }
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate st, fmi2Byte b[], size_t k)
{
    if (!c || !st || k != sizeof(State)) return fail(c, "fmi2SerializeFMUstate", "wrong size");
    memcpy(b, st, sizeof(State));
    return fmi2OK;
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t k, fmi2FMUstate *st)
{
    if (!c || !st || k != sizeof(State)) return fail(c, "fmi2DeSerializeFMUstate", "wrong size");
    return (*st = cl_copy(b, *st)) ? fmi2OK : fail(c, "fmi2DeSerializeFMUstate", "out of memory");
}

/* Co-Simulation. */
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no)
{
    (void)no;
    Instance *i = (Instance *)c;
    if (!i) return fmi2Error;
    char buf[200];
    const char *why = cl_step(&i->c, t, h, buf, sizeof buf);
    return why ? fail(i, "fmi2DoStep", why) : fmi2OK;
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *v)
{
    if (!c || !v || k != fmi2LastSuccessfulTime) return fail(c, "fmi2GetRealStatus", "not supported");
    *v = cl_now(&((Instance *)c)->c);
    return fmi2OK;
}
