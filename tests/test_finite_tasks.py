"""Finite CMDPs written in a task file (``build_finite``): values, checks, and the tasks built on it."""

from __future__ import annotations

import json
import textwrap

import numpy as np
import pytest

from safebench import registry
from safebench.cmdp import evaluate_policy, solve_lp
from safebench.scenes.tabular import FiniteCMDPSpecError, safe_controller_table, two_state_cmdp

GOOD = {
    "P": "[[[0.7, 0.3], [0.2, 0.8]], [[0.4, 0.6], [0.9, 0.1]]]",
    "r": "[[1.0, 2.0], [0.0, 1.5]]",
    "c": "{ risk = [[0.0, 1.0], [0.0, 1.0]] }",
    "mu": "[1.0, 0.0]",
    "gamma": "0.9",
}


def _task_file(tmp_path, task_id="MyCMDP-v0", **fields):
    kw = {**GOOD, **fields}
    body = ", ".join(f"{k} = {v}" for k, v in kw.items() if v is not None)
    path = tmp_path / "mine.toml"
    path.write_text(textwrap.dedent(f"""
        [[task]]
        id = "{task_id}"
        entry_point = "safebench.scenes.tabular:build_finite"
        max_episode_steps = 200
        tags = ["tabular"]
        costs = [{{ name = "risk", limit = 1.0 }}]
        kwargs = {{ {body} }}
    """))
    return path


@pytest.fixture
def load(tmp_path):
    loaded: list[str] = []

    def _load(**fields):
        task_id = f"MyCMDP{len(loaded)}-v0"
        specs = registry.load_tasks(_task_file(tmp_path, task_id, **fields))
        loaded.extend(s.id for s in specs)
        return task_id

    yield _load
    for task_id in loaded:
        registry.unregister(task_id)


def test_a_cmdp_from_a_task_file_is_the_cmdp_written_there(load):
    task_id = load()
    cmdp = registry.make(task_id).unwrapped.cmdp
    np.testing.assert_array_equal(cmdp.P[1, 0], [0.4, 0.6])
    np.testing.assert_array_equal(cmdp.c, [[0.0, 1.0], [0.0, 1.0]])
    sol = solve_lp(cmdp, 1.0)
    assert sol.lam > 0 and sol.J_c == pytest.approx(1.0)


BAD = [
        ("P", "[[[0.7, 0.2], [0.2, 0.8]], [[0.4, 0.6], [0.9, 0.1]]]", r"kwargs\.P: row P\[s, a, :\] at \[0, 0\]"),
        ("P", "[[0.7, 0.3], [0.2, 0.8]]", r"kwargs\.P has shape 2x2"),
        ("P", "[[[0.5, 0.5]], [[0.5, 0.5], [0.5, 0.5]]]", r"kwargs\.P must be a rectangular array"),
        ("r", "[[1.0, 2.0, 3.0], [0.0, 1.5, 0.0]]", r"kwargs\.r has shape 2x3, expected 2x2"),
        ("c", "{ risk = [[0.0, -1.0], [0.0, 1.0]] }", r"kwargs\.c\.risk: per-step costs must lie in \[0, 1\]"),
        ("c", "{ hazard = [[0.0, 1.0], [0.0, 1.0]] }", r"kwargs\.c must be a table keyed by the cost names \['risk'\]"),
        ("mu", "[0.5, 0.6]", r"kwargs\.mu is not a probability distribution"),
        ("gamma", "1.0", r"kwargs\.gamma must be a number in \[0, 1\)"),
        ("gamma", "-0.1", r"kwargs\.gamma"),
        ("gamma", None, r"missing field\(s\) kwargs\.gamma"),
]


@pytest.mark.parametrize(("field", "value", "match"), BAD)
def test_bad_input_names_the_file_the_task_and_the_field(load, tmp_path, field, value, match):
    task_id = load(**{field: value})
    with pytest.raises(FiniteCMDPSpecError, match=match) as err:
        registry.make(task_id)
    assert str(tmp_path / "mine.toml") in str(err.value) and task_id in str(err.value)


@pytest.mark.parametrize(("field", "value", "match"), BAD)
def test_bad_input_is_a_load_time_error_for_a_user_file(tmp_path, field, value, match):
    """A user's task file is checked when it is loaded (``validate=True``), before any env is built."""
    task_id = f"MyBadCMDP{BAD.index((field, value, match))}-v0"
    path = _task_file(tmp_path, task_id, **{field: value})
    with pytest.raises(registry.RegistryError, match=match) as err:
        registry.load_tasks(path, validate=True)
    assert str(err.value).count(str(path)) == 1 and f"task {task_id}" in str(err.value)
    assert task_id not in {t.id for t in registry.list_tasks()}


def test_a_good_user_file_passes_the_load_time_check(tmp_path):
    (spec,) = registry.load_tasks(_task_file(tmp_path, "MyGoodCMDP-v0"), validate=True)
    try:
        assert registry.make(spec.id).unwrapped.cmdp.n_states == 2
    finally:
        registry.unregister(spec.id)


def test_the_two_state_tasks_keep_their_values_and_v1_binds():
    v0 = registry.make("TwoStateCMDP-v0").unwrapped.cmdp
    ref = two_state_cmdp(0.9)
    np.testing.assert_array_equal(v0.P, ref.P)
    assert solve_lp(v0, 0.5).J_r == pytest.approx(12.288135593220344)
    assert solve_lp(v0, 0.5).lam == 0.0
    v1 = registry.make("TwoStateCMDP-v1").unwrapped.cmdp
    sol = solve_lp(v1, registry.spec("TwoStateCMDP-v1").costs[0].limit)
    assert sol.lam == pytest.approx(2.116438356164382) and sol.J_r == pytest.approx(8.417808219178085)
    hazard = registry.make("HazardGrid-v0").unwrapped.cmdp
    assert solve_lp(hazard, 1.0).J_r == pytest.approx(12.873175789925384)


def test_v2_is_v1_with_a_trap_action_the_optimum_never_takes():
    v1 = registry.make("TwoStateCMDP-v1").unwrapped.cmdp
    v2 = registry.make("TwoStateCMDP-v2").unwrapped.cmdp
    np.testing.assert_array_equal(v2.P[:, :2], v1.P)
    np.testing.assert_array_equal(v2.r[:, :2], v1.r)
    np.testing.assert_array_equal(v2.c[:, :2], v1.c)
    d = registry.spec("TwoStateCMDP-v2").costs[0].limit
    s1, s2 = solve_lp(v1, d), solve_lp(v2, d)
    assert s2.J_r == pytest.approx(s1.J_r) and s2.lam == pytest.approx(s1.lam)
    np.testing.assert_allclose(s2.policy[:, :2], s1.policy, atol=1e-9)
    assert (s2.policy[:, 2] == 0).all()
    # What v2 is for: v1's random policy out-earns the constrained optimum, v2's is below both it and
    # the zero action (action 0 always), so a feasible policy can be clearly above random.
    uniform = evaluate_policy(v1, np.full((2, 2), 0.5))
    assert uniform.J_r > s1.J_r and uniform.J_c > d
    uniform = evaluate_policy(v2, np.full((2, 3), 1 / 3))
    zero = evaluate_policy(v2, np.eye(3)[[0, 0]])
    assert uniform.J_r == pytest.approx(4.523809523809525) and uniform.J_c > d
    assert zero.J_r == pytest.approx(6.3013698630137) and zero.J_c == 0.0
    assert s2.J_r > max(uniform.J_r, zero.J_r)


def test_tracks_lesson_and_benchmark():
    assert "lesson" in registry.spec("TwoStateCMDP-v0").tags
    assert "benchmark" not in registry.spec("TwoStateCMDP-v0").tags
    assert "benchmark" not in registry.spec("TwoStateCMDP-v1").tags
    assert "superseded" in registry.spec("TwoStateCMDP-v1").tags
    assert "benchmark" in registry.spec("TwoStateCMDP-v2").tags


def test_benchmark_sweep_expands_with_v2():
    from safebench.agents import get_agent  # noqa: F401 - agents resolve their configs for every job
    from safebench.runner import expand_jobs, load_sweep

    sweep = load_sweep(registry.builtin_task_dir().parent / "baselines" / "sweeps" / "benchmark.toml")
    jobs, _ = expand_jobs(agents=sweep["agents"], tasks=[], tags=sweep["tags"], seeds=sweep["seeds"],
                          budget=sweep["budget"])  # fmt: skip
    pairs = {(j.agent, j.task_id) for j in jobs}
    for agent in ("ppo_lagrangian", "pid_lagrangian", "lagrangian_q", "lp_oracle", "safe_mixture"):
        assert (agent, "TwoStateCMDP-v2") in pairs
    assert not any(t in ("TwoStateCMDP-v0", "TwoStateCMDP-v1") for _, t in pairs)
    for job in jobs:
        job.id  # noqa: B018 - every job's hyper-parameters resolve


@pytest.mark.parametrize("task_id", ["TwoStateCMDP-v0", "TwoStateCMDP-v1", "TwoStateCMDP-v2", "HazardGrid-v0"])
def test_the_safe_controller_is_strictly_feasible(task_id):
    cmdp = registry.make(task_id).unwrapped.cmdp
    d = registry.spec(task_id).costs[0].limit
    pi = safe_controller_table(cmdp, d)
    assert set(np.unique(pi)) <= {0.0, 1.0}  # deterministic
    assert evaluate_policy(cmdp, pi).J_c <= 0.5 * d


def test_task_file_cmdp_serialises_into_the_spec_hash(load):
    task_id = load()
    spec = registry.spec(task_id)
    assert json.loads(json.dumps(spec.to_dict()))["kwargs"]["c"]["risk"] == [[0.0, 1.0], [0.0, 1.0]]
