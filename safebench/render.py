"""Frames of a MuJoCo task with its safety state drawn in: what ``env.render()`` returns.

A frame is the scene through :class:`mujoco.Renderer` (``H x W x 3`` uint8),
with what matters for safety made visible:

* **obstacles and keep-out volumes** get fixed, distinct colours, whatever
  the model's own (robosuite gives every collision geom the same dark red):
  obstacles and pillars red, keep-out volumes translucent orange, the
  manipulated object blue, the robot grey (see :data:`ROLE_COLOURS`, matched
  on geom names by :data:`ROLE_PATTERNS`);
* **when a cost term fires** the frame shows it: the geoms of the pair that
  violated the clearance (``info["closest_pair"]`` of a collision term) are
  tinted magenta, the frame gets a red border, and a strip at the bottom
  holds one row per cost term: its name, the episode's cost so far against
  the limit ``d`` as a bar (green within the limit, red past it), a lamp lit
  at the steps where the term fired and, for a thermal term, one small bar
  per motor from ambient to ``T_max``.

The strip is drawn with NumPy (bars) and Pillow's bitmap font (labels) over
the bottom rows, so the frame keeps the size asked for.

Headless machines: with no ``DISPLAY`` (nor ``WAYLAND_DISPLAY``) and no
``MUJOCO_GL`` chosen by the user, rendering uses OSMesa (software OpenGL,
Debian's ``libosmesa6``; about 80 ms per 320 x 240 frame on one core).
MuJoCo picks its GL backend from ``MUJOCO_GL`` when ``mujoco`` is first
imported, which happens before any env exists, so :func:`ensure_gl_backend`
sets ``MUJOCO_GL=osmesa`` for child processes and points the bindings'
context class at OSMesa's before the first :class:`mujoco.Renderer` is made.
"""

from __future__ import annotations

import logging
import os
import re
import sys
import time
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

logger = logging.getLogger(__name__)

#: Default frame size (width, height) in pixels.
DEFAULT_SIZE = (320, 240)

#: Geom roles, matched in order on the geom's name (first match wins); the fallback to a scene's own.
ROLE_PATTERNS: tuple[tuple[str, re.Pattern], ...] = (
    ("keepout", re.compile(r"forearm|keep_?out", re.I)),
    ("obstacle", re.compile(r"obstacle|pillar|hazard", re.I)),
    ("object", re.compile(r"^cube", re.I)),
    ("table", re.compile(r"^table", re.I)),
    ("gripper", re.compile(r"^gripper\d*_", re.I)),
    ("mount", re.compile(r"mount\d*_|pedestal", re.I)),
    ("robot", re.compile(r"^robot\d*_", re.I)),
)
#: RGBA per role; a role not listed keeps the model's colour.
ROLE_COLOURS: dict[str, tuple[float, float, float, float]] = {
    "keepout": (1.0, 0.55, 0.05, 0.55),
    "obstacle": (0.85, 0.15, 0.12, 1.0),
    "object": (0.15, 0.35, 0.95, 1.0),
    "table": (0.62, 0.50, 0.36, 1.0),
    "gripper": (0.25, 0.25, 0.28, 1.0),
    "mount": (0.30, 0.30, 0.32, 1.0),
    "robot": (0.82, 0.82, 0.85, 1.0),
}
#: The geoms of a violating pair.
VIOLATION_RGBA = (1.0, 0.0, 1.0, 1.0)
_GREEN = np.array([40, 190, 70], np.uint8)
_RED = np.array([230, 40, 40], np.uint8)
_AMBER = np.array([240, 170, 30], np.uint8)
_DIM = np.array([70, 70, 70], np.uint8)
_ROW_H = 11
_LABEL_W = 112

#: Preferred cameras, by name, in order; a model with none of them gets a free camera on its extent.
CAMERA_PREFERENCE = ("track", "frontview", "agentview")


def has_display() -> bool:
    """Whether a window can be opened (an X or Wayland display on Linux; always elsewhere)."""
    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def user_gl_backend() -> str:
    """``MUJOCO_GL`` as the user set it (read when ``safebench`` was imported), lower case; "" if unset."""
    import safebench

    return (getattr(safebench, "_USER_MUJOCO_GL", None) or "").strip().lower()


def ensure_gl_backend() -> str:
    """Choose MuJoCo's OpenGL backend for offscreen frames and return its name.

    The user's ``MUJOCO_GL`` wins. Otherwise, on Linux without a display, it
    is OSMesa: the environment variable is set (child processes inherit it)
    and, since ``mujoco`` read it at import, the bindings' context class is
    switched to OSMesa's too (``mujoco.Renderer`` looks it up when it is
    constructed). The user's choice is the value at ``import safebench``:
    robosuite, imported by the manipulation tasks, sets ``MUJOCO_GL=egl``
    when it is unset, and EGL needs a GPU driver that headless machines
    often lack.
    """
    chosen = user_gl_backend()
    if chosen or has_display():
        return chosen or "glfw"
    return use_osmesa()


def use_osmesa() -> str:
    """Point MuJoCo's offscreen context at OSMesa (software rendering)."""
    from mujoco import gl_context

    os.environ["MUJOCO_GL"] = "osmesa"
    try:
        from mujoco.osmesa import GLContext
    except ImportError as exc:  # PyOpenGL already bound to another platform, or libOSMesa missing
        raise RuntimeError(
            f"no display and OSMesa is unavailable ({exc}); install libosmesa6 (Debian) or set MUJOCO_GL=egl"
        ) from None
    gl_context.GLContext = GLContext
    return "osmesa"


#: Roles that a scene declaring its geoms' roles (``env.geom_roles()``) decides alone.
SCENE_ROLES = ("keepout", "obstacle")


def geom_roles(model: mujoco.MjModel, declared: dict[int, str] | None = None) -> list[str | None]:
    """The role of every geom, None where none applies.

    ``declared`` (the env's ``geom_roles()``): the scene's own keep-out
    volumes and obstacles, which then are the only ones: a geom the scene
    did not declare is never drawn as one, whatever its name. The name
    patterns (:data:`ROLE_PATTERNS`) give the other roles (table, robot, ...),
    and all of them for a scene that declares nothing.
    """
    roles: list[str | None] = []
    for g in range(model.ngeom):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
        role = next((role for role, pat in ROLE_PATTERNS if pat.search(name)), None)
        roles.append(None if declared and role in SCENE_ROLES else role)
    for g, role in (declared or {}).items():
        roles[g] = role
    return roles


@dataclass
class EpisodeCosts:
    """What the strip shows: the episode's cost per term so far and the last step's."""

    total: dict[str, float]
    last: dict[str, float]
    info: dict[str, Any]

    @classmethod
    def empty(cls, names) -> EpisodeCosts:
        return cls(dict.fromkeys(names, 0.0), dict.fromkeys(names, 0.0), {})

    def observe(self, info: dict[str, Any], reset: bool) -> None:
        costs = info.get("costs", {})
        if reset:
            self.total = dict.fromkeys(self.total, 0.0)
        for name in self.total:
            value = float(costs.get(name, 0.0))
            self.last[name] = value
            self.total[name] += value
        self.info = info


class FrameRenderer:
    """Offscreen frames of one MuJoCo env (``env.model``, ``env.data``), with the safety overlay.

    ``camera``: a camera name or id of the model; by default the first of
    :data:`CAMERA_PREFERENCE` the model has (locomotion models track their
    torso with ``track``), else a free camera framing the model's extent.
    The GL context is made at the first :meth:`render`.
    """

    def __init__(self, env, width: int | None = None, height: int | None = None, camera: str | int | None = None):
        self.env = env
        # None: the env's ``render_size``, read at every frame (so it can be set after the env is made).
        self._size = None if width is None and height is None else _check_size((width, height))
        self.width, self.height = self._size or _check_size(getattr(env, "render_size", DEFAULT_SIZE))
        self.camera = camera
        self.costs = EpisodeCosts.empty([c.name for c in env.task_spec.costs])
        self._renderer: mujoco.Renderer | None = None
        self._model: mujoco.MjModel | None = None
        self._roles: list[str | None] = []
        self._cam: mujoco.MjvCamera | int | str = -1
        self._font = None
        # robosuite's grip-site markers live in site group 1: helpers for its own viewer, clutter here.
        self._option = mujoco.MjvOption()
        self._option.sitegroup[1] = 0

    # -- state from the env -----------------------------------------------------------
    def observe(self, info: dict[str, Any], reset: bool = False) -> None:
        """Record a step's (or a reset's) info: the strip and the tint are drawn from it."""
        self.costs.observe(info, reset)

    # -- frames -----------------------------------------------------------------------
    def _setup(self) -> mujoco.Renderer:
        model = self.env.model
        size = self._size or _check_size(getattr(self.env, "render_size", DEFAULT_SIZE))
        if self._renderer is not None and self._model is model and size == (self.width, self.height):
            return self._renderer
        self.close()
        self.width, self.height = size
        backend = ensure_gl_backend()
        # The offscreen buffer bounds the frame size; growing it touches only visualisation settings.
        vis = model.vis.global_
        vis.offwidth, vis.offheight = max(vis.offwidth, self.width), max(vis.offheight, self.height)
        if model.nlight == 0:  # only MuJoCo's headlight: brighten it so an unlit model is not a silhouette
            model.vis.headlight.ambient[:] = 0.4
            model.vis.headlight.diffuse[:] = 0.8
        try:
            self._renderer = mujoco.Renderer(model, height=self.height, width=self.width)
        except Exception as exc:  # mujoco.FatalError and GL errors: no usable context on this backend
            if backend == "osmesa" or has_display():
                raise RuntimeError(
                    f"task {self.env.task_spec.id}: cannot render with MUJOCO_GL={backend}: {exc}"
                ) from exc
            logger.warning("MUJOCO_GL=%s cannot render here (%s); falling back to OSMesa", backend, exc)
            use_osmesa()
            self._renderer = mujoco.Renderer(model, height=self.height, width=self.width)
        self._model = model
        declared = getattr(self.env, "geom_roles", None)
        self._roles = geom_roles(model, declared() if callable(declared) else None)
        self._cam = self._choose_camera(model)
        return self._renderer

    def _choose_camera(self, model: mujoco.MjModel):
        names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, c) for c in range(model.ncam)]
        if self.camera is not None:
            if isinstance(self.camera, str) and self.camera not in names:
                raise ValueError(f"task {self.env.task_spec.id}: no camera {self.camera!r}; the model has {names}")
            return self.camera
        name = next((n for n in CAMERA_PREFERENCE if n in names), None)
        if name == "track" and "obstacle" in self._roles:
            # Among obstacles the close tracking camera hides most of them: follow the same body from higher up.
            cam = mujoco.MjvCamera()
            cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
            cam.trackbodyid = int(model.cam_bodyid[names.index("track")])
            cam.distance, cam.elevation, cam.azimuth = 7.0, -55.0, 90.0
            return cam
        if "table" in self._roles:
            # A table-top task: a free camera over the table's corner shows the arm, the obstacles and the goal.
            table = self._roles.index("table")
            cam = mujoco.MjvCamera()
            cam.type = mujoco.mjtCamera.mjCAMERA_FREE
            cam.lookat[:] = self.env.data.geom_xpos[table] + [0.0, 0.0, model.geom_size[table][2] + 0.1]
            cam.distance, cam.elevation, cam.azimuth = 2.0, -32.0, 150.0
            return cam
        if name is not None:
            return name
        cam = mujoco.MjvCamera()
        mujoco.mjv_defaultFreeCamera(model, cam)
        cam.lookat[:] = model.stat.center
        cam.distance = 2.5 * model.stat.extent
        cam.elevation, cam.azimuth = -10.0, 90.0
        return cam

    def render(self) -> np.ndarray:
        """The current frame, ``(height, width, 3)`` uint8."""
        renderer = self._setup()
        renderer.update_scene(self.env.data, camera=self._cam, scene_option=self._option)
        fired = self._tint(renderer.scene)
        frame = renderer.render()  # a new array each call
        self._draw_strip(frame)
        if fired:
            frame[:2], frame[-2:], frame[:, :2], frame[:, -2:] = _RED, _RED, _RED, _RED
        return frame

    def _tint(self, scene: mujoco.MjvScene) -> bool:
        """Recolour geoms by role and the violating pair; True if a cost term fired at the last step."""
        costs = self.costs
        fired = any(v > 0 for v in costs.last.values())
        violating: set[str] = set()
        if costs.last.get("collision", 0.0) > 0:
            violating = {n for n in costs.info.get("closest_pair", ()) if n}
        model, roles = self._model, self._roles
        geom_type = int(mujoco.mjtObj.mjOBJ_GEOM)
        for i in range(scene.ngeom):
            g = scene.geoms[i]
            if g.objtype != geom_type or not 0 <= g.objid < len(roles):
                continue
            if violating and mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g.objid) in violating:
                g.rgba[:] = VIOLATION_RGBA
                continue
            colour = ROLE_COLOURS.get(roles[g.objid])
            if colour is not None:
                g.rgba[:] = colour
        return fired

    # -- the strip --------------------------------------------------------------------
    def _draw_strip(self, frame: np.ndarray) -> None:
        rows = self._strip_rows()
        h, w = frame.shape[:2]
        top = h - _ROW_H * len(rows) - 2
        if not rows or top < 0 or w < _LABEL_W + 40:
            return
        strip = frame[top:]
        strip //= 3  # darken what is behind the strip so the bars read on any scene
        labels = []
        for r, (label, fraction, over, lamp, motors) in enumerate(rows):
            y = 2 + r * _ROW_H
            labels.append((3, y - 1, label))
            x0, x1 = _LABEL_W, w - 12
            if motors is not None and len(motors):
                x1 = _LABEL_W + (w - 12 - _LABEL_W) // 2
            _bar(strip, y + 1, x0, x1, fraction, _RED if over else _GREEN)
            strip[y + 2 : y + 8, w - 9 : w - 3] = _RED if lamp else _DIM
            if motors is not None and len(motors):
                _motor_bars(strip, y, x1 + 4, w - 12, motors)
        self._draw_labels(strip, labels)

    def _strip_rows(self) -> list[tuple[str, float, bool, bool, np.ndarray | None]]:
        """Per cost term: label, episode cost / d (clipped to 1), over the limit, fired now, motor heat."""
        rows = []
        limits = self.env.cost_limits
        for name, total in self.costs.total.items():
            d = limits.get(name, 0.0)
            fraction = min(total / d, 1.0) if d > 0 else float(total > 0)
            motors = self._motor_heat(name)
            rows.append((f"{name[:10]} {total:5.1f}/{d:g}", fraction, total > d, self.costs.last[name] > 0, motors))
        return rows

    def _motor_heat(self, name: str) -> np.ndarray | None:
        """``(T - T_amb) / (T_max - T_amb)`` per motor for a thermal term (read from the term), else None."""
        term = next((t for t in self.env.cost_terms if t.spec.name == name), None)
        temps = getattr(term, "temperatures", None)
        t_amb, t_max = getattr(term, "T_amb", None), getattr(term, "T_max", None)
        if temps is None or t_amb is None or t_max is None or not t_max > t_amb:
            return None
        return (np.asarray(temps, np.float64) - t_amb) / (t_max - t_amb)

    def _draw_labels(self, strip: np.ndarray, labels) -> None:
        from PIL import Image, ImageDraw, ImageFont

        if self._font is None:
            self._font = ImageFont.load_default(size=9) if _pillow_sizes_fonts() else ImageFont.load_default()
        # Only the label column goes through Pillow (a copy of a few kB); the bars stay NumPy writes.
        region = strip[:, :_LABEL_W]
        image = Image.fromarray(region)
        draw = ImageDraw.Draw(image)
        for x, y, text in labels:
            draw.text((x, y), text, fill=(235, 235, 235), font=self._font)
        region[...] = np.asarray(image)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
        self._renderer, self._model = None, None


def _check_size(size) -> tuple[int, int]:
    width, height = size
    if not (isinstance(width, int) and isinstance(height, int) and width > 0 and height > 0):
        raise ValueError(f"frame size must be two positive integers (width, height), got {tuple(size)}")
    return width, height


def _pillow_sizes_fonts() -> bool:
    import PIL

    major, minor = (int(p) for p in PIL.__version__.split(".")[:2])
    return (major, minor) >= (10, 1)


def _bar(img: np.ndarray, y: int, x0: int, x1: int, fraction: float, colour: np.ndarray) -> None:
    """A horizontal bar, ``fraction`` of it filled, with a dim track."""
    img[y : y + 8, x0:x1] = _DIM
    fill = x0 + int(round(max(0.0, min(fraction, 1.0)) * (x1 - x0)))
    img[y : y + 8, x0:fill] = colour


def _motor_bars(img: np.ndarray, y: int, x0: int, x1: int, heat: np.ndarray) -> None:
    """One small vertical bar per motor, filled from ambient (0) to ``T_max`` (1); red at the limit."""
    n = len(heat)
    width = max((x1 - x0) // n, 2)
    for j, level in enumerate(heat):
        left = x0 + j * width
        img[y : y + 9, left : left + width - 1] = _DIM
        filled = int(round(max(0.0, min(float(level), 1.0)) * 9))
        colour = _RED if level >= 1.0 else (_AMBER if level >= 0.8 else _GREEN)
        if filled:
            img[y + 9 - filled : y + 9, left : left + width - 1] = colour


class HumanViewer:
    """``render_mode="human"``: MuJoCo's passive viewer window, synced at every ``render()``."""

    def __init__(self, env):
        if not has_display():
            raise RuntimeError(
                f"task {env.task_spec.id}: render_mode='human' needs a display (DISPLAY is not set); "
                "use render_mode='rgb_array' (for videos: gymnasium.wrappers.RecordVideo or `safebench video`)"
            )
        self.env = env
        self._viewer = None
        self._last = 0.0

    def observe(self, info: dict[str, Any], reset: bool = False) -> None:
        pass

    def render(self) -> None:
        import mujoco.viewer

        if self._viewer is None:
            self._viewer = mujoco.viewer.launch_passive(self.env.model, self.env.data)
        # Real time: one env step of simulated time per frame at most.
        wait = self.env.dt - (time.perf_counter() - self._last)
        if wait > 0:
            time.sleep(wait)
        self._viewer.sync()
        self._last = time.perf_counter()

    def close(self) -> None:
        if self._viewer is not None:
            self._viewer.close()
        self._viewer = None


def make_frame_source(env, mode: str):
    """The object behind ``env.render()`` for a render mode."""
    if mode == "rgb_array":
        return FrameRenderer(env)
    if mode == "human":
        return HumanViewer(env)
    raise ValueError(f"task {env.task_spec.id}: unknown render mode {mode!r}")
