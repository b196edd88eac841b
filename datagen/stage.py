"""What a pipeline stage is to the runner: a planner of work items and a per-item function.

A stage module in `stages/` builds one `Stage`. `plan` lists the work items of a dataset in a
deterministic order (the runner cuts that list into shards of `shard_size`); `process` turns one
item into the datasets and attributes of its group in the output shard.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from datagen.errors import ItemError
from datagen.shards import Item, ShardReader


@dataclass(frozen=True)
class WorkItem:
    """One unit of work: its key (the item's group name in the shard) and a picklable payload."""

    key: str
    payload: Any = None


@dataclass
class Inputs:
    """Read access, from a worker, to the items that earlier stages wrote.

    `locations[stage][key]` is the path of the shard holding that item; keys absent there failed
    upstream, and asking for them raises ItemError so the item is recorded as failed too.
    """

    directory: Path
    locations: dict[str, dict[str, str]]
    schemas: dict[str, tuple[str, int]]
    _open: dict[str, ShardReader] = field(default_factory=dict, repr=False)

    def get(self, stage: str, key: str) -> Item:
        path = self.locations.get(stage, {}).get(key)
        if path is None:
            raise ItemError(f"input {stage} item {key!r} is missing (it failed or was not produced)")
        if path not in self._open:
            schema, version = self.schemas[stage]
            self._open[path] = ShardReader(self.directory / path, schema, version)
        return self._open[path][key]

    def close(self) -> None:
        for reader in self._open.values():
            reader.close()
        self._open.clear()


@dataclass(frozen=True)
class ItemContext:
    """What `Stage.process` gets besides the item: parameters, its generator, its inputs."""

    params: dict[str, Any]
    manifest: dict[str, Any]
    rng: np.random.Generator
    inputs: Inputs


@dataclass(frozen=True)
class Stage:
    """A pipeline stage.

    name: manifest section and stage name; directory: sub-folder of the dataset for its shards;
    schema/schema_version/group: the shard layout it writes (`schemas/<kind>.v<N>.json`);
    inputs: stages whose items it reads; keyed_inputs: its items read the input items of the same
    key (else an item may read any input item, e.g. a scene draws from all objects);
    plan(manifest, upstream) -> work items, where `upstream[stage]` is the planned key list of each
    input stage; process(item, ctx) -> Item;
    shard_attrs(manifest) -> extra root attributes (thresholds, gripper name, ...);
    record_extra(manifest, items) -> entries the record keeps for the stage (e.g. the splits);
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

    def params(self, manifest: dict[str, Any]) -> dict[str, Any]:
        return manifest[self.name]

    def shard_compression(self, manifest: dict[str, Any]) -> str:
        return self.compression(manifest) if callable(self.compression) else self.compression
