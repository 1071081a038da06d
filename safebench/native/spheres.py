"""The clearance query's bounding-sphere prefilter as one native call (``spheres.c``).

:class:`SpherePrefilter` holds a :class:`Spheres` struct that points into the
collision term's sphere tables and ``data.geom_xpos``; :meth:`SpherePrefilter.candidates`
returns the candidate pairs and their squared centre gaps, as lists, with the
values of the NumPy path (``FclClearanceCost._sphere_query``'s capped branch);
:meth:`SpherePrefilter.bounds` writes every pair's bound (its uncapped branch).
"""

from __future__ import annotations

import ctypes

import mujoco
import numpy as np

from safebench import native

_P, _L = ctypes.c_void_p, ctypes.c_longlong


class Spheres(ctypes.Structure):
    """``spheres_t`` of ``spheres.c``, field for field."""

    _fields_ = [
        (name, _P)
        for name in (
            "geom_xpos",
            "row_geoms",
            "centres",
            "moving_sub",
            "moving_geoms",
            "cap2",
            "found",
            "found_gap2",
            "rsum",
            "bound",
        )
    ]
    _fields_ += [(name, _L) for name in ("nrows", "nsub", "nmoving")]


def einsum_agrees(library: native.Library, nrows: int, nsub: int, trials: int = 32) -> bool:
    """Whether ``einsum("ikj,ikj->ij")`` sums this shape's squared gaps as the C code does, on random gaps:
    its order depends on the shape (a single sphere is summed (x^2 + z^2) + y^2, for one) and on the SIMD
    width, so each shape is checked once before the native prefilter is used for it."""
    fn = library.bind("sphere_gap2", [_P, _P, _L, _L, _P], None)
    rng = np.random.default_rng(0)
    gap, numpy_out, native_out = np.zeros((nrows, 3, nsub)), np.zeros((nrows, nsub)), np.zeros((nrows, nsub))
    for _ in range(trials):
        rows = rng.normal(size=(nrows, 3)) * rng.uniform(0.01, 3.0)
        centres = rng.normal(size=(1, 3, nsub)) * rng.uniform(0.01, 3.0)
        np.subtract(rows[:, :, None], centres, out=gap)
        np.einsum("ikj,ikj->ij", gap, gap, out=numpy_out)
        fn(rows.ctypes.data, centres.ctypes.data, nrows, nsub, native_out.ctypes.data)
        if numpy_out.tobytes() != native_out.tobytes():
            return False
    return True


class SpherePrefilter:
    """The prefilter of one collision term on one ``MjData``; ``centres`` is the term's ``(1, 3, nsub)`` table."""

    def __init__(
        self, library: native.Library, data: mujoco.MjData, rows, centres, moving_sub, moving_ids, rsum, bound
    ):
        self._rows = np.asarray(rows, dtype=np.int64)
        self._moving_sub = np.asarray(moving_sub, dtype=np.int64)
        self._moving_ids = np.asarray(moving_ids, dtype=np.int64)
        nsub = centres.shape[-1]
        if not native.c_buffers(centres) or centres.shape != (1, 3, nsub):
            raise ValueError("sphere prefilter: the centre table must be a C-contiguous (1, 3, nsub) float64 array")
        self._centres = centres
        for name, array in (("rsum", rsum), ("bound", bound)):
            if not native.c_buffers(array) or array.size != len(self._rows) * nsub:
                raise ValueError(f"sphere prefilter: {name} must be a C-contiguous float64 array, one per pair")
        self._rsum, self._bound = rsum, bound
        self._found = np.zeros(len(self._rows) * nsub, dtype=np.int64)
        self._found_gap2 = np.zeros(len(self._rows) * nsub)
        self._cap2: np.ndarray | None = None
        s = self._struct = Spheres()
        s.geom_xpos = data.geom_xpos.ctypes.data
        s.row_geoms, s.centres = self._rows.ctypes.data, centres.ctypes.data
        s.moving_sub, s.moving_geoms = self._moving_sub.ctypes.data, self._moving_ids.ctypes.data
        s.found, s.found_gap2 = self._found.ctypes.data, self._found_gap2.ctypes.data
        s.rsum, s.bound = rsum.ctypes.data, bound.ctypes.data
        s.nrows, s.nsub, s.nmoving = len(self._rows), nsub, len(self._moving_ids)
        self._call = library.bind("sphere_candidates", [_P], ctypes.c_longlong, ctypes.addressof(s))
        #: Every pair's lower bound ``sqrt(gap^2) - rsum`` into the ``bound`` array (the uncapped branch).
        self.bounds = library.bind("sphere_bounds", [_P], None, ctypes.addressof(s))

    def set_cap(self, cap2: np.ndarray) -> None:
        """The squared reaches, one per (row, sphere) pair, flat (kept alive here: the struct points into it)."""
        if not native.c_buffers(cap2) or len(cap2) != len(self._found):
            raise ValueError("sphere prefilter: the cap table must be a C-contiguous float64 array, one per pair")
        self._cap2 = cap2
        self._struct.cap2 = cap2.ctypes.data

    def candidates(self) -> tuple[list[int], list[float]]:
        """The pairs (flat indices, increasing) whose squared centre gap is below the cap, and those gaps."""
        if self._cap2 is None:
            raise RuntimeError("sphere prefilter: set_cap before candidates")
        n = self._call()
        if not n:
            return [], []
        return self._found[:n].tolist(), self._found_gap2[:n].tolist()
