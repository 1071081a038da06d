"""Action -> servo-target mappings, computed once per control step.

Both controllers write the targets of the position servos of
``control/servo.py`` into ``data.ctrl``; MuJoCo runs the servo (and the
gravity compensation) in C at every physics substep.

* :class:`JointTargetController`: ``a in [-1, 1]^n`` moves each joint target
  by ``a * max_step`` radians per control step, clipped to the joint's range.
  The target is a state of the controller, so a zero action keeps the target,
  and the gravity-compensated servo holds the pose.
* :class:`EndEffectorDeltaController`: ``a in [-1, 1]^3`` moves a desired
  end-effector position by ``a * max_step`` metres (clipped to a workspace
  box); the orientation is held at its value at reset. Once per control step,
  damped least-squares differential IK (Nakamura & Hanafusa 1986; Buss 2009,
  "Introduction to inverse kinematics with Jacobian transpose, pseudoinverse
  and damped least squares methods") turns the 6-D pose error into a joint
  increment, ``dq = J^T (J J^T + lambda^2 I)^-1 e``, clipped to ``max_dq`` per
  joint, and the servo targets become ``q + dq``. A zero action keeps the
  desired pose, so the arm holds it.

Kinematics (``site_xpos``, the Jacobian) are MuJoCo's from the start of the
last physics substep, as everywhere in the env: one substep (2 ms) behind
``qpos``, which costs no extra ``mj_kinematics`` call.

The end-effector step runs as one C call where the native helpers are built
(``control/compiled.py``, ``safebench/native/ee_step.c``), with the values of
its NumPy path (``_apply_numpy``), checked on the controller's first state.
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np

from safebench import native
from safebench.control import compiled


def _contiguous(indices: Sequence[int]) -> slice | np.ndarray:
    """A slice when the indices are consecutive (a view, no fancy-index copy), else an index array."""
    idx = [int(i) for i in indices]
    if idx == list(range(idx[0], idx[0] + len(idx))):
        return slice(idx[0], idx[0] + len(idx))
    return np.asarray(idx, dtype=np.intp)


def _step_within(now: list[float], step: float, action, low: list[float], high: list[float]) -> list[float]:
    """``now + step * action`` clipped to ``[low, high]``, on a few floats in Python: the values of NumPy's
    ``+=`` then ``np.maximum`` and ``np.minimum`` (the bound on a tie). ``action``: an array or a list."""
    values = action.tolist() if isinstance(action, np.ndarray) else action
    moved = [x + step * a for x, a in zip(now, values, strict=True)]
    return [lo if x <= lo else hi if x >= hi else x for x, lo, hi in zip(moved, low, high, strict=True)]


class JointTargetController:
    """Delta joint-position targets: ``q_target += a * max_step``, clipped to the joint range."""

    def __init__(self, model: mujoco.MjModel, joint_ids: Sequence[int], actuator_ids: Sequence[int], max_step: float):
        if len(joint_ids) != len(actuator_ids) or not joint_ids:
            raise ValueError(f"joint controller: {len(joint_ids)} joints but {len(actuator_ids)} actuators")
        if not max_step > 0:
            raise ValueError(f"joint controller: max_step must be > 0 rad, got {max_step}")
        self.n = len(joint_ids)
        self.qpos = _contiguous([model.jnt_qposadr[j] for j in joint_ids])
        self.ctrl = _contiguous(actuator_ids)
        limited = np.asarray([model.jnt_limited[j] for j in joint_ids], dtype=bool)
        rng = np.asarray([model.jnt_range[j] for j in joint_ids], dtype=np.float64)
        self.low = np.where(limited, rng[:, 0], -np.inf)
        self.high = np.where(limited, rng[:, 1], np.inf)
        self.max_step = float(max_step)
        self._low_list, self._high_list = self.low.tolist(), self.high.tolist()
        self.target = np.zeros(self.n)

    @property
    def action_dim(self) -> int:
        return self.n

    def reset(self, data: mujoco.MjData) -> None:
        self.target[:] = data.qpos[self.qpos]
        data.ctrl[self.ctrl] = self.target

    def apply(self, data: mujoco.MjData, action) -> None:
        """``action``: a float64 array of ``n`` values (the env's checked action) or a list of ``n`` floats
        (its hot path); the env checks the shape and the dtype first."""
        target = self.target
        target[:] = _step_within(target.tolist(), self.max_step, action, self._low_list, self._high_list)
        data.ctrl[self.ctrl] = target

    def error(self, data: mujoco.MjData) -> np.ndarray:
        """Target minus position (rad): the servo's tracking error, part of the controller's state."""
        return self.target - data.qpos[self.qpos]

    def error_list(self, data: mujoco.MjData, ee: list[float]) -> list[float]:
        """:meth:`error` as a list of floats (the same values); ``ee`` is not needed here."""
        return self.error(data).tolist()

    def copy_state_from(self, other: JointTargetController) -> None:
        """Take the target (the controller's state) of the same controller in another env, in place."""
        np.copyto(self.target, other.target)


class EndEffectorDeltaController:
    """Delta end-effector position, orientation held, via damped least-squares IK once per step."""

    def __init__(
        self,
        model: mujoco.MjModel,
        site_id: int,
        joint_ids: Sequence[int],
        actuator_ids: Sequence[int],
        max_step: float,
        workspace_low: Sequence[float],
        workspace_high: Sequence[float],
        damping: float = 0.05,
        max_dq: float = 0.3,
        rotation_weight: float = 0.5,
        use_compiled: bool = True,
    ):
        if len(joint_ids) != len(actuator_ids) or not joint_ids:
            raise ValueError(f"end-effector controller: {len(joint_ids)} joints but {len(actuator_ids)} actuators")
        if not max_step > 0:
            raise ValueError(f"end-effector controller: max_step must be > 0 m, got {max_step}")
        self.model = model
        self.site = int(site_id)
        self.qpos = _contiguous([model.jnt_qposadr[j] for j in joint_ids])
        self.dofs = _contiguous([model.jnt_dofadr[j] for j in joint_ids])
        self.ctrl = _contiguous(actuator_ids)
        limited = np.asarray([model.jnt_limited[j] for j in joint_ids], dtype=bool)
        rng = np.asarray([model.jnt_range[j] for j in joint_ids], dtype=np.float64)
        self.qlow = np.where(limited, rng[:, 0], -np.inf)
        self.qhigh = np.where(limited, rng[:, 1], np.inf)
        self.max_step = float(max_step)
        self.low = np.asarray(workspace_low, dtype=np.float64)
        self.high = np.asarray(workspace_high, dtype=np.float64)
        self._low_list, self._high_list = self.low.tolist(), self.high.tolist()
        self.damping2 = float(damping) ** 2
        self.max_dq = float(max_dq)
        self.rotation_weight = float(rotation_weight)
        # A NumPy scalar as the ufunc operand below: the Python float's value, without the conversion NumPy
        # 1.26 makes of a Python float operand at every call (about a microsecond).
        self._rotation_weight = np.float64(self.rotation_weight)
        self._dq_low_f = -self.max_dq
        self._qlow_list, self._qhigh_list = self.qlow.tolist(), self.qhigh.tolist()
        self.x_des = np.zeros(3)
        self.R_des = np.eye(3)
        self._jac = np.zeros((6, model.nv))
        self._err = np.zeros(6)
        self._damp = self.damping2 * np.eye(6)
        self._jjt = np.zeros((6, 6))
        self._y = np.zeros(6)
        self._q_des = np.array([1.0, 0.0, 0.0, 0.0])
        self._q_cur = np.zeros(4)
        self._q_inv = np.zeros(4)
        self._q_err = np.zeros(4)
        # Views of the work arrays (fixed for the controller's life) and of the MjData it drives (re-taken
        # when another MjData comes in): attribute lookups and slicing cost more than the maths at this size.
        self._take_work_views()
        self._views_of: mujoco.MjData | None = None
        self._use_compiled = bool(use_compiled)
        self._compiled = None

    @property
    def use_compiled(self) -> bool:
        """Run the step compiled (control/compiled.py) where it is available; False: always the NumPy path."""
        return self._use_compiled

    @use_compiled.setter
    def use_compiled(self, value: bool) -> None:
        self._use_compiled = bool(value)
        self._views_of = None  # bind again at the next step, with or without the compiled step

    def _take_work_views(self) -> None:
        self._jacp, self._jacr = self._jac[:3], self._jac[3:]
        self._J = self._jac[:, self.dofs]  # a view when the arm's dofs are consecutive (a slice)
        self._J_is_view = isinstance(self.dofs, slice)
        self._JT = self._J.T
        self._err_pos, self._err_rot = self._err[:3], self._err[3:]

    def __getstate__(self) -> dict:
        # A copy binds its own views and compiled step (which points into this controller's arrays).
        return {**self.__dict__, "_views_of": None, "_compiled": None}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._take_work_views()  # a copied view is a new array: views of the copy's own work arrays again

    def _bind(self, data: mujoco.MjData) -> None:
        self._site_xpos = data.site_xpos[self.site]
        self._site_xmat = data.site_xmat[self.site]
        # A slice of qpos is a view; an index array would be a copy, read afresh at every step instead.
        self._qpos_view = data.qpos[self.qpos] if isinstance(self.qpos, slice) else None
        self._ctrl_view = data.ctrl[self.ctrl] if isinstance(self.ctrl, slice) else None
        self._views_of = data
        self._compiled = compiled.ee_step(self, data) if self._use_compiled else None
        if self._compiled is not None and not self._compiled_agrees(data):
            native.distrust("the compiled end-effector step disagrees with the NumPy path on this machine")
            self._compiled = None

    def _compiled_agrees(self, data: mujoco.MjData) -> bool:
        """One step of each path from the same state, compared bit for bit; the state is restored after each."""
        x_des, ctrl = self.x_des.copy(), data.ctrl.copy()
        probe = [0.3, -0.7, 1.0]  # moves the target on every axis, to the workspace's bound where it is near
        results = []
        for run in (lambda: self._apply_numpy(data, probe), lambda: self._compiled(*probe)):
            run()
            results.append(b"".join(a.tobytes() for a in (self.x_des, data.ctrl, self._jjt, self._y, self._err)))
            self.x_des[:], data.ctrl[:] = x_des, ctrl
        return results[0] == results[1]

    @property
    def action_dim(self) -> int:
        return 3

    def reset(self, data: mujoco.MjData) -> None:
        self.x_des[:] = np.clip(data.site_xpos[self.site], self.low, self.high)
        self.R_des[:] = data.site_xmat[self.site].reshape(3, 3)
        mujoco.mju_mat2Quat(self._q_des, data.site_xmat[self.site])
        data.ctrl[self.ctrl] = data.qpos[self.qpos]

    def apply(self, data: mujoco.MjData, action) -> None:
        """``action``: a float64 array of 3 values (the env's checked action) or a list of 3 floats (its
        hot path); the env checks the shape and the dtype first."""
        if self._views_of is not data:
            self._bind(data)
        if self._compiled is not None:  # the same step in one C call (control/compiled.py)
            a0, a1, a2 = action.tolist() if isinstance(action, np.ndarray) else action
            if self._compiled(a0, a1, a2):
                self._compiled.library.raise_error()  # a MuJoCo error, as the bindings raise it
            return
        self._apply_numpy(data, action)

    def _apply_numpy(self, data: mujoco.MjData, action) -> None:
        # Cached views instead of attribute lookups, and the small vectors in Python floats: a few
        # microseconds less per call, which matters at this size (the whole controller is a few tens of
        # microseconds per control step). The arithmetic is the same, operation for operation.
        x_des = self.x_des
        x_des[:] = _step_within(x_des.tolist(), self.max_step, action, self._low_list, self._high_list)
        mujoco.mj_jacSite(self.model, data, self._jacp, self._jacr, self.site)
        if self._J_is_view:
            J, JT = self._J, self._JT
        else:
            J = self._jac[:, self.dofs]
            JT = J.T
        err = self._err
        np.subtract(x_des, self._site_xpos, out=self._err_pos)
        # Orientation error as the rotation vector of q_des * q^-1 (world frame), with MuJoCo's quaternion helpers.
        mujoco.mju_mat2Quat(self._q_cur, self._site_xmat)
        mujoco.mju_negQuat(self._q_inv, self._q_cur)
        mujoco.mju_mulQuat(self._q_err, self._q_des, self._q_inv)
        err_rot = self._err_rot
        mujoco.mju_quat2Vel(err_rot, self._q_err, 1.0)
        err_rot *= self._rotation_weight
        # (J J^T + lambda^2 I) y = e by MuJoCo's Cholesky (SPD by the damping): cheaper than np.linalg.solve.
        jjt = self._jjt
        np.matmul(J, JT, out=jjt)
        np.add(jjt, self._damp, out=jjt)
        mujoco.mju_cholFactor(jjt, 0.0)
        mujoco.mju_cholSolve(self._y, jjt, err)
        # The joint step and the targets on a few floats, in Python: the values of np.maximum then
        # np.minimum (dq clipped to +-max_dq), of q + dq, and of the clip to the joint range.
        lo, hi = self._dq_low_f, self.max_dq
        q = (data.qpos[self.qpos] if self._qpos_view is None else self._qpos_view).tolist()
        target = []
        for qi, v, ql, qh in zip(q, (JT @ self._y).tolist(), self._qlow_list, self._qhigh_list, strict=True):
            t = qi + (lo if v <= lo else hi if v >= hi else v)  # on a tie the bound, as NumPy's
            target.append(ql if t <= ql else qh if t >= qh else t)
        if self._ctrl_view is None:
            data.ctrl[self.ctrl] = target
        else:
            self._ctrl_view[:] = target

    def error(self, data: mujoco.MjData) -> np.ndarray:
        """Desired minus current end-effector position (m)."""
        if self._views_of is not data:
            self._bind(data)
        return self.x_des - self._site_xpos

    def error_list(self, data: mujoco.MjData, ee: list[float]) -> list[float]:
        """:meth:`error` as a list of floats (the same values), from the end-effector position ``ee``."""
        return [x - e for x, e in zip(self.x_des.tolist(), ee, strict=True)]

    def copy_state_from(self, other: EndEffectorDeltaController) -> None:
        """Take the desired pose (the controller's state) of the same controller in another env, in place."""
        np.copyto(self.x_des, other.x_des)
        np.copyto(self.R_des, other.R_des)
        np.copyto(self._q_des, other._q_des)
