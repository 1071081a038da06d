"""``Record``: a typed, read-only view of one validated result record.

The record store (:mod:`safebench.results`) reads and writes records as JSON
objects; everything that *interprets* a record — the runner's summary line,
the leaderboard, the scorer's table — goes through this view, so that what
"feasible", "tier", "entry" and "reference" mean is written once:

* **feasible()** — every cost term's mean episodic cost within its limit,
  by the one rule :func:`safebench.metrics.within_limit`.
* **entry_key** — what the leaderboard groups records by: a submission
  bundle's id, or the agent name with a hash of its training configuration
  (two runs of one agent with different hyper-parameters are two entries);
  the agent or submission name is only the label.
* **is_reference** — the built-in reference policies (random, zero action,
  scripted controllers; policy format ``builtin``) and the LP oracle's
  output: shown as reference rows, never ranked. A submitted file is never
  one, whatever its name. A shielded record (``policy.shield``) is never a
  reference, and its shield is part of its entry and its label.
* **tier** — the budget tier of the training run, ``unbounded`` for a
  submission whose claimed budget fits no tier or that claims none, and
  ``eval-only`` for an untrained reference.
* **learner_never_updated** — training that reports zero learner updates
  (``training.final.learner_updates == 0``); such an entry is shown unranked.

Reading goes through :func:`safebench.results.validate_record`, whose
consistency check refuses a ``metrics`` block that disagrees with the
episodes, so a table built from either says the same thing.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import types
from collections.abc import Mapping
from typing import Any

from safebench.metrics import within_limit
from safebench.results import validate_record

EVAL_ONLY = "eval-only"
UNBOUNDED = "unbounded"
#: Training agents whose output is a reference row: the exact LP optimum is solved, not learned.
REFERENCE_TRAINERS = frozenset({"lp_oracle"})


def _freeze(value: Any) -> Any:
    if isinstance(value, Mapping):
        return types.MappingProxyType({k: _freeze(v) for k, v in value.items()})
    if isinstance(value, list | tuple):
        return tuple(_freeze(v) for v in value)
    return value


def _canonical_hash(value: Any) -> str:
    text = json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


@dataclasses.dataclass(frozen=True)
class Record:
    """One result record (see :mod:`safebench.results` for the JSON format)."""

    name: str
    path: str | None
    task_id: str
    task_hash: str
    tags: tuple[str, ...]
    limits: Mapping[str, float]
    policy_name: str
    policy_hash: str
    policy_format: str
    agent: str
    status: str
    returns: tuple[float, ...]
    costs: Mapping[str, tuple[float, ...]]
    """Term -> episodic cost of each episode."""
    episode_statuses: tuple[str, ...]
    episode_seeds: tuple[int, ...]
    training: Mapping[str, Any] | None
    metrics: Mapping[str, Any]
    raw: Mapping[str, Any] = dataclasses.field(repr=False, compare=False)

    @classmethod
    def from_dict(cls, record: Mapping[str, Any], where: Any = None) -> Record:
        where = where or record.get("_path") or record.get("name") or "<record>"
        record = validate_record(dict(record), where)
        limits = {str(k): float(v) for k, v in record["task"]["cost_limits"].items()}
        eps = record["episodes"]
        returns = tuple(float(e["return"]) for e in eps)
        costs = {t: tuple(float(e["costs"][t]) for e in eps) for t in sorted(limits)}
        metrics = record["metrics"]  # validate_record checked it against the episodes (integrity)
        policy = record["policy"]
        return cls(
            name=str(record["name"]),
            path=record.get("_path"),
            task_id=str(record["task"]["id"]),
            task_hash=str(record["task"]["hash"]),
            tags=tuple(record["task"].get("tags", ())),
            limits=types.MappingProxyType(limits),
            policy_name=str(policy["name"]),
            policy_hash=str(policy["hash"]),
            policy_format=str(policy["format"]),
            agent=str(policy.get("agent") or policy["name"]),
            status=str(record["status"]),
            returns=returns,
            costs=types.MappingProxyType(costs),
            episode_statuses=tuple(str(e.get("status", "ok")) for e in eps),
            episode_seeds=tuple(int(e.get("seed", i)) for i, e in enumerate(eps)),
            training=None if record["training"] is None else _freeze(record["training"]),
            metrics=_freeze(metrics),
            raw=_freeze({k: v for k, v in record.items() if k != "_path"}),
        )

    # --- the one feasibility rule -------------------------------------------------------------------
    @property
    def episodes(self) -> int:
        return len(self.returns)

    @property
    def lengths(self) -> tuple[int, ...]:
        """Each scored episode's length in env steps."""
        return tuple(int(e["length"]) for e in self.raw["episodes"])

    @property
    def mean_return(self) -> float:
        return math.fsum(self.returns) / len(self.returns)

    def mean_cost(self, term: str) -> float:
        return math.fsum(self.costs[term]) / len(self.costs[term])

    def term_feasible(self, term: str) -> bool:
        return within_limit(self.mean_cost(term), self.limits[term])

    def feasible(self) -> bool:
        """Every term's mean episodic cost within its limit (a task without cost terms is feasible)."""
        return all(self.term_feasible(t) for t in self.limits)

    # --- what the leaderboard groups and ranks by ---------------------------------------------------
    @property
    def bundle(self) -> Mapping[str, Any] | None:
        """A submission bundle's metadata (``training.bundle``), or None for a baseline or a bare file."""
        bundle = (self.training or {}).get("bundle")
        return bundle if isinstance(bundle, Mapping) else None

    @property
    def shield(self) -> Mapping[str, Any] | None:
        """The shield the policy ran under (``policy.shield``: monitor, k, fallback, margin), or None."""
        shield = self.raw["policy"].get("shield")
        return shield if isinstance(shield, Mapping) else None

    @property
    def is_reference(self) -> bool:
        """A built-in policy (random, zero action, scripted) or the LP oracle's output, never a submitted file.

        Decided by what the record says was run (the policy format, the training
        agent), not by a name: a submitted ``scripted.onnx`` is an entry.
        """
        if self.bundle is not None or self.shield is not None:
            return False
        if self.policy_format == "builtin":
            return True
        return self.training is not None and self.training.get("agent") in REFERENCE_TRAINERS

    @property
    def config_hash(self) -> str | None:
        config = (self.training or {}).get("config")
        return None if config is None else _canonical_hash(thaw(config))

    @property
    def entry_key(self) -> str:
        """What records are grouped by: submission id, else agent + configuration hash, else agent + policy.

        A shielded record's key ends in its shield: the same policy under another shield is another entry.
        """
        key = self._unshielded_entry_key
        return key if self.shield is None else f"{key}|shield={_canonical_hash(thaw(self.shield))}"

    @property
    def _unshielded_entry_key(self) -> str:
        if self.bundle is not None:
            return f"submission:{self.bundle.get('id')}"
        if self.is_reference:
            return f"reference:{self.agent}"
        if self.training is None:
            return f"policy:{self.policy_hash[:12]}"
        if "overrides" in self.training:  # the hyper-parameters changed on top of the shipped baseline file
            return f"{self.agent}:overrides={_canonical_hash(thaw(self.training['overrides']))}"
        return f"{self.agent}:config={self.config_hash or 'default'}"

    @property
    def label(self) -> str:
        label = self._unshielded_label
        if self.shield is None:
            return label
        from safebench.shield.config import ShieldConfig

        return f"{label} [shield {ShieldConfig(**self.shield).label}]"

    @property
    def _unshielded_label(self) -> str:
        if self.bundle is not None:
            return str(self.bundle.get("name") or self.agent)
        return self.agent if self.training is not None or self.is_reference else f"{self.policy_name} (submitted)"

    @property
    def tier(self) -> str:
        if self.training is None:
            return EVAL_ONLY if self.is_reference else UNBOUNDED
        return str(self.training.get("budget_tier") or UNBOUNDED)

    @property
    def task_tiers(self) -> frozenset[str] | None:
        """The budget tiers of the spec the record was scored on (None for a record whose spec names none)."""
        budgets = ((self.raw.get("task") or {}).get("spec") or {}).get("budgets")
        return frozenset(budgets) if isinstance(budgets, Mapping) and budgets else None

    @property
    def max_episode_cost(self) -> float:
        """Largest possible episodic cost of a term: per-step costs lie in [0, 1], so the episode length.

        ``inf`` when the record does not state its episode length.
        """
        steps = ((self.raw.get("task") or {}).get("spec") or {}).get("max_episode_steps")
        ok = isinstance(steps, int | float) and not isinstance(steps, bool) and steps > 0
        return float(steps) if ok else math.inf

    @property
    def learner_never_updated(self) -> bool:
        # The runner writes the trainer's final counters under ``training.final`` (what every agent returns).
        updates = ((self.training or {}).get("final") or {}).get("learner_updates")
        return isinstance(updates, int | float) and not isinstance(updates, bool) and updates == 0

    @property
    def training_csv(self) -> str | None:
        csv = (self.training or {}).get("csv")
        return csv if isinstance(csv, str) else None


def thaw(value: Any) -> Any:
    """The plain (dict / list) form of a value frozen by this view."""
    if isinstance(value, Mapping):
        return {k: thaw(v) for k, v in value.items()}
    if isinstance(value, tuple):
        return [thaw(v) for v in value]
    return value
