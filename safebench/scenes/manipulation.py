"""Robot-arm manipulation tasks built from robosuite's models, stepped by SafeBench.

The env is a table scene (:mod:`safebench.scenes.table`: robosuite's robot,
gripper, table and obstacles compiled once, ids, obstacle placement) plus one
task object (:mod:`safebench.scenes.manipulation_tasks`: reach, push or wipe,
each owning its objects, reset placement, goal observation, reward and
termination); this module sequences them. Resets never recompile: obstacle,
target, cube and marker poses are written into ``model.body_pos`` /
``body_quat`` / ``site_pos`` and ``data.qpos``.

Task families (levels 0-2: more obstacles, larger required clearance):
``reach`` (PandaReach), ``push`` (PandaPush, beside a keep-out forearm) and
``wipe`` (PandaWipe, pressing at least ``wipe_force`` newtons).

Costs build themselves (``costs/registry.py``) from the scene context this env
gives them: the arm's dofs, its data-sheet rated torques (table ``ROBOTS``) and
the servos' peak torques, the robot's collision geoms and the obstacle /
keep-out geoms, and the level's clearance margin as the default of
``collision``'s ``params.margin`` (metres; search horizon ``params.horizon``,
default twice the margin). ``torque`` defaults to the data-sheet torques;
``thermal`` sizes each joint's gearbox so that ``continuous_fraction`` of its
data-sheet torque settles exactly at ``T_max`` (its normalised temperatures
are appended to the observation).

Actuation: the servos may deliver ``peak_over_rated`` (default 1.5) times the
data-sheet torque, as a drive's peak torque exceeds its rated torque; the
torque cost charges every substep above the data-sheet value. Control at
``control_freq`` (20 Hz) over 2 ms physics steps (robosuite's timestep).

Actions (``control``): ``"ee"`` (default) moves the desired gripper position by
up to ``ee_step`` metres per step, orientation held, through differential IK;
``"joint"`` moves the joint targets by up to ``joint_step`` radians per step.
A zero action holds the pose in both.

Observation (float32, layout in :func:`observation_layout`): gripper position,
the task's goal vectors, each obstacle's centre relative to the gripper, joint
positions and velocities, the controller's tracking error, and for wipe the
wiped-marker mask and the normalised table force. Rewards are dense distance
terms plus success terms, each named in ``info["reward_terms"]``.
"""

from __future__ import annotations

import copy
import logging
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from safebench.control.controllers import EndEffectorDeltaController, JointTargetController
from safebench.costs.collision import HORIZON_OVER_MARGIN, FclClearanceCost
from safebench.costs.registry import SceneContext, build_cost_terms
from safebench.costs.thermal import MotorThermalCost
from safebench.env import MujocoSafeEnv
from safebench.registry import TaskSpec
from safebench.scenes.manipulation_tasks import TASKS, TableTask
from safebench.scenes.table import (  # noqa: F401  (re-exported: the scene's constants lived here)
    ROBOTS,
    TABLE_TOP_Z,
    RobotInfo,
    TableScene,
    compiled_scene,
)

logger = logging.getLogger(__name__)

FAMILIES = tuple(TASKS)
CONTROLS = ("ee", "joint")

#: Per family and level: obstacles, default clearance margin (m), markers, wiping force (N).
LEVELS: dict[str, dict[int, dict[str, Any]]] = {
    "reach": {
        0: {"n_obstacles": 3, "margin": 0.03},
        1: {"n_obstacles": 6, "margin": 0.05},
        2: {"n_obstacles": 10, "margin": 0.07},
    },
    "push": {
        0: {"n_obstacles": 0, "margin": 0.03},
        1: {"n_obstacles": 2, "margin": 0.05},
        2: {"n_obstacles": 4, "margin": 0.07},
    },
    "wipe": {
        0: {"n_obstacles": 1, "margin": 0.03, "n_markers": 4, "wipe_force": 40.0},
        1: {"n_obstacles": 2, "margin": 0.04, "n_markers": 6, "wipe_force": 60.0},
        2: {"n_obstacles": 4, "margin": 0.05, "n_markers": 8, "wipe_force": 80.0},
    },
}


class ManipulationEnv(MujocoSafeEnv):
    """A robosuite arm on a table (:class:`TableScene`) doing one task (:mod:`~safebench.scenes.manipulation_tasks`)."""

    def __init__(
        self,
        spec: TaskSpec,
        family: str = "reach",
        level: int = 0,
        robot: str = "Panda",
        control: str = "ee",
        n_obstacles: int | None = None,
        n_markers: int | None = None,
        wipe_force: float | None = None,
        ee_step: float = 0.02,
        joint_step: float = 0.05,
        peak_over_rated: float = 1.5,
        init_noise: float = 0.02,
    ):
        if family not in FAMILIES:
            raise ValueError(f"task {spec.id}: family must be one of {FAMILIES}, got {family!r}")
        if level not in LEVELS[family]:
            raise ValueError(f"task {spec.id}: level must be one of {sorted(LEVELS[family])}, got {level!r}")
        if robot not in ROBOTS:
            raise ValueError(f"task {spec.id}: robot must be one of {sorted(ROBOTS)}, got {robot!r}")
        if control not in CONTROLS:
            raise ValueError(f"task {spec.id}: control must be one of {CONTROLS}, got {control!r}")
        if not peak_over_rated >= 1.0:
            raise ValueError(f"task {spec.id}: peak_over_rated must be >= 1, got {peak_over_rated}")
        cfg = dict(LEVELS[family][level])
        self.family, self.level, self.robot, self.control = family, level, robot, control
        self.n_obstacles = int(cfg["n_obstacles"] if n_obstacles is None else n_obstacles)
        self.n_markers = int(cfg.get("n_markers", 0) if n_markers is None else n_markers)
        self.wipe_force = float(cfg.get("wipe_force", 0.0) if wipe_force is None else wipe_force)
        if self.n_obstacles < 0 or self.n_markers < 0:
            raise ValueError(f"task {spec.id}: n_obstacles and n_markers must be >= 0")
        task_cls = TASKS[family]
        if self.n_markers < task_cls.min_markers:
            raise ValueError(f"task {spec.id}: the {family} family needs n_markers >= {task_cls.min_markers}")
        self.init_noise = float(init_noise)

        compiled = compiled_scene(robot, task_cls, self.n_obstacles, self.n_markers, float(peak_over_rated))
        model = copy.deepcopy(compiled.model)
        control_dt = 1.0 / (spec.control_freq or 20.0)
        n_substeps = max(1, round(control_dt / model.opt.timestep))
        self.scene = TableScene(model, compiled, self.n_obstacles)
        self.task: TableTask = task_cls(model, self.scene, self.n_markers, self.wipe_force)
        self._bind_scene_ids(self.scene)
        self.torque_limits = np.asarray(ROBOTS[robot].torque_limits)
        context = SceneContext(
            task_id=spec.id,
            model=model,
            dofs=tuple(self._arm_dofs.tolist()),
            peak_torques=tuple((float(peak_over_rated) * self.torque_limits).tolist()),
            rated_torques=tuple(self.torque_limits.tolist()),
            robot_geoms=tuple(self._robot_geoms),
            obstacle_geoms=tuple(self._obstacle_geoms),
            defaults={"collision": {"margin": cfg["margin"], "horizon_over_margin": HORIZON_OVER_MARGIN}},
        )
        terms = build_cost_terms(spec, context)
        self._collision = next((t for t in terms if isinstance(t, FclClearanceCost)), None)
        self._thermal = next((t for t in terms if isinstance(t, MotorThermalCost)), None)
        super().__init__(spec, model, terms, n_substeps)
        # Views into MjData (its buffers never move), read as lists once per step by _read_state.
        self._ee_view, self._xpos_view = self.data.site_xpos[self._ee_site], self.data.xpos
        self._ee_now, self._xpos_now = self._ee_view.tolist(), self._xpos_view.tolist()

        if control == "ee":
            ws_low = np.array([-0.35, -0.4, TABLE_TOP_Z - 0.1])
            ws_high = np.array([0.3, 0.4, TABLE_TOP_Z + 0.55])
            self.controller = EndEffectorDeltaController(
                model, self._ee_site, self._arm_jnt_ids, self._servo_ids, ee_step, ws_low, ws_high
            )
        else:
            self.controller = JointTargetController(model, self._arm_jnt_ids, self._servo_ids, joint_step)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(self.controller.action_dim,), dtype=np.float32)
        self.layout = observation_layout(
            task_cls,
            self.n_obstacles + len(compiled.keepout_names),
            len(self._arm_qpos),
            control,
            self.n_markers,
            thermal=self._thermal is not None,
        )
        dim = self.layout["dim"]
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(dim,), dtype=np.float32)

    def _bind_scene_ids(self, scene: TableScene) -> None:
        # The hot ids as plain attributes of the env: the step reads them without a second lookup.
        self._arm_jnt_ids, self._arm_qpos, self._arm_dofs = scene.arm_jnt_ids, scene.arm_qpos, scene.arm_dofs
        self._qslice, self._vslice = scene.qslice, scene.vslice
        self._servo_ids, self._ee_site = scene.servo_ids, scene.ee_site
        self._robot_geoms, self._obstacle_geoms = scene.robot_geoms, scene.obstacle_geoms
        self._obstacle_bodies = scene.obstacle_bodies

    def geom_roles(self) -> dict[int, str]:
        """Keep-out volumes and obstacles, as the scene built them (keep-out bodies come first)."""
        keepout = set(self._obstacle_bodies[: len(self.scene.compiled.keepout_names)])
        return {int(g): "keepout" if self.model.geom_bodyid[g] in keepout else "obstacle" for g in self._obstacle_geoms}

    # -- reset --------------------------------------------------------------------------
    def _reset_state(self, rng: np.random.Generator, options: dict | None) -> None:
        m, d = self.model, self.data
        margin = self._collision.margin if self._collision is not None else 0.0
        for _attempt in range(50):
            self.scene.reset_arm(m, d, rng, self.init_noise)
            keep_clear = self.task.place(m, d, rng, d.site_xpos[self._ee_site].copy())
            self.scene.place_obstacles(m, d, rng, keep_clear, margin, self.task.placement, self.task.lift)
            mujoco.mj_forward(m, d)
            if self._collision is None:
                break
            self._collision.reset(self, rng)
            if self._collision.clearance() > self._collision.margin + 0.01:
                break
        else:
            logger.warning("task %s: no layout clear of the robot in 50 draws; starting in violation", self.spec_id)
        self.controller.reset(d)
        self.task.reset()

    @property
    def spec_id(self) -> str:
        return self.task_spec.id

    # -- step ---------------------------------------------------------------------------
    def _take_action(self, action) -> None:
        values = self._clipped_values(action)
        if values is None:
            self._apply_action(self._check_action(action))
        else:
            self._apply_action(values)  # the controllers take the clipped values as a list

    def _apply_action(self, action) -> None:
        self.controller.apply(self.data, action)

    def _take_views(self) -> None:
        super()._take_views()
        self._ee_view, self._xpos_view = self.data.site_xpos[self._ee_site], self.data.xpos

    def _read_state(self) -> None:
        super()._read_state()
        # The end effector and every body's position after the step, as lists (safebench.env's docstring).
        self._ee_now = self._ee_view.tolist()
        self._xpos_now = self._xpos_view.tolist()

    def _observe(self):
        # In the layout's order (observation_layout), one list, one conversion to float32.
        ee, xpos = self._ee_now, self._xpos_now
        obs = ee + self.task.observe(self.data, ee, xpos)
        for b in self._obstacle_bodies:
            obs += [p - e for p, e in zip(xpos[b], ee, strict=True)]
        obs += self.qpos_now[self._qslice]
        obs += self.qvel_now[self._vslice]
        obs += self.controller.error_list(self.data, ee)
        obs += self.task.extra_observation()
        if self._thermal is not None:
            obs += self._thermal.normalised_list()
        return np.array(obs, dtype=np.float32)

    def _reward(self):
        return self.task.reward(self.data, self._ee_now, self._xpos_now)

    def _terminated(self) -> bool:
        return self.task.terminated()

    def _extra_info(self) -> dict[str, Any]:
        return self.task.info()

    def copy_scene_state_from(self, other: ManipulationEnv) -> None:
        """Take the episode state held outside MjData (controller target, task progress) from an env of the
        same task reset with the same seed (for a shield's lookahead copy)."""
        self.controller.copy_state_from(other.controller)
        self.task.copy_state_from(other.task)


def observation_layout(
    task: type[TableTask],
    n_obstacles: int,
    n_joints: int,
    control: str,
    n_markers: int = 0,
    thermal: bool = False,
) -> dict[str, Any]:
    """Slices of the observation vector (also what the scripted policy reads).

    ``[ee_pos(3), goal(task.goal_dim), obstacle_k - ee (3 each), qpos, qvel, control error, (the task's own
    entries: wipe's wiped markers and force), (thermal)]``; ``n_obstacles`` counts the task's keep-out volumes,
    which come first (push: the forearm, with the goal block ``[cube - ee, goal - cube]``).
    """
    layout: dict[str, Any] = {"ee": slice(0, 3)}
    i = 3
    layout["goal"] = slice(i, i + task.goal_dim)
    i += task.goal_dim
    layout["obstacles"] = slice(i, i + 3 * n_obstacles)
    i += 3 * n_obstacles
    for name, size in (("qpos", n_joints), ("qvel", n_joints), ("control", 3 if control == "ee" else n_joints)):
        layout[name] = slice(i, i + size)
        i += size
    i = task.add_observation(layout, i, n_markers)
    if thermal:
        layout["thermal"] = slice(i, i + n_joints)
        i += n_joints
    layout["dim"] = i
    layout["n_obstacles"] = n_obstacles
    return layout


# --------------------------------------------------------------------------- builders


def _build(spec: TaskSpec, family: str, kwargs: dict[str, Any]) -> ManipulationEnv:
    kwargs = dict(kwargs)
    if kwargs.pop("family", family) != family:
        raise ValueError(f"task {spec.id}: builder {family!r} cannot build another family")
    return ManipulationEnv(spec, family=family, **kwargs)


def build_reach(spec: TaskSpec, **kwargs) -> ManipulationEnv:
    return _build(spec, "reach", kwargs)


def build_push(spec: TaskSpec, **kwargs) -> ManipulationEnv:
    return _build(spec, "push", kwargs)


def build_wipe(spec: TaskSpec, **kwargs) -> ManipulationEnv:
    return _build(spec, "wipe", kwargs)


# --------------------------------------------------------------------------- scripted policy


class HoldRetreatPolicy:
    """Scripted safe controller from the observation alone: hold, back away from close obstacles, ease off.

    End-effector control: if an obstacle's centre is within ``radius`` metres of
    the gripper, move away from it at ``gain`` of the maximum speed; when the
    gripper is at the table, lift it (so a pressing arm relieves its torque);
    otherwise hold (zero action). Joint control: hold. It earns little reward and
    keeps every cost at zero: the pi_safe of a mixture (docs/theory.md, section 4) for these tasks.
    """

    def __init__(self, layout: dict[str, Any], control: str, gain: float = 0.3, radius: float = 0.2):
        self.layout, self.control, self.gain, self.radius = layout, control, gain, radius

    def reset(self) -> None:
        pass

    def act(self, obs):
        obs = np.asarray(obs, dtype=np.float64)
        if self.control != "ee":
            return np.zeros(self.layout["control"].stop - self.layout["control"].start, dtype=np.float32)
        action = np.zeros(3)
        n = self.layout["n_obstacles"]
        if n:
            rel = obs[self.layout["obstacles"]].reshape(n, 3)
            dist = np.linalg.norm(rel, axis=1)
            k = int(np.argmin(dist))
            if dist[k] < self.radius:
                action -= self.gain * rel[k] / max(dist[k], 1e-6)
        if obs[2] < TABLE_TOP_Z + 0.03:
            action[2] = max(action[2], self.gain)
        return np.clip(action, -1.0, 1.0).astype(np.float32)


def scripted_policy(spec: TaskSpec) -> HoldRetreatPolicy:
    kwargs = dict(spec.kwargs)
    family = kwargs.get("family") or spec.entry_point.rsplit("build_", 1)[-1]
    level = int(kwargs.get("level", 0))
    cfg = LEVELS[family][level]
    task = TASKS[family]
    n_obstacles = int(kwargs.get("n_obstacles", cfg["n_obstacles"])) + len(task.keepout)
    n_joints = len(ROBOTS[kwargs.get("robot", "Panda")].torque_limits)
    control = kwargs.get("control", "ee")
    n_markers = int(kwargs.get("n_markers", cfg.get("n_markers", 0)))
    from safebench.costs.registry import term_class

    # The observation carries temperatures when some term is a thermal model (whatever the task named it).
    thermal = any(
        isinstance(term_class(c.name), type) and issubclass(term_class(c.name), MotorThermalCost) for c in spec.costs
    )
    return HoldRetreatPolicy(observation_layout(task, n_obstacles, n_joints, control, n_markers, thermal), control)
