/* cladp-verify: the FMI 3.0 functions the exported FMUs do not offer, shared by
 * policy_fmi3.c and controller_fmi3.c and placed after them (it uses their fail()). A
 * layer that offers Int32 variables or the FMU state defines CV_HAS_INT32 or
 * CV_HAS_FMU_STATE. */

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String name, fmi3String token, fmi3String res, fmi3Boolean visible,
                                               fmi3Boolean logging, fmi3InstanceEnvironment env, fmi3LogMessageCallback log,
                                               fmi3ClockUpdateCallback clock, fmi3LockPreemptionCallback lock,
                                               fmi3UnlockPreemptionCallback unlock)
{
    (void)name; (void)token; (void)res; (void)visible; (void)logging; (void)clock; (void)lock; (void)unlock;
    if (log) log(env, fmi3Error, "logStatusError", "Scheduled Execution is not supported");
    return NULL;
}

#define NO_SUCH_VARIABLES(T, Name) \
    fmi3Status fmi3Get##Name(fmi3Instance c, const fmi3ValueReference vr[], size_t k, T values[], size_t nv) { \
        (void)vr; (void)values; (void)nv; return k ? fail(c, "fmi3Get" #Name, "the FMU has no such variables") : fmi3OK; } \
    fmi3Status fmi3Set##Name(fmi3Instance c, const fmi3ValueReference vr[], size_t k, const T values[], size_t nv) { \
        (void)vr; (void)values; (void)nv; return k ? fail(c, "fmi3Set" #Name, "the FMU has no such variables") : fmi3OK; }
NO_SUCH_VARIABLES(fmi3Float32, Float32)
NO_SUCH_VARIABLES(fmi3Int8, Int8)
NO_SUCH_VARIABLES(fmi3UInt8, UInt8)
NO_SUCH_VARIABLES(fmi3Int16, Int16)
NO_SUCH_VARIABLES(fmi3UInt16, UInt16)
#ifndef CV_HAS_INT32
NO_SUCH_VARIABLES(fmi3Int32, Int32)
#endif
NO_SUCH_VARIABLES(fmi3UInt32, UInt32)
NO_SUCH_VARIABLES(fmi3Int64, Int64)
NO_SUCH_VARIABLES(fmi3UInt64, UInt64)
NO_SUCH_VARIABLES(fmi3Boolean, Boolean)
NO_SUCH_VARIABLES(fmi3String, String)

#define UNSUPPORTED(decl, fn) decl { return fail(c, fn, "not supported by this FMU"); }
UNSUPPORTED(fmi3Status fmi3GetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t k, size_t sizes[], fmi3Binary v[], size_t nv), "fmi3GetBinary")
UNSUPPORTED(fmi3Status fmi3SetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t k, const size_t sizes[], const fmi3Binary v[], size_t nv), "fmi3SetBinary")
UNSUPPORTED(fmi3Status fmi3GetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t k, fmi3Clock v[]), "fmi3GetClock")
UNSUPPORTED(fmi3Status fmi3SetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t k, const fmi3Clock v[]), "fmi3SetClock")
UNSUPPORTED(fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance c, fmi3ValueReference vr, size_t *k), "fmi3GetNumberOfVariableDependencies")
UNSUPPORTED(fmi3Status fmi3GetVariableDependencies(fmi3Instance c, fmi3ValueReference d, size_t ed[], fmi3ValueReference i[], size_t ei[], fmi3DependencyKind kd[], size_t k), "fmi3GetVariableDependencies")
#ifndef CV_HAS_FMU_STATE
UNSUPPORTED(fmi3Status fmi3GetFMUState(fmi3Instance c, fmi3FMUState *s), "fmi3GetFMUState")
UNSUPPORTED(fmi3Status fmi3SetFMUState(fmi3Instance c, fmi3FMUState s), "fmi3SetFMUState")
UNSUPPORTED(fmi3Status fmi3FreeFMUState(fmi3Instance c, fmi3FMUState *s), "fmi3FreeFMUState")
UNSUPPORTED(fmi3Status fmi3SerializedFMUStateSize(fmi3Instance c, fmi3FMUState s, size_t *k), "fmi3SerializedFMUStateSize")
UNSUPPORTED(fmi3Status fmi3SerializeFMUState(fmi3Instance c, fmi3FMUState s, fmi3Byte b[], size_t k), "fmi3SerializeFMUState")
UNSUPPORTED(fmi3Status fmi3DeserializeFMUState(fmi3Instance c, const fmi3Byte b[], size_t k, fmi3FMUState *s), "fmi3DeserializeFMUState")
#endif
UNSUPPORTED(fmi3Status fmi3GetDirectionalDerivative(fmi3Instance c, const fmi3ValueReference u[], size_t nu, const fmi3ValueReference kk[], size_t nk,
            const fmi3Float64 seed[], size_t ns, fmi3Float64 sens[], size_t nsens), "fmi3GetDirectionalDerivative")
UNSUPPORTED(fmi3Status fmi3GetAdjointDerivative(fmi3Instance c, const fmi3ValueReference u[], size_t nu, const fmi3ValueReference kk[], size_t nk,
            const fmi3Float64 seed[], size_t ns, fmi3Float64 sens[], size_t nsens), "fmi3GetAdjointDerivative")
UNSUPPORTED(fmi3Status fmi3EnterConfigurationMode(fmi3Instance c), "fmi3EnterConfigurationMode")
UNSUPPORTED(fmi3Status fmi3ExitConfigurationMode(fmi3Instance c), "fmi3ExitConfigurationMode")
UNSUPPORTED(fmi3Status fmi3GetIntervalDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t k, fmi3Float64 i[], fmi3IntervalQualifier q[]), "fmi3GetIntervalDecimal")
UNSUPPORTED(fmi3Status fmi3GetIntervalFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t k, fmi3UInt64 a[], fmi3UInt64 r[], fmi3IntervalQualifier q[]), "fmi3GetIntervalFraction")
UNSUPPORTED(fmi3Status fmi3GetShiftDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t k, fmi3Float64 s[]), "fmi3GetShiftDecimal")
UNSUPPORTED(fmi3Status fmi3GetShiftFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t k, fmi3UInt64 a[], fmi3UInt64 r[]), "fmi3GetShiftFraction")
UNSUPPORTED(fmi3Status fmi3SetIntervalDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t k, const fmi3Float64 i[]), "fmi3SetIntervalDecimal")
UNSUPPORTED(fmi3Status fmi3SetIntervalFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t k, const fmi3UInt64 a[], const fmi3UInt64 r[]), "fmi3SetIntervalFraction")
UNSUPPORTED(fmi3Status fmi3SetShiftDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t k, const fmi3Float64 s[]), "fmi3SetShiftDecimal")
UNSUPPORTED(fmi3Status fmi3SetShiftFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t k, const fmi3UInt64 a[], const fmi3UInt64 r[]), "fmi3SetShiftFraction")
UNSUPPORTED(fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance c), "fmi3EvaluateDiscreteStates")
UNSUPPORTED(fmi3Status fmi3GetOutputDerivatives(fmi3Instance c, const fmi3ValueReference vr[], size_t k, const fmi3Int32 o[], fmi3Float64 v[], size_t nv), "fmi3GetOutputDerivatives")
UNSUPPORTED(fmi3Status fmi3ActivateModelPartition(fmi3Instance c, fmi3ValueReference clock, fmi3Float64 t), "fmi3ActivateModelPartition")

