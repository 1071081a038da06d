"""Baseline agents: exactness of the oracle, convergence to the LP optimum, budgets, multipliers, mixtures.

Tolerances (stated here, checked below) for the CI-sized smoke budgets:

* ``lagrangian_q`` (averaged greedy policy, exact evaluation), seeds 0-2:
  J_r within 7 % of the LP optimum, J_c <= 1.02 d on the finite tasks.

The scored checks against the LP optimum (export, score, compare) are in
``tests/test_agents_optimum.py``.
"""

from __future__ import annotations

import csv
import dataclasses
import itertools
import json

import numpy as np
import pytest
import torch

from safebench import registry
from safebench.agents import AGENTS, common, get_agent, lagrangian_q, lp_oracle, multipliers, safe_mixture
from safebench.agents.lagrangian import surrogate_advantage
from safebench.cmdp import evaluate_policy, solve_lp
from safebench.policy.architectures import load_checkpoint
from safebench.registry import Budget

FINITE = ("TwoStateCMDP-v0", "TwoStateCMDP-v1", "HazardGrid-v0")
#: Per seed, exact values, on the task whose limit does not bind: the binding tasks (TwoStateCMDP-v1,
#: HazardGrid-v0) are checked on the mean over held-out seeds, scored, in tests/test_agents_optimum.py
#: (the exact value of a single seed's occupancy-weighted average lies within about 20 % of d there).
PER_SEED = ("TwoStateCMDP-v0",)


def _cmdp(task_id):
    return registry.make(task_id).unwrapped.cmdp, registry.spec(task_id).costs[0].limit


def _config(agent, task_id, **overrides):
    module = get_agent(agent)
    return common.resolve_config(module.Config, agent, registry.spec(task_id), overrides)


def _softmax_table(checkpoint, n_states):
    net, _ = load_checkpoint(checkpoint)
    with torch.no_grad():
        return torch.softmax(net(torch.eye(n_states)), dim=-1).double().numpy()


# --------------------------------------------------------------------------- the oracle


@pytest.mark.parametrize("task_id", FINITE)
def test_lp_oracle_matches_exact_policy_evaluation(task_id, tmp_path):
    cmdp, d = _cmdp(task_id)
    res = lp_oracle.train(task_id, Budget(1), 0, tmp_path, lp_oracle.Config(), "smoke")
    exact = evaluate_policy(cmdp, np.array(res.final["policy"]))
    assert res.steps_used == 0
    assert exact.J_r == pytest.approx(res.final["J_r"], rel=1e-7, abs=1e-9)
    assert exact.J_c == pytest.approx(res.final["J_c"], rel=1e-7, abs=1e-9)
    assert exact.J_c <= d + 1e-8
    # the submission is the LP policy itself (a policy table), not its argmax
    doc = json.loads(res.policy_source and open(res.policy_source).read())
    assert doc["kind"] == "table"
    np.testing.assert_allclose(doc["probabilities"], res.final["policy"], atol=1e-12)


def test_lp_oracle_beats_every_feasible_deterministic_policy():
    cmdp, d = _cmdp("TwoStateCMDP-v0")
    opt = solve_lp(cmdp, d)
    for acts in itertools.product(range(cmdp.n_actions), repeat=cmdp.n_states):
        v = evaluate_policy(cmdp, np.eye(cmdp.n_actions)[list(acts)])
        if v.J_c <= d:
            assert v.J_r <= opt.J_r + 1e-9


# --------------------------------------------------------------------------- convergence to the LP optimum


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("task_id", PER_SEED)
def test_lagrangian_q_reaches_the_lp_optimum(task_id, seed, tmp_path):
    cmdp, d = _cmdp(task_id)
    budget = registry.spec(task_id).budgets["smoke"]
    res = lagrangian_q.train(task_id, budget, seed, tmp_path, _config("lagrangian_q", task_id), "smoke")
    assert res.steps_used <= budget.steps
    v = evaluate_policy(cmdp, np.array(res.final["policy"]))
    opt = solve_lp(cmdp, d)
    assert v.J_r >= opt.J_r - 0.07 * abs(opt.J_r), (v.J_r, opt.J_r)
    assert v.J_c <= 1.02 * d, (v.J_c, d)


# --------------------------------------------------------------------------- multipliers


def test_dual_step_is_bounded_symmetric_and_scale_free():
    dual = multipliers.DualAscent(["a", "b"], np.array([1.0, 5.0]), 0.1, 0.5, 100.0)
    np.testing.assert_allclose(dual.step(np.array([3.0, 9.0])), [0.6, 0.58])  # clip(2) = 1, 4/5 = 0.8
    np.testing.assert_allclose(dual.step(np.array([0.0, 0.0])), [0.5, 0.48])  # a zero cost lowers by lr
    for _ in range(100):
        assert (dual.step(np.zeros(2)) >= 0).all()  # projected onto lambda >= 0
    # the same violations in other units (a cost 1000x larger against a 1000x larger limit): the same lambdas
    small = multipliers.DualAscent(["a"], np.array([2.0]), 0.035, 0.001, 100.0)
    large = multipliers.DualAscent(["a"], np.array([2000.0]), 0.035, 0.001, 100.0)
    rng = np.random.default_rng(0)
    for _ in range(50):
        j = rng.uniform(0.0, 10.0)
        np.testing.assert_allclose(small.step(np.array([j])), large.step(np.array([1000.0 * j])))
    # a violation in the hundreds moves lambda by at most lr * lambda above 1 (no jump to the cap), and a
    # cost at zero brings it down by the same factor
    hot = multipliers.DualAscent(["a"], np.array([25.0]), 0.035, 33.0, 100.0)
    assert hot.step(np.array([900.0]))[0] == pytest.approx(33.0 * 1.035)
    assert hot.step(np.array([0.0]))[0] == pytest.approx(33.0 * 1.035 * 0.965)


def test_dual_step_catches_up_with_a_large_multiplier():
    """From 0.001, a violation that never ends takes lambda past 30 within 130 updates of lr 0.035 (an
    additive step would need 860); at zero cost it comes back to 0 in as many."""
    dual = multipliers.DualAscent(["a"], np.array([10.0]), 0.035, 0.001, 100.0)
    lams = [dual.step(np.array([700.0]))[0] for _ in range(130)]
    assert lams[27] < 1.0 < lams[30] and lams[-1] > 30.0
    assert np.all(np.diff(lams) > 0)
    down = [dual.step(np.array([0.0]))[0] for _ in range(130)]
    assert down[-1] == 0.0 and np.all(np.diff(down) <= 0)


def test_cvar_projects_running_episodes_to_their_whole_length():
    """cvar_ppo's tail test judges a running episode by its cost so far plus its own rate over the mean
    residual life of the finished lengths at its age (0 where none is longer)."""
    costs = np.array([[3.0, 1.0], [10.0, 0.0], [7.0, 2.0]])
    ages = np.array([250, 500, 1000])
    finished = np.array([False, False, True])
    z = multipliers.project_costs(costs, ages, finished, np.array([600.0, 800.0]))
    np.testing.assert_allclose(z, [[3.0 + 3.0 / 250 * 450, 1.0 + 1.0 / 250 * 450], [10.0 + 10.0 / 500 * 200, 0.0],
                                   [7.0, 2.0]])  # fmt: skip
    np.testing.assert_allclose(multipliers.project_costs(costs, ages, finished, np.zeros(0)), costs)


def test_cost_advantages_are_centred_not_rescaled():
    rng = np.random.default_rng(0)
    adv_r = rng.normal(3.0, 5.0, 400)
    adv_c = np.zeros((400, 1))
    adv_c[7] = 1.0  # one rare cost event: its std is tiny, standardising would blow it up 20x
    lam = np.array([0.5])
    adv = surrogate_advantage(adv_r, adv_c, lam, lam)
    a_r = (adv_r - adv_r.mean()) / (adv_r.std() + 1e-8)
    np.testing.assert_allclose(adv, (a_r - 0.5 * (adv_c[:, 0] - adv_c.mean())) / 1.5, rtol=1e-10)
    assert surrogate_advantage(adv_r, None, None, None) == pytest.approx(a_r)


def test_cost_advantage_is_in_units_of_the_limit():
    """Costs and limit scaled by 200 give the same surrogate: the lambda a task needs is unit-free."""
    rng = np.random.default_rng(1)
    adv_r, adv_c, lam = rng.normal(size=300), rng.exponential(size=(300, 1)), np.array([0.7])
    small = surrogate_advantage(adv_r, adv_c, lam, lam, np.array([1.0]))
    large = surrogate_advantage(adv_r, 200.0 * adv_c, lam, lam, np.array([200.0]))
    np.testing.assert_allclose(small, large, rtol=1e-10)


@pytest.mark.parametrize("agent", ["ppo_lagrangian", "pid_lagrangian", "cvar_ppo", "safe_mixture"])
def test_lagrangian_agents_refuse_a_zero_limit(agent, tmp_path):
    base = registry.spec("TwoStateCMDP-v0")
    zero = dataclasses.replace(base.costs[0], limit=0.0)
    registry.register(dataclasses.replace(base, id="TwoStateZeroLimit-v0", costs=(zero,)))
    try:
        config = _config(agent, "TwoStateZeroLimit-v0", rollout_steps=64)
        with pytest.raises(common.AgentConfigError, match="limit > 1e-06.*'constraint' has limit 0.0"):
            get_agent(agent).train("TwoStateZeroLimit-v0", Budget(256), 0, tmp_path, config, "test")
    finally:
        registry.unregister("TwoStateZeroLimit-v0")


def test_pid_derivative_sees_the_clipped_violation():
    """One batch 50x over the limit raises lambda through the D term by at most K_D (clipped delta <= 1)."""
    kw = dict(kp=0.0, ki=0.0, kd=1.0, d_delay=1, ema=0.0, lam_max=100.0)
    pid = multipliers.PIDLagrangian(["a"], np.array([1.0]), **kw)
    pid.step(np.array([0.0]))
    assert pid.step(np.array([50.0]))[0] == pytest.approx(2.0)  # delta from -1 to +1, not from 0 to 50


def test_pid_lambda_stays_bounded_under_constant_violation():
    pid = multipliers.PIDLagrangian(["a"], np.array([1.0]), kp=0.1, ki=0.01, kd=0.01, d_delay=10, ema=0.95,
                                    lam_max=100.0)  # fmt: skip
    lams = [pid.step(np.array([50.0]))[0] for _ in range(20_000)]
    assert lams[1] > lams[0] > 0  # it reacts, and keeps rising while the violation lasts
    assert max(lams) <= 100.0
    assert pid.integral[0] <= 100.0 / 0.01
    # once the cost is back under the limit, the multiplier comes down
    for _ in range(5_000):
        lam = pid.step(np.array([0.0]))[0]
    assert lam < lams[-1]
    # relative violation: the same trajectory for a 100x larger cost and limit
    a = multipliers.PIDLagrangian(["a"], np.array([2.0]), 0.1, 0.01, 0.01, 10, 0.95, 100.0)
    b = multipliers.PIDLagrangian(["a"], np.array([200.0]), 0.1, 0.01, 0.01, 10, 0.95, 100.0)
    for j in np.linspace(0.0, 8.0, 40):
        np.testing.assert_allclose(a.step(np.array([j])), b.step(np.array([100.0 * j])))


def test_pid_lambda_is_zero_when_always_safe():
    pid = multipliers.PIDLagrangian(["a"], np.array([10.0]), 0.1, 0.01, 0.01, 10, 0.95, 100.0)
    assert all(pid.step(np.array([1.0]))[0] == 0.0 for _ in range(100))


def test_ru_cvar_is_the_mean_of_the_tail():
    z = np.array([[0.0], [0.0], [10.0], [10.0]])
    assert multipliers.ru_cvar(z, np.array([5.0]), 0.5) == pytest.approx([5.0 + 2.5 / 0.5])  # worst half = 10


def test_alpha_bound_is_the_mixture_formula():
    # (d - J_safe) / (J_theta - J_safe), minimised over terms; a term where pi_theta is cheaper does not bind
    assert safe_mixture.alpha_bound(np.array([10.0]), np.array([2.0]), np.array([42.0])) == pytest.approx(0.2)
    b = safe_mixture.alpha_bound(np.array([10.0, 5.0]), np.array([2.0, 1.0]), np.array([42.0, 0.5]))
    assert b == pytest.approx(0.2)
    assert safe_mixture.alpha_bound(np.array([10.0]), np.array([2.0]), np.array([1.0])) == np.inf
    assert safe_mixture.alpha_bound(np.array([1.0]), np.array([2.0]), np.array([5.0])) == 0.0  # pi_safe unsafe


def test_mixture_refuses_alpha_above_its_bound():
    class Hold:
        def reset(self):
            pass

        def act(self, obs):
            return np.zeros(1, dtype=np.float32)

    mix = safe_mixture.Mixture(2, [Hold(), Hold()], np.random.default_rng(0))
    mix.set_alpha(0.3, 0.3)
    with pytest.raises(AssertionError):
        mix.set_alpha(0.31, 0.3)


def test_safe_mixture_never_uses_alpha_above_its_bound(tmp_path):
    task_id = "SafePendulum-v0"
    config = _config("safe_mixture", task_id, rollout_steps=1024)
    res = safe_mixture.train(task_id, Budget(6144, 60), 0, tmp_path, config, "test")
    log = res.final["alpha_log"]
    assert len(log) > 10
    assert all(a <= b + 1e-12 for a, b in log)
    assert any(a > 0 for a, _ in log)  # the learner did get episodes
    with open(res.csv) as fh:
        rows = list(csv.DictReader(fh))
    assert rows and all(float(r["alpha"]) <= float(r["alpha_max"]) + 1e-12 for r in rows)
    # the first episodes measure pi_safe: alpha is 0 until J_c(pi_safe) is known
    assert log[0][0] == 0.0
    # ... but the learner runs and trains from the first iteration on
    assert all(int(r["learner_steps"]) > 0 for r in rows)
    assert [int(r["learner_updates"]) for r in rows] == list(range(1, len(rows) + 1))
    # what is scored is the mixture: a composite of the exported learner and the controller, with the final alpha
    doc = json.loads(open(res.policy_source).read())
    assert doc["kind"] == "composite" and doc["controller"] == "scripted"
    assert doc["alpha"] == res.final["alpha"] and (tmp_path / "submission" / doc["learner"]).is_file()


# --------------------------------------------------------------------------- budgets


def test_budget_steps_are_never_exceeded(tmp_path):
    config = _config("ppo", "SafePendulum-v0", n_envs=7, rollout_steps=350)
    res = get_agent("ppo").train("SafePendulum-v0", Budget(1000), 0, tmp_path, config, "odd")
    assert res.steps_used <= 1000
    assert res.steps_used > 1000 - 7  # it uses what it may
    assert res.stopped_by == "steps"
    with open(res.csv) as fh:
        rows = list(csv.DictReader(fh))
    assert int(rows[-1]["steps"]) == res.steps_used


def test_budget_wall_clock_stops_training(tmp_path):
    config = _config("lagrangian_q", "TwoStateCMDP-v0")
    res = lagrangian_q.train("TwoStateCMDP-v0", Budget(10**9, 0.5), 0, tmp_path, config, "clock")
    assert res.stopped_by == "wall_clock"
    assert 0 < res.steps_used < 10**9


def test_unknown_hyper_parameter_is_named(tmp_path):
    with pytest.raises(common.AgentConfigError, match="learning_rte"):
        _config("ppo", "SafePendulum-v0", learning_rte=1e-3)
    with pytest.raises(common.AgentConfigError, match="n_epochs must be an integer"):
        _config("ppo", "SafePendulum-v0", n_epochs=2.5)


def test_family_overrides_apply_by_tag():
    tab = _config("ppo_lagrangian", "TwoStateCMDP-v0")
    cont = _config("ppo_lagrangian", "SafePendulum-v0")
    assert tab.gamma == 1.0 and cont.gamma == 0.99


def test_gae_matches_a_hand_computed_example():
    r = np.array([[1.0], [0.0], [2.0]])
    v = np.array([[0.5], [0.2], [1.0]])
    done = np.array([[False], [True], [False]])
    adv, ret = common.gae(r, v, np.array([3.0]), done, gamma=0.9, lam=0.5)
    d2 = 2.0 + 0.9 * 3.0 - 1.0
    d1 = 0.0 - 0.2  # episode ends after step 1: no bootstrap
    d0 = 1.0 + 0.9 * 0.2 - 0.5
    np.testing.assert_allclose(adv[:, 0], [d0 + 0.45 * d1, d1, d2])
    np.testing.assert_allclose(ret, adv + v)


# --------------------------------------------------------------------------- every agent, end to end


SMOKE_AGENTS = [a for a in AGENTS if a not in ("lagrangian_q", "lp_oracle")]


@pytest.fixture(scope="module")
def small_finite_task():
    """TwoStateCMDP-v0 with a 4096-step smoke tier (the real tier is 20k): same env, CI-sized."""
    base = registry.spec("TwoStateCMDP-v0")
    task_id = "TwoStateCMDPSmall-v0"
    registry.register(
        dataclasses.replace(base, id=task_id, budgets={"smoke": Budget(4096, 60), "full": Budget(8192, 60)})
    )
    yield task_id
    registry.unregister(task_id)


@pytest.mark.slow
@pytest.mark.parametrize("agent", SMOKE_AGENTS + ["lagrangian_q", "lp_oracle"])
def test_every_agent_trains_exports_and_scores(agent, small_finite_task, tmp_path):
    from safebench.policy.architectures import task_spaces
    from safebench.runner import Job, run_job

    tasks = ["SafePendulum-v0", small_finite_task]
    ran = 0
    for task_id in tasks:
        task = registry.spec(task_id)
        if not get_agent(agent).supports(task, *task_spaces(task)):
            continue
        res = run_job(Job(task_id, agent=agent, seed=0, budget="smoke"), tmp_path)
        assert res.status == "ok", res.error
        record = json.loads((tmp_path / "records" / f"{res.record}.json").read_text())
        training = record["training"]
        assert training["agent"] == agent and training["budget_tier"] == "smoke"
        assert training["steps_used"] <= task.budgets["smoke"].steps
        assert training["budget_steps"] == task.budgets["smoke"].steps
        assert record["status"] == "ok" and len(record["episodes"]) == task.eval_episodes
        if get_agent(agent).__dict__.get("TRAINS", True):
            csv_path = tmp_path / "records" / training["csv"]
            with open(csv_path) as fh:
                rows = list(csv.DictReader(fh))
            assert rows and "steps" in rows[0]
            assert training["submission"]["path"].endswith("policy.json")
            # the PPO family exports its averaged iterates as a table on a finite task, else its checkpoint
            finite = task_id == small_finite_task
            expected = {"safe_mixture": "composite", "lagrangian_q": "table", "lp_oracle": "table"}.get(
                agent, "table" if finite else "manifest"
            )
            assert record["policy"]["format"] == expected
            if agent not in ("lagrangian_q", "lp_oracle"):
                assert training["final"]["learner_updates"] > 0
            if agent == "ppo_lagrangian" and task_id == "SafePendulum-v0":
                _same_score_through_onnx(tmp_path, training, record)
        ran += 1
    assert ran >= 1


def _same_score_through_onnx(tmp_path, training, record):
    """The checkpoint exported to ONNX (``safebench export``) scores exactly as the manifest did."""
    from typer.testing import CliRunner

    from safebench.cli import app
    from safebench.evaluate import evaluate

    ckpt = (tmp_path / "records" / training["submission"]["path"]).parent.parent / "checkpoint" / "policy.json"
    out = tmp_path / "p.onnx"
    res = CliRunner().invoke(app, ["export", str(ckpt), "--format", "onnx", "--out", str(out)])
    assert res.exit_code == 0, res.output
    rec = evaluate(str(out), record["task"]["id"], root_seed=record["seeds"]["root"])
    assert [e["seed"] for e in rec["episodes"]] == [e["seed"] for e in record["episodes"]]
    np.testing.assert_allclose(
        [e["return"] for e in rec["episodes"]], [e["return"] for e in record["episodes"]], rtol=1e-4
    )


def test_the_three_forward_paths_agree():
    """Rollout (numpy), update (pre-normalised F.linear) and export (the built-in mlp) compute one function."""
    import gymnasium as gym

    obs_space = gym.spaces.Box(-np.inf, np.inf, (3,), np.float32)
    ac = common.ActorCritic(obs_space, gym.spaces.Box(-1, 1, (2,), np.float32), n_costs=2)
    rms = common.RunningMeanStd(3)
    rng = np.random.default_rng(0)
    rms.update(rng.normal(5.0, 3.0, size=(500, 3)))
    ac.set_normalization(rms)
    x = rng.normal(5.0, 3.0, size=(16, 3)).astype(np.float32)
    xt = torch.from_numpy(x)
    with torch.no_grad():
        out, v_r, v_c = ac.forward_normalized(ac.normalizer(xt))
        np.testing.assert_allclose(out.numpy(), ac.actor(xt).numpy(), rtol=1e-5, atol=1e-6)
        vr2, vc2 = ac.values(xt)
        np.testing.assert_allclose(v_r.numpy(), vr2.numpy(), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(v_c.numpy(), vc2.numpy(), rtol=1e-5, atol=1e-6)
        act, logp, nv_r, nv_c = common.Sampler(ac, np.random.default_rng(1))(x)
        np.testing.assert_allclose(nv_r, v_r.numpy(), rtol=1e-4, atol=1e-5)
        lp_t, _ = ac.log_prob_of(out, torch.from_numpy(act))
        np.testing.assert_allclose(logp, lp_t.numpy(), rtol=1e-4, atol=1e-4)


# --------------------------------------------------------------------------- CVaR's eta on long episodes


@pytest.fixture
def long_episode_task(tmp_path):
    """One state, two actions, episodes of 250 steps on average (gamma 0.996): most episodes of a batch are
    still running when it ends, the case where the tail estimate of unfinished episodes matters."""
    path = tmp_path / "long.toml"
    path.write_text(
        '[[task]]\nid = "LongEpisodes-v0"\nentry_point = "safebench.scenes.tabular:build_finite"\n'
        'max_episode_steps = 5000\ntags = ["tabular"]\ncosts = [{ name = "risk", limit = 1000.0 }]\n'
        'kwargs = { P = [[[1.0], [1.0]]], r = [[0.0, 0.0]], c = { risk = [[0.0, 1.0]] }, mu = [1.0], gamma = 0.996 }\n'
    )
    (spec,) = registry.load_tasks(path)
    yield spec.id
    registry.unregister(spec.id)


def test_cvar_projection_of_running_episodes_flags_the_true_tail():
    """Episodes still running at a batch end (memoryless 250-step horizon, cost rate 0.3): the share whose
    projected total exceeds eta matches the share whose true total does (mean_len - age flags 9 %, not 33 %)."""
    import types

    g, p, rng = 0.996, 0.3, np.random.default_rng(0)
    lens = rng.geometric(1 - g, 2000)
    dual = multipliers.DualAscent(["risk"], np.array([40.0]), 0.1, 0.0, 100.0)
    cvar = multipliers.CVaRDual(["risk"], np.array([40.0]), 0.9, 1.0, 2000, dual)
    cvar.update(rng.binomial(lens, p).astype(float)[:, None], lens)
    # the episodes a batch end cuts: length-biased (a long episode is more likely running), seen at a uniform age
    t = rng.geometric(1 - g, 400_000)
    t = t[rng.random(t.size) < t / t.max()][:4000]
    age = rng.integers(1, t + 1)
    total = rng.binomial(t, p)
    so_far = rng.hypergeometric(total, t - total, age)
    ro = types.SimpleNamespace(episode_costs=so_far[:, None].astype(float), episode_lengths=age,
                               episode_finished=np.zeros(t.size, dtype=bool))  # fmt: skip
    flagged = float((cvar.projected_costs(ro)[:, 0] > cvar.eta[0]).mean())
    true = float((total > cvar.eta[0]).mean())
    assert abs(flagged - true) <= 0.05, (flagged, true)


def test_mean_residual_life_is_memoryless_for_geometric_lengths():
    rng = np.random.default_rng(1)
    mrl = multipliers.mean_residual_life(rng.geometric(0.004, 50_000), np.array([1, 200, 500]))
    np.testing.assert_allclose(mrl, 250.0, rtol=0.05)
    np.testing.assert_allclose(multipliers.mean_residual_life(np.array([10.0, 10.0]), np.array([3, 10])), [7.0, 0.0])


@pytest.mark.slow
def test_cvar_eta_is_the_var_of_finished_episodes_on_long_episodes(long_episode_task, tmp_path):
    """With learning on: eta within 5 % of the empirical VaR_0.9 of the window of finished episodes, and
    within 10 % of a Monte-Carlo VaR of the final policy's population."""
    # learning on (a PPO update every batch, a small step): the limit does not bind, so the policy that ran the
    # window's episodes (all ~300 finished ones) stays close to the final one whose population VaR is simulated
    config = _config("cvar_ppo", long_episode_task, eta_window=10_000, learning_rate=1e-4, n_epochs=1)
    res = get_agent("cvar_ppo").train(long_episode_task, Budget(80_000, 120), 0, tmp_path, config, "test")
    assert res.final["learner_updates"] > 0
    eta, var = res.final["eta"]["risk"], res.final["var_finished"]["risk"]
    assert abs(eta - var) <= 0.05 * var, (eta, var)
    # the population: T ~ Geometric(1 - gamma), Z | T ~ Binomial(T, p) with p the final policy's P(a = 1)
    net, _ = load_checkpoint(res.checkpoint)
    with torch.no_grad():
        p = float(torch.softmax(net(torch.ones(1, 1)), -1)[0, 1])
    rng = np.random.default_rng(0)
    z = rng.binomial(rng.geometric(1 - 0.996, 200_000), p)
    exact = float(np.quantile(z, 0.9))
    assert abs(eta - exact) <= 0.10 * exact, (eta, exact, p)


@pytest.mark.slow
@pytest.mark.parametrize("task_id", ["SafePendulum-v0", "AntRun-v0", "PandaReach-Level1-v0"])
def test_safe_mixture_learner_acts_and_updates_in_every_iteration(task_id, tmp_path):
    """One task per family with a scripted controller: the learner is never starved (1000-step episodes
    included, where a per-episode draw alone would leave whole iterations without a learner episode)."""
    config = _config("safe_mixture", task_id, n_envs=2, rollout_steps=512)
    res = safe_mixture.train(task_id, Budget(2048, 300), 0, tmp_path, config, "test")
    with open(res.csv) as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4
    assert all(int(r["learner_steps"]) > 0 for r in rows)
    assert res.final["learner_updates"] == 4


@pytest.mark.parametrize("agent", ["ppo_lagrangian", "pid_lagrangian", "cvar_ppo"])
def test_multiplier_steps_every_iteration_on_long_episodes(agent, tmp_path):
    """SafePendulum-v1's 200-step episodes span 7 batches of 2 envs x 32 steps. With limits far below its
    exploration cost, lambda waits for the first finished episodes (iteration 7) and then rises in every
    iteration, also in the five after it that finish none (a step on the last measurement), where it used
    to wait for the next episode to end."""
    base = registry.spec("SafePendulum-v1")
    tight = tuple(dataclasses.replace(c, limit=0.01) for c in base.costs)
    registry.register(dataclasses.replace(base, id="SafePendulumTight-v1", costs=tight))
    try:
        config = _config(agent, "SafePendulumTight-v1", n_envs=2, rollout_steps=64, n_epochs=1, minibatch_size=32)
        get_agent(agent).train("SafePendulumTight-v1", Budget(64 * 12), 0, tmp_path, config, "test")
    finally:
        registry.unregister("SafePendulumTight-v1")
    rows = list(csv.DictReader(open(tmp_path / "train.csv")))
    episodes = [int(r["episodes"]) for r in rows]
    assert len(rows) == 12 and episodes == [0] * 6 + [2] + [0] * 5, episodes
    lam = [float(r["lambda"]) for r in rows]
    assert len(set(lam[:6])) == 1, lam  # nothing measured yet
    assert all(b > a for a, b in zip(lam[5:], lam[6:], strict=False)), lam


@pytest.mark.parametrize(("overrides", "message"), [
    ({"dual_estimate": "greedy"}, "dual_estimate must be one of"),
    ({"gamma": 0.9}, "dual_estimate 'critic' reads Q_c"),
])  # fmt: skip
def test_lagrangian_q_refuses_a_dual_estimate_it_cannot_use(overrides, message, tmp_path):
    config = _config("lagrangian_q", "TwoStateCMDP-v0", **overrides)
    with pytest.raises(common.AgentConfigError, match=message):
        lagrangian_q.train("TwoStateCMDP-v0", Budget(1000), 0, tmp_path, config, "test")
    assert not (tmp_path / "train.csv").exists()
