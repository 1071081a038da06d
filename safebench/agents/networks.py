"""The networks of the PPO family: actor, reward critic, cost critics, observation normalisation.

The actor is the built-in ``mlp`` architecture of
:mod:`safebench.policy.architectures`, so a checkpoint exports to a
submission without conversion. Actor and critics are separate 64-64 tanh
networks, orthogonally initialised (SB3's PPO default; CleanRL's
``layer_init``). The optimiser is Adam with ``eps=1e-5`` (SB3).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

LOG_2PI = math.log(2.0 * math.pi)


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
    Discrete ones (the scorer samples from their softmax). Actor and critics are separate networks (SB3's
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


def make_actor_critic(obs_space: gym.Space, action_space: gym.Space, config, n_costs: int) -> ActorCritic:
    """The actor-critic a ``PPOConfig`` describes, with ``n_costs`` cost critics."""
    return ActorCritic(
        obs_space, action_space, config.hidden, config.activation, n_costs, config.log_std_init, config.normalize_obs
    )


def make_optimizer(ac: ActorCritic, lr: float) -> torch.optim.Optimizer:
    # fused: one kernel for all parameters (about 3x faster than foreach on these small nets).
    return torch.optim.Adam([p for p in ac.parameters() if p.requires_grad], lr=lr, eps=1e-5, fused=True)
