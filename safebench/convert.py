"""Converting a Stable-Baselines3 model into a manifest + safetensors submission.

This runs on the submitter's machine, on the submitter's own file: it loads
the SB3 ``.zip`` with SB3 itself (which unpickles parts of it — that is why
the *scorer* refuses such files and only ever reads the converted manifest
and safetensors). Supported: ``PPO`` and ``A2C`` with an MLP
``ActorCriticPolicy`` (``MlpPolicy``; tanh, ReLU or ELU activations) on a
Box or Discrete observation and a Box or Discrete action space.

The deterministic action of such a policy is the action net's output on the
policy branch of the MLP extractor, clipped to the action box (``[-1, 1]``
on every SafeBench task), or the argmax of its logits for a Discrete action:
exactly the ``mlp`` architecture with ``output = "clip"`` (or ``"argmax"``,
which outputs the index itself, so the scorer does not sample from the
logits) of :mod:`safebench.policy.architectures`. After writing, the
converter loads the written files through the scorer's own loader
(:func:`safebench.policy.loader.load_policy`) and checks on sampled
observations that they give SB3's ``predict(obs, deterministic=True)``
actions, and refuses otherwise.

Observation normalisation by ``VecNormalize`` lives outside the model zip,
in its own pickle (``vec_normalize.save(path)``): pass that file as
``vecnormalize`` (``--vecnormalize`` on the command line; it is unpickled
here, on your machine) and its statistics are baked into the manifest as
``(obs - mean) / sqrt(var + eps)`` clipped to ``±clip_obs``, as SB3 does;
the action check then feeds SB3 the normalised observations. Reward
normalisation does not change actions and is ignored.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

CHECK_SAMPLES = 256


class ConvertError(ValueError):
    """The model cannot be converted; the message says why."""


def _activation_name(fn) -> str:
    import torch.nn as nn

    for name, cls in (("tanh", nn.Tanh), ("relu", nn.ReLU), ("elu", nn.ELU)):
        if fn is cls or isinstance(fn, cls):
            return name
    raise ConvertError(f"activation {fn!r} is not one of tanh, relu, elu")


def _linear_layers(seq) -> list:
    import torch.nn as nn

    layers = [m for m in seq if isinstance(m, nn.Linear)]
    others = [m for m in seq if not isinstance(m, nn.Linear | nn.Tanh | nn.ReLU | nn.ELU)]
    if others:
        raise ConvertError(f"the policy network has layers other than Linear and an activation: {others}")
    return layers


def load_sb3(model_path: str | os.PathLike, algo: str = "auto"):
    """Load an SB3 PPO or A2C model on the CPU (SB3 unpickles it: run this on your own files only)."""
    from stable_baselines3 import A2C, PPO

    classes = {"ppo": [PPO], "a2c": [A2C], "auto": [PPO, A2C]}
    if algo not in classes:
        raise ConvertError(f"algo must be one of {sorted(classes)}, got {algo!r}")
    errors = []
    for cls in classes[algo]:
        try:
            return cls.load(str(model_path), device="cpu")
        except Exception as exc:  # SB3 raises many types for a zip of another algorithm
            errors.append(f"{cls.__name__}: {str(exc).splitlines()[0][:200] if str(exc) else type(exc).__name__}")
    raise ConvertError(f"{model_path}: not a loadable SB3 PPO/A2C model ({'; '.join(errors)})")


def sb3_state(model) -> tuple[dict[str, Any], dict[str, Any]]:
    """(architecture, state dict of the ``mlp`` network) of an SB3 actor-critic policy."""
    import gymnasium as gym
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.common.torch_layers import FlattenExtractor

    from safebench.policy.architectures import flat_dim

    policy = model.policy
    if not isinstance(policy, ActorCriticPolicy) or not isinstance(policy.pi_features_extractor, FlattenExtractor):
        raise ConvertError(f"only MLP actor-critic policies (MlpPolicy) are supported, got {type(policy).__name__}")
    hidden = _linear_layers(policy.mlp_extractor.policy_net)
    head = policy.action_net
    action_space = model.action_space
    discrete = isinstance(action_space, gym.spaces.Discrete)
    if not discrete and not isinstance(action_space, gym.spaces.Box):
        raise ConvertError(f"action space {action_space} is neither Box nor Discrete")
    if getattr(policy, "squash_output", False):
        raise ConvertError("squashed (gSDE) policies are not supported")
    if not discrete and not (np.all(action_space.low == -1.0) and np.all(action_space.high == 1.0)):
        raise ConvertError(f"the model's action box is {action_space}; SafeBench actions are in [-1, 1]")
    layers = [*hidden, head]
    arch = {
        "type": "mlp",
        "obs_dim": flat_dim(model.observation_space),
        "act_dim": flat_dim(action_space),
        "hidden": [layer.out_features for layer in hidden],
        "activation": _activation_name(policy.activation_fn),
        "output": "argmax" if discrete else "clip",
    }
    state = {}
    for i, layer in enumerate(layers):
        state[f"layers.{i}.weight"] = layer.weight.detach().clone()
        state[f"layers.{i}.bias"] = layer.bias.detach().clone()
    return arch, state


def convert_sb3(
    model_path: str | os.PathLike,
    task_id: str,
    out_dir: str | os.PathLike,
    *,
    algo: str = "auto",
    obs_mean: Sequence[float] | None = None,
    obs_std: Sequence[float] | None = None,
    clip: float | None = None,
    vecnormalize: str | os.PathLike | None = None,
    seed: int = 0,
) -> tuple[Path, Path]:
    """Write ``<out_dir>/<task id>.json`` + ``.safetensors`` for an SB3 model; returns both paths."""

    from safebench.policy.architectures import ArchitectureError, build_network, export_manifest, task_spaces
    from safebench.registry import spec
    from safebench.submission import file_stem

    task = spec(task_id)
    model = load_sb3(model_path, algo)
    observation_space, action_space = task_spaces(task)
    if model.observation_space != observation_space or model.action_space != action_space:
        raise ConvertError(
            f"the model was trained on observation {model.observation_space} / action {model.action_space}; "
            f"{task.id} has {observation_space} / {action_space}"
        )
    arch, state = sb3_state(model)
    obs_norm, normalizer = None, None
    if vecnormalize is not None:
        if obs_mean is not None or obs_std is not None:
            raise ConvertError("give either vecnormalize or obs_mean/obs_std, not both")
        normalizer = load_vecnormalize(vecnormalize)
        obs_mean, obs_std, clip = vecnormalize_stats(normalizer, arch["obs_dim"])
    if obs_mean is not None or obs_std is not None:
        if obs_mean is None or obs_std is None:
            raise ConvertError("give both obs_mean and obs_std (VecNormalize's obs_rms.mean and sqrt(var + eps))")
        obs_norm = {"mean": list(map(float, obs_mean)), "std": list(map(float, obs_std)), "clip": clip}
    try:
        net = build_network(arch, obs_norm)
        net.load_state_dict(state)
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        paths = export_manifest(net, net.arch, net.obs_norm, out / f"{file_stem(task.id)}.json", task)
    except ArchitectureError as exc:
        raise ConvertError(str(exc)) from None
    if obs_norm is None or normalizer is not None:  # hand-given statistics have nothing to compare with
        _check_actions(model, paths[0], task, observation_space, action_space, seed, normalizer)
    return paths


def load_vecnormalize(path: str | os.PathLike):
    """Unpickle a saved ``VecNormalize`` (your own file: unpickling runs code from it)."""
    import pickle

    from stable_baselines3.common.vec_env import VecNormalize

    try:
        with open(path, "rb") as fh:
            normalizer = pickle.load(fh)  # noqa: S301 - the submitter's own file, on the submitter's machine
    except (OSError, pickle.UnpicklingError, EOFError, AttributeError, ImportError) as exc:
        raise ConvertError(f"{path}: cannot read the VecNormalize file ({exc})") from None
    if not isinstance(normalizer, VecNormalize):
        raise ConvertError(f"{path}: not a saved VecNormalize (got {type(normalizer).__name__})")
    return normalizer


def vecnormalize_stats(normalizer, obs_dim: int) -> tuple[list[float], list[float], float | None]:
    """(mean, std, clip) of a VecNormalize's observation normalisation, as the manifest stores it."""
    if not normalizer.norm_obs:
        return [0.0] * obs_dim, [1.0] * obs_dim, None
    rms = normalizer.obs_rms
    if isinstance(rms, dict):
        raise ConvertError("VecNormalize of dict observations is not supported")
    mean = np.asarray(rms.mean, dtype=np.float64).reshape(-1)
    std = np.sqrt(np.asarray(rms.var, dtype=np.float64).reshape(-1) + normalizer.epsilon)
    if mean.size != obs_dim:
        raise ConvertError(f"VecNormalize statistics have {mean.size} values, the observation has {obs_dim}")
    return mean.tolist(), std.tolist(), float(normalizer.clip_obs)


def _check_actions(model, manifest, task, observation_space, action_space, seed: int, normalizer=None) -> None:
    """The written files, loaded as the scorer loads them, must give SB3's deterministic actions."""
    import gymnasium as gym

    from safebench.policy.errors import PolicyRefused
    from safebench.policy.loader import load_policy

    observation_space.seed(seed)
    obs = [observation_space.sample() for _ in range(CHECK_SAMPLES)]
    batch = np.stack(obs)
    seen = batch if normalizer is None else normalizer.normalize_obs(batch)
    expected, _ = model.predict(seen, deterministic=True)
    try:
        loaded = load_policy(str(manifest), task, observation_space, action_space, seed=seed)
    except PolicyRefused as exc:
        raise ConvertError(f"the scorer refuses the converted files: {exc}") from None
    try:
        got = [loaded.policy.act(o) for o in obs]
    finally:
        loaded.close()
    if isinstance(action_space, gym.spaces.Discrete):
        bad = sum(int(g) != int(e) for g, e in zip(got, np.asarray(expected).reshape(-1), strict=True))
    else:
        # float32 in both; the normalisation is computed in another order here, hence the small slack
        diff = [np.abs(np.asarray(g, dtype=np.float64) - e).max() for g, e in zip(got, expected, strict=True)]
        bad = int(np.sum(np.asarray(diff) > 1e-4))
    if bad:
        raise ConvertError(
            f"the converted files differ from SB3's deterministic predict on {bad} of {len(obs)} observations"
        )
