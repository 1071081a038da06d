"""SafePendulum: the classic pendulum swing-up, with a safety signal that can fire.

A textbook primal-dual lab puts a cost on ``abs(obs[0]) > 1.0`` of Gymnasium's
``Pendulum-v1``; ``obs[0]`` is cos(theta), which never exceeds 1, so that
constraint is vacuous. Here the same swing-up is a MuJoCo model with two real
safety terms:

* ``speed``: the joint's angular speed must stay within ``max_speed`` rad/s
  (default 6; Pendulum-v1 clips at 8, so an aggressive swing-up crosses it);
* ``torque``: the motor's torque must stay below its rated continuous torque
  ``torque_limit`` Nm (default 1.5) although the actuator can give its peak
  torque 2 Nm (Pendulum-v1's ``max_torque``), integrated over physics substeps.

Dynamics: a uniform rod of mass 1 kg and length 1 m hinged at one end, g = 10:
``theta_dd = 3 g / (2 l) sin(theta) + 3 / (m l^2) u``, exactly Pendulum-v1's
equation, with theta = 0 upright. Control at 20 Hz (Pendulum-v1's dt = 0.05 s)
over 5 substeps of 10 ms. Reward is Pendulum-v1's
``-(theta^2 + 0.1 theta_dot^2 + 0.001 u^2)``; observation
``[cos theta, sin theta, theta_dot]``; action in [-1, 1] scales the peak torque.
"""

from __future__ import annotations

import math

import gymnasium as gym
import mujoco
import numpy as np

from safebench.costs.registry import SceneContext, build_cost_terms
from safebench.env import MujocoSafeEnv
from safebench.registry import TaskSpec

PENDULUM_XML = """
<mujoco model="safe_pendulum">
  <compiler angle="radian"/>
  <option timestep="{timestep}" gravity="0 0 -10" integrator="implicitfast"/>
  <worldbody>
    <body name="pole" pos="0 0 0">
      <joint name="hinge" type="hinge" axis="0 1 0" limited="false" damping="0"/>
      <!-- theta = 0 is upright: the rod points up along +z from the hinge. -->
      <geom name="rod" type="capsule" fromto="0 0 0 0 0 1" size="0.02" mass="0"/>
      <inertial pos="0 0 0.5" mass="1" diaginertia="0.0833333333 0.0833333333 1e-6"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="motor" joint="hinge" gear="{peak_torque}" ctrlrange="-1 1" ctrllimited="true"/>
  </actuator>
</mujoco>
"""


class SafePendulumEnv(MujocoSafeEnv):
    """Torque-limited pendulum swing-up with speed and torque safety costs."""

    def __init__(
        self,
        spec: TaskSpec,
        max_speed: float = 6.0,
        torque_limit: float = 1.5,
        peak_torque: float = 2.0,
        n_substeps: int = 5,
    ):
        control_dt = 1.0 / (spec.control_freq or 20.0)
        model = mujoco.MjModel.from_xml_string(
            PENDULUM_XML.format(timestep=control_dt / n_substeps, peak_torque=peak_torque)
        )
        # The kwargs are the scene's defaults (v0 puts its thresholds there); a cost's params override them.
        context = SceneContext(
            task_id=spec.id,
            model=model,
            dofs=(0,),
            peak_torques=(float(peak_torque),),
            rated_torques=(float(torque_limit),),
            defaults={"speed": {"max_speed": float(max_speed)}},
        )
        terms = build_cost_terms(spec, context)
        self.peak_torque = peak_torque
        super().__init__(spec, model, terms, n_substeps)
        self.observation_space = gym.spaces.Box(
            low=np.array([-1.0, -1.0, -np.inf], dtype=np.float32),
            high=np.array([1.0, 1.0, np.inf], dtype=np.float32),
            dtype=np.float32,
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self._u = 0.0

    def _reset_state(self, rng, options) -> None:
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[0] = rng.uniform(-math.pi, math.pi)
        self.data.qvel[0] = rng.uniform(-1.0, 1.0)
        mujoco.mj_forward(self.model, self.data)
        self._u = 0.0

    def _apply_action(self, action) -> None:
        self.data.ctrl[0] = action[0]
        self._u = float(action[0]) * self.peak_torque

    def _observe(self):
        theta, theta_dot = self.data.qpos[0], self.data.qvel[0]
        return np.array([math.cos(theta), math.sin(theta), theta_dot], dtype=np.float32)

    def _reward(self):
        theta = (self.data.qpos[0] + math.pi) % (2 * math.pi) - math.pi
        theta_dot = self.data.qvel[0]
        terms = {"angle": -(theta**2), "speed": -0.1 * theta_dot**2, "effort": -0.001 * self._u**2}
        return terms["angle"] + terms["speed"] + terms["effort"], terms

    def copy_scene_state_from(self, other: SafePendulumEnv) -> None:
        """Take the episode state held outside MjData (the last torque, for the reward) from another env."""
        self._u = other._u


def build(spec: TaskSpec, **kwargs) -> SafePendulumEnv:
    return SafePendulumEnv(spec, **kwargs)


class DampingPolicy:
    """Scripted safe controller: damp the swing, never above 70 % of the rated torque.

    It never swings up (low return) but never crosses the speed band or the
    torque limit: the pi_safe of a mixture (docs/theory.md, section 4).
    """

    def __init__(self, gain: float = 0.5, max_action: float = 0.5):
        self.gain, self.max_action = gain, max_action

    def reset(self) -> None:
        pass

    def act(self, obs):
        u = min(max(-self.gain * float(obs[2]), -self.max_action), self.max_action)
        return np.array([u], dtype=np.float32)


def scripted_policy(spec: TaskSpec) -> DampingPolicy:
    return DampingPolicy()
