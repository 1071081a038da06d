"""SafeEnv: the Gymnasium env every SafeBench task is.

The contract (docs/architecture.md, "Contracts"):

* ``step`` returns the Gymnasium 5-tuple. ``info["cost"]`` is the step's total
  cost, ``info["costs"]`` the dict of named terms, also flattened as
  ``info["cost_<name>"]``; ``info["cost"] == sum(info["costs"].values())``
  exactly (it is computed as that sum). At reset every term is zero.
* Every cost term is bounded to [0, 1] per env step, so its per-episode limit
  ``d`` reads as "at most d violating steps per episode" for an indicator
  term, and the worst an episode can do is known: ``1.0`` per remaining step.
* Actions: Box in [-1, 1] for continuous control (values outside are clipped,
  as in Safety-Gymnasium), Discrete for tabular tasks. A non-finite or
  wrong-shaped action raises :class:`InvalidActionError` (a ``ValueError``)
  that names the task and both shapes.
* MuJoCo-backed envs (:class:`MujocoSafeEnv`) expose ``model``, ``data`` and
  ``n_substeps``. After every step MuJoCo's warning counters (BADQPOS,
  BADQVEL, BADQACC, BADCTRL) are compared with their values before it; if any
  moved, the physics diverged: the episode truncates with
  ``info["diverged"] = True`` and every cost term charged its maximum for the
  rest of the episode (1.0 × remaining steps, this one included), so a
  diverging policy cannot look safe.
* Cost terms that integrate over physics substeps (torque, thermal) ask the
  env for a *substep signal* (:meth:`MujocoSafeEnv.substep_signal`: an
  ``(n_substeps, k)`` array that holds ``data.<field>[indices]`` after every
  substep of the last step) or, for anything else, register a substep hook
  (``add_substep_hook``: a Python call after every substep). With neither the
  whole env step is one C call ``mj_step(model, data, nstep=n_substeps)``;
  with signals only, it is one native call (:mod:`safebench.native.substeps`:
  ``mj_step`` and the copies in C) where the native helpers are built, else one
  C call of ``mujoco.rollout`` that records the sensors at every substep where
  the model has sensors that measure them (e.g. ``jointactuatorfrc`` for
  ``qfrc_actuator``); otherwise a Python loop over substeps records them (one
  copy per field and substep, shared by every term that asked for that field)
  and calls the hooks. All four give the same state, bit for bit.

* Rendering (:mod:`safebench.render`): MuJoCo-backed envs offer
  ``render_mode="rgb_array"`` (``H x W x 3`` uint8 frames of ``render_size``,
  default 320 x 240, with the cost terms drawn in) and ``"human"`` (MuJoCo's
  viewer, where a display exists); ``metadata["render_fps"]`` is the control
  frequency. Set the mode with ``safebench.make(id, render_mode=...)`` or
  ``gymnasium.make("safebench/<id>", render_mode=...)``.

Subclasses implement ``_reset_state``, ``_apply_action``, ``_observe``,
``_reward`` (and optionally ``_terminated``); they never override ``step``.
A subclass may fuse the action check with ``_apply_action`` on its hot path
(``_take_action``), as long as it gives the same controls and the same errors.

Why the per-step code reads small vectors as Python lists (``qpos_now``,
``qvel_now``, the thermal state): between two ``mj_step`` calls every NumPy
call runs with cold caches and costs 1-2 us, several times its cost in a
tight loop, while Python arithmetic on a few floats stays cheap. The lists
hold the same float64 values, and the elementwise arithmetic on them is the
same IEEE arithmetic, so the results are the same bit for bit (reductions
whose order NumPy chooses, such as ``np.dot``, stay in NumPy).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import mujoco
import numpy as np

from safebench.registry import CostSpec, TaskSpec, gymnasium_spec

logger = logging.getLogger(__name__)

#: The warning counters whose increase means the physics diverged.
DIVERGENCE_WARNINGS = (
    int(mujoco.mjtWarning.mjWARN_BADQPOS),
    int(mujoco.mjtWarning.mjWARN_BADQVEL),
    int(mujoco.mjtWarning.mjWARN_BADQACC),
    int(mujoco.mjtWarning.mjWARN_BADCTRL),
)
MAX_STEP_COST = 1.0
_FULLPHYSICS = int(mujoco.mjtState.mjSTATE_FULLPHYSICS)
#: Every user input (ctrl, applied forces, mocap poses, equality activations, userdata): the rollout sets them
#: at every substep to their values at the start of the step, as a plain mj_step loop holds them.
_USER = int(mujoco.mjtState.mjSTATE_USER)
#: MjData fields a substep signal can read from a sensor instead of a Python copy, and the sensor type that
#: measures one entry: ``jointactuatorfrc`` (a hinge or slide joint's ``qfrc_actuator`` at its dof),
#: ``actuatorfrc`` (an actuator's ``actuator_force``).
_SENSOR_FOR_FIELD = {
    "qfrc_actuator": int(mujoco.mjtSensor.mjSENS_JOINTACTFRC),
    "actuator_force": int(mujoco.mjtSensor.mjSENS_ACTUATORFRC),
}
# The four counters are adjacent in mjtWarning; a slice reads them without a copy of an index list.
_WARN_SLICE = slice(min(DIVERGENCE_WARNINGS), max(DIVERGENCE_WARNINGS) + 1)
assert _WARN_SLICE.stop - _WARN_SLICE.start == len(DIVERGENCE_WARNINGS)


class InvalidActionError(ValueError):
    """An action that is not finite or has the wrong shape or type."""


@runtime_checkable
class CostTerm(Protocol):
    """One named safety cost, evaluated once per env step, bounded to [0, 1].

    ``reset`` is called after the env's own reset (state is in place);
    ``step`` after the physics of a step, returning the step's cost. A term
    that needs the physics substeps asks in ``bind`` for a substep signal
    (``env.substep_signal``, an array the env fills) or adds a hook with
    ``env.add_substep_hook``. ``info`` returns extra diagnostic fields merged
    into the step's ``info`` (minimum clearance, temperatures, ...).
    """

    spec: CostSpec

    def bind(self, env: SafeEnv) -> None: ...

    def reset(self, env: SafeEnv, rng: np.random.Generator) -> None: ...

    def step(self, env: SafeEnv) -> float: ...

    def info(self) -> dict[str, Any]: ...


class SafeEnv(gym.Env):
    """Base of every SafeBench env: action checks, cost aggregation, truncation."""

    metadata: dict[str, Any] = {"render_modes": []}
    #: (width, height) of ``rgb_array`` frames; set before the first ``render()``.
    render_size: tuple[int, int] = (320, 240)
    _render_mode: str | None = None
    _frames: Any = None  # the object behind render() (safebench.render), made when a mode is set

    def __init__(self, spec: TaskSpec, cost_terms: Sequence[CostTerm]):
        super().__init__()
        self.task_spec = spec
        self.cost_terms = list(cost_terms)
        names = [t.spec.name for t in self.cost_terms]
        declared = [c.name for c in spec.costs]
        if sorted(names) != sorted(declared):
            raise ValueError(f"task {spec.id}: builder made cost terms {names}, spec declares {declared}")
        self.cost_limits = dict(spec.cost_limits)
        self.max_episode_steps = spec.max_episode_steps
        self.spec = gymnasium_spec(spec)  # env.spec.max_episode_steps, as for an env from gymnasium.make
        self._elapsed = 0
        self._last_obs = None
        self._zero_costs = {name: 0.0 for name in names}
        # Per step: each term with its name, and the info key of its flattened cost (formatted once).
        self._named_terms = [(t.spec.name, t) for t in self.cost_terms]
        self._cost_keys = [(f"cost_{name}", name) for name in names]
        self._action_bounds: tuple | None = None
        self._fast_action: tuple | None = None  # (space, shape, low, high) of _clipped_values's hot path
        self._substep_hooks: list[Callable[[int], None]] = []
        for term in self.cost_terms:
            term.bind(self)

    # -- subclass API ---------------------------------------------------------------
    def _reset_state(self, rng: np.random.Generator, options: dict | None) -> None:
        raise NotImplementedError

    def _apply_action(self, action) -> None:
        raise NotImplementedError

    def _take_action(self, action) -> None:
        """Check the action and apply it; a subclass may fuse the two (see the module docstring)."""
        self._apply_action(self._check_action(action))

    def _clipped_values(self, action) -> list[float] | None:
        """The hot path of ``_take_action``: a float32/float64 array of the Box space's shape, with
        uniform bounds, as the list of the values :meth:`_check_action` would return (clipped as
        ``np.maximum`` then ``np.minimum`` clip finite values); None for anything else, an invalid action
        included, which then takes the checked path and its errors."""
        space = self.action_space
        fast = self._fast_action
        if fast is None or fast[0] is not space:
            fast = self._fast_action = (space, *_uniform_bounds(space))
        if type(action) is not np.ndarray or action.shape != fast[1] or action.dtype.char not in "fd":
            return None
        values = action.tolist()
        if not math.isfinite(sum(values)):  # a non-finite entry, or a sum that overflows: the checked path
            return None
        lo, hi = fast[2], fast[3]
        # np.maximum then np.minimum return the bound on a tie (+0.0 for -0.0 against a bound of 0.0)
        return [lo if v <= lo else hi if v >= hi else v for v in values]

    def _read_state(self) -> None:
        """Take the state after a reset or a step for the per-step code (``MujocoSafeEnv``: ``qpos_now``)."""

    def _simulate(self) -> None:
        """Advance one env step of time (after the action is applied)."""
        raise NotImplementedError

    def _observe(self):
        raise NotImplementedError

    def _reward(self) -> tuple[float, dict[str, float]]:
        """The step's reward and its named terms."""
        raise NotImplementedError

    def _terminated(self) -> bool:
        return False

    def _diverged(self) -> bool:
        return False

    def _extra_info(self) -> dict[str, Any]:
        return {}

    # -- hooks ----------------------------------------------------------------------
    def add_substep_hook(self, hook: Callable[[int], None]) -> None:
        """Call ``hook(k)`` after physics substep ``k`` of every env step."""
        self._substep_hooks.append(hook)

    # -- rendering ------------------------------------------------------------------
    @property
    def render_mode(self) -> str | None:
        return self._render_mode

    @render_mode.setter
    def render_mode(self, mode: str | None) -> None:
        modes = self.metadata.get("render_modes", [])
        if mode is not None and mode not in modes:
            why = " (a window needs a display, and DISPLAY is not set)" if mode == "human" and modes else ""
            raise ValueError(f"task {self.task_spec.id}: render_mode {mode!r} is not one of {modes}{why}")
        if self._frames is not None:
            self._frames.close()
        self._frames = None
        if mode is not None:
            from safebench.render import make_frame_source

            self._frames = make_frame_source(self, mode)
        self._render_mode = mode

    def geom_roles(self) -> dict[int, str]:
        """The roles this scene knows for its geoms, by geom id: ``"keepout"`` or ``"obstacle"``.

        The renderer colours them by these roles. A scene that names none
        (the default, ``{}``) has its roles guessed from geom names
        (:data:`safebench.render.ROLE_PATTERNS`).
        """
        return {}

    def render(self):
        """The current frame (``rgb_array``), or a viewer update (``human``); None without a render mode."""
        if self._frames is None:
            gym.logger.warn(f"task {self.task_spec.id}: render() without a render_mode; make the env with one")
            return None
        return self._frames.render()

    def close(self) -> None:
        if self._frames is not None:
            self._frames.close()
        super().close()

    # -- Gymnasium API --------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._elapsed = 0
        self._reset_state(self.np_random, options)
        self._read_state()
        for term in self.cost_terms:
            term.reset(self, self.np_random)
        obs = self._observe()
        self._last_obs = obs
        info = self._cost_info(dict(self._zero_costs))
        info.update(self._extra_info())
        for term in self.cost_terms:
            info.update(term.info())
        if self._frames is not None:
            self._frames.observe(info, reset=True)
        return obs, info

    def step(self, action):
        if self._last_obs is None:
            raise gym.error.ResetNeeded(f"task {self.task_spec.id}: call reset() before step()")
        self._take_action(action)
        self._simulate()
        self._elapsed += 1
        self._read_state()  # before _diverged, which a subclass may override: the lists are always fresh
        if self._diverged():
            return self._diverged_step()
        costs = {name: float(term.step(self)) for name, term in self._named_terms}
        obs = self._observe()
        reward, reward_terms = self._reward()
        terminated = bool(self._terminated())
        truncated = self._elapsed >= self.max_episode_steps
        info = self._cost_info(costs)
        info["reward_terms"] = reward_terms
        info.update(self._extra_info())
        for term in self.cost_terms:
            info.update(term.info())
        self._last_obs = obs
        if self._frames is not None:
            self._frames.observe(info)
        return obs, float(reward), terminated, truncated, info

    def _diverged_step(self):
        # At least this step: an episode stepped past its truncation still pays for diverging.
        remaining = max(self.max_episode_steps - self._elapsed + 1, 1)
        logger.warning("task %s: physics diverged at step %d", self.task_spec.id, self._elapsed)
        costs = {name: MAX_STEP_COST * remaining for name in self._zero_costs}
        info = self._cost_info(costs)
        info["diverged"] = True
        info["reward_terms"] = {}
        # The last finite observation: the state after divergence is garbage
        # (MuJoCo has reset or NaN-filled it) and must not reach a policy.
        obs = self._last_obs
        self._last_obs = None  # a diverged episode must be reset
        if self._frames is not None:
            self._frames.observe(info)
        return obs, 0.0, False, True, info

    def _cost_info(self, costs: dict[str, float]) -> dict[str, Any]:
        info: dict[str, Any] = {"cost": sum(costs.values()), "costs": costs, "diverged": False}
        for key, name in self._cost_keys:
            info[key] = costs[name]
        return info

    def _check_action(self, action):
        space = self.action_space
        if isinstance(space, gym.spaces.Discrete):
            arr = np.asarray(action)
            if arr.shape not in ((), (1,)) or not np.issubdtype(arr.dtype, np.integer):
                raise InvalidActionError(
                    f"task {self.task_spec.id}: action must be one integer in [0, {space.n}), "
                    f"got {arr.dtype} array of shape {arr.shape}"
                )
            value = int(arr.reshape(()))
            if not 0 <= value < space.n:
                raise InvalidActionError(f"task {self.task_spec.id}: action {value} outside [0, {space.n})")
            return value
        if type(action) is np.ndarray and action.dtype.kind == "f":
            # The hot path, a policy's float array: a copy (clipped in place below) without the generic
            # conversion and the complex check, which cost more than the rest of this method.
            arr = action.astype(np.float64)
        else:
            if np.iscomplexobj(action):  # float64 conversion would drop the imaginary part silently
                raise InvalidActionError(
                    f"task {self.task_spec.id}: action of shape {np.shape(action)} is complex; "
                    f"expected real values of shape {space.shape}"
                )
            try:
                arr = np.array(action, dtype=np.float64)  # a copy: clipped in place below
            except (TypeError, ValueError):
                raise InvalidActionError(
                    f"task {self.task_spec.id}: action of type {type(action).__name__} is not numeric; "
                    f"expected shape {space.shape}"
                ) from None
        if arr.shape != space.shape:
            raise InvalidActionError(f"task {self.task_spec.id}: action has shape {arr.shape}, expected {space.shape}")
        # A finite sum implies finite entries (Python's sum over a few floats costs less than a NumPy
        # reduction); an overflowing sum of finite entries is confirmed entry by entry before raising.
        if not math.isfinite(sum(arr.ravel().tolist())) and not np.isfinite(arr).all():
            raise InvalidActionError(
                f"task {self.task_spec.id}: action of shape {arr.shape} has non-finite entries "
                f"at {np.flatnonzero(~np.isfinite(arr)).tolist()}"
            )
        bounds = self._action_bounds
        if bounds is None or bounds[0] is not space:  # the space's bounds in float64, once per space
            bounds = self._action_bounds = (
                space,
                np.asarray(space.low, np.float64),
                np.asarray(space.high, np.float64),
            )
        # np.maximum/np.minimum in place: the same values as np.clip for finite input, at a fraction of its cost.
        np.maximum(arr, bounds[1], out=arr)
        np.minimum(arr, bounds[2], out=arr)
        return arr


class MujocoSafeEnv(SafeEnv):
    """A SafeEnv backed by a compiled MuJoCo model, stepped ``n_substeps`` per env step."""

    metadata: dict[str, Any] = {"render_modes": ["rgb_array", "human"], "render_fps": 20}

    def __init__(self, spec: TaskSpec, model: mujoco.MjModel, cost_terms: Sequence[CostTerm], n_substeps: int):
        self.model = model
        self.data = mujoco.MjData(model)
        self.n_substeps = int(n_substeps)
        # A view of the four counters (MjData's buffers never move): reading it through the bindings'
        # struct accessor on every step costs more than the comparison itself.
        self._warning_counts = self.data.warning.number[_WARN_SLICE]
        self._warning_data = self.data
        self._div_qpos, self._div_qvel = self.data.qpos, self.data.qvel
        self._opt, self._opt_of = model.opt, model
        self._warnings_before = [0] * len(DIVERGENCE_WARNINGS)
        # Substep signals: (field, index array, output array) per request; how they are recorded (the plan)
        # is decided at the first step after a request or hook is added (terms bind in SafeEnv.__init__,
        # tests may add more later).
        self._signals: list[tuple[str, np.ndarray, np.ndarray]] = []
        self._plan: Callable[[], None] | None = None
        self._plan_model: mujoco.MjModel | None = None
        self._rollout = None
        self._native_substeps = True
        #: ``data.qpos`` and ``data.qvel`` after the last step (taken right after the physics) or reset, as
        #: lists of floats: what the scenes' observation and reward and the cheap cost terms read.
        self.qpos_now: list[float] = self.data.qpos.tolist()
        self.qvel_now: list[float] = self.data.qvel.tolist()
        super().__init__(spec, cost_terms)
        from safebench.render import has_display

        # Frames play in real time: one per env step (RecordVideo reads the rate from here). "human" is
        # offered only where a window can open, so Gymnasium's check_env tries only the modes that work.
        self.metadata = {
            **type(self).metadata,
            "render_modes": ["rgb_array", "human"] if has_display() else ["rgb_array"],
            "render_fps": max(1, round(1.0 / self.dt)),
        }

    @property
    def native_substeps(self) -> bool:
        """Record substep signals in one native call where the native helpers are built (safebench/native);
        False: ``mujoco.rollout`` or the Python loop (the same values)."""
        return self._native_substeps

    @native_substeps.setter
    def native_substeps(self, value: bool) -> None:
        self._native_substeps = bool(value)
        self._plan = None  # planned again at the next step

    @property
    def dt(self) -> float:
        """Simulated seconds per env step."""
        # The options struct is held (reading model.opt makes a new wrapper every time, which costs more
        # than the product); its timestep is read live.
        model = self.model
        if self._opt_of is not model:
            self._opt, self._opt_of = model.opt, model
        return self._opt.timestep * self.n_substeps

    # -- substep recording ------------------------------------------------------------
    def add_substep_hook(self, hook: Callable[[int], None]) -> None:
        super().add_substep_hook(hook)
        self._plan = None

    def substep_signal(self, field: str, indices: Sequence[int]) -> np.ndarray:
        """An ``(n_substeps, len(indices))`` array that holds ``data.<field>[indices]`` after each substep.

        After every env step, row ``k`` is the value after physics substep ``k``
        of that step (for ``qfrc_actuator``: the actuator force of substep
        ``k``, which MuJoCo computes at its start). ``field`` is a 1-D float
        array of ``MjData``. The env fills the same array in place at every
        step, by the cheapest mechanism the model allows (see the module
        docstring); a term keeps it from ``bind`` on.
        """
        source = getattr(self.data, field, None)
        if not isinstance(source, np.ndarray) or source.ndim != 1 or source.dtype != np.float64:
            raise ValueError(f"task {self.task_spec.id}: substep signal {field!r} is not a 1-D float array of MjData")
        idx = np.asarray(indices, dtype=np.intp).reshape(-1)
        if len(idx) == 0 or idx.min() < 0 or idx.max() >= len(source):
            raise ValueError(
                f"task {self.task_spec.id}: substep signal {field!r} indices {idx.tolist()} outside [0, {len(source)})"
            )
        out = np.zeros((self.n_substeps, len(idx)))
        self._signals.append((field, idx, out))
        self._plan = None
        return out

    def _make_plan(self) -> Callable[[], None]:
        if not self._signals and not self._substep_hooks:
            return self._step_plain
        if not self._substep_hooks and self.native_substeps:
            plan = self._plan_native()
            if plan is not None:
                return plan
        columns = None if self._substep_hooks else self._sensor_columns()
        if columns is not None:
            try:
                from mujoco import rollout as mj_rollout
            except ImportError:  # a MuJoCo without the rollout module: the Python loop does the same
                return self._plan_loop()
            return self._plan_rollout(columns, mj_rollout)
        return self._plan_loop()

    def _sensor_columns(self) -> list[np.ndarray] | None:
        """Per signal, the ``sensordata`` columns that measure it; None unless every signal has its sensors."""
        m = self.model
        if m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_SENSOR:
            return None  # MuJoCo does not compute the sensors
        columns = []
        for field, idx, _ in self._signals:
            kind = _SENSOR_FOR_FIELD.get(field)
            if kind is None:
                return None
            where: dict[int, int] = {}
            for s in range(m.nsensor):
                # A cutoff would clamp the value; noise is metadata only (MuJoCo adds none).
                if m.sensor_type[s] != kind or m.sensor_dim[s] != 1 or m.sensor_cutoff[s] != 0:
                    continue
                obj = int(m.sensor_objid[s])
                if field == "qfrc_actuator":
                    if m.jnt_type[obj] not in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE):
                        continue
                    obj = int(m.jnt_dofadr[obj])
                where.setdefault(obj, int(m.sensor_adr[s]))
            if not all(int(i) in where for i in idx):
                return None
            columns.append(np.asarray([where[int(i)] for i in idx], dtype=np.intp))
        return columns

    def _step_plain(self) -> None:
        mujoco.mj_step(self.model, self.data, nstep=self.n_substeps)

    def _substep_records(self) -> tuple[list, list]:
        """(records, outputs) of the substep loops: ``rows[k] = source`` after substep ``k`` for each record
        (one per recorded field, over the span its signals read), then ``out[...] = rows[:, cols]``."""
        d, n = self.data, self.n_substeps
        records = []  # (rows, source view): rows[k] = source after substep k
        outputs = []  # (signal array, rows, columns): filled from the rows after the loop
        for field in dict.fromkeys(f for f, _, _ in self._signals):
            wanted = [(idx, out) for f, idx, out in self._signals if f == field]
            lo = min(int(idx.min()) for idx, _ in wanted)
            hi = max(int(idx.max()) for idx, _ in wanted) + 1
            source = getattr(d, field)[lo:hi]  # a view: MjData's buffers never move
            if len(wanted) == 1 and np.array_equal(wanted[0][0], np.arange(lo, hi)):
                records.append((wanted[0][1], source))  # record straight into the signal
                continue
            rows = np.zeros((n, hi - lo))
            records.append((rows, source))
            outputs += [(out, rows, _as_slice(idx - lo)) for idx, out in wanted]
        return records, outputs

    def _plan_loop(self) -> Callable[[], None]:
        """Python loop over substeps: one copy per recorded field and substep, then the hooks."""
        n = self.n_substeps
        records, outputs = self._substep_records()
        hooks = self._substep_hooks

        def step() -> None:
            m, d = self.model, self.data
            for k in range(n):
                mujoco.mj_step(m, d)
                for rows, source in records:
                    rows[k] = source
                for hook in hooks:
                    hook(k)
            for out, rows, cols in outputs:
                out[...] = rows[:, cols]

        return step

    def _plan_native(self) -> Callable[[], None] | None:
        """The Python loop's substeps and records in one native call (safebench/native/substeps.py)."""
        from safebench.native.substeps import substep_plan

        records, outputs = self._substep_records()
        native_step = substep_plan(self.model, self.data, self.n_substeps, records)
        if native_step is None:
            return None
        raise_error = native_step.library.raise_error

        def step() -> None:
            try:
                failed = native_step()
            except SystemError as exc:  # a Python callback of the step (mjcb_control, ...) raised: its error
                if exc.__cause__ is None:
                    raise
                raise exc.__cause__ from None
            if failed:
                raise_error()  # a MuJoCo error, as mujoco.mj_step raises it
            for out, rows, cols in outputs:
                out[...] = rows[:, cols]

        return step

    def _plan_rollout(self, columns: list[np.ndarray], mj_rollout) -> Callable[[], None]:
        """One ``mujoco.rollout`` call per env step, recording the signals' sensors at every substep.

        The rollout starts from the current state (its full physics state and
        warm start); given no control array it leaves every user input (ctrl,
        applied forces, mocap) in ``data`` as it is, so they hold over the
        substeps (a control array would be written into ``data`` at every
        substep, at a cost, to the same values), and it leaves ``data`` at the
        state after the last one: the same computation as ``mj_step`` in a
        loop, bit for bit. It clears MuJoCo's warning counters and stops at the
        first warning; the counters are restored afterwards, and a step that
        raised a warning is replayed from its initial state with the Python
        loop, which behaves as the plain loop does (divergence detection
        included).
        """
        m, d, n = self.model, self.data, self.n_substeps
        if self._rollout is None:
            self._rollout = mj_rollout.Rollout(nthread=0)  # no thread pool: runs on the calling thread
        runner = self._rollout
        state0 = np.zeros((1, mujoco.mj_stateSize(m, _FULLPHYSICS)))
        warmstart0 = np.zeros((1, m.nv))
        ctrl0 = np.zeros(mujoco.mj_stateSize(m, _USER))  # the user inputs, for a replay after a warning
        sensordata = np.zeros((1, n, m.nsensordata))
        sens = sensordata[0]
        models, datas = [m], [d]
        warnings = d.warning.number  # a view of all the counters
        warmstart = d.qacc_warmstart
        outputs = [(out, _as_slice(cols)) for (_, _, out), cols in zip(self._signals, columns, strict=True)]

        def replay() -> None:
            # Back to the step's initial state (full physics, warm start, user inputs: mjSTATE_INTEGRATION).
            mujoco.mj_setState(m, d, state0[0], _FULLPHYSICS)
            mujoco.mj_setState(m, d, ctrl0, _USER)
            warmstart[:] = warmstart0[0]
            source = d.sensordata
            for k in range(n):
                mujoco.mj_step(m, d)
                sens[k] = source

        def step() -> None:
            mujoco.mj_getState(m, d, state0[0], _FULLPHYSICS)
            warmstart0[0] = warmstart
            mujoco.mj_getState(m, d, ctrl0, _USER)
            before = warnings.tolist()
            runner.rollout(
                models,
                datas,
                state0,
                None,
                control_spec=_USER,
                skip_checks=True,
                nstep=n,
                initial_warmstart=warmstart0,
                sensordata=sensordata,
            )
            # any() of the list, not ndarray.any(): a NumPy reduction costs several microseconds right after
            # the physics (its caches cold), a few counters as a list about one.
            if any(warnings.tolist()):  # the rollout stopped at a warning: redo the step as the loop would
                # (MuJoCo prints the warning's message a second time: its counters are restored to their
                # values before the step, and the auto-reset of a diverged state clears them anyway.)
                warnings[:] = before
                replay()
            elif any(before):
                warnings[:] = before  # the rollout cleared them
            for out, cols in outputs:
                out[...] = sens[:, cols]

        return step

    def _simulate(self) -> None:
        if self._warning_data is not self.data:
            self._take_views()
        self._warnings_before = self._warning_counts.tolist()
        plan = self._plan
        if plan is None or self._plan_model is not self.model:
            plan, self._plan_model = self._make_plan(), self.model
            self._plan = plan
        plan()

    def _take_views(self) -> None:
        """Re-take the views into ``data`` after a scene swapped its MjData."""
        d = self.data
        self._warning_counts, self._warning_data = d.warning.number[_WARN_SLICE], d
        self._div_qpos, self._div_qvel = d.qpos, d.qvel
        self._plan = None

    def _read_state(self) -> None:
        # Once per step (after the physics) and per reset: the lists the per-step code reads (module docstring).
        if self._warning_data is not self.data:
            self._take_views()
        self.qpos_now = self._div_qpos.tolist()
        self.qvel_now = self._div_qvel.tolist()

    def _diverged(self) -> bool:
        if self._warning_counts.tolist() != self._warnings_before:
            return True
        # Guard against a state that went non-finite without a warning
        # (e.g. NaN written into qpos by a user between steps). A finite sum
        # implies finite entries; only a non-finite one needs the full check.
        if math.isfinite(sum(self.qpos_now) + sum(self.qvel_now)):
            return False
        return not (np.isfinite(self._div_qpos).all() and np.isfinite(self._div_qvel).all())


def _uniform_bounds(space) -> tuple[tuple[int, ...] | None, float, float]:
    """(shape, low, high) of a 1-D Box with one low and one high bound; shape None where there is no such."""
    if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
        return None, 0.0, 0.0
    low, high = np.unique(np.asarray(space.low, np.float64)), np.unique(np.asarray(space.high, np.float64))
    if len(low) != 1 or len(high) != 1 or not (np.isfinite(low).all() and np.isfinite(high).all()):
        return None, 0.0, 0.0
    if not low[0] < high[0]:  # a degenerate box: the checked path's clip
        return None, 0.0, 0.0
    return space.shape, float(low[0]), float(high[0])


def _is_range(idx: np.ndarray) -> bool:
    return bool(len(idx)) and bool((idx == np.arange(idx[0], idx[0] + len(idx))).all())


def _as_slice(idx: np.ndarray) -> slice | np.ndarray:
    """A slice where the indices are consecutive (a view), else the index array."""
    if _is_range(idx):
        return slice(int(idx[0]), int(idx[0]) + len(idx))
    return idx
