/* An env step's physics substeps in one call, recording MuJoCo fields after each (safebench/native/substeps.py).
 *
 * The same computation as MujocoSafeEnv's Python loop: mj_step, then a copy of each recorded span of an
 * MjData array into its row for the substep, n times. The loop in Python costs a few microseconds per
 * substep in calls; mujoco.rollout does it in C but needs the state read out and written back, its warning
 * counters restored and a Python replay of a step that warned, about 15 microseconds per env step more.
 */
#include <string.h>

#include "guard.h"

#define SUBSTEPS_MAX_RECORDS 4

typedef void (*mj_step_fn)(const void *m, void *d);

/* Field for field the ctypes Structure Substeps in substeps.py. */
typedef struct {
  mj_step_fn step;
  get_error_fn get_error;
  set_error_fn set_error;
  const void *model;
  void *data;
  long long n, nrecords;
  const double *source[SUBSTEPS_MAX_RECORDS];
  double *rows[SUBSTEPS_MAX_RECORDS];
  long long length[SUBSTEPS_MAX_RECORDS];
} substeps_t;

static void run(const substeps_t *s) {
  for (long long k = 0; k < s->n; k++) {
    /* Again before every substep: a Python callback of this step (mjcb_control, ...) that calls into the
     * bindings leaves the thread's handler cleared when it returns. */
    s->set_error(native_on_error);
    s->step(s->model, s->data);
    for (long long r = 0; r < s->nrecords; r++)
      memcpy(s->rows[r] + k * s->length[r], s->source[r], (size_t)s->length[r] * sizeof(double));
  }
}

int substeps(const substeps_t *s) { NATIVE_GUARDED(s->get_error, s->set_error, run(s)); }
