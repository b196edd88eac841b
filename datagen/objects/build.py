"""Building one object: a source (primitive or mesh file) prepared for every stage (`prepare_object`,
`build_object`) and written as one objects-shard item (`object_record`, schemas/objects.v1.json).
"""

from __future__ import annotations

import hashlib
import math
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from datagen.errors import ItemError
from datagen.geometry.primitives import closed_form_volume, primitive_extents, primitive_mesh, scale_primitive
from datagen.objects.decomposition import Decomposition, Fidelity, decompose, pack_parts
from datagen.objects.mesh import Repair, load_mesh, prepare_mesh, sorted_extents
from datagen.objects.sources import ImportedSource, ObjectSource, check_graspable, source_file
from datagen.pipeline.manifest import canonical_json
from datagen.pipeline.shards import file_sha256
from datagen.schemas import section_defaults, table_values


def stored_surface(datasets: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray] | None:
    """(vertices [S,3], faces [G,3]) of the surface an objects-shard item stores beside its
    analysis mesh (`object_record`: the same surface in fewer faces, what the scenes render), or
    None where it stores none (the analysis mesh is then that surface)."""
    if "surface/faces" not in datasets:
        return None
    return datasets["surface/vertices"], datasets["surface/faces"]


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
    mass: float | None = None,
) -> dict:
    """One objects-shard item (docs/design.md §4.3): ``{"datasets": {name: array}, "attrs": {name: value}}``.

    Datasets (object frame, m): ``vertices [V,3] f4``, ``faces [F,3] i4``, ``vertex_normals [V,3]
    f4`` (unit, outward), ``convex_parts/vertices [P,3] f4``, ``convex_parts/offsets [K+1] i8``,
    and for a mesh whose edges `prepare_mesh` bisected, ``surface/vertices [S,3] f4`` and
    ``surface/faces [G,3] i4``: its ``metadata["surface"]``, the same surface in fewer faces
    (what the scenes render). Attrs: ``mass`` = density x volume (kg); ``volume`` (m³) and
    ``center_mass`` (m, object frame) are the exact primitive's for primitives (centre at the
    origin) and the mesh's otherwise; meshes add ``inertia`` [3,3] (kg m² about ``center_mass``,
    `datagen.physics.model.mass_properties` of the stored mesh, so physics need not integrate it again);
    ``extents`` = axis-aligned extents in the object frame, sorted ascending (m);
    ``primitive`` = canonical JSON of the (scaled) primitive or ""; ``family`` or "";
    ``axis_scale`` = per-axis factors applied before ``scale`` (an extension: URDF non-uniform
    scales such as the jenga block's; (1, 1, 1) otherwise). `parts`: a `Decomposition` (its
    method, part count and fidelity become the ``decomposition``, ``num_parts`` and
    ``fidelity_*`` attrs) or bare parts; the mesh's ``metadata["repair"]`` (`prepare_mesh`)
    gives ``repair_holes`` and ``repair_volume_fraction``.
    """
    if not object_id:
        raise ValueError("object_id must not be empty")
    volume, center, extents = _volume_centre_extents(mesh, primitive)
    if not isinstance(parts, Decomposition):  # bare parts: fidelity not measured
        unknown = Fidelity(math.nan, math.nan, (math.nan,) * 3)
        parts = (
            Decomposition(list(parts), "primitive")
            if primitive
            else Decomposition(list(parts), "given", unknown)
        )
    if mass is not None:
        density = mass / volume
    repair = mesh.metadata.get("repair", Repair())
    datasets = _datasets(mesh, parts, primitive)
    attrs = {
        "set": str(set_name),
        "source": str(source),
        "source_sha256": str(source_sha256),
        "scale": float(scale),
        "mass": float(mass) if mass is not None else float(density) * volume,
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
        from datagen.physics.bodies import ObjectSpec, mass_properties

        stored = ObjectSpec(
            vertices=datasets["vertices"],
            faces=datasets["faces"],
            mass=attrs["mass"],
            center_mass=attrs["center_mass"],
            name=object_id,
        )
        attrs["inertia"] = mass_properties(stored)[2]
    return {"datasets": datasets, "attrs": attrs}


def _volume_centre_extents(
    mesh: trimesh.Trimesh, primitive: dict | None
) -> tuple[float, np.ndarray, np.ndarray]:
    """(volume m³, centre of mass [3] m, extents [3] m sorted ascending) of an object: the exact
    primitive's (centred at the origin) for a primitive, the mesh's otherwise."""
    if primitive:
        return closed_form_volume(primitive), np.zeros(3), np.sort(primitive_extents(primitive))
    return float(mesh.volume), np.asarray(mesh.center_mass, dtype=np.float64), sorted_extents(mesh)


def _datasets(mesh: trimesh.Trimesh, parts: Decomposition, primitive: dict | None) -> dict[str, np.ndarray]:
    """The arrays of an objects-shard item (`object_record`): the analysis mesh, its convex parts
    and, for a mesh (not a primitive) that carries one, its rendering surface."""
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
    return datasets


_DEFAULT = section_defaults("objects")


@dataclass(frozen=True)
class ObjectParams:
    """How every object is built (m, kg/m³): the [objects] table of schemas/manifest.v1.json less
    `shard_size` and `sets`, with its defaults and meanings."""

    max_edge: float = _DEFAULT["max_edge"]
    max_faces: int = _DEFAULT["max_faces"]
    max_input_faces: int = _DEFAULT["max_input_faces"]
    max_remeshed_faces: int = _DEFAULT["max_remeshed_faces"]
    density: float = _DEFAULT["density"]
    friction: float = _DEFAULT["friction"]
    max_repair_fraction: float = _DEFAULT["max_repair_fraction"]
    decomposition: str = _DEFAULT["decomposition"]
    coacd_threshold: float = _DEFAULT["coacd_threshold"]
    coacd_max_parts: int = _DEFAULT["coacd_max_parts"]
    vhacd_resolution: int = _DEFAULT["vhacd_resolution"]
    vhacd_max_hulls: int = _DEFAULT["vhacd_max_hulls"]

    @classmethod
    def from_table(cls, table: dict[str, Any]) -> ObjectParams:
        """From a resolved [objects] table."""
        return cls(**table_values(cls, table))


def prepare_object(
    mesh: trimesh.Trimesh,
    *,
    object_id: str = "mesh",
    set_name: str = "",
    source: str = "in-memory mesh",
    source_sha256: str | None = None,
    scale: float = 1.0,
    axis_scale: tuple[float, float, float] = (1.0, 1.0, 1.0),
    work_dir: Path | None = None,
    params: ObjectParams = ObjectParams(),
    mass: float | None = None,
) -> dict:
    """An objects-shard item of an in-memory mesh, made exactly as the objects stage makes one of a
    mesh file: the graspable-size check, `prepare_mesh` (clean, close, repair within
    `max_repair_fraction`, unite, remesh to `max_edge`), `decompose` (CoACD by default) and
    `object_record` (mass from density, fidelity and repair attributes).

    `mesh` in its own frame and units; `scale` takes it to metres (the mesh is not modified).
    `params`: how to build it, the objects stage's defaults unless given; `mass` (kg) replaces
    density × volume.
    `source_sha256` defaults to the sha256 of the mesh's float64 vertices and int64 faces. Raises
    `ItemError` naming `source` for a mesh the stage would record as failed.
    """
    check_graspable(sorted_extents(mesh) * scale, set_name, source, scale)
    if source_sha256 is None:
        h = hashlib.sha256(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
        h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
        source_sha256 = h.hexdigest()
    prepared = prepare_mesh(
        mesh,
        source=source,
        scale=scale,
        max_edge=params.max_edge,
        max_faces=params.max_faces,
        max_input_faces=params.max_input_faces,
        max_remeshed_faces=params.max_remeshed_faces,
        max_repair_fraction=params.max_repair_fraction,
    )
    with tempfile.TemporaryDirectory(prefix="datagen-objects-") as tmp:
        parts = decompose(
            prepared,
            method=params.decomposition,
            coacd_threshold=params.coacd_threshold,
            coacd_max_parts=params.coacd_max_parts,
            vhacd_resolution=params.vhacd_resolution,
            vhacd_max_hulls=params.vhacd_max_hulls,
            work_dir=Path(work_dir or tmp) / object_id,
            source=source,
        )
    return object_record(
        prepared,
        object_id=object_id,
        set_name=set_name,
        source=source,
        source_sha256=source_sha256,
        scale=scale,
        density=params.density,
        friction=params.friction,
        primitive=None,
        parts=parts,
        axis_scale=axis_scale,
        mass=mass,
    )


def _build_scale(src: ObjectSource, middle: float) -> float:
    """The uniform scale an object is built at, given its unscaled middle extent `middle` (m,
    after ``axis_scale``): ``fit_middle_extent`` / middle when set, else ``scale``; then shrunk,
    when ``max_middle_extent`` is set, so the middle extent is at most that."""
    scale = src.fit_middle_extent / middle if src.fit_middle_extent > 0 else src.scale
    if src.max_middle_extent > 0:
        scale = min(scale, src.max_middle_extent / middle)
    return scale


def build_object(
    src: ObjectSource, *, work_dir: Path | None = None, params: ObjectParams = ObjectParams()
) -> dict:
    """Build one object into its shard item (`datagen.objects.build.object_record`).

    `params`: how to build it, the objects stage's defaults unless given.
    Primitives: the exact shape meshed by `primitive_mesh`, no decomposition (physics uses the
    shape itself), ``source_sha256`` = sha256 of the primitive's canonical JSON. Mesh files:
    `load_mesh`, the URDF's per-axis scale, then `prepare_object` (V-HACD files, when chosen,
    under ``work_dir/<object_id>``), ``source_sha256`` = sha256 of the file's bytes. The recorded
    ``scale`` is the uniform factor actually applied (after ``fit_middle_extent`` and
    ``max_middle_extent``); ``primitive`` is the scaled primitive.
    """
    prim = src.primitive
    if prim is not None:
        scale = _build_scale(src, float(np.sort(primitive_extents(prim))[1]))
        scaled = scale_primitive(prim, scale)
        mesh = primitive_mesh(scaled, params.max_edge)
        return object_record(
            mesh,
            object_id=src.object_id,
            set_name=src.set,
            source=src.source,
            source_sha256=hashlib.sha256(src.primitive_json.encode()).hexdigest(),
            scale=scale,
            density=params.density,
            friction=params.friction,
            primitive=scaled,
            parts=[],
            family=src.family,
        )

    path = source_file(src.source)
    mesh = load_mesh(path, max_faces=params.max_input_faces)
    if src.axis_scale != (1.0, 1.0, 1.0):
        mesh.vertices = mesh.vertices * np.asarray(src.axis_scale, dtype=np.float64)
    scale = src.scale
    if src.fit_middle_extent > 0 or src.max_middle_extent > 0:
        # axis-aligned extents scale exactly, so measure them on the raw mesh
        middle = float(sorted_extents(mesh)[1])
        if not middle > 0:
            raise ItemError(f"{path}: cannot fit the middle extent of a flat mesh")
        scale = _build_scale(src, middle)
    imported = isinstance(src, ImportedSource)
    if imported:
        params = replace(params, friction=src.friction)
    item = prepare_object(
        mesh,
        object_id=src.object_id,
        set_name=src.set,
        source=src.source,
        source_sha256=file_sha256(path),
        scale=scale,
        axis_scale=src.axis_scale,
        work_dir=work_dir,
        params=params,
        mass=src.mass if imported else None,
    )
    if imported:
        _add_imported_grasps(item, Path(src.grasp_file))
    return item


def _add_imported_grasps(item: dict, path: Path) -> None:
    """Store an ACRONYM file's grasps in an objects item (schemas/objects.v1.json ``imported/*``):
    its hand poses [N,4,4] as the file holds them (ACRONYM's hand frame, object frame, m; the
    validate stage converts them with `datagen.interop.acronym.from_acronym`), the opening each
    was tried at (m) and the file's FleX label."""
    from datagen.interop.acronym import FLEX_LABEL, read_acronym

    grasps = read_acronym(path)
    item["datasets"]["imported/transforms"] = grasps.transforms
    item["datasets"]["imported/opening"] = grasps.opening
    item["datasets"]["imported/label"] = grasps.label
    item["attrs"].update(
        imported_format="acronym",
        imported_label=FLEX_LABEL,
        imported_gripper=grasps.gripper,
        imported_source=str(path),
        imported_sha256=file_sha256(path),
    )
