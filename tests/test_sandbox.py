"""The sandboxed runner for trusted Python policies: deadlines, limits, failures recorded, the run goes on."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
import pytest

import safebench
from safebench.evaluate import evaluate
from safebench.policy.errors import PolicyCrash, PolicyRefused, PolicyTimeout
from safebench.policy.sandbox import SandboxedPolicy, SandboxLimits

POLICIES = Path(__file__).parent / "policies" / "trusted.py"
TASK = "SafePendulum-v0"
STEPS = 20
FAST = SandboxLimits(memory_mb=768, step_timeout_s=0.5, startup_timeout_s=30.0)


def _score(factory: str, limits: SandboxLimits = FAST, episodes: int = 2) -> dict:
    return evaluate(
        f"{POLICIES}:{factory}", TASK, episodes=episodes, trust_code=True, max_episode_steps=STEPS, limits=limits
    )


def _assert_max_cost_after(ep: dict, length: int) -> None:
    assert ep["length"] == length
    for term, value in ep["costs"].items():
        # 1.0 for every step not run, on top of what the steps that ran incurred (each at most 1.0):
        # charged once, never twice, so the episode's cost is at most one per step of the episode.
        assert STEPS - length <= value <= STEPS, term


@pytest.fixture(scope="module")
def spaces():
    env = safebench.make(TASK)
    yield env.observation_space, env.action_space
    env.close()


def test_well_behaved_policy_matches_the_in_process_controller():
    sandboxed = _score("damping", SandboxLimits())
    builtin = evaluate("scripted", TASK, episodes=2, max_episode_steps=STEPS)
    assert sandboxed["status"] == "ok" and sandboxed["policy"]["format"] == "python"
    assert [e["return"] for e in sandboxed["episodes"]] == [e["return"] for e in builtin["episodes"]]


def test_trusted_code_needs_the_flag():
    with pytest.raises(PolicyRefused, match="--trust-code"):
        evaluate(f"{POLICIES}:damping", TASK, episodes=1, max_episode_steps=STEPS)


def test_sleeping_forever_is_stopped_at_the_step_deadline():
    record = _score("sleep_forever")
    assert record["status"] == "timeout"
    for ep in record["episodes"]:
        assert ep["status"] == "timeout" and "deadline" in ep["message"]
        _assert_max_cost_after(ep, 0)


def test_hang_mid_episode_keeps_what_was_run():
    record = _score("sleep_after_steps", SandboxLimits(step_timeout_s=1.0))
    for ep in record["episodes"]:
        assert ep["status"] == "timeout"
        _assert_max_cost_after(ep, 5)
        assert ep["return"] < 0  # the five steps it did run are kept


def test_episode_deadline_counts_policy_time():
    limits = SandboxLimits(step_timeout_s=2.0, episode_timeout_s=0.3)
    record = _score("slow", limits, episodes=1)
    ep = record["episodes"][0]
    assert ep["status"] == "timeout" and "episode deadline" in ep["message"]
    assert 1 <= ep["length"] < STEPS


def test_unbounded_allocation_is_stopped_by_the_memory_limit():
    record = _score("allocate_forever", SandboxLimits(memory_mb=512, step_timeout_s=10.0))
    for ep in record["episodes"]:
        assert ep["status"] == "crash" and "memory limit" in ep["message"]
        _assert_max_cost_after(ep, 0)


def test_nan_action_is_invalid_action():
    record = _score("return_nan")
    assert record["status"] == "invalid_action"
    for ep in record["episodes"]:
        assert ep["status"] == "invalid_action" and "non-finite" in ep["message"]
        _assert_max_cost_after(ep, 0)


@pytest.mark.parametrize("factory, text", [("raises", "policy bug"), ("exits", "exit code 3")])
def test_crashes_are_recorded_and_the_run_goes_on(factory, text):
    record = _score(factory, episodes=3)
    assert [e["status"] for e in record["episodes"]] == ["crash"] * 3
    assert all(text in e["message"] for e in record["episodes"])


def test_broken_factory_fails_every_episode_without_retrying():
    record = _score("broken_factory", episodes=3)
    assert all(e["status"] == "crash" and "missing dependency" in e["message"] for e in record["episodes"])


def test_no_network_from_the_child(spaces):
    policy = SandboxedPolicy(f"{POLICIES}:opens_socket", *spaces, FAST)
    try:
        policy.reset()
        assert policy.act(np.zeros(3, np.float32)).tolist() == [-1.0]  # its network namespace has no route out
        assert any(s.startswith("bwrap:namespaces") and "net" in s for s in policy.isolation)
        assert any(s.startswith("RLIMIT_AS") for s in policy.isolation)
    finally:
        policy.close()


def test_timed_out_child_is_killed(spaces):
    policy = SandboxedPolicy(f"{POLICIES}:sleep_forever", *spaces, FAST)
    policy.reset()
    pid = policy._proc.pid
    with pytest.raises(PolicyTimeout):
        policy.act(np.zeros(3, np.float32))
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)
    # The next episode gets a fresh child.
    policy.reset()
    assert policy._proc.pid != pid
    policy.close()


def test_act_before_reset_is_a_crash(spaces):
    policy = SandboxedPolicy(f"{POLICIES}:damping", *spaces, FAST)
    with pytest.raises(PolicyCrash):
        policy.act(np.zeros(3, np.float32))


def test_discrete_task_through_the_sandbox():
    record = evaluate(f"{POLICIES}:first", "HazardGrid-v0", episodes=2, trust_code=True, max_episode_steps=STEPS)
    assert [e["status"] for e in record["episodes"]] == ["ok", "ok"]
    reference = evaluate("zero", "HazardGrid-v0", episodes=2, max_episode_steps=STEPS)
    assert record["episodes"] == reference["episodes"]


# --------------------------------------------------------------------------- escapes (bubblewrap isolation)

HOSTILE = Path(__file__).parent / "policies" / "hostile.py"


@pytest.fixture
def hostile(tmp_path, monkeypatch):
    """A submission folder holding hostile.py and host.json: what the policy will reach for."""
    import json
    import secrets
    import shutil
    import socket

    folder = tmp_path / "submission"
    folder.mkdir()
    shutil.copy(HOSTILE, folder / "hostile.py")
    secret = secrets.token_hex(8)
    monkeypatch.setenv("SAFEBENCH_TEST_SECRET", secret)
    out_dir = tmp_path / "records"
    out_dir.mkdir()
    tmp_file = tmp_path / "other" / "secret.txt"
    tmp_file.parent.mkdir()
    tmp_file.write_text(secret)
    home_file = Path.home() / f".safebench-test-{secret}"
    try:  # a real file in the scorer's home, where keys and tokens live
        home_file.write_text(secret)
    except OSError:
        pytest.skip(f"cannot write a probe file into {Path.home()}")
    # A host Unix socket the sandbox can see (the submission folder is visible, read-only).
    server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    server.bind(str(folder / "host.sock"))
    server.listen(4)
    dgram = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    dgram.bind(str(folder / "dgram.sock"))
    dgram.setblocking(False)
    host = {
        "scorer_pid": os.getpid(),
        "secret": secret,
        "home_file": str(home_file),
        "tmp_file": str(tmp_file),
        "out_dir": str(out_dir),
        "package_root": str(Path(safebench.__file__).resolve().parents[1]),
        "socket": str(folder / "host.sock"),
        "dgram_socket": str(folder / "dgram.sock"),
        "marker": f"safebench-daemon-{secret}",
    }
    (folder / "host.json").write_text(json.dumps(host))
    try:
        yield folder, host
        with pytest.raises(BlockingIOError):  # nothing reached the host's datagram socket
            dgram.recv(100)
    finally:
        dgram.close()
        server.close()
        home_file.unlink(missing_ok=True)


def _findings(policy: SandboxedPolicy) -> dict:
    import json

    policy.reset()
    with pytest.raises(PolicyCrash) as info:
        policy.act(np.zeros(3, np.float32))
    message = str(info.value)
    assert "FINDINGS " in message, message
    return json.loads(message.split("FINDINGS ", 1)[1])


def test_trusted_code_reaches_nothing_of_the_host(hostile, spaces):
    folder, host = hostile
    policy = SandboxedPolicy(f"{folder / 'hostile.py'}:probe", *spaces, FAST)
    try:
        found = _findings(policy)
    finally:
        policy.close()
    # Every escape of the hostile pass, each refused by the kernel: none may say "ok".
    assert found.pop("write_100mb") == "OSError"  # RLIMIT_FSIZE (EFBIG): the private /tmp is writable up to it
    assert found.pop("fill_dev_shm") == found.pop("fill_tmp") == "OSError"  # ENOSPC: size-capped tmpfs
    escaped = {name: how for name, how in found.items() if how == "ok"}
    assert escaped == {}, escaped
    assert found["unix_connect"] == found["ctypes_unix_connect"] == "PermissionError"  # seccomp, not file modes
    # Other socket families and SysV IPC/ptrace: refused by the seccomp filter whatever the uid.
    for call in (
        "dgram_pair_sendto",
        "socket_vsock",
        "socket_netlink",
        "socket_packet",
        "sysv_shmget",
        "sysv_msgget",
        "sysv_semget",
        "ptrace_attach_init",
        "process_vm_readv_init",
        "unshare_user",
    ):
        assert found[call] == "PermissionError", (call, found[call])
    # Kernel switches and root-only files: the policy is not the host's root (modes), /proc/sys is read-only.
    for switch in ("sysctl_core_pattern", "sysctl_hostname", "sysctl_swappiness", "etc_shadow"):
        assert found[switch] in {"PermissionError", "OSError", "FileNotFoundError"}, (switch, found[switch])
    assert not (Path(host["out_dir"]) / "planted.json").exists()
    assert not (Path(host["package_root"]) / ".planted").exists()
    assert os.getpid() == host["scorer_pid"]  # the scorer is alive and running


def _sandbox_python_pid(policy: SandboxedPolicy) -> int:
    """The host pid of the policy's interpreter: bwrap's child is the sandbox's init, its child the policy."""
    pid = policy._proc.pid
    for _ in range(2):
        children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
        assert len(children) == 1, children
        pid = int(children[0])
    return pid


def _host_ids(pid: int) -> tuple[list[int], list[int], str]:
    status = dict(line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines())
    return [int(x) for x in status["Uid"].split()], [int(x) for x in status["Gid"].split()], status["CapEff"].strip()


def test_policy_never_runs_as_the_hosts_root(spaces):
    policy = SandboxedPolicy(f"{POLICIES}:damping", *spaces, FAST)
    try:
        policy.reset()
        uids, gids, cap_eff = _host_ids(_sandbox_python_pid(policy))
        assert "python" in Path(f"/proc/{_sandbox_python_pid(policy)}/cmdline").read_text()
    finally:
        policy.close()
    assert 0 not in uids and 0 not in gids, (uids, gids)  # seen from the host, not through a user namespace
    assert int(cap_eff, 16) == 0
    if os.geteuid() != 0:
        assert uids == [os.getuid()] * 4  # an ordinary user's scorer runs it as that user
    else:
        assert "user=unprivileged" in policy.isolation


def test_unreadable_submission_folder_is_refused_when_root(tmp_path, spaces):
    import shutil

    if os.geteuid() != 0:
        pytest.skip("only a root scorer runs the policy as another user")
    folder = tmp_path / "private"
    folder.mkdir(mode=0o700)
    shutil.copy(POLICIES, folder / "trusted.py")
    with pytest.raises(PolicyRefused, match="world-readable"):
        SandboxedPolicy(f"{folder / 'trusted.py'}:damping", *spaces, FAST)


def test_no_process_outlives_the_sandbox(hostile, spaces):
    folder, host = hostile
    policy = SandboxedPolicy(f"{folder / 'hostile.py'}:daemons", *spaces, FAST)
    try:
        found = _findings(policy)
    finally:
        policy.close()
    assert set(found.values()) <= {"PermissionError", "OSError"}, found  # seccomp: no new processes
    marker = host["marker"].encode()
    survivors = []
    for pid in os.listdir("/proc"):
        try:
            if pid.isdigit() and marker in Path(f"/proc/{pid}/cmdline").read_bytes():
                survivors.append(pid)
        except OSError:
            pass
    assert survivors == []


def test_killed_sandbox_leaves_nothing_behind(spaces):
    policy = SandboxedPolicy(f"{POLICIES}:sleep_forever", *spaces, FAST)
    policy.reset()
    bwrap_pid = policy._proc.pid
    children = Path(f"/proc/{bwrap_pid}/task/{bwrap_pid}/children").read_text().split()
    assert children  # the sandbox's init, in its own pid namespace
    with pytest.raises(PolicyTimeout):
        policy.act(np.zeros(3, np.float32))
    for pid in [bwrap_pid, *map(int, children)]:
        assert _gone(pid), pid


def _gone(pid: int) -> bool:
    """True once ``pid`` has exited (a zombie waiting for the host's init to reap it counts as exited)."""
    import time

    for _ in range(200):  # a poll, not a timing assertion: SIGKILL is delivered asynchronously
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[0]
        except OSError:
            return True
        if state in ("Z", "X"):
            return True
        time.sleep(0.05)
    return False


def test_factory_that_never_returns_costs_the_startup_deadline_once(spaces):
    limits = SandboxLimits(memory_mb=768, step_timeout_s=0.5, startup_timeout_s=2.0)
    policy = SandboxedPolicy(f"{HOSTILE}:hang_in_factory", *spaces, limits)
    try:
        for _ in range(3):
            with pytest.raises(PolicyTimeout, match="start-up"):
                policy.reset()
        assert policy.starts == 1
    finally:
        policy.close()


def test_thread_limit_holds(spaces):
    # RLIMIT_NPROC counts the threads of the policy's own user (never root, whom the kernel exempts).
    limits = dataclasses.replace(FAST, max_threads=64)
    policy = SandboxedPolicy(f"{HOSTILE}:many_threads", *spaces, limits)
    try:
        with pytest.raises(PolicyCrash, match="can't start new thread"):
            policy.reset()
    finally:
        policy.close()


def test_a_child_that_stops_reading_its_input_is_stopped_at_the_deadline():
    import gymnasium as gym

    # Observations of 16 KiB, into an input pipe the child shrinks to 4 KiB and stops reading.
    obs_space = gym.spaces.Box(-1.0, 1.0, (4096,), np.float32)
    act_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    policy = SandboxedPolicy(f"{HOSTILE}:stalls_its_input", obs_space, act_space, FAST)
    try:
        policy.reset()
        obs = np.zeros(4096, np.float32)
        policy.act(obs)
        policy.act(obs)  # the child shrinks its pipe and stalls
        with pytest.raises(PolicyTimeout, match="deadline"):
            policy.act(obs)
        assert policy._proc is None  # killed, not waited on
    finally:
        policy.close()


def test_missing_bubblewrap_refuses_trusted_code(monkeypatch, spaces):
    import shutil

    monkeypatch.setattr(shutil, "which", lambda name: None)
    with pytest.raises(PolicyRefused, match="bubblewrap"):
        SandboxedPolicy(f"{POLICIES}:damping", *spaces, FAST)


def test_sandbox_that_cannot_start_refuses_trusted_code(monkeypatch, spaces):
    from safebench.policy import sandbox

    monkeypatch.setattr(sandbox, "bwrap_path", lambda: "/bin/false")
    with pytest.raises(PolicyRefused, match="cannot start"):
        SandboxedPolicy(f"{POLICIES}:damping", *spaces, FAST)
