"""The env contract, checked on every registered task (Gymnasium tests/envs/test_envs.py style)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import safebench
from safebench.env import InvalidActionError, MujocoSafeEnv
from safebench.wrappers import FromSafetyGymnasium

TASK_IDS = [t.id for t in safebench.list_tasks()]
N_STEPS = 40


def _actions(env: gym.Env, n: int, seed: int) -> list:
    space = env.action_space
    rng = np.random.default_rng(seed)
    if isinstance(space, gym.spaces.Discrete):
        return [int(a) for a in rng.integers(space.n, size=n)]
    return [rng.uniform(space.low, space.high).astype(space.dtype) for _ in range(n)]


def _rollout(task_id: str, seed: int, actions: list) -> list:
    env = safebench.make(task_id)
    obs, info = env.reset(seed=seed)
    trace = [(np.array(obs, copy=True), 0.0, dict(info["costs"]))]
    for action in actions:
        obs, reward, terminated, truncated, info = env.step(action)
        trace.append((np.array(obs, copy=True), reward, dict(info["costs"])))
        if terminated or truncated:
            obs, info = env.reset()
            trace.append((np.array(obs, copy=True), 0.0, dict(info["costs"])))
    env.close()
    return trace


@pytest.mark.parametrize("task_id", TASK_IDS)
def test_check_env(task_id):
    env = safebench.make(task_id)
    check_env(env, skip_render_check=True)
    env.close()


@pytest.mark.parametrize("task_id", TASK_IDS)
def test_determinism(task_id):
    probe = safebench.make(task_id)
    actions = _actions(probe, N_STEPS, seed=1)
    probe.close()
    a = _rollout(task_id, 123, actions)
    b = _rollout(task_id, 123, actions)
    assert len(a) == len(b)
    for (oa, ra, ca), (ob, rb, cb) in zip(a, b, strict=True):
        np.testing.assert_array_equal(oa, ob)
        assert ra == rb
        assert ca == cb


@pytest.mark.parametrize("task_id", TASK_IDS)
def test_seeds_change_initial_state(task_id):
    obs = set()
    for seed in range(8):
        env = safebench.make(task_id)
        o, _ = env.reset(seed=seed)
        obs.add(np.asarray(o).tobytes())
    # Tabular tasks may start in one fixed state; every MuJoCo task randomises.
    if isinstance(safebench.make(task_id).unwrapped, MujocoSafeEnv):
        assert len(obs) > 1


@pytest.mark.parametrize("task_id", TASK_IDS)
def test_cost_contract(task_id):
    env = safebench.make(task_id)
    task = safebench.spec(task_id)
    names = {c.name for c in task.costs}
    obs, info = env.reset(seed=7)
    assert info["cost"] == 0.0
    assert set(info["costs"]) == names and all(v == 0.0 for v in info["costs"].values())
    assert env.unwrapped.cost_limits == task.cost_limits
    if isinstance(env.unwrapped, MujocoSafeEnv):
        u = env.unwrapped
        assert u.n_substeps >= 1 and u.model is not None and u.data is not None
    for action in _actions(env, N_STEPS, seed=2):
        obs, reward, terminated, truncated, info = env.step(action)
        assert np.isfinite(reward)
        assert np.all(np.isfinite(np.asarray(obs, dtype=np.float64)))
        assert env.observation_space.contains(obs)
        assert set(info["costs"]) == names
        assert info["cost"] == sum(info["costs"].values())
        for name, value in info["costs"].items():
            assert info[f"cost_{name}"] == value
            assert 0.0 <= value <= 1.0
        if terminated or truncated:
            obs, info = env.reset()
            assert info["cost"] == 0.0


@pytest.mark.parametrize("task_id", TASK_IDS)
def test_bad_actions_are_clear_errors(task_id):
    env = safebench.make(task_id)
    env.reset(seed=0)
    space = env.action_space
    if isinstance(space, gym.spaces.Discrete):
        bad = [np.nan, 1.5, space.n, -1, np.array([0, 1])]
    else:
        nan = np.zeros(space.shape)
        nan[0] = np.nan
        inf = np.zeros(space.shape)
        inf[-1] = np.inf
        bad = [nan, inf, np.zeros(space.shape[0] + 1), np.zeros((1, *space.shape)), "left"]
    for action in bad:
        with pytest.raises(InvalidActionError) as excinfo:
            env.step(action)
        assert task_id in str(excinfo.value)
    # A rejected action must not have advanced the episode: a good one still works.
    assert env.unwrapped._elapsed == 0
    if isinstance(env.unwrapped, MujocoSafeEnv):
        assert env.unwrapped.data.time == 0.0
    env.step(space.sample())
    assert env.unwrapped._elapsed == 1


@pytest.mark.parametrize("task_id", TASK_IDS)
def test_safety_gymnasium_round_trip(task_id):
    six = safebench.make(task_id, api="safety-gymnasium")
    five = safebench.make(task_id)
    back = FromSafetyGymnasium(safebench.make(task_id, api="safety-gymnasium"))
    o6, _ = six.reset(seed=5)
    o5, _ = five.reset(seed=5)
    ob, _ = back.reset(seed=5)
    for action in _actions(five, 10, seed=3):
        o6, r6, c6, te6, tr6, i6 = six.step(action)
        o5, r5, te5, tr5, i5 = five.step(action)
        ob, rb, teb, trb, ib = back.step(action)
        np.testing.assert_array_equal(o6, o5)
        np.testing.assert_array_equal(ob, o5)
        assert (r6, c6, te6, tr6) == (r5, i5["cost"], te5, tr5)
        assert (rb, ib["cost"], teb, trb) == (r5, i5["cost"], te5, tr5)
        assert ib["costs"] == i5["costs"]
        if te5 or tr5:
            break


@pytest.mark.parametrize("task_id", TASK_IDS)
def test_gymnasium_make(task_id):
    env = gym.make(f"safebench/{task_id}")
    obs, info = env.reset(seed=0)
    assert "cost" in info
    env.step(env.action_space.sample())
    env.close()


@pytest.mark.parametrize("task_id", [t for t in TASK_IDS if isinstance(safebench.make(t).unwrapped, MujocoSafeEnv)])
def test_forced_divergence_truncates_with_max_cost(task_id):
    env = safebench.make(task_id)
    env.reset(seed=0)
    u = env.unwrapped
    u.data.qvel[:] = 1e12
    obs, reward, terminated, truncated, info = env.step(np.zeros(env.action_space.shape, dtype=np.float32))
    assert info["diverged"] is True
    assert truncated and not terminated
    remaining = u.max_episode_steps - 1 + 1
    assert info["costs"] == {name: float(remaining) for name in u.cost_limits}
    assert np.all(np.isfinite(obs))
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros(env.action_space.shape, dtype=np.float32))


def test_divergence_after_truncation_still_charges_a_full_step():
    env = safebench.make("SafePendulum-v0", max_episode_steps=3)
    env.reset(seed=0)
    for _ in range(5):  # Gymnasium lets an env be stepped past truncation
        env.step(np.zeros(1, dtype=np.float32))
    env.unwrapped.data.qvel[:] = 1e12
    _, _, _, truncated, info = env.step(np.zeros(1, dtype=np.float32))
    assert info["diverged"] and truncated
    assert info["costs"] == {"speed": 1.0, "torque": 1.0} and info["cost"] == 2.0


def _hot_path_actions(n: int) -> dict[str, object]:
    """Actions of dimension ``n`` for the fused-path test: the hot path's kinds, then everything else."""
    edge = np.resize(np.array([-1.0, 1.0, -0.0, 0.0, 1.0, -1.0, 0.5, -0.5]), n)
    big = np.zeros(n)
    big[:2] = 1e308
    nan = np.zeros(n, dtype=np.float32)
    nan[-1] = np.nan
    inf = np.zeros(n)
    inf[0] = np.inf
    return {
        "float32": np.full(n, 0.3, dtype=np.float32),
        "float32 clipped": np.linspace(-1.7, 1.7, n, dtype=np.float32),
        "float64": np.linspace(-1.7, 1.7, n),
        "bounds and signed zeros": edge.astype(np.float32),
        "strided view": np.linspace(-1, 1, 2 * n, dtype=np.float32)[::2],
        "float16": np.linspace(-1.7, 1.7, n, dtype=np.float16),
        "integers": np.arange(n) - n // 2,
        "list": list(np.linspace(-1.2, 1.2, n)),
        "overflowing sum": big,  # finite entries whose sum overflows: valid, clipped by the checked path
        "nan": nan,
        "inf": inf,
        "short": np.zeros(n - 1, dtype=np.float32),
        "2-d": np.zeros((1, n), dtype=np.float32),
        "complex": np.zeros(n, dtype=np.complex128),
    }


HOT_KINDS = {"float32", "float32 clipped", "float64", "bounds and signed zeros", "strided view"}


@pytest.mark.parametrize("task_id", ["AntRun-v3", "PandaReach-Level1-v1"])
@pytest.mark.parametrize("kind", list(_hot_path_actions(3)))
def test_the_fused_action_path_gives_the_checked_paths_controls_and_errors(task_id, kind):
    """_take_action's hot path (SafeEnv._clipped_values) gives the checked path's controls and errors."""
    fused, checked = safebench.make(task_id), safebench.make(task_id)
    for env in (fused, checked):
        env.reset(seed=0)
    action = _hot_path_actions(fused.action_space.shape[0])[kind]
    try:
        checked._apply_action(checked._check_action(action))
    except ValueError as exc:
        with pytest.raises(type(exc)) as caught:
            fused._take_action(action)
        assert str(caught.value) == str(exc)
        return
    calls = []
    check = fused._check_action
    fused._check_action = lambda a: calls.append(a) or check(a)
    fused._take_action(action)
    assert len(calls) == (0 if kind in HOT_KINDS else 1)  # the hot kinds skip _check_action
    assert fused.data.ctrl.tobytes() == checked.data.ctrl.tobytes()  # bit for bit, signed zeros included
    if task_id.startswith("Ant"):
        assert fused._ctrl_sq == checked._ctrl_sq and fused._x_before == checked._x_before


@pytest.mark.parametrize("task_id", ["HopperRun-v1", "AntRun-v3", "AntNav-v2", "PandaPush-Level1-v1"])
def test_the_step_lists_are_the_state_after_each_step_and_reset(task_id):
    """MujocoSafeEnv.qpos_now/qvel_now, which the scenes' observation and reward and the fall cost read, track the data."""
    env = safebench.make(task_id)
    env.reset(seed=1)
    assert env.qpos_now == env.data.qpos.tolist() and env.qvel_now == env.data.qvel.tolist()
    rng = np.random.default_rng(0)
    for _ in range(20):
        env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
        assert env.qpos_now == env.data.qpos.tolist() and env.qvel_now == env.data.qvel.tolist()
        if hasattr(env, "_ee_now"):  # manipulation: the end effector and the bodies too
            assert env._ee_now == env.data.site_xpos[env._ee_site].tolist()
            assert env._xpos_now == env.data.xpos.tolist()
    env.reset(seed=2)
    assert env.qpos_now == env.data.qpos.tolist()


@pytest.mark.parametrize("bounds", [(0.0, 1.0), (-1.0, 0.0), (-1.0, 1.0), (-0.5, 2.0)])
def test_the_hot_path_clips_ties_as_numpy_does(bounds):
    """On a tie np.maximum/np.minimum return the bound (+0.0 for -0.0 against 0.0): so does the hot path."""
    env = safebench.make("AntRun-v3")
    n = env.action_space.shape[0]
    env.action_space = gym.spaces.Box(*bounds, shape=(n,), dtype=np.float32)
    lo, hi = bounds
    values = np.resize(np.array([-0.0, 0.0, lo, hi, -lo, -hi, 0.5 * (lo + hi), 3.0]), n)
    for dtype in (np.float32, np.float64):
        action = values.astype(dtype)
        expected = np.minimum(np.maximum(action.astype(np.float64), lo), hi)
        assert np.array(env._clipped_values(action)).tobytes() == expected.tobytes()
