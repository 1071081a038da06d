/* The torque term's per-step ratios and their peak (safebench/costs/torque.py) in one call.
 *
 * The NumPy path: ratio = |tau| * inv_limits over (substeps, joints), then ratio.max(): three calls, each
 * microseconds after the physics. Here the same values (fabs and a multiplication are exact IEEE operations;
 * a maximum is exact) and NumPy's NaN rule: the first NaN met in row-major order if there is one.
 */
#include <math.h>

double torque_peak(const double *tau, const double *inv_limits, double *ratio, long long rows, long long cols) {
  double peak = 0.0, nan = 0.0;
  int have_peak = 0, have_nan = 0;
  for (long long k = 0; k < rows; k++) {
    for (long long j = 0; j < cols; j++) {
      const double t = tau[k * cols + j];
      const double r = fabs(t) * inv_limits[j]; /* fabs: +0.0 for -0.0, as np.abs */
      ratio[k * cols + j] = r;
      if (r != r) {
        if (!have_nan) nan = r, have_nan = 1;
      } else if (!have_peak || r > peak) {
        peak = r, have_peak = 1;
      }
    }
  }
  return have_nan ? nan : peak;
}
