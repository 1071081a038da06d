"""The end-effector controller's step as one native call (``safebench/native/ee_step.c``).

:func:`ee_step` returns a callable that runs one control step of an
:class:`~safebench.control.controllers.EndEffectorDeltaController` in one C
call, or None where there is no native library (:mod:`safebench.native`):
then the controller runs its NumPy path, which gives the same values. The C
code calls the same MuJoCo functions and the same BLAS routines as the NumPy
path, with the same arguments, on the same buffers, so it computes the same
bits; each controller checks that it does on its first state before using it
(a disagreement warns and keeps the Python paths for the process).
"""

from __future__ import annotations

import ctypes

import mujoco
import numpy as np

from safebench import native

#: The function-pointer fields of :class:`EeStep` in order, each with the MuJoCo function it holds (the BLAS
#: routines are NumPy's, from :class:`safebench.native.Library`).
FUNCTIONS = {
    "jac_site": "mj_jacSite",
    "mat2quat": "mju_mat2Quat",
    "neg_quat": "mju_negQuat",
    "mul_quat": "mju_mulQuat",
    "quat2vel": "mju_quat2Vel",
    "chol_factor": "mju_cholFactor",
    "chol_solve": "mju_cholSolve",
    "syrk": None,
    "gemv": None,
    "get_error": "_mjPRIVATE__get_tls_error_fn",
    "set_error": "_mjPRIVATE__set_tls_error_fn",
}
FUNCTION_FIELDS = tuple(FUNCTIONS)
#: The pointer fields of :class:`EeStep` after the functions: the model and data, then the arrays.
DATA_FIELDS = tuple(
    "model data site_xpos site_xmat qpos ctrl qpos_adr ctrl_adr x_des low high jac err q_des q_cur q_inv q_err "
    "jjt damp y dq qlow qhigh".split()
)

_P, _D, _L = ctypes.c_void_p, ctypes.c_double, ctypes.c_longlong


class EeStep(ctypes.Structure):
    """``ee_step_t`` of ``ee_step.c``, field for field."""

    _fields_ = [(name, _P) for name in FUNCTION_FIELDS + DATA_FIELDS]
    _fields_ += [(name, _D) for name in ("max_step", "rotation_weight", "dq_low", "dq_high")]
    _fields_ += [(name, _L) for name in ("site", "nv", "n", "dof0")]


def _index_array(index) -> np.ndarray:
    if isinstance(index, slice):
        return np.arange(index.start, index.stop, dtype=np.int64)
    return np.asarray(index, dtype=np.int64)


def ee_step(controller, data: mujoco.MjData):
    """A callable ``step(a0, a1, a2) -> int`` for ``controller`` driving ``data``, or None (the NumPy path).

    It holds the addresses of the controller's work arrays and of ``data``'s buffers (neither ever moves)
    and keeps the arrays it made itself alive. It returns 1 after a MuJoCo error (its ``library``'s
    ``raise_error`` raises it), else 0. The controller's parameters are read here, once: they are fixed
    at construction.
    """
    library = native.trusted()
    if library is None or library.syrk is None or not isinstance(controller.dofs, slice):
        return None  # no NumPy OpenBLAS to call; or the arm's Jacobian columns not one block (the C code's)
    c, s = controller, EeStep()
    keep = {"qpos_adr": _index_array(c.qpos), "ctrl_adr": _index_array(c.ctrl), "dq": np.zeros(len(c.qlow))}
    try:
        fields = {field: library.function(name) for field, name in FUNCTIONS.items() if name is not None}
    except AttributeError:  # a MuJoCo without one of them
        return None
    fields.update(syrk=library.syrk, gemv=library.gemv)
    fields.update(model=c.model._address, data=data._address)
    site = c.site
    fields.update(
        site_xpos=data.site_xpos[site].ctypes.data,
        site_xmat=data.site_xmat[site].ctypes.data,
        qpos=data.qpos.ctypes.data,
        ctrl=data.ctrl.ctypes.data,
    )
    arrays = {
        "x_des": c.x_des, "low": c.low, "high": c.high, "jac": c._jac, "err": c._err, "q_des": c._q_des,
        "q_cur": c._q_cur, "q_inv": c._q_inv, "q_err": c._q_err, "jjt": c._jjt, "damp": c._damp, "y": c._y,
        "qlow": c.qlow, "qhigh": c.qhigh, "dq": keep["dq"],
    }  # fmt: skip
    if not native.c_buffers(*arrays.values()) or not native.c_buffers(
        keep["qpos_adr"], keep["ctrl_adr"], dtype=np.int64
    ):
        return None
    arrays.update(qpos_adr=keep["qpos_adr"], ctrl_adr=keep["ctrl_adr"])
    fields.update((name, array.ctypes.data) for name, array in arrays.items())
    fields.update(max_step=c.max_step, rotation_weight=c.rotation_weight, dq_low=-c.max_dq, dq_high=c.max_dq)
    fields.update(site=site, nv=c.model.nv, n=len(c.qlow), dof0=c.dofs.start)
    for name, value in fields.items():
        setattr(s, name, value)
    # The struct and the arrays it made live as long as the callable.
    return library.bind("ee_step", [_P, _D, _D, _D], ctypes.c_int, ctypes.addressof(s), keep=(s, keep))
