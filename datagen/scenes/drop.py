"""Clutter by simulation (docs/design.md §6.4, paper §4 "Scene construction"): drop objects into the tray.

PyBullet in DIRECT mode, one private client per call, a fixed time step, and every random number
from the caller's `numpy.random.Generator`: the same inputs and generator state give bit-identical
poses.

Frames. An object's *object frame* is its mesh frame (the frame of ``vertices``); a returned pose
maps it to the world. PyBullet reports a body's pose as the pose of its inertial frame (centre of
mass, principal axes), so each body is built in a *body frame* B = (centre of mass c, principal
axes R) of its own: the collision geometry is expressed in B and the inertial frame given to
PyBullet is the identity in B. With T_OB = [R | c] (body frame → object frame), the object pose is
T_WO = T_WB · T_OB⁻¹. Exact primitives are centred and axis-aligned, so B = O for them.
"""

from __future__ import annotations

import itertools
import math
import os
import tempfile
from collections import deque
from dataclasses import asdict, dataclass
from typing import Any, NamedTuple

import numpy as np
import trimesh
from scipy.spatial import ConvexHull

from datagen.geometry.tray import FLOOR_Z, inside_tray, tray_boxes
from datagen.memo import LRU, content_key
from datagen.quiet import import_pybullet
from datagen.schemas import section_defaults, table_values

pb = import_pybullet()

__all__ = ["SettleParams", "drop_objects", "body_frame"]


_DEFAULT = section_defaults("scenes.settle")
GRAVITY = 9.81  # m/s²
# m: a dropped object falls in closed form until this close to the nearest body (2-3 steps of
# the fastest fall, 2.8 m/s from 0.4 m, at the 1/240 s step), and is simulated from there
FALL_CLEARANCE = 0.02


@dataclass(frozen=True)
class SettleParams:
    """Simulation and rest-detection settings of `drop_objects` (SI units); defaults and meanings:
    the [scenes.settle] table of schemas/manifest.v1.json."""

    time_step: float = _DEFAULT["time_step"]  # s, fixed
    solver_iterations: int = _DEFAULT["solver_iterations"]
    v_thr: float = _DEFAULT["v_thr"]  # m/s: at rest when no point of any object moves faster than this ...
    # rad/s: ... and every rotation rate below this ... (the point-speed test binds for anything
    # longer than 2.5 cm; this bound only keeps small objects from spinning in place)
    w_thr: float = _DEFAULT["w_thr"]
    window: float = _DEFAULT["window"]  # s: ... throughout this window (speeds = displacement / window)
    check_every: int = _DEFAULT["check_every"]  # steps between rest checks
    # s simulated after each drop before giving up waiting
    max_time_per_object: float = _DEFAULT["max_time_per_object"]
    drop_xy: float = _DEFAULT["drop_xy"]  # m: drop centres x, y ~ U(-drop_xy, drop_xy)
    drop_z: tuple[float, float] = tuple(_DEFAULT["drop_z"])  # m: drop centre height ~ U(lo, hi)
    # Rolling/spinning resistance (Bullet's coefficients, m) and damping, so spheres and
    # cylinders come to rest on the flat floor instead of rolling for the whole time cap.
    rolling_friction: float = _DEFAULT["rolling_friction"]
    spinning_friction: float = _DEFAULT["spinning_friction"]
    linear_damping: float = _DEFAULT["linear_damping"]
    angular_damping: float = _DEFAULT["angular_damping"]
    restitution: float = _DEFAULT["restitution"]
    # Bullet multiplies the two coefficients: tray contact = object's μ
    tray_friction: float = _DEFAULT["tray_friction"]
    # m, convex-hull margin (Bullet inflates hulls by it)
    collision_margin: float = _DEFAULT["collision_margin"]
    # per convex hull given to Bullet (farthest-point thinned)
    max_hull_vertices: int = _DEFAULT["max_hull_vertices"]

    @classmethod
    def from_table(cls, table: dict[str, Any]) -> SettleParams:
        """From a resolved [scenes.settle] table."""
        return cls(**table_values(cls, table))


def _primitive_inertia(prim: dict, mass: float) -> np.ndarray:
    """Principal moments [3] (kg m²) of a uniform primitive about its centre, object axes."""
    kind = prim["type"]
    if kind == "box":
        x, y, z = (float(v) for v in prim["size"])
        return mass / 12.0 * np.array([y * y + z * z, x * x + z * z, x * x + y * y])
    if kind == "sphere":
        return np.full(3, 0.4 * mass * float(prim["radius"]) ** 2)
    if kind == "cylinder":
        r, h = float(prim["radius"]), float(prim["height"])
        side = mass * (3 * r * r + h * h) / 12.0
        return np.array([side, side, 0.5 * mass * r * r])
    if kind == "ellipsoid":
        a, b, c = (float(v) for v in prim["radii"])
        return 0.2 * mass * np.array([b * b + c * c, a * a + c * c, a * a + b * b])
    raise ValueError(f"unknown primitive type {kind!r}")


def body_frame(obj: dict) -> tuple[np.ndarray, np.ndarray]:
    """The body frame of an object: (T_OB [4,4] body → object frame, principal moments [3] kg m²).

    Primitives: B = O and closed-form moments. Meshes: the centre of mass is ``obj["center_mass"]``
    when given (else the mesh's), the axes are the principal axes of the watertight mesh's
    inertia (uniform density scaled to ``mass``) about that centre, right-handed.
    """
    mass = float(obj["mass"])
    prim = obj.get("primitive")
    if prim:
        return np.eye(4), _primitive_inertia(prim, mass)
    mesh = trimesh.Trimesh(np.asarray(obj["vertices"], np.float64), np.asarray(obj["faces"]), process=False)
    props = mesh.mass_properties  # unit density
    c_mesh = np.asarray(props["center_mass"], np.float64)
    inertia = np.asarray(props["inertia"], np.float64) * (mass / props["mass"])  # about c_mesh
    c = np.asarray(obj.get("center_mass", c_mesh), np.float64)
    d = c - c_mesh  # parallel-axis shift to the given centre
    inertia = inertia + mass * (d @ d * np.eye(3) - np.outer(d, d))
    moments, axes = np.linalg.eigh(0.5 * (inertia + inertia.T))
    if np.linalg.det(axes) < 0:
        axes[:, 2] = -axes[:, 2]
    T = np.eye(4)
    T[:3, :3] = axes
    T[:3, 3] = c
    return T, np.maximum(moments, 1e-12)


def _write_hulls_obj(path: str, parts: list[np.ndarray]) -> None:
    """Convex parts as one .obj, an object ("o") per part with its hull's triangles.

    PyBullet makes a compound of one convex hull per object of a mesh file, with no limit on their
    number; `createCollisionShapeArray` keeps only its first 16 children (MAX_COMPOUND_COLLISION_SHAPES)
    and silently drops the rest, which let objects of more parts sink through the tray.
    """
    lines, offset = [], 1
    for k, points in enumerate(parts):
        hull = ConvexHull(points)
        remap = np.full(len(points), -1, dtype=np.int64)
        remap[hull.vertices] = np.arange(len(hull.vertices)) + offset
        lines.append(f"o part{k}")
        lines += [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in points[hull.vertices]]
        lines += [f"f {a} {b} {c}" for a, b, c in remap[hull.simplices]]
        offset += len(hull.vertices)
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")


def _hull_points(points: np.ndarray, max_vertices: int) -> np.ndarray:
    """The hull vertices of ``points``, thinned by farthest-point sampling to ``max_vertices``.

    Bullet's convex-hull contact cost grows with the vertex count: the 3 mm analysis mesh of the
    largest ellipsoid has 10242 vertices and made a 20-object drop ~3x slower. With 512 spread
    vertices that hull lies within 0.68 mm (mean 0.16 mm) inside the true surface, about what the
    0.5 mm collision margin adds back. Deterministic: starts at the vertex farthest from the body
    origin, ties to the lowest index.
    """
    hull = points[ConvexHull(points).vertices]
    if len(hull) <= max_vertices:
        return hull
    chosen = [int(np.argmax(np.einsum("ij,ij->i", hull, hull)))]
    dist = np.linalg.norm(hull - hull[chosen[0]], axis=1)
    for _ in range(max_vertices - 1):
        k = int(np.argmax(dist))
        chosen.append(k)
        dist = np.minimum(dist, np.linalg.norm(hull - hull[k], axis=1))
    return hull[np.sort(chosen)]


_HULLS: LRU[np.ndarray] = LRU(1024)


def _collision_shape(
    obj: dict, T_OB: np.ndarray, workdir: str, index: int, cid: int, max_hull_vertices: int
) -> int:
    """A PyBullet collision shape of the object in its body frame."""
    prim = obj.get("primitive")
    if prim and prim["type"] == "box":
        half = [0.5 * float(v) for v in prim["size"]]
        return pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=cid)
    if prim and prim["type"] == "sphere":
        return pb.createCollisionShape(pb.GEOM_SPHERE, radius=float(prim["radius"]), physicsClientId=cid)
    if prim and prim["type"] == "cylinder":
        return pb.createCollisionShape(
            pb.GEOM_CYLINDER, radius=float(prim["radius"]), height=float(prim["height"]), physicsClientId=cid
        )
    # Ellipsoids and meshes without parts: the hull of the analysis mesh; else the convex parts.
    parts = [np.asarray(p, np.float64).reshape(-1, 3) for p in (obj.get("parts") or []) if len(p) >= 4]
    if prim or not parts:
        parts = [np.asarray(obj["vertices"], np.float64)]
    R, c = T_OB[:3, :3], T_OB[:3, 3]
    # object frame → body frame, then each part's hull thinned to at most max_hull_vertices (kept
    # for the object's next scenes: ~10 ms for an ellipsoid's 2.5k-vertex mesh)
    parts = [
        _HULLS.get(
            (content_key(p, T_OB), max_hull_vertices),
            lambda p=p: _hull_points(np.einsum("nj,ji->ni", p - c, R), max_hull_vertices),
        )
        for p in parts
    ]
    if len(parts) == 1:
        return pb.createCollisionShape(pb.GEOM_MESH, vertices=parts[0].tolist(), physicsClientId=cid)
    path = os.path.join(workdir, f"object{index}.obj")
    _write_hulls_obj(path, parts)
    return pb.createCollisionShape(pb.GEOM_MESH, fileName=path, physicsClientId=cid)


def _random_quaternion(rng: np.random.Generator) -> np.ndarray:
    """Uniform random rotation as a unit quaternion (x, y, z, w): a normalised 4-D Gaussian."""
    while True:
        q = rng.standard_normal(4)
        n = float(np.linalg.norm(q))
        if n > 1e-6:
            return q / n


def _speeds(bodies: list[int], cid: int) -> tuple[np.ndarray, np.ndarray]:
    """Instantaneous linear (m/s) and angular (rad/s) speeds [n] of the bodies."""
    lin = np.zeros(len(bodies))
    ang = np.zeros(len(bodies))
    for i, b in enumerate(bodies):
        v, w = pb.getBaseVelocity(b, physicsClientId=cid)
        lin[i] = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        ang[i] = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    return lin, ang


class _Poses(NamedTuple):
    """The bodies' poses at one rest check (world frame)."""

    centres: np.ndarray  # [n,3] m, centres of mass
    rotations: np.ndarray  # [n,3,3]
    corners: np.ndarray  # [n,8,3] m, the corners of each body's bounding box


def _body_poses(bodies: list[int], corners: np.ndarray, cid: int) -> _Poses:
    """The bodies' poses, with their bounding boxes' corners (``corners [n,8,3]``, body frames)
    placed in the world: computed once per check, not once per check and window entry."""
    placed = [pb.getBasePositionAndOrientation(b, physicsClientId=cid) for b in bodies]
    pos = np.array([p for p, _ in placed], np.float64).reshape(-1, 3)
    rot = np.array([pb.getMatrixFromQuaternion(q) for _, q in placed], np.float64).reshape(-1, 3, 3)
    return _Poses(pos, rot, np.einsum("nij,nkj->nki", rot, corners) + pos[:, None, :])


def _window_speeds(history: deque[_Poses], span: float) -> tuple[np.ndarray, np.ndarray]:
    """Rest measures [n] over the window: largest point speed (m/s) and rotation rate (rad/s).

    Both are the largest displacement from the latest pose over the window, divided by the
    window: of any corner of the body's bounding box, and of the rotation angle. Displacement
    rather than instantaneous velocity makes rest detection blind to the solver's step-to-step
    contact jitter (resting thin cylinders show ~0.2 rad/s at sub-milliradian amplitude) but not
    to creep; a point speed rather than the centre's catches slow tipping of long objects.
    """
    *before, now = history
    if not before:
        return np.zeros(len(now.centres)), np.zeros(len(now.centres))
    # the whole window at once: the same values, elementwise, as one past pose at a time
    corners = np.stack([past.corners for past in before])  # [h,n,8,3]
    lin = np.linalg.norm(corners - now.corners, axis=3).max(axis=(0, 2))
    # trace(RᵀR') = 1 + 2 cos θ
    rotations = np.stack([past.rotations for past in before])  # [h,n,3,3]
    cos = (np.einsum("hnij,nij->hn", rotations, now.rotations) - 1.0) / 2.0
    ang = np.arccos(np.clip(cos, -1.0, 1.0)).max(axis=0)
    return lin / span, ang / span


def _inverse(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform [4,4]."""
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def _add_object(
    obj: dict,
    index: int,
    rng: np.random.Generator,
    params: SettleParams,
    workdir: str,
    cid: int,
) -> tuple[int, np.ndarray, np.ndarray]:
    """Create one object at a random drop pose: (body id, T_OB [4,4], bounding-box corners [8,3] in B)."""
    T_OB, moments = body_frame(obj)
    shape = _collision_shape(obj, T_OB, workdir, index, cid, params.max_hull_vertices)
    if shape < 0:
        raise RuntimeError(f"PyBullet refused the collision shape of {obj['key']!r}")
    xy = rng.uniform(-params.drop_xy, params.drop_xy, size=2)
    z = rng.uniform(params.drop_z[0], params.drop_z[1])
    q = _random_quaternion(rng)
    body = pb.createMultiBody(
        baseMass=float(obj["mass"]),
        baseCollisionShapeIndex=shape,
        basePosition=[float(xy[0]), float(xy[1]), float(z)],
        baseOrientation=q.tolist(),
        physicsClientId=cid,
    )
    dynamics: dict[str, Any] = {
        "lateralFriction": float(obj["friction"]),
        "rollingFriction": params.rolling_friction,
        "spinningFriction": params.spinning_friction,
        "restitution": params.restitution,
        "linearDamping": params.linear_damping,
        "angularDamping": params.angular_damping,
        "localInertiaDiagonal": moments.tolist(),
    }
    prim = obj.get("primitive")
    if not prim or prim["type"] == "ellipsoid":  # hulls: Bullet adds the margin outside them
        dynamics["collisionMargin"] = params.collision_margin
    pb.changeDynamics(body, -1, physicsClientId=cid, **dynamics)
    local = np.einsum("nj,ji->ni", np.asarray(obj["vertices"], np.float64) - T_OB[:3, 3], T_OB[:3, :3])
    lo, hi = local.min(axis=0), local.max(axis=0)
    corners = np.array(list(itertools.product(*zip(lo, hi, strict=True))))
    return body, T_OB, corners


def _fall(body: int, cid: int) -> float:
    """Move a body just dropped (at rest, touching nothing) through the part of its fall that
    touches nothing: straight down until it is `FALL_CLEARANCE` from the nearest other body
    (objects, tray, ground; Bullet's closest distance between the collision shapes), at the
    speed of a free fall from rest over that height. Returns the seconds of fall so skipped.

    Exact for the falling body but for the damping (Bullet's 0.04/s would take ~1% of the
    speed over the fall): unrotated and moving straight down, no point of it moves farther
    than the height, so nothing is reached before the clearance. The bodies at rest below do
    not move meanwhile; simulated, they would have stepped in place with the fall.
    """
    position, orientation = pb.getBasePositionAndOrientation(body, physicsClientId=cid)
    reach = float(position[2])  # the ground plane z = 0 lies within the height of the centre
    clearance = reach
    for index in range(pb.getNumBodies(physicsClientId=cid)):
        other = pb.getBodyUniqueId(index, physicsClientId=cid)
        if other != body:
            for point in pb.getClosestPoints(body, other, reach, physicsClientId=cid):
                clearance = min(clearance, float(point[8]))
    height = max(0.0, clearance - FALL_CLEARANCE)
    if height == 0.0:
        return 0.0
    lowered = [position[0], position[1], position[2] - height]
    pb.resetBasePositionAndOrientation(body, lowered, orientation, physicsClientId=cid)
    pb.resetBaseVelocity(
        body, [0.0, 0.0, -math.sqrt(2.0 * GRAVITY * height)], [0.0, 0.0, 0.0], physicsClientId=cid
    )
    return math.sqrt(2.0 * height / GRAVITY)


def _build_world(params: SettleParams, cid: int) -> None:
    pb.setGravity(0.0, 0.0, -GRAVITY, physicsClientId=cid)
    pb.setPhysicsEngineParameter(
        fixedTimeStep=params.time_step,
        numSolverIterations=params.solver_iterations,
        numSubSteps=0,
        deterministicOverlappingPairs=1,
        physicsClientId=cid,
    )
    plane = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=cid)  # ground, z = 0
    ground = pb.createMultiBody(0.0, plane, physicsClientId=cid)
    boxes = tray_boxes()
    shape = pb.createCollisionShapeArray(
        shapeTypes=[pb.GEOM_BOX] * len(boxes),
        halfExtents=[h.tolist() for h, _ in boxes],
        collisionFramePositions=[T[:3, 3].tolist() for _, T in boxes],
        collisionFrameOrientations=[_mat_to_quat(T[:3, :3]).tolist() for _, T in boxes],
        physicsClientId=cid,
    )
    tray = pb.createMultiBody(0.0, shape, physicsClientId=cid)
    for body in (ground, tray):
        pb.changeDynamics(
            body,
            -1,
            lateralFriction=params.tray_friction,
            restitution=params.restitution,
            physicsClientId=cid,
        )


def _mat_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrix → unit quaternion (x, y, z, w) (Shepperd's method)."""
    m = np.asarray(R, np.float64)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    q = np.asarray(q)
    return q / np.linalg.norm(q)


class _Schedule(NamedTuple):
    """The rest checks of each wait after a drop, in whole simulation steps."""

    every: int  # steps between rest checks
    window_checks: int  # checks per rest window
    span: float  # s, the rest window actually used
    max_steps: int  # steps before giving up waiting (at least one window)


def _schedule(params: SettleParams) -> _Schedule:
    """The `_Schedule` of ``params``: its check interval, rest window and time cap (s) in whole steps."""
    every = max(1, int(params.check_every))
    window_checks = max(1, int(math.ceil(params.window / (every * params.time_step))))
    span = window_checks * every * params.time_step
    max_steps = max(window_checks * every, int(round(params.max_time_per_object / params.time_step)))
    return _Schedule(every, window_checks, span, max_steps)


def _settle(
    bodies: list[int],
    corners: np.ndarray,
    params: SettleParams,
    schedule: _Schedule,
    cid: int,
) -> tuple[deque[_Poses], int, bool]:
    """Step until every body rests over the window (`_window_speeds` of its box ``corners`` [n,8,3],
    body frames, below ``v_thr`` and ``w_thr``) or the step cap of ``schedule``.

    Returns (the poses of the last window; steps taken; whether it ended at rest).
    """
    every, window_checks, span, max_steps = schedule
    history: deque[_Poses] = deque(maxlen=window_checks + 1)
    for step in range(1, max_steps + 1):
        pb.stepSimulation(physicsClientId=cid)
        if step % every:
            continue
        history.append(_body_poses(bodies, corners, cid))
        if len(history) == history.maxlen:
            lin, ang = _window_speeds(history, span)
            if lin.max() < params.v_thr and ang.max() < params.w_thr:
                return history, step, True
    return history, max_steps, False


def _kept_and_removed(
    objects: list[dict], frames: list[np.ndarray], positions: np.ndarray, rotations: np.ndarray
) -> tuple[list[str], list[np.ndarray], list[str], list[int]]:
    """Kept and removed objects from the final body poses (centres [n,3] m, rotations [n,3,3],
    world): (kept keys, their poses T_WO [4,4] object frame → world, removed keys, kept indices).
    Kept: the centre of mass is `inside_tray` and not below the floor."""
    keys, poses, removed, kept = [], [], [], []
    for i, (obj, T_OB) in enumerate(zip(objects, frames, strict=True)):
        centre = positions[i]
        if bool(inside_tray(centre)) and centre[2] >= FLOOR_Z:
            T_WB = np.eye(4)
            T_WB[:3, :3] = rotations[i]
            T_WB[:3, 3] = centre
            keys.append(obj["key"])
            poses.append(T_WB @ _inverse(T_OB))
            kept.append(i)
        else:
            removed.append(obj["key"])
    return keys, poses, removed, kept


def drop_objects(
    objects: list[dict],
    rng: np.random.Generator,
    *,
    settle: SettleParams = SettleParams(),
    closed_form_fall: bool = True,
) -> dict[str, Any]:
    """Drop ``objects`` one by one into the tray and let each come to rest (paper §4).

    ``objects``: dicts with ``key`` (str), ``vertices [V,3]`` and ``faces [F,3]`` (watertight
    analysis mesh, object frame, m), ``parts`` (list of [k,3] convex-part vertex arrays, object
    frame; may be empty), ``primitive`` (dict or None, see `datagen.geometry.primitives`), ``mass`` (kg),
    ``friction`` (μ), optionally ``center_mass [3]`` (object frame, m).

    Collision shapes: exact GEOM_BOX / GEOM_SPHERE / GEOM_CYLINDER for those primitives; the
    convex hull of the analysis mesh for ellipsoids and part-less meshes; otherwise a compound of
    the convex parts. Inertia: the uniform-density tensor of the primitive or mesh at ``mass``.

    Each drop (in list order, as the paper drops them one by one): centre of mass at
    x, y ~ U(±drop_xy), z ~ U(drop_z), orientation uniform (rng draws per object, in order:
    2 + 1 uniforms, then 4 normals); with ``closed_form_fall`` its fall through empty space in
    closed form (`_fall`); then simulate at the fixed step until every object dropped
    so far is at rest: over the last ``window`` s no point of its bounding box moved faster than
    ``v_thr`` and it turned slower than ``w_thr`` (displacement / window, so contact jitter does
    not count), or ``max_time_per_object`` s have passed. Finally an object is removed (not
    returned as kept) when its centre of mass is not `inside_tray` (footprint rule) or lies below
    the floor. Removed objects stay in the simulation to the end (they are outside the tray and
    touch nothing inside it).

    Returns ``{"keys": [kept keys, drop order], "poses": [K,4,4] float64 object frame → world,
    "removed": [keys], "settle_time": simulated s in all (closed-form falls included),
    "max_speed": largest instantaneous linear speed of a kept object's centre at the end (m/s),
    "linear_speed" [K] (m/s) and
    "angular_speed" [K] (rad/s): the rest measures of the final window, "settled": bool (every
    wait ended at rest, none at the cap), "params": the settings used}``.

    ``closed_form_fall`` False simulates every fall whole: the drops of the scenes built before
    the [scenes] key ``speedups`` (which `regenerate` of their records repeats), at about 1.4x the
    drop's CPU (`datagen bench scenes`).
    """
    if not objects:
        return _result([], [], [], 0.0, 0.0, np.zeros(0), np.zeros(0), True, settle)
    cid = pb.connect(pb.DIRECT)
    if cid < 0:
        raise RuntimeError("could not start a PyBullet DIRECT client")
    bodies: list[int] = []
    frames: list[np.ndarray] = []
    corners = np.zeros((0, 8, 3))
    settled = True
    steps_total, fallen = 0, 0.0  # simulated steps; seconds of fall in closed form
    schedule = _schedule(settle)
    try:
        _build_world(settle, cid)
        with tempfile.TemporaryDirectory(prefix="datagen-drop-") as workdir:
            for index, obj in enumerate(objects):
                body, T_OB, box = _add_object(obj, index, rng, settle, workdir, cid)
                if closed_form_fall:
                    fallen += _fall(body, cid)
                bodies.append(body)
                frames.append(T_OB)
                corners = np.concatenate([corners, box[None]])
                history, steps, at_rest = _settle(bodies, corners, settle, schedule, cid)
                steps_total += steps
                settled = settled and at_rest
        # The rest measures of the last wait (the window that ended it) describe the result.
        lin_avg, ang_avg = _window_speeds(history, schedule.span)
        lin_now, _ = _speeds(bodies, cid)
        keys, poses, removed, kept = _kept_and_removed(objects, frames, *history[-1][:2])
    finally:
        pb.disconnect(physicsClientId=cid)
    kept_idx = np.asarray(kept, dtype=np.int64)
    return _result(
        keys,
        poses,
        removed,
        steps_total * settle.time_step + fallen,
        float(lin_now[kept_idx].max()) if kept else 0.0,
        lin_avg[kept_idx],
        ang_avg[kept_idx],
        settled,
        settle,
    )


def _result(
    keys: list[str],
    poses: list[np.ndarray],
    removed: list[str],
    settle_time: float,
    max_speed: float,
    linear: np.ndarray,
    angular: np.ndarray,
    settled: bool,
    params: SettleParams,
) -> dict[str, Any]:
    return {
        "keys": keys,
        "poses": np.asarray(poses, np.float64).reshape(-1, 4, 4),
        "removed": removed,
        "settle_time": settle_time,
        "max_speed": max_speed,
        "linear_speed": np.asarray(linear, np.float64),
        "angular_speed": np.asarray(angular, np.float64),
        "settled": settled,
        "params": asdict(params),
    }
