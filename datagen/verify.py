"""`datagen verify`: every shard against the record's hashes and its schema layout."""

from __future__ import annotations

from pathlib import Path

from datagen.errors import ShardError
from datagen.record import Record
from datagen.schemas import validate_shard
from datagen.shards import content_hash, file_sha256


def verify_dataset(directory: Path) -> tuple[int, list[str]]:
    """(number of shards checked, problems). A problem names the file and what is wrong with it."""
    record = Record.load(directory)
    problems: list[str] = []
    listed = set()
    for entry in record.shards:
        path = record.directory / entry["path"]
        listed.add(path.resolve())
        if not path.exists():
            problems.append(f"{path}: missing (listed in the record)")
            continue
        if file_sha256(path) != entry["sha256"]:
            problems.append(f"{path}: sha256 differs from the record (modified or truncated)")
        layout_problems = validate_shard(path)
        problems += layout_problems
        if not layout_problems:
            try:
                if content_hash(path) != entry["content_hash"]:
                    problems.append(f"{path}: content hash differs from the record")
            except ShardError as exc:
                problems.append(str(exc))
    for path in sorted(record.directory.glob("*/*.h5")):
        if path.resolve() not in listed:
            problems.append(f"{path}: shard not listed in the record (left by an interrupted run?)")
    return len(record.shards), problems
