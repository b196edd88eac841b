"""The engine under every stage: manifest, stage registry, plan, runner, survey, record, shards,
item readers, atomic writes, lock, progress, splits, summary, verification and the worker
process's heap (docs/design.md §4-§5)."""

from datagen.pipeline.atomic import temporary_path, write_atomic, write_text_atomic
from datagen.pipeline.heap import keep_freed_memory
from datagen.pipeline.items import iter_attrs, iter_items, read_item
from datagen.pipeline.lock import check_unlocked, dataset_lock
from datagen.pipeline.manifest import (
    canonical_json,
    check_manifest,
    load_config,
    load_manifest,
    manifest_hash,
)
from datagen.pipeline.plan import (
    assign,
    digest,
    input_digest,
    own_digest,
    read_digest,
    shard_digest,
    source_changes,
)
from datagen.pipeline.progress import StageProgress, progress_file, shard_reporter
from datagen.pipeline.record import Record, code_version, package_versions
from datagen.pipeline.registry import get_stage
from datagen.pipeline.runner import run, worker_count
from datagen.pipeline.shards import (
    Item,
    ShardReader,
    content_hash,
    content_hashes,
    file_sha256,
    remove_temporaries,
    write_shard,
)
from datagen.pipeline.splits import assign_splits, scene_split
from datagen.pipeline.stage import Inputs, ItemContext, Stage, WorkItem
from datagen.pipeline.summary import StageCounts, disk_size, reason_kind, run_summary, stage_counts
from datagen.pipeline.survey import plan_stages
from datagen.pipeline.verify import check_shard, repair_command, verify_dataset

__all__ = [
    "Inputs",
    "Item",
    "ItemContext",
    "Record",
    "ShardReader",
    "Stage",
    "StageCounts",
    "StageProgress",
    "WorkItem",
    "assign",
    "assign_splits",
    "canonical_json",
    "check_manifest",
    "check_shard",
    "check_unlocked",
    "code_version",
    "content_hash",
    "content_hashes",
    "dataset_lock",
    "digest",
    "disk_size",
    "file_sha256",
    "get_stage",
    "input_digest",
    "iter_attrs",
    "iter_items",
    "keep_freed_memory",
    "load_config",
    "load_manifest",
    "manifest_hash",
    "own_digest",
    "package_versions",
    "plan_stages",
    "progress_file",
    "read_digest",
    "read_item",
    "reason_kind",
    "remove_temporaries",
    "repair_command",
    "run",
    "run_summary",
    "scene_split",
    "shard_digest",
    "shard_reporter",
    "source_changes",
    "stage_counts",
    "temporary_path",
    "verify_dataset",
    "worker_count",
    "write_atomic",
    "write_shard",
    "write_text_atomic",
]
