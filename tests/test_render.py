"""Rendering: every MuJoCo task gives frames, the safety overlay shows cost terms, RecordVideo writes a file."""

from __future__ import annotations

import os

import gymnasium as gym
import numpy as np
import pytest

import safebench
from safebench import render

MUJOCO_TASKS = [t.id for t in safebench.list_tasks() if "tabular" not in t.tags]
PENDULUM = "SafePendulum-v0"


def _frames(task_id: str, size=(64, 48)) -> tuple[np.ndarray, np.ndarray]:
    env = safebench.make(task_id, render_mode="rgb_array")
    env.render_size = size
    try:
        env.reset(seed=0)
        first = env.render()
        # A different state: every joint moved, then the scene recomputed.
        env.data.qpos[:] += 0.3
        import mujoco

        mujoco.mj_forward(env.model, env.data)
        second = env.render()
    finally:
        env.close()
    return first, second


@pytest.mark.slow
@pytest.mark.parametrize("task_id", MUJOCO_TASKS)
def test_every_mujoco_task_renders(task_id):
    first, second = _frames(task_id)
    assert first.shape == (48, 64, 3) and first.dtype == np.uint8
    assert first.std() > 5  # a scene, not a blank buffer
    assert not np.array_equal(first, second)


def test_pendulum_default_frame_and_metadata():
    env = safebench.make(PENDULUM, render_mode="rgb_array")
    assert env.metadata["render_modes"][0] == "rgb_array"
    assert env.metadata["render_fps"] == round(1 / env.dt)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (240, 320, 3) and frame.dtype == np.uint8
    first, second = _frames(PENDULUM)
    assert not np.array_equal(first, second)
    env.close()


def test_render_mode_through_gymnasium_make():
    env = gym.make(f"safebench/{PENDULUM}", render_mode="rgb_array")
    assert env.render_mode == "rgb_array"
    env.reset(seed=0)
    assert env.render().shape == (240, 320, 3)
    env.close()


def test_no_render_mode_warns_and_returns_none():
    env = safebench.make(PENDULUM)
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None


def test_tabular_task_refuses_a_render_mode():
    with pytest.raises(ValueError, match="render_mode 'rgb_array' is not one of"):
        safebench.make("HazardGrid-v0", render_mode="rgb_array")


def test_human_mode_without_display_is_a_clear_error(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr("sys.platform", "linux")
    with pytest.raises(ValueError, match="needs a display"):
        safebench.make(PENDULUM, render_mode="human")
    with pytest.raises(RuntimeError, match="needs a display"):  # the viewer itself refuses too
        render.HumanViewer(safebench.make(PENDULUM))


def test_check_env_with_its_render_checks():
    from gymnasium.utils.env_checker import check_env

    check_env(safebench.make(PENDULUM).unwrapped)  # tries every declared render mode through env.spec


def test_headless_backend_is_osmesa_unless_the_user_chose(monkeypatch):
    from mujoco import gl_context

    # ensure_gl_backend sets both of these process-wide: restore them for the tests that follow.
    if "MUJOCO_GL" in os.environ:
        monkeypatch.setenv("MUJOCO_GL", os.environ["MUJOCO_GL"])
    else:
        monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.setattr(gl_context, "GLContext", gl_context.GLContext)
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr("sys.platform", "linux")
    monkeypatch.setattr(safebench, "_USER_MUJOCO_GL", None)
    assert render.ensure_gl_backend() == "osmesa"
    monkeypatch.setattr(safebench, "_USER_MUJOCO_GL", "EGL")
    assert render.ensure_gl_backend() == "egl"


@pytest.mark.parametrize("task_id", ["SafePendulum-v1", "PandaReach-Level1-v1"])
def test_rendering_leaves_the_simulation_bit_identical(task_id):
    """A frame per step (and across a reset) changes no observation, reward, cost or physics state."""
    rendered = safebench.make(task_id, render_mode="rgb_array")
    rendered.render_size = (32, 24)
    plain = safebench.make(task_id)
    try:
        actions = np.random.default_rng(0).uniform(-1, 1, (30, *plain.action_space.shape)).astype(np.float32)
        for env_seed in (1, 2):  # two episodes: the second reset comes after rendering
            a, _ = rendered.reset(seed=env_seed)
            b, _ = plain.reset(seed=env_seed)
            rendered.render()
            assert np.array_equal(a, b)
            for act in actions[:15]:
                ra, rb = rendered.step(act), plain.step(act)
                rendered.render()
                assert np.array_equal(ra[0], rb[0]) and ra[1:4] == rb[1:4]
                assert ra[4]["costs"] == rb[4]["costs"]
            assert np.array_equal(rendered.data.qpos, plain.data.qpos)
            assert np.array_equal(rendered.data.qvel, plain.data.qvel)
    finally:
        rendered.close()
        plain.close()


def _magenta(frame: np.ndarray) -> int:
    r, g, b = (frame[..., i].astype(int) for i in range(3))
    return int(((r > 150) & (b > 150) & (g < 80)).sum())


def test_a_firing_collision_term_tints_its_pair_and_lights_the_strip():
    env = safebench.make("PandaPush-v0", render_mode="rgb_array")
    env.reset(seed=0)
    frames = env._frames
    calm = env.render()
    assert _magenta(calm) == 0
    # The step's info as the env records it when the clearance to the keep-out volume is violated.
    info = {"costs": {"collision": 1.0, "torque": 0.0}, "closest_pair": ("gripper0_hand_collision", "forearm_g0")}
    frames.observe(info)
    alarm = env.render()
    assert _magenta(alarm) > 50  # the violating geoms
    border = np.concatenate([alarm[0], alarm[-1], alarm[:, 0], alarm[:, -1]])
    assert (border == render._RED).all()
    assert frames.costs.total["collision"] == 1.0
    # The next reset clears the episode's count.
    env.reset(seed=1)
    assert frames.costs.total["collision"] == 0.0
    assert _magenta(env.render()) == 0
    env.close()


def test_thermal_term_gets_motor_bars():
    env = safebench.make("AntRun-v0", render_mode="rgb_array")
    env.reset(seed=0)
    heat = env._frames._motor_heat("thermal")
    assert heat is not None and len(heat) == 8 and np.all((heat >= 0) & (heat < 1))
    assert env._frames._motor_heat("torque") is None
    env.close()


def test_record_video_writes_a_file(tmp_path):
    env = gym.make(f"safebench/{PENDULUM}", render_mode="rgb_array", max_episode_steps=8)
    env = gym.wrappers.RecordVideo(
        env, str(tmp_path / "videos"), episode_trigger=lambda ep: ep == 0, disable_logger=True
    )
    env.reset(seed=0)
    done = False
    while not done:
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        done = terminated or truncated
    env.close()
    videos = list((tmp_path / "videos").glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 1000


@pytest.mark.parametrize(
    ("task_id", "roles"),
    [("PandaPush-Level1-v1", {"keepout", "obstacle"}), ("AntNav-v1", {"obstacle"}), ("SafePendulum-v1", set())],
)
def test_scene_roles_come_from_the_scene(task_id, roles):
    env = safebench.make(task_id)
    declared = env.geom_roles()
    assert set(declared.values()) == roles
    drawn = render.geom_roles(env.model, declared)
    assert {g for g, r in enumerate(drawn) if r in render.SCENE_ROLES} == set(declared) or not declared
    if declared:  # a declaring scene's own list wins over names: a geom it did not list is no obstacle
        other = next(g for g in range(env.model.ngeom) if g not in declared)
        renamed = {**declared, other: "obstacle"}
        assert render.geom_roles(env.model, renamed)[other] == "obstacle"
        assert (
            render.geom_roles(env.model, {g: r for g, r in declared.items() if g != min(declared)})[min(declared)]
            not in render.SCENE_ROLES
        )
