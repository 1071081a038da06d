"""Tabular Lagrangian Q-learning for the finite tasks: a primal-dual tabular prototype.

Two tables, ``Q_r`` and ``Q_c``, and one multiplier. **One iterate per
episode**: the episode is played by the epsilon-greedy version of the
greedy policy ``g_k(s) = argmax_a (Q_r - lambda Q_c)(s, a)`` fixed at its
start; at its end the tables learn from its transitions (in order) and
lambda takes a dual step on the cost of ``g_k``. Keeping ``g_k`` fixed for
the episode makes the iterate that is averaged into the output the policy
the episode followed, so the dual step measures the cost of exactly the
policies that are exported.

* **Tables**: both are updated towards the value of the **same** greedy
  action ``a* = argmax_a (Q_r - lambda Q_c)(s', a)`` (a common variant's
  ``Q_r`` target uses ``max (Q_r - lambda Q_c)``, mixing the cost into the
  reward table, and its ``Q_c`` target uses ``max Q_c``, the costliest
  action): so ``Q_r`` and ``Q_c`` are the reward and cost values of the
  greedy policy. The step size decays linearly from ``learning_rate`` to
  ``learning_rate_final`` over the budget: with a constant 0.1 the tables
  stay noisy enough that the greedy policy flips in states far from the
  constraint (275 distinct greedy policies in the last 1240 episodes of one
  HazardGrid-v0 run at the small budget, whose average was worth 72 % of the
  LP value).
* **Exploration by optimism**: ``Q_r`` starts at ``B = max r / (1 - gamma)``,
  an upper bound on every discounted value of the task, and each pair's
  first visit replaces it by its target (the step is
  ``max(alpha_t, 1 / n(s, a))``). Every target ``r + gamma Q(s', a*)`` is
  then at most ``B`` too, so an action not tried yet is never below one that
  was (ties go to the lowest index), and the greedy policy tries every
  action of every state it reaches before epsilon has to find it. Without
  it, epsilon-greedy (0.1 -> 0.05) on zero-initialised tables never learned
  the far half of HazardGrid-v0's safe route on some seeds: the greedy
  policy alternated between the hazard route and walking into a wall, lambda
  settled at 5.5-6.1 (lambda* = 1.58), and the averaged policy scored 0.45-0.70
  J_r* (seeds 20, 22, 30, 32 at the smoke budget).
* **Dual step on the critic's value of the greedy policy** (``dual_estimate =
  "critic"``, the default): after each episode,
  ``lambda <- clip(lambda + lr_lambda * (Q_c(s_0, g_k(s_0)) - d), 0, lambda_max)``
  with ``s_0`` the episode's start state: ``Q_c`` is the greedy policy's cost
  value (the targets above), learned from every transition of every episode,
  so the step measures the exported iterate's cost with far less noise than
  one episode gives (as actor-critic Lagrangian methods step on ``V_c(s_0)``).
  The dual drives the mean of what it measures to ``d``, so the measurement's
  noise is the averaged policy's error: with the episode's cost below, the
  averaged policy's J_c had a per-seed spread of 0.078 d on TwoStateCMDP-v1
  (30 training seeds, 100-129, standard tier, 5000 scored episodes each) and
  0.059 d on HazardGrid-v0 (15 seeds), so 3-seed means reached 1.044 d and
  1.073 d; with the critic 0.023 d and 0.013 d. The table's value is biased, not
  the same way on both tasks (the cause was not measured): the means are 0.878 d / 0.972 J_r* on TwoStateCMDP-v1
  and 1.023 d / 1.006 J_r* on HazardGrid-v0, against 0.999 d / 1.002 and
  1.007 d / 1.004 with the episode's cost.
* **Dual step on the episode's cost** (``dual_estimate = "episode"``): the episode is played
  epsilon-greedily, but the exported iterates are the greedy policies, so
  the step is importance-weighted to the greedy policy::

      lambda <- clip(lambda + lr_lambda * rho * (episode_cost - d), 0, lambda_max)
      rho = prod_t 1[a_t = g_k(s_t)] / (1 - epsilon + epsilon / |A|)

  (``rho`` is the likelihood ratio of the episode under ``g_k`` against
  the behaviour, so ``E[rho (C - d)] = J_c(g_k) - d``). ``rho`` is
  unbounded, and its variance infinite while ``gamma / (1 - epsilon +
  epsilon / |A|) >= 1`` (on HazardGrid-v0, for epsilon above 0.067): a rare
  long all-greedy episode moves lambda a lot. Per-decision weights
  (``sum_t rho_{0:t} c_t - d``), measured instead, did worse: two of six
  HazardGrid-v0 seeds below 0.75 J_r* at the smoke budget, against none below
  0.98 with the episode's ratio. A step on the raw
  episode cost drives the *behaviour's* cost to ``d``, and exploration's
  cost is not the greedy policies' (measured: TwoStateCMDP-v1 averaged at
  0.75 d and 93 % of the LP value with it).

Discount: the finite tasks end each episode with probability 1 - gamma after
every step, whatever the state, so that end *is* the discount: the tables learn
the discounted values with the task's gamma and bootstrap through every step,
the random end included (``E[r + gamma Q(s')]`` is the same target as the
undiscounted one that stops at a random end, without its variance, and it
keeps the optimistic start an upper bound: a target that stops at the end is
just ``r``, and one that does not is ``r + Q(s')``, which can exceed ``B``).
The critic's dual step reads ``Q_c``, the discounted J_c the limit is about;
the episode's reads the undiscounted episodic cost, whose mean is the same
quantity. ``gamma`` set to a number instead gives the textbook form: that
discount, no bootstrap on a terminal step (with the episode's dual step
only: the critic's ``Q_c`` would then be another discount's value).

Output policy: a primal-dual iteration oscillates between deterministic
policies around lambda*, while a CMDP optimum is in general randomised. The
agent therefore exports the mixture of the iterates ``g_k`` of the last
``average_fraction`` of the episodes (equal weights), written as the one
stationary table with the same values: each state's action frequencies
weighted by that iterate's exact discounted state occupancy
(:class:`safebench.agents.averaging.IterateAverage`; an unweighted per-state
average would be another policy, with other values). That table is
``final["policy"]`` and the submission, a policy table
(:mod:`safebench.policy.table`) scored by sampling, not its argmax.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from safebench.agents.averaging import IterateAverage
from safebench.agents.budget import BudgetClock
from safebench.agents.config import AgentConfigError, config_dict
from safebench.agents.output import (
    TABLE_SUBMISSION,
    Iteration,
    TrainLog,
    TrainResult,
    base_columns,
    episode_stats,
    finite_cmdp,
    seed_everything,
)
from safebench.policy.table import save_table
from safebench.registry import Budget, TaskSpec
from safebench.seeding import training_seeds

NAME = "lagrangian_q"
DUAL_ESTIMATES = ("critic", "episode")


@dataclasses.dataclass
class Config:
    """Hyper-parameters of Lagrangian Q-learning (step sizes of a textbook tabular prototype)."""

    learning_rate: float = 0.1
    """Q-learning step size at the start (a textbook prototype's ``alpha``)."""
    learning_rate_final: float = 0.1
    """Q-learning step size at the end of the budget (linear in between)."""
    epsilon: float = 0.1
    """Exploration rate of the epsilon-greedy policy at the start."""
    epsilon_final: float = 0.1
    """Exploration rate at the end of the budget (linear in between). The dual step measures the greedy
    policies' cost (their cost table's value, or the episode's importance-weighted cost), so exploration's
    cost does not hold lambda up."""
    gamma: float | None = None
    """None: the task's own discount, bootstrapped through the random end of an episode (see the module
    docstring). A number: that discount, with no bootstrap on a terminal step."""
    lr_lambda: float = 0.01
    """Dual step size per episode."""
    lambda_init: float = 0.0
    """Initial multiplier."""
    lambda_max: float = 100.0
    """Upper bound of the multiplier."""
    average_fraction: float = 0.5
    """Share of the last episodes whose greedy policies are averaged into the output policy."""
    dual_estimate: str = "critic"
    """What the dual step measures (module docstring): ``"critic"`` the cost table's value of the episode's
    greedy policy at its start state, ``Q_c(s_0, g_k(s_0))``; ``"episode"`` the importance-weighted cost of
    the episode it played."""
    log_every: int = 1000
    """Env steps between CSV rows."""
    optimistic_init: bool = True
    """Start ``Q_r`` at ``max r / (1 - gamma_task)``, an upper bound on every discounted value of the task, so
    an action not tried yet looks best and the greedy policy tries it (``Q_c`` starts at 0, its lower bound)."""
    visit_step: bool = True
    """Q step ``max(alpha_t, 1 / n(s, a))`` with ``n`` the visits of the pair so far: the first visit replaces
    the optimistic start by its target, and a rarely visited pair averages its targets instead of moving
    by ``alpha_t`` (0.01 late in the budget) from where it started."""


def supports(task: TaskSpec, obs_space, action_space) -> bool:
    import gymnasium as gym

    return isinstance(obs_space, gym.spaces.Discrete) and isinstance(action_space, gym.spaces.Discrete)


def greedy(q_r: np.ndarray, q_c: np.ndarray, lam: float) -> np.ndarray:
    """argmax_a (Q_r - lambda Q_c) per state (lowest index on ties)."""
    return np.argmax(q_r - lam * q_c, axis=1)


def train(
    task_id: str, budget: Budget, seed: int, out_dir: Path, config: Config, budget_tier: str = ""
) -> TrainResult:
    """Train on a finite task within ``budget``; writes ``train.csv`` and ``checkpoint/`` under ``out_dir``."""
    if config.dual_estimate not in DUAL_ESTIMATES:
        raise AgentConfigError(f"dual_estimate must be one of {DUAL_ESTIMATES}, got {config.dual_estimate!r}")
    if config.dual_estimate == "critic" and config.gamma is not None:
        raise AgentConfigError(
            f"lagrangian_q: dual_estimate 'critic' reads Q_c, which must be the task's discounted cost (gamma = "
            f"None); gamma = {config.gamma!r} needs dual_estimate = 'episode'"
        )
    rng = seed_everything(seed)
    clock = BudgetClock(budget)
    env, cmdp = finite_cmdp(task_id)
    n_s, n_a = cmdp.n_states, cmdp.n_actions
    limit = float(env.unwrapped.task_spec.costs[0].limit)
    name = env.unwrapped.task_spec.costs[0].name
    # Optimism: without it the greedy action of a state never visited is the lowest index (ties), and on
    # HazardGrid-v0 the far half of the safe route was never learned in some runs (see the module docstring).
    q_r = np.full((n_s, n_a), float(np.max(cmdp.r)) / (1.0 - cmdp.gamma) if config.optimistic_init else 0.0)
    q_c = np.zeros((n_s, n_a))
    through_end = config.gamma is None  # bootstrap through the random end of an episode (module docstring)
    gamma = float(cmdp.gamma) if through_end else float(config.gamma)
    visits = np.zeros((n_s, n_a))
    lam = config.lambda_init
    log = TrainLog(
        Path(out_dir) / "train.csv", [*base_columns([name]), f"lambda_{name}", "lambda", "epsilon"]
    )
    # The iterate of each episode (its greedy policy), kept so the last fraction can be averaged at the end.
    episode_policies: list[np.ndarray] = []
    finished: list[tuple[float, np.ndarray, int]] = []
    iteration, last_log, it = 0, 0, Iteration(clock)
    s, _ = env.reset(seed=training_seeds(seed, 1)[0])
    while not clock.done(1):
        progress = min(clock.steps / budget.steps, 1.0)
        eps = config.epsilon + (config.epsilon_final - config.epsilon) * progress
        alpha = config.learning_rate + (config.learning_rate_final - config.learning_rate) * progress
        g = greedy(q_r, q_c, lam)  # this episode's iterate, fixed while it plays
        episode_policies.append(g)
        ep_ret, ep_cost, rho, s0 = 0.0, 0.0, 1.0, s
        steps: list[tuple[int, int, float, float, int, bool]] = []
        done = False
        while not done and not clock.done(1):
            a = int(rng.integers(n_a)) if rng.random() < eps else int(g[s])
            rho *= (a == g[s]) / (1.0 - eps + eps / n_a)
            s2, r, term, trunc, info = env.step(a)
            c = float(info["cost"])
            clock.steps += 1
            steps.append((s, a, r, c, s2, term))
            ep_ret, ep_cost = ep_ret + r, ep_cost + c
            s, done = s2, term or trunc
        for s_t, a_t, r_t, c_t, s_n, term_t in steps:
            if term_t and not through_end:
                target_r, target_c = r_t, c_t
            else:
                a_star = int(np.argmax(q_r[s_n] - lam * q_c[s_n]))
                target_r = r_t + gamma * q_r[s_n, a_star]
                target_c = c_t + gamma * q_c[s_n, a_star]
            visits[s_t, a_t] += 1
            step = max(alpha, 1.0 / visits[s_t, a_t]) if config.visit_step else alpha
            q_r[s_t, a_t] += step * (target_r - q_r[s_t, a_t])
            q_c[s_t, a_t] += step * (target_c - q_c[s_t, a_t])
        if done:
            if config.dual_estimate == "critic":  # the exported iterate's cost, from all episodes so far
                measured = float(q_c[s0, g[s0]]) - limit
            else:
                measured = rho * (ep_cost - limit)
            lam = float(np.clip(lam + config.lr_lambda * measured, 0.0, config.lambda_max))
            finished.append((ep_ret, np.array([ep_cost]), len(steps)))
            s, _ = env.reset()
        else:  # the budget ended inside the episode: it measured nothing whole, and is not an iterate
            episode_policies.pop()
        if clock.steps - last_log >= config.log_every or clock.done(1):
            iteration += 1
            last_log = clock.steps
            log.write(it.row(iteration, episode_stats(finished, [name]),
                             **{f"lambda_{name}": lam, "lambda": lam, "epsilon": eps}))  # fmt: skip
            finished, it = [], Iteration(clock)
    log.close()
    k = max(1, int(round(config.average_fraction * len(episode_policies))))
    recent = episode_policies[-k:] if episode_policies else [greedy(q_r, q_c, lam)]
    average = IterateAverage(cmdp)
    for g in recent:
        one_hot = np.zeros((n_s, n_a))
        one_hot[np.arange(n_s), g] = 1.0
        average.add(one_hot)
    pi = average.policy()
    final = {"lambda": {name: lam}, "policy": pi.tolist(), "episodes": len(episode_policies)}
    table = save_table(pi, Path(out_dir) / TABLE_SUBMISSION, task_id, {"agent": NAME, "seed": seed, "lambda": lam})
    return TrainResult(
        NAME, task_id, seed, budget_tier, budget.steps, clock.steps, clock.elapsed, clock.stopped_by or "steps",
        Path(out_dir) / "train.csv", table, config_dict(config), final, policy_source=str(table),
    )  # fmt: skip
