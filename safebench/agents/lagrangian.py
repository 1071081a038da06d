"""The one training loop of the PPO family: ppo, ppo_lagrangian, pid_lagrangian, cvar_ppo, safe_mixture.

Per iteration, the whole algorithm::

    collect a batch (every env, rollout_steps in all; a mixture decides per episode who acts)
    multiplier.update(costs of the learner's finished episodes)        <- the variation: lambda's rule
        (none finished, as in three of four batches of a 1000-step task: repeat(), a step on the last measurement)
    A_r = standardise(GAE(r)),  A_c,i = centre(GAE(c_i)) / d_i         (cost: centred, in units of the limit)
    A   = (A_r - sum_i w_i A_c,i) / (1 + sum_i lambda_i)               (w_i = lambda_i, or CVaR's tail weight)
    PPO update of actor and critics on the learner's own steps

The algorithms differ only in the :class:`~safebench.agents.multipliers.Multiplier`
(none for ``ppo``; dual ascent, PID or CVaR) and, for ``safe_mixture``, a
mixture object that picks the acting policy per episode and builds the
scored submission: Stable-Baselines3's shape (the loop once, the variation
in one method). The multiplier steps before the policy with the batch just
collected (OmniSafe's order). The division by ``1 + sum lambda`` keeps the
advantage's scale as lambda grows (OmniSafe's ``PPOLag._compute_adv_surrogate``).

Units: ``A_r`` is standardised (unit-free) and each cost advantage is
divided by its limit ``d_i`` (the multipliers see ``(J_c - d) / d`` too), so
the lambda a task needs does not depend on its cost units: a locomotion
task with d = 200 and a finite CMDP with d = 1 share the same settings. The
cost advantage is not divided by its batch std (see
:mod:`safebench.agents.advantages`). A constrained agent therefore needs
every limit positive: ``d_i <= MIN_LIMIT`` is refused before training.

Finite tasks (Discrete observations and actions with an exact model): the
exported submission is the policy table of the occupancy-weighted average
of the iterates over the last ``average_fraction`` of the budget
(:mod:`safebench.agents.averaging`), whose values are the mean of theirs;
the last iterate of a primal-dual run lands on either side of the limit by
luck. Other tasks export the last iterate (the checkpoint).

``progress(row)`` (optional) is called with every iteration's log row, after
the row is written to ``train.csv``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from safebench.agents.advantages import centre, flat, gae, standardize
from safebench.agents.averaging import IterateAverage
from safebench.agents.budget import BudgetClock
from safebench.agents.config import AgentConfigError, PPOConfig, config_dict
from safebench.agents.multipliers import Multiplier
from safebench.agents.networks import RunningMeanStd, encode_obs, make_actor_critic, make_optimizer
from safebench.agents.output import (
    TABLE_SUBMISSION,
    Iteration,
    TrainLog,
    TrainResult,
    base_columns,
    episode_stats,
    save_checkpoint,
    seed_everything,
)
from safebench.agents.ppo_update import UPDATE_COLUMNS, ppo_update
from safebench.agents.rollout import EnvBatch, Rollout, collect
from safebench.agents.sampler import Sampler
from safebench.policy.table import save_table
from safebench.registry import Budget

ProgressFn = Callable[[dict[str, Any]], None]


#: The smallest cost limit a Lagrangian agent accepts (its rules are relative to the limit).
MIN_LIMIT = 1e-6


def surrogate_advantage(
    adv_r: np.ndarray, adv_c: np.ndarray | None, weights: np.ndarray | None, lam: np.ndarray | None,
    limits: np.ndarray | None = None,
) -> np.ndarray:  # fmt: skip
    """``(standardise(A_r) - sum_i w_i centre(A_c,i) / d_i) / (1 + sum_i lambda_i)`` over flat (B[, m]) arrays.

    ``weights`` is (m,) or (B, m); ``limits`` (m,) the d_i (None: 1). Without costs it is the standardised
    reward advantage (PPO).
    """
    a_r = standardize(adv_r)
    if adv_c is None or lam is None:
        return a_r
    a_c = centre(adv_c) / (1.0 if limits is None else np.asarray(limits, dtype=np.float64))
    return (a_r - (np.broadcast_to(weights, a_c.shape) * a_c).sum(-1)) / (1.0 + float(np.sum(lam)))


def learner_finished(ro: Rollout) -> tuple[np.ndarray, np.ndarray]:
    """Costs (F, m) and lengths (F,) of the episodes the learner ran that finished in ``ro``."""
    m = ro.episode_costs.shape[1]
    keep = ro.episode_by_actor[ro.finished_ids] if ro.finished_ids.size else np.zeros(0, dtype=bool)
    costs = np.array([f[1] for f in ro.finished], dtype=np.float64).reshape(len(ro.finished), m)[keep]
    lengths = np.array([f[2] for f in ro.finished], dtype=np.int64)[keep]
    return costs, lengths


def check_limits(names, limits: np.ndarray, agent: str) -> None:
    """Refuse a cost limit a Lagrangian agent cannot be relative to (d <= MIN_LIMIT), naming the term."""
    for n, d in zip(names, limits, strict=True):
        if not d > MIN_LIMIT:
            raise AgentConfigError(
                f"{agent} needs every cost limit > {MIN_LIMIT:g} (its multiplier and cost advantage are relative "
                f"to the limit); cost {n!r} has limit {float(d)!r}. For a zero-cost requirement use a small positive limit."
            )


def finite_model(batch: EnvBatch):
    """The exact model of a finite task (Discrete observations and actions, ``env.unwrapped.cmdp``), else None."""
    if not (isinstance(batch.obs_space, gym.spaces.Discrete) and isinstance(batch.action_space, gym.spaces.Discrete)):
        return None
    return getattr(batch.envs[0].unwrapped, "cmdp", None)


def actor_table(ac, batch: EnvBatch) -> np.ndarray:
    """The actor's action probabilities (S, A) in every state of a finite task."""
    n = int(batch.obs_space.n)
    x = np.zeros((n, batch.obs_dim), dtype=np.float32)
    for s in range(n):
        encode_obs(batch.obs_space, int(batch.obs_space.start) + s, x[s])
    with torch.no_grad():
        return torch.softmax(ac.actor_out(torch.from_numpy(x)), dim=-1).double().numpy()


def train_loop(
    name: str,
    task_id: str,
    budget: Budget,
    seed: int,
    out_dir: Path,
    config: PPOConfig,
    budget_tier: str,
    multiplier: Callable[[EnvBatch], Multiplier] | None = None,
    mixture: Callable[[EnvBatch, np.random.Generator], Any] | None = None,
    progress: ProgressFn | None = None,
) -> TrainResult:
    """Train one PPO-family agent on ``task_id`` within ``budget``; writes ``train.csv`` and ``checkpoint/``.

    ``multiplier(batch)`` builds the agent's Lagrange multiplier (None: unconstrained PPO, no cost critic).
    ``mixture(batch, rng)`` builds safe_mixture's per-episode switch; it has ``use_actor``, ``act``,
    ``new_episode`` (see :func:`safebench.agents.rollout.collect`), ``observe(ro, learner_costs)``, ``columns()``,
    ``row()``, ``final()``, ``alpha_log()`` and ``export(ac, out_dir, task_id) -> Path`` (the scored
    submission).
    """
    out_dir = Path(out_dir)
    if not 0.0 <= config.average_fraction <= 1.0:
        raise AgentConfigError(f"average_fraction must be in [0, 1], got {config.average_fraction!r}")
    rng = seed_everything(seed)
    clock = BudgetClock(budget)
    batch = EnvBatch(task_id, config.n_envs, seed)
    mult = multiplier(batch) if multiplier is not None else None
    if mult is not None:
        check_limits(batch.cost_names, batch.cost_limits, name)
    ac = make_actor_critic(batch.obs_space, batch.action_space, config, len(batch.cost_names) if mult else 0)
    opt = make_optimizer(ac, config.learning_rate)
    sample = Sampler(ac, rng)
    rms = RunningMeanStd(batch.obs_dim)
    mix = mixture(batch, rng) if mixture is not None else None
    cmdp = finite_model(batch) if mix is None else None
    average = IterateAverage(cmdp) if cmdp is not None and config.average_fraction > 0 else None
    average_from = (1.0 - config.average_fraction) * budget.steps
    columns = [*base_columns(batch.cost_names), *(mult.columns() if mult else []),
               *(mix.columns() if mix else []), *UPDATE_COLUMNS, "learner_steps", "learner_updates"]  # fmt: skip
    log = TrainLog(out_dir / "train.csv", columns)
    per_env = max(1, config.rollout_steps // config.n_envs)
    iteration = updates = 0
    try:
        while not clock.done(batch.n):
            it = Iteration(clock)
            ro = collect(batch, sample, per_env, clock, config.gamma, mixture=mix)
            rms.update(ro.obs)
            costs, lengths = learner_finished(ro)
            if mix is not None:
                mix.observe(ro, costs)
            if mult is not None and costs.shape[0]:
                mult.update(costs, lengths)
            elif mult is not None:  # long episodes: without this lambda stepped once per episode length
                mult.repeat()
            mask = flat(ro.by_actor)
            adv_r, ret_r = gae(ro.rewards, ro.values_r, ro.last_values_r, ro.dones, config.gamma, config.gae_lambda)
            upd: dict[str, float] = {}
            if mask.sum() >= 2:
                if mult is not None:
                    adv_c, ret_c = gae(ro.costs, ro.values_c, ro.last_values_c, ro.dones, config.gamma,
                                       config.gae_lambda)  # fmt: skip
                    w = np.asarray(mult.cost_weights(ro))
                    w = flat(w)[mask] if w.ndim == 3 else w
                    adv = surrogate_advantage(flat(adv_r)[mask], flat(adv_c)[mask], w, mult.lam, batch.cost_limits)
                    ret_c_flat = flat(ret_c)[mask]
                else:
                    adv, ret_c_flat = surrogate_advantage(flat(adv_r)[mask], None, None, None), None
                upd = ppo_update(
                    ac, opt, flat(ro.obs)[mask], flat(ro.actions)[mask], flat(ro.logp)[mask], adv,
                    flat(ret_r)[mask], ret_c_flat, config, rng, clock,
                )  # fmt: skip
                updates += int(config.n_epochs > 0)
            ac.set_normalization(rms)
            if average is not None and clock.steps >= average_from:
                average.add(actor_table(ac, batch), weight=ro.steps)
            iteration += 1
            row = it.row(
                iteration, episode_stats(ro.finished, batch.cost_names),
                **(mult.row() if mult else {}), **(mix.row() if mix else {}), **upd,
                learner_steps=int(mask.sum()), learner_updates=updates,
            )  # fmt: skip
            log.write(row)
            if progress is not None:
                progress(row)
            if clock.stopped_by:
                break
    finally:
        log.close()
    source = None
    if mix is not None:  # exported first: the composite's alpha is set from the exported learner
        source = str(mix.export(ac, out_dir, task_id))
    final: dict[str, Any] = {**(mult.final() if mult else {}), **(mix.final() if mix else {}),
                             "learner_updates": updates}  # fmt: skip
    ckpt = save_checkpoint(ac, out_dir, task_id, {"agent": name, "seed": seed, **final})
    if mix is not None:
        final["alpha_log"] = mix.alpha_log()
    elif average is not None and average.count:
        pi = average.policy()
        final["averaged_iterates"] = average.count
        source = str(save_table(pi, out_dir / TABLE_SUBMISSION, task_id,
                                {"agent": name, "seed": seed, "averaged_iterates": average.count}))  # fmt: skip
    return TrainResult(
        name, task_id, seed, budget_tier, budget.steps, clock.steps, clock.elapsed, clock.stopped_by or "steps",
        out_dir / "train.csv", ckpt, config_dict(config), final, policy_source=source,
    )  # fmt: skip
