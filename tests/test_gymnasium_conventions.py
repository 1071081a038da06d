"""Gymnasium conventions: env.spec carries the episode length; a fresh interpreter reaches the tasks by id."""

from __future__ import annotations

import os
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import safebench

TASK_IDS = [t.id for t in safebench.list_tasks()]


@pytest.mark.parametrize("task_id", TASK_IDS)
def test_spec_max_episode_steps_is_the_tasks_limit(task_id):
    limit = safebench.spec(task_id).max_episode_steps
    assert gym.spec(f"safebench/{task_id}").max_episode_steps == limit
    assert safebench.make(task_id).spec.max_episode_steps == limit


def test_gymnasium_make_truncates_once_at_the_limit():
    env = gym.make("safebench/SafePendulum-v0")
    env.reset(seed=0)
    for step in range(1, 201):
        _, _, terminated, truncated, _ = env.step(np.zeros(1, dtype=np.float32))
        assert not terminated and truncated == (step == 200)


def test_a_modified_env_spec_rebuilds_the_same_env():
    env = safebench.make("SafePendulum-v0", max_episode_steps=7, max_speed=5.0)
    again = gym.make(env.spec)
    assert again.spec.max_episode_steps == 7
    assert again.unwrapped.task_spec == env.task_spec


def _episode_length(env) -> int:
    env.reset(seed=0)
    for step in range(1, 10_000):
        _, _, terminated, truncated, _ = env.step(np.zeros(1, dtype=np.float32))
        if terminated or truncated:
            return step
    raise AssertionError("the episode did not end")


def test_gymnasium_make_refuses_a_longer_episode_and_safebench_make_gives_it():
    with pytest.raises(
        ValueError, match=r"ends its episodes at 200 steps.*safebench.make\('SafePendulum-v1', max_episode_steps=500\)"
    ):
        gym.make("safebench/SafePendulum-v1", max_episode_steps=500)
    assert _episode_length(gym.make("safebench/SafePendulum-v1", max_episode_steps=50)) == 50  # shorter: fine
    longer = safebench.make("SafePendulum-v1", max_episode_steps=500)
    assert _episode_length(longer) == 500
    assert _episode_length(gym.make(longer.spec)) == 500  # its spec carries the new length


def test_fresh_interpreter_makes_a_task_without_importing_safebench():
    # Gymnasium 1.x resolves "module:env_id" by importing the module first (it has no plugin entry points).
    code = (
        "import sys, gymnasium as gym\n"
        "env = gym.make('safebench:safebench/SafePendulum-v0')\n"
        "obs, info = env.reset(seed=0)\n"
        "print(env.spec.max_episode_steps, 'cost' in info)\n"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["200", "True"]
