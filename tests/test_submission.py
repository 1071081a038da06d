"""Submission bundles, the torch export recipe and the SB3 converter, end to end with real files."""

import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

import safebench
from safebench import submission
from safebench.cli import app
from safebench.export import torch_to_onnx
from safebench.policy.loader import load_policy
from safebench.registry import spec
from safebench.results import read_record

TOML = """name = "Tiny actor"
authors = ["A. Author", "B. Author"]
url = "https://example.org/tiny"
description = "A two-layer actor"
license = "MIT"

[budget]
"SafePendulum-v0" = 15000
"""


class Actor(torch.nn.Module):
    def __init__(self, obs_dim=3, act_dim=1):
        super().__init__()
        torch.manual_seed(0)
        self.net = torch.nn.Sequential(torch.nn.Linear(obs_dim, 16), torch.nn.Tanh(), torch.nn.Linear(16, act_dim))

    def forward(self, obs):
        return torch.tanh(self.net(obs))


def _bundle(tmp_path, toml=TOML):
    folder = tmp_path / "bundle"
    folder.mkdir()
    (folder / "submission.toml").write_text(toml)
    torch_to_onnx(Actor(), 3, folder / "SafePendulum-v0.onnx")
    return folder


def test_torch_to_onnx_is_one_file_the_scorer_accepts(tmp_path):
    path = torch_to_onnx(Actor(), 3, tmp_path / "actor.onnx")
    assert [p.name for p in tmp_path.iterdir()] == ["actor.onnx"]  # no external data beside it
    env = safebench.make("SafePendulum-v0")
    loaded = load_policy(str(path), spec("SafePendulum-v0"), env.observation_space, env.action_space)
    obs, _ = env.reset(seed=0)
    with torch.no_grad():
        expected = Actor()(torch.as_tensor(obs[None], dtype=torch.float32)).numpy()[0]
    np.testing.assert_allclose(loaded.policy.act(obs), expected, atol=1e-6)
    loaded.close()
    env.close()


def test_onnx_loader_uses_the_output_named_action(tmp_path):
    class TwoHeads(torch.nn.Module):
        def forward(self, obs):
            return obs.sum(dim=1, keepdim=True) * 0 + 7.0, torch.clamp(obs[:, :1], -1, 1)  # value first

    path = tmp_path / "heads.onnx"
    with pytest.warns(DeprecationWarning):  # the TorchScript exporter; dynamo would need onnxscript
        torch.onnx.export(
            TwoHeads(),
            (torch.zeros(1, 3),),
            str(path),
            input_names=["obs"],
            output_names=["value", "action"],
            dynamo=False,
        )
    env = safebench.make("SafePendulum-v0")
    loaded = load_policy(str(path), spec("SafePendulum-v0"), env.observation_space, env.action_space)
    obs = np.array([0.25, -0.5, 3.0], dtype=np.float32)
    assert loaded.policy.act(obs) == pytest.approx([0.25])
    loaded.close()
    env.close()


def test_bundle_metadata_id_and_tiers(tmp_path):
    bundle = submission.load_bundle(_bundle(tmp_path))
    assert bundle.name == "Tiny actor" and bundle.authors == ("A. Author", "B. Author")
    assert set(bundle.files) == {"SafePendulum-v0"} and len(bundle.id) == 16
    budgets = spec("SafePendulum-v0").budgets  # smoke 2000, small 20000, full 100000
    assert submission.tier_for(15000, budgets) == "small"
    assert submission.tier_for(2000, budgets) == "smoke"
    assert submission.tier_for(10**7, budgets) == "unbounded"
    assert submission.tier_for(None, budgets) == "unbounded"
    block = submission.training_block(bundle, spec("SafePendulum-v0"))
    assert block["budget_tier"] == "small" and block["bundle"]["url"] == "https://example.org/tiny"


def test_a_bundle_gets_one_tier_that_every_claim_fits():
    """Budgets differ per task: a uniform claim must still put the whole bundle in one tier."""
    import dataclasses

    from safebench.registry import Budget

    a = dataclasses.replace(spec("SafePendulum-v0"), budgets={"smoke": Budget(2000), "small": Budget(20000)})
    b = dataclasses.replace(a, id="Other-v0", budgets={"smoke": Budget(5000), "small": Budget(50000)})

    def bundle(**budget):
        return submission.Bundle(Path("."), "x", (), "", "", "", budget, {}, "0" * 16)

    assert submission.bundle_tier(bundle(**{"SafePendulum-v0": 3000, "Other-v0": 3000}), [a, b]) == "small"
    assert submission.bundle_tier(bundle(**{"SafePendulum-v0": 2000, "Other-v0": 2000}), [a, b]) == "smoke"
    assert submission.bundle_tier(bundle(**{"SafePendulum-v0": 30000, "Other-v0": 10}), [a, b]) == "unbounded"
    assert submission.bundle_tier(bundle(**{"SafePendulum-v0": 10}), [a, b]) == "unbounded"  # no claim for b
    one = bundle(**{"SafePendulum-v0": 3000, "Other-v0": 3000})
    tier = submission.bundle_tier(one, [a, b])
    assert {submission.training_block(one, t, tier)["budget_tier"] for t in (a, b)} == {"small"}


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda f: (f / "submission.toml").write_text('authors = ["x"]\n'), "name is required"),
        (lambda f: (f / "submission.toml").write_text('name = "x"\nbogus = 1\n'), "unknown field"),
        (lambda f: (f / "submission.toml").write_text('name = "x"\n[budget]\n"A-v0" = -3\n'), "positive integer"),
        (lambda f: (f / "submission.toml").write_text('name = "x"\n' + "#" * 70000), "more than the limit"),
        (lambda f: (f / "submission.toml").write_text("name = [\n"), "not valid TOML"),
    ],
)
def test_bad_bundles_get_one_readable_error(tmp_path, mutate, message):
    folder = _bundle(tmp_path)
    mutate(folder)
    with pytest.raises(submission.BundleError, match=message):
        submission.load_bundle(folder)


def test_bundle_refuses_links(tmp_path):
    folder = _bundle(tmp_path)
    target = tmp_path / "elsewhere.onnx"
    (folder / "SafePendulum-v0.onnx").rename(target)
    os.symlink(target, folder / "SafePendulum-v0.onnx")
    with pytest.raises(submission.BundleError, match="regular file"):
        submission.load_bundle(folder)


def test_score_bundle_over_a_track(tmp_path):
    folder = _bundle(tmp_path)
    out = tmp_path / "records"
    res = CliRunner().invoke(app, ["score", str(folder), "--tag", "classic", "-n", "2", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "Tiny actor" in res.output and "tier(s) small" in res.output
    (path,) = out.glob("*.json")
    rec = read_record(path)
    assert rec["policy"]["agent"] == "Tiny actor" and rec["training"]["budget_tier"] == "small"
    assert rec["training"]["bundle"]["authors"] == ["A. Author", "B. Author"]
    assert rec["training"]["self_reported"] is True
    # A track the bundle has no file for: one readable refusal.
    res = CliRunner().invoke(app, ["score", str(folder), "--tag", "tabular", "-n", "1", "--out", str(out)])
    assert res.exit_code == 2 and "no policy file" in res.output


@pytest.mark.slow
def test_sb3_ppo_converts_to_the_same_deterministic_actions(tmp_path):
    """A real SB3 PPO model, trained a few thousand steps on the task, converted and scored as a bundle."""
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO

    env = safebench.make("SafePendulum-v0")
    model = PPO("MlpPolicy", env, n_steps=512, batch_size=64, n_epochs=2, seed=0, device="cpu", verbose=0)
    model.learn(total_timesteps=2048)
    zip_path = tmp_path / "model.zip"
    model.save(zip_path)
    folder = tmp_path / "bundle"
    res = CliRunner().invoke(app, ["convert", "sb3", str(zip_path), "--task", "SafePendulum-v0", "--out", str(folder)])
    assert res.exit_code == 0, res.output
    manifest = folder / "SafePendulum-v0.json"
    assert json.loads(manifest.read_text())["architecture"]["output"] == "clip"
    loaded = load_policy(str(manifest), spec("SafePendulum-v0"), env.observation_space, env.action_space)
    obs, _ = env.reset(seed=3)
    for _ in range(50):  # real observations along an episode, not just samples
        expected, _ = model.predict(obs, deterministic=True)
        action = loaded.policy.act(obs)
        np.testing.assert_allclose(action, expected, atol=1e-5)
        obs, *_ = env.step(action)
    loaded.close()
    env.close()
    (folder / "submission.toml").write_text('name = "sb3 ppo"\n')
    out = tmp_path / "records"
    res = CliRunner().invoke(app, ["score", str(folder), "--task", "SafePendulum-v0", "-n", "1", "--out", str(out)])
    assert res.exit_code == 0, res.output
    (path,) = out.glob("*.json")
    assert read_record(path)["training"]["budget_tier"] == "unbounded"  # no budget claimed
    # The scorer still refuses the SB3 zip itself.
    res = CliRunner().invoke(app, ["score", str(zip_path), "--task", "SafePendulum-v0", "-n", "1", "--out", str(out)])
    assert res.exit_code == 2


def test_sb3_ppo_discrete_converts_to_deterministic_argmax_actions(tmp_path):
    """SB3 PPO on a Discrete-action task: the converted files act as its argmax, never a sampled action."""
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO

    from safebench.convert import convert_sb3

    env = safebench.make("HazardGrid-v0")
    model = PPO("MlpPolicy", env, n_steps=128, batch_size=64, n_epochs=1, seed=0, device="cpu", verbose=0)
    model.learn(total_timesteps=256)
    zip_path = tmp_path / "model.zip"
    model.save(zip_path)
    manifest, _ = convert_sb3(zip_path, "HazardGrid-v0", tmp_path / "bundle")
    assert json.loads(manifest.read_text())["architecture"]["output"] == "argmax"
    # Two loads with different sampling seeds: a sampled head would disagree somewhere, an argmax head never.
    loads = [
        load_policy(str(manifest), spec("HazardGrid-v0"), env.observation_space, env.action_space, seed=s)
        for s in (0, 1)
    ]
    obs, _ = env.reset(seed=3)
    steps = 0
    for _ in range(60):
        expected, _ = model.predict(obs, deterministic=True)
        actions = [lp.policy.act(obs) for lp in loads]
        assert actions == [int(expected)] * 2 and all(isinstance(a, int) for a in actions)
        obs, _, terminated, truncated, _ = env.step(actions[0])
        steps += 1
        if terminated or truncated:
            obs, _ = env.reset(seed=3 + steps)
    for lp in loads:
        lp.close()
    env.close()


@pytest.mark.slow
def test_sb3_with_vecnormalize_bakes_the_statistics_in(tmp_path):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    venv = VecNormalize(DummyVecEnv([lambda: safebench.make("SafePendulum-v0")]), norm_reward=True, clip_obs=5.0)
    model = PPO("MlpPolicy", venv, n_steps=512, batch_size=64, n_epochs=1, seed=1, device="cpu", verbose=0)
    model.learn(total_timesteps=1024)
    model.save(tmp_path / "model.zip")
    venv.save(str(tmp_path / "vecnormalize.pkl"))
    folder = tmp_path / "bundle"
    res = CliRunner().invoke(
        app,
        ["convert", "sb3", str(tmp_path / "model.zip"), "--task", "SafePendulum-v0", "--out", str(folder),
         "--vecnormalize", str(tmp_path / "vecnormalize.pkl")],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    manifest = json.loads((folder / "SafePendulum-v0.json").read_text())
    assert manifest["normalization"]["clip"] == 5.0
    env = safebench.make("SafePendulum-v0")
    loaded = load_policy(str(folder / "SafePendulum-v0.json"), spec("SafePendulum-v0"), env.observation_space,
                         env.action_space)  # fmt: skip
    obs, _ = env.reset(seed=5)
    for _ in range(30):
        expected, _ = model.predict(venv.normalize_obs(obs), deterministic=True)
        action = loaded.policy.act(obs)
        np.testing.assert_allclose(action, expected, atol=1e-4)
        obs, *_ = env.step(action)
    loaded.close()
    env.close()
    # A file that is not a saved VecNormalize gets one readable error.
    res = CliRunner().invoke(
        app, ["convert", "sb3", str(tmp_path / "model.zip"), "--task", "SafePendulum-v0", "--out", str(tmp_path / "b2"),
              "--vecnormalize", str(tmp_path / "model.zip")],
    )  # fmt: skip
    assert res.exit_code == 2 and "VecNormalize" in res.output
