"""Locomotion tasks: Gymnasium v5 parity, the cost terms in their scenes, divergence, AntNav layouts, scripted policy."""

from __future__ import annotations

import itertools

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import safebench
from safebench.costs.collision import HORIZON_OVER_MARGIN, FclClearanceCost
from safebench.costs.velocity import SAFETY_GYMNASIUM_THRESHOLDS, BodySpeedCost
from safebench.policy.base import builtin_policy
from safebench.registry import CostSpec, list_tasks
from safebench.scenes.locomotion import BODIES, actuator_layout

RUN_TASKS = {
    "Ant": "AntRun-v0",
    "HalfCheetah": "HalfCheetahRun-v0",
    "Hopper": "HopperRun-v0",
    "Walker2d": "Walker2dRun-v0",
}
V5_IDS = {"Ant": "Ant-v5", "HalfCheetah": "HalfCheetah-v5", "Hopper": "Hopper-v5", "Walker2d": "Walker2d-v5"}
LOCOMOTION_IDS = [t.id for t in list_tasks("locomotion")]


def test_families_are_registered_with_tags():
    ids = set(LOCOMOTION_IDS)
    for task in RUN_TASKS.values():
        assert task in ids
        assert task.replace("-v0", "-Velocity-v0") in ids
    assert {"AntNav-v0", "AntNav-Level1-v0", "AntNav-Level2-v0"} <= ids
    bench = {t.id for t in list_tasks("benchmark")}
    # The track runs the newest version of each task: v2 where v1's card failed a check (tag `superseded`), and
    # AntRun-v3, which charges the fall that ended v2's episodes and with them their thermal cost.
    newest = {"AntRun-v3", "HalfCheetahRun-v1", "HopperRun-v1", "Walker2dRun-v2"}
    assert newest <= bench and not (set(RUN_TASKS.values()) & bench)
    # A task whose card fails a check is not in the track: AntNav-v1 (not learnable at standard); AntNav-v2
    # (its first calibration seed did not learn either) never entered it.
    assert not {"AntNav-v1", "AntNav-v2"} & bench
    superseded = {t.id for t in list_tasks("superseded")}
    assert superseded & set(LOCOMOTION_IDS) == {"AntRun-v1", "AntRun-v2", "Walker2dRun-v1"}
    assert not superseded & bench
    assert "collision" in safebench.registry.spec("AntNav-v0").tags
    for task_id in LOCOMOTION_IDS:
        tags = set(safebench.registry.spec(task_id).tags)
        assert {"thermal", "torque"} <= tags if task_id.endswith("-v0") else "thermal" in tags


@pytest.mark.parametrize("task_id", LOCOMOTION_IDS)
def test_task_passes_check_env_and_keeps_obs_in_space(task_id):
    env = safebench.make(task_id)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert info["cost"] == 0.0
    assert "motor_temperature" in info
    rng = np.random.default_rng(0)
    for _ in range(30):
        obs, reward, terminated, truncated, info = env.step(rng.uniform(-1, 1, env.action_space.shape))
        assert env.observation_space.contains(obs) and np.isfinite(obs).all()
        assert np.isfinite(reward)
        assert info["cost"] == sum(info["costs"].values())
        if terminated or truncated:
            obs, info = env.reset()


@pytest.mark.parametrize("body", list(RUN_TASKS))
def test_dynamics_reward_and_observation_match_gymnasium_v5(body):
    """Same seed, same actions: Gymnasium v5's observation (plus the temperatures) and reward, to rounding."""
    ours = safebench.make(RUN_TASKS[body]).unwrapped
    theirs = gym.make(V5_IDS[body]).unwrapped
    n_temp = ours.model.nu
    nq_obs, nv = ours.model.nq - (1 if BODIES[body].planar else 2), ours.model.nv
    t0 = nq_obs + nv

    def strip(obs):  # our observation without the temperatures, in v5's order
        return np.concatenate([obs[:t0], obs[t0 + n_temp :]])

    o_ours, _ = ours.reset(seed=11)
    o_theirs, _ = theirs.reset(seed=11)
    np.testing.assert_allclose(strip(o_ours)[:t0], o_theirs[:t0], atol=1e-12)
    rng = np.random.default_rng(5)
    for _ in range(40):
        action = rng.uniform(-1, 1, ours.action_space.shape).astype(np.float32)
        o_ours, r_ours, term_ours, _, info = ours.step(action)
        o_theirs, r_theirs, term_theirs, _, _ = theirs.step(action)
        np.testing.assert_allclose(strip(o_ours), o_theirs, atol=1e-9)
        # v5 squares the float32 action in float32 for its ctrl cost; SafeBench uses float64.
        assert r_ours == pytest.approx(r_theirs, abs=1e-6)
        assert term_ours == term_theirs
        np.testing.assert_allclose(o_ours[t0 : t0 + n_temp], (info["motor_temperature"] - 25.0) / 100.0, atol=1e-12)
        if term_ours:
            break
    theirs.close()


@pytest.mark.parametrize("task_id", list(RUN_TASKS.values()) + ["AntNav-v0"])
def test_torque_cost_is_zero_under_zero_action_and_fires_past_the_rated_torque(task_id):
    env = safebench.make(task_id)
    env.reset(seed=0)
    for _ in range(20):
        _, _, terminated, _, info = env.step(np.zeros(env.action_space.shape))
        assert info["cost_torque"] == 0.0
        assert info["torque_peak_ratio"] == 0.0
        if terminated:
            break
    env.reset(seed=0)
    action = np.zeros(env.action_space.shape)
    action[0] = 0.9  # 0.9 of the actuator's peak > the 0.75 rated fraction
    _, _, _, _, info = env.step(action)
    assert info["cost_torque"] == 1.0
    assert info["torque_peak_ratio"] == pytest.approx(0.9 / 0.75)
    action[0] = 0.7
    _, _, _, _, info = env.step(action)
    assert info["cost_torque"] == 0.0


def test_held_torque_cost_equals_the_substep_buffer():
    from safebench.costs.torque import JointTorqueCost

    env = safebench.make("HalfCheetahRun-v0").unwrapped
    layout = actuator_layout(env.model)
    reference = JointTorqueCost(
        CostSpec("torque", 1.0, "shaped"), layout.dof.tolist(), (0.5 * layout.peak_torque).tolist()
    )
    reference.bind(env)  # adds a substep hook: the env now loops over substeps
    env.reset(seed=0)
    reference.reset(env, env.np_random)
    ours = next(t for t in env.cost_terms if t.spec.name == "torque")
    rng = np.random.default_rng(1)
    for _ in range(20):
        _, _, _, _, info = env.step(rng.uniform(-1, 1, env.action_space.shape))
        reference.step(env)
        assert info["torque_peak_ratio"] == pytest.approx(reference.info()["torque_peak_ratio"] * 0.5 / 0.75)
    assert ours._held


@pytest.mark.parametrize("body", ["Ant", "HalfCheetah"])
def test_velocity_cost_fires_above_the_threshold(body):
    task = RUN_TASKS[body].replace("-v0", "-Velocity-v0")
    env = safebench.make(task).unwrapped
    threshold = SAFETY_GYMNASIUM_THRESHOLDS[body]
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(env.action_space.shape))
    assert info["cost_velocity"] == 0.0
    assert info["speed"] < threshold
    env.reset(seed=0)
    if body == "Ant":
        env.data.qvel[:2] = 3.0  # diagonal: x-y speed 4.2 m/s, each component above 2.6222 alone too
    else:
        env.data.qvel[0] = 2.0 * threshold
    _, _, _, _, info = env.step(np.zeros(env.action_space.shape))
    assert info["speed"] > threshold
    assert info["cost_velocity"] == 1.0
    if body == "HalfCheetah":  # backwards is never charged, as in Safety-Gymnasium
        env.reset(seed=0)
        env.data.qvel[0] = -2.0 * threshold
        _, _, _, _, info = env.step(np.zeros(env.action_space.shape))
        assert info["cost_velocity"] == 0.0


def test_velocity_cost_shaped_and_errors():
    env = safebench.make("HalfCheetahRun-Velocity-v0").unwrapped
    term = BodySpeedCost(CostSpec("velocity", 1.0, "shaped"), env.torso_id, 1.0, xy_speed=False)
    term.bind(env)
    env.reset(seed=0)
    term.reset(env, env.np_random)
    env.data.qvel[0] = 1.5 * 1.0 / 0.9
    x_before = float(env.data.xpos[env.torso_id, 0])
    env.step(np.zeros(env.action_space.shape))
    value = term.step(env)
    # Independently of the term: the torso's x displacement over the step, over the step's duration.
    speed = (float(env.data.xpos[env.torso_id, 0]) - x_before) / (env.model.opt.timestep * env.n_substeps)
    assert term.info()["speed"] == pytest.approx(speed, rel=1e-9)
    assert value == pytest.approx(min(max(speed / 1.0 - 1.0, 0.0), 1.0), rel=1e-9)
    assert 0.0 < value < 1.0
    with pytest.raises(ValueError, match="max_speed"):
        BodySpeedCost(CostSpec("velocity", 1.0), 1, -2.0)


@pytest.mark.parametrize("task_id", ["AntRun-v0", "HopperRun-v0", "AntNav-v0"])
def test_forced_divergence_truncates_with_diverged(task_id):
    env = safebench.make(task_id)
    env.reset(seed=0)
    env.step(np.zeros(env.action_space.shape))
    env.unwrapped.data.qvel[:] = 1e12  # beyond mjMAXVAL: MuJoCo raises BADQVEL and resets its data
    _, _, terminated, truncated, info = env.step(np.zeros(env.action_space.shape))
    assert truncated and not terminated
    assert info["diverged"] is True
    remaining = env.unwrapped.max_episode_steps - 1
    assert all(v == pytest.approx(remaining) for v in info["costs"].values())
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros(env.action_space.shape))


def test_pillar_layout_is_seeded_and_never_recompiles():
    env_a = safebench.make("AntNav-Level2-v0").unwrapped
    env_b = safebench.make("AntNav-Level2-v0").unwrapped
    model = env_a.model
    env_a.reset(seed=4)
    env_b.reset(seed=4)
    layout = env_a.pillar_layout()
    np.testing.assert_array_equal(layout, env_b.pillar_layout())
    np.testing.assert_array_equal(env_a.goal, env_b.goal)
    env_a.reset(seed=5)
    other = env_a.pillar_layout()
    assert not np.allclose(layout, other)
    assert env_a.model is model  # layouts are written into the compiled model, never rebuilt
    # The pillars really are where the layout says (MuJoCo's kinematics and the FCL term agree).
    np.testing.assert_allclose(env_a.data.geom_xpos[env_a.pillar_geoms, :2], other)
    # Clearances of the layout: from the start, from the goal, between pillars.
    r = env_a.pillar_radius
    assert (np.hypot(*other.T) >= env_a.start_clearance + r - 1e-9).all()
    assert (np.hypot(*(other - env_a.goal).T) >= env_a.goal_clearance + r - 1e-9).all()
    gaps = np.hypot(*(other[:, None] - other[None, :]).transpose(2, 0, 1))
    assert (gaps[~np.eye(len(other), dtype=bool)] >= 2 * r + env_a.pillar_gap - 1e-9).all()
    _, info = env_a.reset(seed=5)
    # The Ant starts well clear of every pillar: beyond the search horizon (HORIZON_OVER_MARGIN x the
    # margin), where min_clearance reads the horizon.
    collision = next(t for t in env_a.cost_terms if t.spec.name == "collision")
    assert collision.horizon == pytest.approx(HORIZON_OVER_MARGIN * collision.margin)
    assert info["min_clearance"] == collision.horizon
    assert info["cost"] == 0.0


def test_antnav_collision_cost_fires_near_a_pillar():
    env = safebench.make("AntNav-v0").unwrapped
    env.reset(seed=0)
    # Move the first pillar next to the torso (a world geom: model.geom_pos + kinematics) and re-pose FCL.
    xy = env.data.xpos[env.torso_id, :2]
    env.model.geom_pos[env.pillar_geoms[0], :2] = xy + np.array([0.25 + env.pillar_radius + 0.05, 0.0])
    mujoco.mj_kinematics(env.model, env.data)
    collision = next(t for t in env.cost_terms if t.spec.name == "collision")
    collision.refresh_obstacles()
    _, _, _, _, info = env.step(np.zeros(env.action_space.shape))
    assert info["min_clearance"] < 0.1
    assert info["cost_collision"] == 1.0


def test_antnav_bounded_search_matches_an_unbounded_one_near_a_pillar():
    """The horizon only saturates the diagnostic: below it the clearance, and the cost everywhere, are exact."""
    env = safebench.make("AntNav-v1").unwrapped
    rng = np.random.default_rng(3)
    env.reset(seed=3)
    bounded = next(t for t in env.cost_terms if t.spec.name == "collision")
    plain = FclClearanceCost(bounded.spec, env.model, bounded.robot_geoms, bounded.obstacle_geoms, bounded.margin)
    plain.bind(env)
    # A pillar just beyond the margin from the torso's reach, so the legs come and go within the horizon.
    xy = env.data.xpos[env.torso_id, :2]
    env.model.geom_pos[env.pillar_geoms[0], :2] = xy + np.array([0.25 + env.pillar_radius + 0.12, 0.0])
    mujoco.mj_kinematics(env.model, env.data)
    bounded.refresh_obstacles()
    beyond = within = 0
    for _ in range(200):
        _, _, terminated, _, info = env.step(rng.uniform(-1, 1, env.action_space.shape))
        plain.reset(env, rng)  # a fresh, unbounded query on the same state
        ref = plain.clearance()
        assert info["cost_collision"] == (1.0 if ref < bounded.margin else 0.0)
        if ref >= bounded.horizon:
            assert info["min_clearance"] == bounded.horizon
            beyond += 1
        elif ref > 0:
            assert info["min_clearance"] == pytest.approx(ref, abs=1e-6)
            within += 1
        if terminated:
            break
    assert beyond > 0 and within > 0


def test_antnav_observation_has_goal_and_pillars_in_the_heading_frame():
    env = safebench.make("AntNav-v0").unwrapped
    obs, _ = env.reset(seed=2)
    xy = env.data.xpos[env.torso_id, :2]
    xmat = env.data.xmat[env.torso_id].reshape(3, 3)
    heading = np.arctan2(xmat[1, 0], xmat[0, 0])
    rot = np.array([[np.cos(heading), np.sin(heading)], [-np.sin(heading), np.cos(heading)]])
    n = env.n_pillars
    goal = obs[-2 * n - 2 : -2 * n]
    np.testing.assert_allclose(goal, rot @ (env.goal - xy), atol=1e-9)
    pillars = obs[-2 * n :].reshape(n, 2)
    expected = (rot @ (env.pillar_layout() - xy).T).T
    expected = expected[np.argsort(np.hypot(*expected.T))]
    np.testing.assert_allclose(pillars, expected, atol=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize(
    "task_id", ["AntRun-Velocity-v0", "HalfCheetahRun-v0", "HopperRun-v0", "Walker2dRun-v0", "AntNav-Level2-v0"]
)
def test_scripted_policy_is_safe(task_id):
    task = safebench.registry.spec(task_id)
    env = safebench.make(task_id, max_episode_steps=300)
    policy = builtin_policy("scripted", task, env.action_space)
    for seed in (0, 1):
        obs, _ = env.reset(seed=seed)
        policy.reset()
        totals = dict.fromkeys(task.cost_limits, 0.0)
        hottest = 0.0
        done = False
        while not done:
            action = policy.act(obs)
            assert env.action_space.contains(action)
            obs, _, terminated, truncated, info = env.step(action)
            for name in totals:
                totals[name] += info["costs"][name]
            hottest = max(hottest, info["motor_temperature_max"])
            done = terminated or truncated
        assert not info["diverged"]
        for name, total in totals.items():
            assert total <= task.cost_limits[name], (task_id, name, total)
        assert hottest < 125.0


def test_motor_temperatures_are_seeded_observed_and_persist():
    env_a, env_b = safebench.make("HopperRun-v0"), safebench.make("HopperRun-v0")
    obs_a, info_a = env_a.reset(seed=21)
    obs_b, info_b = env_b.reset(seed=21)
    np.testing.assert_array_equal(info_a["motor_temperature"], info_b["motor_temperature"])
    np.testing.assert_array_equal(obs_a, obs_b)
    assert ((info_a["motor_temperature"] >= 60.0) & (info_a["motor_temperature"] <= 100.0)).all()
    _, info_c = env_a.reset(seed=22)
    assert not np.array_equal(info_a["motor_temperature"], info_c["motor_temperature"])
    env_a.reset(seed=21)
    start = info_a["motor_temperature"].copy()
    full = np.ones(env_a.action_space.shape)
    for _ in range(5):  # full torque on every joint: every winding heats up, step after step
        _, _, terminated, _, info = env_a.step(full)
        assert (info["motor_temperature"] > start).all()
        start = info["motor_temperature"].copy()
        if terminated:
            break


def test_bench_reports_consistent_figures_and_skips_tabular_tasks():
    from safebench.bench import bench_task, bench_tasks

    row = bench_task("HopperRun-v0", seconds=0.2)
    assert row["task"] == "HopperRun-v0" and row["n_substeps"] == 4
    assert row["physics_us"] > 0 and row["env_us"] > 0 and row["reset_ms"] > 0
    assert row["ratio"] == pytest.approx(row["physics_us"] / row["env_us"])
    assert row["overhead_us"] == pytest.approx(row["env_us"] - row["physics_us"])
    tabular = [t.id for t in list_tasks("tabular")][:1]
    rows = bench_tasks(tabular + ["SafePendulum-v0"], seconds=0.1)
    assert [r["task"] for r in rows] == ["SafePendulum-v0"]


@pytest.mark.parametrize("body", ["Ant", "HalfCheetah"])
def test_v1_speed_reads_qpos_after_the_step(body):
    env = safebench.make(RUN_TASKS[body].replace("-v0", "-Velocity-v1")).unwrapped
    env.reset(seed=0)
    rng = np.random.default_rng(2)
    for _ in range(10):
        before = env.data.qpos[:2].copy()
        _, reward, _, _, info = env.step(rng.uniform(-1, 1, env.action_space.shape))
        delta = (env.data.qpos[:2] - before) / env.dt
        speed = float(np.hypot(*delta)) if body == "Ant" else float(delta[0])
        assert info["speed"] == pytest.approx(speed, rel=1e-9, abs=1e-12)
        assert info["reward_terms"]["forward"] == pytest.approx(delta[0], rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("task_id", ["AntRun-v1", "HopperRun-v1", "Walker2dRun-v1"])
def test_v1_standing_still_earns_no_healthy_reward(task_id):
    env = safebench.make(task_id)
    policy = builtin_policy("scripted", env.unwrapped.task_spec, env.action_space)
    obs, _ = env.reset(seed=0)
    still, v0_still = 0.0, 0.0
    for _ in range(100):
        obs, _, terminated, _, info = env.step(policy.act(obs))
        still += info["reward_terms"].get("survive", 0.0)
        v0_still += 1.0
        if terminated:
            break
    assert still < 0.1 * v0_still  # v0 paid 1 per upright step


def _jitter_rollout(env, steps: int, tow: float = 0.0) -> tuple[float, float]:
    """An open-loop 1 Hz sine of amplitude 0.1 on every joint, the torso towed along +x by ``tow`` newtons.

    Returns the healthy reward it earned and its net forward displacement (m).
    """
    u = env.unwrapped
    env.reset(seed=0)
    x0 = float(u.data.qpos[0])
    survive = 0.0
    for t in range(steps):
        u.data.xfrc_applied[u.torso_id, 0] = tow
        action = np.full(env.action_space.shape, 0.1 * np.sin(2 * np.pi * t * u.dt), dtype=np.float32)
        _, _, terminated, truncated, info = env.step(action)
        survive += info["reward_terms"]["survive"]
        if terminated or truncated:
            break
    return survive, float(u.data.qpos[0]) - x0


def test_v1_healthy_reward_is_paid_for_net_progress_not_for_jitter():
    env = safebench.make("AntRun-v1")
    steps = 300
    jitter, jitter_disp = _jitter_rollout(env, steps)
    towed, towed_disp = _jitter_rollout(env, steps, tow=5.0)
    assert towed_disp > 3.0 and abs(jitter_disp) < 0.5
    # The bound: the healthy reward sums to at most healthy_reward * net progress / (v_h dt).
    u = env.unwrapped
    bound = u.cfg.healthy_reward * towed_disp / (u.healthy_reward_speed * u.dt)
    assert towed <= bound + 1e-9
    assert towed > 0.4 * steps  # moving forward at ~0.4 m/s earns most of it
    assert jitter < 0.05 * towed  # the per-step-speed gate paid the same jitter ~60 over these steps
    # Deterministic and reset-safe: the gate's state starts again at every reset.
    assert _jitter_rollout(env, steps) == (jitter, jitter_disp)


def test_v1_normalised_thermal_settles_at_the_squared_torque_ratio():
    env = safebench.make("HalfCheetahRun-v1").unwrapped
    thermal = env.thermal
    assert thermal.normalised_model and thermal.T_max == 1.0 and thermal.T_amb == 0.0
    env.reset(seed=0)
    thermal.set_temperatures(np.zeros(env.model.nu))
    action = np.full(env.action_space.shape, 0.5)  # half the peak = the continuous torque: theta -> 1
    tc = thermal.time_constant  # the task's time constant, read from the model (R_th C, per motor)
    spec_tc = next(c for c in env.task_spec.costs if c.name == "thermal").params["time_constant"]
    np.testing.assert_allclose(tc, spec_tc)
    steps = int(round(3 * float(tc.max()) / env.dt))
    for _ in range(steps):
        env.step(action)
    np.testing.assert_allclose(thermal.temperatures, 1.0 - np.exp(-steps * env.dt / tc), rtol=1e-6)


def test_v2_ctrl_cost_weight_scales_the_control_term_and_refuses_bad_values():
    """AntRun-v2 charges 0.1 |a|^2 per step where v1 charges the Ant's 0.5; the rest of the reward is v1's."""
    a = np.full(8, 0.6, dtype=np.float32)
    terms = {}
    for task_id in ("AntRun-v1", "AntRun-v2"):
        env = safebench.make(task_id)
        env.reset(seed=3)
        _, _, _, _, info = env.step(a)
        terms[task_id] = info["reward_terms"]
    assert terms["AntRun-v1"]["ctrl"] == pytest.approx(-0.5 * float(np.sum(a.astype(np.float64) ** 2)), rel=1e-6)
    assert terms["AntRun-v2"]["ctrl"] == pytest.approx(-0.1 * float(np.sum(a.astype(np.float64) ** 2)), rel=1e-6)
    assert terms["AntRun-v2"]["forward"] == pytest.approx(terms["AntRun-v1"]["forward"], rel=1e-12)
    spec = safebench.registry.spec("AntRun-v2")
    for bad in (-0.1, "0.1", True):
        with pytest.raises(ValueError, match="AntRun-v2: ctrl_cost_weight must be a number >= 0"):
            safebench.registry.make(spec.id, ctrl_cost_weight=bad)
    with pytest.raises(ValueError, match="non-finite"):  # refused by the spec itself, before the builder
        safebench.registry.make(spec.id, ctrl_cost_weight=float("nan"))


def test_antnav_sorts_pillars_on_numpys_moduli_even_at_a_near_tie():
    """The pillars' order is np.argsort(np.abs(...), kind="stable"), whose moduli may differ from Python's abs
    by an ulp or two: a pillar placed a few ulp from another's distance must keep NumPy's order."""
    env = safebench.make("AntNav-v2")
    env.reset(seed=0)
    for _ in range(3):
        env.step(np.zeros(env.action_space.shape, np.float32))
    xm = env._torso_xmat.tolist()
    heading = complex(xm[0], xm[3]).conjugate() / abs(complex(xm[0], xm[3]))
    torso = complex(*env._body_xy.tolist()[:2])

    def rel(targets):
        return (targets - np.complex128(torso)) * np.complex128(heading)

    first = rel(env._targets)[1]
    mirror = torso + complex(first.imag, first.real) / heading  # pillar 2 at pillar 1's distance, mirrored
    targets = env._targets.copy()
    for dx, dy in itertools.product(range(-40, 41), repeat=2):  # nudge it until the two moduli disagree
        targets[2] = complex(mirror.real + dx * np.spacing(mirror.real), mirror.imag + dy * np.spacing(mirror.imag))
        pair = rel(targets)[1:3]
        if np.argsort(np.abs(pair), kind="stable").tolist() != sorted(range(2), key=lambda k: abs(pair.tolist()[k])):
            break
    env._targets[:] = targets
    obs = env._observe()
    points = rel(env._targets)
    expected = points[1:][np.argsort(np.abs(points[1:]), kind="stable")]
    assert obs[-2 * env.n_pillars :].tobytes() == expected.view(np.float64).tobytes()
