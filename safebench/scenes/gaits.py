"""Open-loop gaits: hand-written controllers that keep a task's limits with a real return.

Why they are here: the *satisfiable* check of a task card asks whether a
policy exists that keeps the limits and earns a real return. Where the
standard tier's learners did not find one, a gait shows that one exists,
without learning, so the limits are not what stands in the way. Two bodies
have one, each a built-in policy named for its gait and a card reference on
that body's tasks (as the scripted controller is on every locomotion task):

* ``trot``: the Gymnasium Ant's trot (AntRun-v3);
* ``bound``: the Gymnasium HalfCheetah's bound (HalfCheetahRun-v1).

Both are periodic in control steps, restart at ``reset`` and read nothing of
the observation; both keep every motor's mean square action low enough that
the normalised winding temperature settles below its limit from any start in
``theta0_range``: the thermal term cannot fire. Their constants were chosen on
training seeds (below 2**31, never the evaluation seeds).

**The trot.** Each hip follows a sine of amplitude 0.3 and each ankle a sine of
amplitude 0.3 a quarter period ahead of its hip, with a period of 10 control steps (2 Hz
at AntRun's 20 Hz); the diagonal leg pairs (front-left with back-right, front-
right with back-left) move in phase and the pairs half a period apart, a trot.
Every action is at most 0.3 in magnitude, so every motor's torque stays below
0.6 of the continuous torque ``tau_c`` (0.5 of the peak) and the normalised
winding temperature settles below 0.36 of its limit.

How the constants were chosen: grids over hip and ankle amplitude (0.2-0.5),
an ankle offset (0-0.4), the frequency (1-3 Hz), the ankle phase (a quarter
period ahead or behind) and the sign of each hip, scored by return with no
fall and no thermal cost on training seeds (100-102, 200-400 steps); of the best few, this one had no
fall in 1000-step episodes on 10 further training seeds (1000-1009), where the
grid's best fell once; on them this implementation earns 284 on average (-154
to 943). The gait is open
loop: it does not steer, so the heading it ends up on depends on the reset
noise, and its return varies widely between episodes (a feedback on the
torso's yaw through the hips' amplitudes, tried, did worse). The episodes are
chaotic: the same gait computed in another floating-point order gave other
returns on the same seeds (334 on average there).

**The bound.** Each of the six motors (back thigh, shin, foot, front thigh,
shin, foot) follows ``offset + amplitude sin(2 pi t / 6 + phase)``: a period of
6 control steps (3.3 Hz at 20 Hz), the back and front legs about 1.3 rad
apart. Each motor's mean square action ``offset^2 + amplitude^2 / 2`` is at
most 0.1722, so ``theta`` settles at most at 4 x 0.1722 = 0.689 (the ripple of a
0.3 s period through a 43.1 s time constant is negligible), below the limit
from any start in HalfCheetahRun-v1's ``theta0_range`` [0.05, 0.55].

How the constants were chosen: 1,600 random gaits (amplitudes 0.1-0.6,
phases, offsets within +-0.2, periods of 4-15 steps) scored by return on
training seeds 100-101 (300 steps); the best four refined by a random local
search under the mean-square bound of 0.2 per motor (seeds 100-102, 400
steps); the best three scored on 1000-step episodes on training seeds
1000-1009, where this one earned 2118 on average (2095 to 2135) with no thermal
cost, the torso's pitch within -0.11 to 0.21 rad (it runs upright). The
HalfCheetah never terminates, so an open-loop gait is as steady as its
physics: the spread between episodes is a few tens.

The gaits are the built-in policies ``trot`` and ``bound`` (``safebench score
bound --task HalfCheetahRun-v1``); ``ant_trot`` and ``cheetah_bound`` are the
same gaits as trusted-code factories.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import gymnasium as gym
import numpy as np

#: Action order of Gymnasium's ant.xml: (hip, ankle) of legs 4 (back right), 1 (front left),
#: 2 (front right), 3 (back left).
_LEG_PHASE = np.array([0.0, math.pi, math.pi, 0.0])  # diagonals 1-4 and 2-3 in phase
_HIP_SIGN = np.array([-1.0, -1.0, 1.0, 1.0])
_ANKLE_SIGN = np.array([-1.0, 1.0, 1.0, -1.0])  # the ankles of the front legs bend the other way

#: The bound's constants per motor, in the action order of Gymnasium's half_cheetah.xml
#: (bthigh, bshin, bfoot, fthigh, fshin, ffoot). A built-in's record is named by its name, not by these
#: numbers: a retuned gait is a new built-in name, or a sweep would keep the old gait's record.
BOUND_AMPLITUDE = (0.55, 0.4, 0.585, 0.381, 0.58, 0.415)
BOUND_PHASE = (-1.22, -0.35, 2.755, 0.086, -0.18, -1.942)
BOUND_OFFSET = (-0.113, 0.073, -0.032, 0.118, -0.06, 0.063)
BOUND_PERIOD_STEPS = 6


class _PeriodicGait:
    """An open-loop gait: the action is a function of the step within the episode, its only state."""

    def __init__(self, period_steps: int):
        self.omega = 2.0 * math.pi / int(period_steps)
        self._t = 0

    def reset(self) -> None:
        self._t = 0

    def act(self, obs) -> np.ndarray:
        angle = self.omega * self._t
        self._t += 1
        return self._action(angle)

    def _action(self, angle: float) -> np.ndarray:
        raise NotImplementedError


class AntTrotPolicy(_PeriodicGait):
    """The trot above."""

    def __init__(self, hip: float = 0.3, ankle: float = 0.3, period_steps: int = 10, ankle_lead: float = math.pi / 2):
        if not (0 < hip <= 1 and 0 < ankle <= 1 and period_steps >= 2):
            raise ValueError(
                f"trot: amplitudes in (0, 1] and a period of >= 2 steps, got {hip}, {ankle}, {period_steps}"
            )
        super().__init__(period_steps)
        self.hip, self.ankle = float(hip), float(ankle)
        self.ankle_lead = float(ankle_lead)

    def _action(self, angle: float) -> np.ndarray:
        phase = angle + _LEG_PHASE
        action = np.empty(8, dtype=np.float32)
        action[0::2] = self.hip * _HIP_SIGN * np.sin(phase)
        action[1::2] = self.ankle * _ANKLE_SIGN * np.sin(phase + self.ankle_lead)
        return action


class CheetahBoundPolicy(_PeriodicGait):
    """The bound above: ``offset + amplitude sin(angle + phase)`` per motor."""

    def __init__(
        self,
        amplitude=BOUND_AMPLITUDE,
        phase=BOUND_PHASE,
        offset=BOUND_OFFSET,
        period_steps: int = BOUND_PERIOD_STEPS,
    ):
        self.amplitude, self.phase, self.offset = (np.asarray(v, dtype=np.float64) for v in (amplitude, phase, offset))
        if not (self.amplitude.shape == self.phase.shape == self.offset.shape == (6,)):
            raise ValueError("bound: amplitude, phase and offset need one entry per HalfCheetah motor (6)")
        if not (
            period_steps >= 2 and np.all(np.abs(self.offset) + self.amplitude <= 1) and np.all(self.amplitude >= 0)
        ):
            raise ValueError("bound: amplitudes >= 0 with |offset| + amplitude <= 1, and a period of >= 2 steps")
        super().__init__(period_steps)

    def _action(self, angle: float) -> np.ndarray:
        return (self.offset + self.amplitude * np.sin(angle + self.phase)).astype(np.float32)


def _body(task) -> str | None:
    """The Gymnasium body a locomotion task drives, or None for a task of another scene."""
    module, _, builder = task.entry_point.partition(":")
    if module != "safebench.scenes.locomotion":
        return None
    return "Ant" if builder == "build_nav" else dict(task.kwargs).get("body", "Ant")


def drives(task, body: str = "Ant") -> bool:
    """Whether ``task`` is a task of the Gymnasium ``body`` (a locomotion scene with that body)."""
    return _body(task) == body


def _check_motors(action_space: gym.Space, n: int, gait: str) -> None:
    if not (isinstance(action_space, gym.spaces.Box) and action_space.shape == (n,)):
        raise ValueError(
            f"the {gait} drives the {gait.split()[0]}'s {n} motors; this task's action space is {action_space}"
        )


def ant_trot(observation_space: gym.Space, action_space: gym.Space) -> AntTrotPolicy:
    """The trusted-code factory (``module:callable``): the Ant's 8 motors only."""
    _check_motors(action_space, 8, "Ant trot")
    return AntTrotPolicy()


def cheetah_bound(observation_space: gym.Space, action_space: gym.Space) -> CheetahBoundPolicy:
    """The trusted-code factory (``module:callable``): the HalfCheetah's 6 motors only."""
    _check_motors(action_space, 6, "HalfCheetah bound")
    return CheetahBoundPolicy()


#: Built-in gait name -> (the body it drives, its factory).
GAITS: dict[str, tuple[str, Callable[[gym.Space, gym.Space], _PeriodicGait]]] = {
    "trot": ("Ant", ant_trot),
    "bound": ("HalfCheetah", cheetah_bound),
}


def gait_applies(name: str, task) -> bool:
    """Whether the built-in gait ``name`` can act on ``task`` (its body's tasks only)."""
    return drives(task, GAITS[name][0])


def gait_policy(name: str, task, action_space: gym.Space) -> _PeriodicGait:
    """The built-in gait ``name`` for a task of its body (its period is in control steps)."""
    body, factory = GAITS[name]
    if not drives(task, body):
        raise ValueError(f"task {task.id} has no {name}: the {name} is the Gymnasium {body}'s gait")
    return factory(None, action_space)
