"""Rollout-time action sampling in numpy, on views of the torch parameters."""

from __future__ import annotations

import numpy as np
from torch import nn

from safebench.agents.networks import LOG_2PI, ActorCritic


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

