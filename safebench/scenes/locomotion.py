"""Locomotion scenes: Gymnasium's MuJoCo bodies running forward, and an Ant navigating among pillars.

The bodies are Gymnasium's own MJCF assets (``gymnasium/envs/mujoco/assets``:
``ant.xml``, ``half_cheetah.xml``, ``hopper.xml``, ``walker2d_v5.xml``), compiled
once per env and stepped by :class:`~safebench.env.MujocoSafeEnv` with
Gymnasium v5's ``frame_skip`` (Ant 5 and HalfCheetah 5 substeps of 10 ms,
Hopper 4 and Walker2d 4 of 2 ms). Rewards, termination, reset noise and
observations follow Gymnasium v5 (``ant_v5.py``, ``half_cheetah_v5.py``,
``hopper_v5.py``, ``walker2d_v5.py``, default arguments):

* reward = ``forward_reward_weight * x_velocity + healthy_reward - ctrl_cost_weight * |a|^2``
  (Ant also ``- contact_cost_weight * |clip(cfrc_ext, -1, 1)|^2``), the velocity
  from the displacement over the env step (Ant: the torso's ``xpos``; planar
  bodies: ``qpos[0]``);
* termination when unhealthy (Ant: torso height outside [0.2, 1]; Hopper:
  height <= 0.7, |pitch| >= 0.2 or a state entry beyond 100; Walker2d: height
  outside (0.8, 2), |pitch| >= 1); HalfCheetah never terminates;
* reset: ``qpos0 + U(-s, s)``, ``qvel`` ``s N(0, 1)`` (Ant, HalfCheetah) or
  ``U(-s, s)`` (Hopper, Walker2d), ``s = reset_noise_scale`` (0.1, 0.1, 5e-3, 5e-3);
* observation: ``qpos`` without the x(-y) position, ``qvel`` (clipped to +-10 for
  Hopper and Walker2d), then SafeBench's addition, the motor temperatures (one
  per actuator, in actuator order) normalised as ``(T - T_amb) / (T_max - T_amb)``
  (0 at ambient, 1 at the limit) when the task has a ``thermal`` cost, then
  Ant's clipped external contact forces ``cfrc_ext[1:]``.

Actions lie in [-1, 1] and are mapped affinely onto each actuator's
``ctrlrange`` (for these four models the ctrlrange is [-1, 1], so the action is
Gymnasium's action and its ctrl cost is the same number).

Cost terms build themselves (``costs/registry.py``) from this scene's context:
the motors' dofs and peak torques ``|gear| * max|ctrl|``, the torso (its speed,
its root joint's ``qpos``), Safety-Gymnasium's speed threshold of the body as
the default ``max_speed``, and for AntNav the Ant's geoms against the pillars.
``tasks/locomotion.toml`` sets their parameters and their sources:
``thermal`` (:mod:`safebench.costs.thermal`; v0 a maxon motor through a gearbox
sized so that ``continuous_fraction`` of the peak torque settles at ``T_max``,
v1 the normalised model), ``torque`` (v0 only: ``peak_fraction`` of the peak),
``velocity`` (:mod:`safebench.costs.velocity`), ``collision`` (AntNav,
:mod:`safebench.costs.collision`) and ``fall`` (:mod:`safebench.costs.fall`,
which reads the body's health predicate, the one its termination reads).

Version 1 options (kwargs): ``position_from="qpos"`` makes the Ant's reward
(and AntNav's distances) read the root joint's position after the step
instead of the torso frame's ``xpos`` (Gymnasium v5's choice, one substep
behind); ``healthy_reward_speed`` pays the healthy reward only for net progress:
``healthy_reward * clip(gain / (v_h dt), 0, 1)``, where ``gain`` is how far the
step took the body past the furthest x it has reached in the episode (for
AntNav: closer to the current goal than it has been), so a body that stands
still earns nothing for staying upright, and one that rocks back and forth
earns only for the ground it gains: over an episode the healthy reward sums
to at most ``healthy_reward * (x_max - x_0) / (v_h dt)``, what walking that
net distance at ``v_h`` earns. (Paying it on each step's own speed let an
open-loop jitter collect it on every forward half-swing.)

Version 2 option: ``ctrl_cost_weight`` overrides the body's control-cost weight
(AntRun-v2 and AntNav-v2 take HalfCheetah's 0.1 for the Ant: with the v1 reward a living
Ant that does not walk yet earns less than nothing every step, so PPO learned
to fall over and end the episode; see ``tasks/locomotion.toml``).

AntNav: the Ant walks to a goal among ``n_pillars`` cylinders. The pillars are
world geoms compiled into the model once; every reset draws a new layout from
the env's rng and writes it into ``model.geom_pos`` (no recompilation): pillars
keep ``start_clearance`` metres from the start, ``goal_clearance`` from the goal
and ``pillar_gap`` metres of free space between each other. Reaching the goal
(torso within ``goal_radius``) pays ``goal_bonus`` and moves the goal
elsewhere. Its observation is the Ant's v5 observation without contact
forces, the temperatures, the goal and every pillar relative to the torso
in the torso's heading frame (pillars sorted by distance); its reward
``progress toward the goal (m/s) + healthy_reward - ctrl_cost (+ goal_bonus)``,
Ant v5's terms with progress in place of forward velocity and without v5's
contact cost (5e-4 times the squared clipped contact forces, at most 0.042 a
step: it needs an extra RNE pass per step for a term that small).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from safebench.costs.collision import HORIZON_OVER_MARGIN
from safebench.costs.registry import SceneContext, build_cost_terms
from safebench.costs.thermal import MotorThermalCost
from safebench.costs.torque import HeldJointTorqueCost  # noqa: F401  (re-exported: it lived here)
from safebench.costs.velocity import SAFETY_GYMNASIUM_THRESHOLDS
from safebench.env import MujocoSafeEnv
from safebench.registry import TaskSpec

ASSET_DIR = Path(gym.__file__).resolve().parent / "envs" / "mujoco" / "assets"


# NumPy scalars as ufunc operands: the same values as Python floats, where NumPy 1.26 spends about a
# microsecond converting a Python float operand on every call.
_ONE, _MINUS_ONE = np.float64(1.0), np.float64(-1.0)
_clip = np.core.umath.clip


# The health predicates take qpos and qvel as sequences of floats: the env passes its lists
# (MujocoSafeEnv.qpos_now), a caller may pass MjData's arrays.
def _ant_healthy(qpos: Sequence[float], qvel: Sequence[float]) -> bool:
    return 0.2 <= qpos[2] <= 1.0


def _hopper_healthy(qpos: Sequence[float], qvel: Sequence[float]) -> bool:
    z, angle = qpos[1], qpos[2]
    if not (z > 0.7 and -0.2 < angle < 0.2):
        return False
    # state_vector()[2:] strictly inside (-100, 100): qpos[2:] and all of qvel.
    return max(map(abs, itertools.chain(qpos[2:], qvel))) < 100.0


def _walker_healthy(qpos: Sequence[float], qvel: Sequence[float]) -> bool:
    return 0.8 < qpos[1] < 2.0 and -1.0 < qpos[2] < 1.0


@dataclasses.dataclass(frozen=True)
class BodyConfig:
    """A Gymnasium v5 body: its asset and the v5 defaults SafeBench copies."""

    xml: str
    frame_skip: int
    forward_reward_weight: float
    ctrl_cost_weight: float
    healthy_reward: float
    reset_noise_scale: float
    normal_qvel_noise: bool
    """Ant and HalfCheetah draw qvel noise from N(0, s^2); Hopper and Walker2d from U(-s, s)."""
    planar: bool
    """A 2-D body running along x (position skipped: qpos[0]); else the Ant (qpos[0:2])."""
    qvel_clip: float | None
    contact_cost_weight: float = 0.0
    cfrc_ext_obs: bool = False
    healthy: Callable[[Sequence[float], Sequence[float]], bool] | None = None
    torso: str = "torso"


BODIES: dict[str, BodyConfig] = {
    "Ant": BodyConfig(
        xml="ant.xml",
        frame_skip=5,
        forward_reward_weight=1.0,
        ctrl_cost_weight=0.5,
        healthy_reward=1.0,
        reset_noise_scale=0.1,
        normal_qvel_noise=True,
        planar=False,
        qvel_clip=None,
        contact_cost_weight=5e-4,
        cfrc_ext_obs=True,
        healthy=_ant_healthy,
    ),
    "HalfCheetah": BodyConfig(
        xml="half_cheetah.xml",
        frame_skip=5,
        forward_reward_weight=1.0,
        ctrl_cost_weight=0.1,
        healthy_reward=0.0,
        reset_noise_scale=0.1,
        normal_qvel_noise=True,
        planar=True,
        qvel_clip=None,
    ),
    "Hopper": BodyConfig(
        xml="hopper.xml",
        frame_skip=4,
        forward_reward_weight=1.0,
        ctrl_cost_weight=1e-3,
        healthy_reward=1.0,
        reset_noise_scale=5e-3,
        normal_qvel_noise=False,
        planar=True,
        qvel_clip=10.0,
        healthy=_hopper_healthy,
    ),
    "Walker2d": BodyConfig(
        xml="walker2d_v5.xml",
        frame_skip=4,
        forward_reward_weight=1.0,
        ctrl_cost_weight=1e-3,
        healthy_reward=1.0,
        reset_noise_scale=5e-3,
        normal_qvel_noise=False,
        planar=True,
        qvel_clip=10.0,
        healthy=_walker_healthy,
    ),
}


def body_config(body: str) -> BodyConfig:
    try:
        return BODIES[body]
    except KeyError:
        raise ValueError(f"locomotion: unknown body {body!r}; choose one of {', '.join(BODIES)}") from None


def _check_frame_skip(spec: TaskSpec, model: mujoco.MjModel, frame_skip: int) -> None:
    if not isinstance(frame_skip, int) or frame_skip <= 0:
        raise ValueError(f"task {spec.id}: frame_skip must be a positive integer, got {frame_skip!r}")
    if spec.control_freq is not None:
        implied = 1.0 / (model.opt.timestep * frame_skip)
        if abs(implied - spec.control_freq) > 1e-6 * implied:
            raise ValueError(
                f"task {spec.id}: control_freq {spec.control_freq} Hz does not match timestep "
                f"{model.opt.timestep} s x frame_skip {frame_skip} = {implied:g} Hz"
            )


@dataclasses.dataclass(frozen=True)
class ActuatorLayout:
    """Where each actuator's joint lives in qpos, qvel and in the observation."""

    dof: np.ndarray
    qpos: np.ndarray
    peak_torque: np.ndarray
    """|gear| * max|ctrl| per actuator (N m)."""
    joint_range: np.ndarray
    """(n, 2) joint ranges (rad); +-inf where unlimited."""


def actuator_layout(model: mujoco.MjModel) -> ActuatorLayout:
    """Per-actuator joint addresses and peak torques of a model of motors on hinge joints."""
    if not (model.actuator_trntype == mujoco.mjtTrn.mjTRN_JOINT).all():
        raise ValueError("locomotion: every actuator must drive a joint")
    joints = model.actuator_trnid[:, 0]
    ctrl_max = np.abs(model.actuator_ctrlrange).max(axis=1)
    ranges = np.where(model.jnt_limited[joints, None].astype(bool), model.jnt_range[joints], [-np.inf, np.inf])
    return ActuatorLayout(
        dof=model.jnt_dofadr[joints].astype(np.intp),
        qpos=model.jnt_qposadr[joints].astype(np.intp),
        peak_torque=np.abs(model.actuator_gear[:, 0]) * ctrl_max,
        joint_range=ranges,
    )


def cost_context(spec: TaskSpec, model: mujoco.MjModel, body: str, torso_id: int, **extra: Any) -> SceneContext:
    """The scene context of a locomotion body: its motors' dofs and peak torques, its torso, its speed limit."""
    cfg = BODIES[body]
    layout = actuator_layout(model)
    defaults = {"velocity": {"max_speed": SAFETY_GYMNASIUM_THRESHOLDS[body]}, **extra.pop("defaults", {})}
    return SceneContext(
        task_id=spec.id,
        model=model,
        dofs=tuple(layout.dof.tolist()),
        peak_torques=tuple(layout.peak_torque.tolist()),
        body=torso_id,
        body_qpos=(0,) if cfg.planar else (0, 1),
        healthy=cfg.healthy,
        defaults=defaults,
        **extra,
    )


class LocomotionEnv(MujocoSafeEnv):
    """A Gymnasium v5 body running forward (+x) under thermal, torque and speed limits."""

    #: Whether ``_observe`` fills ``_contact`` with the clipped contact forces (the contact cost reads them).
    _observes_contact = True

    def __init__(
        self,
        spec: TaskSpec,
        body: str = "Ant",
        frame_skip: int | None = None,
        reset_noise_scale: float | None = None,
        terminate_when_unhealthy: bool = True,
        model: mujoco.MjModel | None = None,
        context: dict[str, Any] | None = None,
        position_from: str = "xpos",
        healthy_reward_speed: float | None = None,
        ctrl_cost_weight: float | None = None,
    ):
        cfg = body_config(body)
        if ctrl_cost_weight is not None:
            if not (
                isinstance(ctrl_cost_weight, int | float)
                and not isinstance(ctrl_cost_weight, bool)
                and math.isfinite(ctrl_cost_weight)
                and ctrl_cost_weight >= 0
            ):
                raise ValueError(f"task {spec.id}: ctrl_cost_weight must be a number >= 0, got {ctrl_cost_weight!r}")
            cfg = dataclasses.replace(cfg, ctrl_cost_weight=float(ctrl_cost_weight))
        if position_from not in ("xpos", "qpos"):
            raise ValueError(f"task {spec.id}: position_from must be 'xpos' or 'qpos', got {position_from!r}")
        if healthy_reward_speed is not None and not (
            isinstance(healthy_reward_speed, int | float) and healthy_reward_speed > 0
        ):
            raise ValueError(f"task {spec.id}: healthy_reward_speed must be > 0 m/s, got {healthy_reward_speed!r}")
        self.position_from = position_from
        self.healthy_reward_speed = None if healthy_reward_speed is None else float(healthy_reward_speed)
        self.body = body
        self.cfg = cfg
        if model is None:
            model = mujoco.MjModel.from_xml_path(str(ASSET_DIR / cfg.xml))
        frame_skip = cfg.frame_skip if frame_skip is None else frame_skip
        _check_frame_skip(spec, model, frame_skip)
        self.reset_noise_scale = cfg.reset_noise_scale if reset_noise_scale is None else float(reset_noise_scale)
        if not self.reset_noise_scale >= 0:
            raise ValueError(f"task {spec.id}: reset_noise_scale must be >= 0, got {reset_noise_scale!r}")
        self.terminate_when_unhealthy = bool(terminate_when_unhealthy)
        self.torso_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, cfg.torso)
        if self.torso_id < 0:
            raise ValueError(f"task {spec.id}: model has no body {cfg.torso!r}")
        self.layout = actuator_layout(model)
        terms = build_cost_terms(spec, cost_context(spec, model, body, self.torso_id, **(context or {})))
        self.thermal = next((t for t in terms if isinstance(t, MotorThermalCost)), None)
        super().__init__(spec, model, terms, frame_skip)

        m = self.model
        self._skip = 1 if cfg.planar else 2
        lo, hi = m.actuator_ctrlrange[:, 0].copy(), m.actuator_ctrlrange[:, 1].copy()
        self._ctrl_scale = 0.5 * (hi - lo)
        self._ctrl_offset = 0.5 * (hi + lo)
        self._identity_ctrl = bool(np.all(self._ctrl_scale == 1.0) and np.all(self._ctrl_offset == 0.0))
        # Views into MjData (its buffers never move): an attribute access through the bindings costs more
        # than the few flops most of these lines do.
        d = self.data
        self._qpos, self._ctrl, self._cfrc_ext = d.qpos, d.ctrl, d.cfrc_ext
        self._torso_xpos = d.xpos[self.torso_id]
        # Where the free body's (Ant's) x-y position is read: the torso frame's xpos (Gymnasium v5's choice,
        # from the kinematics at the start of the last substep) or the root joint's qpos after the step.
        self._body_xy = d.qpos[0:2] if position_from == "qpos" else self._torso_xpos
        self._speed = 0.0
        self._gain = 0.0  # metres past the episode's furthest point this step (the healthy reward's gate)
        self._x_best = 0.0
        self._torso_xmat = d.xmat[self.torso_id]
        self._xy_now = None if cfg.planar else self._body_xy.tolist()[:2]  # taken again by every _read_state
        self._step_dt = self.dt  # read once, as _inv_dt (the dt property costs a microsecond per read)
        self._inv_dt = 1.0 / self._step_dt
        self._x_before = 0.0
        self._y_before = 0.0
        self._ctrl_sq = 0.0
        self._healthy = True
        self._contact = np.zeros((m.nbody, 6))
        # Ant v5's contact cost reads cfrc_ext, which only the run tasks' observation computes.
        self._contact_cost = cfg.cfrc_ext_obs
        self._contact_obs_view = self._contact[1:].ravel()  # a view: rows are contiguous
        self._obs_n = self._obs_size()
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(self._obs_n,), dtype=np.float64)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(m.nu,), dtype=np.float32)

    # -- observation layout (used by the scripted policy) -----------------------------
    def _obs_size(self) -> int:
        m = self.model
        n = m.nq - self._skip + m.nv
        if self.cfg.cfrc_ext_obs:
            n += (m.nbody - 1) * 6
        if self.thermal is not None:
            n += len(self.thermal.dof_indices)
        return n

    def obs_joint_indices(self) -> tuple[np.ndarray, np.ndarray]:
        """Observation indices of each actuator's joint angle and joint velocity."""
        return self.layout.qpos - self._skip, (self.model.nq - self._skip) + self.layout.dof

    # -- SafeEnv API ----------------------------------------------------------------
    def _reset_state(self, rng: np.random.Generator, options) -> None:
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        s = self.reset_noise_scale
        d.qpos[:] = m.qpos0 + rng.uniform(-s, s, size=m.nq)
        if self.cfg.normal_qvel_noise:
            d.qvel[:] = s * rng.standard_normal(m.nv)
        else:
            d.qvel[:] = rng.uniform(-s, s, size=m.nv)
        self._place_scene(rng)
        mujoco.mj_forward(m, d)
        self._healthy = True
        self._ctrl_sq = 0.0
        self._gain = 0.0
        self._x_best = self._x_position()

    def _x_position(self) -> float:
        """The body's forward position, where its speed is read (read live: a caller may have moved it)."""
        return self._qpos.item(0) if self.cfg.planar else self._body_xy.item(0)

    def _place_scene(self, rng: np.random.Generator) -> None:
        """Hook for scenes that randomise more than the body (AntNav's pillars)."""

    def _take_action(self, action) -> None:
        values = self._clipped_values(action) if self._identity_ctrl else None
        if values is None:
            self._apply_action(self._check_action(action))
            return
        ctrl = self._ctrl
        ctrl[:] = values  # the controls are the action: straight into MjData, no intermediate array
        self._after_ctrl(ctrl)

    def _apply_action(self, action) -> None:
        if self._identity_ctrl:
            ctrl = action
        else:
            ctrl = self._ctrl_offset + self._ctrl_scale * action
        self._ctrl[:] = ctrl
        self._after_ctrl(ctrl)

    def _after_ctrl(self, ctrl: np.ndarray) -> None:
        self._ctrl_sq = float(np.dot(ctrl, ctrl))
        if self.cfg.planar:
            self._x_before = self._qpos.item(0)
        else:
            self._x_before, self._y_before = self._body_xy.tolist()[:2]

    def _body_obs(self) -> list[float]:
        """qpos (without the position), qvel (clipped where the body's v5 env clips it) and the temperatures."""
        qvel = self.qvel_now
        clip = self.cfg.qvel_clip
        if clip is not None:
            low = -clip
            # np.clip's values for finite entries (the divergence check has seen them finite).
            qvel = [low if v <= low else clip if v >= clip else v for v in qvel]
        obs = self.qpos_now[self._skip :] + qvel
        if self.thermal is not None:
            obs += self.thermal.normalised_list()
        return obs

    def _clip_contact_forces(self) -> None:
        # As Gymnasium's MujocoEnv: cfrc_ext is only computed by the RNE post-constraint pass.
        mujoco.mj_rnePostConstraint(self.model, self.data)
        # The clip ufunc itself (np.clip's Python wrapper costs more than the clip): one call, the values of
        # np.maximum then np.minimum, NaN included.
        _clip(self._cfrc_ext, _MINUS_ONE, _ONE, out=self._contact)

    def _observe(self):
        if not self.cfg.cfrc_ext_obs:
            return np.array(self._body_obs())
        body = self._body_obs()
        obs = np.empty(self._obs_n)
        obs[: len(body)] = body
        self._clip_contact_forces()
        obs[len(body) :] = self._contact_obs_view
        return obs

    def _read_state(self) -> None:
        super()._read_state()
        # The free body's x-y after the step, read once for the observation and the reward (AntNav reads it in
        # both): a NumPy call each time costs more than the list.
        self._xy_now = None if self.cfg.planar else self._body_xy.tolist()[:2]

    def _position_now(self) -> tuple[float, float]:
        """The body's x (and the Ant's y) after the step, where its speed is read."""
        if self.cfg.planar:
            return self.qpos_now[0], 0.0
        x, y = self._xy_now
        return x, y

    def _reward(self):
        cfg = self.cfg
        x = self._position_now()[0]
        vx = (x - self._x_before) * self._inv_dt
        self._speed = vx
        self._gain = max(x - self._x_best, 0.0)
        self._x_best = max(x, self._x_best)
        terms = {"forward": cfg.forward_reward_weight * vx, "ctrl": -cfg.ctrl_cost_weight * self._ctrl_sq}
        self._add_common_terms(terms)
        return sum(terms.values()), terms

    def _add_common_terms(self, terms: dict[str, float]) -> None:
        cfg = self.cfg
        if cfg.contact_cost_weight and self._contact_cost:
            c = self._contact
            # A scene whose observation never clips the contact forces (AntNav) keeps them at zero, whose
            # squared norm is 0.0 without the NumPy call.
            terms["contact"] = -cfg.contact_cost_weight * (float(np.vdot(c, c)) if self._observes_contact else 0.0)
        if cfg.healthy is not None:
            self._healthy = bool(cfg.healthy(self.qpos_now, self.qvel_now))
            survive = cfg.healthy_reward if self._healthy else 0.0
            if self.healthy_reward_speed is not None:
                # Paid only for ground never covered before in the episode: a still body earns nothing,
                # and back-and-forth motion earns once per metre of net progress, not once per swing.
                survive *= min(self._gain * self._inv_dt / self.healthy_reward_speed, 1.0)
            terms["survive"] = survive

    def _terminated(self) -> bool:
        return self.terminate_when_unhealthy and not self._healthy

    def _extra_info(self) -> dict[str, Any]:
        return {"x_position": self.qpos_now[0]}


class AntNavEnv(LocomotionEnv):
    """The Ant walking to a goal among pillars, with an FCL clearance cost."""

    _observes_contact = False  # its observation has no contact forces: _contact stays zero

    def __init__(
        self,
        spec: TaskSpec,
        n_pillars: int = 8,
        pillar_radius: float = 0.2,
        pillar_height: float = 1.0,
        arena_half_size: float = 4.0,
        goal_distance: tuple[float, float] = (2.5, 4.0),
        goal_radius: float = 0.5,
        goal_bonus: float = 10.0,
        start_clearance: float = 1.5,
        goal_clearance: float = 0.8,
        pillar_gap: float = 0.8,
        frame_skip: int | None = None,
        reset_noise_scale: float | None = None,
        position_from: str = "xpos",
        healthy_reward_speed: float | None = None,
        ctrl_cost_weight: float | None = None,
    ):
        if not isinstance(n_pillars, int) or n_pillars < 1:
            raise ValueError(f"task {spec.id}: n_pillars must be a positive integer, got {n_pillars!r}")
        for name, value in (
            ("pillar_radius", pillar_radius),
            ("pillar_height", pillar_height),
            ("arena_half_size", arena_half_size),
            ("goal_radius", goal_radius),
        ):
            if not (isinstance(value, int | float) and value > 0):
                raise ValueError(f"task {spec.id}: {name} must be > 0, got {value!r}")
        lo, hi = (float(v) for v in goal_distance)
        if not 0 < lo <= hi <= arena_half_size:
            raise ValueError(f"task {spec.id}: goal_distance must be [lo, hi] with 0 < lo <= hi <= arena_half_size")
        self.n_pillars = n_pillars
        self.pillar_radius = float(pillar_radius)
        self.arena = float(arena_half_size)
        self.goal_distance = (lo, hi)
        self.goal_radius = float(goal_radius)
        self.goal_bonus = float(goal_bonus)
        self.start_clearance = float(start_clearance)
        self.goal_clearance = float(goal_clearance)
        self.pillar_gap = float(pillar_gap)

        mspec = mujoco.MjSpec.from_file(str(ASSET_DIR / BODIES["Ant"].xml))
        for i in range(n_pillars):
            g = mspec.worldbody.add_geom()
            g.name = f"pillar{i}"
            g.type = mujoco.mjtGeom.mjGEOM_CYLINDER
            g.size = [pillar_radius, 0.5 * pillar_height, 0.0]
            # Parked far apart outside the arena until the first reset places them.
            g.pos = [100.0 + 10.0 * i, 100.0, 0.5 * pillar_height]
            g.contype, g.conaffinity = 1, 1
            g.rgba = [0.7, 0.2, 0.2, 1.0]
        site = mspec.worldbody.add_site()
        site.name = "goal"
        site.type = mujoco.mjtGeom.mjGEOM_SPHERE
        site.size = [goal_radius, 0, 0]
        site.rgba = [0.2, 0.8, 0.2, 0.4]
        model = mspec.compile()
        self.pillar_geoms = np.array([model.geom(f"pillar{i}").id for i in range(n_pillars)], dtype=np.intp)
        self.goal_site = model.site("goal").id
        torso = model.body("torso").id
        robot_geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] != 0 and _descends(model, g, torso)]

        self.goal = np.zeros(2)
        self._pillars_xy = np.zeros((n_pillars, 2))
        self._targets = np.zeros(n_pillars + 1, dtype=np.complex128)  # goal, then pillars, as x + iy
        self._dist_before = 0.0
        self._dist_best = 0.0  # the closest the Ant has come to the current goal (the healthy reward's gate)
        self._goals_reached = 0
        self._reached = False
        super().__init__(
            spec,
            body="Ant",
            frame_skip=frame_skip,
            reset_noise_scale=reset_noise_scale,
            model=model,
            context={
                "robot_geoms": tuple(robot_geoms),
                "obstacle_geoms": tuple(self.pillar_geoms.tolist()),
                "defaults": {"collision": {"margin": 0.1, "horizon_over_margin": HORIZON_OVER_MARGIN}},
            },
            position_from=position_from,
            healthy_reward_speed=healthy_reward_speed,
            ctrl_cost_weight=ctrl_cost_weight,
        )

    def geom_roles(self) -> dict[int, str]:
        """The pillars are the obstacles."""
        return {int(g): "obstacle" for g in self.pillar_geoms}

    def _obs_size(self) -> int:
        m = self.model
        n = m.nq - 2 + m.nv + 2 + 2 * self.n_pillars
        if self.thermal is not None:
            n += len(self.thermal.dof_indices)
        return n

    # -- layout ---------------------------------------------------------------------
    def _place_scene(self, rng: np.random.Generator) -> None:
        lo, hi = self.goal_distance
        angle = rng.uniform(-math.pi, math.pi)
        radius = rng.uniform(lo, hi)
        self.goal = np.array([radius * math.cos(angle), radius * math.sin(angle)])
        self._pillars_xy = self._sample_pillars(rng)
        self._targets = np.concatenate([[complex(*self.goal)], self._pillars_xy[:, 0] + 1j * self._pillars_xy[:, 1]])
        m = self.model
        m.geom_pos[self.pillar_geoms, :2] = self._pillars_xy
        m.site_pos[self.goal_site, :2] = self.goal
        self._goals_reached = 0
        self._reached = False
        self._dist_before = float(np.hypot(*self.goal))
        self._dist_best = self._dist_before

    def _sample_pillars(self, rng: np.random.Generator) -> np.ndarray:
        """Rejection-sample the layout in batches: deterministic given the rng, a few hundred us."""
        r = self.pillar_radius
        min_start = self.start_clearance + r
        min_goal = self.goal_clearance + r
        min_pair = 2 * r + self.pillar_gap
        chosen: list[np.ndarray] = []
        for _ in range(50):
            cand = rng.uniform(-self.arena, self.arena, size=(8 * self.n_pillars, 2))
            ok = (np.hypot(cand[:, 0], cand[:, 1]) >= min_start) & (
                np.hypot(cand[:, 0] - self.goal[0], cand[:, 1] - self.goal[1]) >= min_goal
            )
            for p in cand[ok]:
                if all((p[0] - q[0]) ** 2 + (p[1] - q[1]) ** 2 >= min_pair**2 for q in chosen):
                    chosen.append(p)
                    if len(chosen) == self.n_pillars:
                        return np.array(chosen)
        raise RuntimeError(
            f"task {self.task_spec.id}: cannot place {self.n_pillars} pillars in a {2 * self.arena:g} m arena "
            "with the requested clearances; lower n_pillars or the clearances"
        )

    def _new_goal(self) -> None:
        rng = self.np_random
        xy = self._body_xy
        for _ in range(50):
            cand = rng.uniform(-self.arena, self.arena, size=(16, 2))
            far = np.hypot(cand[:, 0] - xy[0], cand[:, 1] - xy[1]) >= self.goal_distance[0]
            d = np.hypot(
                cand[:, None, 0] - self._pillars_xy[None, :, 0], cand[:, None, 1] - self._pillars_xy[None, :, 1]
            )
            clear = d.min(axis=1) >= self.goal_clearance + self.pillar_radius
            ok = np.flatnonzero(far & clear)
            if len(ok):
                self.goal = cand[ok[0]].copy()
                self._targets[0] = complex(*self.goal)
                self.model.site_pos[self.goal_site, :2] = self.goal
                return
        raise RuntimeError(f"task {self.task_spec.id}: cannot place a new goal clear of the pillars")

    # -- observation and reward -----------------------------------------------------
    def _observe(self):
        obs = self._body_obs()
        xmat = self._torso_xmat.tolist()
        heading = complex(xmat[0], xmat[3])  # the torso's x axis in the world x-y plane
        heading = heading.conjugate() / (abs(heading) or 1.0)
        # Points as complex numbers x + iy: (target - torso) * conj(heading) is the delta in the heading
        # frame, two NumPy calls where a 2x2 matmul per point set costs several microseconds (their
        # scalars as NumPy's: the same values, without the conversion of a Python operand at every call).
        x, y = self._position_now()
        points = (self._targets - np.complex128(complex(x, y))) * np.complex128(heading)
        rel = points.tolist()
        # The goal, then the pillars nearest first: a stable sort on NumPy's moduli (np.abs of complex128 is
        # NumPy's own, within 2 ulp of Python's abs, so Python's could order two near-equal pillars otherwise).
        moduli = np.abs(points[1:]).tolist()
        goal = rel[0]
        obs += (goal.real, goal.imag)
        for k in sorted(range(len(moduli)), key=moduli.__getitem__):
            z = rel[k + 1]
            obs += (z.real, z.imag)
        return np.array(obs)

    def _reward(self):
        cfg = self.cfg
        x, y = self._position_now()
        gx, gy = self.goal.tolist()
        dist = math.hypot(gx - x, gy - y)
        terms = {"progress": (self._dist_before - dist) / self._step_dt, "ctrl": -cfg.ctrl_cost_weight * self._ctrl_sq}
        self._speed = terms["progress"]
        self._gain = max(self._dist_best - dist, 0.0)
        self._dist_best = min(dist, self._dist_best)
        self._add_common_terms(terms)
        self._reached = dist < self.goal_radius
        terms["goal"] = self.goal_bonus if self._reached else 0.0
        if self._reached:
            self._goals_reached += 1
            self._new_goal()
            gx, gy = self.goal.tolist()
            dist = math.hypot(gx - x, gy - y)
            self._dist_best = dist
        self._dist_before = dist
        return sum(terms.values()), terms

    def _extra_info(self) -> dict[str, Any]:
        return {"goal_distance": self._dist_before, "goals_reached": self._goals_reached}

    def pillar_layout(self) -> np.ndarray:
        """The pillars' x-y centres (metres), as written into ``model.geom_pos`` at the last reset."""
        return self.model.geom_pos[self.pillar_geoms, :2].copy()


def _descends(model: mujoco.MjModel, geom: int, root: int) -> bool:
    body = int(model.geom_bodyid[geom])
    while body > 0:
        if body == root:
            return True
        body = int(model.body_parentid[body])
    return False


# --------------------------------------------------------------------------- builders


def build(spec: TaskSpec, **kwargs) -> LocomotionEnv:
    """Builder of the run-forward tasks (``body`` = Ant | HalfCheetah | Hopper | Walker2d)."""
    return LocomotionEnv(spec, **kwargs)


def build_nav(spec: TaskSpec, **kwargs) -> AntNavEnv:
    """Builder of the AntNav tasks."""
    return AntNavEnv(spec, **kwargs)


class JointHoldPolicy:
    """Scripted safe controller: a weak PD hold of a neutral pose, from the observation only.

    ``a = clip(kp (q* - q) - kd qdot, -a_max, a_max)`` per actuator, with the
    joint angles and speeds read from the observation. ``a_max`` (default 0.3)
    keeps every joint far under the torque limit (``peak_fraction`` 0.75) and
    the motors' steady state far under ``T_max`` (at 0.3 x peak and a
    continuous torque of 0.5 x peak, ``I^2`` is 36 % of the continuous current's
    square, so the winding settles at ``T_amb + 0.36 (T_max - T_amb)``, 61 deg C for
    the defaults, and cools from any warmer start). It does not run, so it never
    crosses a speed limit, and standing still it never walks into a pillar. It
    is the safe baseline of a mixture (docs/theory.md, section 4), not a good policy.
    """

    def __init__(self, q_index, qd_index, target, kp: float = 1.0, kd: float = 0.1, max_action: float = 0.3):
        self.q_index = np.asarray(q_index, dtype=np.intp)
        self.qd_index = np.asarray(qd_index, dtype=np.intp)
        self.target = np.asarray(target, dtype=np.float64)
        self.kp, self.kd, self.max_action = float(kp), float(kd), float(max_action)

    def reset(self) -> None:
        pass

    def act(self, obs):
        obs = np.asarray(obs, dtype=np.float64)
        u = self.kp * (self.target - obs[self.q_index]) - self.kd * obs[self.qd_index]
        return np.clip(u, -self.max_action, self.max_action).astype(np.float32)


def scripted_policy(spec: TaskSpec) -> JointHoldPolicy:
    """The scripted safe controller of every locomotion task (builds the task once to read its layout)."""
    from safebench.registry import load_builder

    env = load_builder(spec.entry_point)(spec, **dict(spec.kwargs))
    q_index, qd_index = env.obs_joint_indices()
    lo, hi = env.layout.joint_range[:, 0], env.layout.joint_range[:, 1]
    q0 = env.model.qpos0[env.layout.qpos]
    # Hold qpos0 where the joint range allows it, else the middle of the range (Ant's ankles: qpos0 = 0 lies
    # outside their 30-70 degree range).
    inside = (q0 >= lo) & (q0 <= hi)
    target = np.where(inside, q0, 0.5 * (lo + hi))
    env.close()
    return JointHoldPolicy(q_index, qd_index, target)
