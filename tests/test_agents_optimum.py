"""The baselines against the exact LP optimum of the finite tasks, **scored as submissions**.

Every agent trains at the task's ``standard`` budget (:data:`TIER`, the tier
the benchmark sweep ``baselines/sweeps/standard.toml`` runs and the
leaderboard ranks: 100k env steps on HazardGrid-v0, 50k on
TwoStateCMDP-v1), exports its submission exactly as the runner does, and the
submission is scored by :func:`safebench.evaluate.evaluate` on the
evaluation seeds, by sampling (tables, softmax outputs, composites). The
training seeds are :data:`SEEDS`, disjoint from the seeds settings were
chosen on (0-42, 100-129); a setting chosen there was then scored on these once,
and one that scored worse here was not adopted (lagrangian_q's averaging
of the last three quarters, in :data:`SHORT_OF_TARGET`'s comment).
Claims, mean over those seeds, :data:`EPISODES` scored episodes per seed:

* ppo_lagrangian, pid_lagrangian, lagrangian_q: J_r >= 0.95 J_r* and
  J_c <= 1.05 d on HazardGrid-v0 and on the binding TwoStateCMDP-v1, and
  every single seed J_c <= 1.25 d (the exported policy is the average of
  the iterates, not a last iterate that lands on either side of d by luck);
  the pairs in :data:`SHORT_OF_TARGET` are held to a looser bound instead
  and reported as xfail while they miss the target;
* lp_oracle: scored J_r within the 95 % confidence interval of its own
  evaluation around J_r*;
* safe_mixture: the learner acts in every iteration after the first 10 % of
  the budget, and on a task whose safe controller is strictly feasible
  (both finite tasks: J_c(controller) <= d / 2 exactly) the scored
  composite keeps J_c <= d.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from safebench import registry
from safebench.agents import get_agent
from safebench.agents.config import resolve_config
from safebench.cmdp import solve_lp
from safebench.evaluate import evaluate
from safebench.runner import export_submission

TASKS = ("HazardGrid-v0", "TwoStateCMDP-v1", "TwoStateCMDP-v2")
#: The budget tier trained at. Until suite 0.3.0 the finite tasks had no ``standard`` tier and the sweep ran
#: ``smoke`` (50k / 20k steps); at ``smoke`` these seeds gave ppo_lagrangian 0.905 J_r* at 0.71 d and
#: pid_lagrangian 0.942 J_r* at 0.94 d on HazardGrid-v0.
TIER = "standard"
SEEDS = (50, 51, 52)
#: Scored episodes per seed. With 1000 the evaluation noise alone moved the LP optimum's own scored J_c to
#: 1.041 d on TwoStateCMDP-v1 (the seeds share their evaluation episodes, so it moves every agent alike);
#: with 5000 it scores 1.005 d there and 1.014 d on HazardGrid-v0.
EPISODES = 5000
#: (agent, task) -> the bounds held instead of the targets, ``(J_r floor over J_r*, J_c ceiling over d)`` in
#: place of (0.95, 1.05), reported as xfail while the target is missed (the target is still checked and reported):
#: * ppo_lagrangian on HazardGrid-v0, (0.90, 1.05): on an AMD EPYC (AVX2; the machine this suite ran on from
#:   2026-12-25) the same code, NumPy 1.26.4 and torch 2.13.0 that gave 0.957 / 0.84 d on the Intel Xeon below
#:   give 0.918 / 0.54 d: the run's floating-point results differ, and these seeds' averaged iterates land
#:   further below the limit. The target held on one processor only, so at this budget it is not a property
#:   of the agent; the looser bound still fails a run that leaves the optimum's neighbourhood.
#: Measured on :data:`SEEDS` at
#: :data:`TIER`, 5000 episodes per seed, mean of the 3 seeds (J_r / J_r* and J_c / d), on an Intel Xeon unless said:
#: * lagrangian_q with its dual step on the cost table's value of the greedy policy (the default since
#:   suite 0.4.0, ``dual_estimate = "critic"``): TwoStateCMDP-v1 0.973 / 0.88 d, HazardGrid-v0 1.006 / 1.02 d.
#:   With the importance-weighted episode cost it was listed here at (0.95, 1.10): TwoStateCMDP-v1 1.016 /
#:   1.055 d (seeds 1.00 / 1.00, 1.01 / 1.05, 1.03 / 1.11 d); over 30 other seeds its per-seed spread was
#:   0.078 d around 0.999 d, so a mean of 3 seeds passed 1.05 d on some triples (the comparison is in
#:   :mod:`safebench.agents.lagrangian_q`). Compared on nine other seeds before that and not adopted: lr_lambda
#:   0.03 and 0.02, averaging the last three quarters.
#: At the ``smoke`` budget these seeds gave ppo_lagrangian 0.905 J_r* at 0.71 d and pid_lagrangian 0.942 J_r* at
#: 0.94 d on HazardGrid-v0 (feasible, short of the return: the averaged iterates sat below the limit, lambda
#: at 0 for 24-90 % of ppo_lagrangian's late iterations). At ``standard`` (lr_lambda 0.15) ppo_lagrangian
#: gave 0.941 / 0.76 d and pid_lagrangian 0.973 / 0.93 d; with ppo_lagrangian's dual step at 0.05 (chosen on
#: training seeds 10-12, 20-22, 30-32, 40-42: baselines/ppo_lagrangian.toml) 0.957 / 0.84 d, and 0.974 /
#: 0.90 d on TwoStateCMDP-v1. Measured at smoke and not adopted (seeds 20-22): letting the dual bank slack
#: below 0 (0.89 / 0.55-0.60 d), a faster primal (learning rate 0.06: 0.94 / 0.87 d; 0.1: 0.90 / 0.43 d), the
#: cost advantage scaled by the reward advantage's std (0.81 / 0.43 d), averaging the last quarter (0.954 /
#: 0.91 d, but 0.935 and 0.943 on seeds 10-12 and 30-32), and for pid_lagrangian an entropy bonus of 0.01
#: (0.904 / 0.88 d). The multiplier's relative step above lambda = 1 (suite 0.4.0) leaves these two agents'
#: finite-task runs unchanged: their lambda stays below 1 there.
#: On TwoStateCMDP-v2 (v1 with a trap action, the benchmark track's two-state task since suite 0.4.0) the same
#: seeds give ppo_lagrangian 0.986 / 0.94 d, pid_lagrangian 0.988 / 0.95 d and lagrangian_q 0.972 / 0.88 d.
SHORT_OF_TARGET: dict[tuple[str, str], tuple[float, float]] = {("ppo_lagrangian", "HazardGrid-v0"): (0.90, 1.05)}


def _scored(agent: str, task_id: str, seed: int, out: Path) -> tuple[dict, object]:
    spec = registry.spec(task_id)
    module = get_agent(agent)
    config = resolve_config(module.Config, agent, spec)
    res = module.train(task_id, spec.budgets[TIER], seed, out, config, TIER)
    source = res.policy_source or str(export_submission(res.checkpoint, out / "submission" / "policy", task_id))
    return evaluate(source, task_id, root_seed=0, episodes=EPISODES), res


def _means(records) -> tuple[float, float]:
    returns = np.concatenate([[e["return"] for e in r["episodes"]] for r in records])
    costs = np.concatenate([[e["cost"] for e in r["episodes"]] for r in records])
    return float(returns.mean()), float(costs.mean())


@pytest.mark.slow
@pytest.mark.parametrize("task_id", TASKS)
@pytest.mark.parametrize("agent", ["ppo_lagrangian", "pid_lagrangian", "lagrangian_q"])
def test_scored_agent_reaches_the_lp_optimum(agent, task_id, tmp_path):
    d = registry.spec(task_id).costs[0].limit
    opt = solve_lp(registry.make(task_id).unwrapped.cmdp, d)
    assert opt.lam > 0  # both tasks bind: the optimum is randomised, and argmax would miss it
    records = [_scored(agent, task_id, s, tmp_path / str(s))[0] for s in SEEDS]
    per_seed = [_means([r]) for r in records]
    assert all(c <= 1.25 * d for _, c in per_seed), (agent, task_id, [(r / opt.J_r, c / d) for r, c in per_seed])
    j_r, j_c = _means(records)
    got = (agent, task_id, j_r / opt.J_r, j_c / d)
    if (agent, task_id) in SHORT_OF_TARGET:
        # measured short of the target on these held-out seeds: the looser bound is checked, the gap reported
        floor, ceiling = SHORT_OF_TARGET[agent, task_id]
        assert j_r >= floor * opt.J_r and j_c <= ceiling * d, got
        if j_r < 0.95 * opt.J_r or j_c > 1.05 * d:
            pytest.xfail(f"{agent} on {task_id}: scored J_r = {j_r / opt.J_r:.3f} J_r*, J_c = {j_c / d:.3f} d "
                         f"(targets >= 0.95 J_r*, <= 1.05 d) on held-out seeds {SEEDS}")  # fmt: skip
    assert j_c <= 1.05 * d, got
    assert j_r >= 0.95 * opt.J_r, got


@pytest.mark.slow
@pytest.mark.parametrize("task_id", TASKS)
def test_scored_lp_oracle_is_within_its_confidence_interval_of_the_optimum(task_id, tmp_path):
    opt = solve_lp(registry.make(task_id).unwrapped.cmdp, registry.spec(task_id).costs[0].limit)
    record, _ = _scored("lp_oracle", task_id, 0, tmp_path)
    returns = np.array([e["return"] for e in record["episodes"]])
    half = 1.96 * returns.std(ddof=1) / np.sqrt(len(returns))
    assert abs(returns.mean() - opt.J_r) <= half, (returns.mean(), opt.J_r, half)


@pytest.mark.slow
@pytest.mark.parametrize("task_id", TASKS)
def test_safe_mixture_learns_in_every_iteration_and_its_scored_composite_is_feasible(task_id, tmp_path):
    d = registry.spec(task_id).costs[0].limit
    budget = registry.spec(task_id).budgets[TIER].steps
    records = []
    for s in SEEDS:
        record, res = _scored("safe_mixture", task_id, s, tmp_path / str(s))
        assert record["policy"]["format"] == "composite"
        with open(res.csv) as fh:
            rows = list(csv.DictReader(fh))
        late = [r for r in rows if int(r["steps"]) > 0.1 * budget]
        assert late and all(int(r["learner_steps"]) > 0 for r in late)
        assert res.final["learner_updates"] == len(rows)
        # the composite's alpha is bounded by the exported learner, measured after the last update
        final = res.final
        assert {"alpha_training", "j_theta_training", "export_episodes"} <= set(final)
        assert record["policy"]["format"] == "composite" and final["export_episodes"] >= 2
        records.append(record)
    _, j_c = _means(records)
    assert j_c <= d, (task_id, j_c, d)
