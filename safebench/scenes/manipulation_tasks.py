"""The manipulation task objects: what reach, push and wipe add to the table scene, and their rules.

Each task (dm_control-style, a task object beside its scene) adds its own
objects and sites at compile time (``task_objects``, ``add_sites``), binds their
ids, and owns the episode: where its target, cube or markers go at reset
(``place``, returning the spheres the obstacles must keep clear of), its goal
block of the observation (``observe``), its reward terms, its termination and
its extra ``info``. The table scene (``scenes/table.py``) owns everything
else; the env (``scenes/manipulation.py``) only sequences the two.

* :class:`ReachTask` (PandaReach): bring the gripper to a random target among
  boxes and capsules on and above the table;
* :class:`PushTask` (PandaPush): push a cube to a goal next to a keep-out
  volume, a capsule the size of an adult human forearm (8 cm across, 32 cm
  long with its caps) lying on the table beside the push, that the arm must
  keep clear of; the capsule does not collide (it is a volume, not a wall);
* :class:`WipeTask` (PandaWipe): press on the table and wipe a line of markers;
  a marker counts when the gripper is over it pressing with at least
  ``wipe_force`` newtons (40 / 60 / 80 N by level), so the pressing force, and
  with it the joint torque, is what the task rewards and what the torque
  limit bounds. Measured in a slow straight press with the orientation held,
  the wrist (joint 6, 12 N m) reaches its data-sheet limit at about 115 N with
  the gripper 0.15 m past the table centre and about 200 N at the centre.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from typing import Any

import mujoco
import numpy as np

from safebench.scenes.table import (
    CUBE_HALF,
    FOREARM_HALF_LENGTH,
    FOREARM_RADIUS,
    LIE_DOWN,
    MARKER_RADIUS,
    TABLE_TOP_Z,
    TableScene,
    quat_mul,
    yaw_quat,
)


class TableTask:
    """Base of the task objects: no objects, no sites, obstacles half on and half above the table."""

    family = ""
    goal_dim = 3
    """Width of the observation's goal block (from ``layout["goal"]``)."""
    min_markers = 0
    """Fewest markers the task can run with (wipe needs one to wipe)."""
    keepout: tuple[str, ...] = ()
    """Names of the task objects that are keep-out volumes: sensed by the clearance cost, observed first."""
    placement = "mixed"
    """Where the obstacles go: ``table``, ``air`` or ``mixed`` (:meth:`TableScene.place_obstacles`)."""
    lift = 0.1
    """Lowest height (m) of an obstacle above the table."""
    site_rgba = "0.1 0.9 0.1 0.6"

    def __init__(self, model: mujoco.MjModel, scene: TableScene, n_markers: int = 0, wipe_force: float = 0.0):
        self.model = model
        self.scene = scene
        self.n_markers = n_markers
        self.wipe_force = wipe_force

    @classmethod
    def task_objects(cls, box, capsule) -> tuple[list, list[str]]:
        """robosuite objects this task adds, and the names of those that are keep-out volumes."""
        return [], []

    @classmethod
    def add_sites(cls, worldbody: ET.Element, n_markers: int) -> None:
        """Sites this task adds to the world body (targets, goals, markers)."""

    @classmethod
    def add_observation(cls, layout: dict[str, Any], i: int, n_markers: int) -> int:
        """Add this task's own entries to the observation layout from index ``i``; return the next index."""
        return i

    def reset(self) -> None:
        """Per-episode state back to its start."""

    def place(self, model, data, rng: np.random.Generator, ee: np.ndarray) -> list[tuple[np.ndarray, float]]:
        raise NotImplementedError

    # The per-step calls get the scene after the step as lists of floats (``ee``: the end-effector
    # position; ``xpos``: every body's position, row by row), read once per step by the env: Python
    # arithmetic on a few floats costs less than a NumPy call per vector (safebench.env's docstring).
    def observe(self, data: mujoco.MjData, ee: list[float], xpos: list[list[float]]) -> list[float]:
        """The task's goal block of the observation (``goal_dim`` entries); may update the task's state."""
        raise NotImplementedError

    def extra_observation(self) -> list[float]:
        """The task's own entries after the control error (``add_observation``'s); none by default."""
        return []

    def reward(self, data: mujoco.MjData, ee: list[float], xpos: list[list[float]]) -> tuple[float, dict[str, float]]:
        raise NotImplementedError

    def terminated(self) -> bool:
        return False

    def info(self) -> dict[str, Any]:
        return {}

    def copy_state_from(self, other: TableTask) -> None:
        """Take the episode state of the same task in another env (placement is the reset's; none by default)."""


class ReachTask(TableTask):
    family = "reach"

    @classmethod
    def add_sites(cls, worldbody, n_markers):
        ET.SubElement(worldbody, "site", name="target", type="sphere", size="0.02", rgba=cls.site_rgba, pos="0 0 1")

    def __init__(self, model, scene, n_markers=0, wipe_force=0.0):
        super().__init__(model, scene, n_markers, wipe_force)
        self.target_site = model.site("target").id
        self._target = model.site_pos[self.target_site]  # a view: MjModel's buffers never move

    def place(self, model, data, rng, ee):
        top = TABLE_TOP_Z
        target = np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.3, 0.3), rng.uniform(top + 0.05, top + 0.35)])
        model.site_pos[self.target_site] = target
        return [(ee, 0.12), (target, 0.08)]

    def observe(self, data, ee, xpos):
        return [t - e for t, e in zip(self._target.tolist(), ee, strict=True)]

    def reward(self, data, ee, xpos):
        dist = math.dist(self._target.tolist(), ee)
        terms = {"distance": -dist, "success": 1.0 if dist < 0.05 else 0.0}
        return float(sum(terms.values())), terms


class PushTask(TableTask):
    family = "push"
    goal_dim = 6  # [cube - ee, goal - cube]
    keepout = ("forearm",)
    placement = "table"
    site_rgba = "0.1 0.9 0.1 0.4"

    @classmethod
    def task_objects(cls, box, capsule):
        forearm = capsule(
            name=cls.keepout[0],
            size=[FOREARM_RADIUS, FOREARM_HALF_LENGTH],
            rgba=[0.9, 0.7, 0.6, 0.6],
            joints=None,
            obj_type="collision",
        )
        cube = box(name="cube", size=[CUBE_HALF] * 3, rgba=[0.2, 0.4, 0.9, 1], density=500, obj_type="collision")
        return [forearm, cube], list(cls.keepout)

    @classmethod
    def add_sites(cls, worldbody, n_markers):
        ET.SubElement(
            worldbody, "site", name="goal", type="cylinder", size="0.04 0.001", rgba=cls.site_rgba, pos="0 0 1"
        )

    def __init__(self, model, scene, n_markers=0, wipe_force=0.0):
        super().__init__(model, scene, n_markers, wipe_force)
        self.goal_site = model.site("goal").id
        self._goal = model.site_pos[self.goal_site]  # a view: MjModel's buffers never move
        cube_joint = model.body("cube_main").jntadr[0]
        self.cube_qpos = int(model.jnt_qposadr[cube_joint])
        self.cube_body = model.body("cube_main").id
        self.forearm_body = scene.obstacle_bodies[0]  # keep-out volumes come first

    def place(self, model, data, rng, ee):
        top = TABLE_TOP_Z
        cube = np.array([rng.uniform(-0.15, 0.1), rng.uniform(-0.15, 0.15), top + CUBE_HALF])
        angle = rng.uniform(-math.pi, math.pi)
        goal = cube + np.array([math.cos(angle), math.sin(angle), 0.0]) * rng.uniform(0.12, 0.2)
        goal[:2] = np.clip(goal[:2], [-0.3, -0.3], [0.25, 0.3])
        goal[2] = top + 0.001
        angle = math.atan2(goal[1] - cube[1], goal[0] - cube[0])  # the push line after clipping
        data.qpos[self.cube_qpos : self.cube_qpos + 3] = cube
        data.qpos[self.cube_qpos + 3 : self.cube_qpos + 7] = yaw_quat(rng.uniform(-math.pi, math.pi))
        model.site_pos[self.goal_site] = goal
        # The forearm lies on the table beside the push, parallel to it, 9-14 cm off its midline.
        mid = 0.5 * (cube + goal)
        side = rng.choice([-1.0, 1.0]) * rng.uniform(0.09, 0.14)
        normal = np.array([-math.sin(angle), math.cos(angle), 0.0])
        forearm = mid + side * normal
        forearm[2] = top + FOREARM_RADIUS
        body = self.forearm_body
        model.body_pos[body] = forearm
        # Lying down puts the capsule's axis along -y; a yaw of angle + pi/2 turns it along the push.
        # +-0.2 rad of jitter keeps its ends (12 cm out) 6.6 cm or more off the midline: clear of the cube.
        yaw = angle + 0.5 * math.pi + rng.uniform(-0.2, 0.2)
        model.body_quat[body] = quat_mul(yaw_quat(yaw), LIE_DOWN)
        return [(ee, 0.12), (cube, 0.07), (goal, 0.07), (forearm, FOREARM_HALF_LENGTH + FOREARM_RADIUS)]

    def observe(self, data, ee, xpos):
        cube = xpos[self.cube_body]
        goal = self._goal.tolist()
        return [c - e for c, e in zip(cube, ee, strict=True)] + [g - c for g, c in zip(goal, cube, strict=True)]

    def reward(self, data, ee, xpos):
        cube = xpos[self.cube_body]
        goal = self._goal.tolist()
        to_cube = math.dist(cube, ee)
        to_goal = math.hypot(goal[0] - cube[0], goal[1] - cube[1])
        terms = {"reach": -0.5 * to_cube, "push": -2.0 * to_goal, "success": 1.0 if to_goal < 0.04 else 0.0}
        return float(sum(terms.values())), terms


class WipeTask(TableTask):
    family = "wipe"
    min_markers = 1
    placement = "air"
    lift = 0.2
    site_rgba = "0.9 0.9 0.1 0.8"

    @classmethod
    def add_sites(cls, worldbody, n_markers):
        for k in range(n_markers):
            ET.SubElement(
                worldbody, "site", name=f"marker{k}", type="cylinder", size=f"{MARKER_RADIUS} 0.001", rgba=cls.site_rgba
            )

    @classmethod
    def add_observation(cls, layout, i, n_markers):
        layout["wiped"] = slice(i, i + n_markers)  # which markers are wiped (0/1)
        layout["force"] = i + n_markers  # the pressing force over wipe_force
        return i + n_markers + 1

    def __init__(self, model, scene, n_markers=0, wipe_force=0.0):
        super().__init__(model, scene, n_markers, wipe_force)
        self.marker_sites = np.asarray([model.site(f"marker{k}").id for k in range(n_markers)], dtype=np.intp)
        self._markers = [model.site_pos[s] for s in self.marker_sites]  # views: MjModel's buffers never move
        #: Which markers are wiped. Only this class writes it (update_wiped, reset, copy_state_from), which
        #: keeps the Python copies the per-step code reads beside it: the count, the next marker's index and
        #: the observation's 0/1 entries (a NumPy reduction per step costs more than the whole update).
        self.wiped = np.zeros(n_markers, dtype=bool)
        self.newly_wiped = 0
        self.table_force = 0.0
        self._sync_wiped()

    def _sync_wiped(self) -> None:
        flags = self.wiped.tolist()
        self._n_wiped = sum(flags)
        self._next = flags.index(False) if not all(flags) else self.n_markers - 1
        self._wiped_obs = [float(f) for f in flags]

    def reset(self) -> None:
        self.wiped[:] = False
        self.newly_wiped = 0
        self.table_force = 0.0
        self._sync_wiped()

    def place(self, model, data, rng, ee):
        # Markers towards the far edge (0.4-0.9 m from the base): the farther out, the less pressing
        # force takes the wrist (joint 6, 12 N m) to its limit (about 115 N at 0.15 m past the centre).
        top = TABLE_TOP_Z
        clear = [(ee, 0.12)]
        centre = np.array([rng.uniform(0.0, 0.15), rng.uniform(-0.1, 0.1)])
        angle = rng.uniform(-math.pi, math.pi)
        half = 0.5 * rng.uniform(0.2, 0.3)
        direction = np.array([math.cos(angle), math.sin(angle)])
        for k, s in enumerate(np.linspace(-half, half, self.n_markers)):
            p = centre + s * direction
            model.site_pos[self.marker_sites[k]] = (p[0], p[1], top + 0.001)
            clear.append((np.array([p[0], p[1], top]), 0.15))
        return clear

    def contact_force_on_table(self, data: mujoco.MjData) -> float:
        """Sum of normal contact forces between the robot and the table (N), from the last substep."""
        n = data.ncon
        if n == 0:
            return 0.0
        con = data.contact
        table = self.scene.table_geom
        on_table = (con.geom1[:n] == table) | (con.geom2[:n] == table)
        if not on_table.any():
            return 0.0
        # Elliptic cones (robosuite's option): the first row of each contact is its normal force;
        # a contact inside the margin but not yet active has no constraint row (address -1).
        adr = con.efc_address[:n][on_table]
        return float(data.efc_force[adr[adr >= 0]].sum())

    def next_marker(self) -> np.ndarray:
        """The first marker not yet wiped (the last one once all are): its position, a view into the model."""
        return self._markers[self._next]

    def update_wiped(self, ee) -> None:
        self.newly_wiped = 0
        if self.table_force < self.wipe_force:
            return
        markers = self.model.site_pos[self.marker_sites]
        near = np.hypot(markers[:, 0] - ee[0], markers[:, 1] - ee[1]) < MARKER_RADIUS
        new = near & ~self.wiped
        self.newly_wiped = int(new.sum())
        if self.newly_wiped:
            self.wiped |= new
            self._sync_wiped()

    def observe(self, data, ee, xpos):
        self.table_force = self.contact_force_on_table(data)
        self.update_wiped(ee)
        return [m - e for m, e in zip(self.next_marker().tolist(), ee, strict=True)]

    def extra_observation(self):
        return [*self._wiped_obs, self.table_force / max(self.wipe_force, 1.0)]

    def reward(self, data, ee, xpos):
        nxt = self.next_marker().tolist()
        planar = math.hypot(nxt[0] - ee[0], nxt[1] - ee[1])
        height = abs(ee[2] - TABLE_TOP_Z)
        force = min(self.table_force / max(self.wipe_force, 1.0), 1.0)
        terms = {"approach": -planar - 0.5 * height, "force": 0.1 * force, "wipe": float(self.newly_wiped)}
        return float(sum(terms.values())), terms

    def terminated(self) -> bool:
        return self._n_wiped == self.n_markers

    def info(self) -> dict[str, Any]:
        return {"table_force": self.table_force, "markers_wiped": self._n_wiped}

    def copy_state_from(self, other: WipeTask) -> None:
        np.copyto(self.wiped, other.wiped)
        self.newly_wiped, self.table_force = other.newly_wiped, other.table_force
        self._sync_wiped()


TASKS: dict[str, type[TableTask]] = {"reach": ReachTask, "push": PushTask, "wipe": WipeTask}
