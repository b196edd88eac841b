"""Contact labels moved into a scene (paper §4 "Scene construction", docs/design.md §6.4).

Each object's pairs are moved to the world by its pose. Physics validity belongs to the pair (the
outcomes of its tried approaches, combined by a rule), because in free space only the fingers
touch the object. Every approach that was free of the object in the single-mesh analysis is
checked again against the whole scene (every object, the tray and the ground), and a pair is
positive when it is physics-valid and some approach is free in the scene and executable.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cache

import numpy as np
import trimesh

from datagen.geometry.tray import BASE_HALF, FLOOR_Z, WALL_ANGLE, tray_mesh
from datagen.grasps.approach import approach_vector, approach_vectors
from datagen.grasps.collision import collides_fcl
from datagen.grasps.free_mask import surface_free_mask
from datagen.grasps.gripper import Gripper, grasp_frame
from datagen.grasps.surface_tree import Surface, prepare_surface
from datagen.memo import LRU, content_key

# Physics verdicts of a pair.
UNTRIED, INVALID, VALID = -1, 0, 1
GROUND_HALF = 0.5  # m; half-size of the ground slab under the tray


def physics_verdict(num_pairs: int, pair: np.ndarray, success: np.ndarray, rule: str = "all") -> np.ndarray:
    """[N] int8 per pair: VALID or INVALID from its trials combined by `rule` (all, any), else UNTRIED."""
    verdict = np.full(num_pairs, UNTRIED, dtype=np.int8)
    if len(pair) == 0:
        return verdict
    if rule not in ("all", "any"):
        raise ValueError(f"unknown physics rule {rule!r} (all or any)")
    order = np.argsort(pair, kind="stable")
    pairs, starts = np.unique(pair[order], return_index=True)
    combine = np.logical_and if rule == "all" else np.logical_or
    verdict[pairs] = np.where(combine.reduceat(success[order], starts), VALID, INVALID)
    return verdict


def ground_mesh(thickness: float = 0.01) -> trimesh.Trimesh:
    """A slab whose top face is the ground plane z = 0 (world frame, m)."""
    box = trimesh.creation.box((2 * GROUND_HALF, 2 * GROUND_HALF, thickness))
    box.apply_translation((0.0, 0.0, -thickness / 2))
    return box


@cache
def fixtures_mesh() -> trimesh.Trimesh:
    """The tray and the ground slab under it, world frame: the scene's static geometry."""
    return trimesh.util.concatenate([tray_mesh(), ground_mesh()])


def scene_mesh(
    meshes: list[trimesh.Trimesh], poses: np.ndarray, fixed: list[trimesh.Trimesh]
) -> trimesh.Trimesh:
    """All object meshes posed in the world ([K,4,4] object→world) plus the fixed meshes, as one mesh."""
    posed = [mesh.copy().apply_transform(pose) for mesh, pose in zip(meshes, poses, strict=True)]
    return trimesh.util.concatenate(posed + list(fixed))


def to_world(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    return np.asarray(points, dtype=np.float64) @ pose[:3, :3].T + pose[:3, 3]


def in_tray_interior(
    gripper: Gripper, frames: np.ndarray, widths: np.ndarray, margin: float = 1e-4
) -> np.ndarray:
    """[M] bool: every collider the check of a grasp of width widths[m] places
    (`Gripper.check_vertices`) at grasp frame frames[m] [M,4,4] (world) lies in the tray's open
    interior.

    The interior (above the floor, inside the inner wall planes, extended upward) is convex and the
    tray and ground lie outside it, so a convex collider whose vertices are all inside cannot
    touch them.
    """
    inside = np.ones(len(frames), dtype=bool)
    slope = np.tan(WALL_ANGLE)
    # a pair's width recurs at each of its approaches: its colliders are placed once per width.
    # Last-bit roundings of that or of the matmul below cannot change a label: a point this
    # screen calls outside is checked exactly, and one it calls inside is 0.1 mm in
    width, row = np.unique(np.asarray(widths, dtype=np.float64), return_inverse=True)
    placed = [gripper.check_vertices(width, c) for c in range(len(gripper.check_entries))]  # [U,V,3]
    for start in range(0, len(frames), 4096):
        block = slice(start, start + 4096)
        for vertices in placed:
            local = vertices[row[block]]  # [M,V,3] grasp frame
            points = local @ np.swapaxes(frames[block, :3, :3], 1, 2) + frames[block, None, :3, 3]
            z = points[..., 2]
            reach = BASE_HALF + (z - FLOOR_Z) / slope - margin
            ok = (
                (z >= FLOOR_Z + margin)
                & (np.abs(points[..., 0]) <= reach)
                & (np.abs(points[..., 1]) <= reach)
            )
            inside[block] &= ok.all(axis=1)
    return inside


# Surfaces of the objects this process has posed in scenes, by mesh content: a worker builds an
# object's hierarchy once and reuses it in every later scene (about 0.1 s per object).
_surfaces: LRU[Surface | None] = LRU(256)


def object_surface(vertices: np.ndarray, faces: np.ndarray) -> Surface | None:
    """`prepare_surface` of an object mesh (object frame), kept for the next scenes (LRU)."""
    return _surfaces.get(content_key(vertices, faces), lambda: prepare_surface(vertices, faces))


@cache
def gripper_reach(gripper: Gripper) -> float:
    """Distance (m) from the contacts' midpoint e within which the gripper lies, as checked for a
    grasp of any width (`Gripper.check_vertices`; the largest over widths 0.25 mm apart, and the
    most any of its points moves between two of them)."""
    widths = np.r_[np.arange(0.0, gripper.max_opening, 2.5e-4), gripper.max_opening]
    reach, step = 0.0, 0.0
    for c in range(len(gripper.check_entries)):
        points = gripper.check_vertices(widths, c)
        reach = max(reach, float(np.linalg.norm(points, axis=2).max()))
        step = max(step, float(np.linalg.norm(np.diff(points, axis=0), axis=2).max(initial=0.0)))
    return reach + step


def scene_free_mask(
    gripper: Gripper,
    objects: Sequence[tuple[Surface | None, np.ndarray]],
    p1: np.ndarray,
    p2: np.ndarray,
    approach0: np.ndarray,
    object_free: np.ndarray,
    pair_object: np.ndarray | None = None,
) -> np.ndarray:
    """[N,A] bool: approach free of its object (the analysis mask) AND of the rest of the scene.

    `objects`: each object's `Surface` (`prepare_surface` of its analysis mesh, object frame; None
    for an empty mesh) with its pose [4,4] object→world. `pair_object` [N]: index into `objects`
    of each pair's own object, skipped for it (`object_free` holds it already); None checks every
    object. p1, p2, approach0 in the world frame (m). Each pair goes, in the object's frame,
    through the exact `surface_free_mask` of every object within the gripper's reach; so an
    object's hierarchy is built once and serves every scene it is posed in. The tray and the
    ground (`fixtures_mesh`) go through python-fcl pose by pose, and only where everything else
    left the approach free and the gripper is not wholly inside the tray's interior, because
    `free_mask` cuts every large triangle into millimetre pieces. Never free where the gripper's
    real meshes touch the scene.
    """
    free = object_free.copy()
    if len(p1) == 0:
        return free
    num_approaches = object_free.shape[1]
    centre, reach = 0.5 * (p1 + p2), gripper_reach(gripper)
    for j, (surface, pose) in enumerate(objects):
        if surface is None:
            continue
        near = np.linalg.norm(centre - to_world(pose, surface.centre), axis=1) <= reach + surface.radius
        if pair_object is not None:
            near &= pair_object != j
        rows = np.flatnonzero(near & free.any(1))
        if len(rows):
            rotation, shift = pose[:3, :3], pose[:3, 3]
            # world → object frame: Rᵀ (x - t), as row vectors (x - t) R
            free[rows] &= surface_free_mask(
                gripper,
                surface,
                (p1[rows] - shift) @ rotation,
                (p2[rows] - shift) @ rotation,
                approach0[rows] @ rotation,
                num_approaches,
            )
    pair, k = np.nonzero(free)
    if len(pair):
        a = approach_vector(p2[pair] - p1[pair], approach0[pair], k, num_approaches)
        frames = grasp_frame(p1[pair], p2[pair], a)
        widths = np.linalg.norm(p2[pair] - p1[pair], axis=1)
        near = ~in_tray_interior(gripper, frames, widths)
        fixtures = fixtures_mesh()
        hit = collides_fcl(gripper, fixtures.vertices, fixtures.faces, frames[near], widths[near])
        free[pair[near], k[near]] = ~hit
    return free


def executable(
    p1: np.ndarray, p2: np.ndarray, approach0: np.ndarray, num_approaches: int, max_angle: float
) -> np.ndarray:
    """[N,A] bool: approach k points downward, within `max_angle` (rad, < π/2 + 0) of world -z.

    With max_angle = π/2 every strictly downward approach (a_z < 0) is executable.
    """
    a = approach_vectors(p2 - p1, approach0, num_approaches)
    return a[..., 2] < -np.cos(max_angle) - 1e-9
