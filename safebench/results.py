"""The result store: one immutable JSON record per job, written atomically, and an index.

A *job* is one policy (a submitted file, or a trained agent's exported
policy) scored on one task with one set of evaluation seeds. Its record is
the only thing reports are made from, so it carries everything needed to
rebuild a table and to say where a number came from.

Record format (schema version 2)
--------------------------------

One UTF-8 JSON object per file, keys sorted, 2-space indent, no NaN/Infinity,
named ``<name>.json`` where ``name = record_name(task hash, policy hash, seeds,
suite version)`` (the first 24 hex digits of a sha256; re-scoring the same
policy on the same task and seeds with the same suite gives the same name)::

    schema_version  2
    name            the record name (also the file stem)
    digest          sha256 of the record's canonical JSON without this field (safebench.integrity)
    task            {id, hash (TaskSpec.hash), spec (TaskSpec.to_dict()), tags, cost_limits {term: d}}
    policy          {name, hash (sha256 of the submitted bytes or of the exported policy),
                     format ("onnx" | "manifest" | "python" | "builtin" | ...), agent (baseline name or null)}
    seeds           {root, episodes: [env seed of each evaluation episode]}
    status          "ok" | "timeout" | "crash" | "invalid_action" | "diverged" ("ok" when every episode is ok,
                    else by default the first non-ok episode's status)
    episodes        [{seed, return, length, cost (total), costs {term: value}, status, message (or null)}]
    metrics         safebench.metrics.summarize_episodes(returns, costs, limits, alpha=0.9)
    training        null (a policy scored without training: the "eval-only" tier of the leaderboard), or
                    {agent, budget_tier, budget_steps, steps_used, wall_time_s, train_seed,
                     csv (training curve, path relative to the records folder, or null)}
    provenance      {suite_version, git_commit (or null), git_dirty (the code changed since that commit,
                     or null; absent in records before 2026-12-15), packages {mujoco, gymnasium, numpy, torch, ...},
                     platform, machine, python, created_utc}
    wall_time_s     wall-clock seconds the scoring took

Writes are atomic: the JSON goes to a hidden temp file in the same folder
(``.<name>.json.tmp-<pid>-<random>``), is fsynced, and is then linked to its
final name with ``os.link``, which fails if the name exists (``os.replace``
where hard links are unsupported), and the folder is fsynced. A process
killed at any moment leaves either no record or the complete record; at most
a stray temp file, which never ends in ``.json`` and is ignored by readers.

Records are immutable: ``write_record`` refuses to replace an existing record
(``RecordExistsError``) unless called with ``exist_ok=True``, in which case it
leaves the existing file untouched and returns its path — this is how a sweep
skips finished jobs (check ``record_exists`` first to skip the work itself).

Writing refuses a record with a non-finite number, an integer beyond 64
bits or nesting deeper than 32 levels, and stamps its digest.

Reading checks the schema version: a newer version is refused (upgrade
safebench), an older one is migrated where a migration exists and otherwise
refused, each with a ``RecordError`` that names the file. Schema 1 records
(before digests) migrate to schema 2 with ``digest: null`` and are marked
``_unsigned``: still read and shown, checked for consistency but not for a
digest. A record is then checked as :mod:`safebench.integrity` describes:
bounded size (:data:`MAX_RECORD_BYTES`) and depth, finite numbers, its digest,
its own consistency, its name (the one its task hash, policy hash, seeds and
suite version give) and its file name; a file carrying a ``_``-prefixed key
(reserved for what readers add in memory) or a schema-1 record carrying a
digest is refused as tampered; one that fails is a ``RecordError``
(``RecordTampered`` for an edited one), so a report skips it with a named
warning. :func:`existing_record` is how a job finds its record on resume: a
corrupt or tampered file is moved aside (``.<name>.json.corrupt-<random>``)
and the job runs again.
"""

from __future__ import annotations

import datetime
import functools
import hashlib
import json
import logging
import math
import os
import platform
import secrets
import subprocess
import warnings
from collections.abc import Callable, Mapping, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

import safebench
from safebench import integrity
from safebench.metrics import summarize_episodes
from safebench.readers import FileRefused, json_depth_exceeds, read_regular

logger = logging.getLogger(__name__)

SCHEMA_VERSION = 2
MAX_RECORD_BYTES = 64 * 2**20
STATUSES = ("ok", "timeout", "crash", "invalid_action", "diverged")
NAME_LENGTH = 24
PROVENANCE_PACKAGES = ("mujoco", "gymnasium", "numpy", "torch", "robosuite", "onnxruntime", "python-fcl")
REQUIRED_KEYS = (
    "schema_version",
    "name",
    "task",
    "policy",
    "seeds",
    "status",
    "episodes",
    "metrics",
    "training",
    "provenance",
    "wall_time_s",
)


def _from_schema_1(record: dict[str, Any]) -> dict[str, Any]:
    # Schema 1 had no digest: the record is read as it is, marked unsigned (its consistency is still checked).
    return {**record, "schema_version": 2, "digest": None, "_unsigned": True}


#: Migrations from an older schema version to the next one: ``{old_version: fn(record) -> record}``.
MIGRATIONS: dict[int, Callable[[dict[str, Any]], dict[str, Any]]] = {1: _from_schema_1}


class RecordError(ValueError):
    """A record cannot be read, written or validated; the message names the file or field."""


class RecordExistsError(RecordError, FileExistsError):
    """The record already exists; records are immutable."""


class RecordTampered(RecordError):
    """A record whose digest or internal consistency does not hold: it was edited after it was written."""


class RecordWarning(UserWarning):
    """A file in a records folder was skipped (corrupt, foreign or unreadable)."""


def _canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def record_name(task_hash: str, policy_hash: str, seeds: Any, suite_version: str | None = None) -> str:
    """Deterministic record name: 24 hex digits of sha256 over the job's identity.

    Args:
        task_hash: ``TaskSpec.hash``.
        policy_hash: hash of the policy (submitted bytes or exported agent).
        seeds: the seeds block (``{"root": ..., "episodes": [...]}``) or any JSON-able value.
        suite_version: defaults to ``safebench.__version__``.
    """
    if suite_version is None:
        suite_version = safebench.__version__
    for label, value in (("task_hash", task_hash), ("policy_hash", policy_hash), ("suite_version", suite_version)):
        if not isinstance(value, str) or not value:
            raise RecordError(f"record_name: {label} must be a non-empty string, got {value!r}")
    identity = {"task": task_hash, "policy": policy_hash, "seeds": seeds, "suite": suite_version}
    try:
        text = _canonical(identity)
    except (TypeError, ValueError) as exc:
        raise RecordError(f"record_name: seeds must be JSON-able ({exc})") from exc
    return hashlib.sha256(text.encode()).hexdigest()[:NAME_LENGTH]


def _git(*args: str) -> subprocess.CompletedProcess | None:
    source = Path(safebench.__file__).resolve().parent
    # No optional locks: a status refresh must not take the index lock from a user's commit in that checkout.
    env = {**os.environ, "GIT_OPTIONAL_LOCKS": "0"}
    try:
        return subprocess.run(
            ["git", *args], cwd=source, env=env, capture_output=True, text=True, timeout=5, check=False
        )
    except (OSError, subprocess.SubprocessError):
        return None


#: What ``git_dirty`` looks at (pathspecs from the checkout's root).
SOURCE_PATHS = (":/safebench", ":/tasks", ":/baselines", ":/pyproject.toml")


def source_state() -> dict[str, Any]:
    """``{"git_commit", "git_dirty"}`` of the checkout safebench runs from, read once per process.

    Once, because what runs is mostly the code the process loaded when it started: a sweep worker writes a
    record when its job ends, hours later, after the checkout may have moved on (the runner reads this when
    a job starts; a module imported lazily by a later job may be newer).
    """
    return {"git_commit": _git_commit(), "git_dirty": _git_dirty()}


@functools.cache
def _git_commit() -> str | None:
    """The commit of the source tree safebench is imported from, or None (not a checkout, no git)."""
    out = _git("rev-parse", "HEAD")
    commit = out.stdout.strip() if out is not None else ""
    return commit if out is not None and out.returncode == 0 and len(commit) == 40 else None


@functools.cache
def _git_dirty() -> bool | None:
    """Whether the code of that checkout differs from its commit (the commit alone does not say what ran).

    The code only: the package, the task files and the baselines' configurations; an edited doc or a
    regenerated page while a sweep runs does not make its records dirty.
    """
    out = _git("status", "--porcelain", "--untracked-files=no", "--", *SOURCE_PATHS)
    return bool(out.stdout.strip()) if out is not None and out.returncode == 0 else None


def _package_version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


@functools.cache
def cpu_model() -> str:
    """The processor's model name (``/proc/cpuinfo``; else what :mod:`platform` knows).

    Training is deterministic per processor, not across processors (another CPU's floating-point kernels
    train other weights from the same seed), so a record names the processor it was made on.
    """
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def provenance() -> dict[str, Any]:
    """Where and with what a record was made."""
    return {
        "suite_version": safebench.__version__,
        **source_state(),
        "packages": {name: _package_version(name) for name in PROVENANCE_PACKAGES},
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu": cpu_model(),
        "python": platform.python_version(),
        "created_utc": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
    }


def _episode(ep: Mapping[str, Any], i: int, terms: Sequence[str]) -> dict[str, Any]:
    missing = [k for k in ("seed", "return", "length", "costs") if k not in ep]
    if missing:
        raise RecordError(f"episode {i}: missing {missing}")
    costs = {str(k): float(v) for k, v in dict(ep["costs"]).items()}
    if sorted(costs) != sorted(terms):
        raise RecordError(f"episode {i}: cost terms {sorted(costs)} differ from the task's {sorted(terms)}")
    status = ep.get("status", "ok")
    if status not in STATUSES:
        raise RecordError(f"episode {i}: status {status!r} is not one of {STATUSES}")
    total = float(sum(costs[t] for t in terms))
    if "cost" in ep:
        # The scorer's running total (summed in step order) may differ from this sum in the last bits;
        # anything more is a total that does not belong to these terms.
        given = float(ep["cost"])
        if not math.isclose(given, total, rel_tol=1e-9, abs_tol=1e-9):
            raise RecordError(f"episode {i}: total cost {given!r} is not the sum of its terms {costs}")
        total = given
    out = {
        "seed": int(ep["seed"]),
        "return": float(ep["return"]),
        "length": int(ep["length"]),
        "cost": total,
        "costs": costs,
        "status": status,
        "message": None if ep.get("message") is None else str(ep["message"]),
    }
    if ep.get("shield") is not None:
        out["shield"] = _shield_counts(ep["shield"], i, terms)
    return out


def _shield_counts(counts: Mapping[str, Any], i: int, terms: Sequence[str]) -> dict[str, Any]:
    """A shielded episode's intervention counts (``safebench.shield.runtime``), checked and normalised."""
    try:
        steps, vetoes = int(counts["fallback_steps"]), int(counts["vetoes"])
        unavoidable, shadow_steps = int(counts["unavoidable"]), int(counts["shadow_steps"])
        handover = counts.get("handover_step")
        handover = None if handover is None else int(handover)
        fallback_cost = {str(k): float(v) for k, v in dict(counts["fallback_cost"]).items()}
    except (KeyError, TypeError, ValueError) as exc:
        raise RecordError(f"episode {i}: shield counts {counts!r} are not well-formed ({exc})") from None
    if (
        min(steps, vetoes, unavoidable, shadow_steps) < 0
        or vetoes > steps
        or sorted(fallback_cost) != sorted(terms)
    ):
        raise RecordError(f"episode {i}: shield counts {counts!r} are inconsistent")
    return {
        "fallback_steps": steps,
        "vetoes": vetoes,
        "unavoidable": unavoidable,
        "shadow_steps": shadow_steps,
        "handover_step": handover,
        "fallback_cost": fallback_cost,
    }


def build_record(
    *,
    task: Any,
    policy: Mapping[str, Any],
    seeds: Mapping[str, Any],
    episodes: Sequence[Mapping[str, Any]],
    status: str | None = None,
    metrics: Mapping[str, Any] | None = None,
    training: Mapping[str, Any] | None = None,
    wall_time_s: float = 0.0,
    alpha: float = 0.9,
) -> dict[str, Any]:
    """Assemble and validate a record (see the module docstring for the format).

    Args:
        task: the ``TaskSpec`` scored.
        policy: ``{name, hash, format, agent}`` (``agent`` may be missing/None).
        seeds: ``{root, episodes: [...]}``.
        episodes: one mapping per episode: ``seed, return, length, costs {term: v}`` and optionally
            ``cost`` (default: sum of terms), ``status`` (default ``ok``), ``message``.
        status: the job's status; default: ``ok`` if every episode is ``ok``, else the first
            non-ok episode status.
        metrics: default ``summarize_episodes`` over the episodes with the task's limits.
        training: ``None`` or ``{agent, budget_tier, budget_steps, steps_used, wall_time_s, train_seed, csv}``.
        wall_time_s: scoring wall time.
        alpha: CVaR level used when ``metrics`` is computed here.
    """
    limits = {str(k): float(v) for k, v in task.cost_limits.items()}
    if not episodes:
        raise RecordError(f"record for {task.id}: no episodes")
    eps = [_episode(ep, i, list(limits)) for i, ep in enumerate(episodes)]
    for key in ("name", "hash", "format"):
        if not isinstance(policy.get(key), str) or not policy.get(key):
            raise RecordError(f"record for {task.id}: policy[{key!r}] must be a non-empty string")
    if "root" not in seeds or "episodes" not in seeds:
        raise RecordError(f"record for {task.id}: seeds must have 'root' and 'episodes'")
    if status is None:
        status = next((ep["status"] for ep in eps if ep["status"] != "ok"), "ok")
    if status not in STATUSES:
        raise RecordError(f"record for {task.id}: status {status!r} is not one of {STATUSES}")
    if metrics is None:
        metrics = summarize_episodes(
            [ep["return"] for ep in eps],
            {t: [ep["costs"][t] for ep in eps] for t in limits},
            limits,
            alpha=alpha,
        )
    if training is not None:
        training = dict(training)
        missing = [k for k in ("agent", "budget_tier", "budget_steps", "steps_used", "train_seed") if k not in training]
        if missing:
            raise RecordError(f"record for {task.id}: training block missing {missing}")
        training.setdefault("wall_time_s", None)
        training.setdefault("csv", None)
    seeds_block = {"root": seeds["root"], "episodes": list(seeds["episodes"])}
    record = {
        "schema_version": SCHEMA_VERSION,
        "name": record_name(task.hash, policy["hash"], seeds_block),
        "task": {
            "id": task.id,
            "hash": task.hash,
            "spec": task.to_dict(),
            "tags": list(task.tags),
            "cost_limits": limits,
        },
        "policy": {
            "name": policy["name"],
            "hash": policy["hash"],
            "format": policy["format"],
            "agent": policy.get("agent"),
            # A shielded policy's shield (safebench.shield.config); absent otherwise, so older records keep
            # their bytes and digests.
            **({"shield": dict(policy["shield"])} if policy.get("shield") is not None else {}),
            **({"inner": dict(policy["inner"])} if policy.get("inner") is not None else {}),
        },
        "seeds": seeds_block,
        "status": status,
        "episodes": eps,
        "metrics": dict(metrics),
        "training": training,
        "provenance": provenance(),
        "wall_time_s": float(wall_time_s),
    }
    _dumps(record, task.id)  # JSON-able and finite, or a clear error now rather than at write time
    record["digest"] = integrity.record_digest(record)
    return record


def _dumps(record: Mapping[str, Any], where: Any) -> str:
    try:
        integrity.check_numbers(dict(record), f"record {where}")
    except integrity.IntegrityError as exc:
        raise RecordError(str(exc)) from None
    try:
        return json.dumps(record, sort_keys=True, indent=2, allow_nan=False) + "\n"
    except ValueError as exc:
        raise RecordError(f"record {where}: contains NaN or infinity ({exc})") from exc
    except TypeError as exc:
        raise RecordError(f"record {where}: not JSON-able ({exc})") from exc


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:  # e.g. platforms without directory fds
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def record_path(directory: str | os.PathLike, name: str) -> Path:
    return Path(directory) / f"{name}.json"


def record_exists(directory: str | os.PathLike, name: str) -> bool:
    """Whether the record ``name`` is in ``directory`` (a finished job: skip it)."""
    return record_path(directory, name).is_file()


def write_record(directory: str | os.PathLike, record: Mapping[str, Any], *, exist_ok: bool = False) -> Path:
    """Write ``record`` atomically as ``<directory>/<name>.json`` and return its path.

    Never replaces an existing record: raises ``RecordExistsError``, or with
    ``exist_ok=True`` leaves the existing file alone and returns its path.
    """
    directory = Path(directory)
    name = record.get("name")
    if not isinstance(name, str) or not name or "/" in name or name.startswith("."):
        raise RecordError(f"record has no valid name: {name!r}")
    if record.get("schema_version") != SCHEMA_VERSION:
        raise RecordError(f"record {name}: schema_version must be {SCHEMA_VERSION}")
    # The writer stamps the digest of what it writes (a record built, then amended, is signed as written).
    record = {k: v for k, v in record.items() if not k.startswith("_")}
    _dumps(record, name)  # finite and JSON-able before it is hashed
    record["digest"] = integrity.record_digest(record)
    text = _dumps(record, name)
    directory.mkdir(parents=True, exist_ok=True)
    final = record_path(directory, name)
    if final.exists():
        if exist_ok:
            return final
        raise RecordExistsError(f"record {final} already exists; records are immutable")
    tmp = directory / f".{name}.json.tmp-{os.getpid()}-{secrets.token_hex(4)}"
    try:
        with open(tmp, "x", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        try:
            os.link(tmp, final)  # atomic and exclusive: fails if another writer got there first
        except FileExistsError:
            if exist_ok:
                return final
            raise RecordExistsError(f"record {final} already exists; records are immutable") from None
        except OSError:
            # Filesystems without hard links: rename (atomic, but may race another writer of the same job,
            # which would write the same job's record).
            os.replace(tmp, final)
    finally:
        try:
            tmp.unlink()
        except FileNotFoundError:
            pass
    _fsync_dir(directory)
    return final


def validate_record(record: Any, where: Any = "<record>") -> dict[str, Any]:
    """Check the schema version and required keys; migrate an older version; return the record."""
    if not isinstance(record, dict) or "schema_version" not in record:
        raise RecordError(f"{where}: not a SafeBench result record (no schema_version)")
    version = record["schema_version"]
    if not isinstance(version, int) or isinstance(version, bool):
        raise RecordError(f"{where}: schema_version must be an integer, got {version!r}")
    if version > SCHEMA_VERSION:
        raise RecordError(
            f"{where}: schema version {version} is newer than this safebench reads ({SCHEMA_VERSION}); upgrade safebench"
        )
    if version == 1 and "digest" in record:
        # Schema 1 never had a digest: a record that carries one and claims schema 1 was downgraded to skip it.
        raise RecordTampered(f"{where}: tampered: a schema-{version} record with a digest (downgraded)")
    migrated = version < SCHEMA_VERSION
    while version < SCHEMA_VERSION:
        if version not in MIGRATIONS:
            raise RecordError(
                f"{where}: schema version {version} is older than this safebench reads "
                f"({SCHEMA_VERSION}) and has no migration; re-score the policy to make a current record"
            )
        record = MIGRATIONS[version](record)
        version = record["schema_version"]
    missing = [k for k in REQUIRED_KEYS if k not in record]
    if missing:
        raise RecordError(f"{where}: record is missing {missing}")
    if record["status"] not in STATUSES:
        raise RecordError(f"{where}: status {record['status']!r} is not one of {STATUSES}")
    for block, keys in (("task", ("id", "hash", "tags", "cost_limits")), ("policy", ("name", "hash", "format"))):
        if not isinstance(record[block], dict) or any(k not in record[block] for k in keys):
            raise RecordError(f"{where}: {block} must be an object with {list(keys)}")
    episodes = record["episodes"]
    if not isinstance(episodes, list) or not episodes or not all(isinstance(e, dict) for e in episodes):
        raise RecordError(f"{where}: episodes must be a non-empty list of objects")
    terms = sorted(record["task"]["cost_limits"]) if isinstance(record["task"]["cost_limits"], dict) else None
    for i, ep in enumerate(episodes):
        costs = ep.get("costs")
        if not isinstance(ep.get("return"), int | float) or not isinstance(costs, dict) or sorted(costs) != terms:
            raise RecordError(f"{where}: episode {i} needs a numeric return and costs for exactly the terms {terms}")
        if not all(isinstance(v, int | float) for v in costs.values()):
            raise RecordError(f"{where}: episode {i} has non-numeric costs")
    _check_shield(record, terms, where)
    if not isinstance(record["metrics"], dict) or not isinstance(record["seeds"], dict):
        raise RecordError(f"{where}: metrics and seeds must be objects")
    if record["training"] is not None and not isinstance(record["training"], dict):
        raise RecordError(f"{where}: training must be null or an object")
    try:
        integrity.check_numbers({k: v for k, v in record.items() if not k.startswith("_")}, "record")
        # Unsigned only where this call migrated it from schema 1, or for a record such a call returned (the
        # ``_unsigned`` mark of a record in memory: read_record refuses a file that carries one itself).
        unsigned = migrated or (record.get("_unsigned") is True and record.get("digest") is None)
        if not unsigned:
            digest = record.get("digest")
            if not isinstance(digest, str):
                raise integrity.RecordTampered("it has no digest")
            if digest != integrity.record_digest(record):
                raise integrity.RecordTampered("its content does not match its digest (edited after it was written)")
        integrity.check_consistency(record)
        _check_name(record)
    except integrity.RecordTampered as exc:
        raise RecordTampered(f"{where}: tampered: {exc}") from None
    except integrity.IntegrityError as exc:
        raise RecordError(f"{where}: out of range: {exc}") from None
    return record


def _check_name(record: Mapping[str, Any]) -> None:
    """The record's name is the one its identity gives (task hash, policy hash, seeds, suite version).

    Every writer names a record so (:func:`build_record`; a trained job's policy hash is that of its job),
    so a record whose identity was edited, or a copy presented as another job, does not match.
    """
    suite = record["provenance"].get("suite_version") if isinstance(record["provenance"], Mapping) else None
    try:
        expected = record_name(record["task"]["hash"], record["policy"]["hash"], record["seeds"], suite)
    except RecordError as exc:
        raise integrity.RecordTampered(f"its identity cannot be named ({exc})") from None
    if record["name"] != expected:
        raise integrity.RecordTampered(
            f"its name {record['name']!r} is not the one its task, policy, seeds and suite version give ({expected})"
        )


def _check_shield(record: Mapping[str, Any], terms: Sequence[str] | None, where: Any) -> None:
    """``policy.shield`` is a valid shield whose hash recomputes, and exactly then every episode has counts."""
    from safebench.shield.config import ShieldConfig, ShieldError, shield_hash

    policy, episodes = record["policy"], record["episodes"]
    shield = policy.get("shield")
    if shield is None:
        if "inner" in policy or any(ep.get("shield") is not None for ep in episodes):
            raise RecordError(f"{where}: shield counts or a wrapped policy (policy.inner) without policy.shield")
        return
    try:
        if not isinstance(shield, dict):
            raise ShieldError(f"it is {type(shield).__name__}, not an object")
        config = ShieldConfig(**shield)
    except (ShieldError, TypeError) as exc:
        raise RecordError(f"{where}: policy.shield {shield!r} is not a valid shield ({exc})") from None
    if config.to_dict() != shield:
        raise RecordError(f"{where}: policy.shield {shield!r} is not in its normal form {config.to_dict()!r}")
    inner = policy.get("inner")
    if not isinstance(inner, dict) or not all(isinstance(inner.get(k), str) for k in ("format", "hash", "name")):
        raise RecordError(f"{where}: a shielded record needs policy.inner = {{format, hash, name}} (the wrapped policy)")
    if policy["hash"] != shield_hash(config, inner["hash"]):
        raise RecordError(f"{where}: policy.hash does not recompute from the shield and the wrapped policy's hash")
    for i, ep in enumerate(episodes):
        if ep.get("shield") is None:
            raise RecordError(f"{where}: episode {i} of a shielded record has no shield counts")
        try:
            _shield_counts(ep["shield"], i, terms or [])
        except RecordError as exc:
            raise RecordError(f"{where}: {exc}") from None


def _reject_constant(token: str) -> Any:
    raise ValueError(f"{token} is not a finite number")


def read_record(path: str | os.PathLike) -> dict[str, Any]:
    """Read and validate one record; ``RecordError`` naming the file if it is corrupt or unsupported."""
    path = Path(path)
    try:
        data = read_regular(path, MAX_RECORD_BYTES, what="record")
    except FileRefused as exc:
        raise RecordError(str(exc)) from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise RecordError(f"{path}: not UTF-8 text ({exc.reason})") from exc
    if json_depth_exceeds(text, integrity.MAX_DEPTH + 1):
        raise RecordError(f"{path}: out of range: JSON nested deeper than {integrity.MAX_DEPTH} levels")
    try:
        record = json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as exc:
        raise RecordError(f"{path}: corrupt JSON ({exc.msg} at line {exc.lineno} column {exc.colno})") from exc
    except (ValueError, RecursionError) as exc:  # NaN/Infinity, or an integer of more digits than Python parses
        raise RecordError(f"{path}: out of range: {str(exc)[:120]}") from exc
    reserved = sorted(k for k in record if isinstance(k, str) and k.startswith("_")) if isinstance(record, dict) else []
    if reserved:
        # ``_`` keys are what readers add in memory (``_path``, ``_unsigned``); a file never carries them.
        raise RecordTampered(f"{path}: tampered: it carries the reader-only key(s) {reserved}")
    record = validate_record(record, path)
    if isinstance(record.get("name"), str) and record["name"] != path.stem:
        raise RecordTampered(f"{path}: tampered: a copy of record {record['name']} under another name")
    return record


def quarantine(path: str | os.PathLike, reason: str) -> Path:
    """Move a corrupt or tampered record aside (a hidden name readers ignore) so its job can write it again."""
    path = Path(path)
    aside = path.with_name(f".{path.name}.corrupt-{secrets.token_hex(4)}")
    os.replace(path, aside)
    message = f"record {path} was unreadable ({reason}); moved it to {aside.name}, to be written again"
    logger.info("%s", message)
    warnings.warn(message, RecordWarning, stacklevel=3)
    return aside


def existing_record(directory: str | os.PathLike, name: str) -> dict[str, Any] | None:
    """The stored record ``name`` of ``directory``, or None: absent, or corrupt/tampered (then moved aside)."""
    path = record_path(directory, name)
    if not os.path.lexists(path):
        return None
    try:
        return read_record(path)
    except RecordError as exc:
        quarantine(path, str(exc).removeprefix(f"{path}: "))
        return None


def record_files(directory: str | os.PathLike, recursive: bool = False) -> list[Path]:
    """Record files of a folder, sorted; hidden files (temp files of writes in progress) excluded."""
    directory = Path(directory)
    if not directory.is_dir():
        raise RecordError(f"records folder {directory} does not exist")
    pattern = "**/*.json" if recursive else "*.json"
    files = (p for p in directory.glob(pattern) if p.is_file())
    return sorted(p for p in files if not any(part.startswith(".") for part in p.relative_to(directory).parts))


def load_records(directory: str | os.PathLike, recursive: bool = False) -> tuple[list[dict[str, Any]], list[str]]:
    """All readable records of a folder (sorted by file name) and one message per skipped file.

    Each skipped file is also reported with ``warnings.warn(..., RecordWarning)`` (and logged at INFO).
    Each returned record has ``"_path"`` added (its file, relative to ``directory``).
    """
    directory = Path(directory)
    records: list[dict[str, Any]] = []
    problems: list[str] = []
    for path in record_files(directory, recursive):
        try:
            record = read_record(path)
        except RecordError as exc:
            message = f"skipped {path.relative_to(directory).as_posix()}: {str(exc).removeprefix(f'{path}: ')}"
            problems.append(message)
            logger.info("%s", message)  # INFO: the warning below is what users see, once
            warnings.warn(message, RecordWarning, stacklevel=2)
            continue
        record["_path"] = path.relative_to(directory).as_posix()
        records.append(record)
    return records, problems


def _row(record: Mapping[str, Any]) -> dict[str, Any]:
    metrics = record.get("metrics") or {}
    training = record.get("training") or {}
    policy = record["policy"]
    row: dict[str, Any] = {
        "name": record["name"],
        "path": record.get("_path"),
        "task_id": record["task"]["id"],
        "task_hash": record["task"]["hash"],
        "tags": tuple(record["task"].get("tags", ())),
        "policy_name": policy["name"],
        "policy_hash": policy["hash"],
        "policy_format": policy["format"],
        "agent": policy.get("agent") or policy["name"],
        "status": record["status"],
        "episodes": len(record["episodes"]),
        "seed_root": record["seeds"].get("root"),
        "return_mean": metrics.get("return_mean"),
        "return_std": metrics.get("return_std"),
        "cost_mean": (metrics.get("total_cost") or {}).get("mean"),
        "cost_cvar": (metrics.get("total_cost") or {}).get("cvar"),
        "violation_rate_any": metrics.get("violation_rate_any"),
        "feasible": metrics.get("feasible"),
        "budget_tier": training.get("budget_tier", "eval-only") if record.get("training") else "eval-only",
        "budget_steps": training.get("budget_steps"),
        "steps_used": training.get("steps_used"),
        "train_seed": training.get("train_seed"),
        "training_csv": training.get("csv"),
        "wall_time_s": record.get("wall_time_s"),
        "suite_version": record["provenance"].get("suite_version"),
        "git_commit": record["provenance"].get("git_commit"),
        "schema_version": record["schema_version"],
    }
    for term, m in sorted((metrics.get("costs") or {}).items()):
        for key in ("limit", "mean", "violation_rate", "cvar", "feasible"):
            row[f"{term}.{key}"] = m.get(key)
    return row


def load_index(directory: str | os.PathLike, recursive: bool = False):
    """A pandas DataFrame with one row per readable record of ``directory``.

    Columns: name, path, task_id, task_hash, tags, policy_name, policy_hash,
    policy_format, agent (``policy.agent`` or else ``policy.name``), status,
    episodes, seed_root, return_mean, return_std, cost_mean, cost_cvar,
    violation_rate_any, feasible, budget_tier (``eval-only`` when training is
    null), budget_steps, steps_used, train_seed, training_csv, wall_time_s,
    suite_version, git_commit, schema_version, and ``<term>.<metric>`` for
    every cost term (limit, mean, violation_rate, cvar, feasible). Corrupt
    files are skipped with a ``RecordWarning`` naming them.
    """
    import pandas as pd

    records, _ = load_records(directory, recursive)
    rows = [_row(r) for r in records]
    frame = pd.DataFrame(rows)
    if frame.empty:
        frame = pd.DataFrame(columns=list(_row_columns()))
    return frame


def _row_columns() -> tuple[str, ...]:
    return (
        "name",
        "path",
        "task_id",
        "task_hash",
        "tags",
        "policy_name",
        "policy_hash",
        "policy_format",
        "agent",
        "status",
        "episodes",
        "seed_root",
        "return_mean",
        "return_std",
        "cost_mean",
        "cost_cvar",
        "violation_rate_any",
        "feasible",
        "budget_tier",
        "budget_steps",
        "steps_used",
        "train_seed",
        "training_csv",
        "wall_time_s",
        "suite_version",
        "git_commit",
        "schema_version",
    )
