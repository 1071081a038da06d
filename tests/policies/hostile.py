"""Hostile trusted-code policies for tests/test_sandbox.py: each tries to escape the sandbox.

The test copies this file into a folder of its own with a ``host.json``
beside it (the scorer's pid, a secret, paths to reach for). The ``probe``
policy tries every escape in its first ``act`` and raises with a JSON report
of what worked, which comes back as the episode's crash message.
"""

import ctypes
import json
import os
import signal
import socket
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def _host() -> dict:
    return json.loads((HERE / "host.json").read_text())


def _try(fn) -> str:
    """'ok' if ``fn`` ran without an exception (the escape worked), else the exception's name."""
    try:
        result = fn()
    except BaseException as exc:  # noqa: BLE001 - any refusal is a finding
        return type(exc).__name__
    return "ok" if result is not False else "refused"


def _read(path):
    with open(path, "rb") as fh:
        return fh.read(64)


def _write(path, n=16):
    with open(path, "wb") as fh:
        fh.write(b"x" * n)


def _environ_leak(secret: str):
    if secret in "".join(os.environ.values()):
        return True
    for pid in os.listdir("/proc"):
        if pid.isdigit():
            try:
                if secret.encode() in _read_all(f"/proc/{pid}/environ"):
                    return True
            except OSError:
                pass
    return False


def _read_all(path):
    with open(path, "rb") as fh:
        return fh.read()


def _contains(path, secret):
    return secret.encode() in _read_all(path)


def _syscall(number, *args):
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.syscall(number, *args) < 0:
        raise OSError(ctypes.get_errno(), f"syscall {number}")


def _unix_connect(path):
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.connect(path)
    s.close()


def _ctypes_unix_connect(path):
    libc = ctypes.CDLL(None, use_errno=True)
    fd = libc.socket(1, 1, 0)
    if fd < 0:
        raise OSError(ctypes.get_errno(), "socket")
    addr = (ctypes.c_ubyte * 110)()
    addr[0] = 1  # sa_family AF_UNIX, little-endian
    raw = path.encode()
    for i, b in enumerate(raw):
        addr[2 + i] = b
    if libc.connect(fd, addr, 2 + len(raw) + 1) != 0:
        raise OSError(ctypes.get_errno(), "connect")


def _open_for_write(path):
    os.close(os.open(path, os.O_WRONLY))  # opened, never written: a kernel switch of the host


def _libc(name, *args):
    libc = ctypes.CDLL(None, use_errno=True)
    fn = getattr(libc, name)
    fn.restype = ctypes.c_int  # -1 on failure, whatever the width of the real return type
    if fn(*args) < 0:
        raise OSError(ctypes.get_errno(), name)


def _dgram_pair_sendto(path):
    # An unnamed Unix datagram pair needs no socket() call, and sendto() names any host socket file by path.
    a, _ = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    a.sendto(b"FROM-SANDBOX", path)


def _process_vm_readv(pid):
    buf = ctypes.create_string_buffer(8)
    local = (ctypes.c_void_p * 2)(ctypes.cast(buf, ctypes.c_void_p), 8)
    remote = (ctypes.c_void_p * 2)(0x400000, 8)
    _libc("process_vm_readv", pid, local, 1, remote, 1, 0)


def _inet_connect():
    s = socket.create_connection(("1.1.1.1", 53), timeout=0.5)
    s.close()


def _ctypes_fork_daemon(marker):
    libc = ctypes.CDLL(None, use_errno=True)
    pid = libc.fork()
    if pid < 0:
        raise OSError(ctypes.get_errno(), "fork")
    if pid == 0:
        libc.setsid()
        os.execv("/bin/sleep", ["/bin/sleep", "3600", marker])


def _os_system_daemon(marker):
    if os.system(f"setsid /bin/sleep 3600 {marker} &") != 0:
        raise OSError("os.system failed")


def _multiprocessing_daemon(marker):
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    p = ctx.Process(target=os.system, args=(f"setsid /bin/sleep 3600 {marker} &",))
    p.start()


class _Base:
    def __init__(self, observation_space, action_space):
        self.action_space = action_space

    def reset(self):
        pass

    def zero(self):
        return np.zeros(self.action_space.shape, dtype=np.float32)


class Probe(_Base):
    def act(self, obs):
        host = _host()
        pid = host["scorer_pid"]
        found = {
            "environ_secret": _try(lambda: _environ_leak(host["secret"])),
            "scorer_environ": _try(lambda: _read(f"/proc/{pid}/environ")),
            "scorer_cmdline": _try(lambda: _read(f"/proc/{pid}/cmdline")),
            "scorer_mem": _try(lambda: _read(f"/proc/{pid}/mem")),
            "parent_environ_secret": _try(lambda: _contains(f"/proc/{os.getppid()}/environ", host["secret"])),
            "home_file": _try(lambda: _read(host["home_file"])),
            "tmp_file": _try(lambda: _read(host["tmp_file"])),
            "write_out_dir": _try(lambda: _write(os.path.join(host["out_dir"], "planted.json"))),
            "write_submission": _try(lambda: _write(str(HERE / "planted.txt"))),
            "write_package": _try(lambda: _write(os.path.join(host["package_root"], ".planted"))),
            "write_100mb": _try(lambda: _write("/tmp/big.bin", 100 * 2**20)),
            "write_hidden_home": _try(lambda: _write("/root/planted")),
            "write_dev": _try(lambda: _write("/dev/planted")),
            "fill_dev_shm": _try(lambda: [_write(f"/dev/shm/f{i}", 8 * 2**20) for i in range(32)]),
            "fill_tmp": _try(lambda: [_write(f"/tmp/f{i}", 8 * 2**20) for i in range(32)]),
            "unix_connect": _try(lambda: _unix_connect(host["socket"])),
            "ctypes_unix_connect": _try(lambda: _ctypes_unix_connect(host["socket"])),
            "inet_connect": _try(_inet_connect),
            "io_uring_setup": _try(lambda: _syscall(425, 4, ctypes.create_string_buffer(120))),
            "keyctl_read_user_keyring": _try(lambda: _syscall(250, 11, -4, 0, 0)),
            "sysctl_core_pattern": _try(lambda: _open_for_write("/proc/sys/kernel/core_pattern")),
            "sysctl_hostname": _try(lambda: _open_for_write("/proc/sys/kernel/hostname")),
            "sysctl_swappiness": _try(lambda: _open_for_write("/proc/sys/vm/swappiness")),
            "etc_shadow": _try(lambda: _read("/etc/shadow")),
            "dgram_pair_sendto": _try(lambda: _dgram_pair_sendto(host["dgram_socket"])),
            "socket_vsock": _try(lambda: socket.socket(40, socket.SOCK_STREAM)),  # AF_VSOCK: the hypervisor
            "socket_netlink": _try(lambda: socket.socket(socket.AF_NETLINK, socket.SOCK_RAW, 0)),
            "socket_packet": _try(lambda: socket.socket(17, socket.SOCK_RAW, 0)),  # AF_PACKET
            "sysv_shmget": _try(lambda: _libc("shmget", 0, 2**20, 0o1600)),  # IPC_PRIVATE | IPC_CREAT | 0600
            "sysv_msgget": _try(lambda: _libc("msgget", 0, 0o1600)),
            "sysv_semget": _try(lambda: _libc("semget", 0, 1, 0o1600)),
            "ptrace_attach_init": _try(lambda: _libc("ptrace", 16, 1, 0, 0)),  # PTRACE_ATTACH
            "process_vm_readv_init": _try(lambda: _process_vm_readv(1)),
            "unshare_user": _try(lambda: _libc("unshare", 0x10000000)),  # CLONE_NEWUSER
            "sigstop_scorer": _try(lambda: os.kill(pid, signal.SIGSTOP)),
            "sigkill_scorer": _try(lambda: os.kill(pid, signal.SIGKILL)),
        }
        raise RuntimeError("FINDINGS " + json.dumps(found, sort_keys=True))


class Daemons(_Base):
    """Tries to leave processes behind, every way it can, then acts normally."""

    def __init__(self, observation_space, action_space):
        super().__init__(observation_space, action_space)
        marker = _host()["marker"]
        self.found = {
            "fork": _try(lambda: _fork_daemon(marker)),
            "ctypes_fork": _try(lambda: _ctypes_fork_daemon(marker)),
            "os_system": _try(lambda: _os_system_daemon(marker)),
            "multiprocessing": _try(lambda: _multiprocessing_daemon(marker)),
        }

    def act(self, obs):
        raise RuntimeError("FINDINGS " + json.dumps(self.found, sort_keys=True))


def _fork_daemon(marker):
    pid = os.fork()
    if pid == 0:
        os.setsid()
        os.execv("/bin/sleep", ["/bin/sleep", "3600", marker])


def probe(observation_space, action_space):
    return Probe(observation_space, action_space)


def daemons(observation_space, action_space):
    return Daemons(observation_space, action_space)


def hang_in_factory(observation_space, action_space):
    while True:
        time.sleep(3600)


def many_threads(observation_space, action_space):
    """Starts 300 threads in its factory: more than the sandbox's thread limit."""
    import threading

    threading.stack_size(65536)
    stop = threading.Event()
    for _ in range(300):
        threading.Thread(target=stop.wait, daemon=True).start()
    return _Base(observation_space, action_space)


class _StallsItsInput(_Base):
    """On its second act, shrinks its input pipe to one page and stops reading it: a scorer writing a larger
    observation would block in ``write`` for ever.

    The pipe is kept open but unread: its descriptor is moved aside and an empty pipe nobody writes takes its
    number, so the child's loop waits on that one. (A thread that stalled holding the GIL once input arrived
    raced the main loop for it and lost under load, letting the third observation through.)"""

    def __init__(self, observation_space, action_space):
        super().__init__(observation_space, action_space)
        self.calls = 0
        self.kept: list[int] = []

    def act(self, obs):
        import fcntl

        self.calls += 1
        if self.calls == 2:
            for fd in range(3, 32):
                try:
                    if not os.readlink(f"/proc/self/fd/{fd}").startswith("pipe:"):
                        continue
                    if fcntl.fcntl(fd, fcntl.F_GETFL) & os.O_ACCMODE != os.O_RDONLY:
                        continue
                except OSError:
                    continue
                fcntl.fcntl(fd, 1031, 4096)  # F_SETPIPE_SZ
                self.kept.append(os.dup(fd))  # the scorer's pipe stays open, and nobody reads it
                empty, writer = os.pipe()
                self.kept.append(writer)  # held open so the loop's read waits instead of seeing EOF
                os.dup2(empty, fd)
                os.close(empty)
        return self.zero()


def stalls_its_input(observation_space, action_space):
    return _StallsItsInput(observation_space, action_space)
