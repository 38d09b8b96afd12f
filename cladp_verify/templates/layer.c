/* cladp-verify: what the FMI 2.0 and FMI 3.0 layers of the exported FMUs share (fmi2.c,
 * fmi3.c, placed after this file): the instance and its mode, the list of the instances
 * alive, the value loops over the model's callbacks and the FMU state. Placed after the
 * FMU's model (controller.c or policy.c), which implements model.h. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* The states of the FMI state machines (both versions), one bit each, so that what a
 * function allows is a mask (the MASK_* of fmi2.c and fmi3.c). */
enum { MODE_INSTANTIATED = 1, MODE_INITIALIZATION = 2, MODE_EVENT = 4, MODE_CONTINUOUS = 8, MODE_STEP = 16,
       MODE_TERMINATED = 32, MODE_ERROR = 64 };
#define MODE_ANY 127
#define MODE_RUNNING (MODE_EVENT | MODE_CONTINUOUS | MODE_STEP)            /* initialized, not terminated */

typedef struct Layer {
    Model m;
    unsigned mode;
    int cs;                      /* instantiated for Co-Simulation (else Model Exchange) */
    struct Layer *next;          /* the next instance alive */
    char name[128];
    char why[256];               /* a message being formatted */
} Layer;

static const char *layer_mode_name(unsigned mode)
{
    static const char *names[] = { "instantiated", "initialization mode", "event mode", "continuous-time mode",
                                   "step mode", "terminated", "error" };
    for (int k = 0; k < 7; k++) if (mode == 1u << k) return names[k];
    return "unknown";
}

/* The instances alive, a list through Layer.next behind a spin lock (instances may be
 * created and freed on different threads): a call on an instance that is not in it (one
 * freed already, a second fmi2FreeInstance) is refused instead of touching freed memory. */
static Layer *layer_alive;
static volatile long layer_busy;
#if defined(_MSC_VER)
#include <intrin.h>
static void layer_lock(void) { while (_InterlockedExchange(&layer_busy, 1)) ; }
static void layer_unlock(void) { _InterlockedExchange(&layer_busy, 0); }
#else
static void layer_lock(void) { while (__atomic_exchange_n(&layer_busy, 1, __ATOMIC_ACQUIRE)) ; }
static void layer_unlock(void) { __atomic_store_n(&layer_busy, 0, __ATOMIC_RELEASE); }
#endif

static int layer_live(const void *c)
{
    int found = 0;
    layer_lock();
    for (const Layer *l = layer_alive; l && !found; l = l->next) found = (const void *)l == c;
    layer_unlock();
    return found;
}

/* A new instance of `size` bytes (the version's struct, a Layer first), its model at its
 * start values; NULL when out of memory. */
static void *layer_new(size_t size, const char *name, int cs)
{
    Layer *l = (Layer *)calloc(1, size);
    if (!l) return NULL;
    strncpy(l->name, name ? name : "instance", sizeof l->name - 1);
    l->cs = cs;
    l->mode = MODE_INSTANTIATED;
    model_reset(&l->m);
    layer_lock();
    l->next = layer_alive;
    layer_alive = l;
    layer_unlock();
    return l;
}

/* Free the instance `c` if it is alive; nothing if it is not (freed before, or NULL). */
static void layer_free(void *c)
{
    int found = 0;
    layer_lock();
    for (Layer **at = &layer_alive; *at; at = &(*at)->next)
        if ((void *)*at == c) { *at = (*at)->next; found = 1; break; }
    layer_unlock();
    if (found) free(c);
}

static const char *layer_refusal(Layer *l)
{
    snprintf(l->why, sizeof l->why, "not allowed in the current state (%s)", layer_mode_name(l->mode));
    return l->why;
}

static void layer_reset(Layer *l)
{
    model_reset(&l->m);
    l->mode = MODE_INSTANTIATED;
}

static const char *layer_initialize(Layer *l)
{
    const char *why = model_initialize(&l->m);
    if (!why) l->mode = l->cs ? MODE_STEP : MODE_EVENT;
    return why;
}

/* Model Exchange: the time the master integrates at (only an ME instance gets here). */
static void layer_set_time(Layer *l, double t)
{
#if MODEL_ME
    model_set_time(&l->m, t);
#else
    (void)l; (void)t;
#endif
}

/* ---- values ---- */

static const char *layer_get_floats(Layer *l, const unsigned vr[], size_t k, double v[])
{
    for (size_t j = 0; j < k; j++) {
        if (vr[j] >= N_FLOAT) return "unknown value reference";
        const char *why = model_get_float(&l->m, vr[j], &v[j]);
        if (why) return why;
    }
    return NULL;
}

static const char *layer_set_floats(Layer *l, const unsigned vr[], size_t k, const double v[])
{
    for (size_t j = 0; j < k; j++) {
        if (vr[j] >= N_FLOAT) return "unknown value reference";
        const char *why = model_set_float(&l->m, vr[j], v[j]);
        if (why) return why;
    }
    return NULL;
}

static const char *layer_get_ints(Layer *l, const unsigned vr[], size_t k, int v[])
{
    for (size_t j = 0; j < k; j++) {
        if (vr[j] < VR_INT0 || vr[j] >= VR_INT0 + N_INT) return "unknown value reference";
#if N_INT > 0
        const char *why = model_get_int(&l->m, vr[j] - VR_INT0, &v[j]);
        if (why) return why;
#else
        (void)l; (void)v;
#endif
    }
    return NULL;
}

/* ---- the FMU state: the layer's mode and the model's bytes ---- */
typedef struct {
    unsigned mode;
    unsigned char model[MODEL_STATE_SIZE];
} Saved;

/* Into *state (a new one when it is NULL). */
static const char *layer_save(Layer *l, void **state)
{
    Saved *s = *state ? (Saved *)*state : (Saved *)malloc(sizeof(Saved));
    if (!s) return "out of memory";
    s->mode = l->mode;
    model_save(&l->m, s->model);
    *state = s;
    return NULL;
}

static int layer_valid(unsigned mode) { return mode && (mode & MODE_ANY) == mode && !(mode & (mode - 1)); }   /* one mode */

static const char *layer_restore(Layer *l, const void *state)
{
    const Saved *s = (const Saved *)state;
    if (!s || !layer_valid(s->mode)) return "not an FMU state of this FMU";
    l->mode = s->mode;
    model_restore(&l->m, s->model);
    return NULL;
}

static const char *layer_free_state(void **state)
{
    if (!state) return "no FMU state given";
    free(*state);
    *state = NULL;
    return NULL;
}

static const char *layer_serialize(const void *state, unsigned char bytes[], size_t k)
{
    if (!state || k != sizeof(Saved)) return "wrong size";
    memcpy(bytes, state, sizeof(Saved));
    return NULL;
}

/* Into *state (a new one when it is NULL). */
static const char *layer_deserialize(const unsigned char bytes[], size_t k, void **state)
{
    unsigned mode;
    if (!state || k != sizeof(Saved)) return "wrong size";
    memcpy(&mode, bytes + offsetof(Saved, mode), sizeof mode);
    if (!layer_valid(mode)) return "not an FMU state of this FMU";
    if (!*state && !(*state = malloc(sizeof(Saved)))) return "out of memory";
    memcpy(*state, bytes, sizeof(Saved));
    return NULL;
}

/* The six FMU-state functions, which FMI 2.0 and 3.0 name and type differently but define
 * alike: written once here, named by fmi2.c and fmi3.c (whose BEGIN, done and INST they use). */
#define LAYER_FMU_STATE_FUNCTIONS(Status, Instance_, State, Byte, Get, Set, Free, Size, Serialize, Deserialize) \
    Status Get(Instance_ c, State *st) \
    { BEGIN(Get); return done(c, __func__, st ? layer_save(INST(c), st) : "no FMU state given"); } \
    Status Set(Instance_ c, State st) { BEGIN(Set); return done(c, __func__, layer_restore(INST(c), st)); } \
    Status Free(Instance_ c, State *st) { BEGIN(Free); return done(c, __func__, layer_free_state(st)); } \
    Status Size(Instance_ c, State st, size_t *k) \
    { (void)st; BEGIN(Size); *k = sizeof(Saved); return done(c, __func__, NULL); } \
    Status Serialize(Instance_ c, State st, Byte b[], size_t k) \
    { BEGIN(Serialize); return done(c, __func__, layer_serialize(st, (unsigned char *)b, k)); } \
    Status Deserialize(Instance_ c, const Byte b[], size_t k, State *st) \
    { BEGIN(Deserialize); return done(c, __func__, layer_deserialize((const unsigned char *)b, k, st)); }
