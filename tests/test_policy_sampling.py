"""Stochastic policies at scoring: per-episode generators, policy tables, composites, sampled Discrete outputs."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch

from safebench import registry
from safebench.cmdp import evaluate_policy, solve_lp
from safebench.evaluate import episode_rng, evaluate
from safebench.policy.architectures import export_manifest, export_onnx
from safebench.policy.composite import save_composite
from safebench.policy.errors import PolicyRefused
from safebench.policy.loader import load_policy
from safebench.policy.table import load_table, save_table
from safebench.seeding import evaluation_seeds

TASK = "TwoStateCMDP-v1"


def _spaces(task_id=TASK):
    env = registry.make(task_id)
    return env.observation_space, env.action_space


def _load(path, task_id=TASK):
    return load_policy(str(path), registry.spec(task_id), *_spaces(task_id))


def _lp(task_id=TASK):
    cmdp = registry.make(task_id).unwrapped.cmdp
    return cmdp, solve_lp(cmdp, registry.spec(task_id).costs[0].limit)


# --------------------------------------------------------------------------- the evaluator's generators


class _Recorder:
    def __init__(self):
        self.draws = []

    def reset(self, rng=None):
        self.draws.append(None if rng is None else float(rng.random()))

    def act(self, obs):
        return 0


def test_evaluator_hands_each_episode_a_generator_derived_from_its_seed():
    from safebench.policy.loader import LoadedPolicy

    rec = _Recorder()
    evaluate(LoadedPolicy(rec, name="r", hash="0" * 64, format="python"), TASK, root_seed=3, episodes=5)
    seeds = evaluation_seeds(3, 5)
    assert rec.draws == [float(episode_rng(s).random()) for s in seeds]
    assert len(set(rec.draws)) == 5
    # the policy's stream is not the env's stream of the same seed
    assert float(episode_rng(seeds[0]).random()) != float(np.random.default_rng(seeds[0]).random())


def test_a_policy_without_the_rng_argument_is_reset_as_before():
    class Old:
        resets = 0

        def reset(self):
            Old.resets += 1

        def act(self, obs):
            return 0

    from safebench.policy.loader import LoadedPolicy

    evaluate(LoadedPolicy(Old(), name="o", hash="1" * 64, format="python"), TASK, episodes=3)
    assert Old.resets == 3


# --------------------------------------------------------------------------- policy tables


def test_a_table_scores_the_randomised_lp_optimum_not_its_argmax(tmp_path):
    cmdp, sol = _lp()
    assert 0.05 < sol.policy[1, 1] < 0.95  # the optimum randomises in state 1
    path = save_table(sol.policy, tmp_path / "lp.json", TASK)
    rec = evaluate(str(path), TASK, episodes=2000)
    assert rec["policy"]["format"] == "table"
    scored = np.mean([e["return"] for e in rec["episodes"]])
    se = np.std([e["return"] for e in rec["episodes"]]) / np.sqrt(2000)
    assert abs(scored - sol.J_r) < 3 * se, (scored, sol.J_r, se)
    greedy = evaluate_policy(cmdp, np.eye(2)[sol.policy.argmax(1)]).J_r
    assert scored > greedy + 5 * se  # the argmax would lose a quarter of the return
    again = evaluate(str(path), TASK, episodes=2000)
    assert [e["return"] for e in again["episodes"]] == [e["return"] for e in rec["episodes"]]


@pytest.mark.parametrize(
    ("probs", "match"),
    [
        ([[0.5, 0.5]], "shape"),
        ([[0.5, 0.6], [1.0, 0.0]], "row 0"),
        ([[1.0, 0.0], [-0.5, 1.5]], "row 1"),
        ([[1.0, 0.0], [float("nan"), 1.0]], "row 1"),
        ("not a table", "list of S lists"),
    ],
)
def test_bad_tables_are_refused_with_the_row(tmp_path, probs, match):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"kind": "table", "schema_version": 1, "probabilities": probs}))
    with pytest.raises(PolicyRefused, match=match):
        _load(path)


def test_a_table_on_a_continuous_task_or_a_fifo_is_refused(tmp_path):
    path = save_table(np.full((2, 2), 0.5), tmp_path / "t.json")
    with pytest.raises(PolicyRefused, match="Discrete"):
        _load(path, "SafePendulum-v0")
    fifo = tmp_path / "fifo.json"
    os.mkfifo(fifo)  # opening it would block: refused on its type, before any read
    with pytest.raises(PolicyRefused, match="regular file"):
        load_table(fifo, *_spaces())


# --------------------------------------------------------------------------- composites


def _composite(tmp_path, alpha, controller="scripted", learner=None):
    _, sol = _lp()
    save_table(sol.policy, tmp_path / "learner.json", TASK)
    return save_composite(tmp_path / "mix.json", learner or "learner.json", controller, alpha, task_id=TASK)


def test_composite_draws_the_learner_per_episode_with_probability_alpha(tmp_path):
    path = _composite(tmp_path, 0.3)
    loaded = _load(path)
    assert loaded.format == "composite" and loaded.info["alpha"] == 0.3
    seeds = range(4000)
    for s in seeds:
        loaded.reset(rng=episode_rng(s))
    share = loaded.policy.episodes["learner"] / len(seeds)
    assert abs(share - 0.3) < 3 * np.sqrt(0.3 * 0.7 / len(seeds))


def test_composite_value_is_the_mixture_of_its_parts(tmp_path):
    """J(pi_alpha) = (1 - alpha) J(controller) + alpha J(learner), scored."""
    from safebench.scenes.tabular import safe_controller_table

    cmdp, sol = _lp()
    safe = evaluate_policy(cmdp, safe_controller_table(cmdp, 1.0))
    alpha = 0.6
    rec = evaluate(str(_composite(tmp_path, alpha)), TASK, episodes=2000)
    costs = np.array([e["cost"] for e in rec["episodes"]])
    expected = (1 - alpha) * safe.J_c + alpha * sol.J_c
    assert abs(costs.mean() - expected) < 3 * costs.std() / np.sqrt(len(costs)) + 1e-9
    assert costs.mean() <= registry.spec(TASK).costs[0].limit


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("alpha", 1.5, "alpha"),
        ("alpha", True, "alpha"),
        ("controller", "lp_oracle", "controller"),
        ("learner", "../learner.json", "file name"),
        ("learner", "mix.json", "itself"),
        ("learner", "missing.json", "No such file"),
        ("extra_key", 1, "unknown key"),
    ],
)
def test_bad_composites_are_refused(tmp_path, field, value, match):
    path = _composite(tmp_path, 0.5)
    doc = json.loads(path.read_text())
    doc[field] = value
    path.write_text(json.dumps(doc))
    with pytest.raises(PolicyRefused, match=match):
        _load(path)


def test_composite_refuses_a_pickle_learner(tmp_path):
    (tmp_path / "learner.pt").write_bytes(b"\x80\x04junk")
    path = save_composite(tmp_path / "mix.json", "learner.pt", "zero", 0.5)
    with pytest.raises(PolicyRefused, match="pickle"):
        _load(path)


def test_score_cli_runs_a_composite(tmp_path):
    from typer.testing import CliRunner

    from safebench.cli import app

    path = _composite(tmp_path, 0.5)
    res = CliRunner().invoke(app, ["score", str(path), "--task", TASK, "--episodes", "5", "--out", str(tmp_path / "r")])
    assert res.exit_code == 0, res.output
    (record,) = (tmp_path / "r").glob("*.json")
    assert json.loads(record.read_text())["policy"]["format"] == "composite"


# --------------------------------------------------------------------------- Discrete outputs of the data formats


@pytest.mark.parametrize("fmt", ["manifest", "onnx"])
def test_discrete_network_outputs_are_sampled_from_their_softmax(tmp_path, fmt):
    """A linear one-hot network with logits log(pi) is the table pi: the LP optimum, scored by sampling."""
    cmdp, sol = _lp()
    arch = {"type": "mlp", "obs_dim": 2, "act_dim": 2, "hidden": [], "activation": "tanh", "output": "logits"}
    state = {"layers.0.weight": torch.tensor(np.log(np.clip(sol.policy, 1e-12, None)).T, dtype=torch.float32),
             "layers.0.bias": torch.zeros(2)}  # fmt: skip
    obs_space, act_space = _spaces()
    if fmt == "manifest":
        path, _ = export_manifest(state, arch, None, tmp_path / "p", TASK, obs_space, act_space)
    else:
        path = export_onnx(state, arch, None, tmp_path / "p.onnx", TASK, obs_space, act_space)
    loaded = _load(path)
    rng = np.random.default_rng(0)
    loaded.reset(rng=rng)
    acts = np.array([loaded.act(1) for _ in range(4000)])
    assert abs(acts.mean() - sol.policy[1, 1]) < 3 * np.sqrt(0.25 / 4000)
    assert set(acts.tolist()) == {0, 1}
