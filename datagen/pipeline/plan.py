"""What each shard of a dataset is made of: a stable shard assignment and per-item input digests.

- Assignment: a new dataset cuts each stage's planned keys, in plan order, into shards of
  `shard_size`. From then on the record's assignment is kept: an item never moves to another
  shard. Keys no longer planned leave their shard (which is then redone, or dropped once empty);
  new keys go to new shards after the last one, in plan order. `regenerate` starts from the
  record's assignment, so it reproduces the recorded shards exactly.
- Input digest of an item: sha256 over its stage, key, payload and source files (path, sha256),
  and over the content hash of every input item it reads (`Stage.reads`; "missing" for an input
  that was not produced). A shard's digest covers its keys and their input digests; a shard is
  redone when, and only when, its digest changes (the record keeps one per shard, the shard
  itself keeps its items' in `item_inputs`).

Digests and content hashes are hex sha256 strings.
"""

from __future__ import annotations

import dataclasses
import hashlib

from datagen.pipeline.manifest import canonical_json
from datagen.pipeline.stage import WorkItem

MISSING = "missing"


def digest(*parts: str) -> str:
    """sha256 of the parts, each terminated by a NUL byte (so ('ab', 'c') differs from ('a', 'bc'))."""
    h = hashlib.sha256()
    for part in parts:
        h.update(part.encode())
        h.update(b"\0")
    return h.hexdigest()


def _hashed(payload: object) -> object:
    """A payload as its digest sees it: a dataclass as a dict, less the fields marked
    ``metadata={"unhashed_default": True}`` that hold their default (fields added after datasets
    were built leave those datasets' digests as they were)."""
    if not dataclasses.is_dataclass(payload):
        return payload
    out = dataclasses.asdict(payload)
    for f in dataclasses.fields(payload):
        if f.metadata.get("unhashed_default") and getattr(payload, f.name) == f.default:
            del out[f.name]
    return out


def own_digest(stage: str, work: WorkItem) -> str:
    """Digest of what an item is, before its inputs: stage, key, payload and source files."""
    payload = canonical_json(_hashed(work.payload))
    return digest(stage, work.key, payload, canonical_json([list(s) for s in work.sources]))


def read_digest(keys: list[str], hashes: dict[str, str]) -> str:
    """Digest of the input items `keys` (in the order read) by their content hashes."""
    return digest(*(f"{key}={hashes.get(key, MISSING)}" for key in keys))


def input_digest(own: str, reads: dict[str, str]) -> str:
    """An item's input digest from its own digest and the read digest of each input stage."""
    return digest(own, *(f"{stage}:{reads[stage]}" for stage in sorted(reads)))


def shard_digest(keys: list[str], digests: dict[str, str]) -> str:
    """Digest of what a shard is made of: its keys, in shard order, with their input digests."""
    return digest(*(f"{key}={digests[key]}" for key in keys))


def assign(keys: list[str], recorded: list[list[str]] | None, size: int) -> list[list[str]]:
    """Shard groups (index = shard index) of the planned `keys`, keeping a recorded assignment.

    Without one: consecutive groups of `size` in plan order. With one: every recorded group keeps
    its keys that are still planned (a group may become empty: that shard is dropped), and the
    keys in no recorded group form new groups of `size` after the last, in plan order.
    """
    if not recorded:
        return [keys[i : i + size] for i in range(0, len(keys), size)]
    planned = set(keys)
    groups = [[k for k in group if k in planned] for group in recorded]
    placed = {k for group in groups for k in group}
    new = [k for k in keys if k not in placed]
    return groups + [new[i : i + size] for i in range(0, len(new), size)]


def source_changes(
    stage: str,
    planned: dict[str, WorkItem],
    recorded: dict[str, list[list[str]]],
    added: list[str],
    removed: list[str],
) -> list[str]:
    """Lines naming what differs from the record: items added or removed, source files edited or moved.

    `recorded[key]`: the [path, sha256] pairs the record lists for each item.
    """
    lines = []
    for key in added:
        files = ", ".join(path for path, _ in planned[key].sources)
        lines.append(f"{stage}: added {key}" + (f" ({files})" if files else ""))
    for key in removed:
        files = ", ".join(path for path, _ in recorded.get(key, []))
        lines.append(f"{stage}: removed {key}" + (f" ({files})" if files else ""))
    for key, work in planned.items():
        if key in added:
            continue
        before = dict(recorded.get(key, []))
        for path, sha in work.sources:
            if path not in before:
                had = ", ".join(before) or "none"
                lines.append(f"{stage}: {key} now reads {path} (the record has {had})")
            elif before[path] != sha:
                was, now = before[path][:12], sha[:12]
                lines.append(f"{stage}: edited {key} ({path}: sha256 {was} in the record, now {now})")
    return lines
