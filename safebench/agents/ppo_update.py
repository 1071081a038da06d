"""The clipped-surrogate PPO update (Schulman et al. 2017) with value regression for every critic."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from safebench.agents.budget import BudgetClock
from safebench.agents.config import AgentConfigError, PPOConfig
from safebench.agents.networks import ActorCritic

UPDATE_COLUMNS = ("pg_loss", "v_loss", "entropy", "approx_kl", "clip_frac")


def ppo_update(
    ac: ActorCritic,
    optimizer: torch.optim.Optimizer,
    obs: np.ndarray,
    actions: np.ndarray,
    logp_old: np.ndarray,
    advantages: np.ndarray,
    returns_r: np.ndarray,
    returns_c: np.ndarray | None,
    hp: PPOConfig,
    rng: np.random.Generator,
    clock: BudgetClock,
) -> dict[str, float]:
    """The clipped-surrogate PPO update (Schulman et al. 2017) plus value regression for every critic.

    Inputs are flat (B, ...) arrays; ``advantages`` is the already combined
    surrogate advantage; ``hp`` is the agent's config (its PPO fields are read). Stops early past ``target_kl``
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
    return {k: float(v) / max(n_mb, 1) for k, v in zip(UPDATE_COLUMNS, totals, strict=True)}

