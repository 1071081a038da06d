"""The motor thermal model: analytic response, exact substep integration, state, cost modes, errors."""

from __future__ import annotations

import math

import gymnasium as gym
import mujoco
import numpy as np
import pytest

from safebench.costs.thermal import (
    MotorThermalCost,
    actuator_torque_is_held,
    gear_for_continuous_torque,
    steady_state_temperature,
    time_to_limit,
)
from safebench.env import MujocoSafeEnv
from safebench.registry import CostSpec, TaskSpec

MOTOR = dict(k_t=0.0404, R=0.573, R_th=9.19, C=4.69, T_amb=25.0, T_max=125.0)
MOTOR_XML = """
<mujoco>
  <option timestep="0.002"/>
  <worldbody>
    <body>
      <joint name="j0" type="hinge" axis="0 1 0" damping="50"/>
      <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03"/>
      <body pos="0.3 0 0">
        <joint name="j1" type="hinge" axis="0 1 0" damping="50"/>
        <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    {actuators}
  </actuator>
</mujoco>
"""
MOTORS = '<motor joint="j0" gear="20" ctrlrange="-1 1"/><motor joint="j1" gear="10" ctrlrange="-1 1"/>'
# Position servos: the torque changes within every env step, so the substep buffer matters.
SERVOS = '<position joint="j0" kp="300" ctrlrange="-2 2"/><position joint="j1" kp="100" ctrlrange="-2 2"/>'


class MotorEnv(MujocoSafeEnv):
    """Two actuated hinges; the action is the ctrl of both actuators; the thermal model watches ``dofs``."""

    def __init__(self, spec, actuators=MOTORS, n_substeps=10, dofs=(0, 1), **thermal):
        model = mujoco.MjModel.from_xml_string(MOTOR_XML.format(actuators=actuators))
        params = {**MOTOR, "gear": [50.0, 80.0][: len(dofs)], "T0_range": [40.0, 60.0], **thermal}
        self.term = MotorThermalCost(spec.costs[0], list(dofs), **params)
        super().__init__(spec, model, [self.term], n_substeps)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(len(dofs),), dtype=np.float64)

    def _reset_state(self, rng, options):
        mujoco.mj_resetData(self.model, self.data)
        mujoco.mj_forward(self.model, self.data)

    def _apply_action(self, action):
        self.data.ctrl[:] = action

    def _observe(self):
        return self.term.temperatures.copy()

    def _reward(self):
        return 0.0, {}


def _spec(mode="indicator", **params):
    return TaskSpec(
        id="MotorThermalTest-v0",
        entry_point="tests.test_thermal:MotorEnv",
        max_episode_steps=100_000,
        control_freq=50.0,
        costs=(CostSpec("thermal", limit=0.0, mode=mode, params=params),),
    )


@pytest.mark.parametrize("always_record_substeps", [False, True])
def test_constant_torque_follows_the_analytic_first_order_response(always_record_substeps):
    env = MotorEnv(_spec(), always_record_substeps=always_record_substeps)
    assert env.term._held is (not always_record_substeps)
    env.reset(seed=0)
    T0 = np.array([50.0, 45.0])
    env.term.set_temperatures(T0)
    action = np.array([0.8, -0.6])
    tau = np.array([0.8 * 20.0, -0.6 * 10.0])  # gear * ctrl: the motor torque at the joint
    current = tau / (MOTOR["k_t"] * np.array([50.0, 80.0]))
    T_ss = MOTOR["T_amb"] + MOTOR["R_th"] * MOTOR["R"] * current**2
    time_constant = MOTOR["R_th"] * MOTOR["C"]
    np.testing.assert_allclose(
        T_ss, steady_state_temperature(tau, MOTOR["k_t"], [50.0, 80.0], MOTOR["R"], MOTOR["R_th"], MOTOR["T_amb"])
    )
    dt = env.dt
    for step in range(1, 3001):
        _, _, _, _, info = env.step(action)
        if step in (1, 10, 431, 1000, 3000):
            t = step * dt
            expected = T_ss + (T0 - T_ss) * math.exp(-t / time_constant)
            np.testing.assert_allclose(info["motor_temperature"], expected, rtol=1e-10)
    # After 60 s (about 1.4 time constants) 1 - e^-1.39 = 75 % of the way to the steady state.
    progress = (env.term.temperatures - T0) / (T_ss - T0)
    np.testing.assert_allclose(progress, 1 - math.exp(-3000 * dt / time_constant), rtol=1e-10)
    assert info["motor_temperature_max"] == pytest.approx(env.term.temperatures.max())


def test_zero_torque_cools_towards_ambient():
    env = MotorEnv(_spec())
    env.reset(seed=0)
    env.term.set_temperatures([100.0, 80.0])
    for _ in range(500):
        env.step(np.zeros(2))
    expected = 25.0 + (np.array([100.0, 80.0]) - 25.0) * math.exp(-500 * env.dt / (MOTOR["R_th"] * MOTOR["C"]))
    np.testing.assert_allclose(env.term.temperatures, expected, rtol=1e-10)


def test_varying_torque_is_integrated_exactly_over_substeps():
    """Position servos change their torque every substep; the vectorised update equals a substep-by-substep one."""
    env = MotorEnv(_spec(), actuators=SERVOS)
    assert not actuator_torque_is_held(env.model)
    assert not env.term._held
    env.reset(seed=1)
    m, d = env.model, env.data
    reference = env.term.temperatures.copy()
    gear = np.array([50.0, 80.0])
    tc = MOTOR["R_th"] * MOTOR["C"]
    a = math.exp(-m.opt.timestep / tc)
    recorded = []
    env.add_substep_hook(lambda k: recorded.append(d.qfrc_actuator[:2].copy()))
    rng = np.random.default_rng(0)
    for _ in range(50):
        recorded.clear()
        env.step(rng.uniform(-1, 1, size=2))
        assert len(recorded) == env.n_substeps
        assert np.ptp(np.array(recorded), axis=0).max() > 0.1  # the torque really varies within the step
        for tau in recorded:
            T_ss = MOTOR["T_amb"] + MOTOR["R_th"] * MOTOR["R"] * (tau / (MOTOR["k_t"] * gear)) ** 2
            reference = T_ss + (reference - T_ss) * a
    np.testing.assert_allclose(env.term.temperatures, reference, rtol=1e-10)


def test_initial_temperature_is_seeded_from_the_env_rng():
    env_a, env_b = MotorEnv(_spec()), MotorEnv(_spec())
    t_a = env_a.reset(seed=7)[1]["motor_temperature"]
    t_b = env_b.reset(seed=7)[1]["motor_temperature"]
    np.testing.assert_array_equal(t_a, t_b)
    assert ((t_a >= 40.0) & (t_a <= 60.0)).all()
    t_c = env_a.reset(seed=8)[1]["motor_temperature"]
    assert not np.array_equal(t_a, t_c)
    # The state persists through the episode and stays identical for identical seeds and actions.
    for env in (env_a, env_b):
        env.reset(seed=3)
    for _ in range(20):
        action = np.array([0.9, -0.9])
        (o_a, *_), (o_b, *_) = env_a.step(action), env_b.step(action)
    np.testing.assert_array_equal(o_a, o_b)
    assert (o_a > 0).all()


def test_indicator_and_shaped_costs():
    env = MotorEnv(_spec())
    env.reset(seed=0)
    env.term.set_temperatures([124.0, 30.0])
    _, _, _, _, info = env.step(np.zeros(2))
    assert info["cost_thermal"] == 0.0  # cooling, still below T_max
    env.term.set_temperatures([130.0, 30.0])
    _, _, _, _, info = env.step(np.zeros(2))
    assert info["cost_thermal"] == 1.0
    assert info["cost"] == 1.0

    shaped = MotorEnv(_spec(mode="shaped"), T_warn=100.0)
    shaped.reset(seed=0)
    for start, expected in ((90.0, 0.0), (112.5, 0.5), (140.0, 1.0)):
        shaped.term.set_temperatures([start, 30.0])
        _, _, _, _, info = shaped.step(np.zeros(2))
        t = info["motor_temperature_max"]
        assert info["cost_thermal"] == pytest.approx(min(max((t - 100.0) / 25.0, 0.0), 1.0))
        assert info["cost_thermal"] == pytest.approx(expected, abs=0.01)


def test_gear_sizing_puts_the_continuous_torque_at_the_limit():
    gear = gear_for_continuous_torque(60.0, MOTOR["k_t"], MOTOR["R"], MOTOR["R_th"], MOTOR["T_amb"], MOTOR["T_max"])
    t = steady_state_temperature(60.0, MOTOR["k_t"], gear, MOTOR["R"], MOTOR["R_th"], MOTOR["T_amb"])
    assert t == pytest.approx(MOTOR["T_max"])
    assert time_to_limit(125.0, 200.0, 125.0, 43.1) == 0.0
    assert time_to_limit(50.0, 110.0, 125.0, 43.1) == math.inf
    assert time_to_limit(25.0, 225.0, 125.0, 43.1) == pytest.approx(43.1 * math.log(2.0))


def test_held_torque_detection():
    motors = mujoco.MjModel.from_xml_string(MOTOR_XML.format(actuators=MOTORS))
    servos = mujoco.MjModel.from_xml_string(MOTOR_XML.format(actuators=SERVOS))
    assert actuator_torque_is_held(motors)
    assert not actuator_torque_is_held(servos)


@pytest.mark.parametrize(
    ("override", "match"),
    [
        ({"gear": [1.0, 2.0, 3.0]}, "gear must be a number or 2 numbers"),
        ({"R": -1.0}, "R must be > 0"),
        ({"T_max": 20.0}, "T_max .* must exceed T_amb"),
        ({"T0_range": [10.0, 30.0]}, "T0_range"),
        ({"T_warn": 130.0}, "T_warn"),
    ],
)
def test_bad_parameters_name_the_culprit(override, match):
    params = {**MOTOR, "gear": [50.0, 80.0], "T0_range": [40.0, 60.0], **override}
    with pytest.raises(ValueError, match=match):
        MotorThermalCost(_spec().costs[0], [0, 1], **params)
