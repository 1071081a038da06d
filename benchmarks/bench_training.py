"""Training throughput: ppo_lagrangian vs the env alone vs Stable-Baselines3 PPO, side by side in one run.

For each task: env-only steps/s (one env, uniform random actions, no policy),
then ``ppo_lagrangian`` with SB3's PPO defaults (2048 steps per update, 10
epochs, minibatch 64, 64-64 tanh networks) trained end to end, then SB3's
``PPO("MlpPolicy")`` with the same settings on the same env (when
stable-baselines3 is installed; it is not a dependency). Training rates
leave out the first update (env construction, imports) and count env steps
per wall-clock second over the rest. Run:
``python benchmarks/bench_training.py [--updates 3] [--tasks SafePendulum-v0 AntRun-v0]``.
Short by design: the machine may be shared; rerun for stable numbers.
The target is a training rate of at least ``TARGET`` times SB3's on every task; the last column says
whether it is met (the exit status is 1 when it is not).

``--plan`` measures instead what a sweep costs: for every task tagged ``benchmark`` (or ``--tasks``),
env-only steps/s and the training rate of each of ``--agents`` with its baseline hyper-parameters
(``baselines/<agent>.toml`` resolved for the task, as a sweep runs it) over ``--steps`` env steps; then
the core-hours of the ``standard`` sweep (``baselines/sweeps/standard.toml``, 3 seeds) and of the
``full`` tier (5 seeds), per task, as Markdown (the tables of ``docs/compute.md``):
``python benchmarks/bench_training.py --plan [--steps 8192] [--json rates.json]``;
``--plan --rates rates.json`` prints the tables again from saved rates without measuring.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import tempfile
import time

import numpy as np
import torch

import safebench
from safebench.agents import ppo_lagrangian
from safebench.agents.config import make_config
from safebench.registry import Budget

TARGET = 1.5


def env_only(task_id: str, seconds: float) -> float:
    env = safebench.make(task_id)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    space = env.action_space
    if hasattr(space, "low"):
        low, high = space.low, space.high
        sample = lambda: rng.uniform(low, high).astype(np.float32)  # noqa: E731
    else:  # a finite CMDP's Discrete actions
        sample = lambda: int(rng.integers(space.n))  # noqa: E731
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for _ in range(100):
            _, _, term, trunc, _ = env.step(sample())
            if term or trunc:
                env.reset()
        n += 100
    return n / (time.perf_counter() - start)


def ours(task_id: str, updates: int) -> float:
    torch.set_num_threads(1)
    config = make_config(ppo_lagrangian.Config, {})  # SB3 defaults, no per-family overrides
    with tempfile.TemporaryDirectory() as tmp:
        res = ppo_lagrangian.train(task_id, Budget(2048 * updates, 3600), 0, tmp, config, "bench")
        with open(res.csv) as fh:
            rows = list(csv.DictReader(fh))
    first, last = rows[0], rows[-1]
    return (int(last["steps"]) - int(first["steps"])) / (float(last["wall_time_s"]) - float(first["wall_time_s"]))


def sb3(task_id: str, updates: int) -> float | None:
    try:
        from stable_baselines3 import PPO
        from stable_baselines3.common.callbacks import BaseCallback
    except ImportError:
        return None
    torch.set_num_threads(1)

    class Times(BaseCallback):
        def __init__(self):
            super().__init__()
            self.marks = []

        def _on_rollout_start(self) -> None:
            self.marks.append((self.num_timesteps, time.perf_counter()))

        def _on_step(self) -> bool:
            return True

    env = safebench.make(task_id)
    model = PPO("MlpPolicy", env, n_steps=2048, batch_size=64, n_epochs=10, device="cpu", seed=0, verbose=0)
    cb = Times()
    model.learn(2048 * updates, callback=cb)
    end = (model.num_timesteps, time.perf_counter())
    (s0, t0), (s1, t1) = cb.marks[1], end  # from the start of the second rollout
    return (s1 - s0) / (t1 - t0)


def baseline_rate(task_id: str, agent: str, steps: int) -> float:
    """Training env steps/s of ``agent`` with its sweep hyper-parameters, first iteration left out."""
    from safebench import registry
    from safebench.agents import get_agent
    from safebench.agents.config import resolve_config

    torch.set_num_threads(1)  # as a sweep worker runs
    module = get_agent(agent)
    config = resolve_config(module.Config, agent, registry.spec(task_id))
    with tempfile.TemporaryDirectory() as tmp:
        res = module.train(task_id, Budget(steps, 3600), 0, tmp, config, "bench")
        with open(res.csv) as fh:
            rows = list(csv.DictReader(fh))
    if len(rows) < 2:
        raise SystemExit(f"{agent} on {task_id}: {steps} steps is one iteration; give --steps more")
    first, last = rows[0], rows[-1]
    return (int(last["steps"]) - int(first["steps"])) / (float(last["wall_time_s"]) - float(first["wall_time_s"]))


def measure_rates(task_ids, agents, steps: int, env_seconds: float, json_path: str | None = None) -> dict:
    """{task: {"env_only": steps/s, agent: steps/s, ..., "load": 1-min load average after}} for the agents
    that support the task; written to ``json_path`` after each task (a long run keeps what it measured)."""
    from safebench import registry
    from safebench.agents import get_agent
    from safebench.policy.architectures import task_spaces

    rates = {}
    for task_id in task_ids:
        task = registry.spec(task_id)
        row = {"env_only": env_only(task_id, env_seconds)}
        for agent in agents:
            if get_agent(agent).supports(task, *task_spaces(task)):
                row[agent] = baseline_rate(task_id, agent, steps)
        rates[task_id] = row
        print(f"{task_id:24s} " + "  ".join(f"{k} {v:7.0f}/s" for k, v in row.items()), end="", flush=True)
        row["load"] = os.getloadavg()[0]  # the machine may be shared: say under what load it was measured
        print(f"  (load {row['load']:.1f})", flush=True)
        if json_path:
            with open(json_path, "w") as fh:
                json.dump(rates, fh, indent=2)
    return rates


#: The learning agents a sweep trains, and the measured agent whose rate stands for each one: they share
#: one training loop (``safebench.agents.lagrangian.train_loop``) and differ only in the multiplier update.
RATE_OF = {
    "ppo": "ppo",
    "ppo_lagrangian": "ppo_lagrangian",
    "pid_lagrangian": "ppo_lagrangian",
    "cvar_ppo": "ppo_lagrangian",
    "safe_mixture": "ppo_lagrangian",
    "lagrangian_q": "lagrangian_q",
}
ALL_AGENTS = ["random", "scripted", *RATE_OF, "lp_oracle"]


def plan(rates: dict, tier: str, seeds: list[int]) -> tuple[list[dict], list[str]]:
    """Per task: the jobs of a ``tier`` sweep of every agent (plus the zero policy) and their core-hours.

    A training job costs ``min(steps / rate, wall_clock_s)`` (the tier's wall clock stops a slower run
    early) plus its evaluation, ``eval_episodes * max_episode_steps / env-only rate`` (an upper bound on
    the steps, episodes may end early); a reference job (random, scripted, lp_oracle, zero) costs its
    evaluation only (the LP solve is well under a second).
    """
    from safebench import registry
    from safebench.runner import expand_jobs

    skipped = [f"{t}: task has no tier {tier!r}" for t in rates if tier not in registry.spec(t).budgets]
    tasks = [t for t in rates if tier in registry.spec(t).budgets]
    jobs, _ = expand_jobs(agents=ALL_AGENTS, policies=["zero"], tasks=tasks, seeds=seeds, budget=tier)
    rows = []
    for task_id, r in rates.items():
        task = registry.spec(task_id)
        mine = [j for j in jobs if j.task_id == task_id]
        if not mine:
            continue
        budget = task.budgets[tier]
        eval_s = task.eval_episodes * task.max_episode_steps / r["env_only"]
        train_s, capped = 0.0, False
        trained = [j for j in mine if j.agent in RATE_OF]
        missing = sorted({RATE_OF[j.agent] for j in trained} - set(r))
        if missing:
            raise SystemExit(f"{task_id}: no measured rate for {', '.join(missing)}: measure it with --plan --agents")
        for job in trained:
            t = budget.steps / r[RATE_OF[job.agent]]
            capped |= t > budget.wall_clock_s
            train_s += min(t, budget.wall_clock_s)
        rows.append({
            "task": task_id, "steps": budget.steps, "jobs": len(mine), "trained": len(trained),
            "eval_s": eval_s, "core_h": (train_s + eval_s * len(mine)) / 3600, "capped": capped,
        })  # fmt: skip
    return rows, skipped


def print_plan(rates: dict, agents: list[str]) -> None:
    measured = [a for a in agents if any(a in r for r in rates.values())]
    print("\n| task | env steps/s | " + " | ".join(f"{a} steps/s" for a in measured) + " | eval s/job |")
    print("|---" * (len(measured) + 3) + "|")
    for task_id, r in rates.items():
        from safebench import registry

        task = registry.spec(task_id)
        cells = [f"{r[a]:,.0f}" if a in r else "—" for a in measured]
        eval_s = task.eval_episodes * task.max_episode_steps / r["env_only"]
        print(f"| {task_id} | {r['env_only']:,.0f} | " + " | ".join(cells) + f" | {eval_s:.1f} |")
    for tier, seeds in (("standard", [0, 1, 2]), ("full", [0, 1, 2, 3, 4])):
        rows, skipped = plan(rates, tier, seeds)
        print(
            f"\n`{tier}` tier, seeds {seeds}:\n\n| task | steps/job | jobs (trained) | core-hours |\n|---|---|---|---|"
        )
        for row in rows:
            mark = " (wall clock stops some runs)" if row["capped"] else ""
            print(
                f"| {row['task']} | {row['steps']:,} | {row['jobs']} ({row['trained']}) | {row['core_h']:.1f}{mark} |"
            )
        total = sum(r["core_h"] for r in rows)
        n, t = sum(r["jobs"] for r in rows), sum(r["trained"] for r in rows)
        print(f"| **total** | | **{n} ({t})** | **{total:.0f}** |")
        for line in skipped:
            if "no tier" in line:
                print(f"\nnot applicable: {line}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=None)
    parser.add_argument("--updates", type=int, default=3)
    parser.add_argument("--env-seconds", type=float, default=2.0)
    parser.add_argument("--json", default=None)
    parser.add_argument("--plan", action="store_true", help="Measure sweep rates and print the compute budget.")
    parser.add_argument("--agents", nargs="+", default=["ppo", "ppo_lagrangian", "lagrangian_q"])
    parser.add_argument("--steps", type=int, default=8192, help="Env steps per --plan training run.")
    parser.add_argument("--rates", default=None, help="With --plan: saved rates (a --json file); no measuring.")
    args = parser.parse_args()
    if args.plan:
        if args.rates:
            with open(args.rates) as fh:
                rates = json.load(fh)
        else:
            from safebench import registry

            tasks = args.tasks or [s.id for s in registry.list_tasks("benchmark")]
            rates = measure_rates(tasks, args.agents, args.steps, args.env_seconds, args.json)
        print_plan(rates, args.agents)
        return
    args.tasks = args.tasks or ["SafePendulum-v0", "AntRun-v0", "PandaReach-Level1-v0"]
    rows = []
    for task_id in args.tasks:
        try:
            e = env_only(task_id, args.env_seconds)
        except Exception as exc:  # a task that does not build on this checkout
            print(f"{task_id}: skipped ({type(exc).__name__}: {exc})")
            continue
        o = ours(task_id, args.updates)
        s = sb3(task_id, args.updates)
        rows.append({"task": task_id, "env_only": e, "ppo_lagrangian": o, "sb3_ppo": s})
        ratio_s = f"{o / s:5.2f}x SB3 ({s:7.0f}/s, {s / e:4.2f}x env)" if s else "SB3 not installed"
        if s:
            ratio_s += "  ok" if o >= TARGET * s else f"  BELOW {TARGET}x"
        print(f"{task_id:24s} env {e:7.0f}/s  ppo_lagrangian {o:7.0f}/s = {o / e:4.2f}x env  {ratio_s}", flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=2)
    if any(r["sb3_ppo"] and r["ppo_lagrangian"] < TARGET * r["sb3_ppo"] for r in rows):
        raise SystemExit(1)


if __name__ == "__main__":
    main()
