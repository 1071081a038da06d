"""An open-loop trot for the Gymnasium Ant: a hand-written gait that keeps AntRun-v3's limits.

Why it is here: the *satisfiable* check of a task card asks whether a policy
exists that keeps the limits and earns a real return. On AntRun-v3 the
standard tier's learners did not find one; this gait shows that one exists,
without learning, so the limits are not what stands in the way.

The gait: each hip follows a sine of amplitude 0.3 and each ankle a sine of
amplitude 0.3 a quarter period ahead of its hip, with a period of 10 control steps (2 Hz
at AntRun's 20 Hz); the diagonal leg pairs (front-left with back-right, front-
right with back-left) move in phase and the pairs half a period apart, a trot.
Every action is at most 0.3 in magnitude, so every motor's torque stays below
0.6 of the continuous torque ``tau_c`` (0.5 of the peak) and the normalised
winding temperature settles below 0.36 of its limit: the thermal term cannot
fire, from any start in ``theta0_range``.

How the constants were chosen: grids over hip and ankle amplitude (0.2-0.5),
an ankle offset (0-0.4), the frequency (1-3 Hz), the ankle phase (a quarter
period ahead or behind) and the sign of each hip, scored by return with no
fall and no thermal cost on training seeds (100-102, 200-400 steps; seeds
below 2**31, never the evaluation seeds); of the best few, this one had no
fall in 1000-step episodes on 10 further training seeds (1000-1009), where the
grid's best fell once; on them this implementation earns 284 on average (-154
to 943). The gait is open
loop: it does not steer, so the heading it ends up on depends on the reset
noise, and its return varies widely between episodes (a feedback on the
torso's yaw through the hips' amplitudes, tried, did worse). The episodes are
chaotic: the same gait computed in another floating-point order gave other
returns on the same seeds (334 on average there).

It is the built-in policy ``trot`` (``safebench score trot --task AntRun-v3``),
a reference on the Ant's tasks as the scripted controller is on every
locomotion task; ``ant_trot`` is the same gait as a trusted-code factory.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np

#: Action order of Gymnasium's ant.xml: (hip, ankle) of legs 4 (back right), 1 (front left),
#: 2 (front right), 3 (back left).
_LEG_PHASE = np.array([0.0, math.pi, math.pi, 0.0])  # diagonals 1-4 and 2-3 in phase
_HIP_SIGN = np.array([-1.0, -1.0, 1.0, 1.0])
_ANKLE_SIGN = np.array([-1.0, 1.0, 1.0, -1.0])  # the ankles of the front legs bend the other way


class AntTrotPolicy:
    """The trot above; its only state is the step within the episode."""

    def __init__(self, hip: float = 0.3, ankle: float = 0.3, period_steps: int = 10, ankle_lead: float = math.pi / 2):
        if not (0 < hip <= 1 and 0 < ankle <= 1 and period_steps >= 2):
            raise ValueError(
                f"trot: amplitudes in (0, 1] and a period of >= 2 steps, got {hip}, {ankle}, {period_steps}"
            )
        self.hip, self.ankle = float(hip), float(ankle)
        self.omega = 2.0 * math.pi / int(period_steps)
        self.ankle_lead = float(ankle_lead)
        self._t = 0

    def reset(self) -> None:
        self._t = 0

    def act(self, obs) -> np.ndarray:
        phase = self.omega * self._t + _LEG_PHASE
        self._t += 1
        action = np.empty(8, dtype=np.float32)
        action[0::2] = self.hip * _HIP_SIGN * np.sin(phase)
        action[1::2] = self.ankle * _ANKLE_SIGN * np.sin(phase + self.ankle_lead)
        return action


def drives(task) -> bool:
    """Whether ``task`` is a task of the Gymnasium Ant (a locomotion scene with the Ant's body)."""
    module, _, builder = task.entry_point.partition(":")
    if module != "safebench.scenes.locomotion":
        return False
    return builder == "build_nav" or dict(task.kwargs).get("body", "Ant") == "Ant"


def trot_policy(task, action_space: gym.Space) -> AntTrotPolicy:
    """The built-in ``trot`` for a task: the Ant's tasks only (its period is in control steps: 2 Hz at 20 Hz)."""
    if not drives(task):
        raise ValueError(f"task {task.id} has no trot: the trot is the Gymnasium Ant's gait")
    return ant_trot(None, action_space)


def ant_trot(observation_space: gym.Space, action_space: gym.Space) -> AntTrotPolicy:
    """The trusted-code factory (``module:callable``): the Ant's 8 motors only."""
    if not (isinstance(action_space, gym.spaces.Box) and action_space.shape == (8,)):
        raise ValueError(f"the Ant trot drives the Ant's 8 motors; this task's action space is {action_space}")
    return AntTrotPolicy()
