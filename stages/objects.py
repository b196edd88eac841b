"""objects stage (docs/design.md §6.1): object sets → analysis meshes, convex parts, physical properties."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from datagen.errors import ItemError, ManifestError
from datagen.objects.build import ObjectParams, build_object
from datagen.objects.sources import ImportedSource, ObjectSource, enumerate_set, package_path, source_file
from datagen.pipeline.shards import Item, file_sha256
from datagen.pipeline.stage import ItemContext, Stage, WorkItem


def _sources(source: ObjectSource) -> tuple[tuple[str, str], ...]:
    """The mesh file of a source with its sha256 (none for generated primitives), and its grasp
    file's where it imports one."""
    if source.primitive is not None:
        return ()
    files = (source.source, source.grasp_file) if isinstance(source, ImportedSource) else (source.source,)
    return tuple((path, file_sha256(source_file(path))) for path in files)


def plan(manifest: dict[str, Any], upstream: dict[str, list[str]]) -> list[WorkItem]:
    """One item per object, keyed '<set name>.<object id>', sets in manifest order.

    Each item lists its mesh file with the file's sha256, so an edited, added or removed file is
    a changed input of the dataset.
    """
    names = [spec["name"] for spec in manifest["objects"]["sets"]]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ManifestError(f"objects.sets: set name(s) {repeated} used more than once")
    return [
        WorkItem(key=f"{spec['name']}.{source.object_id}", payload=source, sources=_sources(source))
        for spec in manifest["objects"]["sets"]
        for source in enumerate_set(spec, Path.cwd())
    ]


def as_recorded(work: WorkItem, recorded: list[list[str]]) -> WorkItem:
    """`work` with each source file named as the record names it (`recorded`: its [path, sha256]
    pairs) where that name is the same file of pybullet_data (`package_path`): a record made by
    another install, whose pybullet_data lay elsewhere, or by a release that named built-in files
    by their absolute paths, keeps its items' digests and contents. The sha256 stays this file's,
    so an edited file still shows as edited."""
    names = {
        path: old
        for path, _ in work.sources
        for old, _ in recorded
        if old != path and package_path(path) is not None and package_path(old) == package_path(path)
    }
    if not names:
        return work
    payload = work.payload
    renamed = {"source": names.get(payload.source, payload.source)}
    if isinstance(payload, ImportedSource):
        renamed["grasp_file"] = names.get(payload.grasp_file, payload.grasp_file)
    return dataclasses.replace(
        work,
        payload=dataclasses.replace(payload, **renamed),
        sources=tuple((names.get(path, path), sha) for path, sha in work.sources),
    )


def item_sources(attrs: dict[str, Any]) -> list[list[str]]:
    """The [path, sha256] pairs of the files an objects item was built from, by its attributes
    (none for a primitive)."""
    pairs = [
        (attrs["source"], attrs["source_sha256"]),
        (attrs.get("imported_source"), attrs.get("imported_sha256")),
    ]
    return [[str(path), str(sha)] for path, sha in pairs if path and not str(path).startswith("generated:")]


def process(work: WorkItem, ctx: ItemContext) -> Item:
    item = build_object(work.payload, params=ObjectParams.from_table(ctx.params))
    attrs = item["attrs"]
    read = dict(item_sources(attrs))
    for path, sha in work.sources:
        if read[path] != sha:
            raise ItemError(
                f"{path}: changed while the dataset was being built (sha256 {sha[:12]} when planned, "
                f"{read[path][:12]} when read); rerun with --update"
            )
    return item


STAGE = Stage(
    name="objects",
    directory="objects",
    schema="datagen.objects",
    schema_version=1,
    group="objects",
    inputs=(),
    plan=plan,
    process=process,
    as_recorded=as_recorded,
    item_sources=item_sources,
)
