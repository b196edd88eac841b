"""Parallel-jaw gripper model: parts as functions of the opening, the pads, d(o) and the poses checked.

A gripper is data (`schemas/gripper.v1.json`, loaded by `datagen.grasps.gripper_file`); this module
is its geometry. Frames, all in metres; poses are 4×4 float64 homogeneous matrices:

- Grasp frame (docs/design.md §3, paper Eq. 1): for contacts p1, p2 the closing axis
  g = (p2 - p1)/|p2 - p1| is y, the approach a (⊥ g, from the hand towards the object) is z,
  x = g × a; the origin e = (p1 + p2)/2.
- Hand frame: origin at the hand's base, same axes. At opening o (the distance between the pad
  faces) the two pad-face centres lie at (x_p, ±o/2, d(o)), d(o) the *depth*; a grasp of width w
  puts the hand at e - d(w)·a, so the pads meet the contacts: `hand_pose`.
- Part frames: the frame of each part's geometry; its pose in the hand frame at opening o is
  fixed, a linear slide (translation xyz + o·slide, rotation rpy) or interpolated from a table of
  poses at K openings (positions linearly, rotations by slerp).

The check of a grasp of width w (`check_entries`): the gripper open at o = min(w + margin, max)
(the pads d(w) - d(o) behind e), and the closing from o to w: every moving part without a pad
(a four-bar's links) as the convex hull of its poses at `sweep_steps` + 1 openings from o to w,
and each finger swept along the approach over the depths its pad passes through while closing
(its closing motion along g is the grasp itself). A straight slide at a fixed depth (the Panda)
has nothing to sweep: its check is the open gripper alone.
"""

from __future__ import annotations

import functools
import hashlib
from dataclasses import dataclass, field

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation, Slerp

# A finger's pad must keep its orientation and its place across the closing axis to within this
# (m, and rad for the rotation): the parallel-jaw model sweeps it along the approach only.
PAD_TOLERANCE = 1e-6


@dataclass(frozen=True, eq=False)
class Pad:
    """A finger's pad: a box of edge lengths `size` [3] centred at `center` [3] in its part's
    frame, gripping with the face whose inward normal (towards the other finger) is `normal` [3],
    a unit box axis."""

    size: np.ndarray
    center: np.ndarray
    normal: np.ndarray

    @property
    def face_center(self) -> np.ndarray:
        """The centre of the gripping face [3], part frame (m)."""
        return self.center + self.normal * (0.5 * float(np.abs(self.normal) @ self.size))


@dataclass(frozen=True, eq=False)
class GripperPart:
    """One rigid part: `mesh` in the part frame, `mass` (kg), an optional `pad`, and its motion.

    Fixed or sliding: `rotation` [3,3], `translation` [3] (its pose in the hand frame at opening
    0) and `slide` [3] (hand-frame displacement per metre of opening). Tabulated: `table_openings`
    [K] (increasing), `table_translations` [K,3] and `table_rotations` (a scipy `Rotation` of K).
    """

    name: str
    mesh: trimesh.Trimesh
    rotation: np.ndarray
    translation: np.ndarray
    slide: np.ndarray
    mass: float = 0.0
    pad: Pad | None = None
    table_openings: np.ndarray | None = None
    table_translations: np.ndarray | None = None
    table_rotations: Rotation | None = None

    @property
    def moves(self) -> bool:
        return self.table_openings is not None or bool(np.any(self.slide))

    def positions(self, openings: np.ndarray | float) -> np.ndarray:
        """Part-frame origins in the hand frame [N,3] at openings [N] (m): the translations of
        `poses`, without their rotations (which cost far more)."""
        o = np.atleast_1d(np.asarray(openings, dtype=np.float64))
        if self.table_openings is None:
            return self.translation + o[:, None] * self.slide
        k = self.table_openings
        clipped = np.clip(o, k[0], k[-1])
        return np.stack([np.interp(clipped, k, self.table_translations[:, axis]) for axis in range(3)], 1)

    def poses(self, openings: np.ndarray | float) -> np.ndarray:
        """Part-frame poses in the hand frame [N,4,4] at openings [N] (m)."""
        o = np.atleast_1d(np.asarray(openings, dtype=np.float64))
        poses = np.tile(np.eye(4), (len(o), 1, 1))
        poses[:, :3, 3] = self.positions(o)
        if self.table_openings is None:
            poses[:, :3, :3] = self.rotation
            return poses
        k = self.table_openings
        poses[:, :3, :3] = Slerp(k, self.table_rotations)(np.clip(o, k[0], k[-1])).as_matrix()
        return poses


@dataclass(frozen=True)
class CheckEntry:
    """One collider of the check (`Gripper.check_poses`): `part` (index) and `kind`: ``open`` (the
    part at o), ``advance`` (a finger at o swept along the approach over the depths it closes
    through) or ``closing`` (a moving part without a pad, a four-bar's link: the convex hull of
    its poses at `sweep_steps` + 1 openings from o to w)."""

    part: int
    kind: str


@dataclass(frozen=True, eq=False)
class Gripper:
    """A parallel-jaw gripper (see the module docstring; units m, kg, N, m/s).

    `definition`: the file's JSON as a dict (what records and shards store); `digest`: sha256 of
    its content (the definition and every mesh file it names), an input of a dataset's record.
    `fixed_depth`: a constant d stated by the definition (legacy `fingertip_distance`), else None.
    """

    name: str
    parts: tuple[GripperPart, ...]
    max_opening: float
    opening_margin: float
    max_finger_force: float
    closing_speed: float
    min_opening: float = 0.0
    sweep_steps: int = 4
    fixed_depth: float | None = None
    definition: dict = field(default_factory=dict)
    digest: str = ""

    # -- structure -------------------------------------------------------------------------

    @property
    def fingers(self) -> tuple[GripperPart, ...]:
        """The two parts with a pad, in definition order."""
        return tuple(p for p in self.parts if p.pad is not None)

    @property
    def finger_indices(self) -> tuple[int, ...]:
        return tuple(i for i, p in enumerate(self.parts) if p.pad is not None)

    @functools.cached_property
    def fixed_depth_hand(self) -> bool:
        """Whether d(o) is the same at every opening (a straight slide at a fixed depth); computed
        once per gripper."""
        return self.fixed_depth is not None or bool(np.ptp(self.depth(self.opening_table())) == 0.0)

    def opening_table(self) -> np.ndarray:
        """The openings [K] (m) the definition tabulates within [min, max], both ends included
        (for a slide-only gripper: the two ends)."""
        nodes = [self.min_opening, self.max_opening]
        for part in self.parts:
            if part.table_openings is not None:
                nodes += list(part.table_openings)
        nodes = np.unique(np.asarray(nodes, dtype=np.float64))
        return nodes[(nodes >= self.min_opening) & (nodes <= self.max_opening)]

    # -- the opening and the depth ---------------------------------------------------------

    def opening(self, width: np.ndarray | float) -> np.ndarray:
        """Opening (m) a grasp of contact width `width` (m) is checked and starts at
        (`pregrasp_opening`)."""
        return pregrasp_opening(width, self.opening_margin, self.max_opening)

    def hand_poses(self, openings: np.ndarray | float) -> np.ndarray:
        """Poses [N,P,4,4] of every part in the hand frame at openings [N] (m)."""
        return np.stack([part.poses(openings) for part in self.parts], axis=1)

    def pad_faces(self, openings: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Centres [N,2,3] and inward unit normals [N,2,3] of the two pad faces in the hand
        frame at openings [N] (m), fingers in definition order."""
        centres, normals = [], []
        for part in self.fingers:
            poses = part.poses(openings)
            centres.append(poses[:, :3, :3] @ part.pad.face_center + poses[:, :3, 3])
            normals.append(poses[:, :3, :3] @ part.pad.normal)
        return np.stack(centres, axis=1), np.stack(normals, axis=1)

    def depth(self, openings: np.ndarray | float) -> np.ndarray:
        """d(o) [N] (m): the depth of the pad-face centres along the approach (their mean z in the
        hand frame) at openings [N]; the stated constant where the definition gives one."""
        o = np.atleast_1d(np.asarray(openings, dtype=np.float64))
        if self.fixed_depth is not None:
            return np.full(len(o), self.fixed_depth)
        return self.pad_faces(o)[0][..., 2].mean(axis=1)

    @property
    def fingertip_distance(self) -> float:
        """d of a gripper whose depth is constant (the Panda's 0.1034 m); a ValueError for one
        whose depth changes with the opening (ACRONYM's frames assume a constant one)."""
        if not self.fixed_depth_hand:
            raise ValueError(f"gripper {self.name}: its pad depth changes with the opening")
        return float(self.depth(self.max_opening)[0])

    # -- poses in the grasp frame ----------------------------------------------------------

    def hand_pose(self, frame: np.ndarray, width: np.ndarray | float) -> np.ndarray:
        """Hand-frame poses [...,4,4] for grasp frames [...,4,4] of contact width `width` (m,
        scalar or one per frame): the frame moved by -d(w) along its z (a), same rotation, so
        the pad-face centres at opening w land on e ± (w/2)·g."""
        frame = np.asarray(frame, dtype=np.float64)
        d = self.depth(np.broadcast_to(np.asarray(width, dtype=np.float64), frame.shape[:-2]).ravel())
        offset = np.tile(np.eye(4), (len(d), 1, 1))
        offset[:, 2, 3] = -d
        return frame @ offset.reshape(*frame.shape[:-2], 4, 4)

    def part_poses(self, opening: float, width: float | None = None) -> np.ndarray:
        """Poses [P,4,4] of the part frames in the grasp frame of a grasp of width `width` (m;
        default `opening`, the pads at the contacts) with the fingers at `opening` (m)."""
        poses = self.hand_poses(float(opening))[0]
        poses[:, 2, 3] -= self.depth(opening if width is None else width)[0]
        return poses

    def collision_meshes(
        self, opening: float, width: float | None = None
    ) -> list[tuple[trimesh.Trimesh, np.ndarray]]:
        """(mesh in its part frame, [4,4] pose in the grasp frame) of every part at `opening` (m)
        for a grasp of width `width` (default `opening`)."""
        return [(p.mesh, pose) for p, pose in zip(self.parts, self.part_poses(opening, width), strict=True)]

    def surface_points(
        self, opening: float, spacing: float = 0.003, width: float | None = None
    ) -> np.ndarray:
        """Points [P,3] of the gripper surface in the grasp frame (m), about `spacing` apart, at
        `opening` for a grasp of width `width` (default `opening`).

        Deterministic: a barycentric lattice of step ≤ spacing/2 on every triangle, thinned to the
        lexicographically smallest point per cube of edge `spacing` (cubes of the part frame, so
        the points ride with their parts).
        """
        return np.concatenate(
            [
                trimesh.transform_points(points, pose)
                for points, pose in zip(
                    self.part_surface_points(spacing), self.part_poses(opening, width), strict=True
                )
            ]
        )

    def part_surface_points(self, spacing: float = 0.003) -> list[np.ndarray]:
        """`surface_points` of each part in its own frame (m)."""
        points = []
        for part in self.parts:
            dense = _lattice_points(part.mesh.triangles, spacing / 2)
            cells = np.floor(dense / spacing).astype(np.int64)
            cells -= cells.min(0)
            key = np.ravel_multi_index(cells.T, cells.max(0) + 1)
            order = np.lexsort((dense[:, 2], dense[:, 1], dense[:, 0], key))
            first = np.r_[True, key[order][1:] != key[order][:-1]]
            points.append(dense[order[first]])
        return points

    # -- the collision check of a grasp ----------------------------------------------------

    @functools.cached_property
    def check_entries(self) -> tuple[CheckEntry, ...]:
        """The colliders the check of a grasp places (see the module docstring), one per part."""
        sweep = not self.fixed_depth_hand
        entries = []
        for i, part in enumerate(self.parts):
            if part.pad is not None:
                entries.append(CheckEntry(i, "advance" if sweep else "open"))
            else:
                entries.append(CheckEntry(i, "closing" if part.moves else "open"))
        return tuple(entries)

    def closing_openings(self, widths: np.ndarray) -> np.ndarray:
        """[N, K] the K = `sweep_steps` + 1 openings (m) a closing entry is posed at for grasps of
        widths [N] (m): equal steps from o = opening(w) down to w."""
        w = np.asarray(widths, dtype=np.float64).reshape(-1)
        o = self.opening(w)
        t = np.arange(self.sweep_steps + 1) / self.sweep_steps
        return o[:, None] - t[None, :] * (o - w)[:, None]

    def closing_poses(self, part: int, openings: np.ndarray, widths: np.ndarray) -> np.ndarray:
        """[N, K, 4, 4] the frames of `part` in the grasp frames of grasps of widths [N] (m) with
        the fingers at `openings` [N, K] (m): a closing link's poses as it closes."""
        w = np.asarray(widths, dtype=np.float64).reshape(-1)
        poses = self.parts[part].poses(np.ravel(openings)).reshape(len(w), -1, 4, 4)
        poses[..., 2, 3] -= self.depth(w)[:, None]
        return poses

    def check_poses(self, widths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Poses [N,C,4,4] of the check entries' part frames at o in the grasp frames of grasps
        of widths [N] (m), and each advance entry's sweep [N,C,2]: the interval [lo, hi] (m,
        ≤ 0 ≤ hi) of its displacement along the approach from that pose over the closing (0
        elsewhere; a closing entry's other poses: `check_vertices`)."""
        w = np.asarray(widths, dtype=np.float64).reshape(-1)
        o = self.opening(w)
        entries = self.check_entries
        poses = np.empty((len(w), len(entries), 4, 4))
        sweep = np.zeros((len(w), len(entries), 2))
        for c, entry in enumerate(entries):
            poses[:, c] = self.parts[entry.part].poses(o)
            if entry.kind == "advance":
                sweep[:, c] = self.advance_range(entry.part, w)
        poses[:, :, 2, 3] -= self.depth(w)[:, None]
        return poses, sweep

    def check_vertices(self, widths: np.ndarray, entry: int) -> np.ndarray:
        """[N, V, 3] the points (grasp frame, m) whose convex hull is check entry `entry` for
        grasps of widths [N] (m): its part's hull vertices at o, at both ends of an advance
        entry's sweep, at each of a closing entry's openings."""
        w = np.asarray(widths, dtype=np.float64).reshape(-1)
        e = self.check_entries[entry]
        part = self.parts[e.part]
        hull = part.mesh.convex_hull.vertices
        if e.kind == "closing":
            poses = self.closing_poses(e.part, self.closing_openings(w), w)
            return np.einsum("nkij,vj->nkvi", poses[..., :3, :3], hull).reshape(len(w), -1, 3) + np.repeat(
                poses[..., :3, 3], len(hull), axis=1
            )
        poses, sweep = self.check_poses(w)
        placed = np.einsum("nij,vj->nvi", poses[:, entry, :3, :3], hull) + poses[:, entry, None, :3, 3]
        if e.kind == "open":
            return placed
        lift = [0.0, 0.0, 1.0]
        return np.concatenate([placed + sweep[:, entry, end, None, None] * lift for end in (0, 1)], axis=1)

    def check_meshes(self, width: float) -> list[tuple[trimesh.Trimesh, np.ndarray]]:
        """(mesh in its frame, [4,4] pose in the grasp frame) of every check entry for a grasp of
        contact width `width` (m): a part at o as its own mesh; a swept finger or a closing link
        as the convex hull of its `check_vertices` (identity pose)."""
        poses, sweep = self.check_poses(np.array([float(width)]))
        out = []
        for c, entry in enumerate(self.check_entries):
            moving = entry.kind == "closing" or (entry.kind == "advance" and sweep[0, c, 1] > sweep[0, c, 0])
            if moving:
                out.append((trimesh.convex.convex_hull(self.check_vertices([width], c)[0]), np.eye(4)))
            else:
                out.append((self.parts[entry.part].mesh, poses[0, c]))
        return out

    def advance_range(self, part: int, widths: np.ndarray) -> np.ndarray:
        """[N,2]: the lowest and highest approach-axis displacement (m) of finger `part` from its
        place at o = opening(w) as it closes to w, for widths [N] (exact: its depth is piecewise
        linear in the opening, so the extremes lie at the ends or at table openings between)."""
        p = self.parts[part]
        w = np.asarray(widths, dtype=np.float64)
        o = self.opening(w)
        z = lambda s: p.positions(s)[:, 2]  # noqa: E731 - the part's depth at openings s
        z_open = z(o)
        closed = z(w) - z_open
        lo, hi = np.minimum(closed, 0.0), np.maximum(closed, 0.0)
        if p.table_openings is not None:
            nodes = p.table_openings
            inside = (nodes[None, :] > w[:, None]) & (nodes[None, :] < o[:, None])
            rise = z(nodes)[None, :] - z_open[:, None]
            lo = np.minimum(lo, np.where(inside, rise, 0.0).min(1))
            hi = np.maximum(hi, np.where(inside, rise, 0.0).max(1))
        return np.stack([lo, hi], axis=1)


def _lattice_points(triangles: np.ndarray, step: float) -> np.ndarray:
    """Points of a barycentric lattice on each triangle [T,3,3], n divisions with max edge / n ≤ step."""
    edges = np.linalg.norm(triangles - np.roll(triangles, 1, axis=1), axis=2).max(1)
    divisions = np.maximum(np.ceil(edges / step), 1).astype(int)
    points = []
    for n in np.unique(divisions):
        i, j = np.divmod(np.arange((n + 1) ** 2), n + 1)
        inside = i + j <= n
        bary = np.stack([n - i - j, i, j], axis=1)[inside] / n
        points.append(np.einsum("kv,tvc->tkc", bary, triangles[divisions == n]).reshape(-1, 3))
    return np.concatenate(points)


def pregrasp_opening(width: np.ndarray | float, margin: float, max_opening: float) -> np.ndarray:
    """The opening (m) a grasp of contact width `width` (m) is checked at and its trial starts
    from: min(w + margin, max). One rule for the analysis' check and the physics hand."""
    return np.minimum(np.asarray(width, dtype=np.float64) + margin, max_opening)


def grasp_frame(p1: np.ndarray, p2: np.ndarray, approach: np.ndarray) -> np.ndarray:
    """Grasp frames [N,4,4] (paper Eq. 1) for contacts p1, p2 [N,3] and approach vectors [N,3].

    y = g = (p2 - p1)/|p2 - p1|, z = the approach made orthogonal to g and normalised, x = g × z,
    origin e = (p1 + p2)/2. All in the frame of the inputs (object or world), metres.
    """
    p1 = np.atleast_2d(np.asarray(p1, dtype=np.float64))
    p2 = np.atleast_2d(np.asarray(p2, dtype=np.float64))
    a = np.atleast_2d(np.asarray(approach, dtype=np.float64))
    g = p2 - p1
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    a = a - (a * g).sum(1, keepdims=True) * g
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    frames = np.tile(np.eye(4), (len(g), 1, 1))
    frames[:, :3, 0] = np.cross(g, a)
    frames[:, :3, 1] = g
    frames[:, :3, 2] = a
    frames[:, :3, 3] = 0.5 * (p1 + p2)
    return frames


def definition_digest(canonical: str, mesh_files: list[bytes]) -> str:
    """sha256 (hex) of a definition's canonical JSON and the bytes of the mesh files it names."""
    h = hashlib.sha256(canonical.encode())
    for data in mesh_files:
        h.update(hashlib.sha256(data).digest())
    return h.hexdigest()
