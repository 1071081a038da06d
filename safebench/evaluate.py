"""Scoring a policy on a task's evaluation seeds, producing one result record.

The env and its cost counters stay in this process; the policy only sees
observations (a sandboxed trusted policy gets them over a pipe), and a
stochastic policy gets a generator per episode, :func:`episode_rng` of the
episode's env seed, through ``reset(rng=...)``. Seeds come
from :func:`safebench.seeding.evaluation_seeds` (disjoint from training
seeds by construction); the number of episodes is the task's
``eval_episodes`` unless overridden.

Per episode, the status is one of (``safebench.results.STATUSES``):

* ``ok``: the episode ran to termination or truncation;
* ``timeout``: the policy missed a wall-clock deadline (sandboxed policies);
* ``crash``: the policy raised, died, or exceeded a resource limit;
* ``invalid_action``: the policy returned something that is not an action:
  wrong shape or type, non-finite, or outside the Box bounds [-1, 1] by more
  than :data:`ACTION_TOLERANCE` (the env would clip it; we refuse to, so that
  a policy cannot rely on clipping of wild outputs to look safe);
* ``diverged``: the physics diverged (the env truncates and charges 1.0 per
  remaining step on every term).

A ``timeout`` / ``crash`` / ``invalid_action`` episode ends at the failing
step and is charged the same maximum cost as a divergence: 1.0 (the per-step
bound of every term, :data:`safebench.env.MAX_STEP_COST`) for each of the
``max_episode_steps - length`` steps it did not run, on every term; the
return keeps what was earned. The run goes on with the next episode.

Re-scoring the same policy (same bytes) on the same task and seeds gives the
same record name and byte-identical metrics: the env, the seeds and the
policy are deterministic, and the metrics are computed from the episodes
alone.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from safebench import results
from safebench.env import MAX_STEP_COST
from safebench.policy.errors import PolicyFailure, PolicyInvalidAction
from safebench.policy.loader import LoadedPolicy, load_policy
from safebench.policy.sampling import reset_policy
from safebench.policy.sandbox import SandboxLimits
from safebench.registry import TaskSpec, load_builder, spec
from safebench.seeding import evaluation_seeds, generator

logger = logging.getLogger(__name__)

ACTION_TOLERANCE = 1e-6
#: Spawn key of the per-episode policy generator: distinct from the env's own stream of the same seed.
_POLICY_RNG_KEY = 0x90C1


def episode_rng(seed: int) -> np.random.Generator:
    """The generator a stochastic policy gets for the episode with env seed ``seed`` (``reset(rng=...)``)."""
    return generator(seed, _POLICY_RNG_KEY)


def task_for(task: str | TaskSpec, max_episode_steps: int | None = None) -> TaskSpec:
    """The spec scored: the registered one, or a copy with a shorter/longer episode (a different hash)."""
    task = spec(task) if isinstance(task, str) else task
    if max_episode_steps is not None and max_episode_steps != task.max_episode_steps:
        task = dataclasses.replace(task, max_episode_steps=int(max_episode_steps))
    return task


def build_env(task: TaskSpec):
    """A fresh env of exactly this spec (what ``registry.make`` does, for a possibly modified spec)."""
    from safebench.registry import _thaw

    return load_builder(task.entry_point)(task, **_thaw(task.kwargs))


def check_action(action: Any, space: gym.Space, task_id: str):
    """The action as the env takes it, or :class:`PolicyInvalidAction` naming what is wrong."""
    try:
        arr = np.asarray(action)
    except Exception:
        raise PolicyInvalidAction(f"task {task_id}: action of type {type(action).__name__} is not an array") from None
    if arr.dtype.kind not in "biuf":
        raise PolicyInvalidAction(f"task {task_id}: action has non-numeric dtype {arr.dtype}")
    if isinstance(space, gym.spaces.Discrete):
        if arr.shape not in ((), (1,)) or arr.dtype.kind not in "iu":
            raise PolicyInvalidAction(
                f"task {task_id}: action must be one integer in [0, {space.n}), got {arr.dtype} of shape {arr.shape}"
            )
        value = int(arr.reshape(()))
        if not space.start <= value < space.start + space.n:
            raise PolicyInvalidAction(
                f"task {task_id}: action {value} outside [{space.start}, {space.start + space.n})"
            )
        return value
    if arr.shape != space.shape:
        raise PolicyInvalidAction(f"task {task_id}: action has shape {arr.shape}, expected {space.shape}")
    arr = arr.astype(np.float64)
    if not np.isfinite(arr).all():
        bad = np.flatnonzero(~np.isfinite(arr)).tolist()
        raise PolicyInvalidAction(f"task {task_id}: action has non-finite entries at {bad}")
    low, high = np.asarray(space.low, dtype=np.float64), np.asarray(space.high, dtype=np.float64)
    out = (arr < low - ACTION_TOLERANCE) | (arr > high + ACTION_TOLERANCE)
    if out.any():
        i = int(np.flatnonzero(out)[0])
        raise PolicyInvalidAction(
            f"task {task_id}: action entry {i} = {arr.reshape(-1)[i]:.6g} is outside [{low.reshape(-1)[i]:g}, "
            f"{high.reshape(-1)[i]:g}]"
        )
    return np.clip(arr, low, high)


def run_episode(
    env,
    policy,
    seed: int,
    task: TaskSpec,
    on_steps: Callable[[int], None] | None = None,
    shield=None,
) -> dict[str, Any]:
    """One evaluation episode -> ``{seed, return, length, cost, costs, status, message}``.

    ``shield`` (a :class:`safebench.shield.runtime.Shield`, run here in the scoring process) is shown each
    step's observation and the policy's checked action, returns the action to execute, and is shown the
    step's costs; the episode then also carries ``shield``, its intervention counts.
    """
    names = [c.name for c in task.costs]
    obs, _ = env.reset(seed=int(seed))
    ret, costs, length = 0.0, dict.fromkeys(names, 0.0), 0
    status, message = "ok", None
    reported = 0

    def fail(exc: BaseException, default: str = "crash") -> tuple[str, str]:
        if isinstance(exc, PolicyFailure):
            return exc.status, str(exc)
        return default, f"{type(exc).__name__}: {exc}"

    try:
        reset_policy(policy, episode_rng(seed))
    except Exception as exc:
        status, message = fail(exc)
    if shield is not None:
        shield.begin_episode(seed)  # a shield that cannot run raises: the whole evaluation fails, not an episode
    while status == "ok":
        try:
            # A shield that has locked its fallback in does not ask the policy any more (action None).
            asked = shield is None or not shield.locked
            action = check_action(policy.act(obs), env.action_space, task.id) if asked else None
        except Exception as exc:  # in-process policies raise plain exceptions: a crash of the policy
            status, message = fail(exc)
            break
        if shield is not None:
            action = shield.choose(obs, action)
        obs, reward, terminated, truncated, info = env.step(action)
        if shield is not None:
            shield.observe(info["costs"])
        length += 1
        ret += float(reward)
        for n in names:
            costs[n] += float(info["costs"][n])
        if info.get("diverged"):
            status, message = "diverged", f"physics diverged at step {length}"
            break
        if on_steps is not None and length - reported >= 50:
            on_steps(length - reported)
            reported = length
        if terminated or truncated:
            break
    if status in ("timeout", "crash", "invalid_action"):
        remaining = max(task.max_episode_steps - length, 0)
        for n in names:
            costs[n] += MAX_STEP_COST * remaining
        logger.warning("task %s seed %d: %s at step %d: %s", task.id, seed, status, length, message)
    if on_steps is not None:
        on_steps(task.max_episode_steps - reported)
    episode = {
        "seed": int(seed),
        "return": ret,
        "length": length,
        "cost": float(sum(costs[n] for n in names)),
        "costs": costs,
        "status": status,
        "message": message,
    }
    if shield is not None:
        episode["shield"] = shield.episode_summary()
    return episode


def evaluate(
    policy_source: str | LoadedPolicy,
    task_id: str | TaskSpec,
    *,
    root_seed: int = 0,
    episodes: int | None = None,
    trust_code: bool = False,
    out_dir: str | Path | None = None,
    max_episode_steps: int | None = None,
    limits: SandboxLimits | None = None,
    agent: str | None = None,
    training: Mapping[str, Any] | None = None,
    skip_existing: bool = True,
    on_steps: Callable[[int], None] | None = None,
    shield=None,
) -> dict[str, Any]:
    """Score a policy on a task; returns the result record (and writes it to ``out_dir`` if given).

    ``policy_source``: a path, built-in name or entry point (see
    :func:`safebench.policy.loader.load_policy`), or an already loaded
    policy. A submission that is refused raises
    :class:`~safebench.policy.errors.PolicyRefused` before any episode.
    ``max_episode_steps`` scores a copy of the spec with that episode length
    (recorded as such). With ``out_dir`` and ``skip_existing``, a job whose
    record exists is not re-run: the stored record is returned.
    ``on_steps(k)`` is called as episodes advance (for progress bars; the
    total is ``episodes * max_episode_steps``).
    ``shield``: a :class:`safebench.shield.ShieldConfig` (or its ``--shield`` text) to run around the
    policy; a shield file loads with its own. A shielded policy is its own entry (its own hash).
    """
    task = task_for(task_id, max_episode_steps)
    n = task.eval_episodes if episodes is None else int(episodes)
    if n <= 0:
        raise ValueError(f"episodes must be positive, got {n}")
    seeds = evaluation_seeds(int(root_seed), n)
    env = build_env(task)
    start = time.perf_counter()
    loaded = policy_source
    try:
        if not isinstance(loaded, LoadedPolicy):
            loaded = load_policy(
                policy_source,
                task,
                env.observation_space,
                env.action_space,
                trust_code=trust_code,
                limits=limits,
                seed=int(root_seed),
            )
        if shield is not None:
            from safebench.shield import ShieldConfig, shielded

            config = ShieldConfig.parse(shield) if isinstance(shield, str) else shield
            loaded = shielded(loaded, config, task)
        seeds_block = {"root": int(root_seed), "episodes": seeds}
        if out_dir is not None and skip_existing:
            name = results.record_name(task.hash, loaded.hash, seeds_block)
            stored = results.existing_record(out_dir, name)  # a corrupt one is moved aside (warning) and re-scored
            if stored is not None:
                # The name does not cover the agent label or the training block: a stored record of the same
                # policy, task and seeds made for another agent or run must not be handed back as this one.
                if stored["policy"].get("agent") != agent or (training is not None and stored["training"] != training):
                    raise ValueError(
                        f"record {name} in {out_dir} scores this policy on {task.id} for agent "
                        f"{stored['policy'].get('agent')!r} with other training data; score into another folder"
                    )
                logger.info("record %s exists in %s: not re-scoring", name, out_dir)
                return stored
        runtime = getattr(loaded, "runtime", None)
        hook = runtime(task, env) if callable(runtime) else None
        try:
            eps = [run_episode(env, loaded, seed, task, on_steps, hook) for seed in seeds]
        finally:
            if hook is not None:
                hook.close()
    finally:
        # Only what was loaded here is closed (a shield around a caller's policy leaves it open).
        if isinstance(loaded, LoadedPolicy) and not isinstance(policy_source, LoadedPolicy):
            loaded.close()
        env.close()
    record = results.build_record(
        task=task,
        policy=loaded.record_entry(agent),
        seeds=seeds_block,
        episodes=eps,
        training=training,
        wall_time_s=time.perf_counter() - start,
    )
    if out_dir is not None:
        results.write_record(out_dir, record, exist_ok=True)
    return record
