/* The bounding-sphere prefilter of the clearance query (safebench/costs/collision.py, _sphere_query) in one call.
 *
 * The same values as the NumPy path: the moving obstacles' sphere centres copied from geom_xpos, the centre
 * gaps row - centre, their squares summed as einsum("ikj,ikj->ij") sums them ((x^2 + y^2) + z^2, no fused
 * multiply-add), and the pairs whose squared gap is below the cap's, in increasing flat index as
 * np.nonzero returns them; without a cap, every pair's bound. The NumPy path makes four or five calls for
 * this, each microseconds after the physics.
 */
#include <math.h>

/* Field for field the ctypes Structure Spheres in safebench/native/spheres.py. */
typedef struct {
  const double *geom_xpos;
  const long long *row_geoms;
  double *centres; /* (3, nsub), row-major */
  const long long *moving_sub, *moving_geoms;
  const double *cap2; /* (nrows * nsub): the squared reach below which a pair is a candidate */
  long long *found;   /* out: candidate flat indices (capacity nrows * nsub) */
  double *found_gap2; /* out: their squared centre gaps */
  const double *rsum; /* (nrows * nsub): the two radii's sum, -inf for a pair never examined */
  double *bound;      /* out of sphere_bounds: (nrows * nsub) lower bounds on the pairs' distances */
  long long nrows, nsub, nmoving;
} spheres_t;

static void move_centres(const spheres_t *s) {
  const long long nsub = s->nsub;
  for (long long m = 0; m < s->nmoving; m++) {
    const double *p = s->geom_xpos + 3 * s->moving_geoms[m];
    const long long j = s->moving_sub[m];
    s->centres[j] = p[0], s->centres[nsub + j] = p[1], s->centres[2 * nsub + j] = p[2];
  }
}

/* Without a cap: every pair's bound sqrt(gap^2) - rsum (np.sqrt then np.subtract: sqrt is correctly rounded). */
void sphere_bounds(const spheres_t *s) {
  const long long nsub = s->nsub;
  const double *cx = s->centres, *cy = s->centres + nsub, *cz = s->centres + 2 * nsub;
  move_centres(s);
  for (long long i = 0; i < s->nrows; i++) {
    const double *p = s->geom_xpos + 3 * s->row_geoms[i];
    for (long long j = 0; j < nsub; j++) {
      const double dx = p[0] - cx[j], dy = p[1] - cy[j], dz = p[2] - cz[j];
      s->bound[i * nsub + j] = sqrt((dx * dx + dy * dy) + dz * dz) - s->rsum[i * nsub + j];
    }
  }
}

long long sphere_candidates(const spheres_t *s) {
  const long long nsub = s->nsub;
  const double *cx = s->centres, *cy = s->centres + nsub, *cz = s->centres + 2 * nsub;
  move_centres(s);
  long long n = 0;
  for (long long i = 0; i < s->nrows; i++) {
    const double *p = s->geom_xpos + 3 * s->row_geoms[i];
    const double *cap2 = s->cap2 + i * nsub;
    for (long long j = 0; j < nsub; j++) {
      const double dx = p[0] - cx[j], dy = p[1] - cy[j], dz = p[2] - cz[j];
      const double g2 = (dx * dx + dy * dy) + dz * dz;
      if (g2 < cap2[j]) {
        s->found[n] = i * nsub + j;
        s->found_gap2[n] = g2;
        n++;
      }
    }
  }
  return n;
}

/* The squared centre gaps of rows (nrows, 3) against centres (3, nsub), as the query computes them: for the
 * check that this shape's einsum sums in the same order (spheres.py). */
void sphere_gap2(const double *rows, const double *centres, long long nrows, long long nsub, double *out) {
  for (long long i = 0; i < nrows; i++) {
    const double *p = rows + 3 * i;
    for (long long j = 0; j < nsub; j++) {
      const double dx = p[0] - centres[j], dy = p[1] - centres[nsub + j], dz = p[2] - centres[2 * nsub + j];
      out[i * nsub + j] = (dx * dx + dy * dy) + dz * dz;
    }
  }
}
