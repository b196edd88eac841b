"""`datagen export-grasps DIR --format acronym|graspgen --out PATH`: our validated grasps in their formats.

One file per validated object, ``PATH/<object key>.h5`` (ACRONYM's layout,
`datagen.interop.acronym`) or ``PATH/<object key>.json`` (GraspGen's, `datagen.interop.graspgen`):
every trial the validate stage ran on it, the analysis' (pair, approach) trials first, then the
grasps it was imported with, as hand poses in ACRONYM's Panda frame, labelled with our physics
label (``success``) in ``object_in_gripper``, with the opening each was tried at. The mesh is the
object's source file at its recorded scale; objects without one a uniform scale reproduces
(primitives, per-axis URDF scales) get their stored analysis mesh in ``PATH/meshes/<key>.obj`` at
scale 1. ACRONYM files also carry our mass, friction and centre of mass. Importing the written
ACRONYM folder (an objects set of kind ``acronym`` with ``mesh_root = PATH``) gives back the same
transforms, labels and object parameters (tests/interop/test_roundtrip.py).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from datagen.errors import DatagenError
from datagen.grasps.approach import approach_vector
from datagen.grasps.gripper import Gripper, grasp_frame
from datagen.grasps.gripper_file import load_gripper
from datagen.interop.acronym import SUPPORTED_GRIPPERS, from_acronym, to_acronym, to_hand_poses, write_acronym
from datagen.interop.graspgen import write_graspgen
from datagen.objects.sources import source_file
from datagen.pipeline.items import iter_items
from datagen.pipeline.record import Record

__all__ = ["FORMATS", "export_grasps"]

FORMATS = ("acronym", "graspgen")


def _mesh_file(key: str, obj: dict, out: Path) -> tuple[str, float]:
    """(mesh path as the file stores it, its scale): the source file (this install's, for a file
    of pybullet_data), or the stored mesh written below `out` where the source at a uniform scale
    is not the object."""
    attrs = obj["attrs"]
    if not attrs["primitive"] and np.all(np.asarray(attrs["axis_scale"]) == 1.0):
        return str(source_file(str(attrs["source"]))), float(attrs["scale"])
    rel = f"meshes/{key}.obj"
    (out / "meshes").mkdir(parents=True, exist_ok=True)
    trimesh.Trimesh(obj["datasets"]["vertices"], obj["datasets"]["faces"], process=False).export(out / rel)
    return rel, 1.0


def _trials(
    obj: dict, grasps: dict, validated: dict, gripper: Gripper
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Grasp frames [M,4,4] (object frame, m), our labels [M], openings [M] (m) and the depth of
    the pads ahead of the hand's base [M] (m, d(w) of each trial's width) of every trial."""
    pair, approach = validated["pair"], validated["approach"]
    p1, p2 = grasps["p1"][pair].astype(np.float64), grasps["p2"][pair].astype(np.float64)
    a = approach_vector(p2 - p1, grasps["approach0"][pair], approach, grasps["free"].shape[1])
    widths = np.linalg.norm(p2 - p1, axis=1)
    frames = [grasp_frame(p1, p2, a).reshape(-1, 4, 4)]
    labels = [validated["success"]]
    openings = [gripper.opening(widths)]
    depths = [gripper.depth(widths)]
    if "imported/label" in validated:  # ACRONYM's grasps: the Panda's, at its constant depth
        frames.append(from_acronym(obj["datasets"]["imported/transforms"], gripper.fingertip_distance))
        labels.append(validated["imported/success"])
        openings.append(validated["imported/opening"])
        depths.append(np.full(len(validated["imported/label"]), gripper.fingertip_distance))
    return (
        np.concatenate(frames),
        np.concatenate(labels).astype(bool),
        np.concatenate(openings),
        np.concatenate(depths),
    )


def export_grasps(directory: Path, fmt: str, out: Path, *, overwrite: bool = False) -> list[Path]:
    """Write one file per validated object of the dataset `directory` into the folder `out`
    (created); returns their paths. Raises `DatagenError` for an unknown format, a dataset without
    validated objects, a gripper ACRONYM's layout cannot name (it has the Panda only: GraspGen's
    files name their gripper), or, unless `overwrite`, an `out` that already holds something (its
    same-named files would be replaced and the others kept, two exports mixed in one folder)."""
    if fmt not in FORMATS:
        raise DatagenError(f"export-grasps: unknown format {fmt!r}; valid: {', '.join(FORMATS)}")
    record = Record.load(directory)
    gripper_name = record.manifest["analyze"]["gripper"]
    if fmt == "acronym" and gripper_name not in SUPPORTED_GRIPPERS:
        raise DatagenError(
            f"{directory}: grasps of the gripper {gripper_name!r}; ACRONYM's files are written for "
            f"{', '.join(SUPPORTED_GRIPPERS)} only (--format graspgen names its gripper)"
        )
    if not record.stage_shards("validate"):
        raise DatagenError(f"{directory}: no validated objects to export (run the validate stage)")
    out = Path(out)
    held = sorted(out.iterdir()) if out.is_dir() else []
    if held and not overwrite:
        raise DatagenError(
            f"{out}: not empty ({len(held)} entries, e.g. {held[0].name}); export-grasps writes into a new "
            "or empty folder (--overwrite replaces its same-named files and keeps the others)"
        )
    gripper = load_gripper(gripper_name)
    objects = dict(iter_items(record, "objects"))
    grasps = {key: item["datasets"] for key, item in iter_items(record, "analyze")}
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for key, item in iter_items(record, "validate"):
        obj = objects[key]
        frames, labels, openings, depths = _trials(obj, grasps[key], item["datasets"], gripper)
        mesh_file, scale = _mesh_file(key, obj, out)
        if fmt == "acronym":
            transforms = to_acronym(frames, gripper.fingertip_distance)
            path = out / f"{key}.h5"
            write_acronym(
                path,
                mesh_file=mesh_file,
                scale=scale,
                mass=obj["attrs"]["mass"],
                friction=obj["attrs"]["friction"],
                com=obj["attrs"]["center_mass"],
                transforms=transforms,
                label=labels,
                opening=openings,
                max_opening=gripper.max_opening,
            )
        else:
            path = out / f"{key}.json"
            write_graspgen(
                path,
                mesh_file=mesh_file,
                scale=scale,
                transforms=to_hand_poses(frames, depths),
                label=labels,
                opening=openings,
                gripper=gripper.name,
                depth=depths,
            )
        paths.append(path)
    return paths
