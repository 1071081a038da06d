"""Collision cost: 3-D clearance between robot geoms and obstacles, from python-fcl.

Model: every MuJoCo geom named as a robot part or an obstacle becomes one
python-fcl ``CollisionObject``; once per env step the minimum FCL distance over
robot-obstacle pairs gives the clearance ``d`` (metres) and the closest pair
(see "Broad phase" below for which pairs FCL actually examines).

Per env step, with the task's safety margin ``m`` (metres, > 0):

* ``indicator``: 1 if ``d < m``, else 0;
* ``shaped``: ``clip((m - d) / m, 0, 1)``: 0 at the margin, 1 at contact.

Geometry (MuJoCo ``size`` is in half-lengths, FCL takes full lengths):

* sphere, capsule, cylinder, box, ellipsoid: FCL's primitive of the same shape;
* mesh: by default the convex hull of the compiled mesh's vertices
  (``fcl.Convex``, the same convex hull MuJoCo collides with, so distances agree
  with ``mujoco.mj_geomDistance``); ``mesh_mode="bvh"`` uses the triangle mesh
  itself as an ``fcl.BVHModel`` (non-convex, slower);
* plane: a box 1 m thick whose top face is the plane (MuJoCo's plane is a
  half-space in contact; FCL's half-space has no distance query for every shape),
  10 m wide where the plane's size is 0 (infinite).

Poses are read from ``data.geom_xpos`` / ``data.geom_xmat``, i.e. the
kinematics MuJoCo computed at the start of the last physics substep (one
substep, about 2 ms, behind the state; computing them afresh would be an extra
``mj_kinematics`` per step). Obstacles welded to the world are posed only at
reset, when scenes randomise their layout; robot geoms welded to the world (a
base link) too, and their distance to the static obstacles, constant within an
episode, is computed then.

Broad phase: bounding spheres give a lower bound on each robot-obstacle
pair's distance (centre gap minus the two radii), for all pairs in a few NumPy
calls. A robot geom has one sphere (MuJoCo's ``geom_rbound`` about
``geom_xpos``); a static obstacle is covered by up to 8 smaller spheres along
its long axes (a capsule, cylinder or box cut into pieces about as long as it
is thick, placed at reset), which makes the bound much tighter for a tall
pillar or a long capsule at no cost per step; a moving obstacle has its
bounding sphere. The pairs are then examined in increasing order of their
bound (branch and bound): FCL's narrow phase runs on a pair only while its
bound is below the smallest distance found so far (and below the ``horizon``,
if any), and a robot geom or a moving obstacle is re-posed in FCL (about 2 us
per object from Python) only when a pair that needs it is examined. The result
is exact, the same minimum as a query over every pair: a pair skipped has a
lower bound, hence a distance, no smaller than the minimum found. Measured on
random-action rollouts: 1.6 narrow-phase (GJK) calls per step on AntNav, 3.2
on PandaReach with 20 obstacles (about 1 us each for primitives, 8 us for a
Panda link's convex hull), none when every bound is beyond the horizon. Geoms
without a bounding sphere (planes), or ``broad_phase="fcl"``, use FCL's own
broad phase instead: two ``DynamicAABBTreeCollisionManager`` s (robot and
obstacles) queried against each other once per step, seeded with the last
step's closest pair, every robot geom re-posed.

With a ``horizon`` the search stops there: clearances beyond it read as the
horizon itself (the cost, which only looks below the margin, is unchanged).

Penetration is reported as a negative clearance (FCL's signed distance, of the
first penetrating pair found, which ends the query: in the order of the bounds)
and costs 1.0 in both modes.
"""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Sequence
from typing import Any

import fcl
import mujoco
import numpy as np

from safebench import native
from safebench.registry import CostSpec

logger = logging.getLogger(__name__)

MESH_MODES = ("convex", "bvh")
#: Plane geoms become boxes this thick (metres), their top face on the plane.
PLANE_THICKNESS = 1.0
#: Half-width (metres) of a plane whose MuJoCo size is 0 (infinite).
INFINITE_PLANE_HALF_WIDTH = 5.0

_GT = mujoco.mjtGeom


def geom_name(model: mujoco.MjModel, geom_id: int) -> str:
    """The geom's name, or ``<body name>/geom<id>`` for an unnamed geom."""
    name = model.geom(geom_id).name
    if name:
        return name
    return f"{model.body(model.geom_bodyid[geom_id]).name or 'body' + str(model.geom_bodyid[geom_id])}/geom{geom_id}"


@functools.lru_cache(maxsize=256)
def _hull_of(vertex_bytes: bytes, where: str) -> tuple[np.ndarray, int, tuple[int, ...]]:
    """Convex hull (vertices, face count, FCL face list) of a mesh, cached by its vertices' bytes."""
    from scipy.spatial import ConvexHull, QhullError

    vertices = np.frombuffer(vertex_bytes, dtype=np.float64).reshape(-1, 3)
    try:
        hull = ConvexHull(vertices)
    except QhullError as exc:
        raise ValueError(f"{where}: cannot build the convex hull of its mesh ({exc})") from None
    # Keep only the hull's vertices (a 6000-vertex mesh makes GJK's support search slow).
    keep = hull.vertices
    remap = -np.ones(len(vertices), dtype=np.int64)
    remap[keep] = np.arange(len(keep))
    verts = vertices[keep].copy()
    faces = remap[hull.simplices]
    # qhull does not orient its facets; make every triangle's normal point outwards.
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    inward = np.einsum("ij,ij->i", np.cross(b - a, c - a), hull.equations[:, :3]) < 0
    faces[inward] = faces[inward][:, [0, 2, 1]]
    flat = np.concatenate([np.full((len(faces), 1), 3), faces], axis=1).ravel().tolist()
    verts.flags.writeable = False
    return verts, len(faces), tuple(flat)


def _convex_hull(vertices: np.ndarray, where: str) -> fcl.Convex:
    # A fresh fcl.Convex per geom (the closest-pair lookup goes by geometry object), from a cached hull.
    verts, n_faces, faces = _hull_of(np.ascontiguousarray(vertices, dtype=np.float64).tobytes(), where)
    return fcl.Convex(list(verts), n_faces, list(faces))


def _bvh(vertices: np.ndarray, faces: np.ndarray) -> fcl.BVHModel:
    bvh = fcl.BVHModel()
    bvh.beginModel(len(faces), len(vertices))
    bvh.addSubModel(vertices, faces)
    bvh.endModel()
    return bvh


def fcl_geometry(model: mujoco.MjModel, geom_id: int, mesh_mode: str = "convex"):
    """An FCL collision geometry equal to MuJoCo geom ``geom_id`` in its own frame.

    Returns ``(geometry, offset)`` where ``offset`` is the translation (in the
    geom frame) of the FCL shape's centre, non-zero only for planes.
    """
    if mesh_mode not in MESH_MODES:
        raise ValueError(f"collision cost: mesh_mode must be one of {MESH_MODES}, got {mesh_mode!r}")
    gtype = int(model.geom_type[geom_id])
    size = model.geom_size[geom_id]
    where = f"collision cost: geom {geom_name(model, geom_id)!r} (id {geom_id})"
    zero = np.zeros(3)
    if gtype == _GT.mjGEOM_SPHERE:
        return fcl.Sphere(float(size[0])), zero
    if gtype == _GT.mjGEOM_CAPSULE:
        return fcl.Capsule(float(size[0]), 2.0 * float(size[1])), zero
    if gtype == _GT.mjGEOM_CYLINDER:
        return fcl.Cylinder(float(size[0]), 2.0 * float(size[1])), zero
    if gtype == _GT.mjGEOM_BOX:
        return fcl.Box(*(2.0 * size).tolist()), zero
    if gtype == _GT.mjGEOM_ELLIPSOID:
        return fcl.Ellipsoid(*size.tolist()), zero
    if gtype == _GT.mjGEOM_PLANE:
        hx = float(size[0]) or INFINITE_PLANE_HALF_WIDTH
        hy = float(size[1]) or INFINITE_PLANE_HALF_WIDTH
        return fcl.Box(2 * hx, 2 * hy, PLANE_THICKNESS), np.array([0.0, 0.0, -0.5 * PLANE_THICKNESS])
    if gtype == _GT.mjGEOM_MESH:
        mesh = int(model.geom_dataid[geom_id])
        va, vn = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
        vertices = np.array(model.mesh_vert[va : va + vn], dtype=np.float64)
        if mesh_mode == "convex":
            return _convex_hull(vertices, where), zero
        fa, fn = model.mesh_faceadr[mesh], model.mesh_facenum[mesh]
        return _bvh(vertices, np.array(model.mesh_face[fa : fa + fn], dtype=np.int64)), zero
    raise ValueError(
        f"{where}: geom type {_GT(gtype).name} is not supported (sphere, capsule, cylinder, box, "
        "ellipsoid, plane, mesh are)"
    )


class _GeomGroup:
    """FCL objects for a list of geoms, with a fast pose update from MjData."""

    def __init__(self, model: mujoco.MjModel, geoms: Sequence[int], mesh_mode: str):
        self.geoms = [int(g) for g in geoms]
        self.geometries: list[Any] = []
        self.objects: list[fcl.CollisionObject] = []
        self.offsets: list[np.ndarray | None] = []
        for g in self.geoms:
            geometry, offset = fcl_geometry(model, g, mesh_mode)
            self.geometries.append(geometry)
            self.objects.append(fcl.CollisionObject(geometry, fcl.Transform()))
            self.offsets.append(offset if offset.any() else None)
        self.manager = fcl.DynamicAABBTreeCollisionManager()
        self.manager.registerObjects(self.objects)
        self.manager.setup()

    def update(self, data: mujoco.MjData, subset: Sequence[int] | None = None) -> None:
        xpos, xmat = data.geom_xpos, data.geom_xmat.reshape(-1, 3, 3)
        indices = range(len(self.geoms)) if subset is None else subset
        for k in indices:
            g, obj, offset = self.geoms[k], self.objects[k], self.offsets[k]
            obj.setRotation(xmat[g])
            obj.setTranslation(xpos[g] if offset is None else xpos[g] + xmat[g] @ offset)
        self.manager.update()


class FclClearanceCost:
    """Cost of the robot coming within ``margin`` metres of an obstacle (python-fcl).

    ``robot_geoms`` and ``obstacle_geoms`` are MuJoCo geom ids (disjoint,
    non-empty). ``dynamic_obstacles`` optionally names the obstacle geoms to
    re-pose every step; by default those on a body that can move (free or
    other joints, or a mocap body); the rest are posed at reset only.

    ``horizon`` (metres, >= ``margin``, default None: unbounded) bounds the
    search: pairs farther apart than it are never examined, and when nothing is
    within it ``min_clearance`` reads ``horizon`` and ``closest_pair`` is empty.
    The cost does not change (it only depends on distances below the margin);
    the query gets much cheaper when the robot is far from everything.

    ``broad_phase``: ``"spheres"`` (default; bounding-sphere branch and bound,
    see the module docstring) or ``"fcl"`` (FCL's collision managers). Geoms
    without a bounding sphere (planes) always use ``"fcl"``.
    """

    def __init__(
        self,
        spec: CostSpec,
        model: mujoco.MjModel,
        robot_geoms: Sequence[int],
        obstacle_geoms: Sequence[int],
        margin: float,
        *,
        mesh_mode: str = "convex",
        dynamic_obstacles: Sequence[int] | None = None,
        horizon: float | None = None,
        broad_phase: str = "spheres",
    ):
        robot_geoms = [int(g) for g in robot_geoms]
        obstacle_geoms = [int(g) for g in obstacle_geoms]
        if not robot_geoms or not obstacle_geoms:
            raise ValueError(
                f"collision cost {spec.name!r}: needs robot and obstacle geoms, got "
                f"{len(robot_geoms)} robot and {len(obstacle_geoms)} obstacle geoms"
            )
        for group, ids in (("robot", robot_geoms), ("obstacle", obstacle_geoms)):
            bad = [g for g in ids if not 0 <= g < model.ngeom]
            if bad:
                raise ValueError(f"collision cost {spec.name!r}: {group} geom ids {bad} outside [0, {model.ngeom})")
        both = sorted(set(robot_geoms) & set(obstacle_geoms))
        if both:
            raise ValueError(f"collision cost {spec.name!r}: geoms {both} are both robot and obstacle")
        if not (isinstance(margin, int | float) and np.isfinite(margin) and margin > 0):
            raise ValueError(
                f"collision cost {spec.name!r}: margin must be a positive number of metres, got {margin!r}"
            )
        if horizon is not None and not (np.isfinite(horizon) and horizon >= margin):
            raise ValueError(f"collision cost {spec.name!r}: horizon must be >= the margin {margin}, got {horizon!r}")
        if broad_phase not in ("spheres", "fcl"):
            raise ValueError(
                f"collision cost {spec.name!r}: broad_phase must be 'spheres' or 'fcl', got {broad_phase!r}"
            )
        self.spec = spec
        self.margin = float(margin)
        self.horizon = None if horizon is None else float(horizon)
        self.shaped = spec.mode == "shaped"
        # Robot geoms split: moving ones (re-posed every step) and those welded to the world (a base link):
        # against static obstacles their distance is constant between resets.
        robot_moving = [g for g in robot_geoms if _body_moves(model, int(model.geom_bodyid[g]))]
        robot_static = [g for g in robot_geoms if g not in set(robot_moving)]
        self._robot_geoms = robot_geoms
        self._robot = _GeomGroup(model, robot_moving, mesh_mode) if robot_moving else None
        self._robot_static = _GeomGroup(model, robot_static, mesh_mode) if robot_static else None
        self._obstacles = _GeomGroup(model, obstacle_geoms, mesh_mode)
        if dynamic_obstacles is None:
            moving = {g for g in obstacle_geoms if _body_moves(model, int(model.geom_bodyid[g]))}
        else:
            moving = {int(g) for g in dynamic_obstacles}
            unknown = sorted(moving - set(obstacle_geoms))
            if unknown:
                raise ValueError(f"collision cost {spec.name!r}: dynamic_obstacles {unknown} are not obstacle geoms")
        self._moving = [k for k, g in enumerate(obstacle_geoms) if g in moving]
        groups = [grp for grp in (self._robot, self._robot_static, self._obstacles) if grp is not None]
        # FCL's result names the closest pair by its Python geometry objects (which the groups keep alive).
        self._geometry_owner = {
            id(geometry): g for grp in groups for g, geometry in zip(grp.geoms, grp.geometries, strict=True)
        }
        self._object_of = {g: obj for grp in groups for g, obj in zip(grp.geoms, grp.objects, strict=True)}
        self._obstacle_set = frozenset(obstacle_geoms)
        static_obstacles = [g for g in obstacle_geoms if g not in moving]
        self._static_static = [(r, o) for r in robot_static for o in static_obstacles]
        self._static_dynamic = [
            (self._object_of[r], self._object_of[o]) for r in robot_static for o in obstacle_geoms if o in moving
        ]
        self._static_best = (float("inf"), -1, -1)  # (distance, robot geom, obstacle geom), set at reset
        self._last_pair: tuple[fcl.CollisionObject, fcl.CollisionObject] | None = None
        self._names = {g: geom_name(model, g) for g in robot_geoms + obstacle_geoms}
        self._request = fcl.DistanceRequest(enable_signed_distance=True)
        rb = np.asarray(model.geom_rbound, dtype=np.float64)
        self._spheres = broad_phase == "spheres" and bool((rb[robot_geoms + obstacle_geoms] > 0).all())
        self._native_prefilter = True
        if self._spheres:
            self._init_spheres(model, rb, robot_moving, robot_static, obstacle_geoms, moving)
        self._model = model
        self._data: mujoco.MjData | None = None
        self._clearance = float("inf")
        self._pair: tuple[str, str] = ("", "")

    def _init_spheres(self, model, rb, robot_moving, robot_static, obstacle_geoms, moving) -> None:
        """Tables of the bounding-sphere branch and bound.

        Rows are robot geoms (by id), one bounding sphere each (posed every step). Columns are the
        obstacles' spheres: a static obstacle is covered by a few smaller spheres along its long axes
        (:func:`_covering_spheres`: placed at reset, free on the hot path, and a much tighter bound for a
        tall pillar or a long capsule), a moving one by its bounding sphere.
        """
        rows = sorted(robot_moving + robot_static)
        cols = sorted(obstacle_geoms)
        self._sp_row_geoms, self._sp_col_geoms = rows, cols
        self._sp_ncol = len(cols)
        # Consecutive geom ids (the usual case: a robot's geoms are compiled together) read as a view.
        self._sp_row_slice = slice(rows[0], rows[-1] + 1) if rows == list(range(rows[0], rows[-1] + 1)) else None
        self._sp_rows = np.asarray(rows, dtype=np.intp)
        self._sp_row_objects = [self._object_of[g] for g in rows]
        self._sp_col_objects = [self._object_of[g] for g in cols]
        self._sp_row_moves = [g in set(robot_moving) for g in rows]
        self._sp_col_moves = [g in moving for g in cols]
        owner, local, radius = [], [], []
        for k, g in enumerate(cols):
            centres, radii = (np.zeros((1, 3)), [float(rb[g])]) if g in moving else _covering_spheres(model, g)
            owner += [k] * len(radii)
            local += list(centres)
            radius += list(radii)
        self._sp_sub_owner = owner  # column sphere -> obstacle column
        self._sp_sub_geom = np.asarray([cols[k] for k in owner], dtype=np.intp)
        self._sp_sub_local = np.asarray(local, dtype=np.float64).reshape(-1, 3)
        self._sp_nsub = len(owner)
        moving_sub = [s for s, k in enumerate(owner) if cols[k] in moving]
        self._sp_moving_sub = np.asarray(moving_sub, dtype=np.intp)
        self._sp_moving_ids = np.asarray([cols[owner[s]] for s in moving_sub], dtype=np.intp)
        # Sum of the two radii per (robot geom, column sphere) (distance >= centre gap - sum); -inf for a
        # static robot geom against a static obstacle: that pair's distance is constant, in the reset's static
        # minimum, never a candidate.
        rsum = rb[rows][:, None] + np.asarray(radius)[None, :]
        static_rows = [i for i, g in enumerate(rows) if g not in set(robot_moving)]
        static_subs = [s for s, k in enumerate(owner) if cols[k] not in moving]
        rsum[np.ix_(static_rows, static_subs)] = -np.inf
        self._sp_rsum = rsum
        # Work arrays: sphere centres as (1, 3, spheres) (static ones placed at reset), the centre gaps as
        # (rows, 3, spheres) (contiguous along the spheres: the fastest broadcast), the bounds (rows, spheres).
        self._sp_centres = np.zeros((1, 3, self._sp_nsub))
        self._sp_gap = np.zeros((len(rows), 3, self._sp_nsub))
        self._sp_bound = np.zeros((len(rows), self._sp_nsub))
        self._sp_flat = self._sp_bound.reshape(-1)  # a view
        self._sp_cap = float("inf")
        self._sp_row_posed = [0] * len(rows)  # step stamp at which each object was last posed
        self._sp_col_posed = [0] * len(cols)
        self._sp_stamp = 0
        # fcl.distance copies the nearest points out only when a pair beats its result's minimum; a result
        # that nothing beats keeps each call lean (the pair's distance is its return value).
        self._sp_sink = fcl.DistanceResult()
        self._sp_sink.min_distance = -float("inf")
        self._sp_views_of: mujoco.MjData | None = None
        self._sp_rsum_list = rsum.reshape(-1).tolist()
        self._sp_native = None

    def _sp_bind_views(self, data: mujoco.MjData) -> None:
        # Views into MjData (its buffers never move): no indexing on the hot path.
        xpos, xmat = data.geom_xpos, data.geom_xmat.reshape(-1, 3, 3)
        self._sp_xpos = xpos
        self._sp_row_xpos = None if self._sp_row_slice is None else xpos[self._sp_row_slice][:, :, None]
        self._sp_row_pose = [(xmat[g], xpos[g]) for g in self._sp_row_geoms]
        self._sp_col_pose = [(xmat[g], xpos[g]) for g in self._sp_col_geoms]
        self._sp_views_of = data
        library = native.trusted() if self._native_prefilter else None
        self._sp_native = None
        if library is not None and _einsum_agrees(len(self._sp_row_geoms), self._sp_nsub):
            from safebench.native.spheres import SpherePrefilter

            self._sp_native = SpherePrefilter(
                library,
                data,
                self._sp_row_geoms,
                self._sp_centres,
                self._sp_moving_sub,
                self._sp_moving_ids,
                self._sp_rsum,
                self._sp_bound,
            )
            if getattr(self, "_sp_gap2_cap", None) is not None:
                self._sp_native.set_cap(self._sp_gap2_cap)

    @property
    def native_prefilter(self) -> bool:
        """The capped prefilter in one native call (safebench/native/spheres.py) where the helpers are built;
        False: always the NumPy path (the same candidates and gaps)."""
        return self._native_prefilter

    @native_prefilter.setter
    def native_prefilter(self, value: bool) -> None:
        self._native_prefilter = bool(value)
        self._sp_views_of = None  # bound again at the next query

    @classmethod
    def from_context(cls, spec: CostSpec, params, ctx) -> FclClearanceCost:
        """Robot vs obstacle geoms of the scene; ``margin`` else the scene's level margin.

        ``horizon``: the param, else the scene's ``horizon_over_margin`` x the margin, else unbounded.
        """
        margin = params.margin if params.margin is not None else ctx.default(spec.name, "margin")
        if margin is None:
            raise ValueError(f"task {ctx.task_id}: cost {spec.name!r} needs params.margin (m)")
        horizon = params.horizon
        if horizon is None and ctx.default(spec.name, "horizon_over_margin") is not None:
            horizon = float(ctx.default(spec.name, "horizon_over_margin")) * float(margin)
        robot = ctx.need(spec.name, "robot_geoms")
        obstacles = ctx.need(spec.name, "obstacle_geoms")
        return cls(
            spec,
            ctx.model,
            list(robot),
            list(obstacles),
            float(margin),
            mesh_mode=params.mesh_mode,
            horizon=None if horizon is None else float(horizon),
        )

    @property
    def robot_geoms(self) -> list[int]:
        return list(self._robot_geoms)

    @property
    def obstacle_geoms(self) -> list[int]:
        return list(self._obstacles.geoms)

    def bind(self, env) -> None:
        self._data = env.data

    def reset(self, env, rng: np.random.Generator) -> None:
        self._data = env.data
        self._last_pair = None
        self.refresh_obstacles()
        if self._spheres:
            self._sphere_query()
            return
        if self._robot is not None:
            self._robot.update(self._data)
        self._query()

    def refresh_obstacles(self) -> None:
        """Re-pose every obstacle and the static robot geoms (after a scene moved them)."""
        data = self._data
        self._obstacles.update(data)
        if self._robot_static is not None:
            self._robot_static.update(data)
        best = (float("inf"), -1, -1)
        for r, o in self._static_static:
            d = fcl.distance(self._object_of[r], self._object_of[o], self._request, fcl.DistanceResult())
            if d < best[0]:
                best = (float(d), r, o)
        self._static_best = best
        if self._spheres:
            if self._sp_views_of is not data:
                self._sp_bind_views(data)
            g = self._sp_sub_geom
            world = data.geom_xpos[g] + np.einsum("sij,sj->si", data.geom_xmat[g].reshape(-1, 3, 3), self._sp_sub_local)
            self._sp_centres[0] = world.T
            # Only pairs whose sphere bound is below the cap can matter: the static minimum, or the horizon.
            self._sp_cap = cap = min(best[0], self.horizon if self.horizon is not None else float("inf"))
            # The same pairs by squared centre gaps, which skip a square root and a subtraction over every
            # pair each step: bound = sqrt(gap^2) - rsum < cap needs gap^2 < (cap + rsum)^2. The 1e-9 m slack
            # (far above the bound's rounding) makes it a superset; the bound itself then decides, as before.
            if cap < math.inf:
                reach = cap + self._sp_rsum + SPHERE_SLACK
                self._sp_gap2_cap = np.where(reach > 0.0, reach * reach, -1.0).reshape(-1)
                self._sp_rsum_flat = self._sp_rsum.reshape(-1)
                if self._sp_native is not None:
                    self._sp_native.set_cap(self._sp_gap2_cap)
            self._sp_stamp += 1  # every obstacle and static robot geom was just posed by the updates above
            self._sp_row_posed = [0] * len(self._sp_row_geoms)
            self._sp_col_posed = [self._sp_stamp] * len(self._sp_col_geoms)

    def step(self, env) -> float:
        if self._spheres:
            d = self._sphere_query()
        else:
            data = self._data
            if self._robot is not None:
                self._robot.update(data)
            if self._moving:
                self._obstacles.update(data, self._moving)
            d = self._query()
        if self.shaped:
            return min(max((self.margin - d) / self.margin, 0.0), 1.0)
        return 1.0 if d < self.margin else 0.0

    def clearance(self) -> float:
        """Minimum robot-obstacle distance (metres) at the last reset or step; < 0 in penetration."""
        return self._clearance

    def _sphere_query(self) -> float:
        """Branch and bound over the pairs in the order of their bounding spheres' gap (module docstring)."""
        data = self._data
        if self._sp_views_of is not data:
            self._sp_bind_views(data)
        self._sp_stamp += 1
        stamp = self._sp_stamp
        best, g1, g2 = self._static_best
        limit = self._sp_cap  # min(static minimum, horizon): only pairs that may beat it are examined
        found = -1
        pairs = self._sphere_pairs(limit)
        distance, request, sink = fcl.distance, self._request, self._sp_sink
        nsub, ncol, owner = self._sp_nsub, self._sp_ncol, self._sp_sub_owner
        row_objects, col_objects = self._sp_row_objects, self._sp_col_objects
        row_posed, col_posed = self._sp_row_posed, self._sp_col_posed
        row_moves, col_moves = self._sp_row_moves, self._sp_col_moves
        seen = set()  # geom pairs examined (an obstacle has several spheres)
        for lower, pair in pairs:
            if lower >= limit:
                break
            i, sub = divmod(int(pair), nsub)
            j = owner[sub]
            pair = i * ncol + j
            if pair in seen:
                continue
            seen.add(pair)
            if row_posed[i] != stamp:
                if row_moves[i]:  # a moving robot geom, not yet posed this step (static ones are, at reset)
                    rot, pos = self._sp_row_pose[i]
                    obj = row_objects[i]
                    obj.setRotation(rot)
                    obj.setTranslation(pos)
                row_posed[i] = stamp
            if col_moves[j] and col_posed[j] != stamp:
                rot, pos = self._sp_col_pose[j]
                obj = col_objects[j]
                obj.setRotation(rot)
                obj.setTranslation(pos)
                col_posed[j] = stamp
            d = distance(row_objects[i], col_objects[j], request, sink)
            if d < limit:
                limit, found = d, pair
                if d <= 0.0:  # penetration: no pair can do better than touching; stop here
                    break
        if found >= 0:
            i, j = divmod(found, ncol)
            best, g1, g2 = limit, self._sp_row_geoms[i], self._sp_col_geoms[j]
        if self.horizon is not None and best >= self.horizon:
            self._clearance = self.horizon
            self._pair = ("", "")
            return self.horizon
        self._clearance = float(best)
        self._pair = (self._names[g1], self._names[g2]) if g1 >= 0 else ("", "")
        return self._clearance

    def _sphere_pairs(self, limit: float):
        """(lower bound, flat pair index) of the pairs to examine, in increasing order of the bound."""
        prefilter = self._sp_native
        if prefilter is not None:
            if limit == math.inf:
                prefilter.bounds()  # the uncapped branch's bounds below, in one native call: the same values
                flat = self._sp_flat
                order = flat.argsort()
                return zip(flat[order], order, strict=True)
            # The capped branch below in one native call: the same candidates and squared gaps.
            candidates, gap2 = prefilter.candidates()
            rsum = self._sp_rsum_list
            lower = [math.sqrt(g) - rsum[c] for g, c in zip(gap2, candidates, strict=True)]
            return sorted(zip(lower, candidates, strict=True))
        xpos = self._sp_xpos
        centres = self._sp_centres
        if len(self._sp_moving_ids):
            centres[0][:, self._sp_moving_sub] = xpos[self._sp_moving_ids].T
        rows = self._sp_row_xpos if self._sp_row_xpos is not None else xpos[self._sp_rows][:, :, None]
        gap, bound, flat = self._sp_gap, self._sp_bound, self._sp_flat
        np.subtract(rows, centres, out=gap)
        np.einsum("ikj,ikj->ij", gap, gap, out=bound)  # squared centre gaps
        if limit == math.inf:
            # No cap: every pair, in increasing order of its bound (the loop usually stops after a few, so
            # the arrays are iterated as they are rather than converted whole to lists).
            np.sqrt(bound, out=bound)
            np.subtract(bound, self._sp_rsum, out=bound)  # a lower bound on each pair's distance
            order = flat.argsort()
            return zip(flat[order], order, strict=True)
        # Capped (a horizon, a static minimum): only the pairs that may be below the cap (refresh_obstacles),
        # a handful or none, their bounds sqrt(gap^2) - rsum sorted in Python.
        candidates = (flat < self._sp_gap2_cap).nonzero()[0]
        if not len(candidates):
            return []
        rsum = self._sp_rsum_flat[candidates].tolist()
        lower = [math.sqrt(g) - r for g, r in zip(flat[candidates].tolist(), rsum, strict=True)]
        return sorted(zip(lower, candidates.tolist(), strict=True))

    def _query(self) -> float:
        """FCL's broad phase (collision managers), seeded with last step's closest pair."""
        request = self._request
        result = fcl.DistanceResult() if self.horizon is None else fcl.DistanceResult(self.horizon)
        distance = fcl.distance
        static_d = self._static_best[0]
        # Seed the running minimum with last step's closest pair at today's poses: the broad phase then
        # prunes every pair whose bounding boxes are farther apart than that from the first visit on.
        # Exact: the pruning only drops pairs that cannot be closer than a distance already found.
        if self._last_pair is not None:
            distance(self._last_pair[0], self._last_pair[1], request, result)
        for pair in self._static_dynamic:
            distance(pair[0], pair[1], request, result)

        # Leaner than fcl.defaultDistanceCallback (no DistanceData bookkeeping); the broad phase prunes
        # with the returned running minimum (static pairs included), and a penetration ends the query.
        def narrow_phase(o1, o2, _):
            distance(o1, o2, request, result)
            d = result.min_distance
            if d > static_d:
                d = static_d
            return d <= 0.0, d

        if self._robot is not None:
            self._robot.manager.distance(self._obstacles.manager, None, narrow_phase)
        d = float(result.min_distance)
        if static_d < d:
            d, g1, g2 = self._static_best
            self._last_pair = None
        else:
            g1 = self._geometry_owner.get(id(result.o1))
            g2 = self._geometry_owner.get(id(result.o2))
        if self.horizon is not None and d >= self.horizon:
            # Nothing within the horizon: report the bound.
            self._clearance = self.horizon
            self._pair = ("", "")
            self._last_pair = None
            return self.horizon
        if g1 is not None and g2 is not None and g1 >= 0:
            if g1 in self._obstacle_set:
                g1, g2 = g2, g1
            self._pair = (self._names[g1], self._names[g2])
            if static_d >= float(result.min_distance):
                self._last_pair = (self._object_of[g1], self._object_of[g2])
        self._clearance = d
        return d

    def info(self) -> dict[str, Any]:
        return {"min_clearance": self._clearance, "closest_pair": self._pair}

    def copy_state_from(self, other: FclClearanceCost) -> None:
        """Take the per-step state of the same term in another env of the task whose obstacles are placed alike.

        The obstacles are posed at reset (an env reset with the same seed places them the same way); what
        carries over between steps is the diagnostic and the FCL query's seed pair, which only speeds the
        query up (it is exact without it) and names this term's own FCL objects, so it is dropped.
        """
        self._clearance, self._pair = other._clearance, other._pair
        self._last_pair = None


#: The clearance search of the built-in scenes stops at this multiple of the margin (``info["min_clearance"]``
#: reads the horizon beyond it): the cost only looks below the margin, and a short horizon keeps the FCL query
#: cheap (AntNav-v1, zero actions, one run: 0.75-0.77x the raw physics unbounded, 0.80-0.81x at 2 x margin).
HORIZON_OVER_MARGIN = 2.0

#: A static obstacle is covered by at most this many spheres (the per-step arrays grow with their number).
MAX_COVERING_SPHERES = 8
#: Metres added to the cap in the squared-gap prefilter of the sphere query: far above the rounding of a bound
#: at scene sizes up to about a kilometre (the bound's rounding grows with the coordinates).
SPHERE_SLACK = 1e-9


@functools.cache
def _einsum_agrees(nrows: int, nsub: int) -> bool:
    """Whether this shape's squared gaps sum in the C code's order (checked once per shape and process)."""
    from safebench.native.spheres import einsum_agrees

    library = native.library()
    return library is not None and einsum_agrees(library, nrows, nsub)


def _covering_spheres(model: mujoco.MjModel, geom_id: int) -> tuple[np.ndarray, list[float]]:
    """Spheres (centres in the geom frame, radii) whose union contains the geom.

    A capsule, cylinder or box is cut into pieces of about its smallest
    half-size along its longer axes, each piece inside one sphere (capsule:
    ``radius + piece half-length``; cylinder and box: the piece's half
    diagonal), at most :data:`MAX_COVERING_SPHERES`; other shapes keep their
    bounding sphere (``geom_rbound``).
    """
    gtype = int(model.geom_type[geom_id])
    size = np.asarray(model.geom_size[geom_id], dtype=np.float64)
    rbound = float(model.geom_rbound[geom_id])
    if gtype in (_GT.mjGEOM_CAPSULE, _GT.mjGEOM_CYLINDER):
        r, h = float(size[0]), float(size[1])
        n = int(min(MAX_COVERING_SPHERES, max(1, math.ceil(h / r - 1e-9))))
        s = h / n
        z = -h + s * (2 * np.arange(n) + 1)
        radius = r + s if gtype == _GT.mjGEOM_CAPSULE else math.hypot(r, s)
        return np.stack([np.zeros(n), np.zeros(n), z], axis=1), [min(radius, rbound)] * n
    if gtype == _GT.mjGEOM_BOX:
        half = size[:3]
        counts = np.maximum(1, np.ceil(half / half.min() - 1e-9)).astype(int)
        while counts.prod() > MAX_COVERING_SPHERES:  # coarsen the most divided axis
            counts[int(np.argmax(counts))] -= 1
        piece = half / counts
        axes = [-half[a] + piece[a] * (2 * np.arange(counts[a]) + 1) for a in range(3)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        return grid, [min(float(np.linalg.norm(piece)), rbound)] * len(grid)
    return np.zeros((1, 3)), [rbound]


def _body_moves(model: mujoco.MjModel, body: int) -> bool:
    """Whether a body can move during an episode: it or an ancestor has a joint, or is a mocap body."""
    while body > 0:
        if model.body_jntnum[body] > 0 or model.body_mocapid[body] >= 0:
            return True
        body = int(model.body_parentid[body])
    return False
