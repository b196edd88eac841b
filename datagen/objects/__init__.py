"""Object sets, mesh preparation (load, clean, close, remesh), convex decomposition and its
fidelity, and the objects-shard item (paper §4; docs/design.md §6.1)."""

from datagen.objects.build import (
    ObjectParams,
    build_object,
    object_record,
    prepare_object,
    stored_surface,
)
from datagen.objects.decomposition import (
    Decomposition,
    Fidelity,
    coacd_parts,
    convex_parts,
    decompose,
    decomposition_fidelity,
    pack_parts,
    unpack_parts,
    vhacd_parts,
)
from datagen.objects.mesh import (
    BODY_WELD_GAP,
    HOLE_FRACTION,
    MIN_EXTENT,
    MIN_VOLUME,
    SUPPORTED_SUFFIXES,
    Repair,
    load_mesh,
    prepare_mesh,
    sorted_extents,
)
from datagen.objects.sources import BUILTIN_SETS, ObjectSource, enumerate_set, pybullet_data_dir

__all__ = [
    "BODY_WELD_GAP",
    "BUILTIN_SETS",
    "Decomposition",
    "Fidelity",
    "HOLE_FRACTION",
    "MIN_EXTENT",
    "MIN_VOLUME",
    "ObjectParams",
    "ObjectSource",
    "Repair",
    "SUPPORTED_SUFFIXES",
    "build_object",
    "coacd_parts",
    "convex_parts",
    "decompose",
    "decomposition_fidelity",
    "enumerate_set",
    "load_mesh",
    "object_record",
    "pack_parts",
    "prepare_mesh",
    "prepare_object",
    "pybullet_data_dir",
    "sorted_extents",
    "stored_surface",
    "unpack_parts",
    "vhacd_parts",
]
