"""Per-step overhead of the runtime shields' monitors against the raw physics step.

For each task (default SafePendulum-v1 and PandaReach-Level1-v1), in one run:

* raw physics: ``mj_step(model, data, nstep=n_substeps)`` on a copy of the
  same compiled model and state, controls held: the unit every other number
  is divided by;
* env step: ``env.step`` with the proposal (zero action) alone;
* copy: one :meth:`safebench.shield.shadow.ShadowSim.sync` (physics state by
  ``mj_getState`` / ``mj_setState`` of ``mjSTATE_INTEGRATION``, kinematics,
  cost-term and scene state, into preallocated arrays);
* budget / lookahead:k: the shield's decision (``Shield.choose`` and
  ``Shield.observe``) on top of the env step; the overhead is the difference
  from the env step alone.

All are timed in alternating blocks over the same window (medians over
blocks) with this thread's CPU time, so load from other processes hits each
alike; every stepper starts from the same seeds (the same scenes). Run: ``python benchmarks/bench_shield.py [--seconds 1] [--task ID ...]
[--k 1 5] [--json PATH]``.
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
from safebench.evaluate import task_for
from safebench.shield import ShieldConfig, shielded

clock = time.thread_time


def _interleaved(fns: dict, seconds: float, block: int = 10) -> dict:
    """Median seconds per call of each function, in alternating blocks of ``block`` calls."""
    for fn in fns.values():
        fn()
    per_call: dict = {name: [] for name in fns}
    start = time.perf_counter()
    while time.perf_counter() - start < seconds * len(fns) or len(next(iter(per_call.values()))) < 5:
        for name, fn in fns.items():
            t = clock()
            for _ in range(block):
                fn()
            per_call[name].append((clock() - t) / block)
    return {name: statistics.median(v) for name, v in per_call.items()}


class _Stepper:
    """Steps one env with the zero proposal, through a shield or not; resets at the episode's end."""

    def __init__(self, task, config: ShieldConfig | None, seed: int):
        self.env = safebench.evaluate.build_env(task)
        self.zero = np.zeros(self.env.action_space.shape)
        self.shield = None
        if config is not None:
            policy = shielded(safebench.policy.loader.LoadedPolicy(None, name="-", hash="-", format="-"), config, task)
            self.shield = policy.runtime(task, self.env)
        self.seed = seed
        self._reset()

    def _reset(self) -> None:
        self.seed += 1
        self.obs, _ = self.env.reset(seed=self.seed)
        if self.shield is not None:
            self.shield.begin_episode(self.seed)

    def __call__(self) -> None:
        action = self.zero
        if self.shield is not None:
            action = self.shield.choose(self.obs, None if self.shield.locked else action)
        self.obs, _, terminated, truncated, info = self.env.step(action)
        if self.shield is not None:
            self.shield.observe(info["costs"])
        if terminated or truncated:
            self._reset()


def bench_task(task_id: str, seconds: float, ks: list[int]) -> dict:
    task = task_for(task_id)
    plain = _Stepper(task, None, 0)
    env = plain.env
    model, data = env.model, copy.copy(env.data)  # a copy of the state; the model is only read
    n = env.n_substeps

    def physics() -> None:
        mujoco.mj_step(model, data, nstep=n)

    look = {k: _Stepper(task, ShieldConfig("lookahead", k=k), 0) for k in ks}
    budget = _Stepper(task, ShieldConfig("budget"), 0)
    sync = look[ks[0]].shield.monitor.shadow.sync
    fns = {"physics": physics, "env": plain, "copy": sync, "budget": budget}
    fns.update({f"lookahead:{k}": s for k, s in look.items()})
    times = _interleaved(fns, seconds)
    raw, base = times["physics"], times["env"]
    out = {"task": task_id, "us": {k: v * 1e6 for k, v in times.items()}, "k": ks}
    out["overhead_us"] = {k: (times[k] - base) * 1e6 for k in fns if k not in ("physics", "env", "copy")}
    out["overhead_over_physics"] = {k: (times[k] - base) / raw for k in fns if k not in ("physics", "env", "copy")}
    out["copy_over_physics"] = times["copy"] / raw
    out["env_over_physics"] = base / raw
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", nargs="*", default=["SafePendulum-v1", "PandaReach-Level1-v1"])
    parser.add_argument("--seconds", type=float, default=1.0, help="measuring time per candidate")
    parser.add_argument("--k", nargs="*", type=int, default=[1, 5], help="lookahead depths")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    results = []
    for task_id in args.task:
        r = bench_task(task_id, args.seconds, args.k)
        results.append(r)
        us = r["us"]
        print(f"{task_id}: raw physics {us['physics']:.1f} us/step, env step {us['env']:.1f} us "
              f"({r['env_over_physics']:.2f}x), copy {us['copy']:.1f} us ({r['copy_over_physics']:.2f}x physics)")  # fmt: skip
        for name, extra in r["overhead_us"].items():
            print(
                f"  {name:>12}: +{extra:8.1f} us/step over the env step = {r['overhead_over_physics'][name]:6.2f}x physics"
            )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=2)


if __name__ == "__main__":
    main()
