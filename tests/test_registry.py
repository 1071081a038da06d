"""Registry: ids, duplicates, TOML errors that name file and field, SAFEBENCH_TASK_PATH, hashing."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import textwrap

import pytest

import safebench
from safebench.registry import RegistryError, TaskSpec, parse_task_file, unregister

PENDULUM = "safebench.scenes.pendulum:build"


def _spec(task_id: str = "TmpTask-v0", **fields) -> TaskSpec:
    base = dict(
        id=task_id,
        entry_point=PENDULUM,
        max_episode_steps=50,
        control_freq=20.0,
        costs=({"name": "speed", "limit": 5.0}, {"name": "torque", "limit": 5.0}),
    )
    base.update(fields)
    return TaskSpec(**base)


def test_spec_is_frozen_and_hash_is_stable():
    s = safebench.spec("SafePendulum-v0")
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.max_episode_steps = 3
    with pytest.raises(TypeError):
        s.kwargs["max_speed"] = 1.0
    again = _spec("SafePendulum-v0", **{k: getattr(s, k) for k in ("max_episode_steps", "costs", "kwargs")})
    assert again.to_json() != s.to_json()  # tags, budgets differ: a different spec
    assert s.hash == TaskSpec(**{f.name: getattr(s, f.name) for f in dataclasses.fields(s)}).hash
    assert s.with_kwargs(max_speed=5.0).hash != s.hash
    assert s.to_json() == s.to_json() and len(s.hash) == 64


def test_hash_is_stable_across_processes():
    code = "import safebench; print(safebench.spec('SafePendulum-v0').hash)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == safebench.spec("SafePendulum-v0").hash


def test_register_make_and_duplicate():
    spec = safebench.register(_spec("TmpDuplicate-v0"))
    try:
        env = safebench.make("TmpDuplicate-v0", max_speed=3.0)
        assert env.unwrapped.task_spec.kwargs["max_speed"] == 3.0
        with pytest.raises(RegistryError, match="already registered"):
            safebench.register(_spec("TmpDuplicate-v0"))
        assert spec in safebench.list_tasks()
    finally:
        unregister("TmpDuplicate-v0")


def test_unknown_id_suggests_close_matches():
    with pytest.raises(RegistryError, match="Did you mean SafePendulum-v0"):
        safebench.spec("SafePendulm-v0")
    with pytest.raises(RegistryError, match="unknown task id"):
        safebench.make("NoSuchThing-v9")


@pytest.mark.parametrize(
    "bad_id",
    ["NoVersion", "Bad-vX", "bad id-v0", "-v0"],
)
def test_malformed_ids(bad_id):
    with pytest.raises(RegistryError, match="must look like"):
        _spec(bad_id)


def test_list_by_tag():
    tabular = {t.id for t in safebench.list_tasks("tabular")}
    assert {"TwoStateCMDP-v0", "HazardGrid-v0"} <= tabular
    assert "SafePendulum-v0" not in tabular
    assert all("benchmark" in t.tags for t in safebench.list_tasks("benchmark"))


def _write(tmp_path, body: str):
    f = tmp_path / "bad.toml"
    f.write_text(textwrap.dedent(body))
    return f


def test_toml_missing_field_names_file_and_field(tmp_path):
    f = _write(
        tmp_path,
        """
        [[task]]
        id = "Broken-v0"
        entry_point = "safebench.scenes.pendulum:build"
    """,
    )
    with pytest.raises(RegistryError) as exc:
        parse_task_file(f)
    assert str(f) in str(exc.value) and "max_episode_steps" in str(exc.value) and "Broken-v0" in str(exc.value)


def test_toml_mistyped_field_names_file_and_field(tmp_path):
    f = _write(
        tmp_path,
        """
        [[task]]
        id = "Broken-v0"
        entry_point = "safebench.scenes.pendulum:build"
        max_episode_steps = "long"
    """,
    )
    with pytest.raises(RegistryError, match=r"bad.toml.*'max_episode_steps' must be int, got str"):
        parse_task_file(f)
    f = _write(
        tmp_path,
        """
        [[task]]
        id = "Broken-v0"
        entry_point = "safebench.scenes.pendulum:build"
        max_episod_steps = 10
    """,
    )
    with pytest.raises(RegistryError, match=r"unknown field 'max_episod_steps' \(did you mean 'max_episode_steps'\?\)"):
        parse_task_file(f)


def test_toml_bad_cost_and_syntax(tmp_path):
    f = _write(
        tmp_path,
        """
        [[task]]
        id = "Broken-v0"
        entry_point = "safebench.scenes.pendulum:build"
        max_episode_steps = 10
        costs = [{ name = "speed", limit = -1.0 }]
    """,
    )
    with pytest.raises(RegistryError, match=r"bad.toml.*Broken-v0.*limit must be a number >= 0"):
        parse_task_file(f)
    f = _write(tmp_path, "[[task]\nid=")
    with pytest.raises(RegistryError, match=r"bad.toml: invalid TOML"):
        parse_task_file(f)


def test_toml_variants_and_extends(tmp_path):
    f = _write(
        tmp_path,
        """
        [[task]]
        id = "Var-v0"
        entry_point = "safebench.scenes.pendulum:build"
        max_episode_steps = 10
        costs = [{ name = "speed", limit = 1.0 }, { name = "torque", limit = 1.0 }]
        kwargs = { max_speed = 6.0 }
        [[task.variant]]
        suffix = "Tight"
        kwargs = { max_speed = 3.0 }

        [[task]]
        extends = "Var-v0"
        id = "Var-v1"
        max_episode_steps = 20
        [[task.variant]]
        suffix = "Long"
        max_episode_steps = 40
    """,
    )
    specs = {s.id: s for s in parse_task_file(f)}
    assert set(specs) == {"Var-v0", "Var-Tight-v0", "Var-v1", "Var-Long-v1"}
    assert specs["Var-Long-v1"].max_episode_steps == 40 and specs["Var-Long-v1"].kwargs["max_speed"] == 6.0
    assert specs["Var-Tight-v0"].kwargs["max_speed"] == 3.0
    assert specs["Var-v1"].max_episode_steps == 20 and specs["Var-v1"].kwargs["max_speed"] == 6.0


def test_task_path_environment_variable(tmp_path):
    (tmp_path / "mine.toml").write_text(
        textwrap.dedent("""
        [[task]]
        id = "user/FromPath-v0"
        entry_point = "safebench.scenes.pendulum:build"
        max_episode_steps = 15
        control_freq = 20.0
        costs = [{ name = "speed", limit = 1.0 }, { name = "torque", limit = 1.0 }]
    """)
    )
    code = textwrap.dedent("""
        import gymnasium, safebench
        env = safebench.make("user/FromPath-v0")
        env.reset(seed=0)
        g = gymnasium.make("safebench/user.FromPath-v0")
        print(safebench.spec("user/FromPath-v0").max_episode_steps, env.unwrapped.max_episode_steps)
    """)
    environ = {**os.environ, "SAFEBENCH_TASK_PATH": str(tmp_path)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=environ, check=True)
    assert out.stdout.split() == ["15", "15"]


@pytest.mark.slow
def test_builtin_tasks_found_after_a_non_editable_install(tmp_path):
    """Build the wheel, install it into a bare folder, and load the built-in tasks from there."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    wheels, target = tmp_path / "wheels", tmp_path / "site"
    subprocess.run(
        [sys.executable, "-m", "hatchling", "build", "-t", "wheel", "-d", str(wheels)],
        cwd=root,
        check=True,
        capture_output=True,
    )
    wheel = next(wheels.glob("safebench-*.whl"))
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-index", "--target", str(target), str(wheel)],
        check=True,
        capture_output=True,
    )
    code = (
        "import safebench, safebench.registry as r; "
        "print(r.builtin_task_dir()); print(len(safebench.list_tasks('tabular'))); "
        "from safebench.agents.common import baselines_dir; b = baselines_dir(); "
        "print(b); print((b / 'ppo_lagrangian.toml').is_file())"
    )
    # Run from an empty folder with only the installed copy on the path, not the source tree.
    out = subprocess.run(
        [sys.executable, "-c", code],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        check=True,
        env={**os.environ, "PYTHONPATH": str(target), "PYTHONSAFEPATH": "1"},
    ).stdout.split()
    assert out[0].startswith(str(target)) and out[0].endswith("_builtin_tasks")
    assert int(out[1]) >= 2
    assert out[2].startswith(str(target)) and out[2].endswith("_baselines") and out[3] == "True"


def test_entry_point_group_registers_tasks(tmp_path):
    """A third-party package adds tasks through the `safebench.tasks` entry-point group."""
    (tmp_path / "thirdparty_tasks.py").write_text(
        textwrap.dedent("""
            import safebench

            def register_all():
                safebench.register(
                    id="thirdparty/Swing-v0",
                    entry_point="safebench.scenes.pendulum:build",
                    max_episode_steps=12,
                    control_freq=20.0,
                    costs=[{"name": "speed", "limit": 2.0}, {"name": "torque", "limit": 2.0}],
                    tags=["thirdparty"],
                )
        """)
    )
    dist = tmp_path / "thirdparty_tasks-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: thirdparty-tasks\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text("[safebench.tasks]\nswing = thirdparty_tasks:register_all\n")
    code = "import safebench; print([t.id for t in safebench.list_tasks('thirdparty')])"
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        env={**os.environ, "PYTHONPATH": str(tmp_path)},
    )
    assert out.stdout.strip() == "['thirdparty/Swing-v0']"


def test_a_broken_user_task_folder_does_not_break_import(tmp_path):
    """A bad file on SAFEBENCH_TASK_PATH is reported by name and skipped; the rest still loads."""
    (tmp_path / "bad.toml").write_text("[[task]]\nid = 'Half-v0'\n")
    (tmp_path / "dup.toml").write_text(
        textwrap.dedent("""
            [[task]]
            id = "SafePendulum-v0"
            entry_point = "safebench.scenes.pendulum:build"
            max_episode_steps = 5
        """)
    )
    (tmp_path / "good.toml").write_text(
        textwrap.dedent("""
            [[task]]
            id = "user/Fine-v0"
            entry_point = "safebench.scenes.pendulum:build"
            max_episode_steps = 5
            control_freq = 20.0
            costs = [{ name = "speed", limit = 1.0 }, { name = "torque", limit = 1.0 }]
        """)
    )
    # The built-in tabular tasks still load beside the user folder: TwoStateCMDP-v0, -v1, -v2 and HazardGrid-v0.
    code = "import safebench; print(safebench.spec('user/Fine-v0').id, len(safebench.list_tasks('tabular')))"
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env={**os.environ, "SAFEBENCH_TASK_PATH": str(tmp_path)},
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["user/Fine-v0", "4"]
    assert "bad.toml" in out.stderr and "missing required field 'entry_point'" in out.stderr
    assert "dup.toml" in out.stderr and "already registered" in out.stderr
