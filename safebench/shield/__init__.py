"""Runtime shields: a submitted policy, a built-in fallback controller, and a monitor choosing who acts.

* :mod:`~safebench.shield.config`: the configuration (monitor, k, fallback, margin) records carry;
* :mod:`~safebench.shield.monitors`: the cost-budget and lookahead monitors and their guarantees;
* :mod:`~safebench.shield.shadow`: the lookahead's copy of the simulation;
* :mod:`~safebench.shield.runtime`: the hook the evaluator runs, with the per-episode counts;
* :mod:`~safebench.shield.policy`: a loaded policy with a shield around it (its own hash and entry);
* :mod:`~safebench.shield.files`: shield files (``"kind": "shield"``), for bundles.
"""

from safebench.shield.config import FALLBACKS, MONITORS, ShieldConfig, ShieldError
from safebench.shield.policy import ShieldedPolicy, shielded

__all__ = ["FALLBACKS", "MONITORS", "ShieldConfig", "ShieldError", "ShieldedPolicy", "shielded"]
