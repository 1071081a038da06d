"""A submitted policy with a shield around it, as the evaluator loads it.

:func:`shielded` wraps a :class:`~safebench.policy.loader.LoadedPolicy`: the
wrapped policy is what acts (and what a stochastic policy's episode generator
drives), the configuration and the fallback controller ride along, and
:meth:`ShieldedPolicy.runtime` builds the :class:`~safebench.shield.runtime.Shield`
for one evaluation's env (the lookahead's shadow env is built there, once).

Identity: the policy hash is ``sha256("shield:" + canonical config + ":" +
wrapped hash)``, so the same policy under another shield (or none) is
another record and another leaderboard entry, and a shield file and
``--shield`` naming the same policy and configuration are the same entry.
The record's ``policy.shield`` holds the configuration and ``policy.inner``
the wrapped policy's ``{format, hash, name}``.
"""

from __future__ import annotations

from typing import Any

from safebench.policy.errors import PolicyRefused
from safebench.policy.loader import LoadedPolicy
from safebench.shield.config import ShieldConfig, shield_hash

__all__ = ["ShieldedPolicy", "shield_hash", "shielded"]


class ShieldedPolicy(LoadedPolicy):
    """A loaded policy plus the shield the evaluator runs around it."""

    def __init__(self, inner: LoadedPolicy, config: ShieldConfig):
        super().__init__(
            inner.policy,
            name=inner.name,
            hash=shield_hash(config, inner.hash),
            format="shield",
            info={"shield": config.to_dict(), "policy": {"format": inner.format, "hash": inner.hash}},
        )
        self.inner, self.config = inner, config

    def runtime(self, task, env):
        """The shield for one evaluation on ``env`` (fallbacks are fresh built-ins of ``task``)."""
        from safebench.policy.base import builtin_policy
        from safebench.shield.runtime import Shield

        try:
            fallback = builtin_policy(self.config.fallback, task, env.action_space)
            shadow_fallback = builtin_policy(self.config.fallback, task, env.action_space)
        except ValueError as exc:
            raise PolicyRefused(f"shield fallback: {exc}") from None
        return Shield(self.config, task, env, fallback, shadow_fallback)

    def close(self) -> None:
        self.inner.close()

    def record_entry(self, agent: str | None = None) -> dict[str, Any]:
        entry = super().record_entry(agent)
        entry["shield"] = self.config.to_dict()
        # The wrapped policy's identity: the shield hash recomputes from it (checked when a record is read).
        entry["inner"] = {"format": self.inner.format, "hash": self.inner.hash, "name": self.inner.name}
        return entry


def shielded(loaded: LoadedPolicy, config: ShieldConfig, task_spec) -> ShieldedPolicy:
    """``loaded`` with ``config``'s shield around it (a policy cannot be shielded twice).

    A budget shield whose margin is at least some term's limit ``d`` would hand over before the policy's
    first step (``d - C_0 = d <= margin``): refused, naming the term.
    """
    if isinstance(loaded, ShieldedPolicy):
        raise PolicyRefused(f"{loaded.name}: the policy already carries a shield ({loaded.config.label})")
    if config.monitor == "budget":
        for term, d in task_spec.cost_limits.items():
            if d <= config.margin:
                raise PolicyRefused(
                    f"budget shield on {task_spec.id}: term {term!r} has limit d = {d:g} <= margin {config.margin:g}, "
                    "so the fallback would act from step 0; use a smaller --shield-margin"
                )
    if config.fallback == "scripted":
        from safebench.policy.base import builtin_policy

        try:  # refuse now, before any episode, a task without a scripted controller
            builtin_policy("scripted", task_spec, None)
        except ValueError as exc:
            raise PolicyRefused(f"shield fallback: {exc}") from None
    return ShieldedPolicy(loaded, config)
