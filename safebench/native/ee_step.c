/* One control step of the end-effector controller (safebench/control/controllers.py), in one C call.
 *
 * The same computation as EndEffectorDeltaController._apply_numpy, operation for operation, on the same
 * buffers: the MuJoCo functions and the BLAS routines are the very ones the Python path calls (MuJoCo's,
 * through function pointers taken from the loaded libmujoco, and the OpenBLAS that NumPy's matmul calls,
 * with the arguments NumPy's matmul passes it), and the few elementwise operations are IEEE double
 * arithmetic compiled without contraction into fused multiply-adds (-ffp-contract=off), as NumPy and
 * Python compute them. So both paths give the same bits; safebench/control/compiled.py checks that they
 * do before it uses this one. A MuJoCo error returns 1 (guard.h). Why it exists: on a 7-DoF arm the Python path makes about twenty calls
 * into NumPy and MuJoCo per step, each of which costs a microsecond or more right after the physics has
 * run (its caches cold), while the arithmetic itself takes well under a microsecond.
 */

#include "guard.h"

typedef void (*jac_site_fn)(const void *m, const void *d, double *jacp, double *jacr, int site);
typedef void (*quat_fn)(double *res, const double *a);
typedef void (*quat_mul_fn)(double *res, const double *a, const double *b);
typedef void (*quat_vel_fn)(double *res, const double *quat, double dt);
typedef int (*chol_factor_fn)(double *mat, int n, double mindiag);
typedef void (*chol_solve_fn)(double *res, const double *mat, const double *vec, int n);
/* CBLAS: the integer arguments are passed as 64-bit values, which an LP64 library reads correctly too. */
typedef void (*syrk_fn)(int order, int uplo, int trans, long long n, long long k, double alpha, const double *a,
                        long long lda, double beta, double *c, long long ldc);
typedef void (*gemv_fn)(int order, int trans, long long m, long long n, double alpha, const double *a, long long lda,
                        const double *x, long long incx, double beta, double *y, long long incy);

enum { ROW_MAJOR = 101, NO_TRANS = 111, TRANS = 112, UPPER = 121 };

/* Field for field the ctypes Structure EeStep in compiled.py. */
typedef struct {
  jac_site_fn jac_site;
  quat_fn mat2quat, neg_quat;
  quat_mul_fn mul_quat;
  quat_vel_fn quat2vel;
  chol_factor_fn chol_factor;
  chol_solve_fn chol_solve;
  syrk_fn syrk;
  gemv_fn gemv;
  get_error_fn get_error;
  set_error_fn set_error;
  const void *model, *data;
  const double *site_xpos, *site_xmat, *qpos;
  double *ctrl;
  const long long *qpos_adr, *ctrl_adr;
  double *x_des;
  const double *low, *high;
  double *jac, *err;
  const double *q_des;
  double *q_cur, *q_inv, *q_err, *jjt;
  const double *damp;
  double *y, *dq;
  const double *qlow, *qhigh;
  double max_step, rotation_weight, dq_low, dq_high;
  long long site, nv, n, dof0;
} ee_step_t;

/* np.maximum then np.minimum, as the Python path writes it: the bound on a tie, NaN passes through. */
static double clip(double v, double lo, double hi) { return v <= lo ? lo : (v >= hi ? hi : v); }

static void run(ee_step_t *s, double a0, double a1, double a2) {
  const double a[3] = {a0, a1, a2};
  const long long nv = s->nv, n = s->n;
  for (int i = 0; i < 3; i++) s->x_des[i] = clip(s->x_des[i] + s->max_step * a[i], s->low[i], s->high[i]);
  s->jac_site(s->model, s->data, s->jac, s->jac + 3 * nv, (int)s->site);
  for (int i = 0; i < 3; i++) s->err[i] = s->x_des[i] - s->site_xpos[i];
  s->mat2quat(s->q_cur, s->site_xmat);
  s->neg_quat(s->q_inv, s->q_cur);
  s->mul_quat(s->q_err, s->q_des, s->q_inv);
  s->quat2vel(s->err + 3, s->q_err, 1.0);
  for (int i = 3; i < 6; i++) s->err[i] *= s->rotation_weight;
  /* J J^T: NumPy's matmul of a row-major matrix with its own transpose is this syrk, then the upper
   * triangle copied into the lower one. */
  const double *J = s->jac + s->dof0;
  s->syrk(ROW_MAJOR, UPPER, NO_TRANS, 6, n, 1.0, J, nv, 0.0, s->jjt, 6);
  for (int i = 0; i < 6; i++)
    for (int j = i + 1; j < 6; j++) s->jjt[j * 6 + i] = s->jjt[i * 6 + j];
  for (int k = 0; k < 36; k++) s->jjt[k] = s->jjt[k] + s->damp[k];
  s->chol_factor(s->jjt, 6, 0.0);
  s->chol_solve(s->y, s->jjt, s->err, 6);
  /* J^T y: NumPy's matmul of the transposed view with a vector is this gemv. */
  s->gemv(ROW_MAJOR, TRANS, 6, n, 1.0, J, nv, s->y, 1, 0.0, s->dq, 1);
  for (long long i = 0; i < n; i++) {
    const double t = s->qpos[s->qpos_adr[i]] + clip(s->dq[i], s->dq_low, s->dq_high);
    s->ctrl[s->ctrl_adr[i]] = clip(t, s->qlow[i], s->qhigh[i]);
  }
}

int ee_step(ee_step_t *s, double a0, double a1, double a2) {
  NATIVE_GUARDED(s->get_error, s->set_error, run(s, a0, a1, a2));
}
