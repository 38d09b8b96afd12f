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
 * P->status). With `last` only the state is read and the controller's part done. */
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
