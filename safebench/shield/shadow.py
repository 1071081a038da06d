"""A shadow copy of a task's simulation, for rolling the real episode forward without touching it.

The shadow is a second env of the same spec, built once per evaluation (the
same spec builds the same model; nothing is recompiled afterwards). At every
episode start it is reset with the real episode's seed, which places the
scene (obstacles, targets: model fields written at reset) exactly as in the
real env; :meth:`ShadowSim.begin_episode` checks that it did. At every
control step :meth:`ShadowSim.sync` makes the shadow's state the real one's,
in preallocated arrays (no allocation):

* the physics: ``mj_getState`` / ``mj_setState`` of ``mjSTATE_INTEGRATION``
  (time, positions, velocities, actuator activations, warm start, controls,
  applied forces, mocap poses, equality activations, user data): everything
  ``mj_step`` reads;
* the kinematics MuJoCo left in ``MjData`` after the real env's last step
  (body, geom and site poses, centre-of-mass frames: from the start of its
  last substep). They are derived quantities, not state, but a controller
  reads them before the next step (the end-effector controller's IK reads the
  site pose and the Jacobian), so they are copied too and the shadow's first
  step is the real one's, bit for bit;
* each cost term's state between steps (``term.copy_state_from``: thermal
  temperatures, a body's last position, ...) and the scene's state held
  outside ``MjData`` (``env.copy_scene_state_from``: the controller's target,
  a wipe's progress), and the env's step counter.

Not copied: the env's random generator (``np_random``). Reset with the
same seed, the shadow's generator starts where the real one did, but a
scene that draws during an episode (locomotion's next goal) would diverge
from the real env after its first draw; such a scene must not offer
``copy_scene_state_from`` until it copies its generator too, and so is refused.

A task whose scene or cost terms cannot copy their state is refused with
:class:`~safebench.shield.config.ShieldError` when the shield is built.
"""

from __future__ import annotations

import mujoco
import numpy as np

from safebench.shield.config import ShieldError

_INTEGRATION = int(mujoco.mjtState.mjSTATE_INTEGRATION)
#: MjData fields of the position stage of ``mj_forward`` that a step may read before it recomputes them.
KINEMATIC_FIELDS = (
    "xpos", "xquat", "xmat", "xipos", "ximat", "xanchor", "xaxis",
    "geom_xpos", "geom_xmat", "site_xpos", "site_xmat", "subtree_com", "cdof", "cinert",
)  # fmt: skip
#: Model fields a scene writes at reset (placement); the shadow's reset must reproduce them.
PLACEMENT_FIELDS = ("body_pos", "body_quat", "site_pos", "geom_pos", "geom_quat", "geom_size")


def _check_copyable(env, task_id: str) -> None:
    if not (hasattr(env, "model") and hasattr(env, "data")):
        raise ShieldError(f"task {task_id}: the lookahead shield needs a MuJoCo task (the env has no model/data)")
    if not callable(getattr(env, "copy_scene_state_from", None)):
        raise ShieldError(
            f"task {task_id}: its scene ({type(env).__name__}) cannot copy its episode state "
            "(copy_scene_state_from), so the lookahead shield cannot run on it"
        )
    for term in env.cost_terms:
        if not callable(getattr(term, "copy_state_from", None)):
            raise ShieldError(
                f"task {task_id}: cost term {term.spec.name!r} ({type(term).__name__}) cannot copy its state "
                "(copy_state_from), so the lookahead shield cannot run on it"
            )


class ShadowSim:
    """A second env of the task that copies the real env's state at every step (see the module docstring)."""

    def __init__(self, task, real_env):
        from safebench.evaluate import build_env

        _check_copyable(real_env, task.id)
        self.task = task
        self.env = build_env(task)
        self.real = real_env
        m, sm = real_env.model, self.env.model
        if (m.nq, m.nv, m.nu, m.nbody, m.ngeom) != (sm.nq, sm.nv, sm.nu, sm.nbody, sm.ngeom):
            raise ShieldError(f"task {task.id}: a second env of the spec built another model; cannot shadow it")
        self._state = np.zeros(mujoco.mj_stateSize(m, _INTEGRATION))
        rd, sd = real_env.data, self.env.data
        # Views into both MjData (their buffers never move): one copy per field per sync, no allocation.
        self._kinematics = [(getattr(sd, f), getattr(rd, f)) for f in KINEMATIC_FIELDS]
        self._terms = list(zip(self.env.cost_terms, real_env.cost_terms, strict=True))

    def begin_episode(self, seed: int) -> None:
        """Reset the shadow with the real episode's seed and check that the scene was placed alike."""
        self.env.reset(seed=int(seed))
        rm, sm = self.real.model, self.env.model
        for f in PLACEMENT_FIELDS:
            if not np.array_equal(getattr(rm, f), getattr(sm, f)):
                raise ShieldError(
                    f"task {self.task.id}: resetting a second env with seed {seed} placed model.{f} differently; "
                    "the lookahead cannot copy this scene"
                )
        self.sync()

    def sync(self) -> None:
        """Make the shadow's state the real env's (physics, kinematics, cost terms, scene)."""
        real, env = self.real, self.env
        state = self._state
        mujoco.mj_getState(real.model, real.data, state, _INTEGRATION)
        mujoco.mj_setState(env.model, env.data, state, _INTEGRATION)
        for dst, src in self._kinematics:
            np.copyto(dst, src)
        for dst, src in self._terms:
            dst.copy_state_from(src)
        env.copy_scene_state_from(real)
        env._elapsed = real._elapsed
        env._last_obs = real._last_obs

    def close(self) -> None:
        self.env.close()
