"""Calibration: measure a task's reference points and write them into its card.

The references (:mod:`safebench.cards`):

* ``random``: uniform random actions; ``zero``: the zero action (doing nothing);
* ``scripted``: the task family's scripted safe controller, where it has one;
* ``trot``, ``bound``: the open-loop gaits of :mod:`safebench.scenes.gaits`, the Ant's trot on
  the Ant's tasks and the HalfCheetah's bound on the HalfCheetah's;
* ``lp``: the exact LP optimum of a finite CMDP (the ``lp_oracle`` agent);
* ``ppo``: unconstrained PPO (``baselines/ppo.toml``) trained at the budget tier
  (``standard`` by default) with several seeds;
* ``ppo_lagrangian``, ``pid_lagrangian``, ``cvar_ppo``, ``safe_mixture`` (only
  when asked for, :data:`OPT_IN`): the constrained baselines, trained as
  ``ppo`` is (``safe_mixture`` where the task has a scripted controller). One
  decides *satisfiable* where no scripted controller is feasible with a return
  clearly above random's and zero's (the MuJoCo tasks), at the price of
  another set of training runs, or none: a calibration whose ``out`` is a
  sweep's folder reuses the sweep's records of these jobs where the sweep
  ran them at the same tier and seeds, evaluation root seed 0 and no
  hyper-parameter overrides (a trained job's id and record name depend on
  the job alone).

Each reference is one or more jobs of :mod:`safebench.runner` (policy jobs
for the untrained ones, agent jobs for ``lp``, ``ppo`` and the constrained
baselines), run by its
executors into ``out`` and scored on the task's evaluation seeds, so a
calibration resumes as a sweep does: rerunning it skips the jobs whose
records exist. The card gets, per reference, the mean episodic return and
per-term cost pooled over every evaluation episode of every seed, the
training steps used, the number of seeds and episodes, and the compute
(core seconds of training plus scoring, summed over the jobs; every job runs
on one core) with the machine it ran on; the checks are then decided from
the references present.
"""

from __future__ import annotations

import dataclasses
import logging
import platform
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

from safebench import cards, registry, results, runner

logger = logging.getLogger(__name__)

#: References run only when named (``--references``): they cost as much training as ``ppo``.
OPT_IN = cards.CONSTRAINED_REFERENCES
#: Policy jobs are scored only; their tier names no training budget, so one fixed tier keeps their ids stable.
POLICY_TIER = "smoke"


class CalibrationError(ValueError):
    """A calibration that cannot run; the message names the task and the culprit."""


def has_scripted(task: registry.TaskSpec) -> bool:
    module = task.entry_point.partition(":")[0]
    try:
        registry.load_builder(f"{module}:scripted_policy")
    except registry.RegistryError:
        return False
    return True


def available_references(task: registry.TaskSpec) -> list[str]:
    """The references this task can have (``scripted`` needs a controller, ``lp`` a finite CMDP)."""
    names = ["random", "zero"]
    if has_scripted(task):
        names.append("scripted")
    from safebench.policy.base import builtin_applies

    names.extend(n for n in cards.CONTROLLER_REFERENCES if builtin_applies(n, task))
    if "tabular" in task.tags:
        names.append("lp")
    names.append("ppo")
    # A constrained baseline is a reference where it can train, as a sweep decides (safe_mixture needs the
    # scripted controller it mixes in).
    from safebench.agents import get_agent
    from safebench.policy.architectures import task_spaces

    spaces = task_spaces(task)
    names.extend(n for n in OPT_IN if get_agent(n).supports(task, *spaces))
    return names


def calibration_jobs(
    task_id: str, references: Iterable[str], budget: str = "standard", seeds: Sequence[int] = (0, 1, 2)
) -> dict[str, list[runner.Job]]:
    """The jobs of each reference, by reference name."""
    task = registry.spec(task_id)
    possible = available_references(task)
    jobs: dict[str, list[runner.Job]] = {}
    for name in references:
        if name not in cards.REFERENCE_NAMES:
            raise CalibrationError(f"unknown reference {name!r}; known: {', '.join(cards.REFERENCE_NAMES)}")
        if name not in possible:
            raise CalibrationError(f"task {task_id} has no {name!r} reference; it has {', '.join(possible)}")
        if name in ("random", "zero", "scripted", *cards.CONTROLLER_REFERENCES):
            jobs[name] = [runner.Job(task_id, policy=name, seed=0, budget=POLICY_TIER)]
        elif name == "lp":
            jobs[name] = [runner.Job(task_id, agent="lp_oracle", seed=0, budget=POLICY_TIER)]
        else:
            if budget not in task.budgets:
                raise CalibrationError(
                    f"task {task_id} has no budget tier {budget!r}; its tiers: {', '.join(task.budgets)}"
                )
            jobs[name] = [runner.Job(task_id, agent=name, seed=s, budget=budget) for s in seeds]
    return jobs


def summarise(records: Sequence[dict[str, Any]], terms: Sequence[str]) -> tuple[dict[str, Any], float]:
    """A card reference from the records of one reference's jobs, and their compute in core seconds."""
    episodes = [ep for rec in records for ep in rec["episodes"]]
    if not episodes:
        raise CalibrationError("no evaluation episodes in the records")
    n = len(episodes)
    steps = [int((rec.get("training") or {}).get("steps_used", 0)) for rec in records]
    seconds = sum(float(rec.get("wall_time_s", 0.0)) for rec in records)
    seconds += sum(float((rec.get("training") or {}).get("wall_time_s", 0.0)) for rec in records)
    ref = {
        "return": sum(ep["return"] for ep in episodes) / n,
        "costs": {t: sum(ep["costs"][t] for ep in episodes) / n for t in terms},
        "steps": max(steps) if steps else 0,
        "seeds": len(records),
        "episodes": n,
        "statuses": sorted({rec["status"] for rec in records}),
    }
    return ref, seconds


def hardware() -> str:
    """The CPU model and core count of this machine (the compute's unit is one of its cores)."""
    import os

    return f"{results.cpu_model()}, {os.cpu_count()} logical cores, {platform.system()} {platform.machine()}"


def records_machine(records: Sequence[dict[str, Any]]) -> str:
    """The machine that made a reference's records: their processor (records of suite 0.4.0's last ones name
    it); this machine where a record does not say (a record reused from a sweep folder may come from another,
    or from a Ray worker)."""
    here = hardware()
    named = set()
    for rec in records:
        prov = rec.get("provenance") or {}
        cpu = prov.get("cpu")
        if not cpu:
            return here
        if cpu == results.cpu_model():
            named.add(here)
        else:
            system = str(prov.get("platform") or "").split("-", 1)[0]
            named.add(", ".join(p for p in (cpu, f"{system} {prov.get('machine') or ''}".strip()) if p))
    return "; ".join(sorted(named)) or here


def describe_machines(machines: dict[str, str]) -> str:
    """One machine's description, or each machine with the references measured on it."""
    by_machine: dict[str, list[str]] = {}
    for name, machine in sorted(machines.items()):
        by_machine.setdefault(machine or "unknown machine", []).append(name)
    if len(by_machine) <= 1:
        return next(iter(by_machine), "")
    return "; ".join(f"{machine} ({', '.join(names)})" for machine, names in by_machine.items())


@dataclasses.dataclass
class Calibration:
    card: dict[str, Any]
    results: list[runner.JobResult]
    failed: list[str]
    card_path: Path | None


def calibrate(
    task_id: str,
    *,
    references: Iterable[str] | None = None,
    budget: str = "standard",
    seeds: Sequence[int] = (0, 1, 2),
    out_dir: str | Path,
    executor: runner.Executor | None = None,
    card_dir: str | Path | None = None,
    write: bool = True,
    on_event: Callable | None = None,
) -> Calibration:
    """Run (or resume) the reference jobs of a task and write the references into its card."""
    task = registry.spec(task_id)
    names = list(references) if references is not None else [n for n in available_references(task) if n not in OPT_IN]
    jobs = calibration_jobs(task_id, names, budget, seeds)
    out = Path(out_dir)
    executor = executor or runner.InlineExecutor()
    flat = [job for group in jobs.values() for job in group]
    done = runner.run_sweep(flat, out, executor, on_event)
    by_id = {res.job_id: res for res in done}
    card = cards.load_card(task_id, card_dir) or cards.new_card(task)
    if card["spec_hash"] != task.hash:  # references of another spec describe another task
        logger.warning(
            "card of %s was measured on spec %s; now %s: its references are dropped",
            task_id,
            card["spec_hash"][:8],
            task.hash[:8],
        )
        card["references"], card["spec_hash"] = {}, task.hash
        card["compute"] = {"core_seconds": 0.0, "hardware": ""}
    terms = [c.name for c in task.costs]
    failed = []
    compute = dict(card["compute"].get("references", {}))
    # The machine of each reference: a recalibration of some references on another machine keeps the others'.
    machines = dict(card["compute"].get("machines", {}))
    for name in card["references"]:
        machines.setdefault(name, card["compute"].get("hardware", ""))
    for name, group in jobs.items():
        records = []
        for job in group:
            res = by_id.get(job.id)
            if res is None or res.status == "failed" or res.record is None:
                failed.append(f"{name}: {job.label}: {res.error if res else 'not run'}")
                continue
            records.append(results.read_record(results.record_path(out / runner.RECORDS, res.record)))
        if len(records) != len(group):
            continue  # a reference is written whole or not at all
        ref, seconds = summarise(records, terms)
        card["references"][name] = ref
        compute[name] = seconds
        machines[name] = records_machine(records)
    card["compute"] = {
        "core_seconds": sum(compute.values()),
        "hardware": describe_machines(machines),
        "references": compute,
        "machines": machines,
    }
    card["checks"] = cards.decide_checks(card["references"], task.cost_limits)
    path = cards.write_card(card, card_dir) if write else None
    return Calibration(card, done, failed, path)
