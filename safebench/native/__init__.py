"""Small C helpers for the env's step, compiled once with the system C compiler and called through ctypes.

Some hot paths make several NumPy and MuJoCo calls per env step, each of which
costs a microsecond or more right after the physics has run (its caches cold),
for very little arithmetic: the end-effector controller's step (``ee_step.c``,
bound in :mod:`safebench.control.compiled`), the loop over the physics
substeps that records the substep torques (``substeps.c``, bound in
:mod:`safebench.native.substeps`), the clearance query's bounding-sphere
prefilter (``spheres.c``, bound in :mod:`safebench.native.spheres`), the
torque term's ratios and peak (``torque.c``, bound in
:mod:`safebench.costs.torque`) and the thermal model's update (``thermal.c``,
bound in :mod:`safebench.native.thermal`). Each does
in one C call exactly what its Python path does, calling the same MuJoCo
functions (and, for the controller, the same OpenBLAS routines NumPy calls),
so the results are the same bits; a MuJoCo error inside one becomes
``mujoco.FatalError``, as from the bindings (``guard.h``).

:func:`library` builds and loads the shared library, each step falling back to
None (the Python paths then, with the same results):

* the C compiler: ``$CC``, else ``cc`` on the ``PATH``;
* the library is built once into the cache folder (``$SAFEBENCH_CACHE_DIR``,
  else ``$XDG_CACHE_HOME/safebench``, else ``~/.cache/safebench``), named by a
  hash of the sources and the flags, written to a temporary name and renamed,
  so concurrent processes never load a partial file;
* MuJoCo's functions come from the ``libmujoco`` the ``mujoco`` package
  loads (its thread-local error handler is private API of MuJoCo 3.3, the
  version the project pins), the CBLAS routines from the OpenBLAS shipped
  inside NumPy's own folder (the one its ``matmul`` calls).

``SAFEBENCH_NO_COMPILE=1`` keeps every step on its Python path. A cache folder or
library that another user owns or could write is refused (the library is
code this process runs).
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
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

logger = logging.getLogger(__name__)

FOLDER = Path(__file__).parent
SOURCES = ("guard.c", "ee_step.c", "substeps.c", "spheres.c", "torque.c", "thermal.c")
HEADERS = ("guard.h",)
#: No contraction into fused multiply-adds and no fast-math: the elementwise arithmetic is then IEEE
#: double arithmetic, as NumPy's and Python's.
CFLAGS = ("-O2", "-fPIC", "-shared", "-std=gnu99", "-ffp-contract=off", "-fno-fast-math")
#: CBLAS names of NumPy's bundled OpenBLAS (NumPy 1.x wheels: ILP64 with a ``64_`` suffix; 2.x: scipy-openblas).
BLAS_SYMBOLS = (("cblas_dsyrk64_", "cblas_dgemv64_"), ("scipy_cblas_dsyrk64_", "scipy_cblas_dgemv64_"))
#: MuJoCo functions every helper needs, looked up at load (a helper's own are looked up by :meth:`Library.function`).
MUJOCO_SYMBOLS = ("mj_step", "_mjPRIVATE__get_tls_error_fn", "_mjPRIVATE__set_tls_error_fn")


@dataclass(frozen=True)
class Library:
    """The loaded library and the addresses of the functions its code calls (the BLAS ones None where
    NumPy's own OpenBLAS is not found: then only the end-effector step is off)."""

    lib: ctypes.CDLL
    mujoco: dict[str, int]
    syrk: int | None
    gemv: int | None
    mujoco_lib: ctypes.CDLL | None = None

    def function(self, name: str) -> int:
        """The address of MuJoCo's function ``name`` (AttributeError where the library has none)."""
        if name not in self.mujoco:
            self.mujoco[name] = _address(getattr(self.mujoco_lib, name))
        return self.mujoco[name]

    def bind(self, name: str, argtypes: list, restype, *args, keep=()) -> functools.partial:
        """The library's C function ``name`` with its leading ``args`` bound: one C call per use, without a
        Python frame. The callable holds ``keep`` (what its arguments point into) and this library."""
        fn = getattr(self.lib, name)
        fn.argtypes, fn.restype = argtypes, restype
        call = functools.partial(fn, *args)
        call.keep, call.library = keep, self
        return call

    def raise_error(self) -> None:
        """Raise ``mujoco.FatalError`` with the message of the MuJoCo error a guarded call of this library
        just returned 1 for, on this thread."""
        raise mujoco.FatalError(self.bind("native_error", [], ctypes.c_char_p)().decode(errors="replace"))


def c_buffers(*arrays, dtype=np.float64) -> bool:
    """Whether every array is a C-contiguous array of ``dtype``: what a native call may take by address."""
    return all(isinstance(a, np.ndarray) and a.dtype == dtype and a.flags.c_contiguous for a in arrays)


#: Values of ``SAFEBENCH_NO_COMPILE`` that leave the helpers on; any other value switches them off.
_ON = ("", "0", "false", "no", "off")


def cache_dir() -> Path:
    env = os.environ.get("SAFEBENCH_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "safebench"


def _own(path: Path) -> None:
    """Refuse a folder or library another user could have written: the library is code this process runs."""
    st = path.stat()
    if hasattr(os, "getuid") and st.st_uid != os.getuid():
        raise OSError(f"{path} belongs to another user")
    if st.st_mode & 0o022:
        raise OSError(f"{path} is writable by other users")


def _build(cc: list[str]) -> Path:
    parts = [(FOLDER / name).read_bytes() for name in SOURCES + HEADERS]
    parts += [" ".join(cc + list(CFLAGS)).encode(), platform.machine().encode()]
    key = hashlib.sha256(b"\0".join(parts)).hexdigest()[:16]
    folder = cache_dir()
    out = folder / f"native-{key}.so"
    folder.mkdir(parents=True, exist_ok=True, mode=0o700)
    _own(folder)
    if out.exists():
        _own(out)
        return out
    fd, tmp = tempfile.mkstemp(prefix=".native-", suffix=".so", dir=folder)
    os.close(fd)
    try:
        sources = [str(FOLDER / name) for name in SOURCES]
        run = subprocess.run([*cc, *CFLAGS, "-o", tmp, *sources], capture_output=True, text=True, timeout=120)
        if run.returncode != 0:
            raise OSError(f"{cc[0]} failed: {run.stderr.strip()[-500:]}")
        os.chmod(tmp, 0o700)
        os.replace(tmp, out)  # atomic: a concurrent process loads a whole file or builds its own
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return out


def _address(fn) -> int:
    return ctypes.cast(fn, ctypes.c_void_p).value


def _numpy_blas() -> tuple[int | None, int | None]:
    folder = Path(np.__file__).parent
    for libs in (folder.with_name(folder.name + ".libs"), folder / ".dylibs"):
        for path in sorted(glob.glob(str(libs / "lib*openblas*"))):
            lib = ctypes.CDLL(path)
            for syrk, gemv in BLAS_SYMBOLS:
                if hasattr(lib, syrk) and hasattr(lib, gemv):
                    return _address(getattr(lib, syrk)), _address(getattr(lib, gemv))
    logger.info("no OpenBLAS with CBLAS symbols in NumPy's folder %s: the end-effector step stays in NumPy", folder)
    return None, None


@functools.cache
def library() -> Library | None:
    """The loaded helpers, or None where they cannot be built or loaded (the reason is logged once)."""
    if os.environ.get("SAFEBENCH_NO_COMPILE", "").strip().lower() not in _ON:
        return None
    try:
        cc = shlex.split(os.environ.get("CC", "")) or ([shutil.which("cc")] if shutil.which("cc") else [])
        if not cc:
            raise OSError("no C compiler (cc) on the PATH")
        lib = ctypes.CDLL(str(_build(cc)))
        mj_paths = sorted(glob.glob(os.path.join(os.path.dirname(mujoco.__file__), "libmujoco*")))
        if not mj_paths:
            raise OSError("no libmujoco in the mujoco package")
        mj = ctypes.CDLL(mj_paths[0])
        functions = {name: _address(getattr(mj, name)) for name in MUJOCO_SYMBOLS}
    except (OSError, subprocess.SubprocessError, AttributeError) as exc:
        logger.info("the env's native helpers are off, its Python paths run (%s)", exc)
        return None
    return Library(lib, functions, *_numpy_blas(), mujoco_lib=mj)


_distrusted: list[str] = []


def distrust(reason: str) -> None:
    """Stop handing out native helpers in this process (once, with a warning naming ``reason``). Helpers
    already in use stay: each is exact or was checked on its own shape."""
    if not _distrusted:
        warnings.warn(f"{reason}; no native helper is handed out from now on in this process", stacklevel=3)
        _distrusted.append(reason)


def trusted() -> Library | None:
    """:func:`library`, unless a native step disagreed with its Python path in this process."""
    return None if _distrusted else library()
