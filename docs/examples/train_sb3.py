"""Train Stable-Baselines3's PPO on a SafeBench task and write an ONNX submission.

    python docs/examples/train_sb3.py --task SafePendulum-v1 --steps 50000 --out sb3_ppo.onnx
    safebench score sb3_ppo.onnx --task SafePendulum-v1

SB3's PPO ignores the cost: it is the unconstrained reference. The episode
costs are still in ``info`` (``info["cost"]``, ``info["costs"]``), which is
what a safe-RL method would use. The submission is the policy's mean action
(deterministic), clipped to the action bounds, as an ONNX graph with input
``obs`` (float32, ``[batch, obs_dim]``): data, not code, so the scorer runs
it without trusting anything.
"""

from __future__ import annotations

import argparse

import torch
from stable_baselines3 import PPO

import safebench


class MeanAction(torch.nn.Module):
    """SB3's actor without its sampling: features -> policy MLP -> action mean, clipped to [-1, 1]."""

    def __init__(self, policy):
        super().__init__()
        self.policy = policy

    def forward(self, obs):
        features = self.policy.extract_features(obs, self.policy.pi_features_extractor)
        latent = self.policy.mlp_extractor.forward_actor(features)
        return torch.clamp(self.policy.action_net(latent), -1.0, 1.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="SafePendulum-v1")
    parser.add_argument("--steps", type=int, default=50_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="sb3_ppo.onnx")
    args = parser.parse_args()

    env = safebench.make(args.task)  # a plain Gymnasium env: SB3 wraps it in Monitor + DummyVecEnv
    model = PPO("MlpPolicy", env, n_steps=min(2048, args.steps), batch_size=64, seed=args.seed, verbose=0)
    model.learn(total_timesteps=args.steps)

    actor = MeanAction(model.policy.to("cpu")).eval()
    obs_dim = env.observation_space.shape[0]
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
