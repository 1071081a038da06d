"""Pieces every on-policy baseline shares: envs, rollouts, GAE, the PPO update, budgets, logging.

Each algorithm file (``ppo.py``, ``ppo_lagrangian.py``, ...) keeps its whole
training loop visible and calls these helpers for the parts that do not
differ between algorithms, in the manner of CleanRL's single-file agents but
without copying the rollout code seven times.

Throughput (the issue's figures are in the baselines note): the envs of one
job live in one process and are stepped in a Python loop, with **one**
batched torch forward per step over all of them (torch at batch 1 costs about
0.1 ms per call, a MuJoCo pendulum step 0.1 ms). ``torch.set_num_threads(1)``
because jobs run one per core. Per-step work is a handful of numpy writes
into preallocated arrays.

Defaults follow Stable-Baselines3's PPO (``n_steps=2048, batch_size=64,
n_epochs=10, lr=3e-4, gamma=0.99, gae_lambda=0.95, clip_range=0.2,
vf_coef=0.5, max_grad_norm=0.5``, separate 64-64 tanh actor and critic); the
advantages are standardised over the batch as in OmniSafe
(``standardized_adv_r``/``standardized_adv_c``), and the Lagrangian
combination ``(A_r - sum_i lambda_i A_c,i) / (1 + sum_i lambda_i)`` is
OmniSafe's ``PPOLag._compute_adv_surrogate``.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import logging
import math
import time
import tomllib
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from safebench import progress, registry
from safebench.fileio import atomic_write_text
from safebench.registry import Budget, TaskSpec
from safebench.seeding import generator, training_seeds

logger = logging.getLogger(__name__)

LOG_2PI = math.log(2.0 * math.pi)


class AgentConfigError(ValueError):
    """A baseline configuration that cannot be used; the message names the key and the file."""


@dataclasses.dataclass
class PPOConfig:
    """The hyper-parameters every PPO-family agent shares (defaults: SB3's PPO); each agent's
    ``Config`` adds its own below these."""

    n_envs: int = 8
    """Envs stepped in this process, with one batched policy forward per step."""
    rollout_steps: int = 2048
    """Env steps per update, summed over the envs (SB3's ``n_steps`` with one env)."""
    n_epochs: int = 10
    """Passes over each batch."""
    minibatch_size: int = 64
    """Samples per gradient step."""
    learning_rate: float = 3e-4
    """Adam step size of actor and critics."""
    gamma: float = 0.99
    """Discount of the agent's returns (1.0 on finite tasks whose episodes end at random)."""
    gae_lambda: float = 0.95
    """GAE's lambda for both the reward and the cost advantages."""
    clip_coef: float = 0.2
    """PPO's ratio clip."""
    vf_coef: float = 0.5
    """Weight of the critics' regression loss."""
    ent_coef: float = 0.0
    """Entropy bonus."""
    max_grad_norm: float = 0.5
    """Global gradient-norm clip."""
    target_kl: float = 0.0
    """Stop an update's epochs past this approximate KL (0: never)."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden widths of actor and critics."""
    activation: str = "tanh"
    """Hidden activation: tanh, relu or elu."""
    log_std_init: float = 0.0
    """Initial log standard deviation of the Gaussian actor."""
    normalize_obs: bool = True
    """Standardise observations with running statistics (frozen into the exported policy)."""


# --------------------------------------------------------------------------- configuration


def baselines_dir() -> Path:
    """The baseline configurations (data, not code): ``SAFEBENCH_BASELINES``, else the copy shipped
    inside the wheel (``safebench/_baselines``), else the source tree's ``baselines/``."""
    import os

    env = os.environ.get("SAFEBENCH_BASELINES")
    if env:
        return Path(env)
    shipped = Path(__file__).resolve().parents[1] / "_baselines"
    return shipped if shipped.is_dir() else Path(__file__).resolve().parents[2] / "baselines"


def _coerce(name: str, value: Any, annotation: Any, where: str) -> Any:
    origin = typing.get_origin(annotation)
    if annotation is float or annotation == "float":
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise AgentConfigError(f"{where}: {name} must be a number, got {value!r}")
        return float(value)
    if annotation is int or annotation == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise AgentConfigError(f"{where}: {name} must be an integer, got {value!r}")
        return value
    if annotation is bool or annotation == "bool":
        if not isinstance(value, bool):
            raise AgentConfigError(f"{where}: {name} must be true or false, got {value!r}")
        return value
    if annotation is str or annotation == "str":
        if not isinstance(value, str):
            raise AgentConfigError(f"{where}: {name} must be a string, got {value!r}")
        return value
    if origin is tuple or annotation in ("tuple[int, ...]",):
        if not isinstance(value, list | tuple) or not all(
            isinstance(v, int) and not isinstance(v, bool) for v in value
        ):
            raise AgentConfigError(f"{where}: {name} must be a list of integers, got {value!r}")
        return tuple(value)
    return value


def make_config(config_cls: type, values: Mapping[str, Any], where: str = "config"):
    """A ``config_cls`` dataclass from a plain mapping; unknown keys and bad types are errors."""
    hints = typing.get_type_hints(config_cls)
    fields = {f.name for f in dataclasses.fields(config_cls)}
    unknown = sorted(set(values) - fields)
    if unknown:
        import difflib

        hint = difflib.get_close_matches(unknown[0], sorted(fields), n=1)
        extra = f" (did you mean {hint[0]!r}?)" if hint else ""
        raise AgentConfigError(f"{where}: unknown hyper-parameter(s) {unknown}{extra}")
    kwargs = {k: _coerce(k, v, hints[k], where) for k, v in values.items()}
    return config_cls(**kwargs)


def load_baseline_file(path: Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as fh:
            doc = tomllib.load(fh)
    except FileNotFoundError:
        raise AgentConfigError(f"baseline file {path} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise AgentConfigError(f"{path}: invalid TOML: {exc}") from None
    unknown = set(doc) - {"agent", "description", "config", "family", "sweep"}
    if unknown:
        raise AgentConfigError(f"{path}: unknown top-level key(s) {sorted(unknown)}")
    if not isinstance(doc.get("agent"), str):
        raise AgentConfigError(f"{path}: needs a string field 'agent'")
    return doc


def resolve_config(config_cls: type, agent: str, task: TaskSpec, overrides: Mapping[str, Any] | None = None):
    """The hyper-parameters of ``agent`` on ``task``.

    Precedence, lowest first: the dataclass defaults; ``[config]`` of
    ``baselines/<agent>.toml``; each ``[family.<tag>]`` table whose tag the
    task carries, in file order (a task family is a tag such as ``tabular``,
    ``classic``, ``manipulation``, ``locomotion``); then ``overrides``.
    """
    path = baselines_dir() / f"{agent}.toml"
    if overrides:
        make_config(config_cls, overrides, where=f"{agent} hyper-parameter override")  # names the culprit
    values: dict[str, Any] = {}
    if path.exists():
        doc = load_baseline_file(path)
        values.update(doc.get("config", {}))
        for tag, table in doc.get("family", {}).items():
            if tag in task.tags:
                values.update(table)
    values.update(overrides or {})
    return make_config(config_cls, values, where=str(path) if path.exists() else agent)


def config_dict(config) -> dict[str, Any]:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(config).items()}


# --------------------------------------------------------------------------- budget


class BudgetClock:
    """Env steps and wall clock of one training run; an agent asks before it spends either."""

    def __init__(self, budget: Budget):
        self.budget = budget
        self.steps = 0
        self.start = time.perf_counter()
        self.deadline = self.start + budget.wall_clock_s
        self.stopped_by = ""

    @property
    def steps_left(self) -> int:
        return self.budget.steps - self.steps

    def out_of_time(self) -> bool:
        if time.perf_counter() >= self.deadline:
            self.stopped_by = self.stopped_by or "wall_clock"
            return True
        return False

    def done(self, n_envs: int) -> bool:
        """True when another batched step of ``n_envs`` envs would pass the steps or the clock."""
        if self.steps + n_envs > self.budget.steps:
            self.stopped_by = self.stopped_by or "steps"
            return True
        return self.out_of_time()

    @property
    def elapsed(self) -> float:
        return time.perf_counter() - self.start


# --------------------------------------------------------------------------- networks


def obs_dim(space: gym.Space) -> int:
    if isinstance(space, gym.spaces.Discrete):
        return int(space.n)  # one-hot
    if isinstance(space, gym.spaces.Box):
        return int(np.prod(space.shape))
    raise TypeError(f"observation space {space} is not supported (Box or Discrete)")


def encode_obs(space: gym.Space, obs: Any, out: np.ndarray) -> None:
    """Write one observation into its row ``out`` (one-hot for Discrete)."""
    if isinstance(space, gym.spaces.Discrete):
        out[:] = 0.0
        out[int(obs)] = 1.0
    else:
        out[:] = np.asarray(obs, dtype=np.float32).reshape(-1)


class RunningMeanStd:
    """Running mean and variance (Chan et al.'s parallel update, as in SB3's ``RunningMeanStd``)."""

    def __init__(self, dim: int):
        self.mean = np.zeros(dim, dtype=np.float64)
        self.var = np.ones(dim, dtype=np.float64)
        self.count = 1e-4

    def update(self, x: np.ndarray) -> None:
        x = x.reshape(-1, self.mean.shape[0]).astype(np.float64)
        if x.shape[0] == 0:  # an empty batch (the wall clock ran out) must not turn the statistics into NaN
            return
        b_mean, b_var, b_count = x.mean(0), x.var(0), x.shape[0]
        delta = b_mean - self.mean
        total = self.count + b_count
        self.mean = self.mean + delta * b_count / total
        m2 = self.var * self.count + b_var * b_count + delta**2 * self.count * b_count / total
        self.var = m2 / total
        self.count = total


def mlp(sizes: Sequence[int], activation: str = "tanh", out_gain: float = 1.0) -> nn.Sequential:
    """Orthogonal-initialised MLP (CleanRL's ``layer_init``)."""
    act = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU}[activation]
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        lin = nn.Linear(sizes[i], sizes[i + 1])
        last = i == len(sizes) - 2
        nn.init.orthogonal_(lin.weight, out_gain if last else math.sqrt(2.0))
        nn.init.zeros_(lin.bias)
        layers.append(lin)
        if not last:
            layers.append(act())
    return nn.Sequential(*layers)


_TORCH_ACT = {"tanh": torch.tanh, "relu": torch.relu, "elu": nn.functional.elu}


def _linear_stack(layers, act, x: torch.Tensor) -> torch.Tensor:
    for layer in layers[:-1]:
        x = act(nn.functional.linear(x, layer.weight, layer.bias))
    last = layers[-1]
    return nn.functional.linear(x, last.weight, last.bias)


class Normalizer(nn.Module):
    """``clip((x - mean) / sqrt(var + eps), -clip, clip)`` with frozen statistics (buffers)."""

    def __init__(self, dim: int, clip: float = 10.0, enabled: bool = True):
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))
        self.clip = clip
        self.enabled = enabled

    def set(self, rms: RunningMeanStd) -> None:
        if self.enabled:
            self.mean.copy_(torch.as_tensor(rms.mean, dtype=torch.float32))
            self.std.copy_(torch.as_tensor(np.sqrt(rms.var + 1e-8), dtype=torch.float32))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.enabled:
            return x
        return torch.clamp((x - self.mean) / self.std, -self.clip, self.clip)


class ActorCritic(nn.Module):
    """A Gaussian (Box) or categorical (Discrete) actor, a reward critic and ``n_costs`` cost critics.

    The actor is the built-in ``mlp`` architecture of
    :mod:`safebench.policy.architectures` (so a checkpoint exports to a
    submission without conversion), trained with an identity head (``output
    = "logits"``); the checkpoint declares ``clip`` for Box actions (the mean
    clamped into [-1, 1], as the env clips actions) or ``logits`` for
    Discrete ones (argmax). Actor and critics are separate networks (SB3's
    default for PPO); the cost critic is one network with one output per term.
    """

    def __init__(
        self,
        obs_space: gym.Space,
        action_space: gym.Space,
        hidden: Sequence[int] = (64, 64),
        activation: str = "tanh",
        n_costs: int = 0,
        log_std_init: float = 0.0,
        normalize_obs: bool = True,
    ):
        super().__init__()
        from safebench.policy.architectures import build_network

        self.obs_space, self.action_space = obs_space, action_space
        self.discrete = isinstance(action_space, gym.spaces.Discrete)
        d_in = obs_dim(obs_space)
        d_out = int(action_space.n) if self.discrete else int(np.prod(action_space.shape))
        self.hidden, self.activation = tuple(hidden), activation
        self.arch = {
            "type": "mlp",
            "obs_dim": d_in,
            "act_dim": d_out,
            "hidden": list(hidden),
            "activation": activation,
            "output": "logits",
        }
        self.normalizer = Normalizer(d_in, enabled=normalize_obs and isinstance(obs_space, gym.spaces.Box))
        self.actor = build_network(self.arch, self.obs_norm())
        for i, layer in enumerate(self.actor.layers):  # CleanRL's layer_init: orthogonal, small last layer
            nn.init.orthogonal_(layer.weight, 0.01 if i == len(self.actor.layers) - 1 else math.sqrt(2.0))
            nn.init.zeros_(layer.bias)
        self.log_std = nn.Parameter(torch.full((d_out,), float(log_std_init)), requires_grad=not self.discrete)
        self.critic_r = mlp([d_in, *hidden, 1], activation, out_gain=1.0)
        self.n_costs = n_costs
        self.critic_c = mlp([d_in, *hidden, n_costs], activation, out_gain=1.0) if n_costs else None
        self._critic_r_layers = [m for m in self.critic_r if isinstance(m, nn.Linear)]
        self._critic_c_layers = [m for m in self.critic_c if isinstance(m, nn.Linear)] if n_costs else []

    def obs_norm(self) -> dict[str, Any] | None:
        """The normalisation statistics in the architecture's JSON form (None when disabled)."""
        if not self.normalizer.enabled:
            return None
        return {
            "mean": self.normalizer.mean.tolist(),
            "std": self.normalizer.std.tolist(),
            "clip": self.normalizer.clip,
        }

    def set_normalization(self, rms: RunningMeanStd) -> None:
        """Freeze new running statistics into the critics' and the actor's input normalisation."""
        if self.normalizer.enabled:
            self.normalizer.set(rms)
            self.actor.set_obs_norm(self.obs_norm())

    def export_architecture(self) -> dict[str, Any]:
        return {**self.arch, "output": "logits" if self.discrete else "clip"}

    def values(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        x = self.normalizer(x)
        v_r = self.critic_r(x).squeeze(-1)
        v_c = self.critic_c(x) if self.critic_c is not None else None
        return v_r, v_c

    def actor_out(self, x: torch.Tensor) -> torch.Tensor:
        """Action mean (Box) or logits (Discrete); the actor normalises its input itself."""
        return self.actor(x)

    def log_prob(self, x: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Log-probability of ``actions`` and the entropy, per sample (written out: no Distribution objects)."""
        return self.log_prob_of(self.actor_out(x), actions)

    def log_prob_of(self, out: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``log_prob`` from the actor's output ``out`` (mean or logits)."""
        if self.discrete:
            logp_all = torch.log_softmax(out, dim=-1)
            logp = logp_all.gather(-1, actions.long().unsqueeze(-1)).squeeze(-1)
            entropy = -(logp_all.exp() * logp_all).sum(-1)
            return logp, entropy
        # Diagonal Gaussian: the log-std terms do not depend on the sample, so they are one scalar.
        const = self.log_std.sum() + 0.5 * LOG_2PI * out.shape[-1]
        z = (actions - out) * torch.exp(-self.log_std)
        logp = -0.5 * z.pow(2).sum(-1) - const
        return logp, (0.5 * out.shape[-1] + const).expand(out.shape[0])

    def forward_normalized(self, xn: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """(actor output, reward value, cost values) for *already normalised* observations.

        The same arithmetic as ``actor_out`` and ``values``, written as plain
        ``F.linear`` calls: the PPO update normalises its batch once and
        skips the module-call machinery 320 times per update.
        """
        act = _TORCH_ACT[self.activation]
        out = _linear_stack(self.actor.layers, act, xn)
        v_r = _linear_stack(self._critic_r_layers, act, xn).squeeze(-1)
        v_c = _linear_stack(self._critic_c_layers, act, xn) if self.critic_c is not None else None
        return out, v_r, v_c

    def policy_table(self) -> np.ndarray:
        """pi[s, a] of a categorical actor on a Discrete observation space."""
        n = int(self.obs_space.n)
        with torch.no_grad():
            return torch.softmax(self.actor_out(torch.eye(n)), dim=-1).double().numpy()


def _numpy_layers(seq) -> list[tuple[np.ndarray, np.ndarray]]:
    """(W^T, b) numpy *views* of the Linear layers of a module list (they follow in-place optimiser steps)."""
    return [(m.weight.detach().numpy().T, m.bias.detach().numpy()) for m in seq if isinstance(m, nn.Linear)]


_NP_ACT = {"tanh": np.tanh, "relu": lambda x: np.maximum(x, 0.0), "elu": lambda x: np.where(x > 0, x, np.expm1(x))}


def _np_mlp(layers: list[tuple[np.ndarray, np.ndarray]], act, x: np.ndarray) -> np.ndarray:
    for W, b in layers[:-1]:
        x = act(x @ W + b)
    W, b = layers[-1]
    return x @ W + b


class Sampler:
    """Draws actions for a batch of observations from the actor, with a numpy generator.

    The forward pass at rollout time runs in numpy on views of the torch
    parameters: at batch 8 a torch ``Linear`` costs about 10 us of dispatch,
    a numpy matmul about 1 us, and the three networks are nine of them.
    """

    def __init__(self, ac: ActorCritic, rng: np.random.Generator):
        self.ac, self.rng = ac, rng
        self.act_fn = _NP_ACT[ac.activation]
        self.actor = _numpy_layers(ac.actor.layers)
        self.critic_r = _numpy_layers(ac.critic_r)
        self.critic_c = _numpy_layers(ac.critic_c) if ac.critic_c is not None else None
        self.mean = ac.normalizer.mean.numpy()
        self.std = ac.normalizer.std.numpy()
        self.clip = ac.normalizer.clip
        self.log_std = ac.log_std.detach().numpy()
        self.norm = ac.normalizer.enabled

    def values(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        x = np.clip((obs - self.mean) / self.std, -self.clip, self.clip) if self.norm else obs
        v_r = _np_mlp(self.critic_r, self.act_fn, x)[:, 0]
        v_c = _np_mlp(self.critic_c, self.act_fn, x) if self.critic_c is not None else None
        return v_r, v_c

    def __call__(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        """Actions, their log-probabilities and the critics' values for ``obs`` (N, obs_dim)."""
        x = np.clip((obs - self.mean) / self.std, -self.clip, self.clip) if self.norm else obs
        out = _np_mlp(self.actor, self.act_fn, x)
        v_r = _np_mlp(self.critic_r, self.act_fn, x)[:, 0]
        v_c = _np_mlp(self.critic_c, self.act_fn, x) if self.critic_c is not None else None
        if self.ac.discrete:
            z = out - out.max(-1, keepdims=True)
            logp_all = z - np.log(np.exp(z).sum(-1, keepdims=True))
            cum = np.exp(logp_all).cumsum(-1)
            u = self.rng.random((out.shape[0], 1))
            act = np.minimum((cum < u).sum(-1), out.shape[1] - 1)
            logp = logp_all[np.arange(out.shape[0]), act]
            return act, logp, v_r, v_c
        noise = self.rng.standard_normal(out.shape).astype(np.float32)
        act = out + np.exp(self.log_std) * noise
        logp = (-0.5 * noise**2 - self.log_std - 0.5 * LOG_2PI).sum(-1)
        return act, logp, v_r, v_c


# --------------------------------------------------------------------------- envs and rollouts


class EnvBatch:
    """``n`` envs of one task in this process, auto-reset, with per-episode statistics.

    Seeds: env ``i`` is reset first with ``training_seeds(seed, n)[i]`` and
    then continues its own generator, so a run is reproducible from ``seed``.
    """

    def __init__(self, task_id: str, n: int, seed: int):
        if not isinstance(n, int) or n < 1:
            raise AgentConfigError(f"n_envs must be a positive integer, got {n!r}")
        self.task = registry.spec(task_id)
        self.envs = [registry.make(task_id) for _ in range(n)]
        self.n = n
        self.obs_space = self.envs[0].observation_space
        self.action_space = self.envs[0].action_space
        self.cost_names = [c.name for c in self.task.costs]
        self.cost_limits = np.array([c.limit for c in self.task.costs], dtype=np.float64)
        self.obs_dim = obs_dim(self.obs_space)
        self.obs = np.zeros((n, self.obs_dim), dtype=np.float32)
        self.ep_return = np.zeros(n)
        self.ep_cost = np.zeros((n, len(self.cost_names)))
        self.ep_len = np.zeros(n, dtype=np.int64)
        self.raw_obs: list[Any] = [None] * n
        for i, (env, s) in enumerate(zip(self.envs, training_seeds(seed, n), strict=True)):
            o, _ = env.reset(seed=s)
            self.raw_obs[i] = o
            encode_obs(self.obs_space, o, self.obs[i])
        self.finished: list[tuple[float, np.ndarray, int]] = []  # (return, cost per term, length)

    def pop_finished(self) -> list[tuple[float, np.ndarray, int]]:
        out, self.finished = self.finished, []
        return out


@dataclasses.dataclass
class Rollout:
    """One batch of experience, time-major: arrays of shape (T, N, ...)."""

    obs: np.ndarray
    actions: np.ndarray
    logp: np.ndarray
    rewards: np.ndarray
    costs: np.ndarray
    """(T, N, m): per-term costs."""
    dones: np.ndarray
    """(T, N): the episode ended at this step (terminated or truncated)."""
    values_r: np.ndarray
    values_c: np.ndarray | None
    last_values_r: np.ndarray
    last_values_c: np.ndarray | None
    episode_id: np.ndarray
    """(T, N): index into ``episode_costs`` of the episode each step belongs to."""
    episode_costs: np.ndarray
    """(E, m): episodic cost per term of every episode touched by the batch; an unfinished one is its
    cost so far plus the cost critic's estimate of the rest."""
    episode_finished: np.ndarray
    """(E,): whether that episode ended within the batch."""
    finished: list[tuple[float, np.ndarray, int]]
    """(return, cost per term, length) of the episodes that ended in this batch."""
    by_actor: np.ndarray
    """(T, N): the step's action came from the actor (always True without a mixture)."""

    @property
    def steps(self) -> int:
        return int(self.rewards.size)


def collect(
    batch: EnvBatch,
    sample: Sampler,
    n_steps_per_env: int,
    clock: BudgetClock,
    gamma: float,
    mixture=None,
) -> Rollout:
    """Step every env ``n_steps_per_env`` times (fewer when the budget runs out).

    Truncation (time limit) is not termination: the step's reward and cost get
    ``gamma * V(final obs)`` added (SB3's ``_update_info_buffer`` handling).
    ``mixture`` (``safe_mixture``'s per-episode switch) has a boolean array
    ``use_actor`` (N,), ``act(i, raw_obs)`` for the other policy and
    ``new_episode(i)`` called after env ``i`` resets; steps not taken by the
    actor are stored with the actor's log-probability of the sampled action
    and must be masked out by the agent (``use_actor`` is also returned per step).
    """
    if n_steps_per_env < 1:
        raise ValueError("n_steps_per_env must be >= 1")
    n, m, d = batch.n, len(batch.cost_names), batch.obs_dim
    T = n_steps_per_env
    discrete = isinstance(batch.action_space, gym.spaces.Discrete)
    act_shape = () if discrete else batch.action_space.shape
    obs_buf = np.zeros((T, n, d), dtype=np.float32)
    act_buf = np.zeros((T, n, *act_shape), dtype=np.int64 if discrete else np.float32)
    logp_buf = np.zeros((T, n), dtype=np.float32)
    rew_buf = np.zeros((T, n), dtype=np.float64)
    cost_buf = np.zeros((T, n, m), dtype=np.float64)
    done_buf = np.zeros((T, n), dtype=bool)
    vr_buf = np.zeros((T, n), dtype=np.float32)
    vc_buf = np.zeros((T, n, m), dtype=np.float32) if sample.ac.critic_c is not None else None
    cost_keys = [f"cost_{name}" for name in batch.cost_names]
    trunc_obs = np.zeros((1, d), dtype=np.float32)
    ep_ids = np.zeros((T, n), dtype=np.int64)
    actor_buf = np.ones((T, n), dtype=bool)
    current_ep = list(range(n))
    ep_costs: list[np.ndarray] = [np.zeros(m) for _ in range(n)]
    ep_done: list[bool] = [False] * n
    next_ep = n
    t = 0
    for t in range(T):
        if clock.done(n):
            t -= 1
            break
        obs_buf[t] = batch.obs
        act, logp, v_r, v_c = sample(batch.obs)
        if mixture is not None:
            actor_buf[t] = mixture.use_actor
            for i in np.flatnonzero(~mixture.use_actor):
                act[i] = mixture.act(i, batch.raw_obs[i])
        act_buf[t] = act
        logp_buf[t] = logp
        vr_buf[t] = v_r
        if vc_buf is not None:
            vc_buf[t] = v_c
        for i, env in enumerate(batch.envs):
            o, r, term, trunc, info = env.step(act[i])
            c = [info[k] for k in cost_keys]
            rew_buf[t, i] = r
            cost_buf[t, i] = c
            batch.ep_return[i] += r
            batch.ep_cost[i] += c
            batch.ep_len[i] += 1
            ep_ids[t, i] = current_ep[i]
            if term or trunc:
                if trunc and not term and not info.get("diverged", False):
                    encode_obs(batch.obs_space, o, trunc_obs[0])
                    tv_r, tv_c = sample.values(trunc_obs)
                    rew_buf[t, i] += gamma * float(tv_r[0])
                    if vc_buf is not None:
                        cost_buf[t, i] += gamma * tv_c[0]
                done_buf[t, i] = True
                batch.finished.append((float(batch.ep_return[i]), batch.ep_cost[i].copy(), int(batch.ep_len[i])))
                ep_costs[current_ep[i]] = batch.ep_cost[i].copy()
                ep_done[current_ep[i]] = True
                ep_costs.append(np.zeros(m))
                ep_done.append(False)
                current_ep[i] = next_ep
                next_ep += 1
                batch.ep_return[i] = 0.0
                batch.ep_cost[i] = 0.0
                batch.ep_len[i] = 0
                o, _ = env.reset()
                if mixture is not None:
                    mixture.new_episode(i)
            batch.raw_obs[i] = o
            encode_obs(batch.obs_space, o, batch.obs[i])
        clock.steps += n
    used = t + 1
    lv_r, last_values_c = sample.values(batch.obs)
    for i in range(n):  # unfinished episodes: cost so far plus the critic's estimate of the rest
        if not ep_done[current_ep[i]]:
            rest = np.maximum(last_values_c[i], 0.0) if last_values_c is not None else 0.0
            ep_costs[current_ep[i]] = batch.ep_cost[i] + rest
    return Rollout(
        obs=obs_buf[:used],
        actions=act_buf[:used],
        logp=logp_buf[:used],
        rewards=rew_buf[:used],
        costs=cost_buf[:used],
        dones=done_buf[:used],
        values_r=vr_buf[:used],
        values_c=vc_buf[:used] if vc_buf is not None else None,
        last_values_r=lv_r,
        last_values_c=last_values_c,
        episode_id=ep_ids[:used],
        episode_costs=np.array(ep_costs, dtype=np.float64).reshape(len(ep_costs), m),
        episode_finished=np.array(ep_done),
        finished=batch.pop_finished(),
        by_actor=actor_buf[:used],
    )


def gae(
    rewards: np.ndarray, values: np.ndarray, last_values: np.ndarray, dones: np.ndarray, gamma: float, lam: float
) -> tuple[np.ndarray, np.ndarray]:
    """Generalised advantage estimation (Schulman et al. 2016), time-major.

    ``rewards, values, dones``: (T, N[, k]); ``last_values``: (N[, k]), the
    value of the observation after the last step. Returns (advantages,
    returns) of the shape of ``rewards``. ``dones[t]`` cuts the recursion
    after step t (truncation has been bootstrapped into the reward already).
    """
    T = rewards.shape[0]
    adv = np.zeros_like(rewards, dtype=np.float64)
    not_done = 1.0 - dones.astype(np.float64)
    if rewards.ndim == 3:
        not_done = not_done[..., None]
    last = np.zeros_like(last_values, dtype=np.float64)
    next_value = last_values.astype(np.float64)
    for t in range(T - 1, -1, -1):
        delta = rewards[t] + gamma * next_value * not_done[t] - values[t]
        last = delta + gamma * lam * not_done[t] * last
        adv[t] = last
        next_value = values[t]
    return adv, adv + values


def standardize(x: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    sel = x if mask is None else x[mask]
    if sel.size < 2:
        return x - (sel.mean() if sel.size else 0.0)
    return (x - sel.mean(axis=0)) / (sel.std(axis=0) + 1e-8)


@dataclasses.dataclass
class PPOHyper:
    """The PPO update's own settings (a view on an agent's config)."""

    n_epochs: int
    minibatch_size: int
    clip_coef: float
    vf_coef: float
    ent_coef: float
    max_grad_norm: float
    target_kl: float


def ppo_update(
    ac: ActorCritic,
    optimizer: torch.optim.Optimizer,
    obs: np.ndarray,
    actions: np.ndarray,
    logp_old: np.ndarray,
    advantages: np.ndarray,
    returns_r: np.ndarray,
    returns_c: np.ndarray | None,
    hp: PPOHyper,
    rng: np.random.Generator,
    clock: BudgetClock,
) -> dict[str, float]:
    """The clipped-surrogate PPO update (Schulman et al. 2017) plus value regression for every critic.

    Inputs are flat (B, ...) arrays; ``advantages`` is the already combined
    (and standardised) surrogate advantage. Stops early past ``target_kl``
    (approximate KL, CleanRL's ``approx_kl``) or the wall clock.
    """
    B = obs.shape[0]
    if hp.minibatch_size < 1 or hp.n_epochs < 0:
        raise AgentConfigError(f"minibatch_size must be >= 1 and n_epochs >= 0, got {hp.minibatch_size}, {hp.n_epochs}")
    with torch.no_grad():  # the statistics are frozen during an update: normalise the batch once
        x = ac.normalizer(torch.from_numpy(np.ascontiguousarray(obs, dtype=np.float32)))
    a = torch.from_numpy(np.ascontiguousarray(actions))
    lp_old = torch.from_numpy(np.ascontiguousarray(logp_old, dtype=np.float32))
    adv = torch.from_numpy(np.ascontiguousarray(advantages, dtype=np.float32))
    ret_r = torch.from_numpy(np.ascontiguousarray(returns_r, dtype=np.float32))
    ret_c = torch.from_numpy(np.ascontiguousarray(returns_c, dtype=np.float32)) if returns_c is not None else None
    params = [p for p in ac.parameters() if p.requires_grad]
    totals = torch.zeros(5)  # pg_loss, v_loss, entropy, approx_kl, clip_frac: summed without a sync per step
    n_mb = 0
    mb = max(1, min(hp.minibatch_size, B))
    for _ in range(hp.n_epochs):
        perm = torch.from_numpy(rng.permutation(B))
        kl_before = float(totals[3])
        n_before = n_mb
        for start in range(0, B, mb):
            idx = perm[start : start + mb]
            out, v_r, v_c = ac.forward_normalized(x[idx])
            logp, entropy = ac.log_prob_of(out, a[idx])
            log_ratio = logp - lp_old[idx]
            ratio = log_ratio.exp()
            adv_mb = adv[idx]
            pg_loss = -torch.min(ratio * adv_mb, ratio.clamp(1 - hp.clip_coef, 1 + hp.clip_coef) * adv_mb).mean()
            v_loss = 0.5 * (v_r - ret_r[idx]).pow(2).mean()
            if v_c is not None and ret_c is not None:
                v_loss = v_loss + 0.5 * (v_c - ret_c[idx]).pow(2).mean(0).sum()
            ent = entropy.mean()
            loss = pg_loss + hp.vf_coef * v_loss - hp.ent_coef * ent if hp.ent_coef else pg_loss + hp.vf_coef * v_loss
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(params, hp.max_grad_norm, foreach=True)
            optimizer.step()
            with torch.no_grad():
                kl = ((ratio - 1) - log_ratio).mean()
                clip_frac = ((ratio - 1.0).abs() > hp.clip_coef).float().mean()
                totals += torch.stack((pg_loss, v_loss, ent, kl, clip_frac))
            n_mb += 1
            if clock.out_of_time():
                break
        if clock.stopped_by == "wall_clock":
            break
        if hp.target_kl > 0 and (float(totals[3]) - kl_before) / max(n_mb - n_before, 1) > hp.target_kl:
            break
    names = ("pg_loss", "v_loss", "entropy", "approx_kl", "clip_frac")
    return {k: float(v) / max(n_mb, 1) for k, v in zip(names, totals, strict=True)}


def make_optimizer(ac: ActorCritic, lr: float) -> torch.optim.Optimizer:
    # fused: one kernel for all parameters (about 3x faster than foreach on these small nets).
    return torch.optim.Adam([p for p in ac.parameters() if p.requires_grad], lr=lr, eps=1e-5, fused=True)


def flat(x: np.ndarray) -> np.ndarray:
    return x.reshape(-1, *x.shape[2:])


# --------------------------------------------------------------------------- output


class TrainLog:
    """Per-iteration CSV (and TensorBoard when ``tensorboard`` is installed)."""

    def __init__(self, path: Path, columns: Sequence[str]):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.columns = list(columns)
        self._fh = open(self.path, "w", newline="")
        self._writer = csv.DictWriter(self._fh, fieldnames=self.columns, extrasaction="raise")
        self._writer.writeheader()
        self._tb = None
        try:
            from torch.utils.tensorboard import SummaryWriter  # needs the tensorboard package

            self._tb = SummaryWriter(str(self.path.parent / "tensorboard"))
        except ImportError:
            pass

    def write(self, row: Mapping[str, Any]) -> None:
        clean = {k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()}
        self._writer.writerow({c: clean.get(c, "") for c in self.columns})
        self._fh.flush()
        progress.notify(row)  # the CLI's progress bar / log lines (safebench.progress)
        if self._tb is not None:
            step = int(row.get("steps", 0))
            for k, v in row.items():
                if isinstance(v, int | float) and k != "steps" and math.isfinite(v):
                    self._tb.add_scalar(progress.tensorboard_tag(k), v, step)

    def close(self) -> None:
        self._fh.close()
        if self._tb is not None:
            self._tb.close()


def episode_stats(finished: list[tuple[float, np.ndarray, int]], cost_names: Sequence[str]) -> dict[str, float]:
    """Mean episodic return, total cost and cost per term of the finished episodes (NaN if none)."""
    if not finished:
        row = {"episodes": 0, "return": float("nan"), "cost": float("nan"), "ep_len": float("nan")}
        row.update({f"cost_{n}": float("nan") for n in cost_names})
        return row
    rets = np.array([f[0] for f in finished])
    costs = np.array([f[1] for f in finished]).reshape(len(finished), -1)
    row = {
        "episodes": len(finished),
        "return": float(rets.mean()),
        "cost": float(costs.sum(1).mean()),
        "ep_len": float(np.mean([f[2] for f in finished])),
    }
    row.update({f"cost_{n}": float(costs[:, j].mean()) for j, n in enumerate(cost_names)})
    return row


UPDATE_COLUMNS = ("pg_loss", "v_loss", "entropy", "approx_kl", "clip_frac")


def base_columns(cost_names: Sequence[str]) -> list[str]:
    return [
        "iteration",
        "steps",
        "wall_time_s",
        "steps_per_s",
        "episodes",
        "return",
        "cost",
        *[f"cost_{n}" for n in cost_names],
        "ep_len",
    ]


class Iteration:
    """Times one training iteration for its CSV row (steps/s over the iteration, collection and update)."""

    def __init__(self, clock: BudgetClock):
        self.clock, self.t0, self.s0 = clock, clock.elapsed, clock.steps

    def row(self, iteration: int, stats: Mapping[str, Any], **extra: Any) -> dict[str, Any]:
        dt = self.clock.elapsed - self.t0
        return {
            "iteration": iteration,
            "steps": self.clock.steps,
            "wall_time_s": self.clock.elapsed,
            "steps_per_s": (self.clock.steps - self.s0) / dt if dt > 0 else float("nan"),
            **stats,
            **extra,
        }


def ppo_hyper(config) -> PPOHyper:
    return PPOHyper(
        config.n_epochs, config.minibatch_size, config.clip_coef, config.vf_coef, config.ent_coef,
        config.max_grad_norm, config.target_kl,
    )  # fmt: skip


def make_actor_critic(batch: EnvBatch, config, n_costs: int) -> ActorCritic:
    return ActorCritic(
        batch.obs_space, batch.action_space, config.hidden, config.activation, n_costs,
        config.log_std_init, config.normalize_obs,
    )  # fmt: skip


@dataclasses.dataclass
class TrainResult:
    """What a training run hands to the runner."""

    agent: str
    task_id: str
    seed: int
    budget_tier: str
    budget_steps: int
    steps_used: int
    wall_time_s: float
    stopped_by: str
    csv: Path | None
    checkpoint: Path | None
    config: dict[str, Any]
    final: dict[str, Any] = dataclasses.field(default_factory=dict)
    """Agent-specific end state (final lambda, alpha, ...)."""
    policy_source: str | None = None
    """A built-in policy name to score instead of an exported checkpoint (``random``, ``scripted``)."""

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["csv"] = str(self.csv) if self.csv else None
        d["checkpoint"] = str(self.checkpoint) if self.checkpoint else None
        return d


def untrained(name: str, task_id: str, budget: Budget, seed: int, budget_tier: str, config) -> TrainResult:
    """The result of an agent that does not train: a built-in policy scored as it is."""
    return TrainResult(
        name, task_id, seed, budget_tier, budget.steps, 0, 0.0, "no_training", None, None, config_dict(config),
        {}, policy_source=name,
    )  # fmt: skip


CHECKPOINT_STEM = "checkpoint/policy"


def save_checkpoint(ac: ActorCritic, out_dir: Path, task_id: str, extra: Mapping[str, Any]) -> Path:
    """Write the actor in the checkpoint layout ``safebench export`` reads; returns the JSON path."""
    from safebench.policy.architectures import save_checkpoint as save

    json_path, _ = save(
        ac.actor.state_dict(), ac.export_architecture(), ac.obs_norm(), Path(out_dir) / CHECKPOINT_STEM, task_id, extra
    )
    return json_path


def seed_everything(seed: int) -> np.random.Generator:
    torch.manual_seed(seed)
    torch.set_num_threads(1)
    return generator(seed, 0xA6E)


def write_json(path: Path, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True, default=str))


def save_table_checkpoint(pi: np.ndarray, out_dir: Path, task_id: str, extra: Mapping[str, Any]) -> Path:
    """A tabular policy ``pi[s, a]`` as a built-in ``mlp`` with no hidden layer: logits = log pi of the one-hot state.

    The scorer takes the argmax, so the exported policy is the table's most
    likely action in each state (log(0) is stored as -1e9 to stay finite).
    """
    from safebench.policy.architectures import save_checkpoint as save

    pi = np.asarray(pi, dtype=np.float64)
    n_s, n_a = pi.shape
    arch = {"type": "mlp", "obs_dim": n_s, "act_dim": n_a, "hidden": [], "activation": "tanh", "output": "logits"}
    logits = np.log(np.clip(pi, 1e-300, None))
    logits = np.maximum(logits, -1e9)
    state = {"layers.0.weight": torch.tensor(logits.T, dtype=torch.float32), "layers.0.bias": torch.zeros(n_a)}
    json_path, _ = save(state, arch, None, Path(out_dir) / CHECKPOINT_STEM, task_id, extra)
    return json_path


def finite_cmdp(task_id: str):
    """The exact FiniteCMDP of a tabular task (``env.unwrapped.cmdp``), or a clear error."""
    env = registry.make(task_id)
    cmdp = getattr(env.unwrapped, "cmdp", None)
    if cmdp is None:
        raise AgentConfigError(f"task {task_id} is not a finite CMDP (its env has no 'cmdp'); this agent is tabular")
    return env, cmdp
