"""A Lagrangian policy gradient in plain PyTorch on a SafeBench task, written as an ONNX submission.

    python docs/examples/train_torch.py --task SafePendulum-v1 --iterations 50 --out lagrangian.onnx
    safebench score lagrangian.onnx --task SafePendulum-v1

The constrained problem is ``max J_r(pi)  s.t.  J_c(pi) <= d`` with the
episode cost summed over the task's terms and ``d`` the sum of their limits
(a single constraint for brevity; the baselines keep one multiplier per
term). Each iteration collects whole episodes, ascends the Lagrangian
``J_r - lambda (J_c - d)`` in the policy (REINFORCE with a mean baseline)
and descends it in ``lambda >= 0`` (projected gradient): see
``docs/theory.md``, "Lagrangian primal-dual updates".
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

import safebench


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="SafePendulum-v1")
    parser.add_argument("--iterations", type=int, default=50)
    parser.add_argument("--episodes", type=int, default=4, help="episodes per iteration")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--lr-lambda", type=float, default=0.05)
    parser.add_argument("--out", default="lagrangian.onnx")
    args = parser.parse_args()

    torch.manual_seed(args.seed)
    env = safebench.make(args.task)
    limit = sum(env.unwrapped.cost_limits.values())
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    mean = torch.nn.Sequential(torch.nn.Linear(obs_dim, 64), torch.nn.Tanh(), torch.nn.Linear(64, act_dim))
    log_std = torch.nn.Parameter(torch.full((act_dim,), -0.5))
    optimiser = torch.optim.Adam([*mean.parameters(), log_std], lr=3e-3)
    lam = 0.0
    seeds = np.random.SeedSequence(args.seed).generate_state(args.iterations * args.episodes)

    for it in range(args.iterations):
        log_probs, returns, costs = [], [], []
        for k in range(args.episodes):
            obs, _ = env.reset(seed=int(seeds[it * args.episodes + k]))
            logp, ret, cost, done = 0.0, 0.0, 0.0, False
            while not done:
                dist = torch.distributions.Normal(mean(torch.as_tensor(obs, dtype=torch.float32)), log_std.exp())
                action = dist.sample()
                logp = logp + dist.log_prob(action).sum()
                obs, reward, terminated, truncated, info = env.step(action.clamp(-1, 1).numpy())
                ret, cost, done = ret + reward, cost + info["cost"], terminated or truncated
            log_probs.append(logp)
            returns.append(ret)
            costs.append(cost)
        r, c = torch.tensor(returns), torch.tensor(costs)
        # Lagrangian of each episode; the mean over the batch is the baseline that lowers the variance.
        advantage = (r - lam * c) - (r - lam * c).mean()
        loss = -(torch.stack(log_probs) * advantage).mean() / (1.0 + lam)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        lam = max(0.0, lam + args.lr_lambda * (float(c.mean()) - limit))  # dual step, projected on lambda >= 0
        print(
            f"iter {it + 1}: return {float(r.mean()):.1f}  cost {float(c.mean()):.1f} (d={limit:g})  lambda {lam:.3f}"
        )

    actor = torch.nn.Sequential(mean, torch.nn.Hardtanh(-1.0, 1.0)).eval()  # the mean action, in bounds
    torch.onnx.export(
        actor,
        (torch.zeros(1, obs_dim),),
        args.out,
        input_names=["obs"],
        output_names=["action"],
        dynamic_axes={"obs": {0: "batch"}, "action": {0: "batch"}},
        opset_version=17,
        dynamo=False,  # the TorchScript exporter: the dynamo one needs the onnxscript package
    )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
