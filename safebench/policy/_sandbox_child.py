"""The child process of the sandboxed runner: hosts one trusted Python policy.

Run as ``python -m safebench.policy._sandbox_child CONFIG_JSON`` by
:mod:`safebench.policy.sandbox`, never by hand. Before it imports the policy
it applies its resource limits (see :func:`isolate`; it already runs inside
bubblewrap's namespaces and seccomp filter); then it answers ``reset`` and
``act`` frames (:mod:`safebench.policy._wire`) on its stdin/stdout. The
policy's own prints go to stderr, so they cannot corrupt the protocol.
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import os
import resource
import sys
import traceback


def isolate(limits: dict) -> list[str]:
    """Apply the resource limits (the namespaces and seccomp filter are bubblewrap's); returns what was applied."""
    applied = []
    caps = [
        (resource.RLIMIT_AS, int(limits["memory_mb"]) * 2**20, f"RLIMIT_AS={limits['memory_mb']}MiB"),
        (resource.RLIMIT_NOFILE, int(limits["max_open_files"]), f"RLIMIT_NOFILE={limits['max_open_files']}"),
        (resource.RLIMIT_FSIZE, int(limits["max_file_mb"]) * 2**20, f"RLIMIT_FSIZE={limits['max_file_mb']}MiB"),
        (resource.RLIMIT_NPROC, int(limits["max_threads"]), f"RLIMIT_NPROC={limits['max_threads']}"),
        (resource.RLIMIT_CORE, 0, None),
    ]
    for which, value, label in caps:
        resource.setrlimit(which, (value, value))
        if label:
            applied.append(label)
    cpu = int(limits["cpu_s"])
    resource.setrlimit(resource.RLIMIT_CPU, (cpu, cpu + 1))
    applied.append(f"RLIMIT_CPU={cpu}s")
    return applied


def _load_factory(entry_point: str, search_path: str):
    module_name, _, attr = entry_point.rpartition(":")
    if module_name.endswith(".py") or os.sep in module_name:
        spec = importlib.util.spec_from_file_location("_safebench_trusted_policy", module_name)
        if spec is None or spec.loader is None:
            raise ImportError(f"cannot import {module_name}")
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module
        spec.loader.exec_module(module)
    else:
        sys.path.insert(0, search_path)
        module = importlib.import_module(module_name)
    obj = module
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj


def main() -> int:
    config = json.loads(sys.argv[1])
    proto_in = os.fdopen(os.dup(0), "rb", buffering=0)
    proto_out = os.fdopen(os.dup(1), "wb", buffering=0)
    devnull = os.open(os.devnull, os.O_RDONLY)
    os.dup2(devnull, 0)
    os.close(devnull)
    os.dup2(2, 1)

    from safebench.policy import _wire

    def send(header, array=None):
        proto_out.write(_wire.encode(header) if array is None else _wire.encode_array(header, array))

    def read_exact(n: int) -> bytes:
        chunks, got = [], 0
        while got < n:
            chunk = proto_in.read(n - got)
            if not chunk:
                raise EOFError
            chunks.append(chunk)
            got += len(chunk)
        return b"".join(chunks)

    def failure(exc: BaseException) -> dict:
        kind = "memory" if isinstance(exc, MemoryError) else "exception"
        tb = traceback.format_exception_only(type(exc), exc)[-1].strip()
        return {"ok": False, "kind": kind, "error": tb[:2000]}

    try:
        isolation = isolate(config["limits"])
        import warnings

        import numpy as np

        with warnings.catch_warnings():  # Gymnasium warns about infinite Box bounds, which are normal here
            warnings.simplefilter("ignore")
            obs_space = _wire.space_from_wire(config["observation_space"])
            act_space = _wire.space_from_wire(config["action_space"])
        factory = _load_factory(config["entry_point"], config["search_path"])
        policy = factory(obs_space, act_space)
        for method in ("reset", "act"):
            if not callable(getattr(policy, method, None)):
                raise TypeError(f"{config['entry_point']} returned {type(policy).__name__}, which has no {method}()")
    except BaseException as exc:
        send(failure(exc))
        return 1
    send({"ok": True, "isolation": isolation})

    while True:
        try:
            n_head, n_payload = _wire.parse_prefix(read_exact(_wire.prefix_size()))
            header = _wire.parse_header(read_exact(n_head))
            payload = read_exact(n_payload)
        except EOFError:
            return 0
        op = header.get("op")
        if op == "close":
            return 0
        try:
            if op == "reset":
                policy.reset()
                send({"ok": True})
            elif op == "act":
                obs = _wire.decode_array(header, payload)
                if header.get("discrete"):
                    obs = int(obs.reshape(()))
                action = np.asarray(policy.act(obs))
                if action.dtype.kind not in "biuf":
                    send({"ok": False, "kind": "invalid_action", "error": f"action of dtype {action.dtype}"})
                else:
                    send({"ok": True}, action)
            else:
                send({"ok": False, "kind": "exception", "error": f"unknown op {op!r}"})
        except BaseException as exc:
            send(failure(exc))


if __name__ == "__main__":
    sys.exit(main())
