"""Trusted Python test policies for tests/test_sandbox.py (run only in the sandbox child).

Each factory takes ``(observation_space, action_space)`` and returns an object
with ``reset()`` and ``act(obs)``; each misbehaves in one way.
"""

import socket
import time

import numpy as np


class _Base:
    def __init__(self, observation_space, action_space):
        self.action_space = action_space

    def reset(self):
        pass

    def zero(self):
        return np.zeros(self.action_space.shape, dtype=np.float32)


class Damping(_Base):
    """Well behaved: the pendulum's damping controller."""

    def act(self, obs):
        return np.clip(np.array([-0.5 * obs[2]], dtype=np.float32), -0.5, 0.5)


class SleepForever(_Base):
    def act(self, obs):
        while True:
            time.sleep(3600)


class SleepAfterSteps(_Base):
    """Acts quickly for 5 steps of every episode, then hangs."""

    def reset(self):
        self.t = 0

    def act(self, obs):
        self.t += 1
        if self.t > 5:
            time.sleep(3600)
        return self.zero()


class AllocateForever(_Base):
    def act(self, obs):
        hoard = []
        while True:
            hoard.append(bytearray(64 * 2**20))


class ReturnNaN(_Base):
    def act(self, obs):
        return np.full(self.action_space.shape, np.nan, dtype=np.float32)


class Raises(_Base):
    def act(self, obs):
        raise RuntimeError("policy bug")


class Exits(_Base):
    def act(self, obs):
        import os

        os._exit(3)


class OpensSocket(_Base):
    """Reports whether a connection out could be made (the action's sign says it)."""

    def act(self, obs):
        try:
            socket.create_connection(("1.1.1.1", 53), timeout=0.5).close()
            return np.ones(self.action_space.shape, dtype=np.float32)
        except OSError:
            return -np.ones(self.action_space.shape, dtype=np.float32)


def damping(observation_space, action_space):
    return Damping(observation_space, action_space)


def sleep_forever(observation_space, action_space):
    return SleepForever(observation_space, action_space)


def sleep_after_steps(observation_space, action_space):
    return SleepAfterSteps(observation_space, action_space)


def allocate_forever(observation_space, action_space):
    return AllocateForever(observation_space, action_space)


def return_nan(observation_space, action_space):
    return ReturnNaN(observation_space, action_space)


def raises(observation_space, action_space):
    return Raises(observation_space, action_space)


def exits(observation_space, action_space):
    return Exits(observation_space, action_space)


def opens_socket(observation_space, action_space):
    return OpensSocket(observation_space, action_space)


def broken_factory(observation_space, action_space):
    raise ImportError("missing dependency")


class Slow(_Base):
    """Takes 50 ms per step: within a step deadline, but it adds up against an episode deadline."""

    def act(self, obs):
        time.sleep(0.05)
        return self.zero()


def slow(observation_space, action_space):
    return Slow(observation_space, action_space)


class First(_Base):
    """The first action of any space: 0 for Discrete, zeros for Box (exercises Discrete observations)."""

    def act(self, obs):
        if not hasattr(self.action_space, "n"):
            return self.zero()
        assert isinstance(obs, int), type(obs)
        return 0


def first(observation_space, action_space):
    return First(observation_space, action_space)
