"""MuJoCo models for grasp trials (docs/design.md §6.3), built programmatically with `mujoco.MjSpec`.

One model serves every trial of one object. Its world frame is the *gripper frame at the start of
a trial* (paper Eq. 1: origin e = fingertip centre, y = closing axis g, z = approach a, x = g × a);
the object is a free body whose initial pose (the object frame seen from the gripper frame) is the
only per-trial quantity besides the finger opening. So a batch of trials is a batch of initial
states under one shared control sequence, which is what `mujoco.rollout` runs natively.

`build_model` = `model_spec` (the profile's options) + `add_hand` + `add_object`, builders a
larger model (a scene) can reuse. Bodies:

- ``mocap`` (mocap body, at the world origin): the commanded hand pose; the shake is its motion.
- ``hand`` (free joint): the palm hulls (mesh geoms of the gripper's hand mesh), welded to
  ``mocap`` by a soft weld equality. The hand keeps real degrees of freedom (rather than being the
  mocap body itself) so contact velocities, and hence friction, see the hand's motion.
- ``finger1`` / ``finger2`` (slide joints along -y / +y, children of the hand): the pad (a core
  box whose face is flat, and capsules rounding its rim at the fingertip and the finger's sides,
  `pad_geometry`; the rim's friction is a fraction of the face's, as a rubber pad's edge holds
  less than its face) and the finger hull (mesh geom of the gripper's finger mesh) less its front
  `HandSpec.pad_depth`, which the pad covers; the whole hull is a second geom that collides only
  in ``check_model``, the same model compiled for the pregrasp check of objects without an exact
  mesh. Joint value q = distance of the pad face from the closing plane = opening / 2.
  Each finger has a force-limited integrated-velocity actuator: ctrl is the finger speed (m/s,
  > 0 opens), the actuator's activation is the position target (integrated from ctrl, clamped
  to [-overshoot, max_opening/2]) and the force is clip(kp (act - q) - kv q̇, ±max_force). A
  per-trial initial activation = initial opening / 2 makes one shared ctrl sequence close every
  trial from its own opening. A joint equality couples the fingers (q1 = q2), as the Panda's
  mechanism does.
- ``object`` (free joint): body frame at the object's centre of mass, axes of the object frame;
  an exact MuJoCo primitive, or one mesh geom per convex part (MuJoCo takes each part's hull).

Contacts: hand geoms (contype 1, conaffinity 2) collide only with object geoms (2, 1), never with
each other. Object geoms have priority 1, so their friction, solref, solimp and condim govern
every hand-object contact (MuJoCo would otherwise take the larger friction of the pair), except
at the pads' rims, priority 2, whose reduced friction governs there.
Gravity is zero; loads are applied as generalized forces on the object's free joint (a world
force at its centre of mass, since the body frame is there).
"""

from __future__ import annotations

import functools
import json
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any, ClassVar

import mujoco
import numpy as np

from datagen.errors import ItemError

__all__ = [
    "Box",
    "HandGeoms",
    "HandSpec",
    "ObjectSpec",
    "PhysicsProfile",
    "TrialModel",
    "add_hand",
    "add_object",
    "build_model",
    "contact_params",
    "hand_spec",
    "mass_properties",
    "mat_to_quat",
    "model_spec",
    "object_initial_pose",
    "pad_geometry",
    "set_check_geometry",
    "trial_model",
]

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Box:
    """A box collider: half sizes and centre (m), axis-aligned in its frame."""

    half: Vec3
    center: Vec3

    @property
    def lo(self) -> np.ndarray:
        return np.subtract(self.center, self.half)

    @property
    def hi(self) -> np.ndarray:
        return np.add(self.center, self.half)


@dataclass(frozen=True)
class Hull:
    """A convex collider: the convex hull of `vertices` (m, in its frame), a MuJoCo mesh geom."""

    vertices: tuple[Vec3, ...]

    def array(self) -> np.ndarray:
        """The vertices as an array [V,3] (float64)."""
        return np.asarray(self.vertices, dtype=np.float64).reshape(-1, 3)


# How far (m) the pad box may stick out of its finger's hull (`_fit_pad`): below the trials'
# pregrasp penetration tolerance (1 mm), so the pad cannot flag a pose the gripper's meshes clear.
PAD_TOLERANCE = 5.0e-4


@functools.lru_cache(maxsize=1)
def _panda_colliders() -> tuple[Box, tuple[Hull, ...], tuple[Hull, ...]]:
    from datagen.gripper import load_gripper

    return _colliders(load_gripper("panda"))


@dataclass(frozen=True)
class HandSpec:
    """Parallel-jaw hand geometry and limits for physics (metres, kilograms, newtons).

    Colliders are the gripper's own meshes as the grasp analysis (`datagen.approach`) sees them:
    each part is the convex hull of its mesh (MuJoCo collides a mesh geom as its hull), plus one
    box pad per finger for the contact patch, fitted within `PAD_TOLERANCE` of the finger's hull
    (`_fit_pad`). The pregrasp check uses exactly these. In the dynamics each finger hull is cut
    `pad_depth` behind the pad's inner face (`build_model`): the pad alone carries the squeeze
    there, as the finger mesh's inner face is not quite flat (facets tilted 0.3-3.7°, see
    docs/calibration.md) and a tilted contact under 70 N makes MuJoCo's soft friction creep.

    Frames: palm hulls are in the gripper frame (origin e, z = approach); the hand origin is at
    z = -fingertip_distance. Finger hulls and the pad are in a *finger frame*: origin at the
    centre of the gripper definition's pad inner face, x as the gripper's, y pointing outward
    (away from the other finger), z = approach; finger k's frame sits at y = ∓q in the gripper
    frame. Finger 1 (at -y) is finger 2 turned 180° about z.

    Defaults: the Franka Panda hand, ``hand_spec(load_gripper("panda"))``: the meshes
    ``pybullet_data/franka_panda/meshes/collision/{hand,finger}.obj`` placed as in ``panda.urdf``
    (finger joints at z = 0.0584 of the hand frame, range 0-0.04 each), the pad of
    ``datagen/grippers/panda.json`` and the link masses of panda.urdf (0.81 / 0.1 kg).
    """

    name: str = "panda"
    max_opening: float = 0.08
    opening_margin: float = 0.02
    fingertip_distance: float = 0.1034
    max_force: float = 70.0  # per finger
    pad: Box = field(default_factory=lambda: _panda_colliders()[0])
    finger_hulls: tuple[Hull, ...] = field(default_factory=lambda: _panda_colliders()[1])
    palm_hulls: tuple[Hull, ...] = field(default_factory=lambda: _panda_colliders()[2])
    pad_depth: float = 0.002  # dynamics: finger hulls start this far behind the pad's inner face
    hand_mass: float = 0.81
    finger_mass: float = 0.1

    def opening(self, width: np.ndarray | float) -> np.ndarray:
        """Initial opening (m) for a grasp of contact width `width` (m): min(w + margin, max)."""
        return np.minimum(np.asarray(width, dtype=np.float64) + self.opening_margin, self.max_opening)


def _hull(points: np.ndarray) -> tuple[Hull, np.ndarray]:
    """The `Hull` of `points` [P,3] (its vertices rounded to 0.1 µm) and its face planes [F,4]
    (n·p + c ≤ 0 inside, |n| = 1)."""
    from scipy.spatial import ConvexHull

    qh = ConvexHull(np.asarray(points, dtype=np.float64))
    vertices = np.round(qh.points[np.sort(qh.vertices)], 7)
    return Hull(tuple(tuple(float(c) for c in v) for v in vertices)), qh.equations


def _clip_hull(points: np.ndarray, normal: np.ndarray, level: float) -> np.ndarray:
    """Vertices [V',3] of hull(`points` [P,3]) ∩ {p: normal·p ≥ level}: the hull's vertices there
    and the points where its edges cross the plane normal·p = level."""
    from scipy.spatial import ConvexHull

    qh = ConvexHull(np.asarray(points, dtype=np.float64))
    p = qh.points
    h = p @ np.asarray(normal, dtype=np.float64) - level
    kept = [p[qh.vertices][h[qh.vertices] >= 0]]
    edges = np.unique(np.sort(qh.simplices[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1), axis=0)
    ha, hb = h[edges[:, 0]], h[edges[:, 1]]
    cross = ha * hb < 0
    t = (ha[cross] / (ha[cross] - hb[cross]))[:, None]
    kept.append(p[edges[cross, 0]] + t * (p[edges[cross, 1]] - p[edges[cross, 0]]))
    return np.unique(np.round(np.concatenate(kept), 9), axis=0)


def _fit_pad(
    lo: np.ndarray,
    hi: np.ndarray,
    planes: np.ndarray,
    tolerance: float,
    step: float = 1e-4,
    reach: float = 4e-3,
) -> tuple[np.ndarray, np.ndarray] | None:
    """The largest-face box [lo', hi'] inside the box [lo, hi] whose corners lie within `tolerance`
    of the convex hull `planes` [F,4] (n·p + c ≤ 0 inside), or None.

    The pad's y extent is kept; its x and z sides move inward by multiples of `step`, at most
    `reach` each (an exhaustive search). A box is inside a convex set when its corners are.
    """
    k = int(round(reach / step)) + 1
    inward = step * np.arange(k)
    x_lo, x_hi, z_lo, z_hi = lo[0] + inward, hi[0] - inward, lo[2] + inward, hi[2] - inward

    def inside(xs: np.ndarray, zs: np.ndarray) -> np.ndarray:
        x, z = np.meshgrid(xs, zs, indexing="ij")
        ok = np.ones(x.shape, dtype=bool)
        for y in (lo[1], hi[1]):
            p = np.stack([x, np.full_like(x, y), z], axis=-1)
            ok &= (p @ planes[:, :3].T + planes[:, 3] <= tolerance).all(-1)
        return ok

    # corners (x_lo | x_hi, z_lo | z_hi): feasible[i, j, l, m] for x_lo[i], x_hi[j], z_lo[l], z_hi[m]
    feasible = (
        inside(x_lo, z_lo)[:, None, :, None]
        & inside(x_lo, z_hi)[:, None, None, :]
        & inside(x_hi, z_lo)[None, :, :, None]
        & inside(x_hi, z_hi)[None, :, None, :]
    )
    width = (x_hi[None, :] - x_lo[:, None])[:, :, None, None]
    height = (z_hi[None, :] - z_lo[:, None])[None, None, :, :]
    area = np.where(feasible & (width > 0) & (height > 0), width * height, -1.0)
    best = np.unravel_index(int(np.argmax(area)), area.shape)
    if area[best] <= 0:
        return None
    i, j, m, n = best
    return np.array([x_lo[i], lo[1], z_lo[m]]), np.array([x_hi[j], hi[1], z_hi[n]])


def _colliders(
    gripper: Any, pad_tolerance: float = PAD_TOLERANCE
) -> tuple[Box, tuple[Hull, ...], tuple[Hull, ...]]:
    """(pad, finger hulls, palm hulls) of a `datagen.gripper.Gripper`, in the `HandSpec` frames."""
    d = float(gripper.fingertip_distance)
    fingers = [p for p in gripper.parts if np.any(p.slide)]
    palms = [p for p in gripper.parts if not np.any(p.slide)]
    finger = next((p for p in fingers if p.slide[1] > 0), None)
    if finger is None or finger.pad_size is None:
        raise ValueError(f"gripper {gripper.name}: needs a finger sliding along +y with a pad")
    # Finger part frame → finger frame: the part is placed at translation + rotation·x (the +y
    # finger needs no rotation about z); the pad's inner face (its -y face) becomes the origin.
    rot, trans = finger.rotation, finger.translation
    pad_c = rot @ finger.pad_center + trans
    pad_half = np.abs(rot @ (finger.pad_size / 2))
    origin = pad_c - np.array([0.0, pad_half[1], 0.0])
    if abs(origin[2] - d) > 1e-4:  # gripper.py puts the pad centres at (0, ±o/2, d)
        raise ValueError(
            f"gripper {gripper.name}: pad centre z {origin[2]:.4f} != fingertip distance {d:.4f}"
        )
    finger_hull, planes = _hull((finger.mesh.vertices @ rot.T + trans) - origin)
    fitted = _fit_pad(pad_c - pad_half - origin, pad_c + pad_half - origin, planes, pad_tolerance)
    if fitted is None:
        raise ValueError(f"gripper {gripper.name}: the pad does not fit inside the finger mesh's hull")
    lo, hi = fitted
    pad = Box(
        tuple(float(v) for v in np.round((hi - lo) / 2, 7)),
        tuple(float(v) for v in np.round((hi + lo) / 2, 7)),
    )
    palm_hulls = []
    for part in palms:
        pv = part.mesh.vertices @ part.rotation.T + part.translation
        palm_hulls.append(_hull(pv - np.array([0.0, 0.0, d]))[0])  # hand frame → gripper frame
    return pad, (finger_hull,), tuple(palm_hulls)


def hand_spec(gripper: Any, base: HandSpec | None = None) -> HandSpec:
    """`HandSpec` of a `datagen.gripper.Gripper` (the one definition every stage shares).

    Taken from the gripper: name, max_opening, opening_margin, fingertip_distance,
    max_finger_force (→ max_force), and the colliders: the hull of each part's mesh at its
    placement (the hand → palm hulls, the finger sliding along +y → the finger hull) and the pad
    box of its finger, shrunk to lie within `PAD_TOLERANCE` of that finger's hull. Masses are not
    in the gripper definition: they stay those of `base` (default: the Panda's, from panda.urdf).
    """
    base = base or HandSpec()
    pad, finger_hulls, palm_hulls = _colliders(gripper)
    return replace(
        base,
        name=str(gripper.name),
        max_opening=float(gripper.max_opening),
        opening_margin=float(gripper.opening_margin),
        fingertip_distance=float(gripper.fingertip_distance),
        max_force=float(gripper.max_finger_force),
        pad=pad,
        finger_hulls=finger_hulls,
        palm_hulls=palm_hulls,
    )


@dataclass(frozen=True)
class PhysicsProfile:
    """MuJoCo solver and contact settings of the grasp trials (calibration: docs/calibration.md).

    The calibration (`datagen.bench_validate.run_calibration`) ran cone × impratio (1, 10, 30) ×
    noslip × timestep (1-4 ms) and pad-rim variants on primitives of the paper's sizes against
    outcomes rigid-body Coulomb physics predicts (analytic positives, the grasp analysis' own
    positives on ellipsoids: held; analytic negatives across box edges and cylinder rims: not held
    at their contacts; a steel cube whose friction bound 2 μ F is 0.8× / 2.5× its weight), on the
    pad-offset pinch against an independent soft-contact reference, and on the analysis'
    positives of the household mug and duck:

    - ``impratio`` 10: MuJoCo's friction is soft, so a held contact creeps under a steady load,
      the faster the lighter the object. At 1 the analysis' off-centre positives creep out of the
      pinch (84 % of primitive positives, 65 % of household ones held); at 30 or with noslip the
      creep stops, but so does the slip of contacts at the pads' weak rim (6-9 mm off the pad
      centre held 72-94 % against the reference's 44 %).
    - ``cone`` elliptic: the exact Coulomb cone; the pyramid holds 10-69 % of the household
      positives. ``noslip_iterations`` 0: noslip costs 26 % more time and holds the rim contacts.
    - ``timestep`` 3 ms, implicitfast, Newton: the offset fall-off and household rates of 2 and
      4 ms within 0.04 / 4 %; the pads sink ≤ 0.96 mm into the positives, within the 2 mm by which
      the finger hulls sit behind the pads (`HandSpec.pad_depth`).
    - Pads: ``pad_rim_radius`` 4 mm, ``pad_rim_friction`` 0.15: held 100 / 94 / 44 / 17 / 0 % at
      0-3 / 3-6 / 6-9 / 9-12 / 12-15 mm off the pad centre (reference 100 / 89 / 44 / 9 / 0 %);
      sharp box pads held 100 / 100 / 94 / 78 / 44 %, a rounded rim at full friction nearly as
      much (a 15-25° rim contact is inside the μ = 1 cone): the rim's weakness does it.
    - Contacts: ``contact_timeconst`` = 2·timestep (the stiffest MuJoCo allows) and ``solimp``
      dmax 0.999: with MuJoCo's default soft contact (0.02 s, 0.95) a 70 N squeeze drives the
      pads ~15 mm into a 1 g cube (penetration scales with the object's inverse mass). ``condim``
      4 with torsional friction μ·``torsion_radius`` (a soft pad's contact patch), ``margin`` 0.
    - ``island_discovery`` off: a trial is one island, discovering it is ~10% of a step.
    """

    timestep: float = 0.003
    integrator: str = "implicitfast"  # euler | rk4 | implicit | implicitfast
    solver: str = "newton"  # pgs | cg | newton
    cone: str = "elliptic"  # pyramidal | elliptic
    impratio: float = 10.0
    noslip_iterations: int = 0
    noslip_tolerance: float = 1e-6
    iterations: int = 100
    ls_iterations: int = 50
    tolerance: float = 1e-8
    condim: int = 4
    margin: float = 0.0
    contact_timeconst: float | None = None  # None: 2 · timestep
    contact_dampratio: float = 1.0
    solimp: tuple[float, float, float, float, float] = (0.99, 0.999, 0.001, 0.5, 2.0)
    torsion_radius: float = 0.003  # m; torsional friction coefficient = μ · this
    weld_timeconst: float = 0.01  # s; hand-to-mocap weld
    finger_kp: float = 20000.0  # N/m
    finger_kv: float = 100.0  # N s/m
    close_overshoot: float = 0.005  # m the target may pass closed: kp · this ≥ max_force
    multiccd: bool = True  # several contacts for flat convex-convex faces (mesh parts on pads)
    island_discovery: bool = False
    pad_rim_radius: float = 0.004  # m; the pads' rounded rim (`pad_geometry`), 0 = sharp box pads
    pad_rim_friction: float = 0.15  # the rim's friction, a fraction of the object's

    def as_dict(self) -> dict[str, Any]:
        """Every field, JSON-ready (stored as the `validated` shard's attributes)."""
        d = asdict(self)
        d["solimp"] = list(self.solimp)
        d["contact_timeconst_effective"] = self.effective_timeconst
        return d

    def to_json(self) -> str:
        return json.dumps(self.as_dict(), sort_keys=True)

    @property
    def effective_timeconst(self) -> float:
        return 2 * self.timestep if self.contact_timeconst is None else float(self.contact_timeconst)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> PhysicsProfile:
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names - {"contact_timeconst_effective"})
        if unknown:
            raise ValueError(f"PhysicsProfile: unknown field(s) {unknown}")
        kw = {k: v for k, v in d.items() if k in names}
        if "solimp" in kw:
            kw["solimp"] = tuple(float(x) for x in kw["solimp"])
        return cls(**kw)


@dataclass(frozen=True, eq=False)
class ObjectSpec:
    """An object for physics, in its object frame (metres, kg/m³).

    `parts_vertices` [P,3] + `parts_offsets` [K+1] are the convex parts (part k = the hull of
    vertices[offsets[k]:offsets[k+1]]); `primitive` (see `datagen.primitives`), when set, is
    simulated exactly and the parts are ignored. `vertices`/`faces` (watertight) give the mass
    properties of mesh objects; `center_mass` and `mass` override what they give, and `inertia`
    [3,3] (kg m², about `center_mass`, object axes), given with both, replaces the integration
    over the mesh (the objects shard stores what `mass_properties` gives, so a 40k-face mesh is
    not integrated again at every model build).
    """

    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None
    parts_vertices: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    parts_offsets: np.ndarray = field(default_factory=lambda: np.zeros(1, np.int64))
    primitive: dict | None = None
    density: float = 150.0
    friction: float = 1.0
    center_mass: np.ndarray | None = None
    mass: float | None = None
    inertia: np.ndarray | None = None
    name: str = "object"

    @classmethod
    def from_item(cls, item: Mapping[str, Any], name: str = "object") -> ObjectSpec:
        """From an `objects` shard item {"datasets": {...}, "attrs": {...}} (schema objects v1)."""
        ds, at = item["datasets"], item["attrs"]
        prim = at.get("primitive") or None
        if isinstance(prim, str):
            prim = json.loads(prim) if prim.strip() else None
        return cls(
            vertices=np.asarray(ds["vertices"]),
            faces=np.asarray(ds["faces"]),
            parts_vertices=np.asarray(ds.get("convex_parts/vertices", np.zeros((0, 3), np.float32))),
            parts_offsets=np.asarray(ds.get("convex_parts/offsets", np.zeros(1, np.int64))),
            primitive=prim,
            density=float(at.get("density", 150.0)),
            friction=float(at.get("friction", 1.0)),
            center_mass=None if at.get("center_mass") is None else np.asarray(at["center_mass"], np.float64),
            mass=None if at.get("mass") is None else float(at["mass"]),
            inertia=None if at.get("inertia") is None else np.asarray(at["inertia"], np.float64),
            name=name,
        )

    @classmethod
    def from_primitive(cls, primitive: dict, density: float = 150.0, friction: float = 1.0) -> ObjectSpec:
        """An exact primitive object (no mesh needed)."""
        return cls(primitive=dict(primitive), density=density, friction=friction, name=primitive["type"])

    @classmethod
    def from_parts(
        cls, parts: list[np.ndarray], density: float = 150.0, friction: float = 1.0, **kw: Any
    ) -> ObjectSpec:
        """From a list of convex part vertex arrays [n_k,3]."""
        offsets = np.cumsum([0] + [len(p) for p in parts]).astype(np.int64)
        pv = np.concatenate(parts).astype(np.float32) if parts else np.zeros((0, 3), np.float32)
        return cls(parts_vertices=pv, parts_offsets=offsets, density=density, friction=friction, **kw)

    @property
    def parts(self) -> list[np.ndarray]:
        o = np.asarray(self.parts_offsets, dtype=np.int64)
        pv = np.asarray(self.parts_vertices, dtype=np.float64)
        return [pv[o[k] : o[k + 1]] for k in range(len(o) - 1)]


@dataclass(eq=False)
class TrialModel:
    """A compiled trial model and the indices `datagen.trials` needs.

    qpos layout: hand free joint [0:7] (pos, quat wxyz), finger1 [7], finger2 [8], object free
    joint [9:16] (its centre of mass, object-frame axes). qvel: hand [0:6], fingers [6:8],
    object [8:14]. Controls (`control_spec`): ctrl [2] (finger speeds, m/s), qfrc_applied [nv],
    mocap_pos [3], mocap_quat [4]; `ctrl_slice` etc. index them in one control row.
    """

    model: mujoco.MjModel
    check_model: mujoco.MjModel | None  # the same model colliding the whole finger hulls (pregrasp check)
    hand: HandSpec
    profile: PhysicsProfile
    object_mass: float
    center_mass: np.ndarray  # object frame, m
    hand_geoms: dict[str, np.ndarray]  # "finger1", "finger2", "palm" -> geom ids
    object_geoms: np.ndarray
    control_spec: int
    ncontrol: int
    nstate: int
    ctrl_slice: slice
    qfrc_slice: slice
    mocap_pos_slice: slice
    mocap_quat_slice: slice
    # state-vector offsets (mjSTATE_FULLPHYSICS: time, qpos, qvel, act, ...)
    qpos_adr: int = 1
    qvel_adr: int = 0
    act_adr: int = 0
    obj_qpos: ClassVar[slice] = slice(9, 16)
    hand_qpos: ClassVar[slice] = slice(0, 7)
    finger_qpos: ClassVar[slice] = slice(7, 9)
    obj_dof: ClassVar[slice] = slice(8, 14)
    finger_dof: ClassVar[slice] = slice(6, 8)


_INTEGRATORS = {
    "euler": mujoco.mjtIntegrator.mjINT_EULER,
    "rk4": mujoco.mjtIntegrator.mjINT_RK4,
    "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
}
_SOLVERS = {
    "pgs": mujoco.mjtSolver.mjSOL_PGS,
    "cg": mujoco.mjtSolver.mjSOL_CG,
    "newton": mujoco.mjtSolver.mjSOL_NEWTON,
}
_CONES = {"pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL, "elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC}

CONTROL_SPEC = int(
    mujoco.mjtState.mjSTATE_CTRL
    | mujoco.mjtState.mjSTATE_QFRC_APPLIED
    | mujoco.mjtState.mjSTATE_MOCAP_POS
    | mujoco.mjtState.mjSTATE_MOCAP_QUAT
)

# Collision classes: hand geoms collide only with object geoms, never with each other.
HAND_CONTACT = {"contype": 1, "conaffinity": 2}
OBJECT_CONTACT = {"contype": 2, "conaffinity": 1}
NO_CONTACT = {"contype": 0, "conaffinity": 0}


def _aabb_inertia(mass: float, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(centre [3], diagonal inertia [3] kg m²) of `mass` spread over the AABB of `points` [P,3]
    (a rough, stable value: the links' real inertia is not in the gripper definition)."""
    lo, hi = points.min(0), points.max(0)
    e2 = (hi - lo) ** 2
    return (lo + hi) / 2, mass / 12 * np.array([e2[1] + e2[2], e2[0] + e2[2], e2[0] + e2[1]])


def _corners(box: Box) -> np.ndarray:
    return np.array(
        [
            [x, y, z]
            for x in (box.lo[0], box.hi[0])
            for y in (box.lo[1], box.hi[1])
            for z in (box.lo[2], box.hi[2])
        ]
    )


def mass_properties(obj: ObjectSpec) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass kg, centre of mass [3] m, inertia [3,3] about it, object axes) of a mesh object.

    From the watertight analysis mesh when there is one (exact for uniform density), else from
    the union of the part hulls (overlapping parts then count twice). `center_mass`/`mass` win;
    with both, a given `inertia` is returned as it is.
    """
    import trimesh

    if obj.inertia is not None and obj.mass and obj.center_mass is not None:
        return float(obj.mass), np.asarray(obj.center_mass, np.float64), np.asarray(obj.inertia, np.float64)
    if obj.vertices is not None and obj.faces is not None and len(obj.faces):
        meshes = [
            trimesh.Trimesh(
                np.asarray(obj.vertices, np.float64), np.asarray(obj.faces, np.int64), process=False
            )
        ]
    else:
        meshes = [trimesh.convex.convex_hull(p) for p in obj.parts]
    volumes = np.array([float(m.volume) for m in meshes])
    volume = float(volumes.sum())
    if not volume > 0 or np.any(volumes <= 0):
        raise ItemError(f"physics: object {obj.name}: volume {volume:.3g} m^3 is not positive")
    mass = float(obj.mass) if obj.mass else obj.density * volume
    centres = np.array([m.center_mass for m in meshes])
    own = volumes @ centres / volume
    com = own if obj.center_mass is None else np.asarray(obj.center_mass, np.float64)
    inertia = np.zeros((3, 3))
    for m, v, c in zip(meshes, volumes, centres, strict=True):
        mk = mass * v / volume
        r = c - com  # trimesh's moment_inertia is about the mesh's own centre, density 1
        inertia += np.asarray(m.moment_inertia) * (mk / v) + mk * (np.dot(r, r) * np.eye(3) - np.outer(r, r))
    return mass, com, inertia


def _check_part(k: int, pts: np.ndarray, name: str) -> None:
    """Reject a convex part MuJoCo cannot hull (too few or coplanar/collinear points)."""
    if len(pts) < 4:
        raise ItemError(f"physics: object {name}: convex part {k} has {len(pts)} vertices (< 4)")
    centred = pts - pts.mean(0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[2] <= 1e-9 * max(sv[0], 1e-12) or sv[2] < 1e-7:
        raise ItemError(f"physics: object {name}: convex part {k} is degenerate (flat or collinear vertices)")


def _add_hull(spec: mujoco.MjSpec, body: Any, name: str, vertices: np.ndarray, **kw: Any) -> Any:
    """A mesh geom `name` of the convex hull of `vertices` [V,3] (body frame)."""
    spec.add_mesh(name=name, uservert=vertices.ravel().tolist())
    return body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name, **kw)


def pad_geometry(pad: Box, rim_radius: float) -> tuple[Box, list[tuple[np.ndarray, np.ndarray]]]:
    """The rounded pad: (core box, rim capsule axes [(start [3], end [3]), ...]), finger frame.

    The pad keeps the outline of `pad`. Its inner face (y = pad.lo[1]) is flat over the core and
    rounds off at the finger's free edges, its tip (+z) and its two sides (±x), as the finger
    mesh does there: the core is the pad less `rim_radius` on those three sides, and a capsule of
    radius `rim_radius` runs along each of its face's edges there, its axis `rim_radius` behind
    the face, so it is tangent to the face along the edge and the pad's section is a rounded
    rectangle. Towards the palm (-z) the finger's inner face goes on past the pad, so the core
    keeps the pad's edge there. Rim radius 0: the box itself, no capsules.
    """
    if rim_radius <= 0:
        return pad, []
    half = np.asarray(pad.half, np.float64)
    if rim_radius > min(half[0], 2 * half[2]) or rim_radius > 2 * half[1]:
        raise ValueError(f"pad rim radius {rim_radius} m does not fit the pad {pad}")
    lo, hi = pad.lo.copy(), pad.hi.copy()
    lo[0] += rim_radius
    hi[0] -= rim_radius
    hi[2] -= rim_radius
    core = Box(tuple(float(v) for v in (hi - lo) / 2), tuple(float(v) for v in (hi + lo) / 2))
    y = pad.lo[1] + rim_radius
    tip = [np.array([lo[0], y, hi[2]]), np.array([hi[0], y, hi[2]])]
    sides = [[np.array([x, y, lo[2]]), np.array([x, y, hi[2]])] for x in (lo[0], hi[0])]
    return core, [tuple(tip), *map(tuple, sides)]


def model_spec(profile: PhysicsProfile, name: str = "grasp_trial", gravity: float = 0.0) -> mujoco.MjSpec:
    """An empty `MjSpec` with the profile's simulation options: gravity off (the trials apply
    loads), or `gravity` m/s² along world -z (a whole scene, `datagen.evaluation.scene_model`)."""
    if profile.integrator not in _INTEGRATORS or profile.solver not in _SOLVERS or profile.cone not in _CONES:
        raise ValueError(f"PhysicsProfile: bad integrator/solver/cone in {profile}")
    spec = mujoco.MjSpec()
    spec.modelname = name
    opt = spec.option
    opt.timestep = profile.timestep
    opt.gravity = [0.0, 0.0, -float(gravity)]
    opt.integrator = _INTEGRATORS[profile.integrator]
    opt.solver = _SOLVERS[profile.solver]
    opt.cone = _CONES[profile.cone]
    opt.impratio = profile.impratio
    opt.noslip_iterations = profile.noslip_iterations
    opt.noslip_tolerance = profile.noslip_tolerance
    opt.iterations = profile.iterations
    opt.ls_iterations = profile.ls_iterations
    opt.tolerance = profile.tolerance
    if not profile.multiccd:
        opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_MULTICCD)
    if not gravity:
        opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_GRAVITY)
    if not profile.island_discovery:
        opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_ISLAND)
    return spec


def contact_params(profile: PhysicsProfile, friction: float) -> dict[str, Any]:
    """Geom contact attributes of the profile for Coulomb friction `friction`."""
    return {
        "condim": profile.condim,
        "margin": profile.margin,
        "solref": [profile.effective_timeconst, profile.contact_dampratio],
        "solimp": list(profile.solimp),
        "friction": [friction, friction * profile.torsion_radius, 0.0],
    }


@dataclass(eq=False)
class HandGeoms:
    """The geom specs `add_hand` made, by role (lists of `mujoco.MjsGeom`).

    ``dynamics`` collide in the trials (palm hulls, pad cores and rims, the finger hulls cut
    behind the pads); ``check`` are the whole finger hulls, colliding only in the pregrasp check
    (`set_check_geometry`); ``rims`` are the pads' rim capsules.
    """

    dynamics: list[Any]
    check: list[Any]
    rims: list[Any]


def add_hand(spec: mujoco.MjSpec, hand: HandSpec, profile: PhysicsProfile, friction: float) -> HandGeoms:
    """Add the hand to `spec`: bodies ``mocap``, ``hand``, ``finger1``/``finger2``, their actuators,
    the finger coupling and the hand-to-mocap weld (see the module docstring).

    `friction`: the Coulomb coefficient of the hand's contacts, of which the pads' rims get the
    fraction `PhysicsProfile.pad_rim_friction` (their geoms have priority 2, over the object's 1,
    so that fraction governs there; everywhere else the object's own friction does).
    """
    if not hand.palm_hulls or not hand.finger_hulls:
        raise ValueError(f"HandSpec {hand.name}: needs palm and finger hulls (see hand_spec)")
    hand_kw = {**HAND_CONTACT, **contact_params(profile, friction)}
    rim_mu = friction * profile.pad_rim_friction
    rim_kw = {**hand_kw, "priority": 2, "friction": [rim_mu, rim_mu * profile.torsion_radius, 0.0]}
    spec.worldbody.add_body(name="mocap", mocap=True)
    hbody = spec.worldbody.add_body(name="hand")
    hbody.add_freejoint(name="hand")
    hbody.explicitinertial = True
    hbody.mass = hand.hand_mass
    palm_points = np.concatenate([h.array() for h in hand.palm_hulls])
    ipos, inertia = _aabb_inertia(hand.hand_mass, palm_points)
    hbody.ipos, hbody.inertia = ipos.tolist(), inertia.tolist()
    geoms = HandGeoms([], [], [])
    for i, hull in enumerate(hand.palm_hulls):
        geoms.dynamics.append(_add_hull(spec, hbody, f"palm{i}", hull.array(), **hand_kw))
    finger_points = np.concatenate([h.array() for h in hand.finger_hulls] + [_corners(hand.pad)])
    # Dynamics: the finger hulls less their front `pad_depth` (left to the pad); pregrasp check:
    # the whole hulls (geoms "..._check", colliding only in the check model).
    cut = hand.pad.lo[1] + hand.pad_depth
    body_hulls = [_clip_hull(h.array(), np.array([0.0, 1.0, 0.0]), cut) for h in hand.finger_hulls]
    for body in body_hulls:
        if len(body) < 4 or np.linalg.svd(body - body.mean(0), compute_uv=False)[2] < 1e-7:
            raise ValueError(f"HandSpec {hand.name}: pad_depth {hand.pad_depth} m leaves a flat finger hull")
    core, rim_axes = pad_geometry(hand.pad, profile.pad_rim_radius)
    for k, sign in ((1, -1.0), (2, 1.0)):
        flip = np.array([sign, sign, 1.0])  # finger1 is finger2 rotated 180° about z: x and y flip
        fb = hbody.add_body(name=f"finger{k}")
        fb.explicitinertial = True
        fb.mass = hand.finger_mass
        ipos, inertia = _aabb_inertia(hand.finger_mass, finger_points)
        fb.ipos, fb.inertia = (ipos * flip).tolist(), inertia.tolist()
        jnt = fb.add_joint(name=f"finger{k}", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0.0, sign, 0.0])
        jnt.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        jnt.range = [0.0, hand.max_opening / 2]
        geoms.dynamics.append(
            fb.add_geom(
                name=f"pad{k}",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=list(core.half),
                pos=(np.asarray(core.center) * flip).tolist(),
                **hand_kw,
            )
        )
        for i, (a, b) in enumerate(rim_axes):
            rim = fb.add_geom(
                name=f"pad{k}_rim{i}",
                type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                fromto=np.concatenate([a * flip, b * flip]).tolist(),
                size=[profile.pad_rim_radius, 0.0, 0.0],
                **rim_kw,
            )
            geoms.dynamics.append(rim)
            geoms.rims.append(rim)
        for i, body in enumerate(body_hulls):
            geoms.dynamics.append(_add_hull(spec, fb, f"finger{k}_{i}", body * flip, **hand_kw))
        for i, hull in enumerate(hand.finger_hulls):
            geoms.check.append(
                _add_hull(spec, fb, f"finger{k}_{i}_check", hull.array() * flip, **{**hand_kw, **NO_CONTACT})
            )
        act = spec.add_actuator(name=f"finger{k}", trntype=mujoco.mjtTrn.mjTRN_JOINT, target=f"finger{k}")
        act.set_to_intvelocity(kp=profile.finger_kp, kv=profile.finger_kv)
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.ctrlrange = [-1.0, 1.0]
        act.actlimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.actrange = [-profile.close_overshoot, hand.max_opening / 2]
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-hand.max_force, hand.max_force]
    # The Panda's fingers are coupled (one motor, rack and pinion): without the coupling, two
    # force-saturated fingers would let the pinched object drift sideways under any load.
    couple = spec.add_equality(
        type=mujoco.mjtEq.mjEQ_JOINT, name1="finger1", name2="finger2", objtype=mujoco.mjtObj.mjOBJ_JOINT
    )
    couple.data = [0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]  # q1 = q2
    couple.solref = [profile.effective_timeconst, 1.0]
    couple.solimp = list(profile.solimp)
    weld = spec.add_equality(
        type=mujoco.mjtEq.mjEQ_WELD, name1="mocap", name2="hand", objtype=mujoco.mjtObj.mjOBJ_BODY
    )
    weld.data = [0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 1, 0]  # anchor, relpose = identity, torquescale 1
    weld.solref = [profile.weld_timeconst, 1.0]
    return geoms


def set_check_geometry(geoms: HandGeoms, check: bool) -> None:
    """Switch the finger colliders between the dynamics' (cut hulls, pads) and the pregrasp check's
    (whole hulls, pads). Takes effect at the next compile: MuJoCo leaves geoms that collide with
    nothing out of its bounding volumes, so the check model is compiled apart."""
    for geom in geoms.dynamics:
        if geom.name.startswith("finger"):
            geom.contype, geom.conaffinity = (
                (0, 0) if check else (HAND_CONTACT["contype"], HAND_CONTACT["conaffinity"])
            )
    for geom in geoms.check:
        geom.contype, geom.conaffinity = (
            (HAND_CONTACT["contype"], HAND_CONTACT["conaffinity"]) if check else (0, 0)
        )


_PRIMITIVE_GEOMS = {
    "box": (mujoco.mjtGeom.mjGEOM_BOX, lambda p: [float(s) / 2 for s in p["size"]]),
    "sphere": (mujoco.mjtGeom.mjGEOM_SPHERE, lambda p: [float(p["radius"]), 0.0, 0.0]),
    "cylinder": (mujoco.mjtGeom.mjGEOM_CYLINDER, lambda p: [float(p["radius"]), float(p["height"]) / 2, 0.0]),
    "ellipsoid": (mujoco.mjtGeom.mjGEOM_ELLIPSOID, lambda p: [float(r) for r in p["radii"]]),
}


def add_object(
    spec: mujoco.MjSpec,
    obj: ObjectSpec,
    profile: PhysicsProfile,
    name: str = "object",
    contact: Mapping[str, int] | None = None,
) -> np.ndarray:
    """Add `obj` to `spec` as a free body `name` (joint `name`, geoms ``<name><k>``) at the origin;
    returns its centre of mass in the object frame (the body frame sits there, object axes).
    `contact`: the geoms' collision classes (contype, conaffinity; default `OBJECT_CONTACT`,
    colliding with the hand only).

    An exact primitive geom (a `mass` override sets its density: MuJoCo then derives every
    constant from it), or one mesh geom per convex part with the mass properties of the
    analysis mesh (`mass_properties`). Object geoms have priority 1: their friction, solref,
    solimp and condim govern their contacts with the hand.
    """
    body = spec.worldbody.add_body(name=name)
    body.add_freejoint(name=name)
    kw = {**(contact or OBJECT_CONTACT), "priority": 1, **contact_params(profile, float(obj.friction))}
    prim = obj.primitive
    if prim:
        from datagen.primitives import closed_form_volume

        kind = prim.get("type")
        if kind not in _PRIMITIVE_GEOMS:
            raise ItemError(f"physics: object {obj.name}: unknown primitive type {kind!r}")
        geom_type, size_of = _PRIMITIVE_GEOMS[kind]
        size = size_of(prim)
        if min(s for s in size if s) <= 0:
            raise ItemError(f"physics: object {obj.name}: non-positive primitive size {prim}")
        density = float(obj.mass) / closed_form_volume(prim) if obj.mass else obj.density
        body.add_geom(name=f"{name}0", type=geom_type, size=size, density=density, **kw)
        return np.zeros(3)  # primitives are centred
    parts = obj.parts
    if not parts:
        raise ItemError(f"physics: object {obj.name}: no primitive and no convex parts")
    for k, pts in enumerate(parts):
        _check_part(k, pts, obj.name)
    mass, com, inertia = mass_properties(obj)
    body.explicitinertial = True
    body.mass = mass
    body.ipos = [0.0, 0.0, 0.0]
    body.fullinertia = [
        inertia[0, 0],
        inertia[1, 1],
        inertia[2, 2],
        inertia[0, 1],
        inertia[0, 2],
        inertia[1, 2],
    ]
    for k, pts in enumerate(parts):
        # Body frame at the centre of mass: the part vertices are shifted by -com.
        _add_hull(spec, body, f"{name}{k}", (pts - com).astype(np.float64), **kw)
    return np.asarray(com, np.float64)


def build_model(
    obj: ObjectSpec,
    hand: HandSpec | None = None,
    profile: PhysicsProfile | None = None,
    *,
    check_model: bool = True,
) -> TrialModel:
    """Compile the trial model of one object (see the module docstring for frames and bodies):
    `model_spec` + `add_hand` + `add_object`.

    `check_model`: also compile the pregrasp check's model (the whole finger hulls colliding);
    the trials need it only where the object has no exact mesh to check against.
    Raises `ItemError` (with the reason) when the object cannot be modelled: a degenerate convex
    part, a non-positive volume, an unknown primitive, or any MuJoCo compile error.
    """
    hand = hand or HandSpec()
    profile = profile or PhysicsProfile()
    spec = model_spec(profile)
    geoms = add_hand(spec, hand, profile, float(obj.friction))
    com = add_object(spec, obj, profile)
    try:
        model = spec.compile()
        check = None
        if check_model:
            set_check_geometry(geoms, True)
            check = spec.compile()
    except Exception as exc:  # MuJoCo raises ValueError with its compiler message
        raise ItemError(f"physics: object {obj.name}: MuJoCo compile failed: {exc}") from exc

    return trial_model(model, hand, profile, com, check_model=check)


def trial_model(
    model: mujoco.MjModel,
    hand: HandSpec,
    profile: PhysicsProfile,
    center_mass: np.ndarray | None = None,
    *,
    check_model: mujoco.MjModel | None = None,
    object_body: str | None = "object",
) -> TrialModel:
    """The `TrialModel` of a compiled model whose first bodies are `add_hand`'s (qpos [0:9]) and
    whose object is body `object_body` (centre of mass `center_mass`, object frame). None: no
    single object (a whole scene, `datagen.evaluation.scene_model`, where only the hand's
    indices and the control layout are used): object mass 0, no object geoms."""
    gid: dict[str, list[int]] = {name: [] for name in ("finger1", "finger2", "palm")}
    for g in range(model.ngeom):
        body = model.body(model.geom_bodyid[g]).name
        if body in ("finger1", "finger2"):
            gid[body].append(g)
        elif body == "hand":
            gid["palm"].append(g)
    object_id = model.body(object_body).id if object_body is not None else -1

    def span(bit: int) -> slice:
        below = CONTROL_SPEC & (bit - 1)
        start = mujoco.mj_stateSize(model, below)
        return slice(start, start + mujoco.mj_stateSize(model, bit))

    S = mujoco.mjtState
    nq, nv = model.nq, model.nv
    return TrialModel(
        model=model,
        check_model=check_model,
        hand=hand,
        profile=profile,
        object_mass=float(model.body_mass[object_id]) if object_id >= 0 else 0.0,
        center_mass=np.zeros(3) if center_mass is None else center_mass,
        hand_geoms={k: np.asarray(v, np.int64) for k, v in gid.items()},
        object_geoms=np.flatnonzero(model.geom_bodyid == object_id),  # none for -1
        control_spec=CONTROL_SPEC,
        ncontrol=mujoco.mj_stateSize(model, CONTROL_SPEC),
        nstate=mujoco.mj_stateSize(model, S.mjSTATE_FULLPHYSICS),
        ctrl_slice=span(int(S.mjSTATE_CTRL)),
        qfrc_slice=span(int(S.mjSTATE_QFRC_APPLIED)),
        mocap_pos_slice=span(int(S.mjSTATE_MOCAP_POS)),
        mocap_quat_slice=span(int(S.mjSTATE_MOCAP_QUAT)),
        qpos_adr=1,
        qvel_adr=1 + nq,
        act_adr=1 + nq + nv,
    )


def object_initial_pose(frames: np.ndarray, center_mass: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Object free-joint pose (pos [M,3], quat wxyz [M,4]) in the gripper frame of each trial.

    `frames` [M,4,4] are the grasp frames in the object frame; the joint sits at the object's
    centre of mass `center_mass` (object frame). World = gripper frame, so the object pose is
    frames⁻¹ applied to the centre of mass.
    """
    R = frames[:, :3, :3]
    e = frames[:, :3, 3]
    Rt = np.transpose(R, (0, 2, 1))
    pos = np.einsum("mij,mj->mi", Rt, center_mass[None, :] - e)
    return pos, mat_to_quat(Rt)


def mat_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternions wxyz [M,4] of rotation matrices [M,3,3] (sign: w ≥ 0)."""
    R = np.asarray(R, np.float64)
    q = np.empty((len(R), 4))
    for i, r in enumerate(R):  # small M; mju_mat2Quat is exact and branch-safe
        mujoco.mju_mat2Quat(q[i], r.ravel())
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    return q / np.linalg.norm(q, axis=1, keepdims=True)
