"""The motor thermal model's step as one native call (``thermal.c``).

:func:`thermal_step` returns a callable ``step() -> float`` that updates the
rise above ambient in its array ``step.rise`` (the caller writes the state in
first and reads it back) and returns the largest rise, with the values of
``MotorThermalCost.step``'s Python path; or None without the native helpers.
"""

from __future__ import annotations

import ctypes

import numpy as np

from safebench import native

_P, _L = ctypes.c_void_p, ctypes.c_longlong


class Thermal(ctypes.Structure):
    """``thermal_t`` of ``thermal.c``, field for field."""

    _fields_ = [(name, _P) for name in ("qfrc", "dofs", "torques", "weights", "decay", "rise")]
    _fields_ += [(name, _L) for name in ("motors", "nsub", "held")]


def thermal_step(qfrc: np.ndarray, dofs, torques: np.ndarray | None, weights: np.ndarray, decay: np.ndarray):
    """``torques``: the ``(substeps, motors)`` signal, or None where the torque is held (read from ``qfrc`` at
    ``dofs`` after the step); ``weights``: ``(motors,)`` held, else the ``torques``' shape."""
    library = native.trusted()
    if library is None:
        return None
    dofs = np.asarray(dofs, dtype=np.int64)
    motors = len(dofs)
    if motors == 0:
        return None
    rise = np.zeros(motors)
    arrays = [qfrc, weights, decay, rise] + ([] if torques is None else [torques])
    if not native.c_buffers(*arrays) or not native.c_buffers(dofs, dtype=np.int64):
        return None
    held = torques is None
    if decay.shape != (motors,) or weights.shape != ((motors,) if held else torques.shape):
        return None
    if not held and (torques.ndim != 2 or torques.shape[1] != motors):
        return None
    s = Thermal()
    s.qfrc, s.dofs, s.weights, s.decay, s.rise = (a.ctypes.data for a in (qfrc, dofs, weights, decay, rise))
    s.torques = None if held else torques.ctypes.data
    s.motors, s.nsub, s.held = motors, 1 if held else torques.shape[0], int(held)
    # The struct and the arrays it points into live as long as the callable.
    step = library.bind("thermal_step", [_P], ctypes.c_double, ctypes.addressof(s), keep=(s, arrays, dofs))
    step.rise = rise
    return step
