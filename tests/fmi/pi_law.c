/* A position PI law with speed feed-forward as an FMI 2.0 co-simulation FMU, written against the
 * standard headers in include/ (tests/fmi/c_fmu.py compiles it and zips the FMU).
 *
 *   thrust_N = kp e + ki * integral(e dt) + kff v_d,   e = x_d - x   (SI)
 *
 * The integral advances by period_s, the law's time since the previous step (0 at a run's first),
 * at each fmi2DoStep. The parameter `fault` makes the FMU misbehave after `fault_after_steps`
 * good steps, as a native controller can: 1 a NaN thrust, 2 fmi2DoStep returns fmi2Error,
 * 3 a segmentation fault, 4 fmi2DoStep never returns, 5 fmi2DoStep returns fmi2Discard.
 * Value references: Real 0..5 inputs, 6 thrust_N, 7 load_estimate_N (the integral term),
 * 8 kp_N_per_m, 9 ki_N_per_m_s, 10 kff_N_s_per_m; Integer 0 fault, 1 fault_after_steps.
 */
#include <math.h>
#include <signal.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#define N_REALS 11
#define N_INTEGERS 2

typedef struct {
    fmi2Real r[N_REALS];
    fmi2Integer i[N_INTEGERS];
    fmi2Real integral;
    long steps;
    const fmi2CallbackFunctions *cb;
    fmi2String name;
} Law;

static void defaults(Law *law) {
    memset(law->r, 0, sizeof law->r);
    law->r[8] = 1.0e8;  /* kp_N_per_m */
    law->r[9] = 5.0e7;  /* ki_N_per_m_s */
    law->r[10] = 5.0e7; /* kff_N_s_per_m */
    law->i[0] = 0;
    law->i[1] = 3;
    law->integral = 0.0;
    law->steps = 0;
}

static void say(Law *law, fmi2Status status, const char *message) {
    if (law->cb && law->cb->logger)
        law->cb->logger(law->cb->componentEnvironment, law->name, status, "logStatusError", "%s",
                        message);
}

static void output(Law *law) {
    law->r[7] = law->r[9] * law->integral;
    law->r[6] = law->r[8] * (law->r[2] - law->r[0]) + law->r[7] + law->r[10] * law->r[3];
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) {
    (void)c; (void)on; (void)n; (void)cat;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                              fmi2String resources, const fmi2CallbackFunctions *cb,
                              fmi2Boolean visible, fmi2Boolean logging) {
    (void)resources; (void)visible; (void)logging;
    if (type != fmi2CoSimulation || strcmp(guid, "{8c4e810f-3df3-4a00-8276-176fa3c9f000}") != 0)
        return NULL;
    Law *law = calloc(1, sizeof(Law));
    if (!law) return NULL;
    law->cb = cb;
    law->name = name;
    defaults(law);
    return law;
}

void fmi2FreeInstance(fmi2Component c) { free(c); }

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real t0,
                               fmi2Boolean stopDef, fmi2Real stop) {
    (void)c; (void)tolDef; (void)tol; (void)t0; (void)stopDef; (void)stop;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    output((Law *)c);
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) { (void)c; return fmi2OK; }

fmi2Status fmi2Reset(fmi2Component c) {
    defaults((Law *)c);
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    Law *law = c;
    for (size_t k = 0; k < n; k++) {
        if (vr[k] >= N_REALS) return fmi2Error;
        v[k] = law->r[vr[k]];
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          fmi2Integer v[]) {
    Law *law = c;
    for (size_t k = 0; k < n; k++) {
        if (vr[k] >= N_INTEGERS) return fmi2Error;
        v[k] = law->i[vr[k]];
    }
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          fmi2Boolean v[]) {
    (void)c; (void)vr; (void)v;
    return n ? fmi2Error : fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                         fmi2String v[]) {
    (void)c; (void)vr; (void)v;
    return n ? fmi2Error : fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                       const fmi2Real v[]) {
    Law *law = c;
    for (size_t k = 0; k < n; k++) {
        if (vr[k] >= N_REALS || vr[k] == 6 || vr[k] == 7) return fmi2Error;
        law->r[vr[k]] = v[k];
    }
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          const fmi2Integer v[]) {
    Law *law = c;
    for (size_t k = 0; k < n; k++) {
        if (vr[k] >= N_INTEGERS) return fmi2Error;
        law->i[vr[k]] = v[k];
    }
    return fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          const fmi2Boolean v[]) {
    (void)c; (void)vr; (void)v;
    return n ? fmi2Error : fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                         const fmi2String v[]) {
    (void)c; (void)vr; (void)v;
    return n ? fmi2Error : fmi2OK;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) { (void)c; (void)s; return fmi2Error; }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { (void)c; (void)s; return fmi2Error; }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) { (void)c; (void)s; return fmi2Error; }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) {
    (void)c; (void)s; (void)n;
    return fmi2Error;
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) {
    (void)c; (void)s; (void)b; (void)n;
    return fmi2Error;
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n,
                                   fmi2FMUstate *s) {
    (void)c; (void)b; (void)n; (void)s;
    return fmi2Error;
}
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference z[], size_t nz,
                                        const fmi2Real dv[], fmi2Real dz[]) {
    (void)c; (void)u; (void)nu; (void)z; (void)nz; (void)dv; (void)dz;
    return fmi2Error;
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer order[], const fmi2Real v[]) {
    (void)c; (void)vr; (void)n; (void)order; (void)v;
    return fmi2Error;
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                        const fmi2Integer order[], fmi2Real v[]) {
    (void)c; (void)vr; (void)n; (void)order; (void)v;
    return fmi2Error;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior) {
    (void)t; (void)h; (void)noSetPrior;
    Law *law = c;
    int fault = law->i[0];
    if (fault && law->steps >= law->i[1]) {
        switch (fault) {
        case 1:
            law->r[6] = NAN;
            law->steps++;
            return fmi2OK;
        case 2:
            say(law, fmi2Error, "the PI law's integrator overflowed");
            return fmi2Error;
        case 3:
            raise(SIGSEGV);
            break;
        case 4:
            for (volatile long spin = 0;; spin++) {
            }
        case 5:
            return fmi2Discard;
        default:
            break;
        }
    }
    law->integral += (law->r[2] - law->r[0]) * law->r[5];
    output(law);
    law->steps++;
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) { (void)c; return fmi2Error; }
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v) {
    (void)c; (void)s; (void)v;
    return fmi2Discard;
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *v) {
    (void)c; (void)s; (void)v;
    return fmi2Discard;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *v) {
    (void)c; (void)s; (void)v;
    return fmi2Discard;
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v) {
    (void)c; (void)s; (void)v;
    return fmi2Discard;
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v) {
    (void)c; (void)s; (void)v;
    return fmi2Discard;
}
