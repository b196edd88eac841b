"""Turning a mesh file into an analysis-ready object: load, clean, close, remesh, decompose.

Frames and units: every mesh stays in its own file frame (the object's pose is the mesh frame; it
is never re-centred), scaled to metres. The centre of mass is reported separately. Volumes in m³,
masses in kg, densities in kg/m³.

Every unusable input raises `datagen.errors.ItemError` whose message starts with the file (or
source) name and says what is wrong.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from datagen.errors import ItemError
from datagen.objects.decomposition import hull_vertices, hull_volume
from datagen.schemas import section_defaults

__all__ = [
    "BODY_WELD_GAP",
    "HOLE_FRACTION",
    "MIN_EXTENT",
    "MIN_VOLUME",
    "Repair",
    "SUPPORTED_SUFFIXES",
    "load_mesh",
    "prepare_mesh",
    "sorted_extents",
]

SUPPORTED_SUFFIXES = (".obj", ".stl", ".ply", ".glb")
#: Below these the object is flat or empty (m³, m).
MIN_VOLUME = 1e-9
MIN_EXTENT = 1e-4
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
        if scene.geometry and all(isinstance(g, trimesh.PointCloud) for g in scene.geometry.values()):
            raise ItemError(f"{path}: a point cloud, no faces: a triangle mesh is needed")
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


def _boundaries(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The mesh's holes: boundary edges [B,2], the vertices they use [U] and each vertex's hole
    (connected group of boundary edges) [U]."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    boundary = _boundary_edges(mesh)
    used, local = np.unique(boundary, return_inverse=True)
    local = local.reshape(-1, 2)
    graph = coo_matrix((np.ones(len(local)), (local[:, 0], local[:, 1])), shape=(len(used), len(used)))
    return boundary, used, connected_components(graph, directed=False)[1]


def _hole_repair(mesh: trimesh.Trimesh) -> Repair:
    """The `Repair` of filling every boundary of `mesh` (see `Repair`)."""
    boundary, used, label = _boundaries(mesh)
    if len(boundary) == 0:
        return Repair()
    holes = int(label.max()) + 1
    volume = 0.0
    for k in range(holes):
        hull = hull_vertices(mesh.vertices[used[label == k]])
        volume += 0.0 if hull is None else hull_volume(hull)
    return Repair(holes, volume)


def _largest_opening(mesh: trimesh.Trimesh) -> float:
    """The perimeter (m) of the mesh's largest hole: the length of its boundary edges."""
    boundary, used, label = _boundaries(mesh)
    hole = label[np.searchsorted(used, boundary[:, 0])]
    lengths = np.linalg.norm(mesh.vertices[boundary[:, 0]] - mesh.vertices[boundary[:, 1]], axis=1)
    return float(np.bincount(hole, lengths).max())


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
    cap = HOLE_FRACTION * float(np.linalg.norm(mesh.extents))  # the largest opening capped, m
    if not mesh.is_watertight:
        trimesh.repair.fill_holes(mesh)  # triangle and quad holes only
    if not mesh.is_watertight:
        # e.g. the handle of pybullet's mug: a tube whose open ends hide inside the cup wall
        mesh = _cap_holes(mesh, cap)
    if not mesh.is_watertight:
        boundary, nonmanifold = _open_edges(mesh)
        if not boundary:
            raise ItemError(
                f"{source}: not a closed surface: {nonmanifold} non-manifold edge(s) (shared by more "
                "than two faces) after repair; separate the bodies that meet there in the file"
            )
        extra = f"; {nonmanifold} non-manifold edges" if nonmanifold else ""
        raise ItemError(
            f"{source}: open mesh, {boundary} boundary edges after repair: its largest opening is "
            f"{_largest_opening(mesh) * 1000:.0f} mm around, and an opening of more than four edges "
            f"is capped up to {cap * 1000:.0f} mm ({HOLE_FRACTION:g} of the diagonal: a cup stays "
            f"open); close it in the file{extra}"
        )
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


def _scaled_input(
    mesh: trimesh.Trimesh, source: str, scale: float, max_input_faces: int
) -> tuple[np.ndarray, np.ndarray]:
    """The input's vertices [V,3] float64 times ``scale`` (file units → m, mesh frame) and faces
    [F,3] int64; refuses an empty input, one over ``max_input_faces`` and non-finite vertices."""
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
    return vertices, faces


def _cleaned_input(vertices: np.ndarray, faces: np.ndarray, max_faces: int, source: str) -> trimesh.Trimesh:
    """Decimate to ``max_faces`` (Open3D) when above it, then `_clean`; refuses a mesh left without
    faces or flat (smallest extent < `MIN_EXTENT` m). Vertices in m, mesh frame."""
    if len(faces) > max_faces:
        vertices, faces = _decimate(vertices, faces, max_faces)
    mesh = _clean(vertices, faces)
    if len(mesh.faces) == 0:
        raise ItemError(f"{source}: no faces left after removing degenerate ones")
    thin = _thinness(mesh)
    if thin < MIN_EXTENT:
        raise ItemError(f"{source}: flat mesh, smallest extent {thin:.3g} m < {MIN_EXTENT} m")
    return mesh


def _closed_union(
    mesh: trimesh.Trimesh,
    vertices: np.ndarray,
    faces: np.ndarray,
    offsets: np.ndarray | None,
    source: str,
) -> tuple[trimesh.Trimesh, Repair]:
    """`_close` the cleaned mesh and unite its bodies; where that fails and the file had several
    parts (``offsets``, into ``faces``), close the parts of ``vertices``/``faces`` (m) one by one."""
    try:
        closed, repair = _close(mesh, source)
        return _merge_bodies(closed, source), repair
    except ItemError:
        if offsets is None or len(offsets) < 3:
            raise
        # Pieces that touch along edges (random_urdfs, V-HACD outputs) become non-manifold once
        # welded together: close each file part on its own, then take the union.
        return _close_parts(vertices, faces, offsets, source)


def _check_volume(mesh: trimesh.Trimesh, repair: Repair, max_repair_fraction: float, source: str) -> None:
    """Refuse a closed mesh of zero volume (< `MIN_VOLUME` m³) or whose hole fills could change its
    volume by more than ``max_repair_fraction`` of it."""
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


def _remesh(mesh: trimesh.Trimesh, max_edge: float, max_remeshed_faces: int, source: str) -> trimesh.Trimesh:
    """Bisect edges until all are ≤ ``max_edge`` (m); the mesh itself when they already are.
    Refuses a result over ``max_remeshed_faces`` faces, or one no longer closed and outward."""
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
    return mesh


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
    vertices, faces = _scaled_input(mesh, source, scale, max_input_faces)
    # the file's parts index the input's faces: none once decimated
    offsets = mesh.metadata.get("part_offsets") if len(faces) <= max_faces else None
    cleaned = _cleaned_input(vertices, faces, max_faces, source)
    surface, repair = _closed_union(cleaned, vertices, faces, offsets, source)
    _check_volume(surface, repair, max_repair_fraction, source)
    # the decomposition's input: this surface, before its edges are bisected
    mesh = _remesh(surface, max_edge, max_remeshed_faces, source)
    mesh.metadata["repair"] = repair
    if surface is not mesh:
        mesh.metadata["surface"] = surface
    return mesh


def sorted_extents(mesh: trimesh.Trimesh) -> np.ndarray:
    """Axis-aligned extents (m) in the mesh frame, sorted ascending."""
    return np.sort(np.asarray(mesh.extents, dtype=np.float64))
