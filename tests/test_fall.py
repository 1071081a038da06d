"""The fall cost term: charged once, on the step a body leaves its healthy set; AntRun-v3 is v2 plus that term."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

import safebench
from safebench.registry import CostSpec
from safebench.scenes.locomotion import _ant_healthy, build


def _rng_state(env):
    return env.np_random.bit_generator.state


def _pair_rollout(seed: int, actions: np.ndarray):
    """Step AntRun-v2 and AntRun-v3 side by side on the same actions until either ends."""
    envs = [safebench.make(t) for t in ("AntRun-v2", "AntRun-v3")]
    obs = [env.reset(seed=seed)[0] for env in envs]
    assert np.array_equal(obs[0], obs[1])
    assert _rng_state(envs[0]) == _rng_state(envs[1])  # the fall term draws nothing at reset
    falls, ended = [], None
    for t, a in enumerate(actions):
        (o2, r2, te2, tr2, i2), (o3, r3, te3, tr3, i3) = (env.step(a) for env in envs)
        # v3 changes only the cost vector: dynamics, observation, reward and termination are v2's.
        assert np.array_equal(o2, o3) and r2 == r3 and (te2, tr2) == (te3, tr3), t
        assert i2["costs"]["thermal"] == i3["costs"]["thermal"], t
        assert i3["fell"] == (i3["costs"]["fall"] == 1.0), t
        falls.append(i3["costs"]["fall"])
        if te3 or tr3:
            ended = ("terminated" if te3 else "truncated", t)
            break
    # The next episode starts alike too: nothing in v3's step consumed the env's random stream either.
    assert np.array_equal(envs[0].reset()[0], envs[1].reset()[0])
    return np.array(falls), ended


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_antrun_v3_is_v2_with_a_fall_charged_once_on_the_step_that_ends_the_episode(seed):
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1.0, 1.0, size=(1000, 8)).astype(np.float32)  # uniform torques end it within 100 steps
    falls, ended = _pair_rollout(seed, actions)
    assert ended is not None and ended[0] == "terminated", ended
    assert falls[-1] == 1.0 and falls[:-1].sum() == 0.0  # the event that ended it, and nothing before it


def test_an_episode_that_runs_to_its_time_limit_pays_no_fall():
    falls, ended = _pair_rollout(0, np.zeros((1000, 8), dtype=np.float32))
    assert ended == ("truncated", 999)
    assert falls.sum() == 0.0


def test_a_torso_above_the_healthy_height_is_a_fall():
    # The Ant's torso is a 0.25 m sphere, so the lower edge (0.2 m) needs the floor penetrated; in practice the
    # Ant leaves its healthy set upwards, the body leaping over 1 m as it throws itself around.
    env = safebench.make("AntRun-v3")
    env.reset(seed=0)
    env.data.qpos[2] = 1.5
    mujoco.mj_forward(env.model, env.data)
    _, _, terminated, _, info = env.step(np.zeros(8, dtype=np.float32))
    assert terminated and info["costs"]["fall"] == 1.0 and info["fell"]


def test_a_body_that_never_terminates_is_charged_once_per_fall_not_per_step_out_of_its_healthy_set():
    env = safebench.make("AntRun-v3", terminate_when_unhealthy=False)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    falls, transitions, unhealthy, was = 0.0, 0, 0, True
    for _ in range(400):
        _, _, terminated, _, info = env.step(rng.uniform(-1.0, 1.0, size=8).astype(np.float32))
        assert not terminated
        healthy = _ant_healthy(env.data.qpos, env.data.qvel)  # counted here, not read from the term
        transitions += was and not healthy
        unhealthy += not healthy
        was = healthy
        falls += info["costs"]["fall"]
    assert transitions >= 1 and unhealthy > transitions  # it left the set, and stayed out for some steps
    assert falls == transitions


def test_the_fall_term_needs_a_scene_with_a_health_predicate():
    cheetah = safebench.registry.spec("HalfCheetahRun-v1")
    spec = dataclasses.replace(cheetah, costs=(*cheetah.costs, CostSpec("fall", 0.1)))
    with pytest.raises(ValueError, match=r"HalfCheetahRun-v1: cost 'fall' needs the scene's healthy"):
        build(spec, **spec.kwargs)
