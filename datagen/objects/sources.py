"""Object sets: which objects a dataset is made of, and building one object's shard item.

A set spec (one manifest entry) is enumerated into `ObjectSource`s, deterministic and sorted;
`build_object` turns one source into the objects-shard item of `datagen.objects.build.object_record`.

Built-in sets:

- ``primitives``: the paper's 206 generated shapes (`datagen.geometry.primitives`), exact, no files;
- ``procedural``: the 1000 meshes of ``pybullet_data/random_urdfs/NNN/NNN.obj`` with the scale of
  their URDF (the paper's unseen test objects);
- ``household``: the real object meshes shipped in ``pybullet_data`` (`HOUSEHOLD`).

A folder set imports every .obj/.stl/.ply/.glb below a folder; an ``acronym`` set (``kind =
"acronym"``) every ACRONYM grasp file (``*.h5``, `datagen.interop.acronym`) below a folder: its mesh
(``mesh_root`` / ``object/file``) at the file's scale, mass and friction, with the file's grasps.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from datagen.errors import DatagenError, ItemError, ManifestError
from datagen.geometry.primitives import primitive_table
from datagen.interop.acronym import read_acronym
from datagen.objects.mesh import SUPPORTED_SUFFIXES
from datagen.pipeline.manifest import canonical_json

__all__ = [
    "BUILTIN_SETS",
    "HOUSEHOLD",
    "ImportedSource",
    "ObjectSource",
    "enumerate_set",
    "package_path",
    "pybullet_data_dir",
    "source_file",
]

BUILTIN_SETS = ("primitives", "procedural", "household")

#: Household meshes in pybullet_data: (object_id, path in pybullet_data, scale, URDF it comes from).
#: A 3-tuple scale is per axis (the URDF's non-uniform scale). Sizes after scale, sorted (mm).
#: Checked with prepare_mesh at max_edge 3 mm: all become watertight.
HOUSEHOLD: tuple[tuple[str, str, float | tuple[float, float, float], str], ...] = (
    # 1 body after welding UV seams; 58 x 78 x 80
    ("duck", "duck.obj", 0.05, "duck_vhacd.urdf"),
    # 15 convex pieces (the only teddy mesh shipped), unioned into 4 bodies; 57 x 61 x 94
    ("teddy", "teddy2_VHACD_CHs.obj", 0.1, "teddy_vhacd.urdf"),
    # handle tube's open ends capped, then unioned with the cup; 82 x 100 x 115
    ("mug", "objects/mug.obj", 1.0, "objects/mug.urdf"),
    # a unit cube in the mesh; the URDF's scale makes the block 30 x 50 x 150
    ("jenga", "jenga/jenga.obj", (0.15, 0.05, 0.03), "jenga/jenga.urdf"),
    # no URDF uses the bunny; 0.05 makes it hand-sized, 46 x 73 x 99
    ("bunny", "bunny.obj", 0.05, ""),
    # toy blocks with no URDF, already in metres: 65 x 87 x 87, 58 x 77 x 115, 64 x 84 x 118
    ("toy_cube", "toys/cube.obj", 1.0, ""),
    ("toy_cylinder", "toys/cylinder.obj", 1.0, ""),
    ("toy_prism", "toys/prism.obj", 1.0, ""),
)
# Left out: lego (lego.obj: 16 bodies with stray single triangles and 25 non-manifold edges;
# lego_vhacd.obj: 83 hulls that share edges), soccerball (1 m at its URDF scale), torus (no
# URDF scale, 1.5 m), toys/shape_sorter and toys/concave_box (0.4 m and 2 m), cube.obj and the
# sphere meshes (plain primitives, already in the primitives set).

#: Largest extent (m) of a graspable object, loosely: outside it a mesh file is refused.
GRASPABLE_EXTENT = (0.005, 1.0)

_NAME_OK = re.compile(r"[^A-Za-z0-9_.-]")
_URDF_SCALE = re.compile(r"<mesh\b[^>]*\bscale\s*=\s*\"([^\"]+)\"")


def pybullet_data_dir() -> Path:
    """Folder of the meshes shipped inside the pybullet package."""
    import pybullet_data

    return Path(pybullet_data.getDataPath())


#: How a built-in set names a file of pybullet_data: ``pybullet_data/<path inside it>``, the same in
#: every install, so the same manifest gives the same items (and digests) wherever it is built.
PACKAGE_DATA = "pybullet_data"


def _package_name(relative: str) -> str:
    """The source name of the file at `relative` (posix) inside pybullet_data."""
    return f"{PACKAGE_DATA}/{relative}"


def package_path(name: str) -> str | None:
    """Where inside pybullet_data a source name (`ObjectSource.source`, a record's source path)
    points (posix), or None for a file elsewhere: the rest of ``pybullet_data/<path>``, or of an
    absolute path after its last pybullet_data folder (another install's, or one named by a
    release that named built-in files by their absolute paths)."""
    path = Path(name)
    parts = path.parts
    if parts[:1] == (PACKAGE_DATA,) or (path.is_absolute() and PACKAGE_DATA in parts):
        return "/".join(parts[len(parts) - parts[::-1].index(PACKAGE_DATA) :])
    return None


def source_file(name: str) -> Path:
    """The file a source name (`ObjectSource.source`, a record's source path) reads here: an
    absolute path that exists, itself; a name inside pybullet_data (`package_path`) otherwise, that
    file of this install's pybullet_data. Its sha256, checked when the item is built, tells whether
    it is the same content."""
    path = Path(name)
    inside = package_path(name)
    if inside is None or (path.is_absolute() and path.exists()):
        return path
    return pybullet_data_dir().resolve() / inside


@dataclass(frozen=True)
class ObjectSource:
    """One object to build. Hashable; ``primitive`` is kept as canonical JSON.

    ``source``: the mesh file, by its absolute path or, for a file of pybullet_data (the built-in
    sets), as ``pybullet_data/<path inside it>`` (`source_file` finds it); ``"generated:<family>"``
    for primitives.
    ``scale``: uniform factor to metres (URDF scale x set scale). ``fit_middle_extent`` (m, 0 =
    off): at build time, scale instead so the middle of the sorted axis-aligned extents equals
    this (after ``axis_scale``). ``max_middle_extent`` (m, 0 = off): at build time, shrink
    (never enlarge) what the scale gives so the middle extent is at most this: in any resting
    pose such an object then shows the hand a horizontal width no larger (off by default, and
    then out of the item's digest, so existing datasets keep theirs). ``axis_scale``: per-axis
    factors applied first (only for URDF non-uniform scales).
    """

    object_id: str
    set: str
    source: str
    scale: float
    family: str = ""
    primitive_json: str = ""
    fit_middle_extent: float = 0.0
    axis_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    max_middle_extent: float = field(default=0.0, metadata={"unhashed_default": True})

    @property
    def primitive(self) -> dict | None:
        """The primitive's dict (unscaled, metres), or None for a mesh file."""
        return json.loads(self.primitive_json) if self.primitive_json else None


@dataclass(frozen=True)
class ImportedSource(ObjectSource):
    """A mesh that comes with grasps: ``grasp_file``, the ACRONYM file whose grasps (and FleX
    label) the object carries, whose ``mass`` (kg) and ``friction`` replace density × volume and
    the stage's friction. (A subclass, so the items of the other sets keep their input digests.)"""

    grasp_file: str = ""
    mass: float = 0.0
    friction: float = 0.0


def _safe_name(text: str) -> str:
    """An HDF5-safe object id: [A-Za-z0-9_.-], not starting with a dot, never empty."""
    name = _NAME_OK.sub("_", text).strip("_")
    if not name or name.startswith("."):
        name = "obj_" + name
    return name


def _spread(n: int, limit: int) -> list[int]:
    """``limit`` indices spread evenly over range(n) (all of them when limit is 0 or ≥ n)."""
    if limit <= 0 or limit >= n:
        return list(range(n))
    return sorted(set(np.linspace(0, n - 1, limit).round().astype(int).tolist()))


def _urdf_scale(urdf: Path) -> tuple[float, float, float]:
    """The first ``<mesh scale="sx sy sz">`` of a URDF ((1, 1, 1) when it has none)."""
    match = _URDF_SCALE.search(urdf.read_text())
    if not match:
        return (1.0, 1.0, 1.0)
    values = [float(x) for x in match.group(1).split()]
    if len(values) == 1:
        values *= 3
    return (values[0], values[1], values[2])


def _primitives(name: str, spec: dict, scale: float, fit: float) -> list[ObjectSource]:
    try:
        table = primitive_table(list(spec.get("families") or []) or None)
    except ValueError as exc:
        raise ValueError(f"object set {name!r}: {exc}") from exc
    return [
        ObjectSource(
            object_id=e["object_id"],
            set=name,
            source=f"generated:{e['family']}",
            scale=scale,
            family=e["family"],
            primitive_json=canonical_json(e["primitive"]),
            fit_middle_extent=fit,
        )
        for e in table
    ]


def _procedural(name: str, scale: float, fit: float) -> list[ObjectSource]:
    root = pybullet_data_dir() / "random_urdfs"
    out = []
    for folder in sorted(p for p in root.iterdir() if p.is_dir()):
        mesh, urdf = folder / f"{folder.name}.obj", folder / f"{folder.name}.urdf"
        if not mesh.is_file():
            continue
        sx, sy, sz = _urdf_scale(urdf) if urdf.is_file() else (1.0, 1.0, 1.0)
        uniform = sx == sy == sz
        out.append(
            ObjectSource(
                object_id=f"random_{folder.name}",
                set=name,
                source=_package_name(f"random_urdfs/{folder.name}/{mesh.name}"),
                scale=(sx if uniform else 1.0) * scale,
                fit_middle_extent=fit,
                axis_scale=(1.0, 1.0, 1.0) if uniform else (sx, sy, sz),
            )
        )
    return out


def _household(name: str, scale: float, fit: float) -> list[ObjectSource]:
    out = []
    for object_id, rel, urdf_scale, _urdf in sorted(HOUSEHOLD):
        per_axis = isinstance(urdf_scale, tuple)
        out.append(
            ObjectSource(
                object_id=object_id,
                set=name,
                source=_package_name(rel),
                scale=(1.0 if per_axis else float(urdf_scale)) * scale,
                fit_middle_extent=fit,
                axis_scale=tuple(float(x) for x in urdf_scale) if per_axis else (1.0, 1.0, 1.0),
            )
        )
    return out


def _folder(name: str, folder: Path, scale: float, fit: float) -> list[ObjectSource]:
    if not folder.is_dir():
        raise ManifestError(f"object set {name!r}: folder {folder} does not exist")
    files = sorted(
        (p for p in folder.rglob("*") if p.is_file() and p.suffix.lower() in SUPPORTED_SUFFIXES),
        key=lambda p: p.relative_to(folder).as_posix(),
    )
    if not files:
        raise ManifestError(
            f"object set {name!r}: folder {folder} holds no {'/'.join(SUPPORTED_SUFFIXES)} file"
        )
    # ids from the file stem; where stems collide, from the relative path and suffix instead
    stems = [_safe_name(p.stem) for p in files]
    taken: set[str] = set()
    out = []
    for path, stem in zip(files, stems, strict=True):
        candidate = stem
        if stems.count(stem) > 1:
            rel = path.relative_to(folder).with_suffix("").as_posix()
            candidate = _safe_name(f"{rel}_{path.suffix.lower()[1:]}")
        object_id, k = candidate, 1
        while object_id in taken:  # e.g. "a_b/c.obj" and "a/b_c.obj"
            object_id, k = f"{candidate}_{k}", k + 1
        taken.add(object_id)
        out.append(
            ObjectSource(
                object_id=object_id, set=name, source=str(path.resolve()), scale=scale, fit_middle_extent=fit
            )
        )
    return out


def _acronym(name: str, folder: Path, mesh_root: Path) -> list[ObjectSource]:
    """The ACRONYM files below `folder`, each checked (`read_acronym`: layout, gripper) and its mesh
    found below `mesh_root`, before any work starts."""
    if not folder.is_dir():
        raise ManifestError(f"object set {name!r}: folder {folder} does not exist")
    files = sorted(
        (p for p in folder.rglob("*.h5") if p.is_file()), key=lambda p: p.relative_to(folder).as_posix()
    )
    if not files:
        raise ManifestError(f"object set {name!r}: folder {folder} holds no ACRONYM grasp file (*.h5)")
    out, taken = [], set()
    for path in files:
        try:
            grasps = read_acronym(path)
        except DatagenError as exc:
            raise ManifestError(f"object set {name!r}: {exc}") from exc
        mesh = mesh_root / grasps.mesh_file
        if not mesh.is_file():
            raise ManifestError(
                f"object set {name!r}: {path}: its mesh {grasps.mesh_file!r} is not below mesh_root "
                f"{mesh_root}"
            )
        object_id = _safe_name(path.stem)
        if object_id in taken:
            raise ManifestError(f"object set {name!r}: two grasp files give the object id {object_id!r}")
        taken.add(object_id)
        out.append(
            ImportedSource(
                object_id=object_id,
                set=name,
                source=str(mesh.resolve()),
                scale=grasps.scale,
                grasp_file=str(path.resolve()),
                mass=grasps.mass,
                friction=grasps.friction,
            )
        )
    return out


def check_graspable(extents: np.ndarray, set_name: str, source: str | Path, scale: float) -> None:
    """Refuse a mesh whose largest extent (m, after scaling) is outside `GRASPABLE_EXTENT`.

    Far outside it, the file is almost surely in other units than metres (a 120 mm mug stored in
    millimetres is 120 m), and remeshing it would fail later with a less telling message.
    """
    low, high = GRASPABLE_EXTENT
    if low <= float(extents[-1]) <= high:
        return
    sizes = " x ".join(f"{e:.3g}" for e in extents)
    where = f"of the set {set_name!r} in the manifest's [[objects.sets]]"
    if float(extents[-1]) < low:  # a small part, not a unit mistake: no unit makes 3 mm into metres
        raise ItemError(
            f"{source}: {sizes} m at scale {scale:g}, below the graspable range {low * 1000:g} mm to "
            f"{high:g} m: enlarge it with `scale` {where} (e.g. scale = 2 doubles it), or its "
            "fit_middle_extent"
        )
    raise ItemError(
        f"{source}: {sizes} m at scale {scale:g}, outside the graspable range {low * 1000:g} mm to "
        f"{high:g} m (the file is probably in other units): set `scale` {where} (e.g. scale = 0.001 "
        "for a file in millimetres), or its fit_middle_extent"
    )


def enumerate_set(spec: dict, base_dir: Path) -> list[ObjectSource]:
    """The objects of one set spec, in a deterministic order.

    ``spec`` keys: ``name``; ``builtin`` ("primitives", "procedural", "household" or "" for a
    folder); ``folder`` (relative to ``base_dir``); ``kind`` of the folder ("meshes" or "acronym",
    whose meshes lie below ``mesh_root``, relative to ``base_dir``); ``families`` (primitives;
    [] = all); ``limit`` (0 = all, N > 0 = N items evenly spread over the ordered list); ``scale``
    (multiplier, default 1); ``fit_middle_extent`` and ``max_middle_extent`` (m, 0 = off).
    Primitives keep the table's family order; the others are sorted by path. Unknown builtin ->
    ValueError; missing or mesh-less folder, or an unreadable ACRONYM file -> ManifestError.
    """
    name = str(spec.get("name") or "")
    if not name:
        raise ValueError("object set spec needs a 'name'")
    builtin = str(spec.get("builtin") or "")
    scale = float(spec.get("scale", 1.0))
    fit = float(spec.get("fit_middle_extent", 0.0))
    limit = int(spec.get("limit", 0))
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"object set {name!r}: scale must be > 0, got {scale}")
    cap = float(spec.get("max_middle_extent", 0.0))
    for key, value in (("fit_middle_extent", fit), ("max_middle_extent", cap)):
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"object set {name!r}: {key} must be >= 0, got {value}")
    if limit < 0:
        raise ValueError(f"object set {name!r}: limit must be >= 0, got {limit}")
    if builtin and spec.get("kind", "meshes") != "meshes":
        raise ManifestError(f"object set {name!r}: kind {spec['kind']!r} needs a 'folder', not a builtin")
    if builtin == "primitives":
        items = _primitives(name, spec, scale, fit)
    elif builtin == "procedural":
        items = _procedural(name, scale, fit)
    elif builtin == "household":
        items = _household(name, scale, fit)
    elif builtin == "":
        folder = spec.get("folder") or ""
        if not folder:
            raise ManifestError(f"object set {name!r}: needs a 'builtin' or a 'folder'")
        if spec.get("kind", "meshes") == "acronym":
            if scale != 1.0 or fit or cap:
                raise ManifestError(
                    f"object set {name!r}: an acronym set takes each file's object/scale (its grasps are at "
                    "that scale): remove 'scale', 'fit_middle_extent' and 'max_middle_extent'"
                )
            if not spec.get("mesh_root"):
                raise ManifestError(f"object set {name!r}: an acronym set needs 'mesh_root'")
            items = _acronym(name, Path(base_dir) / folder, Path(base_dir) / spec["mesh_root"])
        else:
            items = _folder(name, Path(base_dir) / folder, scale, fit)
    else:
        raise ValueError(
            f"object set {name!r}: unknown builtin {builtin!r}; valid: {list(BUILTIN_SETS)} or ''"
        )
    chosen = [items[i] for i in _spread(len(items), limit)]
    return [replace(item, max_middle_extent=cap) for item in chosen] if cap else chosen
