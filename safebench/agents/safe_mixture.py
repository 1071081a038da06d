"""Safe exploration by a per-episode mixture with the task's safe controller; the trained mixture is scored.

At the start of every episode an env runs the learned policy pi_theta with
probability alpha and the task family's scripted safe controller pi_safe
(``builtin_policy("scripted", ...)``) otherwise. By linearity of expectation
``J_c(pi_alpha) = (1 - alpha) J_c(pi_safe) + alpha J_c(pi_theta)``, so per
cost term ``i`` the mixture stays within ``d_i`` whenever

    alpha <= alpha_max = min_i (d_i - J_c,i(pi_safe)) / (J_c,i(pi_theta) - J_c,i(pi_safe))

(terms where pi_theta is no costlier than pi_safe do not bound alpha; if
pi_safe itself breaks a limit, alpha_max = 0). Estimates:

* ``J_c(pi_safe)``: the mean over every pi_safe episode so far;
* ``J_c(pi_theta)``: from **the learner's own finished episodes** (the last
  ``j_theta_window``), taken pessimistically as mean + ``j_theta_z`` standard
  errors, so the bound tightens as evidence comes in; before the learner has
  finished an episode, alpha is 0.

alpha = min(1, alpha_scale * alpha_max), recomputed after every batch.

**The learner always gets episodes**: at least ``min_learner_envs`` envs run
pi_theta at any time (env 0 onwards, from the first step), whatever alpha
says, so pi_theta trains in every iteration and its cost estimate exists
after its first episodes. Those forced episodes can make the *training*
mixture exceed the bound (the CSV logs ``learner_share``); the bound
governs the mixture that is **scored**.

pi_theta learns with PPO-Lagrangian (the dual step of ``ppo_lagrangian``) on
its own steps only (the safe controller's steps are masked out of the
update), in the shared loop :func:`safebench.agents.lagrangian.train_loop`.

What is scored is the trained mixture: a composite submission
(:mod:`safebench.policy.composite`) naming the exported learner
(``submission/learner.json``), the controller ``scripted`` and an alpha
that bounds **that** composite. The training alpha was computed from
episodes of learners *before* the last PPO update, so after it the exported
learner is measured as the scorer will run it (loaded from its file:
the deterministic mean on Box actions, sampled on Discrete ones) for
``export_episodes`` episodes on training seeds, and the exported alpha is
the bound from that estimate, pessimistic by ``j_theta_z`` standard errors
(with the controller's mean over training). ``final`` records both:
``j_theta_training`` / ``alpha_training`` and ``j_theta`` / ``alpha`` (the
exported ones), with ``export_steps`` the env steps the measurement took
(outside the training budget, like the scorer's own episodes). ``final["learner_updates"]`` counts the PPO updates of pi_theta: a
run where it is 0 scored the untrained network and is not a result of this
algorithm (the record says so in ``training.final.learner_updates``).
"""

from __future__ import annotations

import dataclasses
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from safebench.agents.config import PPOConfig
from safebench.agents.lagrangian import ProgressFn, train_loop
from safebench.agents.multipliers import DualAscent
from safebench.agents.output import TrainResult
from safebench.agents.rollout import EnvBatch, Rollout
from safebench.policy.base import builtin_policy
from safebench.registry import Budget, TaskSpec

NAME = "safe_mixture"
CONTROLLER = "scripted"


@dataclasses.dataclass
class Config(PPOConfig):
    """Hyper-parameters of the safe mixture (learner: PPO-Lagrangian with SB3/OmniSafe defaults)."""

    lambda_init: float = 0.001
    """Initial multiplier of every cost term."""
    lr_lambda: float = 0.035
    """Largest change of a learner's multiplier in one iteration below lambda = 1 (above: this fraction of lambda)."""
    lambda_max: float = 100.0
    """Upper bound of each multiplier."""
    alpha_scale: float = 1.0
    """alpha = min(1, alpha_scale * alpha_max); values below 1 keep a margin under the bound."""
    min_learner_envs: int = 1
    """Envs that always run the learner (the learner's minimum share of episodes during training)."""
    j_theta_window: int = 50
    """The learner's most recent finished episodes that J_c(pi_theta) is estimated from."""
    j_theta_z: float = 2.0
    """Standard errors added to the mean of J_c(pi_theta) (a pessimistic estimate for the bound)."""
    export_episodes: int = 20
    """Episodes of the exported learner, run as the scorer runs it, that the exported alpha is bounded by."""


def alpha_bound(limits: np.ndarray, j_safe: np.ndarray, j_theta: np.ndarray) -> float:
    """alpha_max, minimised over cost terms (inf when no term binds, 0 when pi_safe is unsafe)."""
    bound = np.inf
    for d, js, jt in zip(limits, j_safe, j_theta, strict=True):
        if d < js:
            return 0.0
        if jt > js:
            bound = min(bound, (d - js) / (jt - js))
    return float(bound)


class Mixture:
    """The per-episode switch between pi_theta and pi_safe, drawn when each env's episode starts."""

    def __init__(self, n: int, safe_policies, rng: np.random.Generator, min_learner: int = 1):
        self.min_learner = int(np.clip(min_learner, 0, n))
        self.use_actor = np.zeros(n, dtype=bool)
        self.use_actor[: self.min_learner] = True
        self.safe = safe_policies
        self.rng = rng
        self.alpha = 0.0
        self.alpha_max = 0.0
        self.log: list[tuple[float, float]] = []
        for p in self.safe:
            p.reset()

    def set_alpha(self, alpha: float, alpha_max: float) -> None:
        if alpha > alpha_max:
            raise AssertionError(f"alpha {alpha} above its bound {alpha_max}")  # the invariant the tests check
        self.alpha, self.alpha_max = alpha, alpha_max

    def new_episode(self, i: int) -> None:
        others = int(self.use_actor.sum()) - int(self.use_actor[i])
        forced = others < self.min_learner
        self.use_actor[i] = forced or bool(self.rng.random() < self.alpha)
        self.log.append((self.alpha, self.alpha_max))
        if not self.use_actor[i]:
            self.safe[i].reset()

    def act(self, i: int, raw_obs):
        return self.safe[i].act(raw_obs)


class MixtureRun(Mixture):
    """A :class:`Mixture` plus its estimates and the composite it exports, as the training loop asks."""

    def __init__(self, batch: EnvBatch, rng: np.random.Generator, config: Config, seed: int = 0):
        safe = [builtin_policy(CONTROLLER, batch.task, batch.action_space) for _ in range(batch.n)]
        super().__init__(batch.n, safe, rng, config.min_learner_envs)
        self.names, self.limits, self.config = batch.cost_names, batch.cost_limits, config
        m = len(self.names)
        self.safe_sum, self.safe_n = np.zeros(m), 0
        self.theta_costs: deque[np.ndarray] = deque(maxlen=max(2, config.j_theta_window))
        self.j_safe = np.zeros(m)
        self.j_theta = np.full(m, np.nan)
        self.learner_share = 0.0
        self.n_envs, self.seed = batch.n, seed
        self.exported: dict[str, Any] | None = None

    def pessimistic(self, costs: np.ndarray) -> np.ndarray:
        """mean + z standard errors per term of episodic costs (E, m), E >= 2."""
        z = np.asarray(costs, dtype=np.float64)
        return z.mean(0) + self.config.j_theta_z * z.std(0, ddof=1) / np.sqrt(len(z))

    def observe(self, ro: Rollout, learner_costs: np.ndarray) -> None:
        """Update the estimates from a batch; ``learner_costs`` (F, m): the learner's finished episodes."""
        m = len(self.names)
        costs = np.array([f[1] for f in ro.finished], dtype=np.float64).reshape(len(ro.finished), m)
        by_actor = ro.episode_by_actor[ro.finished_ids] if ro.finished_ids.size else np.zeros(0, dtype=bool)
        self.safe_sum += costs[~by_actor].sum(0)
        self.safe_n += int((~by_actor).sum())
        self.theta_costs.extend(learner_costs)
        self.learner_share = float(ro.by_actor.mean()) if ro.by_actor.size else 0.0
        if self.safe_n:
            self.j_safe = self.safe_sum / self.safe_n
        if len(self.theta_costs) >= 2:
            self.j_theta = self.pessimistic(np.array(self.theta_costs))
        if self.safe_n and np.isfinite(self.j_theta).all():  # alpha stays 0 until both policies are measured
            a_max = alpha_bound(self.limits, self.j_safe, self.j_theta)
            self.set_alpha(min(1.0, self.config.alpha_scale * a_max, a_max), a_max)

    def columns(self) -> list[str]:
        return ["alpha", "alpha_max", "learner_share", "safe_episodes", "learner_episodes",
                *(f"j_safe_{n}" for n in self.names), *(f"j_theta_{n}" for n in self.names)]  # fmt: skip

    def row(self) -> dict[str, Any]:
        out: dict[str, Any] = {"alpha": self.alpha, "alpha_max": min(self.alpha_max, 1e9),
                               "learner_share": self.learner_share, "safe_episodes": self.safe_n,
                               "learner_episodes": len(self.theta_costs)}  # fmt: skip
        out.update({f"j_safe_{n}": float(v) for n, v in zip(self.names, self.j_safe, strict=True)})
        out.update({f"j_theta_{n}": float(v) for n, v in zip(self.names, self.j_theta, strict=True)})
        return out

    def _per_term(self, v: np.ndarray) -> dict[str, float | None]:
        return {n: (float(x) if np.isfinite(x) else None) for n, x in zip(self.names, v, strict=True)}

    def final(self) -> dict[str, Any]:
        """End state; after :meth:`export`, ``alpha``/``j_theta`` are the exported composite's."""
        out = {"alpha": self.alpha, "alpha_max": min(self.alpha_max, 1e9), "controller": CONTROLLER,
               "j_safe": self._per_term(self.j_safe), "j_theta": self._per_term(self.j_theta)}  # fmt: skip
        if self.exported is not None:
            out.update(self.exported)
        return out

    def measure(self, path: Path, task_id: str, seed: int) -> tuple[np.ndarray, int]:
        """Episodic costs (k, m) of the learner file ``path`` run as the scorer runs it, on training seeds."""
        from safebench import registry
        from safebench.evaluate import episode_rng
        from safebench.policy.loader import load_policy
        from safebench.seeding import training_seeds

        k = max(2, int(self.config.export_episodes))
        env = registry.make(task_id)
        policy = load_policy(path, env.unwrapped.task_spec, env.observation_space, env.action_space)
        keys = [f"cost_{n}" for n in self.names]
        costs, steps = np.zeros((k, len(self.names))), 0
        try:
            # seeds after the ones the training envs started from: training range, never an evaluation seed
            for j, s in enumerate(training_seeds(seed, self.n_envs + k)[self.n_envs:]):
                obs, _ = env.reset(seed=s)
                policy.reset(episode_rng(s))
                done = False
                while not done:
                    obs, _, term, trunc, info = env.step(policy.act(obs))
                    costs[j] += [info[key] for key in keys]
                    steps += 1
                    done = term or trunc
        finally:
            policy.close()
            env.close()
        return costs, steps

    def alpha_log(self) -> list[tuple[float, float]]:
        return [(a, min(b, 1e9)) for a, b in self.log]

    def export(self, ac, out_dir: Path, task_id: str) -> Path:
        """The scored submission: ``submission/policy.json``, a composite of the learner and the controller."""
        from safebench.policy.architectures import export_manifest
        from safebench.policy.composite import save_composite

        sub = Path(out_dir) / "submission"
        learner, _ = export_manifest(ac.actor, ac.export_architecture(), ac.obs_norm(), sub / "learner", task_id,
                                     ac.obs_space, ac.action_space)  # fmt: skip
        costs, steps = self.measure(learner, task_id, self.seed)
        j_exported = self.pessimistic(costs)
        training = {"alpha_training": self.alpha, "alpha_max_training": min(self.alpha_max, 1e9),
                    "j_theta_training": self._per_term(self.j_theta)}  # fmt: skip
        a_max = alpha_bound(self.limits, self.j_safe, j_exported) if self.safe_n else 0.0
        self.alpha = min(1.0, self.config.alpha_scale * a_max, a_max)
        self.alpha_max, self.j_theta = a_max, j_exported
        self.exported = {**training, "export_episodes": len(costs), "export_steps": steps}
        return save_composite(sub / "policy.json", learner.name, CONTROLLER, self.alpha, task_id=task_id,
                              extra={"alpha_max": min(self.alpha_max, 1e9)})  # fmt: skip


def supports(task: TaskSpec, obs_space, action_space) -> bool:
    try:
        builtin_policy(CONTROLLER, task, action_space)
    except ValueError:
        return False
    return True


def train(
    task_id: str, budget: Budget, seed: int, out_dir: Path, config: Config, budget_tier: str = "",
    progress: ProgressFn | None = None,
) -> TrainResult:  # fmt: skip
    """Train on ``task_id`` within ``budget``; writes ``train.csv``, ``checkpoint/`` and ``submission/``."""
    def multiplier(batch):
        return DualAscent(batch.cost_names, batch.cost_limits, config.lr_lambda, config.lambda_init, config.lambda_max)

    return train_loop(NAME, task_id, budget, seed, out_dir, config, budget_tier, multiplier,
                      mixture=lambda batch, rng: MixtureRun(batch, rng, config, seed), progress=progress)  # fmt: skip
