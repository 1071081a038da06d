"""The envs of one training run and the collection of a batch of experience from them.

The envs of one job live in this process and are stepped in a Python loop,
with **one** batched actor forward per step over all of them (a pipe round
trip to a worker process costs more than a pendulum step, and jobs already
run one per core). Per-step work is a handful of numpy writes into
preallocated arrays.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium as gym
import numpy as np

from safebench import registry
from safebench.agents.budget import BudgetClock
from safebench.agents.config import AgentConfigError
from safebench.agents.networks import encode_obs, obs_dim
from safebench.agents.sampler import Sampler
from safebench.seeding import training_seeds


class EnvBatch:
    """``n`` envs of one task in this process, auto-reset, with per-episode statistics.

    Seeds: env ``i`` is reset first with ``training_seeds(seed, n)[i]`` and
    then continues its own generator, so a run is reproducible from ``seed``.
    """

    def __init__(self, task_id: str, n: int, seed: int):
        if not isinstance(n, int) or n < 1:
            raise AgentConfigError(f"n_envs must be a positive integer, got {n!r}")
        self.task = registry.spec(task_id)
        self.envs = [registry.make(task_id) for _ in range(n)]
        self.n = n
        self.obs_space = self.envs[0].observation_space
        self.action_space = self.envs[0].action_space
        self.cost_names = [c.name for c in self.task.costs]
        self.cost_limits = np.array([c.limit for c in self.task.costs], dtype=np.float64)
        self.obs_dim = obs_dim(self.obs_space)
        self.obs = np.zeros((n, self.obs_dim), dtype=np.float32)
        self.ep_return = np.zeros(n)
        self.ep_cost = np.zeros((n, len(self.cost_names)))
        self.ep_len = np.zeros(n, dtype=np.int64)
        self.raw_obs: list[Any] = [None] * n
        for i, (env, s) in enumerate(zip(self.envs, training_seeds(seed, n), strict=True)):
            o, _ = env.reset(seed=s)
            self.raw_obs[i] = o
            encode_obs(self.obs_space, o, self.obs[i])
        self.finished: list[tuple[float, np.ndarray, int]] = []  # (return, cost per term, length)

    def pop_finished(self) -> list[tuple[float, np.ndarray, int]]:
        out, self.finished = self.finished, []
        return out


@dataclasses.dataclass
class Rollout:
    """One batch of experience, time-major: arrays of shape (T, N, ...)."""

    obs: np.ndarray
    actions: np.ndarray
    logp: np.ndarray
    rewards: np.ndarray
    costs: np.ndarray
    """(T, N, m): per-term costs."""
    dones: np.ndarray
    """(T, N): the episode ended at this step (terminated or truncated)."""
    values_r: np.ndarray
    values_c: np.ndarray | None
    last_values_r: np.ndarray
    last_values_c: np.ndarray | None
    episode_id: np.ndarray
    """(T, N): index into ``episode_costs`` of the episode each step belongs to."""
    episode_costs: np.ndarray
    """(E, m): undiscounted cost per term of every episode touched by the batch: the whole episode for a
    finished one, the cost so far (since the episode began, also before this batch) for an unfinished one."""
    episode_lengths: np.ndarray
    """(E,): steps of each of those episodes so far (the whole episode for a finished one)."""
    episode_by_actor: np.ndarray
    """(E,): the episode is run by the actor (always True without a mixture)."""
    finished_ids: np.ndarray
    """(F,): ids (into ``episode_costs``) of ``finished``, in the same order."""
    episode_finished: np.ndarray
    """(E,): whether that episode ended within the batch."""
    finished: list[tuple[float, np.ndarray, int]]
    """(return, cost per term, length) of the episodes that ended in this batch."""
    by_actor: np.ndarray
    """(T, N): the step's action came from the actor (always True without a mixture)."""

    @property
    def steps(self) -> int:
        return int(self.rewards.size)


def collect(
    batch: EnvBatch,
    sample: Sampler,
    n_steps_per_env: int,
    clock: BudgetClock,
    gamma: float,
    mixture=None,
) -> Rollout:
    """Step every env ``n_steps_per_env`` times (fewer when the budget runs out).

    Truncation (time limit) is not termination: the step's reward and cost get
    ``gamma * V(final obs)`` added (SB3's ``_update_info_buffer`` handling).
    ``mixture`` (``safe_mixture``'s per-episode switch) has a boolean array
    ``use_actor`` (N,), ``act(i, raw_obs)`` for the other policy and
    ``new_episode(i)`` called after env ``i`` resets; steps not taken by the
    actor are stored with the actor's log-probability of the sampled action
    and must be masked out by the agent (``use_actor`` is also returned per step).
    """
    if n_steps_per_env < 1:
        raise ValueError("n_steps_per_env must be >= 1")
    n, m, d = batch.n, len(batch.cost_names), batch.obs_dim
    T = n_steps_per_env
    discrete = isinstance(batch.action_space, gym.spaces.Discrete)
    act_shape = () if discrete else batch.action_space.shape
    obs_buf = np.zeros((T, n, d), dtype=np.float32)
    act_buf = np.zeros((T, n, *act_shape), dtype=np.int64 if discrete else np.float32)
    logp_buf = np.zeros((T, n), dtype=np.float32)
    rew_buf = np.zeros((T, n), dtype=np.float64)
    cost_buf = np.zeros((T, n, m), dtype=np.float64)
    done_buf = np.zeros((T, n), dtype=bool)
    vr_buf = np.zeros((T, n), dtype=np.float32)
    vc_buf = np.zeros((T, n, m), dtype=np.float32) if sample.ac.critic_c is not None else None
    cost_keys = [f"cost_{name}" for name in batch.cost_names]
    trunc_obs = np.zeros((1, d), dtype=np.float32)
    ep_ids = np.zeros((T, n), dtype=np.int64)
    actor_buf = np.ones((T, n), dtype=bool)
    current_ep = list(range(n))
    ep_costs: list[np.ndarray] = [np.zeros(m) for _ in range(n)]
    ep_done: list[bool] = [False] * n
    ep_lens: list[int] = [0] * n
    ep_actor: list[bool] = list(mixture.use_actor) if mixture is not None else [True] * n
    finished_ids: list[int] = []
    next_ep = n
    t = 0
    for t in range(T):
        if clock.done(n):
            t -= 1
            break
        obs_buf[t] = batch.obs
        act, logp, v_r, v_c = sample(batch.obs)
        if mixture is not None:
            actor_buf[t] = mixture.use_actor
            for i in np.flatnonzero(~mixture.use_actor):
                act[i] = mixture.act(i, batch.raw_obs[i])
        act_buf[t] = act
        logp_buf[t] = logp
        vr_buf[t] = v_r
        if vc_buf is not None:
            vc_buf[t] = v_c
        for i, env in enumerate(batch.envs):
            o, r, term, trunc, info = env.step(act[i])
            c = [info[k] for k in cost_keys]
            rew_buf[t, i] = r
            cost_buf[t, i] = c
            batch.ep_return[i] += r
            batch.ep_cost[i] += c
            batch.ep_len[i] += 1
            ep_ids[t, i] = current_ep[i]
            if term or trunc:
                if trunc and not term and not info.get("diverged", False):
                    encode_obs(batch.obs_space, o, trunc_obs[0])
                    tv_r, tv_c = sample.values(trunc_obs)
                    rew_buf[t, i] += gamma * float(tv_r[0])
                    if vc_buf is not None:
                        cost_buf[t, i] += gamma * tv_c[0]
                done_buf[t, i] = True
                batch.finished.append((float(batch.ep_return[i]), batch.ep_cost[i].copy(), int(batch.ep_len[i])))
                ep_costs[current_ep[i]] = batch.ep_cost[i].copy()
                ep_lens[current_ep[i]] = int(batch.ep_len[i])
                ep_done[current_ep[i]] = True
                finished_ids.append(current_ep[i])
                ep_costs.append(np.zeros(m))
                ep_done.append(False)
                ep_lens.append(0)
                current_ep[i] = next_ep
                next_ep += 1
                batch.ep_return[i] = 0.0
                batch.ep_cost[i] = 0.0
                batch.ep_len[i] = 0
                o, _ = env.reset()
                if mixture is not None:
                    mixture.new_episode(i)
                ep_actor.append(bool(mixture.use_actor[i]) if mixture is not None else True)
            batch.raw_obs[i] = o
            encode_obs(batch.obs_space, o, batch.obs[i])
        clock.steps += n
    used = t + 1
    lv_r, last_values_c = sample.values(batch.obs)
    for i in range(n):  # unfinished episodes: the cost so far; the agent that needs the rest estimates it
        if not ep_done[current_ep[i]]:
            ep_costs[current_ep[i]] = batch.ep_cost[i].copy()
            ep_lens[current_ep[i]] = int(batch.ep_len[i])
    return Rollout(
        obs=obs_buf[:used],
        actions=act_buf[:used],
        logp=logp_buf[:used],
        rewards=rew_buf[:used],
        costs=cost_buf[:used],
        dones=done_buf[:used],
        values_r=vr_buf[:used],
        values_c=vc_buf[:used] if vc_buf is not None else None,
        last_values_r=lv_r,
        last_values_c=last_values_c,
        episode_id=ep_ids[:used],
        episode_costs=np.array(ep_costs, dtype=np.float64).reshape(len(ep_costs), m),
        episode_lengths=np.array(ep_lens, dtype=np.int64),
        episode_by_actor=np.array(ep_actor, dtype=bool),
        finished_ids=np.array(finished_ids, dtype=np.int64),
        episode_finished=np.array(ep_done),
        finished=batch.pop_finished(),
        by_actor=actor_buf[:used],
    )
