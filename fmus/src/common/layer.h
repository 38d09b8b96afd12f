/* Version-independent part of the FMI layers: the instance, the mode machine
 * and the fixed-step integrator used for Co-Simulation. */
#ifndef CLADP_LAYER_H
#define CLADP_LAYER_H

#include <math.h>
#include <string.h>
#include "model.h"

typedef enum {
    MODE_INSTANTIATED = 1 << 0,
    MODE_INITIALIZATION = 1 << 1,
    MODE_EVENT = 1 << 2,
    MODE_CONTINUOUS = 1 << 3,
    MODE_STEP = 1 << 4,
    MODE_TERMINATED = 1 << 5,
    MODE_ERROR = 1 << 6
} Mode;

#define ANY_MODE 0x7F
#define BEFORE_INIT_DONE (MODE_INSTANTIATED | MODE_INITIALIZATION)

typedef struct {
    double time;
    double v[NV];
    Mode mode;
    int co_simulation;
    char message[256];
} Instance;

static void layer_reset(Instance *c) {
    memcpy(c->v, START_VALUES, sizeof(c->v));
    c->time = 0.0;
    c->mode = MODE_INSTANTIATED;
    c->message[0] = '\0';
}

/* Evaluate derivatives (and the state copy in the output array, if any) for
 * the current variables. Returns 0 when every derivative is finite. */
static int layer_update(Instance *c) {
    int i;
    if (model_derivatives(c->time, c->v + X_OFF, c->v + U_OFF, c->v + P_OFF, c->v + DX_OFF)) {
        strcpy(c->message, "model equations could not be evaluated");
        return 1;
    }
    for (i = 0; i < NX; i++) {
        if (!isfinite(c->v[DX_OFF + i])) {
            strcpy(c->message, "a derivative is not finite (NaN or Inf)");
            return 1;
        }
    }
#if Y_OFF >= 0
    memcpy(c->v + Y_OFF, c->v + X_OFF, NX * sizeof(double));
#endif
    return 0;
}

/* Advance by h with the inputs held, in n equal RK4 steps of at most
 * FIXED_STEP. Time is derived from the integer step count, never accumulated. */
static int layer_do_step(Instance *c, double t0, double h) {
    double x0[NX], k1[NX], k2[NX], k3[NX], k4[NX];
    double *x = c->v + X_OFF, *dx = c->v + DX_OFF;
    long n = (long)ceil(h / FIXED_STEP - 1e-9), k;
    double dt;
    int i;
    if (n < 1) n = 1;
    dt = h / n;
    for (k = 0; k < n; k++) {
        double t = t0 + k * dt;
        memcpy(x0, x, sizeof(x0));
        c->time = t;             if (layer_update(c)) return 1; memcpy(k1, dx, sizeof(k1));
        for (i = 0; i < NX; i++) x[i] = x0[i] + 0.5 * dt * k1[i];
        c->time = t + 0.5 * dt;  if (layer_update(c)) return 1; memcpy(k2, dx, sizeof(k2));
        for (i = 0; i < NX; i++) x[i] = x0[i] + 0.5 * dt * k2[i];
        if (layer_update(c)) return 1; memcpy(k3, dx, sizeof(k3));
        for (i = 0; i < NX; i++) x[i] = x0[i] + dt * k3[i];
        c->time = t + dt;        if (layer_update(c)) return 1; memcpy(k4, dx, sizeof(k4));
        for (i = 0; i < NX; i++) x[i] = x0[i] + dt / 6.0 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]);
    }
    c->time = t0 + n * dt;
    return layer_update(c);
}

/* States with initial = "calculated" start from their parameter. */
static void layer_initial_states(Instance *c) {
    int i;
    for (i = 0; i < NX; i++)
        if (X_START_OFF[i] >= 0) c->v[X_OFF + i] = c->v[X_START_OFF[i]];
}

/* Which value references may be set in which mode. */
static int layer_settable(const Instance *c, unsigned int vr) {
    size_t off = VR_OFFSET[vr];
    if (off >= U_OFF && off < U_OFF + NU) return 1;                 /* inputs: always */
    if (off >= P_OFF && off < P_OFF + NP) return (c->mode & BEFORE_INIT_DONE) != 0;
    if (off >= X_OFF && off < X_OFF + NX)
        return (c->mode & BEFORE_INIT_DONE) != 0 && X_START_OFF[off - X_OFF] < 0;
    return 0;
}

#endif
