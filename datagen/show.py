"""`datagen show` and `datagen export`: previews of a dataset's objects and scenes."""

from __future__ import annotations

from itertools import islice
from pathlib import Path

import trimesh

from datagen.errors import DatagenError
from datagen.preview import object_png, scene_glb, scene_png
from datagen.record import Record
from datagen.scene_labels import scene_mesh
from datagen.shards import ShardReader
from datagen.stages import get_stage
from datagen.stats import iter_items


def show(directory: Path, out: Path, *, objects: int = 4, scenes: int = 2) -> list[Path]:
    """PNGs of the first `objects` analysed objects (pairs coloured by label) and `scenes` scenes."""
    record = Record.load(directory)
    meshes = dict(iter_items(record, "objects")) if record.stage_shards("objects") else {}
    written = []
    if record.stage_shards("analyze"):
        for key, item in islice(iter_items(record, "analyze"), objects):
            mesh, ds = meshes[key]["datasets"], item["datasets"]
            path = out / f"object_{key}.png"
            written.append(
                object_png(mesh["vertices"], mesh["faces"], ds["p1"], ds["p2"], ds["label"], path, title=key)
            )
    if record.stage_shards("scenes"):
        for key, item in islice(iter_items(record, "scenes"), scenes):
            ds, attrs = item["datasets"], item["attrs"]
            written.append(
                scene_png(
                    ds["depth"],
                    ds["tsdf"],
                    ds["weight"],
                    ds["snapshot_frames"],
                    ds["p1"],
                    ds["p2"],
                    ds["label"],
                    ds["visible"],
                    attrs["volume_origin"],
                    attrs["voxel_size"],
                    out / f"{key}.png",
                    title=key,
                )
            )
    return written


def export_glb(directory: Path, scene_id: str, path: Path) -> Path:
    """The scene's posed objects, the tray and its pairs (green positive, red negative) as a .glb."""
    record = Record.load(directory)
    where = record.item_locations("scenes")
    if scene_id not in where:
        have = sorted(where)
        listed = ", ".join(have[:5]) + (", ..." if len(have) > 5 else "") if have else "none"
        raise DatagenError(
            f"{record.directory}: no scene {scene_id!r} in this dataset ({len(have)} scenes: {listed}); "
            f"`datagen status {record.directory}` counts them, and {record.path} lists every id "
            '("splits", and each scenes shard\'s "items")'
        )
    stage = get_stage("scenes")
    with ShardReader(record.directory / where[scene_id]["path"], stage.schema, stage.schema_version) as shard:
        ds = shard[scene_id]["datasets"]
    objects = dict(iter_items(record, "objects"))
    meshes = []
    for key, pose in zip(ds["object_ids"], ds["object_poses"], strict=True):
        obj = objects[key.decode()]["datasets"]
        meshes.append(
            scene_mesh([trimesh.Trimesh(obj["vertices"], obj["faces"], process=False)], pose[None], [])
        )
    return scene_glb(meshes, ds["p1"], ds["p2"], ds["label"], path)
