/* StateSpace3: x' = A x + B u, y = x, FMI 3.0 Model Exchange and Co-Simulation, with the
 * dimensions n and m as structural parameters (set in Configuration Mode) and the state an
 * array whose start is calculated from the parameter x0. A test FMU of cladp-verify,
 * written against the FMI 3.0 headers only; the functions fmpy and cladp-verify call are
 * implemented, each checks the instance's state. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "fmi3Functions.h"

#define NMAX 8
#define TOKEN "{3b1e6a52-7c0e-4d3a-9a53-cladp0000003}"

typedef enum { INSTANTIATED, CONFIGURATION, INITIALIZATION, EVENT, CONTINUOUS, STEP, TERMINATED } Mode;

typedef struct {
    Mode mode;
    int cs;
    size_t n, m;
    double time, A[NMAX * NMAX], B[NMAX * NMAX], x0[NMAX], u[NMAX], x[NMAX];
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log;
} Inst;

static const double A3[9] = {0, 1, 0, 0, 0, 1, -1, -3, -3}, B3[3] = {0, 0, 1}, X03[3] = {1, 0, 0};

static fmi3Status fail(Inst *c, const char *msg) {
    if (c && c->log) c->log(c->env, fmi3Error, "logStatusError", msg);
    return fmi3Error;
}

static void defaults(Inst *c) {
    memset(c->A, 0, sizeof c->A); memset(c->B, 0, sizeof c->B);
    memset(c->x0, 0, sizeof c->x0); memset(c->u, 0, sizeof c->u); memset(c->x, 0, sizeof c->x);
    c->n = 3; c->m = 1; c->time = 0;
    memcpy(c->A, A3, sizeof A3); memcpy(c->B, B3, sizeof B3); memcpy(c->x0, X03, sizeof X03);
    c->mode = INSTANTIATED;
}

static void derivatives(const Inst *c, const double *x, double *dx) {
    for (size_t i = 0; i < c->n; i++) {
        double s = 0;
        for (size_t j = 0; j < c->n; j++) s += c->A[i * c->n + j] * x[j];
        for (size_t k = 0; k < c->m; k++) s += c->B[i * c->m + k] * c->u[k];
        dx[i] = s;
    }
}

static void *instantiate(fmi3String token, fmi3InstanceEnvironment env, fmi3LogMessageCallback log, int cs) {
    Inst *c;
    if (!token || strcmp(token, TOKEN) != 0) return NULL;
    c = calloc(1, sizeof(Inst));
    if (!c) return NULL;
    c->env = env; c->log = log; c->cs = cs;
    defaults(c);
    return c;
}

const char *fmi3GetVersion(void) { return fmi3Version; }
fmi3Status fmi3SetDebugLogging(fmi3Instance i, fmi3Boolean on, size_t n, const fmi3String cat[]) {
    (void)i; (void)on; (void)n; (void)cat; return fmi3OK;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String name, fmi3String token, fmi3String res, fmi3Boolean vis,
                                          fmi3Boolean logOn, fmi3InstanceEnvironment env, fmi3LogMessageCallback log) {
    (void)name; (void)res; (void)vis; (void)logOn;
    return instantiate(token, env, log, 0);
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String res, fmi3Boolean vis,
                                         fmi3Boolean logOn, fmi3Boolean eventMode, fmi3Boolean early,
                                         const fmi3ValueReference req[], size_t nReq, fmi3InstanceEnvironment env,
                                         fmi3LogMessageCallback log, fmi3IntermediateUpdateCallback upd) {
    (void)name; (void)res; (void)vis; (void)logOn; (void)eventMode; (void)early; (void)req; (void)nReq; (void)upd;
    return instantiate(token, env, log, 1);
}

void fmi3FreeInstance(fmi3Instance i) { free(i); }

#define C ((Inst *)i)

fmi3Status fmi3EnterConfigurationMode(fmi3Instance i) {
    if (C->mode != INSTANTIATED) return fail(C, "fmi3EnterConfigurationMode: only in Instantiated");
    C->mode = CONFIGURATION; return fmi3OK;
}
fmi3Status fmi3ExitConfigurationMode(fmi3Instance i) {
    if (C->mode != CONFIGURATION) return fail(C, "fmi3ExitConfigurationMode: not in Configuration Mode");
    C->mode = INSTANTIATED; return fmi3OK;
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance i, fmi3Boolean tolDef, fmi3Float64 tol, fmi3Float64 start,
                                       fmi3Boolean stopDef, fmi3Float64 stop) {
    (void)tolDef; (void)tol; (void)stopDef; (void)stop;
    if (C->mode != INSTANTIATED) return fail(C, "fmi3EnterInitializationMode: wrong state");
    C->time = start; C->mode = INITIALIZATION; return fmi3OK;
}
fmi3Status fmi3ExitInitializationMode(fmi3Instance i) {
    if (C->mode != INITIALIZATION) return fail(C, "fmi3ExitInitializationMode: wrong state");
    memcpy(C->x, C->x0, sizeof C->x);            /* the calculated start: x(0) = x0 */
    C->mode = C->cs ? STEP : EVENT; return fmi3OK;
}
fmi3Status fmi3EnterEventMode(fmi3Instance i) { C->mode = EVENT; return fmi3OK; }
fmi3Status fmi3Terminate(fmi3Instance i) { C->mode = TERMINATED; return fmi3OK; }
fmi3Status fmi3Reset(fmi3Instance i) { defaults(C); return fmi3OK; }

static size_t size_of(const Inst *c, fmi3ValueReference vr) {
    switch (vr) {
        case 0: return 1;
        case 3: return c->n * c->n;
        case 4: return c->n * c->m;
        case 5: case 7: case 8: case 9: return c->n;
        case 6: return c->m;
        default: return 0;
    }
}

fmi3Status fmi3GetFloat64(fmi3Instance i, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 v[], size_t nv) {
    size_t k, j, at = 0;
    double dx[NMAX];
    derivatives(C, C->x, dx);
    for (k = 0; k < nvr; k++) {
        size_t s = size_of(C, vr[k]);
        if (s == 0 || at + s > nv) return fail(C, "fmi3GetFloat64: unknown value reference or too few values");
        for (j = 0; j < s; j++) {
            double *src = vr[k] == 0 ? &C->time : vr[k] == 3 ? C->A : vr[k] == 4 ? C->B : vr[k] == 5 ? C->x0
                        : vr[k] == 6 ? C->u : vr[k] == 8 ? dx : C->x;
            v[at++] = src[vr[k] == 0 ? 0 : j];
        }
    }
    return at == nv ? fmi3OK : fail(C, "fmi3GetFloat64: nValues does not match");
}

fmi3Status fmi3SetFloat64(fmi3Instance i, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 v[], size_t nv) {
    size_t k, j, at = 0;
    for (k = 0; k < nvr; k++) {
        size_t s = size_of(C, vr[k]);
        double *dst;
        if (vr[k] == 6) dst = C->u;
        else if (vr[k] >= 3 && vr[k] <= 5 && (C->mode == INSTANTIATED || C->mode == INITIALIZATION))
            dst = vr[k] == 3 ? C->A : vr[k] == 4 ? C->B : C->x0;
        else return fail(C, "fmi3SetFloat64: variable cannot be set in this state");
        if (at + s > nv) return fail(C, "fmi3SetFloat64: too few values");
        for (j = 0; j < s; j++) dst[j] = v[at++];
    }
    return at == nv ? fmi3OK : fail(C, "fmi3SetFloat64: nValues does not match");
}

fmi3Status fmi3GetUInt64(fmi3Instance i, const fmi3ValueReference vr[], size_t nvr, fmi3UInt64 v[], size_t nv) {
    size_t k;
    if (nv != nvr) return fail(C, "fmi3GetUInt64: nValues does not match");
    for (k = 0; k < nvr; k++) {
        if (vr[k] == 1) v[k] = C->n; else if (vr[k] == 2) v[k] = C->m;
        else return fail(C, "fmi3GetUInt64: unknown value reference");
    }
    return fmi3OK;
}

fmi3Status fmi3SetUInt64(fmi3Instance i, const fmi3ValueReference vr[], size_t nvr, const fmi3UInt64 v[], size_t nv) {
    size_t k;
    if (C->mode != CONFIGURATION) return fail(C, "fmi3SetUInt64: structural parameters are set in Configuration Mode");
    if (nv != nvr) return fail(C, "fmi3SetUInt64: nValues does not match");
    for (k = 0; k < nvr; k++) {
        if ((vr[k] != 1 && vr[k] != 2) || v[k] < 1 || v[k] > NMAX) return fail(C, "fmi3SetUInt64: bad value");
        if (vr[k] == 1) C->n = (size_t)v[k]; else C->m = (size_t)v[k];
    }
    memset(C->A, 0, sizeof C->A); memset(C->B, 0, sizeof C->B); memset(C->x0, 0, sizeof C->x0);
    return fmi3OK;
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance i, fmi3Boolean *update, fmi3Boolean *term, fmi3Boolean *nom,
                                    fmi3Boolean *values, fmi3Boolean *nextDef, fmi3Float64 *next) {
    (void)i;
    *update = fmi3False; *term = fmi3False; *nom = fmi3False; *values = fmi3False; *nextDef = fmi3False; *next = 0;
    return fmi3OK;
}
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance i) {
    if (C->mode != EVENT) return fail(C, "fmi3EnterContinuousTimeMode: not in Event Mode");
    C->mode = CONTINUOUS; return fmi3OK;
}
fmi3Status fmi3CompletedIntegratorStep(fmi3Instance i, fmi3Boolean noSet, fmi3Boolean *event, fmi3Boolean *term) {
    (void)i; (void)noSet; *event = fmi3False; *term = fmi3False; return fmi3OK;
}
fmi3Status fmi3SetTime(fmi3Instance i, fmi3Float64 t) { C->time = t; return fmi3OK; }
fmi3Status fmi3SetContinuousStates(fmi3Instance i, const fmi3Float64 x[], size_t nx) {
    if (nx != C->n) return fail(C, "fmi3SetContinuousStates: wrong number of states");
    memcpy(C->x, x, nx * sizeof(double)); return fmi3OK;
}
fmi3Status fmi3GetContinuousStates(fmi3Instance i, fmi3Float64 x[], size_t nx) {
    if (nx != C->n) return fail(C, "fmi3GetContinuousStates: wrong number of states");
    memcpy(x, C->x, nx * sizeof(double)); return fmi3OK;
}
fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance i, fmi3Float64 dx[], size_t nx) {
    if (nx != C->n) return fail(C, "fmi3GetContinuousStateDerivatives: wrong number of states");
    derivatives(C, C->x, dx); return fmi3OK;
}
fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance i, fmi3Float64 nom[], size_t nx) {
    for (size_t k = 0; k < nx; k++) nom[k] = 1.0;
    (void)i; return fmi3OK;
}
fmi3Status fmi3GetEventIndicators(fmi3Instance i, fmi3Float64 z[], size_t nz) {
    (void)z; return nz == 0 ? fmi3OK : fail(C, "fmi3GetEventIndicators: the model has none");
}
fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance i, size_t *nz) { (void)i; *nz = 0; return fmi3OK; }
fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance i, size_t *nx) { *nx = C->n; return fmi3OK; }

fmi3Status fmi3DoStep(fmi3Instance i, fmi3Float64 t, fmi3Float64 h, fmi3Boolean noSet, fmi3Boolean *event,
                      fmi3Boolean *term, fmi3Boolean *early, fmi3Float64 *last) {
    /* RK4 with internal steps of at most 1e-3 s */
    long steps = (long)ceil(h / 1e-3 - 1e-9), s;
    double dt, k1[NMAX], k2[NMAX], k3[NMAX], k4[NMAX], xt[NMAX];
    size_t j, n = C->n;
    (void)noSet;
    if (C->mode != STEP) return fail(C, "fmi3DoStep: not in Step Mode");
    if (steps < 1) steps = 1;
    dt = h / steps;
    for (s = 0; s < steps; s++) {
        derivatives(C, C->x, k1);
        for (j = 0; j < n; j++) xt[j] = C->x[j] + dt / 2 * k1[j];
        derivatives(C, xt, k2);
        for (j = 0; j < n; j++) xt[j] = C->x[j] + dt / 2 * k2[j];
        derivatives(C, xt, k3);
        for (j = 0; j < n; j++) xt[j] = C->x[j] + dt * k3[j];
        derivatives(C, xt, k4);
        for (j = 0; j < n; j++) C->x[j] += dt / 6 * (k1[j] + 2 * k2[j] + 2 * k3[j] + k4[j]);
    }
    C->time = t + h;
    *event = fmi3False; *term = fmi3False; *early = fmi3False; *last = C->time;
    return fmi3OK;
}
fmi3Status fmi3EnterStepMode(fmi3Instance i) { C->mode = STEP; return fmi3OK; }

/* ---- the rest of the FMI 3.0 API: not supported by this FMU ---- */
#undef C
#define NO_SUCH_VARIABLES(T, Name) \
    fmi3Status fmi3Get##Name(fmi3Instance c, const fmi3ValueReference vr[], size_t n, T values[], size_t nv) { \
        (void)vr; (void)values; (void)nv; return n ? fail((Inst *)c, "fmi3Get" #Name ": the model has no such variables") : fmi3OK; } \
    fmi3Status fmi3Set##Name(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const T values[], size_t nv) { \
        (void)vr; (void)values; (void)nv; return n ? fail((Inst *)c, "fmi3Set" #Name ": the model has no such variables") : fmi3OK; }
NO_SUCH_VARIABLES(fmi3Float32, Float32)
NO_SUCH_VARIABLES(fmi3Int8, Int8)
NO_SUCH_VARIABLES(fmi3UInt8, UInt8)
NO_SUCH_VARIABLES(fmi3Int16, Int16)
NO_SUCH_VARIABLES(fmi3UInt16, UInt16)
NO_SUCH_VARIABLES(fmi3Int32, Int32)
NO_SUCH_VARIABLES(fmi3UInt32, UInt32)
NO_SUCH_VARIABLES(fmi3Int64, Int64)
NO_SUCH_VARIABLES(fmi3Boolean, Boolean)
NO_SUCH_VARIABLES(fmi3String, String)

#define UNSUPPORTED(decl, fn) decl { return fail((Inst *)c, fn ": not supported by this FMU"); }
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

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String name, fmi3String token, fmi3String resources,
                                               fmi3Boolean visible, fmi3Boolean logging,
                                               fmi3InstanceEnvironment env, fmi3LogMessageCallback log,
                                               fmi3ClockUpdateCallback clock, fmi3LockPreemptionCallback lock,
                                               fmi3UnlockPreemptionCallback unlock) {
    (void)name; (void)token; (void)resources; (void)visible; (void)logging; (void)clock; (void)lock; (void)unlock;
    if (log) log(env, fmi3Error, "logStatusError", "Scheduled Execution is not supported");
    return NULL;
}
