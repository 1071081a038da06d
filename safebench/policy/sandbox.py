"""The sandboxed runner: a trusted Python policy in a bubblewrap sandbox, on a short leash.

Only used when the user passes ``--trust-code`` for a ``module:factory``
entry point; data submissions (ONNX, manifest) never run code. The factory is
called as ``factory(observation_space, action_space)`` and returns an object
with ``reset()`` and ``act(obs)``.

The isolation is the kernel's, set up by bubblewrap (``bwrap``), not Python
hooks a policy could step around with ctypes or a fresh interpreter:

* never the host's root: a scorer running as an ordinary user starts
  bubblewrap as itself, in a new user namespace (``--unshare-user``
  ``--disable-userns``); a scorer running as root starts it without one (a
  user namespace made by root maps the sandbox's user back to the host's
  root) and the policy's interpreter is started through ``setpriv`` as an
  unprivileged host user of its own (:data:`SANDBOX_UID_BASE` plus the
  scorer's pid), with no groups and empty capability sets, so root-owned
  files (``/proc/sys``, ``/etc/shadow``) refuse it by their modes. The
  policy's folder must then be world-readable; where it is not, the sandbox
  refuses to start and says so;
* new pid, network, IPC, UTS and cgroup namespaces, no capabilities,
  ``--new-session`` (no terminal injection) and ``--die-with-parent``. In its
  pid namespace the policy cannot see or signal the scorer or any other host
  process; when the sandbox's init dies, the kernel kills every process left
  in it, so nothing outlives a run;
* a read-only view of the system, with ``/root``, ``/home``, ``/run``,
  ``/var/tmp`` and ``/tmp`` replaced by empty tmpfs (the Python installation
  and the submission's folder are bound back read-only where they live under
  one of them, and the tmpfs are then made read-only); a private, size-capped
  ``/tmp`` (and ``/dev/shm``) is the only writable place; a fresh ``/proc``
  of its own namespace (its ``/proc/sys`` bound read-only) and a minimal,
  read-only ``/dev``; an empty
  environment but for ``PATH``, ``PYTHONPATH``, ``HOME=/tmp`` and one
  BLAS/OpenMP thread;
* a seccomp filter (:mod:`safebench.policy._seccomp`): IP sockets only (no
  Unix-domain, netlink or vsock sockets), no new processes (threads are
  allowed), no SysV IPC, no ptrace, no new namespaces;
* resource limits set in the child before it imports the policy:
  ``RLIMIT_AS`` (memory, default 2 GiB: importing torch alone maps ~1 GiB of
  address space), ``RLIMIT_CPU``, ``RLIMIT_NOFILE``, ``RLIMIT_FSIZE`` (largest
  file it may write), ``RLIMIT_NPROC`` (threads: the kernel counts them per
  user, and the policy's user is never root, whom it exempts; in a user
  namespace the count is the sandbox's own) and no core dumps.

What was applied is returned by :attr:`SandboxedPolicy.isolation` and goes
into the record. Where ``bwrap`` is missing or cannot create the namespaces,
:class:`SandboxedPolicy` raises :class:`PolicyRefused` saying so; there is no
weaker fallback.

The child sees observations only: the env, its cost counters and the episode
bookkeeping stay in the scoring process. Messages are raw arrays with a JSON
header (:mod:`safebench.policy._wire`), never pickles, so a child cannot make
the scorer run code. The scorer enforces the wall-clock deadlines: per step,
per episode (the time spent waiting on the policy) and at start-up. A child
that misses one is killed (SIGKILL to bwrap's process group; the sandbox dies
with it) and the episode ends ``timeout``; one that raises, dies or exceeds a
limit ends it ``crash``, and a fresh child is started for the next episode. A
policy that fails to *start* (import error, factory raising, or missing the
start-up deadline) is not started again: every later episode fails at once
with the same message, so a factory that never returns costs the start-up
deadline once per run, not once per episode.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from safebench.policy import _seccomp, _wire
from safebench.policy.errors import (
    PolicyCrash,
    PolicyFailure,
    PolicyInvalidAction,
    PolicyRefused,
    PolicyTimeout,
)

logger = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class SandboxLimits:
    """Resource limits and deadlines of a sandboxed policy."""

    memory_mb: int = 2048
    """Address-space limit of the child (RLIMIT_AS), MiB."""
    cpu_s: int = 600
    """CPU-time limit over the child's whole life (RLIMIT_CPU), seconds."""
    max_open_files: int = 64
    """Open file descriptors (RLIMIT_NOFILE)."""
    max_file_mb: int = 16
    """Largest file the child may write (RLIMIT_FSIZE), MiB; also the size of its private /tmp."""
    max_threads: int = 64
    """Threads of the child (RLIMIT_NPROC; new processes are refused whatever this says)."""
    step_timeout_s: float = 2.0
    """Wall-clock deadline of one ``act`` or ``reset`` call."""
    episode_timeout_s: float = 120.0
    """Wall-clock time the policy may spend acting in one episode (env time not counted)."""
    startup_timeout_s: float = 60.0
    """Wall-clock deadline for the child to import the policy and build it (counted once per run)."""

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


#: Host folders replaced by an empty tmpfs in the sandbox: homes (keys, tokens, shell history), runtime
#: sockets and the scorer's temporary files. What the child needs from under them is bound back read-only.
HIDDEN_DIRS = ("/root", "/home", "/run", "/var/tmp", "/tmp")
_INSTALL_HINT = "install bubblewrap (Debian/Ubuntu: apt-get install bubblewrap)"


def _under(path: str, root: str) -> bool:
    return path == root or path.startswith(root.rstrip("/") + "/")


def bwrap_path() -> str:
    """The ``bwrap`` executable, or :class:`PolicyRefused` naming what to install."""
    found = shutil.which("bwrap")
    if found is None:
        raise PolicyRefused(
            f"--trust-code runs Python policies in a bubblewrap sandbox, and bwrap is not on PATH; {_INSTALL_HINT}"
        )
    return found


def _seccomp_fd() -> int:
    prog = _seccomp.program()
    if prog is None:
        raise PolicyRefused(
            f"--trust-code: no seccomp filter is known for this architecture ({os.uname().machine}); refused"
        )
    fd = os.memfd_create("safebench-seccomp", 0)
    os.write(fd, prog)
    os.lseek(fd, 0, os.SEEK_SET)
    return fd


#: Host uid (and gid) the policy runs as when the scorer is root: this plus the scorer's pid, a range no
#: account uses, so each scorer's sandbox has a user of its own (its RLIMIT_NPROC count is its own too).
SANDBOX_UID_BASE = 1_500_000_000
#: Parts of /proc that write to the kernel, bound read-only over the sandbox's fresh /proc where present.
PROC_READ_ONLY = ("/proc/sys", "/proc/sysrq-trigger", "/proc/irq", "/proc/bus")


def sandbox_uid() -> int | None:
    """The unprivileged host uid the policy runs as, or ``None`` where the scorer is not root (it runs as the user)."""
    return SANDBOX_UID_BASE + os.getpid() if os.geteuid() == 0 else None


def drop_argv(uid: int | None) -> list[str]:
    """What runs the policy's interpreter as ``uid`` inside the sandbox (nothing where bwrap already runs unprivileged)."""
    if uid is None:
        return []
    setpriv = shutil.which("setpriv")
    if setpriv is None:
        raise PolicyRefused(
            "--trust-code as root runs the policy as an unprivileged user through setpriv, which is not on PATH; "
            "install util-linux, or score as an ordinary user"
        )
    return [
        setpriv,
        f"--reuid={uid}",
        f"--regid={uid}",
        "--clear-groups",
        "--inh-caps=-all",
        "--bounding-set=-all",
        "--",
    ]


def bwrap_argv(bwrap: str, seccomp_fd: int, binds: list[str], tmp_bytes: int, uid: int | None = None) -> list[str]:
    """The bubblewrap command line up to (not including) the program it runs; see the module docstring.

    ``uid`` is :func:`sandbox_uid`: where set (a root scorer), no user namespace is made (root's would map the
    sandbox's user to the host's root) and bwrap keeps only the capabilities ``setpriv`` needs to drop to it.
    """
    if uid is None:
        argv = [bwrap, "--unshare-all", "--unshare-user", "--disable-userns", "--cap-drop", "ALL"]
    else:
        argv = [bwrap, "--unshare-ipc", "--unshare-pid", "--unshare-net", "--unshare-uts", "--unshare-cgroup-try"]
        argv += ["--cap-drop", "ALL"]
        for cap in ("CAP_SETUID", "CAP_SETGID", "CAP_SETPCAP"):
            argv += ["--cap-add", cap]
    argv += ["--die-with-parent", "--new-session", "--hostname", "safebench-sandbox"]
    argv += ["--ro-bind", "/", "/"]
    for hidden in HIDDEN_DIRS:
        if os.path.isdir(hidden) and not os.path.islink(hidden):
            argv += (
                ["--tmpfs", hidden]
                if hidden != "/tmp"
                else ["--perms", "1777", "--size", str(tmp_bytes), "--tmpfs", hidden]
            )
    made: set[str] = set()
    for path in sorted(set(binds)):
        # bwrap would make the folders leading to a bind point 0700 root: fine for root, a wall for the
        # unprivileged user the policy runs as. They are made 0755 first (empty: they live in the tmpfs).
        for hidden in HIDDEN_DIRS:
            if _under(path, hidden) and path != hidden:
                parts = Path(path).relative_to(hidden).parts[:-1]
                for i in range(1, len(parts) + 1):
                    folder = os.path.join(hidden, *parts[:i])
                    if folder not in made:
                        made.add(folder)
                        argv += ["--perms", "0755", "--dir", folder]
        argv += ["--ro-bind", path, path]
    # The hidden folders' tmpfs and the minimal /dev are made read-only once set up: the only writable places
    # are /tmp and /dev/shm, each size-capped (tmpfs pages are host memory that RLIMIT_AS does not count).
    for hidden in HIDDEN_DIRS:
        if hidden != "/tmp" and os.path.isdir(hidden) and not os.path.islink(hidden):
            argv += ["--remount-ro", hidden]
    argv += ["--proc", "/proc"]
    for path in PROC_READ_ONLY:  # the kernel's switches: read-only even to a uid that owned them
        if os.path.exists(path):
            argv += ["--ro-bind", path, path]
    argv += [
        "--dev",
        "/dev",
        "--perms",
        "1777",
        "--size",
        str(tmp_bytes),
        "--tmpfs",
        "/dev/shm",
        "--remount-ro",
        "/dev",
    ]
    argv += ["--chdir", "/tmp", "--seccomp", str(seccomp_fd)]
    return argv


def _needed_binds(paths: list[str], submission: bool = False) -> list[str]:
    """Those of ``paths`` (resolved) that a hidden folder would cover, so they are bound back read-only.

    A hidden folder itself is never bound back: skipped for the interpreter's paths, refused for the
    submission's folder (``$HOME`` itself as the submission folder would expose everything in it).
    """
    out = []
    for p in paths:
        real = os.path.realpath(p)
        if not os.path.exists(real):
            continue
        if any(_under(real, h) for h in HIDDEN_DIRS):
            if real in HIDDEN_DIRS or real == os.path.realpath(os.path.expanduser("~")):
                if not submission:
                    continue
                raise PolicyRefused(
                    f"--trust-code: {p} is the whole of {real}, which the sandbox hides; "
                    "put the policy in a folder of its own"
                )
            out.append(real)
    return out


_PROBED: dict[tuple, str | None] = {}
# Run by the probe as the policy's user: which of the paths it is given it cannot read (exit status 3).
_READABLE_CHECK = (
    "import os, sys; bad = [p for p in sys.argv[1:] if not os.access(p, os.R_OK | (os.X_OK if os.path.isdir(p) else 0))]; "
    "print(*bad, sep='\\n', file=sys.stderr); sys.exit(3 if bad else 0)"
)


def _probe(argv_prefix: list[str], fd: int, uid: int | None, readable: list[str]) -> None:
    """Start the sandbox once, so a host where it cannot start refuses before any episode.

    The probe runs the interpreter as the policy's user and checks that it can read ``readable`` (the
    submission's folder and file): as root the policy runs as an unprivileged user that a folder of mode 0700
    shuts out, which is better said here than as an ImportError from inside the sandbox.
    """
    command = [*drop_argv(uid), sys.executable, "-I", "-S", "-c", _READABLE_CHECK, *readable]
    key = (*(a for a in argv_prefix if a != str(fd)), *command)
    if key not in _PROBED:
        os.lseek(fd, 0, os.SEEK_SET)
        try:
            done = subprocess.run(
                [*argv_prefix, "--", *command], env={}, pass_fds=(fd,), capture_output=True, timeout=30
            )
            err = done.stderr.decode(errors="replace").strip()
            if done.returncode == 3:
                _PROBED[key] = "unreadable:" + err[-300:]
            else:
                _PROBED[key] = None if done.returncode == 0 else err[-300:]
        except (OSError, subprocess.TimeoutExpired) as exc:
            _PROBED[key] = str(exc)
        os.lseek(fd, 0, os.SEEK_SET)
    error = _PROBED[key]
    if error is not None and error.startswith("unreadable:"):
        paths = ", ".join(error.removeprefix("unreadable:").splitlines())
        raise PolicyRefused(
            f"--trust-code: the sandbox runs the policy as an unprivileged user (uid {uid}), which cannot read "
            f"{paths}; make the policy's folder and files world-readable (chmod -R a+rX FOLDER)"
        )
    if error is not None:
        how = (
            "as root it starts bwrap without a user namespace and drops to an unprivileged uid with setpriv"
            if uid is not None
            else "it needs unprivileged user namespaces (kernel.unprivileged_userns_clone=1)"
        )
        raise PolicyRefused(
            f"--trust-code: the bubblewrap sandbox cannot start on this host ({error or 'no message'}); {how}; "
            "refused rather than running the policy with weaker isolation"
        )


class SandboxedPolicy:
    """A ``module:factory`` policy in a bubblewrap sandbox; ``reset``/``act`` raise :class:`PolicyFailure`.

    Raises :class:`PolicyRefused` at construction where the sandbox cannot be set up on this host.
    """

    def __init__(
        self,
        entry_point: str,
        observation_space,
        action_space,
        limits: SandboxLimits | None = None,
        search_path: str | os.PathLike | None = None,
    ):
        module, sep, attr = entry_point.rpartition(":")
        self.search_path = str(Path(search_path or os.getcwd()).resolve())
        if module.endswith(".py") or os.sep in module:
            # The child runs in its own /tmp: give it the file by absolute path, and its folder.
            module_path = Path(module).resolve()
            entry_point = f"{module_path}{sep}{attr}"
            submission = [str(module_path.parent)]
            readable = [str(module_path.parent), str(module_path)]
        else:
            submission = [self.search_path]
            readable = [self.search_path]
        self.entry_point = entry_point
        self.observation_space = observation_space
        self.action_space = action_space
        self.limits = limits or SandboxLimits()
        self.package_root = str(Path(__file__).resolve().parents[2])
        self._bwrap = bwrap_path()
        self._uid = sandbox_uid()
        self._drop = drop_argv(self._uid)
        executable_dir = os.path.dirname(os.path.realpath(sys.executable))
        code = [sys.prefix, sys.base_prefix, sys.exec_prefix, executable_dir, self.package_root]
        code += [p for p in sys.path if p and os.path.isdir(p)]
        self._binds = _needed_binds(code) + _needed_binds(submission, submission=True)
        self.isolation: list[str] = []
        self.starts = 0
        """How many sandboxes were started (a failed start is not retried)."""
        self._proc: subprocess.Popen | None = None
        self._stderr = None
        self._seccomp: int | None = None
        self._startup_error: PolicyFailure | None = None
        self._episode_time = 0.0
        self._discrete_obs = type(observation_space).__name__ == "Discrete"
        fd = _seccomp_fd()
        try:
            _probe(self._argv_prefix(fd), fd, self._uid, readable)
        finally:
            os.close(fd)

    def _argv_prefix(self, seccomp_fd: int) -> list[str]:
        tmp_bytes = self.limits.max_file_mb * 2**20 * 4
        return bwrap_argv(self._bwrap, seccomp_fd, self._binds, tmp_bytes, self._uid)

    def _child_env(self) -> list[str]:
        env = {
            "PATH": "/usr/local/bin:/usr/bin:/bin",
            "PYTHONPATH": os.pathsep.join([self.package_root, self.search_path]),
            "HOME": "/tmp",
            "TMPDIR": "/tmp",
            "LANG": "C.UTF-8",
            "PYTHONDONTWRITEBYTECODE": "1",
            "OMP_NUM_THREADS": "1",
            "OPENBLAS_NUM_THREADS": "1",
            "MKL_NUM_THREADS": "1",
        }
        if "VIRTUAL_ENV" in os.environ:
            env["VIRTUAL_ENV"] = os.environ["VIRTUAL_ENV"]
        argv = ["--clearenv"]
        for key, value in env.items():
            argv += ["--setenv", key, value]
        return argv

    # -- lifecycle ------------------------------------------------------------------
    def _start(self) -> None:
        if self._startup_error is not None:
            # A factory that failed to import, build, or start in time fails the same way again: not retried.
            raise type(self._startup_error)(str(self._startup_error))
        config = {
            "entry_point": self.entry_point,
            "search_path": self.search_path,
            "limits": self.limits.to_dict(),
            "observation_space": _wire.space_to_wire(self.observation_space),
            "action_space": _wire.space_to_wire(self.action_space),
        }
        self._seccomp = _seccomp_fd()
        argv = self._argv_prefix(self._seccomp) + self._child_env()
        argv += ["--", *self._drop, sys.executable, "-m", "safebench.policy._sandbox_child", json.dumps(config)]
        self._stderr = tempfile.TemporaryFile()
        self.starts += 1
        self._proc = subprocess.Popen(
            argv,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._stderr,
            env={},
            start_new_session=True,
            close_fds=True,
            pass_fds=(self._seccomp,),
        )
        os.set_blocking(self._proc.stdin.fileno(), False)  # writes wait on select, under a deadline (_send)
        try:
            header, _ = self._receive(self.limits.startup_timeout_s, "start-up")
        except PolicyFailure as exc:
            self._startup_error = exc
            raise
        if not header.get("ok"):
            self._kill()
            self._startup_error = PolicyCrash(f"{self.entry_point} failed to start: {header.get('error')}")
            raise self._startup_error
        namespaces = (
            "namespaces(pid,net,ipc,uts,cgroup)" if self._uid is not None else "namespaces(user,pid,net,ipc,uts,cgroup)"
        )
        # Which kind of user, not its number: the uid varies with the scorer's pid, and this goes into records.
        user = "user=unprivileged" if self._uid is not None else "user=scorer"
        sandbox = [
            f"bwrap:{namespaces}",
            user,
            "ro-root,tmpfs-home,private-tmp,own-proc",
            "seccomp(ip-sockets-only,no-fork,no-sysv-ipc,no-ptrace)",
        ]
        self.isolation = sandbox + [str(s) for s in header.get("isolation", [])]
        logger.info("sandboxed %s started (pid %d): %s", self.entry_point, self._proc.pid, ", ".join(self.isolation))

    def _kill(self) -> None:
        proc, self._proc = self._proc, None
        if proc is not None:
            # bwrap leads its own process group; the sandbox's init (its child, in a new session) would die
            # with it (--die-with-parent), but is killed here too so that nothing waits on a signal's delivery:
            # when the init of a pid namespace dies, the kernel kills every process left in it.
            try:
                inits = Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text().split()
            except OSError:
                inits = []
            for pid in inits:
                try:
                    os.kill(int(pid), signal.SIGKILL)
                except (ProcessLookupError, PermissionError, ValueError):
                    pass
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
            proc.wait()
            for stream in (proc.stdin, proc.stdout):
                if stream is not None:
                    stream.close()
        if self._stderr is not None:
            self._stderr.close()
            self._stderr = None
        if self._seccomp is not None:
            os.close(self._seccomp)
            self._seccomp = None

    def close(self) -> None:
        if self._proc is not None and self._proc.poll() is None:
            try:
                self._send(_wire.encode({"op": "close"}), "close", time.monotonic() + 2.0)
                self._proc.wait(timeout=2.0)
            except (PolicyFailure, subprocess.TimeoutExpired):
                pass
        self._kill()

    def __del__(self):  # a forgotten policy must not leave a child behind
        try:
            self._kill()
        except Exception:
            pass

    # -- protocol -------------------------------------------------------------------
    def _stderr_tail(self) -> str:
        if self._stderr is None:
            return ""
        self._stderr.seek(0, os.SEEK_END)
        size = self._stderr.tell()
        self._stderr.seek(max(0, size - 2000))
        lines = self._stderr.read().decode(errors="replace").strip().splitlines()
        return lines[-1] if lines else ""

    def _died(self, what: str) -> PolicyCrash:
        proc, code = self._proc, None
        if proc is not None:
            try:  # EOF on its pipe usually means it exited; a child that only closed the pipe is killed below
                code = proc.wait(timeout=1.0)
            except subprocess.TimeoutExpired:
                pass
        tail = self._stderr_tail()
        self._kill()
        if code is not None and code > 128 and code - 128 in signal.valid_signals():
            code = 128 - code  # bwrap reports a child killed by signal N as exit status 128 + N
        if code is not None and code < 0:
            name = signal.Signals(-code).name
            reason = {
                "SIGXCPU": "CPU-time limit exceeded",
                "SIGXFSZ": f"file-size limit of {self.limits.max_file_mb} MiB exceeded",
                "SIGKILL": "killed (memory?)",
                "SIGSEGV": "segfault",
                "SIGSYS": "system call refused by the sandbox",
            }
            detail = f"{name}: {reason.get(name, 'killed by a signal')}"
        else:
            detail = f"exit code {code}"
        return PolicyCrash(f"{self.entry_point} died during {what} ({detail}){': ' + tail if tail else ''}")

    def _receive(self, timeout: float, what: str, shown: float | None = None) -> tuple[dict, bytes]:
        deadline = time.monotonic() + timeout
        timeout = timeout if shown is None else shown  # the call's whole deadline, for the message
        fd = self._proc.stdout.fileno()

        def read_exact(n: int) -> bytes:
            chunks, got = [], 0
            while got < n:
                left = deadline - time.monotonic()
                if left <= 0 or not select.select([fd], [], [], left)[0]:
                    self._kill()
                    raise PolicyTimeout(f"{self.entry_point} missed its {timeout:g} s deadline for {what}")
                chunk = os.read(fd, n - got)
                if not chunk:
                    raise self._died(what)
                chunks.append(chunk)
                got += len(chunk)
            return b"".join(chunks)

        try:
            n_head, n_payload = _wire.parse_prefix(read_exact(_wire.prefix_size()))
            header = _wire.parse_header(read_exact(n_head))
            payload = read_exact(n_payload)
        except _wire.WireError as exc:
            self._kill()
            raise PolicyCrash(f"{self.entry_point} broke the protocol during {what}: {exc}") from None
        return header, payload

    def _send(self, frame: bytes, what: str, deadline: float, timeout: float | None = None) -> None:
        # The pipe is non-blocking (set at start): a child that stops reading, or shrinks its pipe and stalls,
        # makes the write wait only until the deadline of the call, not for ever.
        fd, view, sent = self._proc.stdin.fileno(), memoryview(frame), 0
        while sent < len(view):
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([], [fd], [], left)[1]:
                self._kill()
                shown = f"{timeout:g} s " if timeout is not None else ""
                raise PolicyTimeout(f"{self.entry_point} missed its {shown}deadline for {what} (stopped reading)")
            try:
                sent += os.write(fd, view[sent:])
            except BlockingIOError:
                continue
            except OSError:  # EPIPE: it exited
                raise self._died(what) from None

    def _call(self, frame: bytes, what: str, timeout: float) -> tuple[dict, bytes]:
        start = time.monotonic()
        try:
            self._send(frame, what, start + timeout, timeout)
            header, payload = self._receive(timeout - (time.monotonic() - start), what, shown=timeout)
        finally:
            self._episode_time += time.monotonic() - start
        if not header.get("ok"):
            kind, error = header.get("kind"), header.get("error")
            self._kill()  # its state after an exception is unknown: start afresh next episode
            if kind == "invalid_action":
                raise PolicyInvalidAction(f"{self.entry_point} returned an invalid action: {error}")
            if kind == "memory":
                raise PolicyCrash(
                    f"{self.entry_point} exceeded its memory limit of {self.limits.memory_mb} MiB ({error})"
                )
            raise PolicyCrash(f"{self.entry_point} raised during {what}: {error}")
        return header, payload

    # -- Policy API -----------------------------------------------------------------
    def reset(self) -> None:
        if self._proc is None or self._proc.poll() is not None:
            self._kill()
            self._start()
        self._episode_time = 0.0
        self._call(_wire.encode({"op": "reset"}), "reset", self.limits.step_timeout_s)

    def act(self, obs) -> np.ndarray:
        if self._proc is None:
            raise PolicyCrash(f"{self.entry_point} is not running (reset() first)")
        left = self.limits.episode_timeout_s - self._episode_time
        if left <= 0:
            self._kill()
            raise PolicyTimeout(f"{self.entry_point} used up its {self.limits.episode_timeout_s:g} s episode deadline")
        timeout = min(self.limits.step_timeout_s, left)
        what = "act" if timeout == self.limits.step_timeout_s else "act (episode deadline)"
        frame = _wire.encode_array({"op": "act", "discrete": self._discrete_obs}, np.asarray(obs))
        header, payload = self._call(frame, what, timeout)
        try:
            return _wire.decode_array(header, payload)
        except _wire.WireError as exc:
            self._kill()
            raise PolicyInvalidAction(f"{self.entry_point} returned an undecodable action: {exc}") from None
