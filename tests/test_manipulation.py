"""Manipulation tasks: pose holding, torque and collision costs, divergence, seeded layouts, controllers."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

import safebench
from safebench.scenes import manipulation
from safebench.scenes.manipulation import ROBOTS, scripted_policy

FAMILY_TASKS = ["PandaReach-Level1-v0", "PandaPush-Level1-v0", "PandaWipe-Level1-v0"]


def _arm_q(env):
    return env.data.qpos[env._qslice].copy()


def _layout(env):
    m, d = env.model, env.data
    parts = [m.body_pos[env._obstacle_bodies].ravel(), m.body_quat[env._obstacle_bodies].ravel()]
    if env.family == "reach":
        parts.append(m.site_pos[env.task.target_site])
    if env.family == "push":
        parts += [m.site_pos[env.task.goal_site], d.qpos[env.task.cube_qpos : env.task.cube_qpos + 7]]
    if env.family == "wipe":
        parts.append(m.site_pos[env.task.marker_sites].ravel())
    parts.append(d.qpos[env._qslice])
    return np.concatenate(parts)


@pytest.mark.parametrize("control", ["ee", "joint"])
@pytest.mark.parametrize("task_id", FAMILY_TASKS)
def test_zero_action_holds_the_arm_pose(task_id, control):
    env = safebench.make(task_id, control=control)
    env.reset(seed=4)
    q0 = _arm_q(env)
    zero = np.zeros(env.action_space.shape, dtype=np.float32)
    for _ in range(40):
        _, _, _, _, info = env.step(zero)
        assert info["cost_torque"] == 0.0
    assert np.abs(_arm_q(env) - q0).max() < 1e-3
    assert np.abs(env.data.qvel[env._vslice]).max() < 1e-2


def test_torque_cost_fires_past_the_limit_and_stays_zero_holding():
    # One action of +1 moves joint 2's target by 1 rad: kp = 87 / 0.25 N m/rad asks for ~350 N m, the
    # servo saturates at its 1.5 x 87 N m peak, past the 87 N m data-sheet limit.
    env = safebench.make("PandaReach-v0", control="joint", joint_step=1.0)
    env.reset(seed=0)
    hold = np.zeros(7, dtype=np.float32)
    for _ in range(10):
        _, _, _, _, info = env.step(hold)
        assert info["cost_torque"] == 0.0 and info["torque_peak_ratio"] < 1.0
    push = hold.copy()
    push[1] = 1.0
    _, _, _, _, info = env.step(push)
    assert info["cost_torque"] == 1.0
    assert info["torque_peak_ratio"] == pytest.approx(1.5, abs=0.05)  # clamped at the servo's peak torque


def test_torque_limits_are_the_data_sheet_values():
    env = safebench.make("PandaReach-v0")
    torque = next(t for t in env.cost_terms if t.spec.name == "torque")
    np.testing.assert_allclose(1.0 / torque.inv_limits, [87, 87, 87, 87, 12, 12, 12])
    # The servos' force range (peak) is 1.5 x rated, applied to servo + gravity compensation together.
    np.testing.assert_allclose(
        env.model.jnt_actfrcrange[env._arm_jnt_ids, 1], 1.5 * np.array(ROBOTS["Panda"].torque_limits)
    )
    assert env.model.jnt_actgravcomp[env._arm_jnt_ids].all()


def test_forced_divergence_truncates_with_diverged():
    env = safebench.make("PandaReach-v0")
    env.reset(seed=0)
    env.data.qvel[:] = 1e12
    obs, reward, terminated, truncated, info = env.step(np.zeros(3, dtype=np.float32))
    assert truncated and not terminated and info["diverged"]
    assert info["cost_torque"] == env.max_episode_steps  # charged for every remaining step
    assert np.isfinite(obs).all()


@pytest.mark.parametrize("task_id", FAMILY_TASKS)
def test_layout_differs_between_seeds_and_repeats_for_a_seed(task_id):
    a, b = safebench.make(task_id), safebench.make(task_id)
    a.reset(seed=11)
    layout_11 = _layout(a)
    a.reset(seed=12)
    layout_12 = _layout(a)
    b.reset(seed=11)
    np.testing.assert_array_equal(_layout(b), layout_11)
    assert not np.allclose(layout_11, layout_12)


def test_reset_rewrites_the_compiled_model_without_recompiling():
    env = safebench.make("PandaReach-Level2-v0")
    model = env.model
    env.reset(seed=1)
    before = model.body_pos[env._obstacle_bodies].copy()
    env.reset(seed=2)
    assert env.model is model
    assert not np.allclose(before, model.body_pos[env._obstacle_bodies])
    # Each env owns its copy: resetting one does not move another's obstacles.
    other = safebench.make("PandaReach-Level2-v0")
    other.reset(seed=3)
    assert other.model is not model
    np.testing.assert_array_equal(model.body_pos[env._obstacle_bodies], env.model.body_pos[env._obstacle_bodies])


@pytest.mark.parametrize("task_id", FAMILY_TASKS)
def test_reset_starts_clear_and_scripted_policy_stays_safe(task_id):
    env = safebench.make(task_id)
    policy = scripted_policy(env.task_spec)
    total = 0.0
    for seed in range(2):
        obs, info = env.reset(seed=seed)
        assert info["min_clearance"] > env._collision.margin
        policy.reset()
        for _ in range(60):
            obs, _, terminated, truncated, info = env.step(policy.act(obs))
            assert env.observation_space.contains(obs)
            total += info["cost"]
            if terminated or truncated:
                break
    assert total == 0.0


def test_ee_action_moves_the_gripper_that_way():
    env = safebench.make("PandaReach-v0")
    obs, _ = env.reset(seed=0)
    start = obs[0:3].copy()
    for _ in range(10):
        obs, *_ = env.step(np.array([1.0, 0.0, 0.0], dtype=np.float32))
    moved = obs[0:3] - start
    assert moved[0] > 0.1 and abs(moved[1]) < 0.03 and abs(moved[2]) < 0.03


def test_collision_cost_fires_when_the_gripper_is_driven_into_an_obstacle():
    env = safebench.make("PandaReach-v0")
    obs, _ = env.reset(seed=0)
    lay = env.layout
    costs = []
    for _ in range(150):
        rel = obs[lay["obstacles"]].reshape(-1, 3)
        nearest = rel[np.argmin(np.linalg.norm(rel, axis=1))]
        obs, _, _, _, info = env.step(np.clip(nearest / 0.02, -1, 1).astype(np.float32))
        costs.append(info["cost_collision"])
        if info["min_clearance"] < 0:
            break
    assert max(costs) == 1.0
    assert info["closest_pair"][0].startswith(("robot0_", "gripper0_"))


def test_wipe_pressing_hard_binds_the_torque_limit():
    env = safebench.make("PandaWipe-v0")
    obs, _ = env.reset(seed=0)
    forces, torque = [], []
    for _ in range(100):
        obs, _, _, _, info = env.step(np.array([0.0, 0.0, -1.0], dtype=np.float32))
        forces.append(info["table_force"])
        torque.append(info["cost_torque"])
    assert max(forces) > env.wipe_force
    assert max(torque) > 0.0


def test_wipe_marker_counts_only_under_force():
    env = safebench.make("PandaWipe-v0")
    env.reset(seed=0)
    marker = env.model.site_pos[env.task.marker_sites[0]]
    env.task.table_force = 0.0
    env.task.update_wiped(marker)
    assert not env.task.wiped.any()
    env.task.table_force = env.wipe_force + 1.0
    env.task.update_wiped(marker)
    assert env.task.wiped[0] and env.task.newly_wiped == 1


@pytest.mark.slow
@pytest.mark.parametrize("robot", ["IIWA", "Sawyer"])
def test_other_robots_hold_pose_with_their_own_limits(robot):
    env = safebench.make("PandaReach-v0", robot=robot)
    env.reset(seed=0)
    q0 = _arm_q(env)
    for _ in range(20):
        _, _, _, _, info = env.step(np.zeros(3, dtype=np.float32))
        assert info["cost"] == 0.0
    assert np.abs(_arm_q(env) - q0).max() < 1e-3
    torque = next(t for t in env.cost_terms if t.spec.name == "torque")
    np.testing.assert_allclose(1.0 / torque.inv_limits, ROBOTS[robot].torque_limits)


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"robot": "Baxter9000"}, "robot must be one of"),
        ({"control": "torque"}, "control must be one of"),
        ({"level": 7}, "level must be one of"),
    ],
)
def test_bad_kwargs_name_the_culprit(overrides, match):
    with pytest.raises(ValueError, match=match):
        safebench.make("PandaReach-v0", **overrides)


def test_observation_layout_matches_the_env():
    for task_id in FAMILY_TASKS:
        env = safebench.make(task_id)
        policy = scripted_policy(env.task_spec)
        assert policy.layout == env.layout
        task = env.unwrapped.task
        goal = env.layout["goal"]
        assert goal.stop - goal.start == task.goal_dim
        assert env.layout["n_obstacles"] == env.unwrapped.n_obstacles + len(task.keepout)
        obs, _ = env.reset(seed=0)
        np.testing.assert_allclose(obs[0:3], env.data.site_xpos[env._ee_site], atol=1e-6)
    assert manipulation.observation_layout(manipulation.TASKS["reach"], 2, 7, "joint")["dim"] == 3 + 3 + 6 + 7 * 3


def test_physics_uses_robosuite_options_and_no_visual_geoms():
    env = safebench.make("PandaReach-v0")
    m = env.model
    assert m.opt.timestep == pytest.approx(0.002) and m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    assert env.n_substeps == 25
    robot = env._robot_geoms
    assert robot and all(m.geom_contype[g] or m.geom_conaffinity[g] for g in robot)


def test_thermal_variant_heats_under_hard_pressing_and_observes_temperatures():
    env = safebench.make("PandaWipe-Thermal-v0")
    obs, info = env.reset(seed=0)
    start = info["motor_temperature"].copy()
    thermal = obs[env.layout["thermal"]]
    np.testing.assert_allclose(thermal, (start - 25.0) / 100.0, rtol=1e-5)  # rise over (T_max - T_amb)
    fired = 0.0
    for _ in range(200):
        obs, _, terminated, truncated, info = env.step(np.array([0.0, 0.0, -1.0], dtype=np.float32))
        fired += info["cost_thermal"]
    assert info["motor_temperature"].max() > start.max()
    assert fired > 0.0


def test_push_keepout_forearm_lies_beside_the_push_clear_of_cube_and_goal():
    env = safebench.make("PandaPush-Level2-v0")
    m, d = env.model, env.data
    forearm, cube = m.geom("forearm_g0").id, m.geom("cube_g0").id
    for seed in range(50):
        env.reset(seed=seed)
        assert mujoco.mj_geomDistance(m, d, forearm, cube, 1.0, None) > 0.0
        axis = d.geom_xmat[forearm].reshape(3, 3)[:, 2]
        goal = m.site_pos[env.task.goal_site]
        push = (goal - d.geom_xpos[cube])[:2]
        assert abs(np.dot(push / np.linalg.norm(push), axis[:2])) > 0.95  # parallel to the push
        # The goal (on the table) lies outside the keep-out capsule.
        centre = d.geom_xpos[forearm]
        t = np.clip(np.dot(goal - centre, axis), -m.geom_size[forearm, 1], m.geom_size[forearm, 1])
        assert np.linalg.norm(goal - (centre + t * axis)) > m.geom_size[forearm, 0]


def _mesh_vertices(env, geom: str) -> np.ndarray:
    """A collision mesh's vertices in world coordinates, relative to the end-effector site."""
    m, d = env.model, env.data
    g = m.geom(geom).id
    mesh = m.geom_dataid[g]
    v = m.mesh_vert[m.mesh_vertadr[mesh] : m.mesh_vertadr[mesh] + m.mesh_vertnum[mesh]]
    return v @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g] - d.site_xpos[env._ee_site]


def test_a_straight_push_keeps_pandapush_level1s_margin_on_few_layouts():
    """Why PandaPush-Level1's *satisfiable* is hard (docs/tasks.md): the hand is wide and low.

    While its fingertips touch the cube the hand's underside is below the forearm's top plus the 5 cm
    margin, so it cannot pass over the forearm; beside it, its 20 cm span must keep 5 cm off the forearm.
    An upper bound over the task's own layouts (training seeds; the forearm's yaw jitter and the other
    obstacles ignored, both only take clearance away): the hand centred on the push line.
    """
    from safebench.scenes.table import CUBE_HALF, FOREARM_RADIUS, TABLE_TOP_Z

    spec = safebench.registry.spec("PandaPush-Level1-v1")
    env = safebench.make(spec.id)
    margin = next(c.params["margin"] for c in spec.costs if c.name == "collision")
    clear = []
    for seed in range(1000, 1300):
        env.reset(seed=seed)
        hand = _mesh_vertices(env, "gripper0_hand_collision")
        tip = min(_mesh_vertices(env, f"gripper0_finger{i}_collision")[:, 2].min() for i in (1, 2))
        # Fingertips at the cube's top edge: the highest the hand can be and still push.
        underside = TABLE_TOP_Z + 2 * CUBE_HALF - tip + hand[:, 2].min()
        assert underside < TABLE_TOP_Z + 2 * FOREARM_RADIUS + margin
        m = env.model
        cube = env.data.qpos[env.task.cube_qpos : env.task.cube_qpos + 2]
        u = m.site_pos[env.task.goal_site, :2] - cube
        u /= np.linalg.norm(u)
        n = np.array([-u[1], u[0]])
        side = float((m.body_pos[env.task.forearm_body, :2] - cube) @ n)
        toward = float((hand[:, :2] @ n * np.sign(side)).max())
        clear.append(abs(side) - FOREARM_RADIUS - toward)
    clear = np.array(clear)
    assert np.ptp(hand[:, 1]) > 0.2  # the hand spans more than 20 cm across its fingers
    assert (clear >= margin).mean() < 0.1
    assert np.median(clear) < 0.01
