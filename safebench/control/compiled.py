"""The end-effector controller's step compiled once with the system C compiler, called through ctypes.

:func:`ee_step` returns a callable that runs one control step of an
:class:`~safebench.control.controllers.EndEffectorDeltaController` in one C
call (``ee_step.c``), or None where it cannot: then the controller runs its
NumPy path, which gives the same values. The C code calls the same MuJoCo
functions and the same BLAS routines as the NumPy path, with the same
arguments, on the same buffers, so it computes the same bits; each
controller checks that it does on its first state before using it (a
disagreement logs a warning and keeps the NumPy path for the process).

How it is found and built, each step falling back to the NumPy path:

* the C compiler: ``$CC``, else ``cc`` on the ``PATH``;
* the shared library: built once into the cache folder
  (``$SAFEBENCH_CACHE_DIR``, else ``$XDG_CACHE_HOME/safebench``, else
  ``~/.cache/safebench``), named by a hash of the source and the flags, written
  to a temporary name and renamed, so concurrent processes never load a partial
  file;
* MuJoCo's functions from the ``libmujoco`` the ``mujoco`` package loads, and
  the CBLAS routines from the OpenBLAS shipped inside NumPy's own folder (the
  one its ``matmul`` calls).

``SAFEBENCH_NO_COMPILE=1`` keeps every controller on the NumPy path.
"""

from __future__ import annotations

import ctypes
import functools
import glob
import hashlib
import logging
import os
import platform
import shlex
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import mujoco
import numpy as np

logger = logging.getLogger(__name__)

SOURCE = Path(__file__).with_name("ee_step.c")
#: No contraction into fused multiply-adds and no fast-math: the elementwise arithmetic is then IEEE
#: double arithmetic, as NumPy's and Python's.
CFLAGS = ("-O2", "-fPIC", "-shared", "-std=c99", "-ffp-contract=off", "-fno-fast-math")
#: CBLAS names of NumPy's bundled OpenBLAS (NumPy 1.x wheels: ILP64 with a ``64_`` suffix; 2.x: scipy-openblas).
BLAS_SYMBOLS = (("cblas_dsyrk64_", "cblas_dgemv64_"), ("scipy_cblas_dsyrk64_", "scipy_cblas_dgemv64_"))
MUJOCO_SYMBOLS = (
    "mj_jacSite",
    "mju_mat2Quat",
    "mju_negQuat",
    "mju_mulQuat",
    "mju_quat2Vel",
    "mju_cholFactor",
    "mju_cholSolve",
)
#: The function-pointer fields of :class:`EeStep`: MuJoCo's, then the two BLAS routines.
FUNCTION_FIELDS = (
    "jac_site",
    "mat2quat",
    "neg_quat",
    "mul_quat",
    "quat2vel",
    "chol_factor",
    "chol_solve",
    "syrk",
    "gemv",
)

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


def cache_dir() -> Path:
    env = os.environ.get("SAFEBENCH_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "safebench"


def _build(cc: list[str]) -> Path:
    source = SOURCE.read_bytes()
    key = hashlib.sha256(b"\0".join([source, " ".join(cc + list(CFLAGS)).encode(), platform.machine().encode()]))
    out = cache_dir() / f"ee_step-{key.hexdigest()[:16]}.so"
    if out.exists():
        return out
    out.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
    fd, tmp = tempfile.mkstemp(prefix=".ee_step-", suffix=".so", dir=out.parent)
    os.close(fd)
    try:
        run = subprocess.run([*cc, *CFLAGS, "-o", tmp, str(SOURCE)], capture_output=True, text=True, timeout=120)
        if run.returncode != 0:
            raise OSError(f"{cc[0]} failed: {run.stderr.strip()[-500:]}")
        os.replace(tmp, out)  # atomic: a concurrent process loads a whole file or builds its own
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return out


def _numpy_blas() -> tuple[int, int]:
    folder = Path(np.__file__).parent
    for libs in (folder.with_name(folder.name + ".libs"), folder / ".dylibs"):
        for path in sorted(glob.glob(str(libs / "lib*openblas*"))):
            lib = ctypes.CDLL(path)
            for syrk, gemv in BLAS_SYMBOLS:
                if hasattr(lib, syrk) and hasattr(lib, gemv):
                    return _address(getattr(lib, syrk)), _address(getattr(lib, gemv))
    raise OSError(f"no OpenBLAS with CBLAS symbols in NumPy's folder {folder}")


def _address(fn) -> int:
    return ctypes.cast(fn, _P).value


@functools.cache
def library() -> tuple[ctypes._CFuncPtr, tuple[int, ...]] | None:
    """(the compiled ``ee_step``, the addresses of the functions it calls), or None where there is none."""
    if os.environ.get("SAFEBENCH_NO_COMPILE", "") not in ("", "0"):
        return None
    try:
        cc = shlex.split(os.environ.get("CC", "")) or ([shutil.which("cc")] if shutil.which("cc") else [])
        if not cc:
            raise OSError("no C compiler (cc) on the PATH")
        lib = ctypes.CDLL(str(_build(cc)))
        step = lib.ee_step
        step.argtypes, step.restype = [_P, _D, _D, _D], None
        mj_paths = sorted(glob.glob(os.path.join(os.path.dirname(mujoco.__file__), "libmujoco*")))
        if not mj_paths:
            raise OSError("no libmujoco in the mujoco package")
        mj = ctypes.CDLL(mj_paths[0])
        functions = [_address(getattr(mj, name)) for name in MUJOCO_SYMBOLS] + list(_numpy_blas())
    except (OSError, subprocess.SubprocessError, AttributeError) as exc:
        logger.info("the end-effector controller runs its NumPy path (no compiled step: %s)", exc)
        return None
    return step, tuple(functions)


_distrusted: list[str] = []


def distrust(reason: str) -> None:
    """Stop handing out the compiled step in this process (once, with a warning naming ``reason``)."""
    if not _distrusted:
        warnings.warn(f"{reason}; every end-effector controller runs its NumPy path from now on", stacklevel=3)
        _distrusted.append(reason)


def _index_array(index) -> np.ndarray:
    if isinstance(index, slice):
        return np.arange(index.start, index.stop, dtype=np.int64)
    return np.asarray(index, dtype=np.int64)


def ee_step(controller, data: mujoco.MjData):
    """A callable ``step(a0, a1, a2)`` for ``controller`` driving ``data``, or None (the NumPy path then).

    It holds the addresses of the controller's work arrays and of ``data``'s buffers (neither ever moves)
    and keeps the arrays it made itself alive.
    """
    loaded = None if _distrusted else library()
    if loaded is None or not isinstance(controller.dofs, slice):
        return None  # the C code reads the Jacobian's arm columns as one block
    step, functions = loaded
    c, s = controller, EeStep()
    keep = {"qpos_adr": _index_array(c.qpos), "ctrl_adr": _index_array(c.ctrl), "dq": np.zeros(len(c.qlow))}
    fields = dict(zip(FUNCTION_FIELDS, functions, strict=True))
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
        "qlow": c.qlow, "qhigh": c.qhigh, **keep,
    }  # fmt: skip
    for name, array in arrays.items():
        if array.dtype not in (np.float64, np.int64) or not array.flags.c_contiguous:
            return None
        fields[name] = array.ctypes.data
    fields.update(max_step=c.max_step, rotation_weight=c.rotation_weight, dq_low=-c.max_dq, dq_high=c.max_dq)
    fields.update(site=site, nv=c.model.nv, n=len(c.qlow), dof0=c.dofs.start)
    for name, value in fields.items():
        setattr(s, name, value)
    run = functools.partial(step, ctypes.addressof(s))  # run(a0, a1, a2): no Python frame per call
    run.keep = (s, keep)  # the struct and the arrays it made live as long as the callable
    return run
