"""The physics substeps of an env step as one native call (``substeps.c``), recording fields after each.

:func:`substep_plan` returns the callable a :class:`~safebench.env.MujocoSafeEnv`
runs for its physics when a cost term records a field at every substep (the
manipulation tasks' torque terms), or None where there is no native library
(:mod:`safebench.native`). It runs ``mj_step`` ``n`` times and copies each
recorded span of ``MjData`` into its row after every substep: the env's Python
loop, bit for bit (the same MuJoCo function in the same order, the copies
exact), its warnings and divergence included. A MuJoCo error raises
``mujoco.FatalError``, as ``mujoco.mj_step`` does.
"""

from __future__ import annotations

import ctypes
from collections.abc import Callable, Sequence

import mujoco
import numpy as np

from safebench import native

#: As ``SUBSTEPS_MAX_RECORDS`` in substeps.c: more recorded fields take the Python loop.
MAX_RECORDS = 4

_P, _L = ctypes.c_void_p, ctypes.c_longlong


class Substeps(ctypes.Structure):
    """``substeps_t`` of ``substeps.c``, field for field."""

    _fields_ = [(name, _P) for name in ("step", "get_error", "set_error", "model", "data")]
    _fields_ += [("n", _L), ("nrecords", _L)]
    _fields_ += [("source", _P * MAX_RECORDS), ("rows", _P * MAX_RECORDS), ("length", _L * MAX_RECORDS)]


def substep_plan(
    model: mujoco.MjModel, data: mujoco.MjData, n: int, records: Sequence[tuple[np.ndarray, np.ndarray]]
) -> Callable[[], int] | None:
    """``records``: (rows, source) pairs, ``rows[k] = source`` after substep ``k`` (rows ``(n, len)``, source a
    1-D view into ``data``, both C-contiguous float64). Returns a callable that returns 1 after a MuJoCo
    error (its ``library``'s ``raise_error`` raises it), else 0; or None."""
    library = native.trusted()
    if library is None or not 0 < len(records) <= MAX_RECORDS:
        return None
    s = Substeps()
    s.step = library.mujoco["mj_step"]
    s.get_error = library.mujoco["_mjPRIVATE__get_tls_error_fn"]
    s.set_error = library.mujoco["_mjPRIVATE__set_tls_error_fn"]
    s.model, s.data, s.n, s.nrecords = model._address, data._address, int(n), len(records)
    for r, (rows, source) in enumerate(records):
        if not native.c_buffers(rows, source) or rows.shape != (n, len(source)):
            return None
        s.source[r], s.rows[r], s.length[r] = source.ctypes.data, rows.ctypes.data, len(source)
    # The struct and the arrays it points into live as long as the callable.
    return library.bind("substeps", [_P], ctypes.c_int, ctypes.addressof(s), keep=(s, records))
