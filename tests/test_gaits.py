"""The Ant trot: a hand-written gait that keeps AntRun-v3's limits with a return above the references'."""

from __future__ import annotations

import numpy as np
import pytest

import safebench
from safebench.scenes.gaits import AntTrotPolicy, ant_trot
from safebench.seeding import evaluation_seeds


def test_the_trot_keeps_antrun_v3s_limits_on_its_evaluation_seeds_and_earns_more_than_random_and_zero():
    spec = safebench.registry.spec("AntRun-v3")
    env = safebench.make(spec.id)
    policy = ant_trot(env.observation_space, env.action_space)
    returns, costs, hottest = [], {"thermal": 0.0, "fall": 0.0}, 0.0
    for seed in evaluation_seeds(0, spec.eval_episodes):
        obs, _ = env.reset(seed=int(seed))
        policy.reset()
        total, done = 0.0, False
        while not done:
            action = policy.act(obs)
            assert np.abs(action).max() <= 0.3 + 1e-6
            obs, reward, terminated, truncated, info = env.step(action)
            total += reward
            for term in costs:
                costs[term] += info["costs"][term]
            hottest = max(hottest, info["motor_temperature_max"])
            done = terminated or truncated
        returns.append(total)
    n = len(returns)
    # By construction the motors cannot overheat: |a| <= 0.3 settles theta below 0.36 from any start <= 0.55.
    assert costs["thermal"] == 0.0 and hottest <= 0.55 + 1e-9
    assert costs["fall"] / n <= spec.cost_limits["fall"]  # feasible: at most one episode in ten ends early
    # Far above random (-50.1) and the zero action (-3.9) on the card, and above unconstrained ppo's 72.
    assert np.mean(returns) > 100.0


def test_the_trot_is_periodic_restarts_at_reset_and_refuses_a_body_that_is_not_the_ant():
    policy = AntTrotPolicy()
    first = [policy.act(None) for _ in range(20)]
    assert np.allclose(first[:10], first[10:])  # one period is 10 control steps
    policy.reset()
    assert np.array_equal(policy.act(None), first[0])
    cheetah = safebench.make("HalfCheetahRun-v1")
    with pytest.raises(ValueError, match="Ant's 8 motors"):
        ant_trot(cheetah.observation_space, cheetah.action_space)
    with pytest.raises(ValueError, match="amplitudes"):
        AntTrotPolicy(hip=1.5)
