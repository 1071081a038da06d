"""The seccomp filter of the sandboxed runner, as classic BPF bytes for ``bwrap --seccomp FD``.

Rules on top of bubblewrap's namespaces, which cannot express them:

* **IP sockets only**: ``socket()`` is allowed for ``AF_INET`` and ``AF_INET6``
  (whose network namespace has no route out) and fails with EPERM for every
  other family, and ``socketpair()`` is refused outright. A network namespace
  cuts IP and abstract sockets, but a Unix socket *file* of the host that the
  read-only system view shows (a daemon's control socket) could still be
  reached by path (``connect``, or ``sendto`` from an unnamed datagram pair),
  and families such as ``AF_VSOCK`` or ``AF_NETLINK`` reach past the
  namespace to the hypervisor or the kernel;
* **no SysV IPC, no ptrace** (EPERM): a SysV shared-memory segment, once
  detached, outlives the mapping that ``RLIMIT_AS`` counts (host memory
  without a bound), so ``shmget``, ``msgget`` and ``semget`` are refused; so
  are ``ptrace`` and ``process_vm_readv``/``process_vm_writev``, and
  ``unshare``/``setns`` (no new namespaces, where a root scorer starts the
  sandbox without a user namespace that could forbid them);
* **no io_uring and no kernel keyrings** (EPERM): io_uring would create
  sockets and do I/O past the rules here, and keyrings are shared with the
  host user;
* **one process, threads allowed**: ``clone`` without ``CLONE_THREAD``,
  ``fork`` and ``vfork`` fail with EPERM, ``clone3`` with ENOSYS (its flags sit
  in memory a filter cannot read; the C library then falls back to ``clone``
  for threads). A policy cannot start daemons, helper interpreters or a fork
  bomb, whichever way it calls the kernel (Python, ctypes, C).

Only x86-64 and aarch64 are known; on another architecture :func:`program`
returns ``None`` and the sandbox refuses to start (no silent weaker rules).
Calls of another ABI on the same machine (x32, i386) are refused outright.
"""

from __future__ import annotations

import platform
import struct

_LD_W_ABS, _JEQ, _JGE, _JSET, _RET = 0x20, 0x15, 0x35, 0x45, 0x06
_RET_ALLOW, _RET_ERRNO, _RET_KILL = 0x7FFF0000, 0x00050000, 0x80000000
_EPERM, _ENOSYS = 1, 38
_AF_INET, _AF_INET6, _CLONE_THREAD = 2, 10, 0x00010000
_X32_BIT = 0x40000000
# machine -> (audit arch, {name: syscall number}); seccomp_data: nr @0, arch @4, args[0] (low word) @16.
_ARCHES = {
    "x86_64": (0xC000003E, {"socket": 41, "clone": 56, "fork": 57, "vfork": 58, "clone3": 435}),
    "aarch64": (0xC00000B7, {"socket": 198, "clone": 220, "clone3": 435}),
}
# Refused outright (EPERM): io_uring, which creates sockets and does I/O without the system calls above; the
# kernel keyrings, shared with the host user; socketpair (Unix sockets); SysV IPC objects; ptrace and its
# relatives; new namespaces. Same numbers on both architectures for io_uring.
_DENIED = {
    "x86_64": {"io_uring_setup": 425, "io_uring_enter": 426, "io_uring_register": 427, "add_key": 248,
               "request_key": 249, "keyctl": 250, "socketpair": 53, "shmget": 29, "msgget": 68, "semget": 64,
               "ptrace": 101, "process_vm_readv": 310, "process_vm_writev": 311, "unshare": 272, "setns": 308},
    "aarch64": {"io_uring_setup": 425, "io_uring_enter": 426, "io_uring_register": 427, "add_key": 217,
                "request_key": 218, "keyctl": 219, "socketpair": 199, "shmget": 194, "msgget": 186, "semget": 190,
                "ptrace": 117, "process_vm_readv": 270, "process_vm_writev": 271, "unshare": 97, "setns": 268},
}  # fmt: skip


def program(machine: str | None = None) -> bytes | None:
    """The filter for this machine (``struct sock_filter[]``), or ``None`` where the architecture is unknown."""
    machine = machine or platform.machine()
    arch = _ARCHES.get(machine)
    if arch is None:
        return None
    audit_arch, nr = arch
    # Instructions with symbolic jump targets, resolved below: (code, jt, jf, k).
    code: list[tuple[int, str | int, str | int, int]] = [
        (_LD_W_ABS, 0, 0, 4),
        (_JEQ, 0, "kill", audit_arch),
        (_LD_W_ABS, 0, 0, 0),
        (_JGE, "kill", 0, _X32_BIT),
        (_JEQ, "socket", 0, nr["socket"]),
        (_JEQ, "clone", 0, nr["clone"]),
        (_JEQ, "enosys", 0, nr["clone3"]),
    ]
    for name in ("fork", "vfork"):
        if name in nr:
            code.append((_JEQ, "eperm", 0, nr[name]))
    for number in _DENIED[machine].values():
        code.append((_JEQ, "eperm", 0, number))
    code.append((_RET, 0, 0, _RET_ALLOW))
    labels = {}
    labels["socket"] = len(code)
    code += [(_LD_W_ABS, 0, 0, 16), (_JEQ, "allow", 0, _AF_INET), (_JEQ, "allow", "eperm", _AF_INET6)]
    labels["clone"] = len(code)
    code += [(_LD_W_ABS, 0, 0, 16), (_JSET, "allow", "eperm", _CLONE_THREAD)]
    for label, ret in (("allow", _RET_ALLOW), ("eperm", _RET_ERRNO | _EPERM), ("enosys", _RET_ERRNO | _ENOSYS)):
        labels[label] = len(code)
        code.append((_RET, 0, 0, ret))
    labels["kill"] = len(code)
    code.append((_RET, 0, 0, _RET_KILL))

    out = bytearray()
    for i, (op, jt, jf, k) in enumerate(code):
        jt = labels[jt] - i - 1 if isinstance(jt, str) else jt
        jf = labels[jf] - i - 1 if isinstance(jf, str) else jf
        out += struct.pack("=HBBI", op, jt, jf, k)
    return bytes(out)
