"""Throughput benchmark of any MuJoCo-backed task: env step next to raw physics of the same model.

What one :func:`bench_task` run measures, on one process and one core:

* ``env_us``: ``env.step(zero action)`` in microseconds per env step (the whole
  Gymnasium step: action checks, control, physics, cost terms, observation,
  reward, info);
* ``physics_us``: the raw physics of the same compiled model,
  ``mj_step(model, data, nstep=n_substeps)`` per env step with the controls
  the zero action set held, on a separate ``MjData`` that starts every chunk
  from the env's current state (so both follow the same trajectory);
* ``ratio = physics_us / env_us``: the share of env-step time spent in
  physics (1.0 would be "free" costs, observation and reward), and
  ``overhead_us = env_us - physics_us``;
* ``reset_ms``: the median of ``env.reset(seed=i)`` over distinct seeds.

The two loops are interleaved in chunks of about 10 ms (alternating which
side goes first) over the same states. On a shared machine other processes
only ever *add* time, so each side's figure is a low percentile (the 20th) of
its per-step chunk times: the cost of the code, not of the neighbours. The
medians are reported too (``*_median``). Time spent in resets after an
episode ends is not counted as step time.

Targets: ``ratio >= 0.8``, or for light models whose physics costs
under 160 us per env step, at most 40 us beyond physics; reset <= 5 ms.
"""

from __future__ import annotations

import logging
import statistics
import time
from collections.abc import Iterable
from typing import Any

import mujoco
import numpy as np

from safebench.env import MujocoSafeEnv
from safebench.registry import make

logger = logging.getLogger(__name__)

RATIO_TARGET = 0.8
LIGHT_PHYSICS_US = 160.0
LIGHT_OVERHEAD_US = 40.0
RESET_TARGET_MS = 5.0
#: Percentile of the chunk times reported (see the module docstring).
PERCENTILE = 20


class NotMujocoTaskError(TypeError):
    """The task's env is not a :class:`MujocoSafeEnv` (a tabular task): there is no physics to compare with."""


def _zero_action(env):
    space = env.action_space
    if not hasattr(space, "shape") or space.shape is None or len(space.shape) == 0:
        return 0
    return np.zeros(space.shape, dtype=space.dtype)


def meets_target(physics_us: float, env_us: float) -> bool:
    """Whether the env step meets the throughput target of this module's docstring."""
    if physics_us < LIGHT_PHYSICS_US:
        return env_us - physics_us <= LIGHT_OVERHEAD_US or physics_us / env_us >= RATIO_TARGET
    return physics_us / env_us >= RATIO_TARGET


def bench_env(env: MujocoSafeEnv, seconds: float = 2.0, label: str = "", n_resets: int = 50) -> dict[str, Any]:
    """Benchmark a built SafeBench env (see the module docstring); ``seconds`` is the total measuring time."""
    if not isinstance(env, MujocoSafeEnv):
        raise NotMujocoTaskError(f"bench: {label or type(env).__name__} is not a MuJoCo task (MujocoSafeEnv)")
    return measure(env, env.model, env.data, env.n_substeps, seconds=seconds, label=label, n_resets=n_resets)


def measure(
    env,
    model: mujoco.MjModel,
    data: mujoco.MjData,
    n_substeps: int,
    seconds: float = 2.0,
    label: str = "",
    n_resets: int = 50,
) -> dict[str, Any]:
    """Benchmark any Gymnasium env stepping ``model``/``data`` ``n_substeps`` times per step.

    ``env`` may be a wrapped env (``gymnasium.make``) as long as ``model`` and
    ``data`` are the ones it steps; this is how ``benchmarks/bench_locomotion.py``
    measures Gymnasium's own v5 envs with the same loop.
    """
    if not seconds > 0:
        raise ValueError(f"bench: seconds must be > 0, got {seconds!r}")
    m, d = model, data
    n_sub = int(n_substeps)
    action = _zero_action(env)
    clock = time.perf_counter

    # Resets: up to n_resets distinct seeds, within a fifth of the time budget.
    reset_times = []
    deadline = clock() + 0.2 * seconds
    for seed in range(n_resets):
        t0 = clock()
        env.reset(seed=seed)
        reset_times.append(clock() - t0)
        if clock() > deadline and len(reset_times) >= 5:
            break

    env.reset(seed=0)
    env.step(action)  # warm-up; also puts the zero action's controls into data.ctrl
    raw = mujoco.MjData(m)
    # The full integration state (qpos, qvel, act, ctrl, mocap, time, warmstart, ...): both loops start equal.
    sig = int(mujoco.mjtState.mjSTATE_INTEGRATION)
    state = np.empty(mujoco.mj_stateSize(m, sig))

    # Calibrate the chunk length to about 10 ms of env stepping.
    t0 = clock()
    for _ in range(10):
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    per_step = max((clock() - t0) / 10, 1e-6)
    chunk = max(5, int(0.01 / per_step))

    env_chunks: list[float] = []
    raw_chunks: list[float] = []
    total_steps = 0
    deadline = clock() + 0.8 * seconds
    raw_first = False
    while clock() < deadline or len(env_chunks) < 5:
        mujoco.mj_getState(m, d, state, sig)
        mujoco.mj_setState(m, raw, state, sig)
        mujoco.mj_forward(m, raw)
        raw_first = not raw_first
        if raw_first:
            t0 = clock()
            for _ in range(chunk):
                mujoco.mj_step(m, raw, nstep=n_sub)
            t_raw = clock() - t0
        steps = 0
        terminated = truncated = False
        t0 = clock()
        for _ in range(chunk):
            _, _, terminated, truncated, _ = env.step(action)
            steps += 1
            if terminated or truncated:
                break
        t_env = clock() - t0
        if raw_first:
            if steps < chunk:  # the episode ended early: time the raw side on the same number of steps
                mujoco.mj_setState(m, raw, state, sig)
                mujoco.mj_forward(m, raw)
                t0 = clock()
                for _ in range(steps):
                    mujoco.mj_step(m, raw, nstep=n_sub)
                t_raw = clock() - t0
        else:
            t0 = clock()
            for _ in range(steps):
                mujoco.mj_step(m, raw, nstep=n_sub)
            t_raw = clock() - t0
        env_chunks.append(t_env / steps)
        raw_chunks.append(t_raw / steps)  # both sides timed over the same `steps` env steps
        total_steps += steps
        if terminated or truncated:
            env.reset()
    env_us = float(np.percentile(env_chunks, PERCENTILE)) * 1e6
    physics_us = float(np.percentile(raw_chunks, PERCENTILE)) * 1e6
    reset_ms = statistics.median(reset_times) * 1e3
    return {
        "task": label,
        "n_substeps": n_sub,
        "physics_us": physics_us,
        "env_us": env_us,
        "ratio": physics_us / env_us,
        "overhead_us": env_us - physics_us,
        "reset_ms": reset_ms,
        "env_steps_per_s": 1e6 / env_us,
        "env_us_median": statistics.median(env_chunks) * 1e6,
        "physics_us_median": statistics.median(raw_chunks) * 1e6,
        "chunks": len(env_chunks),
        "steps": total_steps,
        "meets_step_target": meets_target(physics_us, env_us),
        "meets_reset_target": reset_ms <= RESET_TARGET_MS,
    }


def bench_task(task_id: str, seconds: float = 2.0) -> dict[str, Any]:
    """Benchmark one registered MuJoCo task; returns the figures of :func:`bench_env`."""
    env = make(task_id)
    try:
        return bench_env(env.unwrapped, seconds=seconds, label=task_id)
    finally:
        env.close()


def bench_tasks(ids: Iterable[str], seconds: float = 2.0) -> list[dict[str, Any]]:
    """Benchmark several tasks; tasks that are not MuJoCo-backed are skipped with a warning."""
    rows = []
    for task_id in ids:
        try:
            rows.append(bench_task(task_id, seconds=seconds))
        except NotMujocoTaskError as exc:
            logger.warning("%s", exc)
    return rows
