/* cladp-verify: one Co-Simulation master step in C, for the toolkit's kernel only (not the
 * exported FMUs): read the measured state, the controller's step (cv_step_cs), write the
 * input and the FMU's communication step, through the FMU's own FMI functions, which
 * fmu.plant.Exchange hands over in cv_plant (cladp_verify/layout.py). It is the step of
 * stepper.Stepper.cs_step (simulation._run_cs) with its four calls made here instead of
 * from Python; every FMI status is checked as Exchange checks it (above Warning fails).
 *
 * Returns cv_step_cs's status: CV_OK when the whole step is done, otherwise the step
 * stopped after the controller's part, for the master to finish in Python; or
 * CV_FMI_GET, CV_FMI_SET, CV_FMI_DO_STEP when that FMI call failed (its status in
 * P->status). With `last` only the state is read and the controller's part done.
 * cv_run_cs makes a block of such steps in one call: the master loop itself. */
#include <stdbool.h>

typedef int (*cv_fmi2_io)(void *, const unsigned *, size_t, double *);
typedef int (*cv_fmi3_io)(void *, const unsigned *, size_t, double *, size_t);
typedef int (*cv_fmi2_step)(void *, double, double, int);
typedef int (*cv_fmi3_step)(void *, double, double, bool, bool *, bool *, bool *, double *);

int cv_master_cs(cv_ctx *c, cv_plant *P, double t, double dt, const double *probe, double *z, double *zdot,
                 double *row, int64_t theta_at, int64_t last)
{
    int s = P->fmi3 ? ((cv_fmi3_io)P->get)(P->component, P->xvr, (size_t)P->nxvr, P->x, (size_t)P->nx)
                    : ((cv_fmi2_io)P->get)(P->component, P->xvr, (size_t)P->nxvr, P->x);
    if (s > 1) { P->status = s; return CV_FMI_GET; }
    int status = cv_step_cs(c, t, P->x, z, probe, zdot, P->u, row, dt, theta_at, last);
    if (status != CV_OK || last) return status;
    if (P->nuvr)
        s = P->fmi3 ? ((cv_fmi3_io)P->set)(P->component, P->uvr, (size_t)P->nuvr, P->u, (size_t)P->nu)
                    : ((cv_fmi2_io)P->set)(P->component, P->uvr, (size_t)P->nuvr, P->u);
    if (s > 1) { P->status = s; return CV_FMI_SET; }
    if (P->fmi3) {
        bool event = false, terminate = false, early = false;
        double reached = 0.0;
        s = ((cv_fmi3_step)P->do_step)(P->component, t, dt, true, &event, &terminate, &early, &reached);
    } else
        s = ((cv_fmi2_step)P->do_step)(P->component, t, dt, 1);
    if (s > 1) { P->status = s; return CV_FMI_DO_STEP; }
    return CV_OK;
}

/* The Co-Simulation master loop over the steps k0 .. k1 - 1 of a run of n_steps (step k at
 * t = k dt, the last one, k = n_steps, only read and recorded), each one cv_master_cs: the
 * loop of simulation._run_cs with the compiled kernel, made here so that a block of steps
 * costs one call from Python. Step k is recorded when k % every == 0 or it is the last:
 * its row is written at rows + (*recorded) width while *recorded < capacity (the recorder's
 * next free row, Recorder.address) and counted once the step is done (Recorder.commit).
 * probes, when not NULL, holds the probing signal of each step of the block (m values
 * from step k0 on). Returns CV_OK with *stopped = k1, or the first nonzero status of
 * cv_master_cs with *stopped the step that returned it (that step's row written, not
 * counted), for the master to finish that step in Python (stepper.KernelStepper). */
int cv_run_cs(cv_ctx *c, cv_plant *P, int64_t k0, int64_t k1, int64_t n_steps, double dt, int64_t every,
              const double *probes, double *rows, int64_t width, int64_t capacity, int64_t *recorded, double *z,
              double *zdot, int64_t theta_at, int64_t *stopped)
{
    for (int64_t k = k0; k < k1; k++) {
        const int64_t last = k == n_steps;
        double *row = (k % every == 0 || last) && *recorded < capacity ? rows + *recorded * width : NULL;
        int status = cv_master_cs(c, P, (double)k * dt, dt, probes ? probes + (k - k0) * m : NULL, z, zdot, row,
                                  theta_at, last);
        if (status != CV_OK) { *stopped = k; return status; }
        if (row) *recorded += 1;
    }
    *stopped = k1;
    return CV_OK;
}

/* Model Exchange: the FMU's state derivatives at each of the n_rows rows of X (every
 * continuous state, the FMU's order) with the input values of the same row of U, into the
 * rows of D: the verification's samples of the true plant, the loop of
 * fmu.plant.Exchange.derivatives_many made here. Per row: set the continuous states, set
 * the inputs (when there are any), get the derivatives, each status checked as Exchange
 * checks it. Returns 0, or the call that failed (1 set the states, 2 set the inputs, 3 get
 * the derivatives) with its status in *status and its row in *failed_row. */
typedef int (*cv_fmi_vector)(void *, double *, size_t);

int cv_rows_me(void *component, int64_t fmi3, void *set_states, void *set, void *get_ders, const unsigned *uvr,
               int64_t nuvr, int64_t nu, int64_t n_rows, int64_t nx, const double *X, const double *U, double *D,
               int64_t *status, int64_t *failed_row)
{
    for (int64_t i = 0; i < n_rows; i++) {
        int s = ((cv_fmi_vector)set_states)(component, (double *)(X + i * nx), (size_t)nx);
        if (s > 1) { *status = s; *failed_row = i; return 1; }
        if (nuvr) {
            double *u = (double *)(U + i * nu);
            s = fmi3 ? ((cv_fmi3_io)set)(component, uvr, (size_t)nuvr, u, (size_t)nu)
                     : ((cv_fmi2_io)set)(component, uvr, (size_t)nuvr, u);
            if (s > 1) { *status = s; *failed_row = i; return 2; }
        }
        s = ((cv_fmi_vector)get_ders)(component, D + i * nx, (size_t)nx);
        if (s > 1) { *status = s; *failed_row = i; return 3; }
    }
    return 0;
}
