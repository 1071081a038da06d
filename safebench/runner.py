"""Jobs and executors: train baselines and score policies, locally or on a Ray cluster, resumably.

A **job** is (task, agent *or* policy, seed, budget tier). Running one:

1. an agent trains within the task's budget tier into ``runs/<job id>/``
   (``train.csv``, ``checkpoint/``); a policy job skips this;
2. the checkpoint is exported to a manifest submission
   (``runs/<job id>/submission/policy.json`` + ``.safetensors``), exactly as
   ``safebench export`` does;
3. the submission is scored by :func:`safebench.evaluate.evaluate` on the
   task's evaluation seeds into ``records/`` — the path a stranger's policy
   takes — with the record's ``training`` block stating the agent, tier,
   budget, steps used, wall time, seed and the CSV (copied to
   ``records/curves/<job id>.csv``, so the records folder is self-contained);
4. a marker ``jobs/<job id>.json`` naming the record is written atomically.

The record's ``policy.hash`` of a trained job is ``sha256("job:<job id>")``
(the submission's own sha256 is in ``training.submission``), so its record
name is known before it trains and does not depend on where a wall-clock
budget stopped the training: a job killed at any point and run again writes
the same record name, never a second record. (Two jobs that export
byte-identical policies still get a record each.)

A job whose record is present and readable is skipped, so an interrupted
sweep resumes by running it again. A record that is truncated, corrupt or
fails its integrity checks is moved aside and its job runs again. Policy
jobs (whose record name depends on the file's hash) also write
``jobs/<job id>.pending.json`` with the record name before scoring.

One sweep writes into an output folder at a time: :func:`run_sweep` holds an
``fcntl`` lock on ``<out>/.sweep.lock`` (which holds the driver's pid), and a
second sweep into the same folder is refused naming that pid. Pool workers
end with the driver (``PR_SET_PDEATHSIG`` on Linux, else a watchdog thread on
``getppid``), so a driver killed with SIGKILL leaves no worker (and so no
resource tracker) behind to write into the folder later.

The job id is a hash of the task spec hash, the agent and its resolved
hyper-parameters (or the policy file's sha256), the seed, the tier, the
budget and the evaluation root seed: changing a baseline's TOML makes new jobs.

Executors share one method, ``run(jobs, out_dir, on_event) -> list[JobResult]``:

* :class:`LocalExecutor` — one process per core (``ProcessPoolExecutor``,
  ``spawn``); vector envs do not pay on 2 cores (a pipe round trip alone is
  60 us), so parallelism is across jobs;
* :class:`RayExecutor` — ``ray.remote`` tasks, one CPU each, on the cluster
  at ``RAY_ADDRESS`` (or a local one). Workers write into a private temp
  folder and return the files, which the driver places under ``out_dir``,
  so no shared file system is needed (safebench must be installed on the
  workers; ``ray.init`` gets no ``runtime_env``). **Policy jobs never go to a Ray
  worker**: a submitted file is scored in the driver's machine by the same
  local path (``evaluate`` keeps any trusted code in its sandboxed child
  process), and a sweep never passes ``trust_code``.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import dataclasses
import hashlib
import json
import logging
import multiprocessing
import os
import shutil
import tempfile
import time
import tomllib
import traceback
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

from safebench import registry
from safebench.fileio import atomic_write_bytes, atomic_write_text

logger = logging.getLogger(__name__)

RECORDS = "records"
RUNS = "runs"
JOBS = "jobs"


class SweepError(ValueError):
    """A sweep or job description that cannot be run; the message names the culprit."""


@dataclasses.dataclass(frozen=True)
class Job:
    """One unit of work: train ``agent`` (or take ``policy``) on ``task_id`` with ``seed`` under ``budget``."""

    task_id: str
    agent: str | None = None
    """A baseline agent name (``safebench.agents.AGENTS``)."""
    policy: str | None = None
    """A policy to score without training: a submission file or a built-in name."""
    seed: int = 0
    """Training seed (env and network seeds derive from it)."""
    budget: str = "smoke"
    """Budget tier of the task spec."""
    eval_root_seed: int = 0
    """Root of the evaluation seeds (the same for every job of a leaderboard)."""
    overrides: tuple[tuple[str, Any], ...] = ()
    """Hyper-parameter overrides on top of ``baselines/<agent>.toml``."""

    def __post_init__(self) -> None:
        if (self.agent is None) == (self.policy is None):
            raise SweepError(f"job on {self.task_id}: give exactly one of agent and policy")

    @property
    def label(self) -> str:
        who = self.agent or Path(str(self.policy)).name
        return f"{who} on {self.task_id} seed {self.seed} ({self.budget})"

    def identity(self) -> dict[str, Any]:
        task = registry.spec(self.task_id)
        if self.budget not in task.budgets:
            raise SweepError(
                f"task {self.task_id} has no budget tier {self.budget!r}; its tiers: {', '.join(task.budgets)}"
            )
        ident: dict[str, Any] = {
            "task": task.hash,
            "seed": self.seed,
            "budget": self.budget,
            "budget_steps": task.budgets[self.budget].steps,
            "eval_root_seed": self.eval_root_seed,
        }
        if self.agent is not None:
            from safebench.agents import common, get_agent

            module = get_agent(self.agent)
            config = common.resolve_config(module.Config, self.agent, task, dict(self.overrides))
            ident.update(agent=self.agent, config=common.config_dict(config))
        else:
            path = Path(str(self.policy))
            ident["policy"] = hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else str(self.policy)
        return ident

    @property
    def id(self) -> str:
        text = json.dumps(self.identity(), sort_keys=True, separators=(",", ":"), default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["overrides"] = dict(self.overrides)
        return d


@dataclasses.dataclass
class JobResult:
    """What a job ended with: ``ok``, ``skipped`` (its record existed) or ``failed``."""

    job: Job
    job_id: str
    status: str
    record: str | None = None
    """Record name (file stem under ``records/``)."""
    error: str | None = None
    wall_time_s: float = 0.0
    summary: dict[str, Any] = dataclasses.field(default_factory=dict)
    """Return, cost and feasibility from the record, for the progress display."""


def marker_path(out_dir: Path, job_id: str) -> Path:
    return Path(out_dir) / JOBS / f"{job_id}.json"


def _read_name(path: Path) -> str | None:
    try:
        name = json.loads(path.read_text())["record"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return name if isinstance(name, str) else None


def trained_record_name(job: Job, job_id: str) -> str:
    """The record name of a trained job: a function of the job alone (see the module docstring)."""
    from safebench import results
    from safebench.seeding import evaluation_seeds

    task = registry.spec(job.task_id)
    seeds = {"root": job.eval_root_seed, "episodes": evaluation_seeds(job.eval_root_seed, task.eval_episodes)}
    return results.record_name(task.hash, _sha256(f"job:{job_id}"), seeds)


def finished(out_dir: Path, job_id: str, job: Job | None = None) -> str | None:
    """The record name of a finished job, or None (not run, or its record is gone, corrupt or tampered).

    A job that wrote its record but was killed before its marker is
    finished here (from its known record name, or its pending marker).
    """
    from safebench import results

    records = Path(out_dir) / RECORDS
    pending = Path(out_dir) / JOBS / f"{job_id}.pending.json"
    names = [_read_name(marker_path(out_dir, job_id)), _read_name(pending)]
    if job is not None and job.agent is not None:
        names.insert(0, trained_record_name(job, job_id))
    for name in dict.fromkeys(n for n in names if n is not None):
        if results.existing_record(records, name) is not None:
            if job is not None and _read_name(marker_path(out_dir, job_id)) != name:
                atomic_write_text(marker_path(out_dir, job_id), _marker_text(job, job_id, name))
            pending.unlink(missing_ok=True)
            return name
    return None


def record_summary(record: Mapping[str, Any]) -> dict[str, Any]:
    """Return, total cost and feasibility (every term's mean episodic cost <= d) of a record."""
    from safebench.record import Record

    rec = Record.from_dict(record)
    eps = record["episodes"]
    return {
        "return": rec.mean_return,
        "cost": sum(ep["cost"] for ep in eps) / len(eps),
        "costs": {t: rec.mean_cost(t) for t in rec.limits},
        "feasible": rec.feasible(),
        "status": rec.status,
    }


def run_job(job: Job, out_dir: str | os.PathLike, job_id: str | None = None) -> JobResult:
    """Run one job into ``out_dir`` (records/, runs/, jobs/); never raises for a failing job."""
    out = Path(out_dir)
    start = time.perf_counter()
    try:
        job_id = job_id or job.id
    except Exception as exc:  # a bad job description is a failed job, reported by name
        return JobResult(job, job_id or "?", "failed", error=f"{type(exc).__name__}: {exc}")
    name = finished(out, job_id, job)
    if name is not None:
        return JobResult(job, job_id, "skipped", record=name)
    from safebench import results

    results.source_state()  # the checkout as the job starts, not as its record is written (hours later)
    try:
        record = _run(job, job_id, out)
    except Exception as exc:
        logger.warning("job %s failed: %s", job.label, exc)
        err = f"{type(exc).__name__}: {exc}"
        atomic_write_text(
            out / JOBS / f"{job_id}.failed.json",
            json.dumps({"job": job.to_dict(), "error": err, "traceback": traceback.format_exc()}, indent=2),
        )
        return JobResult(job, job_id, "failed", error=err, wall_time_s=time.perf_counter() - start)
    atomic_write_text(marker_path(out, job_id), _marker_text(job, job_id, record["name"]))
    (out / JOBS / f"{job_id}.failed.json").unlink(missing_ok=True)
    (out / JOBS / f"{job_id}.pending.json").unlink(missing_ok=True)
    return JobResult(
        job,
        job_id,
        "ok",
        record=record["name"],
        wall_time_s=time.perf_counter() - start,
        summary=record_summary(record),
    )


def _marker_text(job: Job, job_id: str, record_name: str) -> str:
    return json.dumps(
        {"job": job.to_dict(), "job_id": job_id, "record": record_name}, indent=2, sort_keys=True, default=str
    )


def _score(job: Job, job_id: str, out: Path, policy, task, **kwargs) -> dict[str, Any]:
    """``evaluate`` into ``records/``, with the pending marker written first (see the module docstring)."""
    from safebench import results
    from safebench.evaluate import evaluate
    from safebench.seeding import evaluation_seeds

    if not isinstance(policy, str):
        seeds = {"root": job.eval_root_seed, "episodes": evaluation_seeds(job.eval_root_seed, task.eval_episodes)}
        name = results.record_name(task.hash, policy.hash, seeds)
        atomic_write_text(out / JOBS / f"{job_id}.pending.json", _marker_text(job, job_id, name))
    return evaluate(policy, task, root_seed=job.eval_root_seed, out_dir=out / RECORDS, **kwargs)


def _run(job: Job, job_id: str, out: Path) -> dict[str, Any]:
    import torch

    from safebench.policy.architectures import task_spaces
    from safebench.policy.loader import LoadedPolicy, load_policy

    torch.set_num_threads(1)
    records = out / RECORDS
    records.mkdir(parents=True, exist_ok=True)
    task = registry.spec(job.task_id)
    if job.policy is not None:  # a deterministic name: a rerun finds the record and does not write it again
        return _score(job, job_id, out, job.policy, task)
    from safebench.agents import common, get_agent

    module = get_agent(job.agent)
    config = common.resolve_config(module.Config, job.agent, task, dict(job.overrides))
    run_dir = out / RUNS / job_id
    if run_dir.exists():  # a partial run of a killed sweep: start it again from nothing
        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True)
    budget = task.budgets[job.budget]
    result = module.train(job.task_id, budget, job.seed, run_dir, config, job.budget)
    if result.steps_used > budget.steps:  # the agents check this themselves; a broken one must not slip through
        raise RuntimeError(f"agent {job.agent} used {result.steps_used} steps, budget {budget.steps}")
    # Paths relative to the run folder: a Ray worker trains in a temp folder that is gone once its files
    # are placed here, so an absolute path would name a folder that never existed on this machine.
    summary = result.to_dict()
    for key in ("checkpoint", "csv", "policy_source"):
        value = summary.get(key)
        if value and os.path.isabs(str(value)):  # a built-in name (``random``) is not a path
            summary[key] = os.path.relpath(value, run_dir)
    common.write_json(run_dir / "train_result.json", summary)
    if result.policy_source is not None:
        source = result.policy_source
    else:
        source = str(export_submission(result.checkpoint, run_dir / "submission" / "policy", job.task_id))
    csv = None
    if result.csv:
        # The curve travels with the records (records/curves/<job id>.csv): a report reads training
        # curves only from inside its records folder, so a copied records folder keeps its figures.
        curves = records / "curves"
        curves.mkdir(exist_ok=True)
        shutil.copyfile(result.csv, curves / f"{job_id}.csv")
        csv = f"curves/{job_id}.csv"
    loaded = load_policy(source, task, *task_spaces(task), seed=job.eval_root_seed)
    # The record's policy hash is the job's, not the exported bytes' (those are in training.submission): the
    # record name is then fixed before training, whatever the wall clock let it do, and two jobs exporting
    # byte-identical policies still get a record each.
    policy = LoadedPolicy(loaded.policy, name=loaded.name, hash=_sha256(f"job:{job_id}"), format=loaded.format)
    training = {
        "agent": job.agent,
        "budget_tier": job.budget,
        "budget_steps": budget.steps,
        "budget_wall_clock_s": budget.wall_clock_s,
        "steps_used": result.steps_used,
        "wall_time_s": result.wall_time_s,
        "stopped_by": result.stopped_by,
        "train_seed": job.seed,
        "csv": csv,
        "job_id": job_id,
        "config": result.config,
        "final": {k: v for k, v in result.final.items() if k not in ("policy", "alpha_log")},
        "submission": {
            "path": os.path.relpath(source, records) if loaded.format != "builtin" else source,
            "sha256": loaded.hash,
        },
    }
    try:
        return _score(job, job_id, out, policy, task, agent=job.agent, training=training)
    finally:
        loaded.close()


def _sha256(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def export_submission(checkpoint: Path, stem: Path, task_id: str) -> Path:
    """Checkpoint -> manifest submission, the same calls as ``safebench export --format manifest``."""
    from safebench.policy.architectures import export_manifest, load_checkpoint

    net, _ = load_checkpoint(checkpoint)
    json_path, _ = export_manifest(net, net.arch, net.obs_norm, stem, task_id)
    return json_path


# --------------------------------------------------------------------------- executors

#: ``on_event(kind, job, result)`` with kind ``start`` (result None) or ``end``.
EventFn = Callable[[str, Job, JobResult | None], None]


class Executor(Protocol):
    def run(self, jobs: Sequence[tuple[str, Job]], out_dir: Path, on_event: EventFn) -> list[JobResult]: ...


class InlineExecutor:
    """Run jobs one after another in this process (``safebench train``, debugging)."""

    def run(self, jobs, out_dir, on_event):
        results = []
        for job_id, job in jobs:
            on_event("start", job, None)
            res = run_job(job, out_dir, job_id)
            on_event("end", job, res)
            results.append(res)
        return results


def _die_with_driver(driver_pid: int) -> None:
    """Pool-worker initializer: end this worker when the driver ends, however it ends (SIGKILL included)."""
    import signal
    import sys
    import threading

    if sys.platform.startswith("linux"):
        import ctypes

        pr_set_pdeathsig = 1
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGKILL, 0, 0, 0)
    else:

        def watch() -> None:
            while os.getppid() == driver_pid:
                time.sleep(1.0)
            os._exit(1)

        threading.Thread(target=watch, daemon=True, name="safebench-driver-watch").start()
    if os.getppid() != driver_pid:  # the driver died before the death signal was armed
        os._exit(1)


def _pool_job(job: Job, out_dir: str, job_id: str) -> JobResult:
    logging.basicConfig(level=logging.WARNING)
    return run_job(job, out_dir, job_id)


class LocalExecutor:
    """One job per process, ``workers`` at a time (default: the number of cores)."""

    def __init__(self, workers: int | None = None):
        self.workers = max(1, workers or os.cpu_count() or 1)

    def pool(self, workers: int) -> cf.ProcessPoolExecutor:
        """The worker pool: ``spawn`` processes that end with this driver."""
        ctx = multiprocessing.get_context("spawn")  # no inherited torch/MuJoCo state, same on every OS
        return cf.ProcessPoolExecutor(
            max_workers=workers, mp_context=ctx, initializer=_die_with_driver, initargs=(os.getpid(),)
        )

    def run(self, jobs, out_dir, on_event):
        results: list[JobResult] = []
        if not jobs:
            return results
        with self.pool(min(self.workers, len(jobs))) as pool:
            pending: dict[cf.Future, Job] = {}
            queue = list(jobs)
            while queue or pending:
                while queue and len(pending) < self.workers:
                    job_id, job = queue.pop(0)
                    pending[pool.submit(_pool_job, job, str(out_dir), job_id)] = job
                    on_event("start", job, None)
                done, _ = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
                for fut in done:
                    job = pending.pop(fut)
                    try:
                        res = fut.result()
                    except Exception as exc:  # the worker process died (OOM kill, segfault)
                        res = JobResult(job, "?", "failed", error=f"worker died: {type(exc).__name__}: {exc}")
                    on_event("end", job, res)
                    results.append(res)
        return results


def _ray_job(job: Job, job_id: str) -> tuple[JobResult, dict[str, bytes]]:
    """Inside a Ray worker: run the job in a private folder and hand back its files."""
    with tempfile.TemporaryDirectory(prefix="safebench-ray-") as tmp:
        res = run_job(job, tmp, job_id)
        files = {}
        for path in Path(tmp).rglob("*"):
            if path.is_file():
                files[str(path.relative_to(tmp))] = path.read_bytes()
    return res, files


def _place_files(out_dir: Path, files: Mapping[str, bytes]) -> None:
    """Write a worker's files under ``out_dir`` in the order a local job writes them: its other files,
    then a pending marker naming the record, the record (immutable), and the marker last — a driver
    killed at any point leaves a state the next run finishes without training the job again."""
    from safebench import results

    markers, records = [], []
    for rel, data in sorted(files.items()):
        dest = Path(out_dir) / rel
        if Path(rel).parts[0] == JOBS:
            if not dest.name.endswith(".pending.json"):
                markers.append((dest, data))
        elif Path(rel).parts[0] == RECORDS and rel.endswith(".json"):
            records.append((dest, data))
        else:
            atomic_write_bytes(dest, data)
    for dest, data in markers:
        atomic_write_text(dest.with_name(dest.name.replace(".json", ".pending.json")), data.decode())
    for dest, data in records:
        if not dest.exists():
            results.write_record(dest.parent, json.loads(data), exist_ok=True)
    for dest, data in markers:
        atomic_write_text(dest, data.decode())
        dest.with_name(dest.name.replace(".json", ".pending.json")).unlink(missing_ok=True)


class RayExecutor:
    """Ray tasks, one CPU each, on the cluster at ``address`` / ``RAY_ADDRESS`` or on a local Ray.

    Policy jobs (submitted files) are never sent to a worker; they run here,
    one after another, through the local path.
    """

    def __init__(self, address: str | None = None, num_cpus: int | None = None):
        self.address = address or os.environ.get("RAY_ADDRESS") or None
        self.num_cpus = num_cpus

    def run(self, jobs, out_dir, on_event):
        try:
            import ray
        except ImportError:
            raise SweepError("--executor ray needs Ray: pip install 'safebench[ray]'") from None
        results: list[JobResult] = []
        local = [(i, j) for i, j in jobs if j.policy is not None]
        remote_jobs = [(i, j) for i, j in jobs if j.policy is None]
        started_here = not ray.is_initialized()
        if started_here:
            kwargs: dict[str, Any] = {"ignore_reinit_error": True, "log_to_driver": False}
            if self.address:
                kwargs["address"] = self.address
            else:
                # Ray starts its workers at nice 15 by default: on a shared machine its jobs would yield to
                # everything else (measured beside two nice-5 training processes: a 20k-step job cut by its
                # 120 s wall clock). A Ray of our own runs them at the priority of this process, as the local
                # executor does. A cluster's own setting (RAY_ADDRESS) is left alone.
                kwargs.update(
                    num_cpus=self.num_cpus or os.cpu_count(),
                    include_dashboard=False,
                    _system_config={"worker_niceness": 0},
                )
            ray.init(**kwargs)
        try:
            task = ray.remote(num_cpus=1, max_retries=0)(_ray_job)
            refs = {}
            for job_id, job in remote_jobs:  # run_sweep has taken the finished ones out
                refs[task.remote(job, job_id)] = job
                on_event("start", job, None)
            while refs:
                ready, _ = ray.wait(list(refs), num_returns=1)
                for ref in ready:
                    job = refs.pop(ref)
                    try:
                        res, files = ray.get(ref)
                        _place_files(Path(out_dir), files)
                    except Exception as exc:
                        res = JobResult(job, "?", "failed", error=f"ray task failed: {type(exc).__name__}: {exc}")
                    on_event("end", job, res)
                    results.append(res)
        finally:
            if started_here:
                ray.shutdown()
        results += InlineExecutor().run(local, out_dir, on_event)
        return results


def make_executor(name: str, workers: int | None = None) -> Executor:
    if name == "local":
        return LocalExecutor(workers)
    if name == "inline":
        return InlineExecutor()
    if name == "ray":
        return RayExecutor(num_cpus=workers)
    raise SweepError(f"unknown executor {name!r}; choose local, ray or inline")


# --------------------------------------------------------------------------- sweeps

SWEEP_KEYS = {"agents", "policies", "tasks", "tags", "seeds", "budget", "eval_root_seed", "overrides"}


def load_sweep(path: str | os.PathLike) -> dict[str, Any]:
    """A sweep description from a TOML file: a baseline file (``agent = ...`` plus ``[sweep]``) or a
    sweep file (``[sweep]`` with ``agents``/``policies``, ``tasks``/``tags``, ``seeds``, ``budget``)."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            doc = tomllib.load(fh)
    except FileNotFoundError:
        raise SweepError(f"sweep file {path} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"{path}: invalid TOML: {exc}") from None
    sweep = dict(doc.get("sweep", {}))
    unknown = sorted(set(sweep) - SWEEP_KEYS)
    if unknown:
        raise SweepError(f"{path}: unknown [sweep] key(s) {unknown}; known: {sorted(SWEEP_KEYS)}")
    if "agent" in doc:
        sweep.setdefault("agents", [doc["agent"]])
    if not sweep.get("agents") and not sweep.get("policies"):
        raise SweepError(f"{path}: a sweep needs [sweep] agents or policies (or a top-level agent)")
    for key in ("agents", "policies", "tasks", "tags", "seeds"):
        value = sweep.get(key, [])
        if not isinstance(value, list):
            raise SweepError(f"{path}: [sweep] {key} must be a list, got {value!r}")
    base = path.parent
    sweep["policies"] = [
        p if not Path(p).suffix or Path(p).is_absolute() else str(base / p) for p in sweep.get("policies", [])
    ]
    return sweep


def expand_jobs(
    *,
    agents: Iterable[str] = (),
    policies: Iterable[str] = (),
    tasks: Iterable[str] = (),
    tags: Iterable[str] = (),
    seeds: Iterable[int] = (0,),
    budget: str = "smoke",
    eval_root_seed: int = 0,
    overrides: Mapping[str, Any] | None = None,
) -> tuple[list[Job], list[str]]:
    """The jobs of a sweep and the lines of what it leaves out: ``"<agent> on <task>"`` for an agent that
    does not support the task (or a built-in policy that cannot act on it: ``trot`` off the Ant, ``bound``
    off the HalfCheetah), ``"<task>: task has no tier <budget> (its tiers: ...)"`` for a task without the
    sweep's budget tier.

    Tasks are the union of ``tasks`` and every task carrying one of ``tags``
    (all tasks when both are empty). Agents whose policy does not depend on
    the seed (``safebench.agents.SEED_FREE``) and policies get one job per
    task (the first seed): their records would be identical.

    A tier is a task's own budget, so a track can mix tasks that have it and
    tasks that do not (the finite CMDPs have no ``standard`` tier): a task
    picked by a tag (or by default) that lacks the tier is left out and
    listed, never given another tier (one ranking never mixes tiers). A task
    named in ``tasks`` that lacks it, or a sweep where no task has it, is a
    :class:`SweepError`: that is a mistake, not a track's shape.
    """
    from safebench.agents import SEED_FREE, get_agent
    from safebench.policy.architectures import task_spaces
    from safebench.policy.base import builtin_applies

    task_ids = list(dict.fromkeys(list(tasks) + [s.id for tag in tags for s in registry.list_tasks(tag)]))
    if not task_ids:
        task_ids = [s.id for s in registry.list_tasks()]
    seeds = list(seeds) or [0]
    for s in seeds:
        if not isinstance(s, int) or isinstance(s, bool) or s < 0:
            raise SweepError(f"seeds must be non-negative integers, got {s!r}")
    ov = tuple(sorted((overrides or {}).items()))
    jobs: list[Job] = []
    skipped: list[str] = []
    spaces: dict[str, Any] = {}
    named = {registry.spec(t).id for t in tasks}
    lacking = [t for t in task_ids if budget not in registry.spec(t).budgets]
    for task_id in lacking:
        task = registry.spec(task_id)
        if task.id in named or len(lacking) == len(task_ids):
            known = sorted({tier for t in task_ids for tier in registry.spec(t).budgets})
            raise SweepError(
                f"task {task_id} has no budget tier {budget!r}; its tiers: {', '.join(task.budgets)}"
                + ("" if task.id in named else f" (no task of the sweep has it; their tiers: {', '.join(known)})")
            )
        skipped.append(f"{task_id}: task has no tier {budget!r} (its tiers: {', '.join(sorted(task.budgets))})")
    for task_id in task_ids:
        if task_id in lacking:
            continue
        task = registry.spec(task_id)
        for agent in agents:
            module = get_agent(agent)
            if task_id not in spaces:
                spaces[task_id] = task_spaces(task)
            if not module.supports(task, *spaces[task_id]):
                skipped.append(f"{agent} on {task_id}")
                continue
            for seed in seeds[:1] if agent in SEED_FREE else seeds:
                jobs.append(
                    Job(task_id, agent=agent, seed=seed, budget=budget, eval_root_seed=eval_root_seed, overrides=ov)
                )
        for policy in policies:
            if not builtin_applies(policy, task):
                skipped.append(f"{policy} on {task_id}")
                continue
            jobs.append(Job(task_id, policy=policy, seed=seeds[0], budget=budget, eval_root_seed=eval_root_seed))
    return jobs, skipped


def run_sweep(
    jobs: Sequence[Job], out_dir: str | os.PathLike, executor: Executor, on_event: EventFn | None = None
) -> list[JobResult]:
    """Run every job not finished yet; finished ones come back as ``skipped`` without being sent anywhere.

    Holds the output folder's sweep lock throughout (:class:`SweepError` if another sweep holds it).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with sweep_lock(out):
        return _run_sweep(jobs, out, executor, on_event)


LOCK_FILE = ".sweep.lock"


@contextlib.contextmanager
def sweep_lock(out: Path):
    """Hold ``<out>/.sweep.lock`` (an ``fcntl`` lock, freed by the kernel if this process dies)."""
    import fcntl

    path = Path(out) / LOCK_FILE
    fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            raise SweepError(
                f"another sweep (pid {holder}) is writing into {out}; wait for it to finish or choose another "
                "output folder"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        os.close(fd)  # closing the descriptor releases the lock


def _run_sweep(jobs: Sequence[Job], out: Path, executor: Executor, on_event: EventFn | None) -> list[JobResult]:
    on_event = on_event or (lambda kind, job, res: None)
    results: list[JobResult] = []
    todo: list[tuple[str, Job]] = []
    seen: set[str] = set()
    for job in jobs:
        try:
            job_id = job.id
        except Exception as exc:  # a job whose agent, tier or hyper-parameters do not resolve
            res = JobResult(job, "?", "failed", error=f"{type(exc).__name__}: {exc}")
            on_event("end", job, res)
            results.append(res)
            continue
        if job_id in seen:
            continue
        seen.add(job_id)
        name = finished(out, job_id, job)
        if name is not None:
            res = JobResult(job, job_id, "skipped", record=name)
            on_event("end", job, res)
            results.append(res)
        else:
            todo.append((job_id, job))
    results += executor.run(todo, out, on_event)
    return results
