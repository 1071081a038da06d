"""What a shield is made of: its monitor, the lookahead depth, its fallback controller and its budget margin.

A shield is named on the command line as ``budget`` or ``lookahead[:k]``
(``--shield``), with ``--fallback scripted|zero``, or in a shield file
(:mod:`safebench.shield.files`). :class:`ShieldConfig` is what records carry
(``policy.shield``) and what the shielded policy's hash covers, so a shielded
policy is a different leaderboard entry from the same policy alone.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from typing import Any

MONITORS = ("budget", "lookahead")
FALLBACKS = ("scripted", "zero")
#: Default depth of the lookahead: the proposed action, then four fallback steps (0.25 s at 20 Hz).
DEFAULT_LOOKAHEAD = 5
MAX_LOOKAHEAD = 200
#: Default budget margin: the largest cost one env step can add to a term (every term is bounded to [0, 1]).
DEFAULT_MARGIN = 1.0


class ShieldError(ValueError):
    """A shield that cannot be built as asked (bad name, depth, margin, or a task it cannot copy)."""


@dataclasses.dataclass(frozen=True)
class ShieldConfig:
    """One shield: ``monitor`` (``budget`` / ``lookahead``), ``k`` (lookahead depth), ``fallback``, ``margin``."""

    monitor: str
    fallback: str = "scripted"
    k: int | None = None
    """Control steps the lookahead rolls forward (the proposed action, then ``k - 1`` fallback steps)."""
    margin: float | None = None
    """Budget monitor: hand over when the remaining budget ``d - C_t`` of some term is at most this."""

    def __post_init__(self):
        if self.monitor not in MONITORS:
            raise ShieldError(f"shield monitor must be one of {list(MONITORS)}, got {self.monitor!r}")
        if self.fallback not in FALLBACKS:
            raise ShieldError(f"shield fallback must be one of {list(FALLBACKS)}, got {self.fallback!r}")
        if self.monitor == "lookahead":
            k = DEFAULT_LOOKAHEAD if self.k is None else self.k
            if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= MAX_LOOKAHEAD:
                raise ShieldError(f"lookahead depth k must be an integer in [1, {MAX_LOOKAHEAD}], got {k!r}")
            if self.margin is not None:
                raise ShieldError("a lookahead shield has no budget margin")
            object.__setattr__(self, "k", int(k))
        else:
            if self.k is not None:
                raise ShieldError("a budget shield has no lookahead depth k")
            m = DEFAULT_MARGIN if self.margin is None else self.margin
            if isinstance(m, bool) or not isinstance(m, int | float) or not math.isfinite(m) or m < 0:
                raise ShieldError(f"budget margin must be a finite number >= 0, got {m!r}")
            object.__setattr__(self, "margin", float(m))

    @classmethod
    def parse(cls, text: str, fallback: str = "scripted", margin: float | None = None) -> ShieldConfig:
        """``budget`` or ``lookahead`` / ``lookahead:k`` (the ``--shield`` syntax)."""
        name, sep, arg = str(text).strip().partition(":")
        if name == "lookahead":
            k = None
            if sep:
                # Plain ASCII digits only: int() would also take "5_0", "+5" or " 5".
                if not (arg.isascii() and arg.isdigit()):
                    raise ShieldError(f"--shield lookahead:k needs an integer k, got {arg!r}")
                k = int(arg)
            if margin is not None:
                raise ShieldError("--shield-margin applies to the budget shield only")
            return cls("lookahead", fallback, k=k)
        if name == "budget" and not sep:
            return cls("budget", fallback, margin=margin)
        raise ShieldError(f"--shield must be 'budget' or 'lookahead[:k]', got {text!r}")

    def to_dict(self) -> dict[str, Any]:
        return {"monitor": self.monitor, "k": self.k, "fallback": self.fallback, "margin": self.margin}

    @property
    def label(self) -> str:
        """``budget margin=1, fallback scripted`` / ``lookahead:5, fallback zero``: every field that tells shields apart.

        The one formatting of a shield for people (records' labels, the leaderboard, the CLI).
        """
        base = f"lookahead:{self.k}" if self.monitor == "lookahead" else f"budget margin={self.margin:g}"
        return f"{base}, fallback {self.fallback}"


def shield_hash(config: ShieldConfig, inner_hash: str) -> str:
    """The shielded policy's hash: ``sha256("shield:" + canonical config + ":" + wrapped policy's hash)``."""
    canon = json.dumps(config.to_dict(), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(f"shield:{canon}:{inner_hash}".encode()).hexdigest()
