"""What a pipeline stage is to the runner: a planner of work items and a per-item function.

A stage module in `stages/` builds one `Stage`. `plan` lists the work items of a dataset in a
deterministic order (the runner cuts that list into shards of `shard_size` and keeps each item in
its shard from then on); `reads` says which input items each item reads; `process` turns one
item into the datasets and attributes of its group in the output shard.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from datagen.errors import InputFailed
from datagen.pipeline.shards import Item, ShardReader


@dataclass(frozen=True)
class WorkItem:
    """One unit of work: its key (the item's group name in the shard) and a picklable payload.

    `sources`: (path, sha256) of the files the item is built from; with the payload they are
    what the item is a function of, so the runner notices an edited, added or removed file.
    """

    key: str
    payload: Any = None
    sources: tuple[tuple[str, str], ...] = ()


@dataclass
class Inputs:
    """Read access, from a worker, to the items that earlier stages wrote.

    `locations[stage][key]` is the path of the shard holding that item; keys absent there failed
    or were skipped upstream, and asking for them raises InputFailed: the item is listed as
    skipped ("input failed"), so one failure is counted once.
    """

    directory: Path
    locations: dict[str, dict[str, str]]
    schemas: dict[str, tuple[str, int]]
    _open: dict[str, ShardReader] = field(default_factory=dict, repr=False)

    def get(self, stage: str, key: str) -> Item:
        path = self.locations.get(stage, {}).get(key)
        if path is None:
            raise InputFailed(f"input failed: {stage} item {key!r} was not produced")
        if path not in self._open:
            schema, version = self.schemas[stage]
            self._open[path] = ShardReader(self.directory / path, schema, version)
        return self._open[path][key]

    def item_id(self, stage: str, key: str) -> tuple[str, str, int, int]:
        """What names the content of item (stage, key) for a worker's cache (`datagen.memo`): its
        shard's path, the key, and the file's size and modification time (a shard is written once,
        under a temporary name, then renamed; a dataset made again in the same folder is new
        files)."""
        path = self.locations.get(stage, {}).get(key)
        if path is None:
            raise InputFailed(f"input failed: {stage} item {key!r} was not produced")
        file = os.path.abspath(self.directory / path)
        status = os.stat(file)
        return file, key, status.st_size, status.st_mtime_ns

    def close(self) -> None:
        for reader in self._open.values():
            reader.close()
        self._open.clear()


@dataclass(frozen=True)
class ItemContext:
    """What `Stage.process` gets besides the item: parameters, its generator, its inputs.

    `reads[stage]`: the input keys the item reads (`Stage.reads`), e.g. a scene's drawn objects in
    draw order. `progress(fraction)`: a long item may report the fraction of it done so far (in
    [0, 1]) for the run's progress bar; it never changes what the item produces.
    """

    params: dict[str, Any]
    manifest: dict[str, Any]
    rng: np.random.Generator
    inputs: Inputs
    reads: dict[str, list[str]] = field(default_factory=dict)
    progress: Callable[[float], None] = field(default=lambda fraction: None, repr=False)


@dataclass(frozen=True)
class Stage:
    """A pipeline stage.

    name: manifest section and stage name; directory: sub-folder of the dataset for its shards;
    schema/schema_version/group: the shard layout it writes (`schemas/<kind>.v<N>.json`);
    inputs: stages whose items it reads; keyed_inputs: its items read the input items of the same
    key (else an item may read any input item);
    plan(manifest, upstream) -> work items, where `upstream[stage]` is the planned key list of each
    input stage; process(item, ctx) -> Item;
    reads(item, available, manifest) -> {input stage: keys} the item reads, where
    `available[stage]` lists the input items that were produced (sorted); None: the same key
    (keyed_inputs) or every available item. An item is a function of the content of what it
    reads: the runner redoes it when that changes, and only then;
    check(manifest) -> problems ("key: what is wrong") found before anything runs;
    shard_attrs(manifest) -> extra root attributes (thresholds, gripper name, ...);
    record_extra(manifest, items) -> entries the record keeps for the stage (e.g. the splits);
    as_recorded(item, recorded) -> the planned item with its source files named as the record
    names them (`recorded`: its [path, sha256] pairs), where those names are the same files;
    item_sources(attrs) -> the [path, sha256] pairs an item's shard attributes name (what
    `--rebuild-record` records for an adopted item, for `as_recorded`);
    compression: of its big arrays, 'gzip' (small files), 'lzf' or 'none' (fast reads, for
    training data), or a function of the manifest giving one of them.
    """

    name: str
    directory: str
    schema: str
    schema_version: int
    group: str
    inputs: tuple[str, ...]
    plan: Callable[[dict[str, Any], dict[str, list[str]]], list[WorkItem]]
    process: Callable[[WorkItem, ItemContext], Item]
    shard_attrs: Callable[[dict[str, Any]], dict[str, Any]] = lambda manifest: {}
    keyed_inputs: bool = True
    compression: str | Callable[[dict[str, Any]], str] = "gzip"
    record_extra: Callable[[dict[str, Any], list[WorkItem]], dict[str, Any]] | None = None
    as_recorded: Callable[[WorkItem, list[list[str]]], WorkItem] | None = None
    item_sources: Callable[[dict[str, Any]], list[list[str]]] | None = None
    reads: Callable[[WorkItem, dict[str, list[str]], dict[str, Any]], dict[str, list[str]]] | None = None
    check: Callable[[dict[str, Any]], list[str]] | None = None

    def params(self, manifest: dict[str, Any]) -> dict[str, Any]:
        return manifest[self.name]

    def shard_compression(self, manifest: dict[str, Any]) -> str:
        return self.compression(manifest) if callable(self.compression) else self.compression

    def item_reads(
        self, work: WorkItem, available: dict[str, list[str]], manifest: dict[str, Any]
    ) -> dict[str, list[str]]:
        """The input keys `work` reads per input stage (see `reads`)."""
        if self.reads is not None:
            return self.reads(work, available, manifest)
        if self.keyed_inputs:
            return {dep: [work.key] for dep in self.inputs}
        return {dep: available[dep] for dep in self.inputs}
