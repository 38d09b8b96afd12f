/* cladp-verify: the FMI 2.0 functions the exported FMUs do not offer, shared by
 * policy_fmi2.c and controller_fmi2.c and placed after them (it uses their fail()). A
 * layer that offers Integer variables, the FMU state or fmi2GetRealStatus defines
 * CV_HAS_INTEGER, CV_HAS_FMU_STATE or CV_HAS_REAL_STATUS. */

#define NONE(fn, ...) fmi2Status fn(__VA_ARGS__)
static fmi2Status no_values(fmi2Component c, size_t k) { return (c && k == 0) ? fmi2OK : fmi2Error; }
#ifndef CV_HAS_INTEGER
NONE(fmi2GetInteger, fmi2Component c, const fmi2ValueReference vr[], size_t k, fmi2Integer v[]) { (void)vr; (void)v; return no_values(c, k); }
#endif
NONE(fmi2GetBoolean, fmi2Component c, const fmi2ValueReference vr[], size_t k, fmi2Boolean v[]) { (void)vr; (void)v; return no_values(c, k); }
NONE(fmi2GetString, fmi2Component c, const fmi2ValueReference vr[], size_t k, fmi2String v[]) { (void)vr; (void)v; return no_values(c, k); }
NONE(fmi2SetInteger, fmi2Component c, const fmi2ValueReference vr[], size_t k, const fmi2Integer v[]) { (void)vr; (void)v; return no_values(c, k); }
NONE(fmi2SetBoolean, fmi2Component c, const fmi2ValueReference vr[], size_t k, const fmi2Boolean v[]) { (void)vr; (void)v; return no_values(c, k); }
NONE(fmi2SetString, fmi2Component c, const fmi2ValueReference vr[], size_t k, const fmi2String v[]) { (void)vr; (void)v; return no_values(c, k); }
#ifndef CV_HAS_FMU_STATE
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) { (void)s; return fail(c, "fmi2GetFMUstate", "not supported"); }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { (void)s; return fail(c, "fmi2SetFMUstate", "not supported"); }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) { (void)s; return fail(c, "fmi2FreeFMUstate", "not supported"); }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *k) { (void)c; (void)s; (void)k; return fmi2Error; }
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t k) { (void)c; (void)s; (void)b; (void)k; return fmi2Error; }
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t k, fmi2FMUstate *s) { (void)c; (void)b; (void)k; (void)s; return fmi2Error; }
#endif
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference a[], size_t na, const fmi2ValueReference b[],
                                        size_t nb, const fmi2Real dv[], fmi2Real out[])
{ (void)a; (void)na; (void)b; (void)nb; (void)dv; (void)out; return fail(c, "fmi2GetDirectionalDerivative", "not supported"); }

/* Co-Simulation */
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t k, const fmi2Integer o[], const fmi2Real v[])
{ (void)vr; (void)k; (void)o; (void)v; return fail(c, "fmi2SetRealInputDerivatives", "not supported"); }
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t k, const fmi2Integer o[], fmi2Real v[])
{ (void)vr; (void)k; (void)o; (void)v; return fail(c, "fmi2GetRealOutputDerivatives", "not supported"); }
fmi2Status fmi2CancelStep(fmi2Component c) { return c ? fmi2OK : fmi2Error; }
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v) { (void)s; (void)v; return fail(c, "fmi2GetStatus", "not supported"); }
#ifndef CV_HAS_REAL_STATUS
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *v) { (void)s; (void)v; return fail(c, "fmi2GetRealStatus", "not supported"); }
#endif
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *v) { (void)s; (void)v; return fail(c, "fmi2GetIntegerStatus", "not supported"); }
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v) { (void)s; (void)v; return fail(c, "fmi2GetBooleanStatus", "not supported"); }
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v) { (void)s; (void)v; return fail(c, "fmi2GetStringStatus", "not supported"); }
