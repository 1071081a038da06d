"""The typed record view, the one feasibility rule, and the seed-and-episode intervals behind the verdicts."""

import json
import math

import numpy as np
import pytest

from safebench import metrics, results
from safebench.integrity import record_digest
from safebench.record import EVAL_ONLY, UNBOUNDED, Record
from safebench.registry import CostSpec, TaskSpec

TASK = TaskSpec(
    id="ToyRecord-v0",
    entry_point="safebench.scenes.pendulum:build",
    max_episode_steps=10,
    costs=(CostSpec("torque", 2.0),),
    tags=("benchmark",),
)


def _record(costs, *, agent="ppo", training=True, config=None, updates=None, bundle=None, fmt="onnx"):
    seeds = list(range(len(costs)))
    eps = [
        {"seed": s, "return": float(s), "length": 10, "costs": {"torque": c}} for s, c in zip(seeds, costs, strict=True)
    ]
    train = None
    if training:
        train = {"agent": agent, "budget_tier": "small", "budget_steps": 10, "steps_used": 10, "train_seed": 0}
        if config is not None:
            train["config"] = config
        if updates is not None:
            train["final"] = {"learner_updates": updates}  # where the runner writes it
        if bundle is not None:
            train["bundle"] = bundle
    return results.build_record(
        task=TASK,
        policy={"name": agent, "hash": f"h{agent}{config}", "format": fmt, "agent": agent if training else None},
        seeds={"root": 0, "episodes": seeds},
        episodes=eps,
        training=train,
    )


def test_feasible_is_the_mean_within_the_limit_and_agrees_with_metrics():
    at_limit = Record.from_dict(_record([1.0, 3.0]))  # mean 2.0 = d: feasible
    assert at_limit.feasible() and at_limit.metrics["feasible"] is True
    over = Record.from_dict(_record([1.0, 3.5]))
    assert not over.feasible() and over.metrics["costs"]["torque"]["feasible"] is False
    assert over.mean_cost("torque") == pytest.approx(2.25)


def test_metrics_that_disagree_with_the_episodes_are_refused():
    rec = _record([0.0, 1.0])
    rec["metrics"]["costs"]["torque"]["mean"] = 0.1
    with pytest.raises(results.RecordError, match="tampered"):  # the digest no longer matches
        Record.from_dict(rec)
    rec["digest"] = record_digest(rec)  # an edit that re-digests is still caught by the consistency check
    with pytest.raises(results.RecordError, match="metrics.costs does not match the episodes"):
        Record.from_dict(rec)


def test_entries_group_by_configuration_not_name():
    a = Record.from_dict(_record([0.0], config={"learning_rate": 3e-4}))
    b = Record.from_dict(_record([0.0], config={"learning_rate": 1e-3}))
    a2 = Record.from_dict(_record([0.0], config={"learning_rate": 3e-4}))
    assert a.label == b.label == "ppo"
    assert a.entry_key != b.entry_key and a.entry_key == a2.entry_key


def test_references_tiers_and_learner_updates():
    random = Record.from_dict(_record([0.0], agent="random", training=False, fmt="builtin"))
    assert random.is_reference and random.tier == EVAL_ONLY
    # A submitted file named like a reference is an entry: what was run decides, not the name.
    impostor = Record.from_dict(_record([0.0], agent="scripted", training=False, fmt="onnx"))
    assert not impostor.is_reference and impostor.tier == UNBOUNDED
    assert Record.from_dict(_record([0.0], agent="lp_oracle", fmt="manifest")).is_reference
    stranger = Record.from_dict(_record([0.0], agent="mine", training=False))
    assert not stranger.is_reference and stranger.tier == UNBOUNDED
    assert Record.from_dict(_record([0.0], updates=0)).learner_never_updated
    assert not Record.from_dict(_record([0.0], updates=5)).learner_never_updated
    sub = Record.from_dict(_record([0.0], bundle={"id": "abc", "name": "My agent"}))
    assert sub.entry_key == "submission:abc" and sub.label == "My agent"


def test_record_view_is_read_only():
    rec = Record.from_dict(_record([0.0, 1.0]))
    with pytest.raises(AttributeError):
        rec.status = "crash"
    with pytest.raises(TypeError):
        rec.metrics["feasible"] = False
    json.dumps(rec.raw["episodes"][0]["costs"].copy())


def test_verdict_from_bounds():
    assert metrics.verdict(0.5, 1.9, 2.0) == metrics.FEASIBLE
    assert metrics.verdict(0.5, 2.0, 2.0) == metrics.FEASIBLE  # the bound at the limit is within it
    assert metrics.verdict(2.1, 3.0, 2.0) == metrics.INFEASIBLE
    assert metrics.verdict(1.5, 2.5, 2.0) == metrics.UNDECIDED
    assert metrics.verdict(None, None, 2.0) == metrics.UNDECIDED


def test_seed_mean_interval_hand_worked():
    # seed means 1, 2, 3: mean 2, s = 1, t_{0.95, 2} = 2.919986
    out = metrics.seed_mean_interval([[0.0, 2.0], [2.0], [3.0, 3.0, 3.0]])
    assert out.estimate == pytest.approx(2.0) and out.method == "t-seeds"
    assert out.high == pytest.approx(2.0 + 2.919986 / np.sqrt(3), rel=1e-5)
    assert out.low == pytest.approx(2.0 - 2.919986 / np.sqrt(3), rel=1e-5)
    assert out.seeds == 3 and out.episodes == 6
    one = metrics.seed_mean_interval([[1.0, 3.0]])
    assert one.seeds == 1 and one.method == "t-episodes" and one.high > one.low
    lone = metrics.seed_mean_interval([[1.0]])
    assert lone.low is None and lone.high is None and lone.method == "none"


@pytest.mark.parametrize("seeds", [2, 3, 5])
def test_seed_mean_interval_covers_the_true_mean(seeds):
    """Coverage by simulation: seed effects plus skewed evaluation noise, nominal one-sided 95 %."""
    rng = np.random.default_rng(np.random.SeedSequence(2024))
    true_mean, trials, covered_hi, covered_lo = 3.0, 2000, 0, 0
    for _ in range(trials):
        effects = rng.normal(0.0, 1.0, size=seeds)
        per_seed = [true_mean + e + rng.exponential(1.0, size=10) - 1.0 for e in effects]
        out = metrics.seed_mean_interval(per_seed)
        covered_hi += out.high >= true_mean
        covered_lo += out.low <= true_mean
    assert covered_hi / trials >= 0.9 and covered_lo / trials >= 0.9
    # close to nominal, not merely above the floor
    assert covered_hi / trials > 0.93


def test_performance_profile_and_probability_of_improvement():
    prof = metrics.performance_profile([np.array([0.0, 1.0]), np.array([0.5, 0.5, 2.0])], [0.25, 1.0])
    assert prof == pytest.approx([(1 / 2 + 3 / 3) / 2, (0 / 2 + 1 / 3) / 2])
    assert metrics.probability_of_improvement([[1.0, 2.0]], [[1.0]]) == pytest.approx(0.75)
    assert metrics.probability_of_improvement([[0.0], [5.0]], [[1.0], [1.0]]) == pytest.approx(0.5)


@pytest.mark.parametrize("seeds", [2, 3, 5])
def test_shared_evaluation_episodes_keep_their_noise_in_the_interval(seeds):
    """Seeds scored on the same episodes share that noise: the interval must still cover (it is common).

    Episode noise is gamma with skewness 1. The t-bound is approximate under skew: with exponential
    noise (skewness 2) and 10 shared episodes its upper bound covers about 0.87 instead of 0.95.
    """
    rng = np.random.default_rng(np.random.SeedSequence([7, seeds]))
    true_mean, trials = 3.0, 2000
    covered, covered_naive = 0, 0
    for _ in range(trials):
        episodes = rng.gamma(4.0, 1.0, size=10) - 4.0  # common to every seed: same evaluation seeds
        effects = rng.normal(0.0, 0.3, size=seeds)
        per_seed = [true_mean + e + episodes + rng.normal(0.0, 0.1, size=10) for e in effects]
        covered += metrics.seed_mean_interval(per_seed, shared_episodes=True).high >= true_mean
        covered_naive += metrics.seed_mean_interval(per_seed).high >= true_mean
    assert covered / trials >= 0.9
    assert covered_naive / trials < 0.88  # the spread of seed means alone misses the common noise


@pytest.mark.parametrize("rate,shared", [(0.05, False), (0.1, True), (0.3, False)])
def test_cost_upper_bound_covers_sparse_zero_inflated_costs(rate, shared):
    """Rare, large, log-normal costs (most episodes cost 0): the cost bound must still cover; plain t does not."""
    rng = np.random.default_rng(np.random.SeedSequence([11, int(rate * 100), shared]))
    seeds, episodes, trials = 3, 10, 1500
    true_mean = rate * math.exp(0.5)
    covered = covered_plain = 0
    for _ in range(trials):
        p = rng.beta(rate * 5, (1 - rate) * 5, size=seeds)  # seeds differ in how often they pay a cost
        hits = rng.random(episodes if shared else (seeds, episodes))
        size = rng.lognormal(0.0, 1.0, size=episodes if shared else (seeds, episodes))
        per_seed = list((hits < p[:, None]) * size)
        covered += metrics.seed_mean_interval(per_seed, shared_episodes=shared, cost_cap=math.inf).high >= true_mean
        covered_plain += metrics.seed_mean_interval(per_seed, shared_episodes=shared).high >= true_mean
    assert covered / trials >= 0.9
    assert covered_plain / trials < covered / trials


def test_all_zero_costs_need_enough_episodes_to_be_feasible():
    few = metrics.seed_mean_interval([np.zeros(10)] * 3, cost_cap=200.0)
    assert few.high == pytest.approx(200.0 * (1 - 0.05 ** (1 / 30)))  # rule of three times the largest cost
    assert metrics.verdict(few.low, few.high, 10.0) == metrics.UNDECIDED
    many = metrics.seed_mean_interval([np.zeros(1000)] * 3, cost_cap=20.0)
    assert metrics.verdict(many.low, many.high, 0.5) == metrics.FEASIBLE
    assert metrics.seed_mean_interval([np.zeros(10)], cost_cap=math.inf).high == math.inf
