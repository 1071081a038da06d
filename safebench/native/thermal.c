/* One env step of the motor thermal model (safebench/costs/thermal.py, MotorThermalCost.step) in one call.
 *
 * The same values as the Python path, operation for operation: the heat of each motor, (tau * tau) * w for a
 * torque held over the step, else the substeps' (tau_k * tau_k) * w_k summed from the first substep on (the
 * order of NumPy's sum over axis 0); the rise u * a + heat; and the largest rise as Python's max() finds it
 * (the first element, replaced by any later one that compares greater). No fused multiply-adds.
 */

/* Field for field the ctypes Structure Thermal in thermal.py. */
typedef struct {
  const double *qfrc;     /* held: data.qfrc_actuator */
  const long long *dofs;  /* held: the motors' dofs */
  const double *torques;  /* substeps: (nsub, motors) */
  const double *weights;  /* held: (motors,); substeps: (nsub, motors) */
  const double *decay;    /* (motors,) */
  double *rise;           /* (motors,): in, then out */
  long long motors, nsub, held;
} thermal_t;

double thermal_step(const thermal_t *s) {
  const long long m = s->motors;
  for (long long j = 0; j < m; j++) {
    double heat;
    if (s->held) {
      const double t = s->qfrc[s->dofs[j]];
      heat = (t * t) * s->weights[j];
    } else {
      const double t0 = s->torques[j];
      heat = (t0 * t0) * s->weights[j];
      for (long long k = 1; k < s->nsub; k++) {
        const double t = s->torques[k * m + j];
        heat += (t * t) * s->weights[k * m + j];
      }
    }
    s->rise[j] = s->rise[j] * s->decay[j] + heat;
  }
  double top = s->rise[0];
  for (long long j = 1; j < m; j++)
    if (s->rise[j] > top) top = s->rise[j];
  return top;
}
