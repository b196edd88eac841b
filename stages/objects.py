"""objects stage (DESIGN.md §6.1): object sets → analysis meshes, convex parts, physical properties."""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

from datagen.errors import ManifestError
from datagen.objectsets import build_object, enumerate_set
from datagen.shards import Item
from datagen.stage import ItemContext, Stage, WorkItem


def plan(manifest: dict[str, Any], upstream: dict[str, list[str]]) -> list[WorkItem]:
    """One item per object, keyed '<set name>.<object id>', sets in manifest order."""
    names = [spec["name"] for spec in manifest["objects"]["sets"]]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ManifestError(f"objects.sets: set name(s) {repeated} used more than once")
    return [
        WorkItem(key=f"{spec['name']}.{source.object_id}", payload=source)
        for spec in manifest["objects"]["sets"]
        for source in enumerate_set(spec, Path.cwd())
    ]


def process(work: WorkItem, ctx: ItemContext) -> Item:
    p = ctx.params
    with tempfile.TemporaryDirectory(prefix="datagen-objects-") as tmp:
        return build_object(
            work.payload,
            max_edge=p["max_edge"],
            max_faces=p["max_faces"],
            max_input_faces=p["max_input_faces"],
            density=p["density"],
            friction=p["friction"],
            vhacd_resolution=p["vhacd_resolution"],
            vhacd_max_hulls=p["vhacd_max_hulls"],
            decomposition=p["decomposition"],
            coacd_threshold=p["coacd_threshold"],
            coacd_max_parts=p["coacd_max_parts"],
            max_repair_fraction=p["max_repair_fraction"],
            work_dir=Path(tmp),
        )


STAGE = Stage(
    name="objects",
    directory="objects",
    schema="datagen.objects",
    schema_version=1,
    group="objects",
    inputs=(),
    plan=plan,
    process=process,
)
