"""Bad task files: each refused when it loads with one message, and none can break `import safebench`."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import gymnasium
import numpy as np
import pytest

import safebench
from safebench import registry
from safebench.env import InvalidActionError
from safebench.registry import RegistryError

GOOD = """
[[task]]
id = "{id}"
entry_point = "{entry_point}"
max_episode_steps = 10
{extra}
"""
TWO_STATE = "safebench.scenes.tabular:build_two_state"


def _file(folder: Path, name: str, id: str = "user/Probe-v0", entry_point: str = TWO_STATE, extra: str = "") -> Path:
    path = folder / name
    path.write_text(GOOD.format(id=id, entry_point=entry_point, extra=extra))
    return path


@pytest.fixture()
def clean_registry():
    before = set(registry._REGISTRY)
    yield
    for task_id in set(registry._REGISTRY) - before:
        registry.unregister(task_id)


BAD_FILES = {
    "unknown-module": ({"entry_point": "no_such_module_xyz:build"}, "cannot import entry point"),
    "unknown-attribute": ({"entry_point": "safebench.scenes.pendulum:no_such_builder"}, "cannot import entry point"),
    "os-system": ({"entry_point": "os:system"}, "standard library"),
    "not-a-function": ({"entry_point": "safebench.registry:GYM_NAMESPACE"}, "not a builder"),
    "unknown-kwarg": ({"extra": "kwargs = { gama = 0.9 }"}, "does not accept its kwargs"),
    "wrong-kwarg-type": ({"extra": 'kwargs = { gamma = "high" }'}, "must be float"),
    "infinite-limit": ({"extra": 'costs = [{ name = "constraint", limit = inf }]'}, "finite"),
    "infinite-control-freq": ({"extra": "control_freq = inf"}, "finite"),
    "infinite-wall-clock": ({"extra": "budgets = { smoke = { steps = 10, wall_clock_s = inf } }"}, "finite"),
    "nan-kwarg": ({"extra": "kwargs = { gamma = nan }"}, "non-finite"),
    "nested-kwargs": ({"extra": "kwargs = { gamma = " + "[" * 20 + "]" * 20 + " }"}, "nested deeper"),
    "reserved-namespace": ({"id": "safebench/SafePendulum-v0"}, "reserved"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_task_file_is_refused_at_load(tmp_path, clean_registry, case):
    fields, message = BAD_FILES[case]
    path = _file(tmp_path, f"{case}.toml", **fields)
    with pytest.raises(RegistryError, match=message) as info:
        registry.load_tasks(path, validate=True)
    assert path.name in str(info.value)
    assert "user/Probe-v0" not in registry._REGISTRY


def test_non_utf8_deep_and_device_files_are_refused(tmp_path):
    (tmp_path / "latin1.toml").write_bytes(b'[[task]]\nid = "caf\xe9-v0"\n')
    with pytest.raises(RegistryError, match="not UTF-8"):
        registry.parse_task_file(tmp_path / "latin1.toml")
    (tmp_path / "deep.toml").write_text("x = " + "[" * 100_000 + "]" * 100_000 + "\n")
    with pytest.raises(RegistryError, match="nested too deep"):
        registry.parse_task_file(tmp_path / "deep.toml")
    (tmp_path / "zero.toml").symlink_to("/dev/zero")
    with pytest.raises(RegistryError, match="character device"):
        registry.parse_task_file(tmp_path / "zero.toml")
    os.mkfifo(tmp_path / "fifo.toml")
    with pytest.raises(RegistryError, match="FIFO"):
        registry.parse_task_file(tmp_path / "fifo.toml")


def test_one_id_is_one_task_everywhere(tmp_path, clean_registry):
    one_cost = 'costs = [{ name = "constraint", limit = 0.5 }]'
    registry.load_tasks(_file(tmp_path, "a.toml", id="ns/Col-v0", extra=one_cost), validate=True)
    with pytest.raises(RegistryError, match="Gymnasium id 'safebench/ns.Col-v0' of task 'ns/Col-v0'"):
        registry.load_tasks(_file(tmp_path, "b.toml", id="ns.Col-v0"), validate=True)
    assert registry.spec("safebench/ns.Col-v0").id == "ns/Col-v0"
    env = gymnasium.make("safebench/ns.Col-v0")
    assert env.unwrapped.task_spec.id == "ns/Col-v0"
    env.close()


def test_a_file_registers_all_its_tasks_or_none(tmp_path, clean_registry):
    path = tmp_path / "half.toml"
    path.write_text(
        GOOD.format(id="user/First-v0", entry_point=TWO_STATE, extra="")
        + GOOD.format(id="SafePendulum-v0", entry_point=TWO_STATE, extra="")
    )
    with pytest.raises(RegistryError, match="already registered"):
        registry.load_tasks(path, validate=True)
    assert "user/First-v0" not in registry._REGISTRY


def test_built_in_builders_pass_the_validation():
    for task in registry.list_tasks():
        registry.validate_builder(task)


def test_bad_user_files_never_break_import_safebench(tmp_path):
    for case, (fields, _) in BAD_FILES.items():
        _file(tmp_path, f"{case}.toml", **fields)
    (tmp_path / "latin1.toml").write_bytes(b"\xff\xfe not utf-8")
    (tmp_path / "deep.toml").write_text("x = " + "[" * 100_000 + "]" * 100_000 + "\n")
    (tmp_path / "zero.toml").symlink_to("/dev/zero")
    _file(tmp_path, "zz-good.toml", id="user/Good-v0")
    script = textwrap.dedent(
        """
        import warnings
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            import safebench
            ids = [s.id for s in safebench.list_tasks()]
        skipped = [str(w.message) for w in caught if "skipped task file" in str(w.message)]
        print(len(skipped), "SafePendulum-v0" in ids, "user/Good-v0" in ids)
        """
    )
    env = dict(os.environ, SAFEBENCH_TASK_PATH=str(tmp_path))
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    n_skipped, builtin, good = out.stdout.split()
    assert int(n_skipped) == len(BAD_FILES) + 3  # one warning per bad file
    assert builtin == "True" and good == "True"


def test_complex_action_is_refused():
    env = safebench.make("SafePendulum-v0")
    env.reset(seed=0)
    with pytest.raises(InvalidActionError, match=r"complex.*\(1,\)"):
        env.step(np.array([0.1 + 0.5j]))
    with pytest.raises(InvalidActionError, match="complex"):
        env.step([0.1 + 0j])
    env.close()


def test_registry_module_imports_cleanly():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert registry.spec("SafePendulum-v0").id == "SafePendulum-v0"
