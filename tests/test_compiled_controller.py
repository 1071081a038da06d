"""The end-effector controller's compiled step (control/compiled.py): the same bits as its NumPy path, and
every way it can be missing falls back to that path."""

from __future__ import annotations

import logging
import shutil

import numpy as np
import pytest

import safebench
from safebench.control import compiled


@pytest.fixture
def fresh_library(monkeypatch, tmp_path):
    """The compiled library looked up again (in an empty cache folder), and again after the test."""
    monkeypatch.setenv("SAFEBENCH_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.delenv("SAFEBENCH_NO_COMPILE", raising=False)
    monkeypatch.setattr(compiled, "_distrusted", [])
    compiled.library.cache_clear()
    yield tmp_path / "cache"
    compiled.library.cache_clear()


def _needs_library():
    if compiled.library() is None:
        pytest.skip("no compiled step on this machine (no C compiler, or SAFEBENCH_NO_COMPILE)")


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler on the PATH")
def test_the_step_is_built_once_into_the_cache_folder(fresh_library):
    assert compiled.library() is not None
    built = sorted(p.name for p in fresh_library.iterdir())
    assert len(built) == 1 and built[0].startswith("ee_step-") and built[0].endswith(".so")  # no temporary left
    compiled.library.cache_clear()
    stamp = (fresh_library / built[0]).stat().st_mtime_ns
    assert compiled.library() is not None  # a second process loads the same file, without compiling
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


def test_no_compile_keeps_the_numpy_path(fresh_library, monkeypatch):
    monkeypatch.setenv("SAFEBENCH_NO_COMPILE", "1")
    env = safebench.make("PandaReach-Level1-v1")
    env.reset(seed=0)
    env.step(np.zeros(3, np.float32))
    assert env.unwrapped.controller._compiled is None
    assert not fresh_library.exists()  # nothing was built


def test_a_failing_compiler_leaves_the_numpy_path_and_says_why(fresh_library, monkeypatch, caplog):
    monkeypatch.setenv("CC", "false")  # a compiler that always fails
    with caplog.at_level(logging.INFO, logger="safebench.control.compiled"):
        env = safebench.make("PandaReach-Level1-v1")
        env.reset(seed=0)
        _, reward, _, _, _ = env.step(np.zeros(3, np.float32))
    assert env.unwrapped.controller._compiled is None and np.isfinite(reward)
    assert "NumPy path" in caplog.text and "false failed" in caplog.text
    assert not any(fresh_library.iterdir())  # no partial library left behind


def test_a_compiled_step_that_disagrees_is_dropped_with_a_warning(fresh_library, monkeypatch):
    _needs_library()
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
