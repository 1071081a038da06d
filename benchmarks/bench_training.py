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
"""

from __future__ import annotations

import argparse
import csv
import json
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
    low, high = env.action_space.low, env.action_space.high
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for _ in range(100):
            _, _, term, trunc, _ = env.step(rng.uniform(low, high).astype(np.float32))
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["SafePendulum-v0", "AntRun-v0", "PandaReach-Level1-v0"])
    parser.add_argument("--updates", type=int, default=3)
    parser.add_argument("--env-seconds", type=float, default=2.0)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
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
