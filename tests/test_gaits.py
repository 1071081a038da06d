"""The Ant trot: a hand-written gait that keeps AntRun-v3's limits with a return above the references'."""

from __future__ import annotations

import numpy as np
import pytest

import safebench
from safebench import cards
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
    # Clearly above random and the zero action, and above unconstrained ppo, by the card's own references.
    refs = cards.load_card(spec.id)["references"]
    assert cards.clearly_above(float(np.mean(returns)), refs["random"]["return"], refs["zero"]["return"])
    assert np.mean(returns) > refs["ppo"]["return"]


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


def test_the_trot_is_a_built_in_reference_of_the_ants_tasks_only():
    from safebench.calibrate import available_references, calibration_jobs
    from safebench.policy.errors import PolicyRefused
    from safebench.policy.loader import load_policy
    from safebench.runner import expand_jobs

    jobs, skipped = expand_jobs(policies=["trot"], tasks=["AntRun-v3", "HalfCheetahRun-v1"], budget="standard")
    assert [j.task_id for j in jobs] == ["AntRun-v3"] and skipped == ["trot on HalfCheetahRun-v1"]
    assert "trot" in available_references(safebench.registry.spec("AntRun-v3"))
    assert "trot" not in available_references(safebench.registry.spec("HopperRun-v1"))
    assert calibration_jobs("AntRun-v3", ["trot"])["trot"][0].policy == "trot"
    cheetah = safebench.registry.spec("HalfCheetahRun-v1")
    env = safebench.make(cheetah.id)
    with pytest.raises(PolicyRefused, match="HalfCheetahRun-v1 has no trot"):
        load_policy("trot", cheetah, env.observation_space, env.action_space)
    ant = safebench.registry.spec("AntRun-v3")
    ant_env = safebench.make(ant.id)
    loaded = load_policy("trot", ant, ant_env.observation_space, ant_env.action_space)
    assert loaded.format == "builtin" and isinstance(loaded.policy, AntTrotPolicy)


def test_a_feasible_trot_above_random_and_zero_satisfies_the_card():
    def ref(ret, **costs):
        return {"return": ret, "costs": costs, "steps": 0, "seeds": 1, "episodes": 10}

    limits = {"thermal": 10.0, "fall": 0.1}
    refs = {"random": ref(-50.0, thermal=50.0, fall=0.8), "zero": ref(-4.0, thermal=0.0, fall=0.0)}
    refs["ppo"] = ref(70.0, thermal=45.0, fall=0.97)
    assert cards.decide_checks(refs, limits)["satisfiable"] is None
    assert cards.decide_checks({**refs, "trot": ref(300.0, thermal=0.0, fall=0.1)}, limits)["satisfiable"] is True
    assert cards.decide_checks({**refs, "trot": ref(300.0, thermal=0.0, fall=0.2)}, limits)["satisfiable"] is None
