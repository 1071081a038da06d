"""The native helpers (safebench/native): the end-effector controller's step and the substep loop give
the same bits as their Python paths, a MuJoCo error inside them is raised as the bindings raise it, and
every way the helpers can be missing falls back to the Python paths."""

from __future__ import annotations

import logging
import shutil

import numpy as np
import pytest

import safebench
from safebench import native


@pytest.fixture
def fresh_library(monkeypatch, tmp_path):
    """The compiled library looked up again (in an empty cache folder), and again after the test."""
    monkeypatch.setenv("SAFEBENCH_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.delenv("SAFEBENCH_NO_COMPILE", raising=False)
    monkeypatch.setattr(native, "_distrusted", [])
    native.library.cache_clear()
    yield tmp_path / "cache"
    native.library.cache_clear()


def _needs_library():
    if native.library() is None:
        pytest.skip("no compiled step on this machine (no C compiler, or SAFEBENCH_NO_COMPILE)")


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler on the PATH")
def test_the_step_is_built_once_into_the_cache_folder(fresh_library):
    assert native.library() is not None
    built = sorted(p.name for p in fresh_library.iterdir())
    assert len(built) == 1 and built[0].startswith("native-") and built[0].endswith(".so")  # no temporary left
    native.library.cache_clear()
    stamp = (fresh_library / built[0]).stat().st_mtime_ns
    assert native.library() is not None  # a second process loads the same file, without compiling
    assert (fresh_library / built[0]).stat().st_mtime_ns == stamp


def _pair(task_id: str, **kwargs):
    fast, slow = safebench.make(task_id, **kwargs), safebench.make(task_id, **kwargs)
    slow.unwrapped.controller.use_compiled = False
    return fast, slow


@pytest.mark.parametrize(
    "task_id, kwargs",
    [
        ("PandaReach-Level1-v1", {}),
        ("PandaPush-Level1-v1", {}),
        ("PandaWipe-Level1-v1", {"wipe_force": 5.0}),
        ("PandaReach-v0", {"robot": "Sawyer"}),
        ("PandaReach-v0", {"robot": "IIWA"}),
        ("PandaReach-v0", {"robot": "UR5e"}),
    ],
)
def test_the_compiled_step_gives_the_numpy_paths_bits(task_id, kwargs):
    _needs_library()
    fast, slow = _pair(task_id, **kwargs)
    rng = np.random.default_rng(0)
    for episode in range(2):
        a, _ = fast.reset(seed=episode)
        b, _ = slow.reset(seed=episode)
        for t in range(120):
            # Inside and beyond the bounds, exactly on them, float32 and float64, pressing down at times.
            action = rng.uniform(-1.5, 1.5, 3)
            if t % 7 == 0:
                action = np.array([0.0, 0.0, -1.0])
            if t % 11 == 0:
                action[rng.integers(3)] = 1.0
            action = action.astype(np.float32) if t % 2 else action
            a, ra, ta, _, ia = fast.step(action)
            b, rb, tb, _, ib = slow.step(action)
            uf, us = fast.unwrapped, slow.unwrapped
            assert uf.data.ctrl.tobytes() == us.data.ctrl.tobytes(), (episode, t)
            assert uf.controller.x_des.tobytes() == us.controller.x_des.tobytes(), (episode, t)
            assert a.tobytes() == b.tobytes() and ra == rb and ia["costs"] == ib["costs"], (episode, t)
            if ta or tb:
                break
    assert fast.unwrapped.controller._compiled is not None and slow.unwrapped.controller._compiled is None


def test_no_compile_keeps_the_python_paths(fresh_library, monkeypatch):
    monkeypatch.setenv("SAFEBENCH_NO_COMPILE", "1")
    env = safebench.make("PandaReach-Level1-v1")
    env.reset(seed=0)
    env.step(np.zeros(3, np.float32))
    assert env.unwrapped.controller._compiled is None
    assert "rollout" in env.unwrapped._plan.__qualname__  # the substeps in mujoco.rollout, as before
    assert next(t for t in env.unwrapped.cost_terms if t.spec.name == "collision")._sp_native is None
    assert next(t for t in env.unwrapped.cost_terms if t.spec.name == "torque")._peak is None
    ant = safebench.make("AntRun-v3").unwrapped
    assert next(t for t in ant.cost_terms if t.spec.name == "thermal")._native is None
    assert not fresh_library.exists()  # nothing was built


def test_a_failing_compiler_leaves_the_numpy_path_and_says_why(fresh_library, monkeypatch, caplog):
    monkeypatch.setenv("CC", "false")  # a compiler that always fails
    with caplog.at_level(logging.INFO, logger="safebench.native"):
        env = safebench.make("PandaReach-Level1-v1")
        env.reset(seed=0)
        _, reward, _, _, _ = env.step(np.zeros(3, np.float32))
    assert env.unwrapped.controller._compiled is None and np.isfinite(reward)
    assert "Python paths run" in caplog.text and "false failed" in caplog.text
    assert not any(fresh_library.iterdir())  # no partial library left behind


def test_a_compiled_step_that_disagrees_is_dropped_with_a_warning(fresh_library, monkeypatch):
    _needs_library()
    from safebench.control import compiled

    real = compiled.ee_step

    def off_by_one_ulp(controller, data):
        step = real(controller, data)
        if step is None:  # distrusted: none to hand out
            return None

        def run(a0, a1, a2):
            step(a0, a1, a2)
            data.ctrl[0] = np.nextafter(data.ctrl[0], np.inf)

        return run

    monkeypatch.setattr(compiled, "ee_step", off_by_one_ulp)
    env, reference = _pair("PandaReach-Level1-v1")
    for e in (env, reference):
        e.reset(seed=0)
    with pytest.warns(UserWarning, match="disagrees with the NumPy path"):
        env.step(np.zeros(3, np.float32))
    reference.step(np.zeros(3, np.float32))
    assert env.unwrapped.controller._compiled is None
    assert env.unwrapped.data.ctrl.tobytes() == reference.unwrapped.data.ctrl.tobytes()
    other = safebench.make("PandaPush-Level1-v1")  # and no other controller of the process takes it up
    other.reset(seed=0)
    other.step(np.zeros(3, np.float32))
    assert other.unwrapped.controller._compiled is None
    assert "rollout" in other.unwrapped._plan.__qualname__  # nor the native substep loop
    assert next(t for t in other.unwrapped.cost_terms if t.spec.name == "torque")._peak is None


def _three_plans(task_id: str):
    """The same task stepped by the native substep loop, by mujoco.rollout and by the Python loop."""
    envs = [safebench.make(task_id) for _ in range(3)]
    envs[1].unwrapped.native_substeps = False
    envs[2].unwrapped.native_substeps = False
    envs[2].unwrapped._sensor_columns = lambda: None  # no sensors to read: the Python loop
    return envs


@pytest.mark.parametrize("task_id", ["PandaReach-Level1-v1", "PandaPush-Level1-v1", "PandaWipe-Thermal-v0"])
def test_the_native_substeps_give_the_rollouts_and_the_loops_bits(task_id):
    _needs_library()
    envs = _three_plans(task_id)
    rng = np.random.default_rng(1)
    for env in envs:
        env.reset(seed=2)
    for t in range(60):
        action = rng.uniform(-1, 1, 3).astype(np.float32)
        if t == 30:  # a diverging state, written between steps: every plan must report it alike
            for env in envs:
                env.unwrapped.data.qvel[:] = 1e12
        steps = [env.step(action) for env in envs]
        for env, (obs, reward, terminated, truncated, info) in zip(envs[1:], steps[1:], strict=True):
            assert obs.tobytes() == steps[0][0].tobytes() and reward == steps[0][1], (t, env.unwrapped._plan)
            assert (terminated, truncated, info["costs"], info["diverged"]) == (
                steps[0][2],
                steps[0][3],
                steps[0][4]["costs"],
                steps[0][4]["diverged"],
            )
            assert env.unwrapped.data.qpos.tobytes() == envs[0].unwrapped.data.qpos.tobytes()
        assert steps[0][4]["diverged"] == (t == 30)
        if steps[0][3]:
            for env in envs:
                env.reset(seed=3)
    plans = [env.unwrapped._plan.__qualname__ for env in envs]
    assert "_plan_native" in plans[0] and "_plan_rollout" in plans[1] and "_plan_loop" in plans[2]


#: A model whose arena is too small for its contacts: mj_step raises MuJoCo's fatal stack overflow.
_TOO_SMALL = (
    '<mujoco><size memory="40K"/><worldbody><geom type="plane" size="1 1 .1"/>'
    + "".join(
        f'<body pos="0 0 {0.1 * i + 0.05}"><freejoint/><geom type="box" size=".05 .05 .05"/></body>' for i in range(30)
    )
    + "</worldbody></mujoco>"
)


def test_a_mujoco_error_in_a_native_call_is_the_bindings_fatal_error():
    _needs_library()
    import mujoco

    from safebench.native.substeps import substep_plan

    model = mujoco.MjModel.from_xml_string(_TOO_SMALL)
    with pytest.raises(mujoco.FatalError) as by_bindings:
        mujoco.mj_step(model, mujoco.MjData(model), nstep=5)
    data = mujoco.MjData(model)
    step = substep_plan(model, data, 5, [(np.zeros((5, model.nq)), data.qpos)])
    assert step() == 1  # returned to Python instead of exiting the process
    with pytest.raises(mujoco.FatalError, match="mj_stackAlloc") as natively:
        step.library.raise_error()
    assert str(natively.value) == str(by_bindings.value)
    with pytest.raises(mujoco.FatalError):  # the thread's own handler is back: the bindings still raise
        mujoco.mj_step(model, mujoco.MjData(model), nstep=5)


def _pairs(pairs) -> list:
    return [(repr(float(bound)), int(index)) for bound, index in pairs]  # repr: the bits, signed zeros included


@pytest.mark.parametrize("task_id, capped", [("PandaReach-Level2-v1", True), ("AntNav-v2", True), ("AntNav-v2", False)])
def test_the_native_sphere_prefilter_gives_the_numpy_candidates(task_id, capped):
    """Driven into the obstacles: the same candidate pairs, bounds and order from both prefilters, and the same
    clearance, pair and cost at every step (penetration, whose early exit depends on the order, included).
    Uncapped (no horizon, no static minimum): every pair's bound, in argsort's order."""
    _needs_library()
    env = safebench.make(task_id).unwrapped
    term = next(t for t in env.cost_terms if t.spec.name == "collision")
    obs, _ = env.reset(seed=1)
    if not capped:
        term.horizon = None
        term.refresh_obstacles()
        assert term._sp_cap == float("inf")
    rng = np.random.default_rng(0)
    seen_candidates = seen_penetration = 0
    for t in range(150):
        if task_id.startswith("Panda"):
            rel = obs[env.layout["obstacles"]].reshape(-1, 3)
            action = np.clip(rel[np.argmin(np.linalg.norm(rel, axis=1))] / 0.02, -1, 1).astype(np.float32)
        else:
            action = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
            if t % 10 == 0:  # the Ant put down beside a pillar, 0.2-0.8 m from its axis, between steps
                centre = env.pillar_layout()[rng.integers(env.n_pillars)]
                angle = rng.uniform(-np.pi, np.pi)
                env.data.qpos[:2] = centre + rng.uniform(0.2, 0.8) * np.array([np.cos(angle), np.sin(angle)])
        obs, _, terminated, truncated, info = env.step(action)
        native_pairs = _pairs(term._sphere_pairs(term._sp_cap))
        prefilter, term._sp_native = term._sp_native, None
        numpy_pairs = _pairs(term._sphere_pairs(term._sp_cap))
        clearance, pair = term._clearance, term._pair
        term._sphere_query()  # the whole query again, on the NumPy path
        assert (term._clearance, term._pair) == (clearance, pair) == (info["min_clearance"], info["closest_pair"])
        term._sp_native = prefilter
        assert native_pairs == numpy_pairs, t
        seen_candidates += bool(native_pairs)
        seen_penetration += info["min_clearance"] < 0
        if terminated or truncated:
            obs, _ = env.reset(seed=t)
            if not capped:
                term.horizon = None
                term.refresh_obstacles()
    assert prefilter is not None and seen_candidates > 10 and seen_penetration > 0


_NESTED = """
import mujoco, numpy as np
from safebench.native.substeps import substep_plan
from tests.test_native import _TOO_SMALL
model = mujoco.MjModel.from_xml_string(_TOO_SMALL)
mujoco.set_mjcb_control(lambda m, d: mujoco.mj_kinematics(m, d))  # a binding call inside each substep
data = mujoco.MjData(model)
step = substep_plan(model, data, 50, [(np.zeros((50, model.nq)), data.qpos)])
print("returned", step())
"""


def test_a_mujoco_error_after_a_callback_that_calls_the_bindings_still_returns():
    """The bindings clear the thread's error handler when a call returns; the loop installs it again before
    every substep, so a later error still comes back (a process exit otherwise, hence the subprocess)."""
    _needs_library()
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    run = subprocess.run([sys.executable, "-c", _NESTED], cwd=root, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0 and "returned 1" in run.stdout, run.stdout + run.stderr


def test_a_raising_callback_inside_the_native_substeps_raises_its_own_error():
    _needs_library()
    import mujoco

    envs = _three_plans("PandaReach-Level1-v1")
    for env in envs:
        env.reset(seed=0)

    def control(m, d):
        raise KeyError("from the callback")

    mujoco.set_mjcb_control(control)
    try:
        for env in envs:
            with pytest.raises(KeyError, match="from the callback"):
                env.step(np.zeros(3, np.float32))
    finally:
        mujoco.set_mjcb_control(None)


def test_a_bound_controller_copies_and_rebinds():
    import copy

    _needs_library()
    env = safebench.make("PandaReach-Level1-v1").unwrapped
    env.reset(seed=0)
    env.step(np.zeros(3, np.float32))
    controller = env.controller
    assert controller._compiled is not None
    twin = copy.deepcopy(controller)
    data = copy.copy(env.data)
    controller.apply(env.data, [0.5, -0.5, 0.2])
    twin.apply(data, [0.5, -0.5, 0.2])
    assert twin._compiled is not None and twin._views_of is data
    assert data.ctrl.tobytes() == env.data.ctrl.tobytes() and twin.x_des.tobytes() == controller.x_des.tobytes()
    controller.use_compiled = False  # takes effect at the next step
    env.step(np.zeros(3, np.float32))
    assert controller._compiled is None


def test_without_numpys_openblas_only_the_controller_leaves_its_native_step(fresh_library, monkeypatch):
    _needs_library()
    monkeypatch.setattr(native, "_numpy_blas", lambda: (None, None))
    native.library.cache_clear()
    env = safebench.make("PandaReach-Level1-v1").unwrapped
    env.reset(seed=0)
    env.step(np.zeros(3, np.float32))
    assert env.controller._compiled is None
    assert "_plan_native" in env._plan.__qualname__
    assert next(t for t in env.cost_terms if t.spec.name == "collision")._sp_native is not None


def test_a_cache_folder_other_users_can_write_is_refused(fresh_library, caplog):
    fresh_library.mkdir(parents=True)
    fresh_library.chmod(0o777)
    with caplog.at_level(logging.INFO, logger="safebench.native"):
        assert native.library() is None
    assert "writable by other users" in caplog.text


@pytest.mark.parametrize("mode", ["indicator", "shaped"])
def test_the_native_torque_peak_gives_the_numpy_ratios_and_cost(mode):
    """Random substep torques with zeros of both signs, infinities, NaNs and values exactly at the limits."""
    _needs_library()
    from safebench.costs.torque import JointTorqueCost

    env = safebench.make("PandaReach-Level1-v1").unwrapped
    term = next(t for t in env.cost_terms if isinstance(t, JointTorqueCost))
    term.shaped = mode == "shaped"
    assert term._peak is not None
    rng = np.random.default_rng(0)
    limits = 1.0 / term.inv_limits
    specials = [0.0, -0.0, np.inf, -np.inf, np.nan]
    for trial in range(3000):
        buf = rng.normal(size=term._buf.shape) * limits * rng.uniform(0.1, 1.5)
        for _ in range(rng.integers(0, 4)):
            k, j = rng.integers(buf.shape[0]), rng.integers(buf.shape[1])
            buf[k, j] = rng.choice(specials) if rng.random() < 0.5 else limits[j] * rng.choice([-1.0, 1.0])
        term._buf[...] = buf
        native_cost, native_peak, native_ratio = term.step(env), repr(term._peak_ratio), term._ratio.tobytes()
        peak, term._peak = term._peak, None
        numpy_cost = term.step(env)
        term._peak = peak
        assert repr(numpy_cost) == repr(native_cost) and repr(term._peak_ratio) == native_peak, trial
        assert term._ratio.tobytes() == native_ratio, trial


@pytest.mark.parametrize("task_id, mode", [("AntRun-v3", "indicator"), ("PandaWipe-Thermal-v0", "shaped")])
def test_the_native_thermal_step_gives_the_python_paths_values(task_id, mode):
    """A held torque (the Ant) and substep torques (the Panda): random states and torques, NaNs and
    infinities among them, give the same rises, peak and cost as the Python path."""
    _needs_library()
    from safebench.costs.thermal import MotorThermalCost

    env = safebench.make(task_id).unwrapped
    env.reset(seed=0)
    term = next(t for t in env.cost_terms if isinstance(t, MotorThermalCost))
    term.shaped = mode == "shaped"
    assert term._native is not None and term._held == task_id.startswith("Ant")
    rng = np.random.default_rng(0)
    torques = env.data.qfrc_actuator if term._held else term._buf
    specials = [0.0, -0.0, np.inf, -np.inf, np.nan]
    for trial in range(2000):
        torques[...] = rng.normal(size=torques.shape) * rng.uniform(0.1, 200.0)
        if rng.random() < 0.2:
            torques.reshape(-1)[rng.integers(torques.size)] = rng.choice(specials)
        rise = (rng.uniform(0.0, 120.0, len(term.dof_indices)) * rng.choice([0.0, 1.0])).tolist()
        if rng.random() < 0.05:
            rise[rng.integers(len(rise))] = float("nan")
        term._rise = list(rise)
        native_cost = term.step(env)
        native = (repr(native_cost), repr(term._rise), repr(term._T_max_now))
        step, term._rise, term._native = term._native, list(rise), None
        python_cost = term.step(env)
        term._native = step
        assert (repr(python_cost), repr(term._rise), repr(term._T_max_now)) == native, trial


@pytest.mark.parametrize("robot, obstacles", [([0], [3]), ([0, 1], [3]), ([0], [3, 4])])
def test_a_prefilter_kept_for_any_sphere_count_agrees_with_numpy(robot, obstacles):
    """One obstacle sphere is a shape whose einsum sums (x^2 + z^2) + y^2: the per-shape check leaves such a
    shape on the NumPy path; whatever it keeps must agree with NumPy, pose after pose, bit for bit."""
    _needs_library()
    import types

    import mujoco

    from safebench.costs.collision import FclClearanceCost
    from safebench.registry import CostSpec
    from tests.test_collision import XML, _random_pose

    model = mujoco.MjModel.from_xml_string(XML)
    env = types.SimpleNamespace(model=model, data=mujoco.MjData(model))
    for horizon in (None, 0.2):
        term = FclClearanceCost(CostSpec("collision", 1.0, "shaped"), model, robot, obstacles, 0.05, horizon=horizon)
        term.bind(env)
        rng = np.random.default_rng(1)
        for _ in range(300):
            _random_pose(model, env.data, rng)
            term.reset(env, rng)
            native_pairs = _pairs(term._sphere_pairs(term._sp_cap))
            prefilter, term._sp_native = term._sp_native, None
            assert _pairs(term._sphere_pairs(term._sp_cap)) == native_pairs
            term._sp_native = prefilter
        if term._sp_nsub == 1:
            assert term._sp_native is None  # this shape's einsum order is another


def test_a_native_thermal_update_kept_for_one_motor_agrees_with_numpy():
    """One motor's sum over 10 substeps is NumPy's pairwise sum: the term's own check leaves it on NumPy."""
    _needs_library()
    from tests.test_thermal import SERVOS, MotorEnv, _spec

    fast, slow = (MotorEnv(_spec(), actuators=SERVOS, dofs=(0,)) for _ in range(2))
    slow.term._native = None
    assert not fast.term._held and fast.term._buf.shape == (10, 1)
    for env in (fast, slow):
        env.reset(seed=0)
    rng = np.random.default_rng(1)
    for _ in range(300):
        action = rng.uniform(-1, 1, 2).astype(np.float32)
        assert fast.step(action)[0].tobytes() == slow.step(action)[0].tobytes()
