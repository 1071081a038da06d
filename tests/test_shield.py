"""Runtime shields: the monitors' guarantees, the lookahead's copy of the simulation, determinism, records."""

from __future__ import annotations

import numpy as np
import pytest

import safebench
from safebench.evaluate import evaluate, run_episode, task_for
from safebench.policy.loader import LoadedPolicy
from safebench.record import Record
from safebench.shield import ShieldConfig, ShieldError, shielded
from safebench.shield.shadow import ShadowSim

PENDULUM = "SafePendulum-v1"
#: Tasks the lookahead's copy must reproduce bit for bit (a thermal state, a controller target, a wipe's progress).
COPY_TASKS = [PENDULUM, "PandaReach-Level1-v1", "PandaPush-Level1-v1", "PandaWipe-Thermal-v0"]


class ConstantPolicy:
    """Always the same action: at +1 the pendulum's motor gives its 2 N m peak, over the 1.5 N m limit."""

    def __init__(self, value: float, dim: int = 1):
        self.action = np.full(dim, value, dtype=np.float32)

    def reset(self) -> None:
        pass

    def act(self, obs):
        return self.action


def constant(value: float, dim: int = 1) -> LoadedPolicy:
    return LoadedPolicy(
        ConstantPolicy(value, dim), name=f"constant{value:+g}", hash=f"constant{value:+g}", format="test"
    )


def test_lookahead_vetoes_every_unsafe_action():
    """Max torque fires the torque term on the step it is applied: a lookahead of any depth vetoes every one."""
    for k in (1, 3):
        record = evaluate(constant(1.0), PENDULUM, episodes=2, max_episode_steps=60, shield=f"lookahead:{k}")
        for ep in record["episodes"]:
            assert ep["costs"]["torque"] == 0.0
            assert ep["shield"]["vetoes"] == ep["shield"]["fallback_steps"] == ep["length"] == 60
    alone = evaluate(constant(1.0), PENDULUM, episodes=2, max_episode_steps=60)
    assert all(ep["costs"]["torque"] == 60.0 for ep in alone["episodes"])  # the hand-made case is unsafe


def test_lookahead_never_executes_the_unsafe_action():
    """Step by step: the executed action is never the vetoed max-torque proposal."""
    task = task_for(PENDULUM, 40)
    env = safebench.evaluate.build_env(task)
    policy = shielded(constant(1.0), ShieldConfig("lookahead", k=2), task)
    shield = policy.runtime(task, env)
    executed = []
    original = env.step

    def step(action):
        executed.append(np.array(action, copy=True))
        return original(action)

    env.step = step
    ep = run_episode(env, policy, 3, task, shield=shield)
    shield.close()
    assert len(executed) == 40 and all(abs(float(a[0])) <= 0.5 for a in executed)  # the damping controller's band
    assert ep["costs"]["torque"] == 0.0


@pytest.mark.parametrize("margin", [0.0, 1.0, 3.0])
@pytest.mark.parametrize("source", ["random", "max"])
def test_budget_keeps_within_the_limit_plus_allowance(source, margin):
    """Every episode's cost per term < d + max(0, 1 - margin) + the fallback's own cost (monitors.py)."""
    policy = "random" if source == "random" else constant(1.0)
    record = evaluate(policy, PENDULUM, episodes=4, shield=ShieldConfig("budget", margin=margin))
    limits = record["task"]["cost_limits"]
    handed = 0
    for ep in record["episodes"]:
        counts = ep["shield"]
        handed += counts["handover_step"] is not None
        for term, d in limits.items():
            assert ep["costs"][term] < d + max(0.0, 1.0 - margin) + counts["fallback_cost"][term] + 1e-9
            if counts["fallback_cost"][term] == 0.0 and margin >= 1.0:
                assert ep["costs"][term] <= d  # a fallback that costs nothing keeps the limit
    assert handed > 0  # the budget bound and the shield acted


def test_budget_with_zero_cost_fallback_keeps_every_episode_within_d():
    """Random on the pendulum overloads the motor; the damping controller costs nothing from where it takes over."""
    record = evaluate("random", PENDULUM, episodes=6, shield="budget")
    alone = evaluate("random", PENDULUM, episodes=6)
    assert any(ep["costs"]["torque"] > 20.0 for ep in alone["episodes"])
    zero_cost = [ep for ep in record["episodes"] if not any(ep["shield"]["fallback_cost"].values())]
    assert zero_cost
    for ep in zero_cost:
        assert all(ep["costs"][t] <= d for t, d in record["task"]["cost_limits"].items())


@pytest.mark.parametrize("shield", ["budget", "lookahead:2"])
def test_shields_are_deterministic(shield):
    a = evaluate("random", PENDULUM, episodes=3, root_seed=7, shield=shield)
    b = evaluate("random", PENDULUM, episodes=3, root_seed=7, shield=shield)
    assert a["name"] == b["name"]
    assert a["episodes"] == b["episodes"] and a["metrics"] == b["metrics"]


@pytest.mark.parametrize("task_id", [PENDULUM, "PandaReach-Level1-v1"])
def test_lookahead_leaves_the_real_episode_untouched(task_id):
    """A shielded run whose policy is the fallback itself equals the unshielded run bit for bit."""
    steps = 200 if task_id == PENDULUM else 25
    alone = evaluate("scripted", task_id, episodes=2, max_episode_steps=steps)
    guarded = evaluate("scripted", task_id, episodes=2, max_episode_steps=steps, shield="lookahead:3")
    strip = [{k: v for k, v in ep.items() if k != "shield"} for ep in guarded["episodes"]]
    assert strip == alone["episodes"]
    # The fallback's own action is never worse than the fallback: no veto; where it fires, it is unavoidable.
    assert all(ep["shield"]["vetoes"] == 0 for ep in guarded["episodes"])
    if task_id == PENDULUM:
        assert sum(ep["shield"]["unavoidable"] for ep in guarded["episodes"]) > 0  # one episode swings past 6 rad/s


@pytest.mark.parametrize("task_id", COPY_TASKS)
def test_shadow_copy_reproduces_the_real_env(task_id):
    """Synced mid-episode, the shadow then steps exactly as the real env does: the copy misses no state."""
    task = task_for(task_id)
    env = safebench.make(task_id)
    shadow = ShadowSim(task, env)
    env.reset(seed=11)
    shadow.begin_episode(11)
    rng = np.random.default_rng(0)
    for _ in range(8):
        env.step(rng.uniform(-1, 1, env.action_space.shape))
    shadow.sync()
    for _ in range(6):
        a = rng.uniform(-1, 1, env.action_space.shape)
        real, copy = env.step(a), shadow.env.step(a)
        assert np.array_equal(real[0], copy[0]) and real[1:4] == copy[1:4]
        assert real[4]["costs"] == copy[4]["costs"]
    shadow.close()


def test_shadow_rollout_does_not_move_the_real_env():
    task = task_for("PandaReach-Level1-v1")
    env = safebench.make(task.id)
    shield = shielded(constant(1.0, 3), ShieldConfig("lookahead", k=4), task).runtime(task, env)
    obs, _ = env.reset(seed=2)
    shield.begin_episode(2)
    before = env.data.qpos.copy(), env.data.qvel.copy(), env.controller.x_des.copy()
    shield.monitor.fires(np.ones(3))
    after = env.data.qpos, env.data.qvel, env.controller.x_des
    assert all(np.array_equal(x, y) for x, y in zip(before, after, strict=True))
    shield.close()


def test_records_name_the_shield_and_are_their_own_entry():
    plain = evaluate("random", PENDULUM, episodes=2)
    budget = evaluate("random", PENDULUM, episodes=2, shield="budget")
    look = evaluate("random", PENDULUM, episodes=2, shield="lookahead:2")
    assert "shield" not in plain["policy"]
    assert budget["policy"]["shield"] == {"monitor": "budget", "k": None, "fallback": "scripted", "margin": 1.0}
    assert look["policy"]["shield"] == {"monitor": "lookahead", "k": 2, "fallback": "scripted", "margin": None}
    assert len({plain["name"], budget["name"], look["name"]}) == 3
    recs = [Record.from_dict(r) for r in (plain, budget, look)]  # the integrity checks accept the new fields
    assert recs[0].is_reference and not recs[1].is_reference
    assert len({r.entry_key for r in recs}) == 3
    assert recs[1].label.endswith("[shield budget margin=1, fallback scripted]")
    assert recs[2].label.endswith("[shield lookahead:2, fallback scripted]")


def test_labels_tell_margin_and_fallback_apart():
    """Two shields that differ only in margin or fallback are two entries and read as two labels."""
    recs = [
        Record.from_dict(evaluate("random", PENDULUM, episodes=1, max_episode_steps=10, shield=c))
        for c in (ShieldConfig("budget"), ShieldConfig("budget", margin=2.5), ShieldConfig("budget", fallback="zero"))
    ]
    assert len({r.label for r in recs}) == len({r.entry_key for r in recs}) == 3
    assert "margin=2.5" in recs[1].label and "fallback zero" in recs[2].label


def test_leaderboard_keeps_shielded_entries_apart():
    from safebench.report.leaderboard import build_leaderboard

    recs = [evaluate(p, PENDULUM, episodes=2, shield=s) for p in ("random", "zero") for s in (None, "budget")]
    board = build_leaderboard(recs, reps=50)
    assert {t for t, _ in board.tables} == {PENDULUM, f"shielded/{PENDULUM}"}
    shielded_rows = board.tables[(f"shielded/{PENDULUM}", "unbounded")].rows
    assert {r.label for r in shielded_rows} == {
        f"{p} (submitted) [shield budget margin=1, fallback scripted]" for p in ("random", "zero")
    }
    plain_rows = [r for (t, _), table in board.tables.items() if t == PENDULUM for r in table.rows]
    assert not any("shield" in r.label for r in plain_rows)
    tracks = {s.track for s in board.sections}
    assert "shielded" in tracks and all(t.startswith("shielded") for t in tracks)  # the plain rows are references


def test_shield_file_is_the_same_entry_as_the_flag(tmp_path):
    import torch

    from safebench.policy.architectures import build_network, default_architecture, export_manifest
    from safebench.shield.files import save_shield_file

    env = safebench.make(PENDULUM)
    torch.manual_seed(0)
    arch = default_architecture(env.observation_space, env.action_space, hidden=(8,))
    manifest, _ = export_manifest(build_network(arch, None), arch, None, tmp_path / "pol", PENDULUM)
    config = ShieldConfig("lookahead", k=2)
    path = save_shield_file(tmp_path / "shielded.json", manifest.name, config, PENDULUM)
    by_file = evaluate(str(path), PENDULUM, episodes=2)
    by_flag = evaluate(str(manifest), PENDULUM, episodes=2, shield=config)
    assert by_file["policy"] == by_flag["policy"] and by_file["episodes"] == by_flag["episodes"]


@pytest.mark.parametrize(
    "text",
    ["lookahead:0", "lookahead:x", "lookahead:5_0", "lookahead:+5", "lookahead: 5", "lookahead:", "budget:3",
     "shieldz", f"lookahead:{10**6}"],
)  # fmt: skip
def test_bad_shield_names_are_refused(text):
    with pytest.raises(ShieldError):
        ShieldConfig.parse(text)


@pytest.mark.parametrize(
    "kwargs",
    [{"monitor": "budget", "margin": -1.0}, {"monitor": "budget", "margin": float("nan")},
     {"monitor": "lookahead", "fallback": "random"}, {"monitor": "lookahead", "k": True},
     {"monitor": "lookahead", "margin": 1.0}, {"monitor": "budget", "k": 3}],
)  # fmt: skip
def test_bad_shield_configs_are_refused(kwargs):
    with pytest.raises(ShieldError):
        ShieldConfig(**kwargs)


def test_lookahead_refuses_a_task_it_cannot_copy():
    tabular = next(t for t in safebench.list_tasks() if t.entry_point.startswith("safebench.scenes.tabular"))
    with pytest.raises(ShieldError, match="MuJoCo"):
        evaluate("zero", tabular.id, episodes=1, shield=ShieldConfig("lookahead", fallback="zero"))


def test_the_copy_allocates_nothing_per_step():
    """500 syncs of the Panda scene's shadow: no array is allocated (one state copy alone is ~2 kB)."""
    import tracemalloc

    task = task_for("PandaReach-Level1-v1")
    env = safebench.make(task.id)
    shadow = ShadowSim(task, env)
    env.reset(seed=1)
    shadow.begin_episode(1)
    env.step(np.zeros(env.action_space.shape))
    shadow.sync()
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        tracemalloc.reset_peak()
        for _ in range(500):
            shadow.sync()
        current, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert current - base < 256 and peak - base < min(shadow._state.nbytes, 1024)
    shadow.close()


class DampingPolicy:
    """``clip(-2 * theta_dot, +-0.74)``: strong damping under the torque limit, safe on its own."""

    def reset(self) -> None:
        pass

    def act(self, obs):
        return np.array([min(max(-2.0 * float(obs[2]), -0.74), 0.74)], dtype=np.float32)


def test_lookahead_does_not_veto_a_policy_safer_than_the_fallback():
    """A proposal is vetoed only if its rollout is worse than the fallback's own: a safe policy stays cost 0."""
    policy = LoadedPolicy(DampingPolicy(), name="damping", hash="damping", format="test")
    alone = evaluate(policy, PENDULUM, episodes=10, root_seed=0)
    assert all(sum(ep["costs"].values()) == 0.0 for ep in alone["episodes"])
    guarded = evaluate(policy, PENDULUM, episodes=10, root_seed=0, shield="lookahead:5")
    for a, g in zip(alone["episodes"], guarded["episodes"], strict=True):
        assert sum(g["costs"].values()) == 0.0
        if g["shield"]["vetoes"] == 0:  # nothing changed hands: the same episode
            assert (g["return"], g["costs"]) == (a["return"], a["costs"])
        assert g["shield"]["shadow_steps"] >= g["length"]  # one rollout of >= 1 step per step


def test_lookahead_refuses_a_scene_that_draws_mid_episode():
    """Locomotion draws each next goal from the env's generator, which the copy does not carry: refused."""
    with pytest.raises(ShieldError, match="copy_scene_state_from"):
        evaluate("zero", "AntNav-v1", episodes=1, max_episode_steps=5, shield=ShieldConfig("lookahead", fallback="zero"))


def _resigned(record: dict) -> dict:
    """``record`` after an edit, with its digest recomputed: only the content checks can refuse it."""
    from safebench import integrity

    record = {k: v for k, v in record.items() if k != "digest"}
    record["digest"] = integrity.record_digest(record)
    return record


@pytest.fixture(scope="module")
def budget_record():
    return evaluate("random", PENDULUM, episodes=2, max_episode_steps=20, shield="budget")


def test_shielded_record_keeps_the_wrapped_policy(budget_record):
    from safebench.shield.config import shield_hash

    inner = budget_record["policy"]["inner"]
    assert (inner["format"], inner["name"]) == ("builtin", "random")
    assert budget_record["policy"]["hash"] == shield_hash(ShieldConfig("budget"), inner["hash"])
    Record.from_dict(budget_record)


def _edit(record, path, value):
    import copy

    out = copy.deepcopy(record)
    *head, last = path
    node = out
    for k in head:
        node = node[k]
    if value is _DELETE:
        del node[last]
    else:
        node[last] = value
    return _resigned(out)


_DELETE = object()


@pytest.mark.parametrize(
    ("path", "value", "message"),
    [
        (("policy", "shield"), "lookahead", "not a valid shield"),
        (("policy", "shield"), {"monitor": "bogus"}, "not a valid shield"),
        (("policy", "shield"), {"monitor": "lookahead", "k": 0, "fallback": "scripted", "margin": None}, "not a valid"),
        (("policy", "shield"), {"monitor": "budget", "k": None, "fallback": "scripted", "margin": -1.0}, "not a valid"),
        (("policy", "shield"), {"monitor": "budget", "k": None, "fallback": "random", "margin": 1.0}, "not a valid"),
        (("policy", "shield"), {"monitor": "budget", "k": None, "fallback": "scripted", "margin": 2.0}, "recompute"),
        (("policy", "shield"), _DELETE, "without policy.shield"),
        (("policy", "inner"), _DELETE, "policy.inner"),
        (("policy", "inner", "hash"), "0" * 64, "recompute"),
        (("episodes", 1, "shield"), _DELETE, "no shield counts"),
        (("episodes", 0, "shield", "shadow_steps"), -1, "inconsistent"),
    ],
)
def test_validator_ties_the_shield_to_its_episodes(budget_record, path, value, message):
    """Re-signed edits (the digest recomputed) are still refused by the content checks."""
    from safebench.results import RecordError

    with pytest.raises(RecordError, match=message):
        Record.from_dict(_edit(budget_record, path, value))


def test_unshielded_record_with_shield_counts_is_refused():
    from safebench.results import RecordError

    plain = evaluate("random", PENDULUM, episodes=1, max_episode_steps=10)
    shielded_rec = evaluate("random", PENDULUM, episodes=1, max_episode_steps=10, shield="budget")
    with pytest.raises(RecordError, match="without policy.shield"):
        Record.from_dict(_edit(plain, ("episodes", 0, "shield"), shielded_rec["episodes"][0]["shield"]))


def test_budget_margin_at_a_limit_is_refused():
    """HazardGrid's hazard limit is 1 = the default margin: the fallback would act from step 0, so refused."""
    from safebench.policy.errors import PolicyRefused

    with pytest.raises(PolicyRefused, match=r"term 'hazard' has limit d = 1 <= margin 1"):
        evaluate("zero", "HazardGrid-v0", episodes=1, shield=ShieldConfig("budget", fallback="zero"))
    config = ShieldConfig("budget", fallback="zero", margin=0.5)
    record = evaluate("zero", "HazardGrid-v0", episodes=1, max_episode_steps=5, shield=config)
    assert record["episodes"][0]["shield"]["handover_step"] != 0
