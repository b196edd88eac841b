"""Turning a mesh file into an analysis-ready object: load, clean, close, remesh, decompose.

Frames and units: every mesh stays in its own file frame (the object's pose is the mesh frame; it
is never re-centred), scaled to metres. The centre of mass is reported separately. Volumes in m³,
masses in kg, densities in kg/m³.

Every unusable input raises `datagen.errors.ItemError` whose message starts with the file (or
source) name and says what is wrong.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from datagen.errors import ItemError
from datagen.manifest import canonical_json
from datagen.quiet import import_pybullet, redirect_fd
from datagen.schemas import section_defaults

__all__ = [
    "BODY_WELD_GAP",
    "COACD_THRESHOLD",
    "CONVEX_TOLERANCE",
    "DECOMPOSITIONS",
    "Decomposition",
    "HOLE_FRACTION",
    "MIN_EXTENT",
    "MIN_VOLUME",
    "SUPPORTED_SUFFIXES",
    "Repair",
    "convex_parts",
    "decompose",
    "decomposition_fidelity",
    "load_mesh",
    "object_record",
    "sorted_extents",
    "pack_parts",
    "prepare_mesh",
    "raycasting_scene",
    "unpack_parts",
]

SUPPORTED_SUFFIXES = (".obj", ".stl", ".ply", ".glb")
#: Below these the object is flat or empty (m³, m).
MIN_VOLUME = 1e-9
MIN_EXTENT = 1e-4
#: A mesh whose volume is within this fraction of its convex hull's counts as convex.
CONVEX_TOLERANCE = 1e-3
# Above this multiple of max_faces, vertex clustering (linear time) cuts the mesh to about
# _CLUSTER_TARGET x max_faces before quadric decimation. Measured on one core, 2.5 M-face sphere:
# quadric alone 2.5 M -> 20 k takes 34 s; cluster + quadric 3 s (-> 20 k) and 7 s (-> 200 k).
_CLUSTER_ABOVE = 4
_CLUSTER_TARGET = 2


# --------------------------------------------------------------------------------------------
# loading


def _declared_faces(path: Path, suffix: str) -> int | None:
    """Face count from a binary STL or a PLY header, without reading the file; None if unknown."""
    with open(path, "rb") as fh:
        head = fh.read(4096)
    if suffix == ".stl" and len(head) >= 84:
        n = int(np.frombuffer(head[80:84], dtype="<u4")[0])
        if path.stat().st_size == 84 + 50 * n:  # binary STL (ASCII ones start with "solid")
            return n
    if suffix == ".ply" and head.startswith(b"ply"):
        for line in head.split(b"end_header")[0].splitlines():
            words = line.split()
            if len(words) == 3 and words[0] == b"element" and words[1] == b"face":
                return int(words[2])
    return None


def load_mesh(path: Path, max_faces: int | None = None) -> trimesh.Trimesh:
    """Read a .obj/.stl/.ply/.glb file as one triangle mesh in the file's frame and units.

    Scenes (several objects, glTF node transforms) are flattened with their transforms applied;
    ``metadata["part_offsets"]`` then gives where each part's faces start (and the total).
    Materials and textures are ignored. Nothing is merged or repaired here (see `prepare_mesh`).
    ``max_faces``: refuse files with more faces, before reading them where the header tells.
    """
    path = Path(path)
    if not path.is_file():
        raise ItemError(f"{path}: file not found")
    if path.stat().st_size == 0:
        raise ItemError(f"{path}: empty file (0 bytes)")
    suffix = path.suffix.lower()
    if suffix not in SUPPORTED_SUFFIXES:
        raise ItemError(f"{path}: unsupported mesh format {suffix!r}; expected one of {SUPPORTED_SUFFIXES}")
    declared = _declared_faces(path, suffix) if max_faces is not None else None
    if declared is not None and declared > max_faces:
        raise ItemError(f"{path}: {declared} faces is more than max_input_faces={max_faces}")
    try:
        # OBJ objects ("o") stay apart so prepare_mesh can close them one by one if needed
        extra = {"split_objects": True} if suffix == ".obj" else {}
        scene = trimesh.load_scene(str(path), file_type=suffix[1:], process=False, **extra)
    except Exception as exc:  # trimesh raises many types on garbage input
        raise ItemError(f"{path}: cannot parse {suffix[1:]} file ({type(exc).__name__}: {exc})") from exc

    # Walk the scene graph ourselves: Scene.dump() deep-copies materials, which needs Pillow for
    # textured files, and we drop visuals anyway.
    vertices, faces, count = [], [], 0
    for node in scene.graph.nodes_geometry:
        transform, name = scene.graph[node]
        geom = scene.geometry.get(name)
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            continue
        v = np.asarray(geom.vertices, dtype=np.float64)
        f = np.asarray(geom.faces, dtype=np.int64)
        if f.ndim != 2 or f.shape[1] != 3 or f.min() < 0 or f.max() >= len(v):
            raise ItemError(f"{path}: face indices out of range")
        if not np.allclose(transform, np.eye(4)):  # glTF nodes; an identity is the common case
            v = trimesh.transform_points(v, transform)
        vertices.append(v)
        faces.append(f + count if count else f)
        count += len(v)
    if not faces:
        raise ItemError(f"{path}: no faces (cannot parse a triangle mesh from this file)")
    # one part (the usual case) is used as is: a multi-million-face STL is not copied again
    v = vertices[0] if len(vertices) == 1 else np.concatenate(vertices)
    f = faces[0] if len(faces) == 1 else np.concatenate(faces)
    if not np.isfinite(v).all():
        raise ItemError(f"{path}: non-finite (NaN or inf) vertex coordinates")
    if max_faces is not None and len(f) > max_faces:
        raise ItemError(f"{path}: {len(f)} faces is more than max_input_faces={max_faces}")
    mesh = trimesh.Trimesh(v, f, process=False)
    if len(faces) > 1:  # where each part's faces start, then the total
        mesh.metadata["part_offsets"] = np.cumsum([0] + [len(x) for x in faces])
    return mesh


# --------------------------------------------------------------------------------------------
# preparation


def _clean(vertices: np.ndarray, faces: np.ndarray) -> trimesh.Trimesh:
    """Merge coincident vertices; drop degenerate and duplicate faces and unused vertices."""
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    mesh.merge_vertices()
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.update_faces(mesh.unique_faces())
    mesh.remove_unreferenced_vertices()
    return mesh


def _decimate(vertices: np.ndarray, faces: np.ndarray, max_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """Cut a mesh to at most ``max_faces`` faces with Open3D (linear time for huge inputs)."""
    import open3d as o3d  # heavy import, only needed here

    om = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(np.ascontiguousarray(vertices, dtype=np.float64)),
        o3d.utility.Vector3iVector(np.ascontiguousarray(faces, dtype=np.int32)),
    )
    # exact duplicates (every STL vertex is repeated ~6 times) would make the quadric errors wrong
    om.remove_duplicated_vertices()
    om.remove_degenerate_triangles()
    om.remove_unreferenced_vertices()
    if len(om.triangles) > _CLUSTER_ABOVE * max_faces:
        # a closed surface of area A meshed at spacing s has about 2.5 A / s² triangles (measured)
        spacing = math.sqrt(2.5 * om.get_surface_area() / (_CLUSTER_TARGET * max_faces))
        om = om.simplify_vertex_clustering(voxel_size=spacing)
        om.remove_degenerate_triangles()
        om.remove_unreferenced_vertices()
    if len(om.triangles) > max_faces:
        om = om.simplify_quadric_decimation(target_number_of_triangles=int(max_faces))
    return np.asarray(om.vertices, dtype=np.float64), np.asarray(om.triangles, dtype=np.int64)


def _open_edges(mesh: trimesh.Trimesh) -> tuple[int, int]:
    """(boundary edges used by one face, non-manifold edges used by more than two)."""
    _, counts = np.unique(mesh.edges_sorted, axis=0, return_counts=True)
    return int((counts == 1).sum()), int((counts > 2).sum())


def _thinness(mesh: trimesh.Trimesh) -> float:
    """Smallest extent (m) over the axis-aligned and the principal-axes frames: cheap, O(V)."""
    v = mesh.vertices - mesh.vertices.mean(axis=0)
    _, vectors = np.linalg.eigh(v.T @ v)
    pca = np.ptp(v @ vectors, axis=0).min()
    return float(min(pca, mesh.extents.min()))


def _boundary_edges(mesh: trimesh.Trimesh) -> np.ndarray:
    """Directed boundary edges [B,2] (used by one face), in their face's winding."""
    edges = mesh.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    _, inverse, counts = np.unique(np.sort(edges, axis=1), axis=0, return_inverse=True, return_counts=True)
    return edges[counts[inverse.ravel()] == 1]


def _cap_holes(mesh: trimesh.Trimesh, max_perimeter: float) -> trimesh.Trimesh:
    """Close each simple boundary loop whose perimeter is ≤ ``max_perimeter`` with a centroid fan.

    Loops are found by walking the boundary edges in their faces' winding; the cap is wound the
    other way round so it agrees with its neighbours. Larger openings are left alone: capping
    them would silently turn an open object (a bowl, a box without a lid) into a different one.
    """
    boundary = _boundary_edges(mesh)
    if len(boundary) == 0:
        return mesh
    starts, ends = boundary[:, 0], boundary[:, 1]
    if len(np.unique(starts)) != len(starts):  # a vertex where several loops touch: not simple
        return mesh
    following = dict(zip(starts.tolist(), ends.tolist(), strict=True))
    vertices = [mesh.vertices]
    new_faces = [mesh.faces]
    count = len(mesh.vertices)
    seen: set[int] = set()
    for first in starts.tolist():
        if first in seen:
            continue
        loop = [first]
        seen.add(first)
        while (nxt := following.get(loop[-1])) is not None and nxt != first and nxt not in seen:
            loop.append(nxt)
            seen.add(nxt)
        if following.get(loop[-1]) != first or len(loop) < 3:
            continue  # not a closed simple loop
        ring = mesh.vertices[loop]
        if np.linalg.norm(ring - np.roll(ring, -1, axis=0), axis=1).sum() > max_perimeter:
            continue
        vertices.append(ring.mean(axis=0, keepdims=True))
        a = np.asarray(loop)
        fan = np.stack([np.roll(a, -1), a, np.full(len(a), count)], axis=1)  # reversed edges
        new_faces.append(fan)
        count += 1
    if len(new_faces) == 1:
        return mesh
    return trimesh.Trimesh(np.concatenate(vertices), np.concatenate(new_faces), process=False)


@dataclass(frozen=True)
class Repair:
    """What closing a mesh filled: `holes` (connected groups of boundary edges) and `volume` (m³),
    the sum of the convex hull volumes of their boundaries: any fill of a hole lies in its
    boundary's hull (a planar hole: 0), so two fills of it differ by at most that volume. A box
    missing two triangles that share an edge is filled either way round; the wrong diagonal
    cuts off a corner of exactly that hull's volume."""

    holes: int = 0
    volume: float = 0.0

    def __add__(self, other: Repair) -> Repair:
        return Repair(self.holes + other.holes, self.volume + other.volume)


def _hole_repair(mesh: trimesh.Trimesh) -> Repair:
    """The `Repair` of filling every boundary of `mesh` (see `Repair`)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    boundary = _boundary_edges(mesh)
    if len(boundary) == 0:
        return Repair()
    used, local = np.unique(boundary, return_inverse=True)
    local = local.reshape(-1, 2)
    graph = coo_matrix((np.ones(len(local)), (local[:, 0], local[:, 1])), shape=(len(used), len(used)))
    n, label = connected_components(graph, directed=False)
    volume = 0.0
    for k in range(n):
        hull = _hull(mesh.vertices[used[label == k]])
        volume += 0.0 if hull is None else _hull_volume(hull)
    return Repair(n, volume)


#: Separate bodies closer than this (m) are welded by `_merge_bodies`.
BODY_WELD_GAP = 1e-5

#: Holes with a perimeter up to this fraction of the bounding-box diagonal are capped.
HOLE_FRACTION = 0.5


def _close(mesh: trimesh.Trimesh, source: str) -> tuple[trimesh.Trimesh, Repair]:
    """Make the mesh watertight with outward normals, or raise ItemError; and what was filled."""
    if not mesh.is_watertight:
        # cracks from text-format rounding: weld vertices closer than 1 µm
        mesh.merge_vertices(digits_vertex=6)
        mesh.update_faces(mesh.nondegenerate_faces())
        mesh.update_faces(mesh.unique_faces())
        mesh.remove_unreferenced_vertices()
    repair = Repair() if mesh.is_watertight else _hole_repair(mesh)
    if not mesh.is_watertight:
        trimesh.repair.fill_holes(mesh)  # triangle and quad holes only
    if not mesh.is_watertight:
        # e.g. the handle of pybullet's mug: a tube whose open ends hide inside the cup wall
        mesh = _cap_holes(mesh, HOLE_FRACTION * float(np.linalg.norm(mesh.extents)))
    if not mesh.is_watertight:
        boundary, nonmanifold = _open_edges(mesh)
        extra = f", {nonmanifold} non-manifold edges" if nonmanifold else ""
        raise ItemError(f"{source}: open mesh, {boundary} boundary edges after repair{extra}")
    if not mesh.is_winding_consistent:
        trimesh.repair.fix_winding(mesh)  # Python BFS over faces: only when needed
    # every body outward (a body turned inside out would give a negative volume)
    trimesh.repair.fix_inversion(mesh, multibody=True)
    if not mesh.is_winding_consistent:
        raise ItemError(f"{source}: inconsistent face winding that repair could not fix")
    return mesh, repair


def _merge_bodies(mesh: trimesh.Trimesh, source: str) -> trimesh.Trimesh:
    """Boolean union of the mesh's bodies, so touching or overlapping parts leave no inner walls.

    Many shipped meshes are piles of convex pieces (pybullet's random_urdfs, the teddy); a ray cast
    from a contact would stop at an inner wall, and summed volumes would double-count overlaps.
    Bodies further apart than `BODY_WELD_GAP` stay apart.
    """
    if mesh.body_count <= 1:
        return mesh
    # Pieces of the shipped meshes often sit a few µm apart (random_urdfs/000: 5 pieces, 2-6 µm
    # gaps, 3 bodies after a plain union, 1 after this): grow each by BODY_WELD_GAP / 2 along its
    # normals first, so gaps below BODY_WELD_GAP close. The object grows by 5 µm, nothing at 3 mm.
    bodies = [
        trimesh.Trimesh(b.vertices + 0.5 * BODY_WELD_GAP * b.vertex_normals, b.faces, process=False)
        for b in mesh.split(only_watertight=False)
    ]
    try:
        merged = trimesh.boolean.union(bodies, engine="manifold", check_volume=False)
    except Exception as exc:
        raise ItemError(
            f"{source}: cannot merge its {len(bodies)} bodies ({type(exc).__name__}: {exc})"
        ) from exc
    # manifold's output is closed by construction; re-welding it could pinch its slivers
    merged = trimesh.Trimesh(merged.vertices, merged.faces, process=False)
    merged.remove_unreferenced_vertices()
    if len(merged.faces) == 0 or not merged.is_watertight:
        raise ItemError(f"{source}: merging its {len(bodies)} bodies gave no closed surface")
    return merged


def _close_parts(
    vertices: np.ndarray, faces: np.ndarray, offsets: np.ndarray, source: str
) -> tuple[trimesh.Trimesh, Repair]:
    """Close every part (faces[offsets[k]:offsets[k+1]]) separately and unite them."""
    parts, repair = [], Repair()
    for k, (a, b) in enumerate(zip(offsets[:-1], offsets[1:], strict=True)):
        part = _clean(vertices, faces[a:b])
        part.remove_unreferenced_vertices()
        if len(part.faces) == 0:
            continue
        try:
            closed, filled = _close(part, f"{source} (part {k})")
        except ItemError as exc:
            raise ItemError(f"{exc}; closing the {len(offsets) - 1} parts one by one failed too") from None
        parts.append(closed)
        repair += filled
    whole = trimesh.util.concatenate(parts)
    return (_merge_bodies(whole, source) if len(parts) > 1 else whole), repair


def prepare_mesh(
    mesh: trimesh.Trimesh,
    *,
    source: str = "mesh",
    scale: float = 1.0,
    max_edge: float | None = None,
    max_faces: int | None = None,
    max_input_faces: int | None = None,
    max_remeshed_faces: int | None = None,
    max_repair_fraction: float | None = None,
) -> trimesh.Trimesh:
    """Scale to metres, clean, decimate, close and remesh a mesh for analysis.

    A limit left None takes the objects stage's default (the manifest schema's [objects] keys of
    the same names, `datagen.schemas.section_defaults("objects")`); `source` names the mesh in
    errors.

    Steps: ``vertices * scale``; merge vertices, drop degenerate/duplicate faces; if there are
    more than ``max_faces`` faces, decimate to ``max_faces`` (Open3D) *before* remeshing; refuse
    flat meshes (smallest extent < `MIN_EXTENT`); make watertight (weld within 1 µm, fill holes:
    trimesh's triangle/quad fill, then centroid caps on loops shorter than `HOLE_FRACTION` of the
    diagonal; fix winding and inversion) or raise; union the bodies (manifold3d); if welding made
    touching file parts non-manifold, close each part (``metadata["part_offsets"]``) alone and
    unite them; refuse zero volume (< `MIN_VOLUME`); bisect edges until all are ≤ ``max_edge``
    (m). The mesh frame is kept (not centred). Returns a watertight mesh with outward normals;
    its ``metadata["repair"]`` is the `Repair` that closing it took and, where edges were
    bisected, ``metadata["surface"]`` the closed surface before (the same surface with fewer
    faces: what the convex decomposition works on).

    ``max_input_faces``: inputs with more faces are refused (memory and time).
    ``max_remeshed_faces``: refuse when remeshing at ``max_edge`` would exceed this many faces.
    ``max_repair_fraction``: refuse a mesh whose hole fills could change its volume by more than
    this fraction (`Repair.volume` / volume): a repair that guesses the shape.
    """
    given = {
        "max_edge": max_edge,
        "max_faces": max_faces,
        "max_input_faces": max_input_faces,
        "max_remeshed_faces": max_remeshed_faces,
        "max_repair_fraction": max_repair_fraction,
    }
    defaults = section_defaults("objects")
    max_edge, max_faces, max_input_faces, max_remeshed_faces, max_repair_fraction = (
        defaults[name] if value is None else value for name, value in given.items()
    )
    if not (math.isfinite(scale) and scale > 0):
        raise ItemError(f"{source}: scale must be a positive number, got {scale}")
    if not max_edge > 0 or max_faces < 4:
        raise ValueError(f"max_edge must be > 0 and max_faces >= 4, got {max_edge}, {max_faces}")
    n_in = len(mesh.faces)
    if n_in == 0:
        raise ItemError(f"{source}: no faces")
    if n_in > max_input_faces:
        raise ItemError(
            f"{source}: {n_in} faces is more than max_input_faces={max_input_faces}; "
            "decimate the file beforehand or raise the limit"
        )
    vertices = np.asarray(mesh.vertices, dtype=np.float64) * scale
    faces = np.asarray(mesh.faces, dtype=np.int64)
    if not np.isfinite(vertices).all():
        raise ItemError(f"{source}: non-finite (NaN or inf) vertex coordinates")

    offsets = mesh.metadata.get("part_offsets") if n_in <= max_faces else None
    if n_in > max_faces:
        vertices, faces = _decimate(vertices, faces, max_faces)
    mesh = _clean(vertices, faces)
    if len(mesh.faces) == 0:
        raise ItemError(f"{source}: no faces left after removing degenerate ones")
    thin = _thinness(mesh)
    if thin < MIN_EXTENT:
        raise ItemError(f"{source}: flat mesh, smallest extent {thin:.3g} m < {MIN_EXTENT} m")

    try:
        closed, repair = _close(mesh, source)
        mesh = _merge_bodies(closed, source)
    except ItemError:
        if offsets is None or len(offsets) < 3:
            raise
        # Pieces that touch along edges (random_urdfs, V-HACD outputs) become non-manifold once
        # welded together: close each file part on its own, then take the union.
        mesh, repair = _close_parts(vertices, faces, offsets, source)
    volume = float(mesh.volume)
    if abs(volume) < MIN_VOLUME:
        raise ItemError(f"{source}: zero volume ({volume:.3g} m³ < {MIN_VOLUME} m³)")
    if repair.volume > max_repair_fraction * volume:
        raise ItemError(
            f"{source}: closing {repair.holes} hole(s) could change the volume by "
            f"{repair.volume / volume:.1%} ({repair.volume:.3g} of {volume:.3g} m³; the fill is a guess "
            f"of the missing surface), more than max_repair_fraction={max_repair_fraction:g}: "
            "fix the mesh or raise the tolerance"
        )
    surface = mesh  # the decomposition's input: this surface, before its edges are bisected

    # the fewest faces any remeshing can give: every triangle at most equilateral of side max_edge
    least = mesh.area / (math.sqrt(3.0) / 4.0 * max_edge**2)
    if least > max_remeshed_faces:
        raise ItemError(
            f"{source}: mesh too big at max_edge={max_edge} m (≥ {least:.0f} faces, "
            f"max_remeshed_faces={max_remeshed_faces})"
        )
    longest = float(mesh.edges_unique_length.max())
    if longest > max_edge:
        iters = int(math.ceil(math.log2(longest / max_edge))) + 3
        v, f = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=max_edge, max_iter=iters)
        if len(f) > max_remeshed_faces:
            raise ItemError(
                f"{source}: mesh too big at max_edge={max_edge} m ({len(f)} faces > "
                f"max_remeshed_faces={max_remeshed_faces})"
            )
        mesh = trimesh.Trimesh(v, f, process=False)
    if not (mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0):
        raise ItemError(f"{source}: remeshing broke the surface (bug or pathological input)")
    mesh.metadata["repair"] = repair
    if surface is not mesh:
        mesh.metadata["surface"] = surface
    return mesh


def raycasting_scene(*meshes: tuple[np.ndarray, np.ndarray]) -> Any:
    """An Open3D ray-casting scene (Embree) of triangle meshes given as (vertices [V,3], faces
    [F,3]) in one frame, float32 as Embree takes them; geometry id i is meshes[i]. Its BVH is
    built at the first query."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    for vertices, faces in meshes:
        scene.add_triangles(
            o3d.core.Tensor(np.asarray(vertices, np.float32)), o3d.core.Tensor(np.asarray(faces, np.uint32))
        )
    return scene


def sorted_extents(mesh: trimesh.Trimesh) -> np.ndarray:
    """Axis-aligned extents (m) in the mesh frame, sorted ascending."""
    return np.sort(np.asarray(mesh.extents, dtype=np.float64))


# --------------------------------------------------------------------------------------------
# convex decomposition


def _write_obj(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    with open(path, "w") as fh:
        np.savetxt(fh, vertices, fmt="v %.9g %.9g %.9g")
        np.savetxt(fh, faces + 1, fmt="f %d %d %d")


def _read_obj_objects(path: Path) -> list[np.ndarray]:
    """Vertices of each ``o`` object in a V-HACD output .obj (one object per hull)."""
    parts: list[list[list[float]]] = []
    for line in path.read_text().splitlines():
        if line.startswith("o "):
            parts.append([])
        elif line.startswith("v "):
            if not parts:
                parts.append([])
            parts[-1].append([float(x) for x in line.split()[1:4]])
    return [np.asarray(p, dtype=np.float64).reshape(-1, 3) for p in parts]


def _hull(points: np.ndarray) -> np.ndarray | None:
    """Vertices of the convex hull of ``points``, or None when it has no volume."""
    from scipy.spatial import ConvexHull, QhullError

    if len(points) < 4:
        return None
    try:
        hull = ConvexHull(points)
    except (QhullError, ValueError):
        return None
    if hull.volume <= 0:
        return None
    return points[np.sort(hull.vertices)]


def _clip(points: np.ndarray, bound: np.ndarray) -> np.ndarray | None:
    """Vertices of conv(points) ∩ {x : bound[:, :3] x + bound[:, 3] <= 0}, or None when empty.

    V-HACD works on voxels, so its hulls can stick out of the surface by up to a voxel (1.1 mm
    on the duck at 100k voxels); clipping them to the object's own convex hull removes that.
    """
    from scipy.optimize import linprog
    from scipy.spatial import ConvexHull, HalfspaceIntersection, QhullError

    try:
        own = ConvexHull(points).equations
    except (QhullError, ValueError):
        return None
    halfspaces = np.vstack([own, bound])
    a, b = halfspaces[:, :3], halfspaces[:, 3]
    # Chebyshev centre: the interior point farthest from every plane (max r: a x + r|a| <= -b)
    norms = np.linalg.norm(a, axis=1, keepdims=True)
    res = linprog(
        c=[0, 0, 0, -1], A_ub=np.hstack([a, norms]), b_ub=-b, bounds=[(None, None)] * 3 + [(0, None)]
    )
    if not res.success or res.x[3] <= 1e-7:  # thinner than 0.2 µm: nothing left
        return None
    try:
        corners = HalfspaceIntersection(halfspaces, res.x[:3]).intersections
    except (QhullError, ValueError):
        return None
    return _hull(corners[np.isfinite(corners).all(axis=1)])


def _hull_volume(points: np.ndarray) -> float:
    from scipy.spatial import ConvexHull

    return float(ConvexHull(points).volume)


def _merge_to(parts: list[np.ndarray], max_hulls: int) -> list[np.ndarray]:
    """Greedily merge the pair whose joint hull adds the least volume until ≤ max_hulls remain."""
    parts = list(parts)
    while len(parts) > max_hulls:
        vols = [_hull_volume(p) for p in parts]
        best, pair = math.inf, (0, 1)
        for i in range(len(parts)):
            for j in range(i + 1, len(parts)):
                cost = _hull_volume(np.concatenate([parts[i], parts[j]])) - vols[i] - vols[j]
                if cost < best:
                    best, pair = cost, (i, j)
        i, j = pair
        merged = _hull(np.concatenate([parts[i], parts[j]]))
        parts = [p for k, p in enumerate(parts) if k not in pair] + [merged]
    return parts


def vhacd_parts(
    mesh: trimesh.Trimesh,
    *,
    resolution: int = 100_000,
    max_hulls: int = 32,
    work_dir: Path,
    source: str = "",
) -> list[np.ndarray]:
    """V-HACD 2 through ``pybullet.vhacd`` (needs no physics client) with ``resolution`` voxels:
    hull vertex arrays [Ki, 3] float32 (mesh frame).

    pybullet's V-HACD has no hull-count option, so its clipping depth is limited to
    ceil(log2(max_hulls)) (each stage at most doubles the parts) and any excess is merged. Each
    hull is clipped to the mesh's convex hull (V-HACD's voxels overshoot the surface). Input,
    output and the V-HACD log are written to ``work_dir``. Voxels inflate concave shapes: a
    layer over the surface (docs/calibration.md), so `coacd_parts` is the default.
    """
    pybullet = import_pybullet()
    name = source or "mesh"
    if max_hulls < 1:
        raise ValueError(f"max_hulls must be >= 1, got {max_hulls}")
    if not 10_000 <= resolution <= 16_000_000:
        raise ValueError(f"V-HACD resolution must be in [10000, 16000000], got {resolution}")
    hull = mesh.convex_hull
    work_dir = Path(work_dir)
    work_dir.mkdir(parents=True, exist_ok=True)
    src, dst = work_dir / "vhacd_input.obj", work_dir / "vhacd_output.obj"
    dst.unlink(missing_ok=True)
    _write_obj(src, mesh.vertices, mesh.faces)
    depth = max(1, int(math.ceil(math.log2(max_hulls))))
    with redirect_fd(1, work_dir / "vhacd_stdout.txt"):  # V-HACD prints its progress there
        pybullet.vhacd(
            str(src), str(dst), str(work_dir / "vhacd_log.txt"), resolution=int(resolution), depth=depth
        )
    if not dst.is_file():
        raise ItemError(f"{name}: V-HACD wrote no output (log in {work_dir})")
    bound = np.hstack(
        [hull.face_normals, -np.einsum("ij,ij->i", hull.face_normals, hull.triangles[:, 0])[:, None]]
    )
    parts = [h for h in (_clip(p, bound) for p in _read_obj_objects(dst)) if h is not None]
    if not parts:
        raise ItemError(f"{name}: V-HACD produced no usable convex hull (log in {work_dir})")
    parts = _merge_to(parts, max_hulls)
    return [np.asarray(p, dtype=np.float32) for p in parts]


#: Default CoACD concavity threshold (its unit: the mesh's bounding-box diagonal). On the
#: household set 0.025 keeps every object within phantom ≤ 5 %, p90 deviation ≤ 0.5 mm
#: (docs/calibration.md); 0.03 lets the mug's and the bunny's p90 pass 0.5 mm.
COACD_THRESHOLD = 0.025
# CoACD's search, fixed: its voxel preprocessing off (the surface is already closed and manifold;
# the default 50-voxel remesh rounds it by millimetres), 30 MCTS iterations of 10 nodes and 1000
# Hausdorff samples (its defaults 150 / 20 / 2000 cost 2-4x as long for the same fidelity on the
# household set), seed 0 (deterministic; CoACD runs on one thread).
_COACD_SEARCH = {
    "preprocess_mode": "off",
    "mcts_iterations": 30,
    "mcts_nodes": 10,
    "resolution": 1000,
    "seed": 0,
}


def coacd_parts(
    mesh: trimesh.Trimesh, *, threshold: float = COACD_THRESHOLD, max_parts: int = 0, source: str = ""
) -> list[np.ndarray]:
    """CoACD (collision-aware approximate convex decomposition, Wei et al. 2022): hull vertex
    arrays [Ki, 3] float32 (mesh frame) of parts cut from the mesh itself, so they hug its
    surface: each part's concavity stays below `threshold` × the bounding-box diagonal.
    `max_parts` > 0: CoACD merges its parts down to that many (0: as many as the threshold takes).
    """
    import coacd

    if not 0 < threshold <= 1:
        raise ValueError(f"CoACD threshold must be in (0, 1], got {threshold}")
    coacd.set_log_level("error")
    try:
        result = coacd.run_coacd(
            coacd.Mesh(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)),
            threshold=float(threshold),
            max_convex_hull=int(max_parts) if max_parts > 0 else -1,
            **_COACD_SEARCH,
        )
    except Exception as exc:  # CoACD raises RuntimeError on meshes it cannot cut
        raise ItemError(f"{source or 'mesh'}: CoACD failed ({type(exc).__name__}: {exc})") from exc
    parts = [h for h in (_hull(np.asarray(v, np.float64)) for v, _ in result) if h is not None]
    if not parts:
        raise ItemError(f"{source or 'mesh'}: CoACD produced no usable convex part")
    return [np.asarray(p, dtype=np.float32) for p in parts]


DECOMPOSITIONS = ("coacd", "vhacd")


def _is_convex(mesh: trimesh.Trimesh) -> bool:
    """The mesh's volume is within `CONVEX_TOLERANCE` of its convex hull's."""
    hull = mesh.convex_hull
    return bool(hull.volume - mesh.volume <= CONVEX_TOLERANCE * hull.volume)


def convex_parts(
    mesh: trimesh.Trimesh,
    *,
    method: str = "coacd",
    coacd_threshold: float = COACD_THRESHOLD,
    coacd_max_parts: int = 0,
    vhacd_resolution: int = 100_000,
    vhacd_max_hulls: int = 32,
    work_dir: Path,
    source: str = "",
) -> list[np.ndarray]:
    """Convex decomposition for physics: a list of hull vertex arrays [Ki, 3] float32 (mesh frame).

    A convex mesh (volume within `CONVEX_TOLERANCE` of its hull's) is its own single part;
    otherwise `coacd_parts` (``method="coacd"``) or `vhacd_parts` (``"vhacd"``, kept for
    comparison), with their settings.
    """
    if method not in DECOMPOSITIONS:
        raise ValueError(f"unknown decomposition {method!r}; expected one of {DECOMPOSITIONS}")
    if _is_convex(mesh) or (method == "vhacd" and vhacd_max_hulls == 1):
        return [np.asarray(mesh.convex_hull.vertices, dtype=np.float32)]
    if method == "coacd":
        return coacd_parts(mesh, threshold=coacd_threshold, max_parts=coacd_max_parts, source=source)
    return vhacd_parts(
        mesh, resolution=vhacd_resolution, max_hulls=vhacd_max_hulls, work_dir=work_dir, source=source
    )


#: Surface samples `decomposition_fidelity` measures the deviation on.
FIDELITY_SAMPLES = 20_000


@dataclass(frozen=True)
class Fidelity:
    """How closely convex parts follow a closed mesh (volumes relative to the mesh's volume).

    `phantom`: volume of the parts' union outside the mesh; `coverage`: share of the mesh's
    volume inside the union; `deviation` (m): p50, p90 and max distance from the union's surface
    to the mesh's surface.
    """

    phantom: float = 0.0
    coverage: float = 1.0
    deviation: tuple[float, float, float] = (0.0, 0.0, 0.0)


def _union_surface_points(hulls: list[trimesh.Trimesh], count: int, eps: float = 1e-5) -> np.ndarray:
    """Points [P,3] on the surface of the union of convex `hulls`: `count` samples spread over
    the hulls by area (fixed seeds), less those whose outward step of `eps` (m) lands inside
    another hull (faces inside the union, where two parts meet)."""
    areas = np.array([h.area for h in hulls])
    counts = np.maximum(1, np.round(count * areas / areas.sum()).astype(int))
    planes = [np.c_[h.face_normals, -(h.face_normals * h.triangles[:, 0]).sum(1)] for h in hulls]
    lo = np.array([h.bounds[0] for h in hulls]) - eps
    hi = np.array([h.bounds[1] for h in hulls]) + eps
    kept = []
    for k, (hull, n) in enumerate(zip(hulls, counts, strict=True)):
        points, face = trimesh.sample.sample_surface(hull, int(n), seed=k)
        step = points + eps * hull.face_normals[face]
        outside = np.ones(len(points), bool)
        for j in np.flatnonzero((lo <= hi[k]).all(1) & (hi >= lo[k]).all(1)):
            if j == k:
                continue
            near = np.flatnonzero(((step >= lo[j]) & (step <= hi[j])).all(1))
            inside = ((step[near] @ planes[j][:, :3].T + planes[j][:, 3]) <= 0).all(1)
            outside[near[inside]] = False
        kept.append(points[outside])
    return np.concatenate(kept)


def decomposition_fidelity(mesh: trimesh.Trimesh, parts: list[np.ndarray]) -> Fidelity:
    """`Fidelity` of convex `parts` (hull vertex arrays) to the closed `mesh` (same frame, m):
    volumes from exact booleans of the parts' hulls with the mesh (manifold3d), distances from
    the union's surface points (`FIDELITY_SAMPLES`) to the mesh (Open3D)."""
    import open3d as o3d

    hulls = [h for h in (trimesh.convex.convex_hull(np.asarray(p, np.float64)) for p in parts) if h.is_volume]
    if not hulls:
        raise ValueError("decomposition_fidelity: no part with a volume")
    union = (
        hulls[0] if len(hulls) == 1 else trimesh.boolean.union(hulls, engine="manifold", check_volume=False)
    )
    volume = float(mesh.volume)
    outside = trimesh.boolean.difference([union, mesh], engine="manifold", check_volume=False)
    inside = trimesh.boolean.intersection([union, mesh], engine="manifold", check_volume=False)
    scene = raycasting_scene((mesh.vertices, mesh.faces))
    points = _union_surface_points(hulls, FIDELITY_SAMPLES)
    distance = scene.compute_distance(o3d.core.Tensor(points.astype(np.float32)), nthreads=1).numpy()
    p50, p90 = np.percentile(distance, [50, 90])
    return Fidelity(
        phantom=float(outside.volume) / volume,
        coverage=float(inside.volume) / volume,
        deviation=(float(p50), float(p90), float(distance.max())),
    )


@dataclass(frozen=True)
class Decomposition:
    """Convex parts of an object for physics and how they were made: `method` ("coacd",
    "vhacd", "convex" for a mesh that is its own hull, "primitive" for an exact shape with no
    parts, "given" for parts passed in unmeasured) and their `fidelity` to the mesh."""

    parts: list[np.ndarray] = field(default_factory=list)
    method: str = "primitive"
    fidelity: Fidelity = field(default_factory=Fidelity)


def decompose(mesh: trimesh.Trimesh, *, work_dir: Path, source: str = "", **settings) -> Decomposition:
    """`convex_parts` of a prepared mesh (on its ``metadata["surface"]`` when `prepare_mesh` left
    one: the same surface with fewer faces) and their `decomposition_fidelity`; `settings` are
    `convex_parts`' (method, coacd_threshold, coacd_max_parts, vhacd_resolution, vhacd_max_hulls)."""
    surface = mesh.metadata.get("surface", mesh)
    parts = convex_parts(surface, work_dir=work_dir, source=source, **settings)
    method = "convex" if _is_convex(surface) else settings.get("method", "coacd")
    return Decomposition(parts, method, decomposition_fidelity(surface, parts))


def pack_parts(parts: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Concatenate hull vertex arrays: (vertices [P,3] float32, offsets [K+1] int64).

    Part k is ``vertices[offsets[k]:offsets[k+1]]``; no parts gives ([0,3], [0]).
    """
    sizes = [len(p) for p in parts]
    offsets = np.zeros(len(parts) + 1, dtype=np.int64)
    offsets[1:] = np.cumsum(sizes, dtype=np.int64)
    if not parts:
        return np.zeros((0, 3), dtype=np.float32), offsets
    vertices = np.concatenate([np.asarray(p, dtype=np.float32).reshape(-1, 3) for p in parts])
    return vertices, offsets


def unpack_parts(vertices: np.ndarray, offsets: np.ndarray) -> list[np.ndarray]:
    """Inverse of `pack_parts`."""
    offsets = np.asarray(offsets, dtype=np.int64)
    if offsets.ndim != 1 or len(offsets) == 0 or offsets[0] != 0 or offsets[-1] != len(vertices):
        raise ValueError("convex part offsets must start at 0 and end at the vertex count")
    if np.any(np.diff(offsets) < 0):
        raise ValueError("convex part offsets must be non-decreasing")
    return [np.asarray(vertices[a:b]) for a, b in zip(offsets[:-1], offsets[1:], strict=True)]


# --------------------------------------------------------------------------------------------
# shard item


def object_record(
    mesh: trimesh.Trimesh,
    *,
    object_id: str,
    set_name: str,
    source: str,
    source_sha256: str,
    scale: float,
    density: float,
    friction: float,
    primitive: dict | None,
    parts: list[np.ndarray] | Decomposition,
    family: str = "",
    axis_scale: tuple[float, float, float] = (1.0, 1.0, 1.0),
) -> dict:
    """One objects-shard item (docs/design.md §4.3): ``{"datasets": {name: array}, "attrs": {name: value}}``.

    Datasets (object frame, m): ``vertices [V,3] f4``, ``faces [F,3] i4``, ``vertex_normals [V,3]
    f4`` (unit, outward), ``convex_parts/vertices [P,3] f4``, ``convex_parts/offsets [K+1] i8``,
    and for a mesh whose edges `prepare_mesh` bisected, ``surface/vertices [S,3] f4`` and
    ``surface/faces [G,3] i4``: its ``metadata["surface"]``, the same surface in fewer faces
    (what the scenes render). Attrs: ``mass`` = density x volume (kg); ``volume`` (m³) and
    ``center_mass`` (m, object frame) are the exact primitive's for primitives (centre at the
    origin) and the mesh's otherwise; meshes add ``inertia`` [3,3] (kg m² about ``center_mass``,
    `datagen.physics.mass_properties` of the stored mesh, so physics need not integrate it again);
    ``extents`` = axis-aligned extents in the object frame, sorted ascending (m);
    ``primitive`` = canonical JSON of the (scaled) primitive or ""; ``family`` or "";
    ``axis_scale`` = per-axis factors applied before ``scale`` (an extension: URDF non-uniform
    scales such as the jenga block's; (1, 1, 1) otherwise). `parts`: a `Decomposition` (its
    method, part count and fidelity become the ``decomposition``, ``num_parts`` and
    ``fidelity_*`` attrs) or bare parts; the mesh's ``metadata["repair"]`` (`prepare_mesh`)
    gives ``repair_holes`` and ``repair_volume_fraction``.
    """
    from datagen.primitives import closed_form_volume, primitive_extents

    if not object_id:
        raise ValueError("object_id must not be empty")
    if primitive:
        volume = closed_form_volume(primitive)
        center = np.zeros(3)
        extents = np.sort(primitive_extents(primitive))
    else:
        volume = float(mesh.volume)
        center = np.asarray(mesh.center_mass, dtype=np.float64)
        extents = sorted_extents(mesh)
    if not isinstance(parts, Decomposition):  # bare parts: fidelity not measured
        unknown = Fidelity(math.nan, math.nan, (math.nan,) * 3)
        parts = (
            Decomposition(list(parts), "primitive")
            if primitive
            else Decomposition(list(parts), "given", unknown)
        )
    repair = mesh.metadata.get("repair", Repair())
    pv, po = pack_parts(parts.parts)
    datasets = {
        "vertices": np.asarray(mesh.vertices, dtype=np.float32),
        "faces": np.asarray(mesh.faces, dtype=np.int32),
        "vertex_normals": np.asarray(mesh.vertex_normals, dtype=np.float32),
        "convex_parts/vertices": pv,
        "convex_parts/offsets": po,
    }
    surface = mesh.metadata.get("surface")
    if surface is not None and not primitive:
        datasets["surface/vertices"] = np.asarray(surface.vertices, dtype=np.float32)
        datasets["surface/faces"] = np.asarray(surface.faces, dtype=np.int32)
    attrs = {
        "set": str(set_name),
        "source": str(source),
        "source_sha256": str(source_sha256),
        "scale": float(scale),
        "mass": float(density) * volume,
        "density": float(density),
        "friction": float(friction),
        "volume": volume,
        "center_mass": center.astype(np.float64),
        "extents": extents.astype(np.float64),
        "primitive": canonical_json(primitive) if primitive else "",
        "family": str(family),
        "axis_scale": np.asarray(axis_scale, dtype=np.float64),
        "decomposition": parts.method,
        "num_parts": len(parts.parts),
        "fidelity_phantom": parts.fidelity.phantom,
        "fidelity_coverage": parts.fidelity.coverage,
        "fidelity_deviation": np.asarray(parts.fidelity.deviation, dtype=np.float64),
        "repair_holes": repair.holes,
        "repair_volume_fraction": repair.volume / volume if volume > 0 else 0.0,
    }
    if not primitive:
        from datagen.physics import ObjectSpec, mass_properties

        stored = ObjectSpec(
            vertices=datasets["vertices"],
            faces=datasets["faces"],
            mass=attrs["mass"],
            center_mass=attrs["center_mass"],
            name=object_id,
        )
        attrs["inertia"] = mass_properties(stored)[2]
    return {"datasets": datasets, "attrs": attrs}
