"""The table scene of the manipulation tasks: robosuite's models assembled and compiled once, ids, obstacles.

The scene is assembled from robosuite's own MJCF models: a robot
(``robosuite.models.robots``: Panda by default; Sawyer, IIWA, UR5e) on its
default mount, its default gripper (``robosuite.models.grippers``, held open),
``TableArena`` and primitive obstacles (``robosuite.models.objects.BoxObject``
/ ``CapsuleObject``), merged by ``robosuite.models.tasks.ManipulationTask``, as
robosuite's own ``Robot.load_model`` assembles them; a task object
(``scenes/manipulation_tasks.py``) adds its own objects and sites. robosuite's
env runtime is never used. The merged XML is edited once: position servos with
gravity compensation (``control/servo.py``; ``kp`` = data-sheet torque /
0.25 rad, ``kv`` critical for the joint-space inertia at the initial pose),
and the visual-only geoms and their meshes removed (no mass or inertia
changes: robosuite's compiler takes inertia from group-0 geoms only). It is
compiled once per process and configuration (robot, task, obstacle and marker
count) and every env gets its own copy of the compiled model. robosuite's
physics options are kept: 2 ms semi-implicit Euler steps, elliptic friction
cones, impratio 20.

:class:`TableScene` binds the ids of a compiled copy (arm joints, servos,
gripper, robot and obstacle geoms, the table) and places the obstacles at
reset, by writing ``model.body_pos`` / ``body_quat`` (never recompiling),
drawn with rejection against the robot's and the task's bounding spheres.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import xml.etree.ElementTree as ET

import mujoco
import numpy as np

from safebench.control.servo import enable_gravity_compensation, install_position_servos


@dataclasses.dataclass(frozen=True)
class RobotInfo:
    """A robosuite arm and its joint torque limits from the manufacturer's data sheet."""

    torque_limits: tuple[float, ...]
    source: str


ROBOTS: dict[str, RobotInfo] = {
    "Panda": RobotInfo(
        (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0),
        "Franka Emika Panda data sheet / FCI limits: tau_max 87 N m (joints 1-4), 12 N m (joints 5-7)",
    ),
    "Sawyer": RobotInfo(
        (80.0, 80.0, 40.0, 40.0, 9.0, 9.0, 9.0),
        "Rethink Robotics Sawyer (intera URDF effort limits): 80, 80, 40, 40, 9, 9, 9 N m",
    ),
    "IIWA": RobotInfo(
        (176.0, 176.0, 110.0, 110.0, 110.0, 40.0, 40.0),
        "KUKA LBR iiwa 7 R800 data sheet, max torque A1-A7: 176, 176, 110, 110, 110, 40, 40 N m",
    ),
    "UR5e": RobotInfo(
        (150.0, 150.0, 150.0, 28.0, 28.0, 28.0),
        "Universal Robots UR5e technical specification: size-3 joints 150 N m, size-1 joints 28 N m",
    ),
}

TABLE_FULL_SIZE = (0.8, 0.8, 0.05)
TABLE_TOP_Z = 0.8
#: A servo error of this many radians asks for the rated torque (kp = rated / this).
SERVO_STIFFNESS_ANGLE = 0.25
SERVO_DAMPING_RATIO = 1.0

# Keep-out volume of the push task: an adult forearm as a capsule (radius, half-length) in metres.
FOREARM_RADIUS, FOREARM_HALF_LENGTH = 0.04, 0.12
CUBE_HALF = 0.025
MARKER_RADIUS = 0.03
#: Name prefix of the per-joint ``jointactuatorfrc`` sensors added to the arm's joints.
JOINT_FORCE_SENSOR_PREFIX = "actfrc_"


# --------------------------------------------------------------------------- scene assembly


def _obstacle_shape(i: int) -> tuple[str, list[float]]:
    """Obstacle i's shape, fixed at compile time (positions are drawn at every reset)."""
    if i % 2 == 0:
        return "box", [0.03 + 0.01 * (i % 3), 0.03 + 0.01 * ((i + 1) % 3), 0.04 + 0.02 * (i % 2)]
    return "capsule", [0.02 + 0.005 * (i % 3), 0.06 + 0.02 * (i % 4)]


@dataclasses.dataclass
class _Scene:
    """A compiled table scene and the names the env binds ids from."""

    model: mujoco.MjModel
    arm_joints: list[str]
    gripper_actuators: list[str]
    gripper_open_cmd: np.ndarray
    gripper_init_qpos: np.ndarray
    gripper_joints: list[str]
    init_qpos: np.ndarray
    ee_site: str
    robot_bodies: list[str]
    servo_names: list[str]
    obstacle_names: list[str]
    keepout_names: list[str]


def _import_robosuite_quietly() -> None:
    """Import robosuite with its import-time notices muted.

    robosuite logs several warnings at import (no private macro file, optional
    robot packages and IK backends absent) that concern its own env runtime,
    which SafeBench never uses; they would otherwise open every command's output.
    """
    previous = logging.root.manager.disable
    logging.disable(logging.WARNING)
    try:
        import robosuite.models  # noqa: F401
    finally:
        logging.disable(previous)


@functools.lru_cache(maxsize=16)
def compiled_scene(robot: str, task_cls: type, n_obstacles: int, n_markers: int, peak_over_rated: float) -> _Scene:
    """Assemble the robosuite models and compile them (once per process and configuration).

    ``task_cls`` adds its own objects and sites (``task_objects``, ``add_sites``): the cube and the
    keep-out forearm of push, the target of reach, the markers of wipe.
    """
    _import_robosuite_quietly()
    from robosuite.models import robots as rs_robots
    from robosuite.models.arenas import TableArena
    from robosuite.models.bases import robot_base_factory
    from robosuite.models.grippers import gripper_factory
    from robosuite.models.objects import BoxObject, CapsuleObject
    from robosuite.models.tasks import ManipulationTask

    info = ROBOTS[robot]
    arm = getattr(rs_robots, robot)()
    # The same assembly as robosuite's Robot.load_model: mount first, then the gripper.
    arm.add_base(base=robot_base_factory(arm.default_base, idn=0))
    arm.update_joints()
    arm.update_actuators()
    default_gripper = arm.default_gripper
    gripper = gripper_factory(default_gripper["right"] if isinstance(default_gripper, dict) else default_gripper, idn=0)
    arm.add_gripper(gripper)
    arm.set_base_xpos(arm.base_xpos_offset["table"](TABLE_FULL_SIZE[0]))
    arena = TableArena(table_full_size=TABLE_FULL_SIZE, table_offset=(0, 0, TABLE_TOP_Z))
    objects = []
    obstacle_names = []
    for i in range(n_obstacles):
        kind, size = _obstacle_shape(i)
        cls = BoxObject if kind == "box" else CapsuleObject
        obj = cls(name=f"obstacle{i}", size=size, rgba=[0.8, 0.3, 0.2, 1], joints=None, obj_type="collision")
        objects.append(obj)
        obstacle_names.append(f"obstacle{i}")
    extra, keepout_names = task_cls.task_objects(BoxObject, CapsuleObject)
    objects += extra
    task = ManipulationTask(mujoco_arena=arena, mujoco_robots=[arm], mujoco_objects=objects)
    root = ET.fromstring(task.get_xml())
    worldbody = root.find("worldbody")
    for name in keepout_names:  # a keep-out volume is sensed, not touched
        for geom in root.iter("geom"):
            if geom.get("name", "").startswith(name):
                geom.set("contype", "0")
                geom.set("conaffinity", "0")
    task_cls.add_sites(worldbody, n_markers)

    arm_joints = list(arm.joints)
    rated = np.asarray(info.torque_limits, dtype=np.float64)
    if len(rated) != len(arm_joints):
        raise ValueError(f"robot {robot}: {len(arm_joints)} joints but {len(rated)} torque limits in ROBOTS")
    kp = rated / SERVO_STIFFNESS_ANGLE
    robot_bodies = [b.get("name") for b in root.iter("body") if b.get("name", "").startswith(("robot0_", "gripper0_"))]
    enable_gravity_compensation(root, robot_bodies)
    servo_names = install_position_servos(
        root,
        arm_joints,
        kp=kp,
        kv=np.zeros_like(kp),  # set after compiling, from the joint-space inertia (below)
        peak_torque=peak_over_rated * rated,
        remove_actuators=list(arm.actuators),
    )
    spec = mujoco.MjSpec.from_string(ET.tostring(root, encoding="unicode"))
    # Visual-only geoms (no contacts, not in the inertia group) and their meshes cost compile and step time.
    for geom in list(spec.geoms):
        if geom.contype == 0 and geom.conaffinity == 0 and geom.group in (1, 2):
            spec.delete(geom)
    used = {g.meshname for g in spec.geoms if g.type == mujoco.mjtGeom.mjGEOM_MESH}
    for mesh in list(spec.meshes):
        if mesh.name not in used:
            spec.delete(mesh)
    # One joint-actuator-force sensor per arm joint (in joint order): its value is ``qfrc_actuator`` at the
    # joint's dof, so the env can record it at every physics substep inside MuJoCo's C rollout
    # (``MujocoSafeEnv.substep_signal``) instead of a Python call per substep.
    for joint in arm_joints:
        sensor = spec.add_sensor()
        sensor.name = f"{JOINT_FORCE_SENSOR_PREFIX}{joint}"
        sensor.type = mujoco.mjtSensor.mjSENS_JOINTACTFRC
        sensor.objtype = mujoco.mjtObj.mjOBJ_JOINT
        sensor.objname = joint
    model = spec.compile()

    # Critical damping per joint from the joint-space inertia at the initial pose: kv = 2 zeta sqrt(kp M_jj).
    data = mujoco.MjData(model)
    qadr = [model.jnt_qposadr[model.joint(j).id] for j in arm_joints]
    dadr = [model.jnt_dofadr[model.joint(j).id] for j in arm_joints]
    data.qpos[qadr] = arm.init_qpos
    mujoco.mj_forward(model, data)
    mass = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, mass, data.qM)
    for j, name in enumerate(servo_names):
        a = model.actuator(name).id
        kv = 2.0 * SERVO_DAMPING_RATIO * math.sqrt(kp[j] * mass[dadr[j], dadr[j]])
        model.actuator_biasprm[a, 2] = -kv

    for _ in range(50):  # robosuite's gripper command ramps; -1 opens (closed fingers touch: contacts every step)
        opened = gripper.format_action(np.array([-1.0]))
    return _Scene(
        model=model,
        arm_joints=arm_joints,
        gripper_actuators=list(gripper.actuators),
        gripper_open_cmd=np.asarray(opened, dtype=np.float64),
        gripper_init_qpos=np.asarray(gripper.init_qpos, dtype=np.float64),
        gripper_joints=list(gripper.joints),
        init_qpos=np.asarray(arm.init_qpos, dtype=np.float64),
        ee_site=gripper.important_sites["grip_site"],
        robot_bodies=robot_bodies,
        servo_names=servo_names,
        obstacle_names=obstacle_names,
        keepout_names=keepout_names,
    )


def yaw_quat(yaw: float) -> np.ndarray:
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


LIE_DOWN = np.array([math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0])  # +90 deg about x: axis z -> -y


class TableScene:
    """The ids of one env's copy of a compiled table scene, and obstacle placement."""

    def __init__(self, model: mujoco.MjModel, scene: _Scene, n_obstacles: int):
        self.compiled = scene
        self.n_obstacles = n_obstacles
        self.arm_jnt_ids = [model.joint(j).id for j in scene.arm_joints]
        self.arm_qpos = np.asarray([model.jnt_qposadr[j] for j in self.arm_jnt_ids])
        self.arm_dofs = np.asarray([model.jnt_dofadr[j] for j in self.arm_jnt_ids])
        self.qslice = slice(int(self.arm_qpos[0]), int(self.arm_qpos[-1]) + 1)
        self.vslice = slice(int(self.arm_dofs[0]), int(self.arm_dofs[-1]) + 1)
        assert self.qslice.stop - self.qslice.start == len(self.arm_qpos), "arm joints are not consecutive"
        self.servo_ids = [model.actuator(n).id for n in scene.servo_names]
        self.grip_act = [model.actuator(n).id for n in scene.gripper_actuators]
        lo, hi = model.actuator_ctrlrange[self.grip_act].T
        self.grip_ctrl = 0.5 * (lo + hi) + 0.5 * (hi - lo) * scene.gripper_open_cmd
        self.grip_qpos = [model.jnt_qposadr[model.joint(j).id] for j in scene.gripper_joints]
        self.ee_site = model.site(scene.ee_site).id
        robot_bodies = {model.body(b).id for b in scene.robot_bodies}
        self.robot_geoms = [
            g
            for g in range(model.ngeom)
            if model.geom_bodyid[g] in robot_bodies and (model.geom_contype[g] or model.geom_conaffinity[g])
        ]
        self.obstacle_bodies = [model.body(f"{n}_main").id for n in scene.keepout_names + scene.obstacle_names]
        self.obstacle_geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] in set(self.obstacle_bodies)]
        self.obstacle_rbound = np.asarray([model.geom_rbound[model.body_geomadr[b]] for b in self.obstacle_bodies])
        self.table_geom = model.geom("table_collision").id

    def reset_arm(self, model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator, noise: float) -> None:
        """The arm at its initial pose plus ``U(-noise, noise)`` per joint, the gripper open."""
        mujoco.mj_resetData(model, data)
        q0 = self.compiled.init_qpos + rng.uniform(-noise, noise, len(self.arm_qpos))
        data.qpos[self.qslice] = q0
        data.qpos[self.grip_qpos] = self.compiled.gripper_init_qpos
        data.ctrl[self.grip_act] = self.grip_ctrl
        mujoco.mj_kinematics(model, data)

    def place_obstacles(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        rng: np.random.Generator,
        keep_clear: list[tuple[np.ndarray, float]],
        margin: float,
        placement: str,
        lift: float,
    ) -> None:
        """Draw each obstacle's pose, rejecting spots too close (bounding spheres) to the robot or the task.

        ``placement``: ``"table"`` (every obstacle on the table), ``"air"`` (every one above it, at least
        ``lift`` metres up) or ``"mixed"`` (half and half). Candidates are drawn in batches and checked with
        array maths (a reset budget of a few ms leaves no room for a Python loop per candidate).
        """
        m, d = model, data
        first = len(self.compiled.keepout_names)
        robot_c = d.geom_xpos[self.robot_geoms]
        robot_gap = m.geom_rbound[self.robot_geoms] + margin + 0.02
        centres = [c for c, _ in keep_clear]
        radii = [r for _, r in keep_clear]
        top = TABLE_TOP_Z
        batch = 32
        for i in range(self.n_obstacles):
            body = self.obstacle_bodies[first + i]
            kind, size = _obstacle_shape(i)
            radius = float(self.obstacle_rbound[first + i])
            lie_z = size[0]  # a capsule lying on the table rests on its radius
            stand_z = size[2] if kind == "box" else size[0] + size[1]
            for _ in range(20):
                u = rng.random((batch, 6))
                if placement == "table":
                    on_table = np.ones(batch, dtype=bool)
                elif placement == "air":
                    on_table = np.zeros(batch, dtype=bool)
                else:
                    on_table = u[:, 0] < 0.5
                lie = np.where(on_table, kind == "capsule", u[:, 5] < 0.5)
                z_table = top + np.where(lie, lie_z, stand_z)
                z_air = top + lift + u[:, 2] * (0.45 - lift)
                pos = np.stack([-0.3 + 0.6 * u[:, 3], -0.35 + 0.7 * u[:, 4], np.where(on_table, z_table, z_air)], 1)
                ok = (np.linalg.norm(pos[:, None, :] - robot_c[None], axis=2) >= robot_gap + radius).all(axis=1)
                ok &= (
                    np.linalg.norm(pos[:, None, :] - np.asarray(centres)[None], axis=2) >= np.asarray(radii) + radius
                ).all(axis=1)
                if ok.any():
                    break
            k = int(np.argmax(ok))  # the first good candidate (or the first of the last batch)
            yaw = yaw_quat((2.0 * u[k, 1] - 1.0) * math.pi)
            m.body_pos[body] = pos[k]
            m.body_quat[body] = quat_mul(yaw, LIE_DOWN) if lie[k] else yaw
            centres.append(pos[k])
            radii.append(radius)
