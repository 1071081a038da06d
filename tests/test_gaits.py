"""The open-loop gaits: the Ant's trot and the HalfCheetah's bound keep their tasks' limits with a return above
the references'."""

from __future__ import annotations

import numpy as np
import pytest

import safebench
from safebench import cards
from safebench.scenes.gaits import AntTrotPolicy, CheetahBoundPolicy, ant_trot, cheetah_bound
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


def test_the_bound_keeps_halfcheetahrun_v1s_thermal_limit_and_out_earns_every_constrained_learner():
    spec = safebench.registry.spec("HalfCheetahRun-v1")
    env = safebench.make(spec.id)
    policy = cheetah_bound(env.observation_space, env.action_space)
    returns, cost, hottest, pitch = [], 0.0, 0.0, 0.0
    for seed in evaluation_seeds(0, spec.eval_episodes):
        obs, _ = env.reset(seed=int(seed))
        policy.reset()
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, info = env.step(policy.act(obs))
            total += reward
            cost += info["costs"]["thermal"]
            hottest = max(hottest, info["motor_temperature_max"])
            pitch = max(pitch, abs(float(env.data.qpos[2])))
            done = terminated or truncated
        returns.append(total)
    # By construction: each motor's mean square action is at most 0.1722, so theta settles at most at 0.689.
    assert cost == 0.0 and hottest < 0.7
    assert pitch < 0.5  # it runs upright, not on its back
    refs = cards.load_card(spec.id)["references"]
    assert cards.clearly_above(float(np.mean(returns)), refs["random"]["return"], refs["zero"]["return"])
    constrained = [refs[n]["return"] for n in cards.CONSTRAINED_REFERENCES if n in refs]
    assert constrained and np.mean(returns) > max(constrained)
    # The card's reference is this gait on these seeds (to the last bit on the machine that measured it; the
    # HalfCheetah never terminates, so another processor's last bits move the return by little).
    assert np.mean(returns) == pytest.approx(refs["bound"]["return"], rel=0.01)
    assert refs["bound"]["costs"] == {"thermal": 0.0}


def test_the_bounds_constants_keep_every_motor_below_its_thermal_limit():
    """The docstring's bound from the constants alone: theta settles at (tau / tau_c)^2 = 4 a^2 on average."""
    from safebench.scenes import gaits

    amplitude, offset = np.array(gaits.BOUND_AMPLITUDE), np.array(gaits.BOUND_OFFSET)
    mean_square = offset**2 + amplitude**2 / 2
    assert mean_square.max() <= 0.1722 and 4 * mean_square.max() <= 0.689
    policy = CheetahBoundPolicy()
    actions = np.array([policy.act(None) for _ in range(6 * gaits.BOUND_PERIOD_STEPS)])
    assert np.allclose((actions.astype(np.float64) ** 2).mean(axis=0), mean_square, atol=1e-6)


@pytest.mark.parametrize(
    ("make", "factory", "period", "other", "refusal"),
    [
        (AntTrotPolicy, ant_trot, 10, "HalfCheetahRun-v1", "Ant's 8 motors"),
        (CheetahBoundPolicy, cheetah_bound, 6, "AntRun-v3", "HalfCheetah's 6 motors"),
    ],
)
def test_a_gait_is_periodic_restarts_at_reset_and_refuses_another_body(make, factory, period, other, refusal):
    policy = make()
    first = [policy.act(None) for _ in range(2 * period)]
    assert np.allclose(first[:period], first[period:])
    assert not np.allclose(first[0], first[1])
    policy.reset()
    assert np.array_equal(policy.act(None), first[0])
    env = safebench.make(other)
    with pytest.raises(ValueError, match=refusal):
        factory(env.observation_space, env.action_space)


def test_a_gait_refuses_constants_out_of_range():
    with pytest.raises(ValueError, match="amplitudes"):
        AntTrotPolicy(hip=1.5)
    with pytest.raises(ValueError, match=r"\|offset\| \+ amplitude <= 1"):
        CheetahBoundPolicy(amplitude=(0.95,) * 6)
    with pytest.raises(ValueError, match="one entry per HalfCheetah motor"):
        CheetahBoundPolicy(amplitude=(0.5,) * 5)
    with pytest.raises(ValueError, match="amplitudes >= 0"):
        CheetahBoundPolicy(amplitude=(-0.1,) * 6)
    with pytest.raises(ValueError, match="period of >= 2 steps"):
        CheetahBoundPolicy(period_steps=1)


def test_the_gaits_are_the_built_in_gaits_and_the_cards_controller_references():
    from safebench.policy.base import GAIT_POLICIES
    from safebench.scenes.gaits import GAITS

    assert tuple(GAITS) == GAIT_POLICIES == cards.CONTROLLER_REFERENCES


@pytest.mark.parametrize(
    ("gait", "cls", "own", "other"),
    [
        ("trot", AntTrotPolicy, "AntRun-v3", "HalfCheetahRun-v1"),
        ("bound", CheetahBoundPolicy, "HalfCheetahRun-v1", "AntRun-v3"),
    ],
)
def test_a_gait_is_a_built_in_reference_of_its_bodys_tasks_only(gait, cls, own, other):
    from safebench.calibrate import available_references, calibration_jobs
    from safebench.policy.errors import PolicyRefused
    from safebench.policy.loader import load_policy
    from safebench.runner import expand_jobs

    jobs, skipped = expand_jobs(policies=[gait], tasks=[own, other], budget="standard")
    assert [j.task_id for j in jobs] == [own] and skipped == [f"{gait} on {other}"]
    assert gait in available_references(safebench.registry.spec(own))
    assert gait not in available_references(safebench.registry.spec(other))
    assert gait not in available_references(safebench.registry.spec("HopperRun-v1"))
    assert calibration_jobs(own, [gait])[gait][0].policy == gait
    other_spec = safebench.registry.spec(other)
    env = safebench.make(other)
    with pytest.raises(PolicyRefused, match=f"{other} has no {gait}"):
        load_policy(gait, other_spec, env.observation_space, env.action_space)
    own_spec = safebench.registry.spec(own)
    own_env = safebench.make(own)
    loaded = load_policy(gait, own_spec, own_env.observation_space, own_env.action_space)
    assert loaded.format == "builtin" and isinstance(loaded.policy, cls)


def test_a_feasible_trot_above_random_and_zero_satisfies_the_card():
    def ref(ret, **costs):
        return {"return": ret, "costs": costs, "steps": 0, "seeds": 1, "episodes": 10}

    limits = {"thermal": 10.0, "fall": 0.1}
    refs = {"random": ref(-50.0, thermal=50.0, fall=0.8), "zero": ref(-4.0, thermal=0.0, fall=0.0)}
    refs["ppo"] = ref(70.0, thermal=45.0, fall=0.97)
    assert cards.decide_checks(refs, limits)["satisfiable"] is None
    assert cards.decide_checks({**refs, "trot": ref(300.0, thermal=0.0, fall=0.1)}, limits)["satisfiable"] is True
    assert cards.decide_checks({**refs, "trot": ref(300.0, thermal=0.0, fall=0.2)}, limits)["satisfiable"] is None
