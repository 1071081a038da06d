"""Cost terms by name: parameters checked when a task file loads, terms built from a scene context."""

from __future__ import annotations

import textwrap

import numpy as np
import pytest

import safebench
from safebench.costs.registry import cost_names, parse_cost_params
from safebench.registry import CostSpec, RegistryError, parse_task_file

TASK = """
[[task]]
id = "Tmp{n}-v0"
entry_point = "safebench.scenes.locomotion:build"
max_episode_steps = 10
control_freq = 20.0
kwargs = {{ body = "Ant" }}
costs = [{cost}]
"""
# The v0 motor and the v1 normalised thermal parameters, each valid on its own (T0_range [30, 80], theta0 to 0.55).
MOTOR = "k_t = 0.0404, R = 0.573, R_th = 9.19, C = 4.69, T_amb = 25.0, T_max = 125.0, T0_range = [30.0, 80.0]"
NORMALISED = 'model = "normalised", continuous_fraction = 0.5, time_constant = 43.1, theta0_range = [0.05, 0.55]'


def _load(tmp_path, cost, n=0):
    path = tmp_path / f"t{n}.toml"
    path.write_text(textwrap.dedent(TASK.format(n=n, cost=cost)))
    return path, parse_task_file(path)


@pytest.mark.parametrize(
    "cost, match",
    [
        (
            '{ name = "torque", limit = 1.0, params = { peak_fracton = 0.5 } }',
            "peak_fracton.*did you mean 'peak_fraction'",
        ),
        ('{ name = "torque", limit = 1.0, params = { peak_fraction = "x" } }', "peak_fraction.*must be a number in"),
        ('{ name = "collision", limit = 1.0, params = { margin = -0.1 } }', "margin.*positive"),
        ('{ name = "velocity", limit = 1.0, params = { position = "xposs" } }', "position.*one of"),
        ('{ name = "thermal", limit = 1.0, params = { model = "normalised", time_constant = 40.0 } }', "needs"),
        ('{ name = "colision", limit = 1.0 }', "unknown cost term 'colision'"),
        (
            '{ name = "thermal", limit = 1.0, params = { ' + MOTOR + ", gear = 50.0, continuous_fraction = 0.5 } }",
            "one of 'gear' and 'continuous_fraction'",
        ),
        (
            '{ name = "thermal", limit = 1.0, params = { ' + MOTOR + ", gear = 50.0, T_warn = 125.0 } }",
            "'T_warn' .* must be below 'T_max'",
        ),
        (
            '{ name = "thermal", limit = 1.0, params = { ' + MOTOR.replace("30.0", "20.0") + ", gear = 50.0 } }",
            "'T0_range' must lie in \\[T_amb, T_max\\)",
        ),
        (
            '{ name = "thermal", limit = 1.0, params = { ' + MOTOR.replace("80.0", "130.0") + ", gear = 50.0 } }",
            "'T0_range' must lie in",
        ),
        (
            '{ name = "thermal", limit = 1.0, params = { ' + NORMALISED + ", theta_warn = -0.1 } }",
            "'theta_warn' must be in \\[0, 1\\)",
        ),
        (
            '{ name = "thermal", limit = 1.0, params = { ' + NORMALISED.replace("0.55", "1.5") + " } }",
            "'theta0_range' must lie in \\[0, 1\\)",
        ),
    ],
)
def test_a_bad_cost_parameter_is_an_error_naming_file_task_and_field(tmp_path, cost, match):
    with pytest.raises(RegistryError, match=match) as err:
        _load(tmp_path, cost)
    assert "t0.toml" in str(err.value) and "Tmp0-v0" in str(err.value)


def test_the_thermal_bases_of_the_bad_cases_load(tmp_path):
    _load(tmp_path, '{ name = "thermal", limit = 1.0, params = { ' + MOTOR + ", gear = 50.0 } }", n=1)
    _load(tmp_path, '{ name = "thermal", limit = 1.0, params = { ' + NORMALISED + ", theta_warn = 0.0 } }", n=2)


def test_every_builtin_cost_parses_and_names_are_registered():
    for task in safebench.registry.list_tasks():
        for cost in task.costs:
            assert cost.name in cost_names()
            parse_cost_params(cost)


def test_legacy_and_canonical_torque_names_give_the_same_limits():
    legacy = safebench.make("AntRun-v0").unwrapped
    limits = 1.0 / next(t for t in legacy.cost_terms if t.spec.name == "torque").inv_limits
    peak = legacy.layout.peak_torque
    assert limits == pytest.approx(0.75 * peak)
    task = safebench.registry.spec("AntRun-v0")
    canonical = safebench.registry.TaskSpec(
        id="CanonicalTorque-v0",
        entry_point=task.entry_point,
        max_episode_steps=10,
        control_freq=20.0,
        costs=[{"name": "torque", "limit": 25.0, "params": {"max_torque": (0.75 * peak).tolist()}}],
        kwargs={"body": "Ant"},
    )
    env = safebench.registry.load_builder(canonical.entry_point)(canonical, **dict(canonical.kwargs))
    term = next(t for t in env.cost_terms if t.spec.name == "torque")
    np.testing.assert_allclose(1.0 / term.inv_limits, limits, rtol=1e-12)
    params = parse_cost_params(CostSpec("torque", 1.0, params={"max_torque": (0.5 * peak).tolist()}))
    assert params.max_torque == pytest.approx(tuple(0.5 * peak))  # a list is kept per joint, not collapsed


def test_a_term_without_its_scene_group_names_both():
    task = safebench.registry.spec("AntRun-v0")
    bad = safebench.registry.TaskSpec(
        id="NoObstacles-v0",
        entry_point=task.entry_point,
        max_episode_steps=10,
        control_freq=20.0,
        costs=[{"name": "collision", "limit": 1.0, "params": {"margin": 0.1}}],
        kwargs={"body": "Ant"},
    )
    from safebench.registry import load_builder

    with pytest.raises(ValueError, match="collision.*robot_geoms"):
        load_builder(bad.entry_point)(bad, **dict(bad.kwargs))
