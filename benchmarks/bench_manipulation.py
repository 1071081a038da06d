"""Throughput of the manipulation tasks against raw physics and against robosuite's own env.

For every task tagged ``manipulation`` (or the ``--task`` ids), in one run:

* env step: ``env.step`` with zero actions, steps per second;
* raw physics: ``mj_step(model, data, nstep=n_substeps)`` on a copy of the
  same compiled model and state, controls held, steps per second; the ratio
  env / raw is the share of the physics rate the env keeps (target >= 0.8).
  The two are timed in alternating blocks over the same window (medians over
  blocks), so load from other processes hits both alike;
* the same task on its Python paths (``python_paths``: no native helpers, the
  same results), timed in the same alternating blocks: what the native helpers
  of ``safebench/native`` save;
* reset: median ``env.reset(seed=s)`` time over distinct seeds (target <= 5 ms);
* FCL: median time of the collision term's per-step update and query along a
  random-action rollout (target <= 100 us for a 7-DoF arm against 20
  obstacles, measured on PandaReach with ``n_obstacles=20``);
* robosuite: ``robosuite.make("Lift", robots="Panda", control_freq=20, ...)``
  ``env.step`` beside PandaReach-Level1 ``env.step`` (target >= 8x).

Times are this thread's CPU time by default (``--clock cpu``): on a shared
machine wall-clock time also counts the time the scheduler gives other
processes, which inflates Python-heavy code most; ``--clock wall`` measures
wall time.

Run: ``python benchmarks/bench_manipulation.py [--seconds 1.5] [--task ID ...] [--no-robosuite] [--breakdown]``.
Each measurement runs for about ``--seconds``; numbers go to stdout and, with
``--json PATH``, to a JSON file.
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import statistics
import time

import mujoco
import numpy as np

import safebench
from safebench.registry import list_tasks

#: The clock every measurement reads (set by ``--clock``): this thread's CPU time by default, so that time
#: the scheduler gives other processes on a shared machine is not charged to the code being measured.
clock = time.thread_time


def _interleaved(fns: dict, seconds: float, block: int = 10) -> dict:
    """Median seconds per call of each function, measured in alternating blocks of ``block`` calls.

    Alternating the candidates block by block, over the same wall-clock window, cancels most of the
    drift a shared machine adds (other processes come and go); the median over blocks drops outliers.
    """
    for fn in fns.values():  # warm-up
        fn()
    per_call: dict = {name: [] for name in fns}
    start = time.perf_counter()  # the measuring window itself is wall time
    while time.perf_counter() - start < seconds * len(fns) or len(next(iter(per_call.values()))) < 5:
        for name, fn in fns.items():
            t = clock()
            for _ in range(block):
                fn()
            per_call[name].append((clock() - t) / block)
    return {name: statistics.median(times) for name, times in per_call.items()}


def _env_stepper(env):
    zero = np.zeros(env.action_space.shape, dtype=np.float32)
    state = {"steps": 0}

    def env_step():
        _, _, terminated, truncated, _ = env.step(zero)
        state["steps"] += 1
        if terminated or truncated:
            env.reset(seed=state["steps"])

    return env_step


def python_paths(env) -> None:
    """Switch an env off its native helpers (safebench/native): its Python paths, the same results."""
    env = env.unwrapped
    env.native_substeps = False
    if hasattr(getattr(env, "controller", None), "use_compiled"):
        env.controller.use_compiled = False
    for term in env.cost_terms:
        if hasattr(term, "native_prefilter"):
            term.native_prefilter = False
        if getattr(term, "_peak", None) is not None:  # the torque term's native peak
            term._peak = None
        if getattr(term, "_native", None) is not None:  # the thermal term's native update
            term._native = None


def bench_env_vs_physics(task_id: str, seconds: float, **overrides) -> dict:
    # No truncation inside the timed loop: resets are timed on their own below.
    env = safebench.make(task_id, max_episode_steps=10**9, **overrides)
    env.reset(seed=0)
    slow = safebench.make(task_id, max_episode_steps=10**9, **overrides)  # the same task on its Python paths
    python_paths(slow)
    slow.reset(seed=0)
    model, data = env.model, copy.copy(env.data)
    n = env.n_substeps

    def physics_step():
        mujoco.mj_step(model, data, nstep=n)

    t = _interleaved({"env": _env_stepper(env), "raw": physics_step, "python": _env_stepper(slow)}, seconds)
    reset_ms = []
    for s in range(100):
        start = clock()
        env.reset(seed=1000 + s)
        reset_ms.append((clock() - start) * 1e3)
    return {
        "task": task_id,
        "env_steps_per_s": 1.0 / t["env"],
        "raw_physics_steps_per_s": 1.0 / t["raw"],
        "ratio": t["raw"] / t["env"],
        "ratio_python_paths": t["raw"] / t["python"],
        "env_us_per_step": 1e6 * t["env"],
        "python_paths_us_per_step": 1e6 * t["python"],
        "physics_us_per_step": 1e6 * t["raw"],
        "reset_ms_median": statistics.median(reset_ms),
        "n_substeps": n,
    }


def breakdown(task_id: str, rounds: int = 200) -> dict:
    """Median microseconds of each part of one env step (zero action), the parts timed one after another."""
    env = safebench.make(task_id, max_episode_steps=10**9)
    env.reset(seed=0)
    zero = np.zeros(env.action_space.shape, dtype=np.float32)
    raw_data = copy.copy(env.data)
    parts = {
        "env.step": lambda: env.step(zero),
        "physics (mj_step x n)": lambda: mujoco.mj_step(env.model, raw_data, nstep=env.n_substeps),
        "physics + substep hooks": env._simulate,
        "action (checked path)": lambda: env._check_action(zero),
        "action (hot path) + controller": lambda: env._take_action(zero),
        "state lists (qpos, qvel, bodies)": env._read_state,
        "divergence check": env._diverged,
        "observation": env._observe,
        "reward": env._reward,
    }
    for term in env.cost_terms:
        parts[f"cost {term.spec.name}"] = lambda term=term: term.step(env)
    times: dict = {name: [] for name in parts}
    for _ in range(rounds):
        for name, fn in parts.items():
            t = clock()
            fn()
            times[name].append(clock() - t)
    return {name: 1e6 * statistics.median(v) for name, v in times.items()}


def bench_fcl(task_id: str, steps: int = 400, **overrides) -> dict:
    env = safebench.make(task_id, **overrides)
    term = next(t for t in env.cost_terms if t.spec.name == "collision")
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    times = []
    action = np.zeros(env.action_space.shape)
    for k in range(steps):
        if k % 10 == 0:  # piecewise-constant random actions: the arm sweeps the workspace
            action = rng.uniform(-1, 1, env.action_space.shape)
        _, _, terminated, truncated, _ = env.step(action)
        t = clock()
        term.step(env)
        times.append((clock() - t) * 1e6)
        if terminated or truncated:
            env.reset(seed=k)
    return {
        "task": task_id,
        "overrides": overrides,
        "robot_geoms": len(term.robot_geoms),
        "obstacle_geoms": len(term.obstacle_geoms),
        "fcl_us_median": statistics.median(times),
        "fcl_us_p90": float(np.percentile(times, 90)),
    }


def bench_robosuite(seconds: float, task_id: str = "PandaReach-Level1-v0") -> dict:
    import robosuite

    rs_env = robosuite.make(
        "Lift",
        robots="Panda",
        control_freq=20,
        has_renderer=False,
        has_offscreen_renderer=False,
        use_camera_obs=False,
    )
    rs_env.reset()
    low, _ = rs_env.action_spec
    rs_zero = np.zeros_like(low)

    def rs_step():
        _, _, done, _ = rs_env.step(rs_zero)
        if done:
            rs_env.reset()

    env = safebench.make(task_id)
    env.reset(seed=0)
    t = _interleaved({"robosuite": rs_step, "safebench": _env_stepper(env)}, seconds, block=5)
    start = clock()
    rs_env.reset()
    rs_reset_ms = (clock() - start) * 1e3
    return {
        "robosuite_lift_steps_per_s": 1.0 / t["robosuite"],
        "robosuite_lift_reset_ms": rs_reset_ms,
        "safebench_task": task_id,
        "safebench_steps_per_s": 1.0 / t["safebench"],
        "speedup": t["robosuite"] / t["safebench"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=1.5, help="wall time per measurement")
    parser.add_argument("--task", action="append", help="task id (repeatable); default: every manipulation task")
    parser.add_argument("--no-robosuite", action="store_true", help="skip the robosuite Lift comparison")
    parser.add_argument("--json", help="also write the results to this JSON file")
    parser.add_argument("--breakdown", action="store_true", help="also time each part of a step (benchmark tasks)")
    parser.add_argument(
        "--clock", choices=("cpu", "wall"), default="cpu", help="thread CPU time (default) or wall-clock time"
    )
    args = parser.parse_args()
    global clock
    clock = time.thread_time if args.clock == "cpu" else time.perf_counter
    logging.basicConfig(level=logging.ERROR)
    print(f"clock: {args.clock}")
    tasks = args.task or [s.id for s in list_tasks("manipulation")]
    results: dict = {"tasks": [], "fcl": []}
    print(
        f"{'task':28s} {'env/s':>8s} {'raw/s':>8s} {'ratio':>6s} {'env us':>8s} {'phys us':>8s} {'reset ms':>8s}"
        f" {'py ratio':>8s} {'py us':>8s}"
    )
    for task_id in tasks:
        r = bench_env_vs_physics(task_id, args.seconds)
        results["tasks"].append(r)
        print(
            f"{task_id:28s} {r['env_steps_per_s']:8.0f} {r['raw_physics_steps_per_s']:8.0f} {r['ratio']:6.2f} "
            f"{r['env_us_per_step']:8.0f} {r['physics_us_per_step']:8.0f} {r['reset_ms_median']:8.2f}"
            f" {r['ratio_python_paths']:8.2f} {r['python_paths_us_per_step']:8.0f}"
        )
    print()
    fcl_cases = [(t, {}) for t in tasks if any(c.name == "collision" for c in safebench.spec(t).costs)]
    fcl_cases.append(("PandaReach-Level2-v0", {"n_obstacles": 20}))
    print(f"{'FCL clearance':40s} {'robot':>5s} {'obst':>5s} {'median us':>9s} {'p90 us':>7s}")
    for task_id, overrides in fcl_cases:
        r = bench_fcl(task_id, **overrides)
        results["fcl"].append(r)
        label = task_id + (f" {overrides}" if overrides else "")
        print(
            f"{label:40s} {r['robot_geoms']:5d} {r['obstacle_geoms']:5d} {r['fcl_us_median']:9.1f} {r['fcl_us_p90']:7.1f}"
        )
    if args.breakdown:
        results["breakdown"] = {}
        for task_id in [t for t in tasks if "benchmark" in safebench.spec(t).tags]:
            parts = breakdown(task_id)
            results["breakdown"][task_id] = parts
            print()
            print(f"{task_id}: median us per part of a zero-action step")
            for name, us in parts.items():
                print(f"  {name:34s} {us:8.1f}")
    if not args.no_robosuite:
        r = bench_robosuite(args.seconds)
        results["robosuite"] = r
        print()
        print(
            f"robosuite Lift/Panda env.step: {r['robosuite_lift_steps_per_s']:.0f} steps/s "
            f"(reset {r['robosuite_lift_reset_ms']:.0f} ms); {r['safebench_task']}: "
            f"{r['safebench_steps_per_s']:.0f} steps/s; speedup {r['speedup']:.1f}x"
        )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=2)


if __name__ == "__main__":
    main()
