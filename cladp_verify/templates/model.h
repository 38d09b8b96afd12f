/* cladp-verify: the one contract between the FMI layers of the exported FMUs (layer.c with
 * fmi2.c or fmi3.c, placed after the FMU) and the FMU they export: controller.c (the
 * learning controller) or policy.c (the frozen policy of eq:Vu). This file, the generated
 * value references and flags above it (cladp_verify.export.archive, from the same rows as
 * the model description) and one of those two files are all an FMU is made of; the layers
 * check the order of the calls, hold the instance and the FMU state, and log.
 *
 * Above this file the export writes: MODEL_ME (the FMU offers Model Exchange, with no
 * states and no event indicators), CV_GUID, and the value references: VR_<BLOCK> the first of each block of rows, N_FLOAT the Float
 * variables (value references 0 .. N_FLOAT - 1, 0 the time), N_INT the Integer (Int32)
 * ones, whose value references start at VR_INT0 (1 in FMI 2.0; N_FLOAT in FMI 3.0, where
 * value references are unique across types).
 *
 * The callbacks return NULL when they succeed, else why not (the layer logs it, with the
 * FMI function, and the instance goes to its error state). The layer calls them only in
 * the states where FMI allows the call, so a model never sees a step before it was
 * initialized, nor a call after it was freed. */
#include <stddef.h>

typedef struct Model Model;                /* the FMU's own state: controller.c, policy.c */

/* A new instance, and fmi2Reset/fmi3Reset: every variable at its start value, time 0. */
static void model_reset(Model *m);
/* The experiment's start time (fmi2SetupExperiment, fmi3EnterInitializationMode). */
static void model_start(Model *m, double t0);
/* Leaving initialization mode: the parameters are fixed from here on. */
static const char *model_initialize(Model *m);
/* The Float variable `vr` (0 .. N_FLOAT - 1) into *out, or set it (an input, or a
 * parameter before model_initialize). */
static const char *model_get_float(Model *m, unsigned vr, double *out);
static const char *model_set_float(Model *m, unsigned vr, double value);
#if N_INT > 0
/* The k-th Integer variable (0 .. N_INT - 1, an output) into *out. */
static const char *model_get_int(Model *m, unsigned k, int *out);
#endif
/* The time the model is at: the last communication point reached, or the time set. */
static double model_time(const Model *m);
/* Co-Simulation: the step from communication point t over h; `why` (of `size` chars) is
 * there for a message with numbers in it. */
static const char *model_step(Model *m, double t, double h, char *why, size_t size);
#if MODEL_ME
/* Model Exchange: the time the master integrates at (fmi2SetTime, fmi3SetTime). */
static void model_set_time(Model *m, double t);
#endif
/* The FMU state: MODEL_STATE_SIZE bytes (a #define of the model) that the model writes
 * (model_save) and takes back (model_restore); the layer allocates, frees and serializes
 * them, with its own state-machine state. */
static void model_save(const Model *m, void *state);
static void model_restore(Model *m, const void *state);
